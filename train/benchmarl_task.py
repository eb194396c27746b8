"""colav as a BenchMARL task (plain and shielded), and a short experiment run.

Needs the ``benchmarl`` extra. The task builds its envs with
:func:`colav_env.torchrl.make_env` (TorchRL's ``PettingZooWrapper`` with the global state),
so every BenchMARL algorithm for continuous actions runs on it — MAPPO and MASAC use the
``state`` for their centralised critics — and the env's infos (``cost``, ``collision``,
``min_distance``, and the shield's ``shield_active``, ``avoidance``, ``in_conflict``) are
logged by BenchMARL under ``collection/agent/info/...``. The task adds the episode-level
``collection/colav/collision_rate``.

    python -m train.benchmarl_task --algorithm mappo --shield --frames 60000 --out runs/bm
    python -m train.benchmarl_task --n-agents 4 --scenario circle --out runs/bm_n4

The task's config is ``colav_v0.parallel_env``'s keyword arguments, so it takes N agents
(``{"n_agents": 4, "scenario": "circle"}``); its group ``"agent"`` holds all N.

From Python, with any BenchMARL algorithm and model:

>>> from benchmarl.algorithms import MappoConfig
>>> from benchmarl.experiment import Experiment, ExperimentConfig
>>> from benchmarl.models import MlpConfig
>>> from train.benchmarl_task import ColavTask
>>> task = ColavTask.COLAV_SHIELDED.get_task({"max_cycles": 100})  # parallel_env kwargs
>>> exp = Experiment(task=task, algorithm_config=MappoConfig.get_from_yaml(),
...                  model_config=MlpConfig.get_from_yaml(), seed=0,
...                  config=ExperimentConfig.get_from_yaml())  # doctest: +SKIP

``ColavTask.X.get_task()`` without a config uses :data:`DEFAULT_CONFIG`. BenchMARL's hydra
entry point (``benchmarl/run.py task=...``) only knows the tasks shipped inside BenchMARL;
use this module's Python API or ``main`` instead.
"""

from __future__ import annotations

import functools
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

try:
    from benchmarl.environments.common import Task, TaskClass
    from torchrl.data import Composite
    from torchrl.envs import EnvBase
except ImportError as exc:  # the extra is missing: say which, also for --help
    _MISSING = (
        "train.benchmarl_task needs the 'benchmarl' extra (BenchMARL and TorchRL): "
        f'pip install -e ".[benchmarl]" ({exc})'
    )
    if __name__ == "__main__":
        sys.exit(f"error: {_MISSING}")
    raise ImportError(_MISSING) from exc

from colav_env.config import make_config
from colav_env.torchrl import make_env, rollout_metrics
from train.cli import dataclass_parser, parse_into
from train.env_args import EnvArgs

__all__ = ["ColavTask", "ColavTaskClass", "DEFAULT_CONFIG", "Args", "run", "main"]

#: the task config when none is given: keyword arguments of ``colav_v0.parallel_env``
DEFAULT_CONFIG: dict[str, Any] = {"max_cycles": 300}


def _env_config(options: dict[str, Any]):
    """The :class:`colav_env.EnvConfig` that ``colav_v0.parallel_env(**options)`` builds."""
    overrides = {k: v for k, v in options.items() if k not in ("config", "render_mode")}
    return make_config(options.get("config"), **overrides)


class ColavTaskClass(TaskClass):
    """The BenchMARL task of colav; ``self.config`` holds ``colav_v0.parallel_env`` kwargs.

    The task name decides the shield: ``COLAV`` is the plain env, ``COLAV_SHIELDED`` the
    env behind :class:`shields.AvoidanceShield` (its design solved once per experiment).
    """

    @property
    def shielded(self) -> bool:
        return self.name == "COLAV_SHIELDED"

    def get_env_fun(self, num_envs: int, continuous_actions: bool, seed, device):
        if not continuous_actions:
            raise ValueError("colav has continuous actions only (Box(-1, 1, (n,)))")
        options = dict(self.config)
        design = None
        if self.shielded:
            from shields import design_for

            design = design_for(_env_config(options))
        # a partial, not a lambda: picklable for parallel_collection=True
        if self.shielded:
            from shields.torchrl import make_env as make_shielded

            return functools.partial(
                make_shielded, design=design, seed=seed, device=device, **options
            )
        return functools.partial(make_env, seed=seed, device=device, **options)

    def supports_continuous_actions(self) -> bool:
        return True

    def supports_discrete_actions(self) -> bool:
        return False

    def has_render(self, env: EnvBase) -> bool:
        # rendering would need render_mode="rgb_array" and BenchMARL's video loggers
        return False

    def max_steps(self, env: EnvBase) -> int:
        return _env_config(self.config).max_cycles

    def group_map(self, env: EnvBase) -> dict[str, list[str]]:
        return env.group_map

    def _observation_entries(self, env: EnvBase, keep: str) -> Composite:
        spec = env.observation_spec.clone()
        for group in self.group_map(env):
            for key in list(spec[group].keys()):
                if key != keep:
                    del spec[group][key]
        del spec["state"]
        return spec

    def observation_spec(self, env: EnvBase) -> Composite:
        return self._observation_entries(env, "observation")

    def info_spec(self, env: EnvBase) -> Composite:
        return self._observation_entries(env, "info")

    def state_spec(self, env: EnvBase) -> Composite:
        return Composite({"state": env.observation_spec["state"].clone()})

    def action_mask_spec(self, env: EnvBase) -> None:
        return None

    def action_spec(self, env: EnvBase) -> Composite:
        return env.full_action_spec

    @staticmethod
    def env_name() -> str:
        return "colav"

    @staticmethod
    def log_info(batch) -> dict[str, float]:
        m = rollout_metrics(batch)
        return {f"collection/colav/{k}": v for k, v in m.items() if k != "reward"}


class ColavTask(Task):
    """The colav tasks: ``COLAV`` (plain) and ``COLAV_SHIELDED``."""

    COLAV = None
    COLAV_SHIELDED = None

    @staticmethod
    def associated_class():
        return ColavTaskClass

    def get_from_yaml(self, path: str | None = None) -> TaskClass:
        """:data:`DEFAULT_CONFIG` (there is no yaml inside BenchMARL), or ``path``'s yaml."""
        if path is not None:
            return super().get_from_yaml(path)
        return self.get_task(config=dict(DEFAULT_CONFIG))


# ------------------------------------------------------------------ a short experiment
@dataclass(frozen=True)
class Args(EnvArgs):
    """Command-line arguments of ``python -m train.benchmarl_task`` (each field a ``--flag``; the
    env's from :class:`train.env_args.EnvArgs`)."""

    out: str = "runs/benchmarl"
    """folder the experiment folder is created in (BenchMARL's save_folder)"""
    algorithm: str = "mappo"
    """BenchMARL algorithm for continuous actions: mappo, ippo, masac, isac, maddpg, iddpg"""
    shield: bool = True
    """the COLAV_SHIELDED task (``--no-shield`` for COLAV)"""
    frames: int = 60_000
    """total frames to collect"""
    frames_per_batch: int = 6_000
    """frames per iteration (on- and off-policy)"""
    n_envs: int = 10
    """envs per collector (a SerialEnv)"""
    minibatch_size: int = 400
    """on-policy minibatch size (off-policy: the train batch size)"""
    minibatch_iters: int = 10
    """on-policy optimisation passes per batch (off-policy: optimiser steps)"""
    evaluation_episodes: int = 2
    """episodes of each evaluation (0 disables evaluation)"""
    seed: int = 0
    """experiment seed"""
    threads: int = 1
    """torch threads (the networks are tiny: more threads only add synchronisation)"""


def parse_args(argv: list[str] | None = None) -> Args:
    p = dataclass_parser(Args, prog="python -m train.benchmarl_task", description=__doc__)
    return parse_into(Args, p, argv)


_ALGORITHMS = ("mappo", "ippo", "masac", "isac", "maddpg", "iddpg")


def run(args: Args):
    """Build and run the BenchMARL experiment; returns it (``exp.folder_name`` holds the logs)."""
    import torch
    from benchmarl import algorithms
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models import MlpConfig

    if args.algorithm not in _ALGORITHMS:
        raise ValueError(f"--algorithm must be one of {_ALGORITHMS}, got {args.algorithm!r}")
    for name in (
        "frames",
        "frames_per_batch",
        "n_envs",
        "minibatch_size",
        "minibatch_iters",
        "threads",
    ):
        if getattr(args, name) < 1:
            raise ValueError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    torch.set_num_threads(args.threads)
    algorithm = getattr(algorithms, f"{args.algorithm.capitalize()}Config").get_from_yaml()
    options = args.env_options()
    _env_config(options)  # a bad env flag (--n-agents, --scenario, ...) fails here, naming it
    task = (ColavTask.COLAV_SHIELDED if args.shield else ColavTask.COLAV).get_task(options)
    cfg = ExperimentConfig.get_from_yaml()
    cfg.max_n_frames = args.frames
    for kind in ("on_policy", "off_policy"):
        setattr(cfg, f"{kind}_collected_frames_per_batch", args.frames_per_batch)
        setattr(cfg, f"{kind}_n_envs_per_worker", args.n_envs)
    cfg.on_policy_minibatch_size = args.minibatch_size
    cfg.on_policy_n_minibatch_iters = args.minibatch_iters
    cfg.off_policy_train_batch_size = args.minibatch_size
    cfg.off_policy_n_optimizer_steps = args.minibatch_iters
    cfg.off_policy_memory_size = max(args.frames, args.frames_per_batch)
    cfg.evaluation = args.evaluation_episodes > 0
    cfg.evaluation_episodes = max(args.evaluation_episodes, 1)
    cfg.evaluation_interval = args.frames_per_batch * max(1, args.frames // args.frames_per_batch)
    cfg.render = False
    cfg.loggers = ["csv"]
    cfg.create_json = True
    cfg.checkpoint_at_end = True
    cfg.save_folder = str(Path(args.out).resolve())
    Path(cfg.save_folder).mkdir(parents=True, exist_ok=True)
    exp = Experiment(
        task=task,
        algorithm_config=algorithm,
        model_config=MlpConfig.get_from_yaml(),
        critic_model_config=MlpConfig.get_from_yaml(),
        seed=args.seed,
        config=cfg,
    )
    exp.run()
    return exp


def main(argv: list[str] | None = None) -> None:
    exp = run(parse_args(argv))
    print(f"experiment folder: {exp.folder_name}", file=sys.stderr)


if __name__ == "__main__":
    main()
