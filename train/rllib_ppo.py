"""Train PPO with RLlib on colav, behind the avoidance shield or not, on any Ray cluster.

Read top to bottom: the arguments, the env, the metrics callback, the algorithm, the run.

    python -m train.rllib_ppo --shield --iterations 50 --out runs/rllib_shielded
    python -m train.rllib_ppo --no-shield --iterations 50 --out runs/rllib_unshielded
    python -m train.rllib_ppo --address 127.0.0.1:6379 --num-env-runners 8 --out runs/big
    python -m train.rllib_ppo --n-agents 4 --scenario circle --out runs/rllib_n4

The env is ``colav_v0.parallel_env`` (wrapped in :class:`shields.AvoidanceShield` unless
``--no-shield``) behind RLlib's ``ParallelPettingZooEnv``, registered with Tune as
``"colav_v0"``, with ``--n-agents`` N agents (2 by default). All agents share one policy,
``"shared"`` (parameter sharing; at N = 2 the observation's one-hot tells the agents apart).
Observations are standardised by RLlib's ``MeanStdFilter`` connector, one running
statistic per agent, which are part of the checkpoint. RLlib's new API
stack (RLModule, Learner, EnvRunner, ConnectorV2) is used, as in Ray 2.60.

``--address``: none starts a private Ray cluster on this machine's loopback (127.0.0.1);
``HOST:PORT`` or ``auto`` joins a running one (``ray start --head``); the ``colav_env``,
``shields`` and ``train`` packages of this checkout are shipped to its workers.

``DIR/`` receives ``checkpoint/`` (``Algorithm.save_to_path``; load it with
``ray.rllib.algorithms.algorithm.Algorithm.from_checkpoint``), ``tb/`` (each row's numbers as
TensorBoard scalars ``colav/<name>``), ``metrics.json`` (one row
per iteration: episode return mean, episode length, collision / Ω-cost / success rates,
minimum distance, shield activity, steps and time; episode metrics are RLlib's running
means over the last ``metrics_window`` episodes, ``null`` before the first episode ends)
and ``config.json`` (these arguments, the env and shield design, RLlib's full config).
:class:`RLlibPolicy` turns the checkpoint into a batched policy for :mod:`train.evaluate`.

Reproducibility: a fixed ``--seed`` gives the same metrics and weights run after run only
if the driver and every Ray worker also hash strings alike — RLlib's results depend on the
interpreter's hash seed (measured: ``PYTHONHASHSEED`` 1 and 2 gave different returns by the
third iteration of the same seed). ``python -m train.rllib_ppo`` therefore re-executes itself
with ``PYTHONHASHSEED=0`` when the variable is unset or ``random``, and :func:`train` passes
the driver's value to every worker (``runtime_env`` ``env_vars``); it is recorded in
``config.json`` (``python_hash_seed``). Calling :func:`train` from a process with a random
hash seed works but prints that the run is not reproducible. Checked: identical
``metrics.json`` for the same seed with 0 and 1 env runners on a local cluster; more env
runners or learners, GPUs, or different torch thread counts are not covered by that check.
"""

from __future__ import annotations

import dataclasses
import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from colav_env.atomic import atomic_write_json
from train.cli import dataclass_parser, parse_into
from train.env_args import EnvArgs

__all__ = [
    "Args",
    "ENV_NAME",
    "POLICY",
    "make_env",
    "env_options",
    "build_config",
    "train",
    "RLlibPolicy",
    "parse_args",
    "main",
]

#: the name the env is registered under with ``ray.tune.registry.register_env``
ENV_NAME = "colav_v0"
#: the one policy (RLModule) both agents share
POLICY = "shared"


@dataclass(frozen=True)
class Args(EnvArgs):
    """Command-line arguments of ``python -m train.rllib_ppo`` (each field is a ``--flag``; the
    env's from :class:`train.env_args.EnvArgs`)."""

    out: str = "runs/rllib_ppo"
    """output directory"""
    address: str | None = None
    """Ray cluster to run on (HOST:PORT, auto, ray://HOST:PORT); default: a private local
    cluster on 127.0.0.1"""
    shield: bool = True
    """train behind the avoidance shield (``--no-shield`` for the plain env)"""
    iterations: int = 50
    """training iterations (each samples ``train_batch_size`` env steps, then updates)"""
    seed: int = 0
    """seed of the env runners' scenes, the policy initialisation and PPO's sampling"""
    num_env_runners: int = 1
    """remote sampling actors (1 CPU each); 0 samples in the driver"""
    num_envs_per_env_runner: int = 1
    """envs each runner steps in turn"""
    num_cpus: int | None = None
    """CPUs of the local cluster (None: this machine's; ignored with --address)"""
    train_batch_size: int = 4000
    """env steps per iteration (each env step is one step of all agents)"""
    minibatch_size: int = 512
    """SGD minibatch size (agent steps)"""
    num_epochs: int = 10
    """optimisation epochs per iteration"""
    lr: float = 3e-4
    """Adam step size"""
    gamma: float = 0.99
    """discount"""
    gae_lambda: float = 0.95
    """GAE λ"""
    clip_param: float = 0.2
    """PPO clipping"""
    entropy_coeff: float = 0.0
    """entropy bonus"""
    hidden: list[int] = field(default_factory=lambda: [128, 128])
    """hidden layer sizes of the policy and value networks"""
    metrics_window: int = 100
    """episodes RLlib averages the episode metrics over"""
    checkpoint_every: int = 10
    """iterations between checkpoints (0: only at the end)"""


def parse_args(argv: list[str] | None = None) -> Args:
    p = dataclass_parser(Args, prog="python -m train.rllib_ppo", description=__doc__)
    args = parse_into(Args, p, argv)
    validate(args)
    return args


def validate(args: Args) -> None:
    for name in (
        "iterations",
        "max_cycles",
        "num_envs_per_env_runner",
        "train_batch_size",
        "minibatch_size",
        "num_epochs",
        "metrics_window",
    ):
        if getattr(args, name) < 1:
            raise ValueError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    for name in ("num_env_runners", "checkpoint_every"):
        if getattr(args, name) < 0:
            raise ValueError(f"--{name.replace('_', '-')} must be >= 0, got {getattr(args, name)}")
    if args.num_cpus is not None and args.num_cpus < 1:
        raise ValueError(f"--num-cpus must be >= 1, got {args.num_cpus}")
    if not args.hidden or min(args.hidden) < 1:
        raise ValueError(f"--hidden must be positive layer sizes, got {args.hidden}")
    for name in ("lr", "gamma", "gae_lambda", "clip_param"):
        v = getattr(args, name)
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"--{name.replace('_', '-')} must be > 0, got {v}")
    if not (math.isfinite(args.entropy_coeff) and args.entropy_coeff >= 0):
        raise ValueError(f"--entropy-coeff must be >= 0, got {args.entropy_coeff}")
    from colav_env.config import make_config

    make_config(**env_options(args))  # the env flags checked by the env's config


def env_options(args: Args) -> dict[str, Any]:
    """The ``colav_v0.parallel_env`` options of the run's envs (``env_config`` less ``shield``):
    :meth:`train.env_args.EnvArgs.env_options`."""
    return args.env_options()


# ---------------------------------------------------------------------- the env
def _design_dict(env) -> dict | None:
    from shields import design_of

    d = design_of(env)
    return None if d is None else d.to_dict()


def make_env(env_config: dict[str, Any]):
    """The RLlib env: ``ParallelPettingZooEnv`` over ``colav_v0.parallel_env``.

    :param env_config: ``shield`` (bool, default True) and any ``colav_v0.parallel_env``
        option (``n_agents``, ``scenario``, ``max_cycles``, ...); RLlib passes an
        ``EnvContext``
    """
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv

    from colav_env import colav_v0
    from shields import AvoidanceShield

    options = dict(env_config)
    shield = options.pop("shield", True)
    env = colav_v0.parallel_env(**options)
    if shield:
        env = AvoidanceShield(env)
    return ParallelPettingZooEnv(env)


def shared_policy(agent_id, episode=None, **kwargs) -> str:
    """Policy mapping: every agent acts with :data:`POLICY`."""
    return POLICY


def observation_filter(env=None, spaces=None, device=None):
    """Env-to-module connector: running mean/std standardisation of each agent's obs."""
    from ray.rllib.connectors.env_to_module import MeanStdFilter

    return MeanStdFilter(multi_agent=True)


# ---------------------------------------------------------------------- metrics
def _metrics_callback_cls(window: int):
    """An ``RLlibCallback`` logging the env's safety infos per finished episode."""
    from ray.rllib.callbacks.callbacks import RLlibCallback

    class ColavMetrics(RLlibCallback):
        """Per episode: collision (true distance ≤ r*), Ω cost (policy steps with distance
        ≤ r), success, minimum distance, mean shield activity; logged as ``colav/*``."""

        def on_episode_step(self, *, episode, **kwargs) -> None:
            infos = episode.get_infos(-1)  # {agent: the info of the step just taken}
            if not infos:
                return
            data = episode.custom_data  # carried over when RLlib cuts an episode in chunks
            data["cost"] = data.get("cost", 0.0) + max(i["cost"] for i in infos.values())
            active = [i.get("shield_active", 0.0) for i in infos.values()]
            data["active"] = data.get("active", 0.0) + sum(active) / len(active)
            data["steps"] = data.get("steps", 0) + 1

        def on_episode_end(self, *, episode, metrics_logger, **kwargs) -> None:
            infos = episode.get_infos(-1)
            data = episode.custom_data
            steps = max(data.get("steps", 0), 1)
            values = {
                "collision": max(i["collision"] for i in infos.values()),
                "success": max(i["success"] for i in infos.values()),
                "min_distance": min(i["min_distance"] for i in infos.values()),
                "cost": data.get("cost", 0.0),
                "shield_active": data.get("active", 0.0) / steps,
            }
            for key, v in values.items():
                metrics_logger.log_value(("colav", key), float(v), reduce="mean", window=window)

    return ColavMetrics


# ---------------------------------------------------------------------- the algorithm
def build_config(args: Args):
    """The RLlib ``PPOConfig`` for ``args`` (the env must be registered, see :func:`train`)."""
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig
    from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec

    return (
        PPOConfig()
        .environment(ENV_NAME, env_config={"shield": args.shield, **env_options(args)})
        .framework("torch")
        .env_runners(
            num_env_runners=args.num_env_runners,
            num_envs_per_env_runner=args.num_envs_per_env_runner,
            env_to_module_connector=observation_filter,
        )
        .multi_agent(policies={POLICY}, policy_mapping_fn=shared_policy)
        .rl_module(
            rl_module_spec=MultiRLModuleSpec(
                rl_module_specs={
                    POLICY: RLModuleSpec(
                        model_config=DefaultModelConfig(fcnet_hiddens=list(args.hidden))
                    )
                }
            )
        )
        .training(
            train_batch_size_per_learner=args.train_batch_size,
            minibatch_size=args.minibatch_size,
            num_epochs=args.num_epochs,
            lr=args.lr,
            gamma=args.gamma,
            lambda_=args.gae_lambda,
            clip_param=args.clip_param,
            entropy_coeff=args.entropy_coeff,
        )
        .learners(num_learners=0)
        .callbacks(_metrics_callback_cls(args.metrics_window))
        .reporting(metrics_num_episodes_for_smoothing=args.metrics_window)
        .debugging(seed=args.seed)
    )


def metrics_row(result: dict[str, Any], iteration: int, elapsed: float) -> dict[str, Any]:
    """One ``metrics.json`` row from an ``Algorithm.train()`` result."""
    runners = result.get("env_runners", {})
    colav = runners.get("colav", {})

    def num(v: Any) -> float | None:
        if v is None:
            return None
        v = float(v)
        return v if math.isfinite(v) else None

    return {
        "iteration": iteration,
        "env_steps": int(result.get("num_env_steps_sampled_lifetime", 0)),
        "agent_steps": int(sum(runners.get("num_agent_steps_sampled_lifetime", {}).values())),
        "episodes": int(runners.get("num_episodes_lifetime", 0)),
        "episode_return_mean": num(runners.get("episode_return_mean")),
        "episode_len_mean": num(runners.get("episode_len_mean")),
        "collision_rate": num(colav.get("collision")),
        "cost_mean": num(colav.get("cost")),
        "success_rate": num(colav.get("success")),
        "min_distance_mean": num(colav.get("min_distance")),
        "shield_active": num(colav.get("shield_active")),
        "time_s": elapsed,
    }


# ---------------------------------------------------------------------- the trained policy
class RLlibPolicy:
    """A checkpoint of this script as a batched policy for :mod:`train.evaluate`.

    Called on observations (..., N, obs_dim) — agents on the second-to-last axis, in
    ``possible_agents`` order — returns deterministic actions (..., N, n): each agent's
    observation standardised by its ``MeanStdFilter`` statistics from the checkpoint (not
    updated), then the shared RLModule's Gaussian mean, clipped to the action space as
    RLlib's env runners do. The statistics are per agent, so the policy runs at the N it
    was trained with; another N is refused (``ValueError``).

    :param checkpoint: the ``DIR/checkpoint`` this script wrote
    :param n_agents: the N it was trained with; ``None`` reads it from the run's
        ``DIR/config.json`` (2 for a run written before ``--n-agents`` existed)
    """

    def __init__(self, checkpoint: str | Path, n_agents: int | None = None) -> None:
        from ray.rllib.connectors.env_to_module import MeanStdFilter
        from ray.rllib.core.rl_module.rl_module import RLModule

        path = Path(checkpoint)
        module_dir = path / "learner_group" / "learner" / "rl_module" / POLICY
        filter_dir = path / "env_runner" / "env_to_module_connector" / "MeanStdFilter"
        for d in (module_dir, filter_dir):
            if not d.is_dir():
                raise ValueError(f"{path} is not a checkpoint of train.rllib_ppo: no {d}")
        options = _trained_options(path, n_agents)
        self.n_agents = options["n_agents"]
        self.module = RLModule.from_checkpoint(module_dir)
        spaces = make_env({"shield": False, **options}).observation_space  # agent -> Box
        connector = MeanStdFilter(multi_agent=True, update_stats=False)
        connector.input_observation_space = spaces  # (its constructor cannot take them)
        connector.restore_from_path(filter_dir)
        self.filters = connector._filters  # agent -> RLlib's filter, applied as in training
        self.path = str(path)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        import torch

        obs = np.asarray(obs, dtype=np.float32)
        if obs.ndim < 2 or obs.shape[-2] != self.n_agents:
            raise ValueError(
                f"{self.path} was trained with {self.n_agents} agents (one MeanStdFilter per "
                f"agent); observations must be (..., {self.n_agents}, obs_dim), got {obs.shape}"
            )
        agents = range(obs.shape[-2])
        normed = np.stack(
            [self.filters[f"agent_{i}"](obs[..., i, :], update=False) for i in agents], axis=-2
        )
        from train.policies import forward_in_blocks

        def act(block: np.ndarray) -> np.ndarray:
            with torch.no_grad():
                out = self.module.forward_inference({"obs": torch.as_tensor(block)})
            dist_inputs = out["action_dist_inputs"]
            return dist_inputs[:, : dist_inputs.shape[-1] // 2].numpy()  # (mean, log std)

        # fixed-size forward passes: an action does not depend on the batch around it
        mean = forward_in_blocks(act, normed.reshape(-1, obs.shape[-1]).astype(np.float32))
        return np.clip(mean, -1.0, 1.0).astype(np.float32).reshape(obs.shape[:-1] + (-1,))


def _trained_options(checkpoint: Path, n_agents: int | None) -> dict[str, Any]:
    """The env options that shape a checkpoint's observation filters: ``n_agents`` if given,
    else the run's env options (:class:`train.env_args.EnvArgs`: N, K, the obstacles, ...)
    from the ``config.json`` :func:`train` wrote beside it, their defaults for a run recorded
    before they were flags."""
    if n_agents is not None:
        return {"n_agents": int(n_agents)}
    cfg_path = checkpoint.parent / "config.json"
    if not cfg_path.is_file():
        raise ValueError(
            f"no {cfg_path} (written by train.rllib_ppo beside its checkpoint) to read the "
            "number of agents from: pass RLlibPolicy(checkpoint, n_agents=N)"
        )
    import json

    args = json.loads(cfg_path.read_text()).get("args", {})
    env = {f.name: args[f.name] for f in dataclasses.fields(EnvArgs) if f.name in args}
    return EnvArgs(**env).env_options()


def train(args: Args) -> Path:
    """Train into ``args.out``; returns the checkpoint directory."""
    import ray
    from ray.rllib.algorithms.ppo import PPOConfig  # noqa: F401  (sets up RLlib's loggers)
    from ray.tune.registry import register_env

    from train.ray_cluster import quiet_ray_logs, ray_session

    quiet_ray_logs()

    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    ckpt = out / "checkpoint"
    hash_seed = fixed_hash_seed()
    if hash_seed is None:
        print(
            "train.rllib_ppo: this process's PYTHONHASHSEED is random, so the run is not "
            "reproducible for a fixed --seed (python -m train.rllib_ppo sets it to 0)",
            file=sys.stderr,
        )
    env_vars = None if hash_seed is None else {"PYTHONHASHSEED": hash_seed}
    with ray_session(args.address, num_cpus=args.num_cpus, env_vars=env_vars):
        cpus = ray.cluster_resources().get("CPU", 0)
        if args.address is None and cpus < args.num_env_runners + 1:
            raise ValueError(
                f"the local cluster has {cpus:g} CPUs; the driver and {args.num_env_runners} "
                f"env runners need {args.num_env_runners + 1}: lower --num-env-runners or "
                "raise --num-cpus"
            )
        register_env(ENV_NAME, make_env)
        config = build_config(args)
        algo = config.build_algo()
        try:
            probe = make_env(config.env_config).par_env.unwrapped
            atomic_write_json(
                out / "config.json",
                {
                    "args": dataclasses.asdict(args),
                    "ray": ray.__version__,
                    "python_hash_seed": hash_seed,
                    "cluster": ray.cluster_resources(),
                    "env": probe.config,
                    "design": _design_dict(probe),
                    "rllib": config.to_dict(),
                    "argv": sys.argv,
                },
                default=_json_default,
            )
            rows: list[dict[str, Any]] = []
            t0 = time.perf_counter()
            from train.tb import Scalars

            tb = Scalars(out / "tb")
            for it in range(1, args.iterations + 1):
                row = metrics_row(algo.train(), it, time.perf_counter() - t0)
                rows.append(row)
                atomic_write_json(out / "metrics.json", rows)
                tb.write(row, row["env_steps"], skip=("iteration", "env_steps"))
                print(
                    f"iter {it:4d}  env steps {row['env_steps']:8d}  "
                    f"return {_fmt(row['episode_return_mean'])}  "
                    f"collision {_fmt(row['collision_rate'])}  cost {_fmt(row['cost_mean'])}  "
                    f"success {_fmt(row['success_rate'])}",
                    flush=True,
                )
                if args.checkpoint_every and it % args.checkpoint_every == 0:
                    algo.save_to_path(str(ckpt))
            tb.close()
            algo.save_to_path(str(ckpt))
        finally:
            algo.stop()
    return ckpt


def _json_default(o: Any) -> Any:
    if dataclasses.is_dataclass(o) and not isinstance(o, type):
        return {"type": type(o).__name__, **dataclasses.asdict(o)}
    if hasattr(o, "tolist"):
        return o.tolist()
    return repr(o)


def _fmt(v: float | None) -> str:
    return "   -   " if v is None else f"{v:7.3f}"


def fixed_hash_seed() -> str | None:
    """This interpreter's ``PYTHONHASHSEED`` if it fixes string hashing, else ``None``."""
    value = os.environ.get("PYTHONHASHSEED", "random")
    return None if value in ("", "random") else value


def _reexec_with_fixed_hash_seed() -> None:
    """Run this script again with ``PYTHONHASHSEED=0`` unless the hash seed is fixed."""
    if fixed_hash_seed() is None:
        env = {**os.environ, "PYTHONHASHSEED": "0"}
        os.execve(sys.executable, [sys.executable, "-m", "train.rllib_ppo", *sys.argv[1:]], env)


def main(argv: list[str] | None = None) -> int:
    try:
        args = parse_args(argv)
        path = train(args)
    except (ValueError, ConnectionError) as exc:  # bad input; a Ray start that timed out
        print(f"train.rllib_ppo: {exc}", file=sys.stderr)
        return 2
    print(f"checkpoint: {path}")
    return 0


if __name__ == "__main__":
    _reexec_with_fixed_hash_seed()
    raise SystemExit(main())
