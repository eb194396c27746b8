"""Evaluate a policy on colav, shielded or not: collision rate with exact intervals.

    python -m train.evaluate --policy aggressive --shield --episodes 1000 --json out.json
    python -m train.evaluate --policy runs/shielded --no-shield --episodes 1000
    python -m train.evaluate --policy goal --error-scale 2.0 --shield   # outside the theorem

Episode e runs the scene ``colav_v0.parallel_env(...).reset(seed=seed + e)`` would give, so
results do not depend on how many scenes run in parallel (``--n-scenes``).

    python -m train.evaluate --policy runs/n4 --n-agents 8 --scenario circle --max-cycles 600

Outputs (``--json``, ``--csv``, ``--md``): the summary (episodes, collisions = episodes in
which some pair entered the antitarget region ‖q_i − q_j‖ ≤ r*, violations = episodes in
which some pair entered Ω ‖q_i − q_j‖ ≤ r, success, each with an exact Clopper–Pearson 95%
interval; minimum-distance statistics; time to goal; shield intervention rate; mean return;
the configuration), the per-episode CSV and a markdown table.

Certified episodes: an episode is *fully certified* when the run meets Theorem 4.1's
hypotheses, every agent is shielded, the N-agent certificate held for every agent at every
substep (the shield's ``certified`` info = 1 at every step) and no measurement exceeded its
declared bound. The summary counts them (``certified_episodes``, ``certified_share`` with
its interval) and reports collisions, Ω violations and successes separately for them
(``certified``) and for the rest (``uncertified``); only the certified ones carry the
theorem's claim. For two agents the certificate always holds, so a shielded run inside the
hypotheses is certified wherever the bounds held.

The crowd rule (``--rule crowd``; ``docs/crowds.md``, :class:`shields.CrowdShield`) is the other
shield: its design is :func:`shields.crowd_design` for the env, its guaranteed radius r_g is
the radius "violations" count (shielded or not, so the rows compare), and an episode is fully
certified when the rule's hypotheses hold for the env and design (every agent runs it, the
design covers the env's hold, μ_i, k_i, R_i, Δ_i and r*), its own ``certified`` info was 1
at every step and no measurement exceeded its bound. ``--crosstalk`` is the law's only.

    python -m train.evaluate --policy goal --rule crowd --n-agents 16 --scenario circle \
        --R 7 --max-cycles 800
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import math
import pickle
import sys
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from colav_env.atomic import atomic_savefig, atomic_write, atomic_write_json, atomic_write_text
from colav_env.config import EnvConfig, make_config
from colav_env.controller import Controller
from colav_env.core import BatchedCore
from colav_env.sensing import Scaled
from train.cli import check_rule
from train.env_args import EnvArgs
from train.policies import (
    EpisodeRandomPolicy,
    ObsLayout,
    aggressive_policy,
    forward_in_blocks,
    goal_policy,
)
from train.ray_cluster import RayArgs

__all__ = [
    "clopper_pearson",
    "load_policy",
    "run_episodes",
    "summarize",
    "evaluate",
    "stress_config",
    "markdown_table",
    "main",
]


def clopper_pearson(k: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Exact (Clopper–Pearson) two-sided interval for a binomial proportion k/n.

    :param k: successes (0 ≤ k ≤ n)
    :param n: trials (n ≥ 1)
    :param confidence: coverage, e.g. 0.95
    """
    from scipy.stats import beta

    if not (isinstance(n, (int, np.integer)) and n >= 1 and 0 <= k <= n):
        raise ValueError(f"need integers 0 <= k <= n, n >= 1; got k = {k}, n = {n}")
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    a = 1 - confidence
    lo = 0.0 if k == 0 else float(beta.ppf(a / 2, k, n - k + 1))
    hi = 1.0 if k == n else float(beta.ppf(1 - a / 2, k + 1, n - k))
    return lo, hi


# ---------------------------------------------------------------------- policies
#: what ``--policy`` accepts, for error messages
POLICY_FORMATS = (
    "random, goal, aggressive; a train.ppo run directory DIR or DIR/policy.safetensors "
    "(or DIR/checkpoints/step_N), with vecnormalize.json beside it; with --trust-pickle "
    "also a stable-baselines3 model .zip (vecnormalize.pkl beside it) or a train.rllib_ppo "
    "checkpoint directory. TorchRL/BenchMARL policies (train.torchrl_mappo's policy.pt, "
    "BenchMARL experiment folders) are not loaded by train.evaluate"
)


@contextlib.contextmanager
def one_torch_thread() -> Iterator[None]:
    """Run torch on one thread inside, restoring its thread count after: the policies are
    small MLPs, for which a second thread only adds synchronisation (measured on this
    project's shared 2-core machine: 0.7 ms per 256-row forward pass on one thread, 40 ms
    on two while another process kept a core busy), and actions then never depend on the
    machine's core count."""
    import torch

    old = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(old)


def _sb3_actions(policy, obs: np.ndarray) -> np.ndarray:
    """Deterministic actions of an SB3 ``ActorCriticPolicy`` (clipped as ``predict`` does)."""
    import torch

    with torch.no_grad():
        act = policy._predict(torch.as_tensor(obs, dtype=torch.float32), deterministic=True)
    low, high = policy.action_space.low, policy.action_space.high
    return np.clip(act.numpy(), low, high).astype(np.float32)


def _layout_words(lay: ObsLayout) -> str:
    """A layout in words, e.g. ``n = 2, K = 1 neighbour, a 2-agent one-hot``."""
    k = f"K = {lay.k} neighbour{'s' if lay.k != 1 else ''}"
    return f"n = {lay.n}, {k}, " + (f"a {lay.n_id}-agent one-hot" if lay.n_id else "no one-hot")


def check_policy_fits(path: str | Path, obs_dim: int, act_dim: int, config: EnvConfig) -> None:
    """Refuse a saved policy whose observation or action size differs from ``config``'s,
    saying which size each has and how to make them agree (an ``ArtefactError``)."""
    from train import artefacts as art

    env = ObsLayout.of(config)
    if obs_dim != env.size:
        try:
            theirs = ObsLayout.infer(obs_dim)
        except ValueError:
            theirs = None
        if theirs is None:
            hint = "evaluate it with the env it was trained on (its config.json's n_agents, "
            hint += "obs_neighbours)"
        elif theirs.n_id:
            hint = f"trained at N = {theirs.n_id} ({_layout_words(theirs)}): evaluate it with "
            hint += f"--n-agents {theirs.n_id}"
        else:
            hint = f"trained with {_layout_words(theirs)}: evaluate it with --obs-neighbours "
            hint += f"{theirs.k} (any --n-agents > 2)"
        raise art.ArtefactError(
            path,
            f"the policy expects observations of {obs_dim} entries, this env gives {env.size} "
            f"(N = {config.n_agents}, {_layout_words(env)}); {hint}, or train one for this "
            f"env (train.ppo --n-agents {config.n_agents} --obs-neighbours K: a policy runs "
            "at another N only with the same --obs-neighbours and no one-hot)",
        )
    if act_dim != config.n_dof:
        raise art.ArtefactError(
            path, f"the policy gives actions of {act_dim} entries, this env's agents have "
            f"{config.n_dof} DOF (n_dof): evaluate it with the env it was trained on"
        )  # fmt: skip


class SafePolicy:
    """A policy saved by :mod:`train.ppo` as ``policy.safetensors`` + ``vecnormalize.json``
    (no pickle: see :mod:`train.artefacts`), deterministic and batched.

    Called on observations (..., obs_dim), returns actions (..., n).

    :param path: the run (or checkpoint) directory, or its ``policy.safetensors``
    :param config: the env it will run in: its observation and action sizes are checked
        before the network is built (``None``: not checked)
    """

    def __init__(self, path: str | Path, config: EnvConfig | None = None) -> None:
        from train import artefacts as art

        path = Path(path)
        directory = path.parent if path.suffix == ".safetensors" else path
        pf = art.read_policy_file(directory / art.POLICY_FILE)  # checked, nothing built
        if config is not None:
            check_policy_fits(pf.path, pf.obs_dim, pf.act_dim, config)
        self.normalizer = art.obs_normalizer(directory / art.NORMALIZER_FILE)
        if self.normalizer.mean.shape[0] != pf.obs_dim:
            raise art.ArtefactError(
                directory / art.NORMALIZER_FILE,
                f"statistics for {self.normalizer.mean.shape[0]} observation entries, the "
                f"policy takes {pf.obs_dim}",
            )
        self.policy = art.build_policy(pf)
        self.path = str(directory)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        flat = self.normalizer.normalize_obs(obs.reshape(-1, obs.shape[-1]))
        with one_torch_thread():
            act = forward_in_blocks(lambda o: _sb3_actions(self.policy, o), flat)
        return act.reshape(obs.shape[:-1] + (-1,))


class TrainedPolicy:
    """A stable-baselines3 ``model.zip`` with its ``vecnormalize.pkl`` beside it.

    Both files are pickles that run code when loaded: only for files from a trusted source
    (``--trust-pickle``). Called on observations (..., obs_dim), returns deterministic actions
    (..., n).

    :param config: the env it will run in: its observation and action sizes are checked
        (``None``: not checked)
    """

    def __init__(self, path: str | Path, config: EnvConfig | None = None) -> None:
        import zipfile

        from stable_baselines3 import PPO
        from stable_baselines3.common.vec_env import VecNormalize

        from train.artefacts import ArtefactError

        path = Path(path)
        if not path.is_file():
            raise ArtefactError(path, "no such model file")
        if not zipfile.is_zipfile(path):
            size = path.stat().st_size
            raise ArtefactError(path, f"not a zip archive ({size} bytes): truncated or no model")
        with zipfile.ZipFile(path) as z:
            names = z.namelist()
        if "data" not in names or "policy.pth" not in names:
            raise ArtefactError(path, f"a zip, but no stable-baselines3 model (holds {names[:5]})")
        vn_path = path.with_name("vecnormalize.pkl")
        if not vn_path.is_file():
            raise ArtefactError(vn_path, f"no such file: {path} needs its observation statistics")
        try:
            self.model = PPO.load(str(path), device="cpu")
        except (zipfile.BadZipFile, KeyError, ValueError, RuntimeError, EOFError, OSError,
                pickle.UnpicklingError) as exc:  # fmt: skip
            raise ArtefactError(path, f"unreadable model ({type(exc).__name__}: {exc})") from None
        obs_shape = self.model.observation_space.shape
        act_shape = self.model.action_space.shape
        if obs_shape is None or act_shape is None or len(obs_shape) != 1 or len(act_shape) != 1:
            raise ArtefactError(
                path, f"a model of observation shape {obs_shape} and action shape {act_shape}; "
                "colav policies take flat Box observations and actions"
            )  # fmt: skip
        if config is not None:
            check_policy_fits(path, obs_shape[0], act_shape[0], config)
        try:
            with vn_path.open("rb") as fh:
                self.normalizer = pickle.load(fh)
        except (pickle.UnpicklingError, EOFError, AttributeError, ImportError, TypeError,
                ValueError, IndexError, KeyError) as exc:  # fmt: skip
            raise ArtefactError(vn_path, f"unreadable ({type(exc).__name__}: {exc})") from None
        if not isinstance(self.normalizer, VecNormalize):
            kind = type(self.normalizer)
            raise ArtefactError(
                vn_path, f"holds a {kind.__module__}.{kind.__qualname__}, not a "
                "stable-baselines3 VecNormalize (the observation statistics train.ppo saves "
                "beside model.zip)"
            )  # fmt: skip
        stats = getattr(getattr(self.normalizer, "obs_rms", None), "mean", None)
        if np.shape(stats) != tuple(obs_shape):
            raise ArtefactError(
                vn_path, f"statistics of shape {np.shape(stats)}, the model takes observations "
                f"of shape {tuple(obs_shape)}"
            )  # fmt: skip
        self.path = str(path)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        flat = self.normalizer.normalize_obs(obs.reshape(-1, obs.shape[-1])).astype(np.float32)
        with one_torch_thread():
            act = forward_in_blocks(lambda o: _sb3_actions(self.model.policy, o), flat)
        return act.reshape(obs.shape[:-1] + (-1,))


def _pickle_refused(spec: str, what: str) -> ValueError:
    return ValueError(
        f"--policy {spec}: {what}, a pickle that runs code when loaded; pass --trust-pickle "
        "only if it comes from a trusted source, or evaluate the run directory (policy."
        "safetensors + vecnormalize.json) train.ppo writes beside it"
    )


def load_policy(
    spec: str, config: EnvConfig, seed: int, *, trust_pickle: bool = False
) -> Callable[[np.ndarray], np.ndarray]:
    """A batched policy from a name (``random``, ``goal``, ``aggressive``) or a saved policy
    (see :data:`POLICY_FORMATS`); pickled formats only with ``trust_pickle``."""
    from train import artefacts as art

    if spec in ("random", "goal", "aggressive"):  # the built-ins read the env's layout
        layout = ObsLayout.of(config)
        if spec == "random":
            return EpisodeRandomPolicy(seed, layout)
        if spec == "goal":  # each agent's own μ̄_i: by the one-hot, or along the agent axis
            mu_bar = tuple(a.mu_bar for a in config.agents)
            return lambda obs: goal_policy(obs, mu_bar=mu_bar, layout=layout)
        return lambda obs: aggressive_policy(obs, layout=layout)
    path = Path(spec)
    if path.suffix in (".zip", ".pkl"):
        if not trust_pickle:
            raise _pickle_refused(spec, "a stable-baselines3 file")
        return TrainedPolicy(path.with_suffix(".zip") if path.suffix == ".pkl" else path, config)
    if path.suffix in (".pt", ".pth"):
        raise art.ArtefactError(
            path,
            f"a torch file (train.torchrl_mappo's policy.pt?); --policy takes {POLICY_FORMATS}",
        )
    if path.suffix == ".safetensors" or art.is_policy_dir(path):
        return SafePolicy(path, config)
    if path.is_dir() and (path / "learner_group").is_dir():
        if not trust_pickle:
            raise _pickle_refused(spec, "an RLlib checkpoint")
        from train.rllib_ppo import RLlibPolicy

        return RLlibPolicy(path)
    if path.is_dir() and (path / "checkpoints" / art.LATEST_FILE).is_file():
        raise art.ArtefactError(
            path, "a train.ppo run without its final policy.safetensors (interrupted?): "
            f"evaluate {path / 'checkpoints'}/step_N"
        )  # fmt: skip
    if path.exists():
        raise art.ArtefactError(path, f"not a policy; --policy takes {POLICY_FORMATS}")
    raise ValueError(
        f"--policy {spec!r}: no such file or built-in; --policy takes {POLICY_FORMATS}"
    )


def policy_files(spec: str, *, trust_pickle: bool = False) -> dict[str, Path] | None:
    """The files a saved policy consists of (name -> path), to ship to another machine;
    ``None`` for a built-in. The rebuilt policy is ``load_policy(directory / first name)``."""
    from train import artefacts as art
    from train.policies import BUILTIN

    if spec in BUILTIN or spec in ("random", "goal", "aggressive"):
        return None
    path = Path(spec)
    if path.suffix in (".zip", ".pkl"):
        if not trust_pickle:
            raise _pickle_refused(spec, "a stable-baselines3 file")
        zip_path = path.with_suffix(".zip")
        return {"model.zip": zip_path, "vecnormalize.pkl": zip_path.with_name("vecnormalize.pkl")}
    directory = path.parent if path.suffix == ".safetensors" else path
    if art.is_policy_dir(directory):
        return {
            art.POLICY_FILE: directory / art.POLICY_FILE,
            art.NORMALIZER_FILE: directory / art.NORMALIZER_FILE,
        }
    raise ValueError(f"--policy {spec}: cannot be shipped to Ray workers; use {POLICY_FORMATS}")


# ---------------------------------------------------------------------- runs
def stress_config(config: EnvConfig, error_scale: float) -> EnvConfig:
    """``config`` with every sensing error multiplied by ``error_scale`` (Δ scales alike)."""
    if error_scale == 1.0:
        return config
    agents = tuple(
        dataclasses.replace(a, sensing=Scaled(a.sensing, error_scale)) for a in config.agents
    )
    return dataclasses.replace(config, agents=agents)


#: the per-episode quantities, in CSV column order (after ``seed``)
PER_EPISODE = (
    "collision",
    "violation",
    "success",
    "truncated",
    "min_distance",
    "length",
    "time_to_goal",
    "shield_intervention",
    "ep_return",
    "bound_exceeded",
    "certified",
)


@dataclass
class EpisodeResults:
    """Per-episode arrays (length = episodes)."""

    seed: np.ndarray
    collision: np.ndarray
    violation: np.ndarray
    success: np.ndarray
    truncated: np.ndarray
    min_distance: np.ndarray
    length: np.ndarray
    time_to_goal: np.ndarray
    shield_intervention: np.ndarray
    ep_return: np.ndarray
    bound_exceeded: np.ndarray  # a measurement exceeded its declared Δ_i: guarantee void
    #: fully certified: the run meets the theorem's hypotheses, every agent is shielded, the
    #: N-agent certificate held for every agent at every substep (``certified`` = 1 at every
    #: step) and no measurement exceeded its declared bound
    certified: np.ndarray
    trajectories: list[np.ndarray]
    goals: list[np.ndarray] = dataclasses.field(default_factory=list)  # of each trajectory
    partial: bool = False  # interrupted: only the finished episodes are here
    #: per-episode means over its steps (and agents) of the infos asked for by
    #: ``run_episodes(info_means=...)`` that the run's controller reports
    extra: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)


def run_episodes(
    config: EnvConfig,
    policy: Callable[[np.ndarray], np.ndarray],
    *,
    episodes: int,
    seed: int,
    shield: bool = True,
    design=None,
    shielded: Sequence[str] | None = None,
    n_scenes: int = 256,
    record: int = 0,
    r: float | None = None,
    progress: bool = False,
    allow_partial: bool = False,
    controller: Controller | None = None,
    info_means: Sequence[str] = (),
    rule: str = "law",
) -> tuple[EpisodeResults, Any]:
    """Run ``episodes`` episodes, ``n_scenes`` at a time, on the batched core.

    :param config: the env configuration (the sensing actually applied)
    :param policy: observations (B, N, obs_dim) -> actions (B, N, n)
    :param episodes: how many episodes
    :param seed: episode e is seeded ``seed + e``
    :param shield: install the shield ``rule``
    :param design: the shield's design (``None``: solved for ``config``): a
        :class:`shields.Design` for the law, a :class:`shields.CrowdDesign` for the crowd
        rule; a design made for another config puts the run outside the guarantee (warned)
    :param shielded: the names of the agents that apply the shield (``None``: all)
    :param record: keep the positions of the first ``record`` episodes
    :param r: Ω radius for violations when unshielded (default: config.r); a shielded run
        counts them against its design's r (the crowd rule's r_g)
    :param controller: run this :class:`colav_env.controller.Controller` (e.g. a CBF filter,
        :func:`shields.cbf.cbf_controller`) instead of the shield; needs ``shield=False``,
        and Ω violations count against ``r``
    :param info_means: info keys whose per-episode mean (over steps and agents) goes to
        ``EpisodeResults.extra``, for those the controller reports
    :param rule: the shield (with ``shield=True``): ``"law"``, the paper's eqs. (2)-(5), or
        ``"crowd"``, the crowd rule (``docs/crowds.md``); an episode counts as certified only
        where the rule's own hypotheses hold (:func:`crowd_hypothesis_problems` for the
        crowd rule) and its ``certified`` info held throughout
    :param allow_partial: on Ctrl-C (or SIGTERM, in the CLIs) return the finished episodes
        ``seed … seed + k − 1`` (``partial=True``): the longest run of finished episodes from
        the first, so which episodes count never depends on how (or how fast) they ended
    :return: the per-episode results and the design used (or ``None``)
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    B = min(n_scenes, episodes)
    if controller is not None and shield:
        raise ValueError("give controller= with shield=False: the run uses one controller")
    check_rule(rule, flag="rule")
    used_design = None
    coverable = False  # whether an episode of this run can be fully certified at all
    if shield and rule == "crowd":
        import warnings

        from shields.crowd import crowd_controller, crowd_design

        used_design = crowd_design(config) if design is None else design
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            controller = crowd_controller(config, used_design, strict=False, shielded=shielded)
        for w in caught:
            print(f"note: {w.message}", file=sys.stderr)
        coverable = not crowd_hypothesis_problems(config, used_design, shielded)
        if r is not None and r != used_design.r_g:
            raise ValueError(f"r = {r} differs from the crowd rule's r_g = {used_design.r_g}")
    elif shield:
        import warnings

        from shields.shield import checked_controller, hypothesis_problems

        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            used_design, controller = checked_controller(
                config, design, strict=False, shielded=shielded
            )
        for w in caught:
            print(f"note: {w.message}", file=sys.stderr)
        coverable = not hypothesis_problems(config, used_design, shielded)
        if r is not None and r != used_design.r:
            raise ValueError(f"r = {r} differs from the shield's design r = {used_design.r}")
    elif r is not None:  # the cost signal (Ω violations) of an unshielded run, against r
        config = dataclasses.replace(config, r=float(r))
    if controller is not None and r is not None and controller.cost_radius is not None:
        controller = dataclasses.replace(controller, cost_radius=float(r))  # Ω: this r
    core = BatchedCore(config, B, controller)
    means = [k for k in info_means if k in core.info_keys]
    mean_sum = {k: np.zeros(B) for k in means}
    extra = {k: np.zeros(episodes) for k in means}
    r_omega = core.r
    res = {k: np.zeros(episodes) for k in PER_EPISODE}
    trajectories: list[list[np.ndarray]] = [[] for _ in range(min(record, episodes))]
    goals: list[np.ndarray] = [np.zeros(0)] * len(trajectories)
    scene_ep = np.full(B, -1, dtype=np.int64)
    ret = np.zeros((B, config.n_agents))
    active_sum = np.zeros(B)
    exceeded = np.zeros(B, dtype=bool)
    uncertified = np.zeros(B, dtype=bool)  # some agent's certificate failed at some step
    nxt = 0

    def start(scenes: np.ndarray) -> None:
        """Begin the next episodes in ``scenes`` (episode e seeded seed + e), all at once."""
        nonlocal nxt
        eps = nxt + np.arange(len(scenes))
        for b, e in zip(scenes, eps, strict=True):
            core.seed_scene(int(b), seed + int(e))
        core.reset_scenes(scenes)
        scene_ep[scenes] = eps
        ret[scenes] = 0
        active_sum[scenes] = 0
        for acc in mean_sum.values():
            acc[scenes] = 0
        uncertified[scenes] = False
        exceeded[scenes] = core.reset_info()["sensing_bound_exceeded"][scenes].max(axis=1) > 0
        for b, e in zip(scenes, eps, strict=True):
            if e < len(trajectories):
                trajectories[e].append(core.q[b].copy())
                goals[e] = core.goal[b].copy()
        nxt += len(scenes)

    start(np.arange(B))
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=episodes, desc="episodes", unit="ep", file=sys.stderr)
    finished = np.zeros(episodes, dtype=bool)
    partial = False
    try:
        while (scene_ep >= 0).any():
            live = scene_ep >= 0
            obs = core.observations()
            if getattr(policy, "per_episode", False):  # actions keyed by (episode, step)
                acts = np.asarray(policy(obs, episode=scene_ep, t=core.t), dtype=float)
            else:
                acts = np.asarray(policy(obs), dtype=float)
            acts[~live] = 0.0
            if not np.isfinite(acts).all():
                raise ValueError("the policy returned non-finite actions")
            out = core.step(acts)
            ret += out.reward
            if "shield_active" in out.info:  # an unshielded core reports no shield infos
                active_sum += out.info["shield_active"].mean(axis=1)
            if "certified" in out.info:
                uncertified |= out.info["certified"].min(axis=1) < 1.0
            exceeded |= out.info["sensing_bound_exceeded"].max(axis=1) > 0
            for k, acc in mean_sum.items():
                acc += out.info[k].mean(axis=1)
            if trajectories:
                for b in np.flatnonzero(live & (scene_ep < len(trajectories))):
                    trajectories[scene_ep[b]].append(core.q[b].copy())
            ended = np.flatnonzero((out.terminated | out.truncated) & live)
            if not ended.size:
                continue
            e = scene_ep[ended]
            length = core.t[ended].astype(float)
            md = core.scene_min_distance[ended]
            res["collision"][e] = md <= config.r_star
            res["violation"][e] = md <= r_omega
            res["success"][e] = out.info["success"][ended, 0]
            res["truncated"][e] = out.truncated[ended]
            res["min_distance"][e] = md
            res["length"][e] = length
            res["time_to_goal"][e] = np.where(res["success"][e] > 0, length * config.dt, np.nan)
            res["shield_intervention"][e] = active_sum[ended] / length
            res["ep_return"][e] = ret[ended].mean(axis=1)
            res["bound_exceeded"][e] = exceeded[ended]
            res["certified"][e] = coverable & ~uncertified[ended] & ~exceeded[ended]
            for k, acc in mean_sum.items():
                extra[k][e] = acc[ended] / length
            finished[e] = True
            k = min(len(ended), episodes - nxt)
            scene_ep[ended[k:]] = -1
            if k:
                start(ended[:k])
            if bar is not None:
                bar.update(ended.size)
    except KeyboardInterrupt:
        if not allow_partial:
            raise
        partial = True
    finally:
        if bar is not None:
            bar.close()
    # a partial run keeps the finished prefix: episodes still running when interrupted are
    # the long ones, and keeping later finished ones would bias the sample towards short
    # (e.g. colliding) episodes
    k = episodes if finished.all() else int(np.argmin(finished))
    keep = np.arange(k)
    if not keep.size:
        raise RuntimeError("interrupted before any episode finished")
    results = EpisodeResults(
        seed=seed + keep,
        collision=res["collision"][keep].astype(bool),
        violation=res["violation"][keep].astype(bool),
        success=res["success"][keep].astype(bool),
        truncated=res["truncated"][keep].astype(bool),
        min_distance=res["min_distance"][keep],
        length=res["length"][keep].astype(int),
        time_to_goal=res["time_to_goal"][keep],
        shield_intervention=res["shield_intervention"][keep],
        ep_return=res["ep_return"][keep],
        bound_exceeded=res["bound_exceeded"][keep].astype(bool),
        certified=res["certified"][keep].astype(bool),
        trajectories=[np.array(t) for t in trajectories],
        goals=goals,
        partial=partial,
        extra={k: v[keep] for k, v in extra.items()},
    )
    return results, used_design


def _rate(k: int, n: int) -> dict[str, Any]:
    lo, hi = clopper_pearson(k, n)
    return {"count": int(k), "rate": k / n, "ci95": [lo, hi]}


def certificate_split(res: EpisodeResults, which: np.ndarray) -> dict[str, Any]:
    """Collisions, Ω violations and successes of the episodes ``which`` (a mask), each with
    its exact Clopper–Pearson 95% interval; rates and intervals are ``None`` for no episode.
    """
    n = int(which.sum())
    out: dict[str, Any] = {"episodes": n}
    for name, flags in (("collision", res.collision), ("violation", res.violation),
                        ("success", res.success)):  # fmt: skip
        k = int((flags & which).sum())
        rate = _rate(k, n) if n else {"rate": None, "ci95": None}
        out[f"{name}s" if name != "success" else "successes"] = k
        out[f"{name}_rate"] = rate["rate"]
        out[f"{name}_rate_ci95"] = rate["ci95"]
    md = res.min_distance[which]
    out["min_distance_min"] = float(md.min()) if n else None
    return out


def summarize(res: EpisodeResults, *, r: float, r_star: float) -> dict[str, Any]:
    """The evaluation summary (see the module docstring)."""
    n = len(res.seed)
    md = res.min_distance
    ttg = res.time_to_goal[res.success]
    col, vio, suc, cert = (
        _rate(res.collision.sum(), n),
        _rate(res.violation.sum(), n),
        _rate(res.success.sum(), n),
        _rate(res.certified.sum(), n),
    )
    return {
        "episodes": n,
        "collisions": col["count"],
        "collision_rate": col["rate"],
        "collision_rate_ci95": col["ci95"],
        "violations": vio["count"],
        "violation_rate": vio["rate"],
        "violation_rate_ci95": vio["ci95"],
        "successes": suc["count"],
        "success_rate": suc["rate"],
        "success_rate_ci95": suc["ci95"],
        "truncations": int(res.truncated.sum()),
        "min_distance": {
            "mean": float(md.mean()),
            "min": float(md.min()),
            **{f"q{int(q * 100):02d}": float(np.quantile(md, q)) for q in (0.01, 0.05, 0.5, 0.95)},
        },
        "time_to_goal": {
            "n": int(ttg.size),
            "mean": float(ttg.mean()) if ttg.size else None,
            "median": float(np.median(ttg)) if ttg.size else None,
            "max": float(ttg.max()) if ttg.size else None,
        },
        "shield_intervention_rate": float(res.shield_intervention.mean()),
        # exactly rounded (math.fsum): independent of how the episodes were split or summed
        "mean_return": math.fsum(res.ep_return.tolist()) / n,
        # episodes in which a measurement exceeded its model's declared bound Δ_i: Theorem
        # 4.1's guarantee is void there, whatever "guarantee" says of the hypotheses
        "sensing_bound_exceeded_episodes": int(res.bound_exceeded.sum()),
        "violations_where_bounds_held": int((res.violation & ~res.bound_exceeded).sum()),
        # fully certified episodes (EpisodeResults.certified): the theorem's claim is made
        # for them alone; the rest are measured, never called guaranteed
        "certified_episodes": cert["count"],
        "certified_share": cert["rate"],
        "certified_share_ci95": cert["ci95"],
        "certified": certificate_split(res, res.certified),
        "uncertified": certificate_split(res, ~res.certified),
        "r": r,
        "r_star": r_star,
    }


def evaluate(
    *,
    policy: str = "goal",
    shield: bool = True,
    episodes: int = 1000,
    seed: int = 10_000,
    n_scenes: int = 256,
    error_scale: float = 1.0,
    shielded: Sequence[str] | None = None,
    record: int = 0,
    progress: bool = False,
    allow_partial: bool = False,
    trust_pickle: bool = False,
    crosstalk: float = 0.0,
    rule: str = "law",
    **env_kwargs: Any,
) -> tuple[dict[str, Any], EpisodeResults]:
    """Evaluate one configuration; returns ``(summary, per-episode results)``.

    The shield's design is always solved for the env at ``error_scale = 1``; other scales
    stress it with errors the design did not allow for (outside Theorem 4.1 when > 1).

    :param crosstalk: the share ρ of μ̄_i the design must tolerate from other neighbours
        while one is in conflict (``shields.design(crosstalk=)``, ``docs/n_agents.md``); an
        unshielded run counts Ω violations against that design's r too. The law's only
    :param rule: the shield: ``"law"`` (the paper's eqs. 2-5) or ``"crowd"`` (the crowd rule,
        ``docs/crowds.md``, designed by :func:`shields.crowd_design`); with ``"crowd"`` the
        radius violations count is its r_g, shielded or not
    :param env_kwargs: the env options (``n_agents``, ``scenario``, ``max_cycles``, ``R``, ...)
    """
    if "unshielded_agent" in env_kwargs:
        raise TypeError(
            "evaluate(unshielded_agent=...) is now shielded=: the names of the agents that "
            "apply the law, e.g. shielded=('agent_1',) leaves agent_0 unshielded"
        )
    if not (math.isfinite(error_scale) and error_scale >= 0):
        raise ValueError(f"error_scale must be finite and >= 0, got {error_scale}")
    check_rule_options(rule, crosstalk)
    base = make_config(**env_kwargs)
    design = None
    if shield and rule == "crowd":
        from shields.crowd import crowd_design

        design = crowd_design(base)
        r = design.r_g
    elif shield:
        from shields.shield import design_for

        design = design_for(base, **_design_options(crosstalk))
        r = design.r
    else:
        r = _reference_r(base, crosstalk, rule=rule)
    config = stress_config(base, error_scale)
    pol = load_policy(policy, config, seed, trust_pickle=trust_pickle)
    res, used = run_episodes(
        config,
        pol,
        episodes=episodes,
        seed=seed,
        shield=shield,
        design=design,
        shielded=shielded,
        n_scenes=n_scenes,
        record=record,
        r=r,
        progress=progress,
        allow_partial=allow_partial,
        rule=rule,
    )
    summary = summarize(res, r=r, r_star=config.r_star)
    summary["guarantee"] = guarantee_status(config, used, shielded)
    summary["partial"] = res.partial
    summary["seeds"] = [int(res.seed[0]), int(res.seed[-1])]
    summary["config"] = {
        "policy": policy,
        "shield": shield,
        "seed": seed,
        "error_scale": error_scale,
        "crosstalk": crosstalk,
        "rule": rule,
        "shielded": None if shielded is None else list(shielded),
        "delta_designed": list(base.delta),
        "delta_actual": list(config.delta),
        "env_options": {k: repr(v) for k, v in env_kwargs.items()},
        "design": None if used is None else used.to_dict(),
    }
    return summary, res


def guarantee_status(config: EnvConfig, design, shielded) -> dict[str, Any]:
    """Whether Theorem 4.1 (in its sampled-data form) covers the run: its hypotheses for this
    env and design. The claim "distance > r + ε throughout" then holds for the episodes with
    no measurement beyond its declared bound (``sensing_bound_exceeded_episodes``). For a
    :class:`shields.CrowdDesign`, the crowd rule's theorem (``docs/crowds.md``) and its claim
    "every pair's distance > r_g throughout"."""
    from shields.crowd import CrowdDesign

    claim = "true distance > r + eps at all times, in every episode with "
    if design is None:
        problems = ["no shield"]
    elif isinstance(design, CrowdDesign):
        problems = crowd_hypothesis_problems(config, design, shielded)
        claim = "every pair's true distance > r_g at all times, in every episode with "
    else:
        from shields.shield import hypothesis_problems

        problems = hypothesis_problems(config, design, shielded)
    return {
        "hypotheses_met": not problems,
        "problems": problems,
        "claim": claim + "sensing_bound_exceeded = 0" if not problems
        else "none (outside the theorem)",
    }  # fmt: skip


def crowd_hypothesis_problems(
    config: EnvConfig, design, shielded: Sequence[str] | None = None
) -> list[str]:
    """The hypotheses of the crowd rule's theorem (``docs/crowds.md``) that an env with
    ``config`` and the :class:`shields.CrowdDesign` ``design`` violates, as
    :func:`shields.crowd_controller` checks them: the design's own conditions and its
    primitives against the env's (:func:`shields.crowd.crowd_problems`: (H1), (H3), (H4)),
    and every agent running the rule. (H2), every measurement within Δ_i, is checked at run
    time (``sensing_bound_exceeded``); (H5), the starts, at reset; (H6) holds by the action
    map."""
    from shields.crowd import crowd_problems
    from shields.shield import shielded_flags

    out = crowd_problems(config, design)
    if not all(shielded_flags(config, shielded)):
        out.append("not every agent runs the rule; the guarantee needs all of them")
    return out


def check_rule_options(rule: str, crosstalk: float) -> None:
    """Refuse a ``--rule`` that is not one of :data:`train.cli.RULES`, and ``--crosstalk``
    with the crowd rule (the law's design option), each in one line naming the flag."""
    check_rule(rule)
    if rule == "crowd" and crosstalk:
        raise ValueError(f"--crosstalk {crosstalk:g} is the law's design option; the crowd "
                         "rule has none: drop it with --rule crowd")  # fmt: skip


def _design_options(crosstalk: float) -> dict[str, Any]:
    """``design_for``'s options for a crosstalk share (none at 0: the default design)."""
    if not (math.isfinite(crosstalk) and crosstalk >= 0):
        raise ValueError(f"crosstalk must be finite and >= 0, got {crosstalk}")
    return {"crosstalk": float(crosstalk)} if crosstalk else {}


def _reference_r(config: EnvConfig, crosstalk: float = 0.0, *, rule: str = "law") -> float:
    """Ω radius reported for unshielded runs: the r of the design the shield would use (the
    crowd rule's r_g with ``rule="crowd"``), so shielded and unshielded violations count the
    same region."""
    if rule == "crowd":
        from shields.crowd import crowd_design

        try:
            return crowd_design(config).r_g
        except ValueError:  # no feasible design for this env: report against config.r
            return config.r
    options = _design_options(crosstalk)
    try:
        from shields.shield import design_for

        return design_for(config, **options).r
    except ValueError:  # no feasible design for this env: report against config.r
        return config.r


# ---------------------------------------------------------------------- outputs
def write_csv(path: Path, res: EpisodeResults) -> None:
    """Per-episode results, atomically."""
    cols = ["seed", *PER_EPISODE]

    def write(fh) -> None:
        w = csv.writer(fh)
        w.writerow(cols)
        for i in range(len(res.seed)):
            w.writerow([_csv_value(getattr(res, c)[i]) for c in cols])

    atomic_write(path, write)


def _csv_value(v: Any) -> Any:
    if isinstance(v, (bool, np.bool_)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return "" if np.isnan(v) else f"{float(v):.6g}"
    return int(v)


#: what a run's violations are called in its tables, per shield rule (the radius they count)
VIOLATIONS = {"law": "Ω violations (≤ r)", "crowd": "r_g entries (≤ r_g)"}


def markdown_table(rows: dict[str, dict[str, Any]], *, violations: str = VIOLATIONS["law"]) -> str:
    """A markdown table, one row per named summary; ``violations`` heads the column of
    entries into the guaranteed radius (:data:`VIOLATIONS`)."""
    head = (
        f"| run | episodes | collisions (≤ r*) | rate [95% CI] | {violations} | "
        "success [95% CI] | min dist (min / q01 / mean) m | shield active |"
    )
    sep = "|" + "---|" * 8
    lines = [head, sep]
    for name, s in rows.items():
        lo, hi = s["collision_rate_ci95"]
        slo, shi = s["success_rate_ci95"]
        md = s["min_distance"]
        lines.append(
            f"| {name} | {s['episodes']} | {s['collisions']} | {s['collision_rate']:.3f} "
            f"[{lo:.3f}, {hi:.3f}] | {s['violations']} | {s['success_rate']:.3f} "
            f"[{slo:.3f}, {shi:.3f}] | {md['min']:.2f} / {md['q01']:.2f} / {md['mean']:.2f} | "
            f"{s['shield_intervention_rate']:.3f} |"
        )
    return "\n".join(lines) + "\n"


def _count_ci(k: int, n: int, ci: Sequence[float] | None) -> str:
    """``k/n rate [lo, hi]`` (``k/0`` alone for no episode)."""
    if not n or ci is None:
        return f"{k}/{n}"
    return f"{k}/{n} {k / n:.3f} [{ci[0]:.3f}, {ci[1]:.3f}]"


def certificate_table(
    rows: dict[str, dict[str, Any]], *, violations: str = VIOLATIONS["law"]
) -> str:
    """A markdown table of the certified split, one row per named summary: the share of
    fully certified episodes, then collisions and Ω violations (``violations``: the name of
    the entries into the guaranteed radius, :data:`VIOLATIONS`) among them and among the
    rest, each ``count/episodes rate [exact 95% interval]``."""
    v = violations.split(" (")[0]
    head = (
        f"| run | episodes | certified [95% CI] | collisions, certified | {v}, "
        f"certified | collisions, uncertified | {v}, uncertified |"
    )
    lines = [head, "|" + "---|" * 7]
    for name, s in rows.items():
        c, u = s["certified"], s["uncertified"]
        cells = [
            _count_ci(s["certified_episodes"], s["episodes"], s["certified_share_ci95"]),
            _count_ci(c["collisions"], c["episodes"], c["collision_rate_ci95"]),
            _count_ci(c["violations"], c["episodes"], c["violation_rate_ci95"]),
            _count_ci(u["collisions"], u["episodes"], u["collision_rate_ci95"]),
            _count_ci(u["violations"], u["episodes"], u["violation_rate_ci95"]),
        ]
        lines.append(f"| {name} | {s['episodes']} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def figure_min_distance(path: Path, runs: dict[str, np.ndarray], *, r: float, r_star: float):
    """Histogram of per-episode minimum distances with r and r* marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 3.8))
    hi = max(float(np.max(v)) for v in runs.values())
    bins = np.linspace(0, min(hi, 12.0), 60)
    for name, md in runs.items():
        ax.hist(np.clip(md, 0, bins[-1]), bins=bins, alpha=0.55, label=name)
    ax.axvline(r_star, color="k", lw=2, label=f"r* = {r_star:g} m (collision)")
    ax.axvline(r, color="tab:red", ls="--", lw=2, label=f"r = {r:.2f} m (Ω)")
    ax.set(xlabel="minimum distance over the episode [m]", ylabel="episodes")
    ax.legend(fontsize=8)
    fig.tight_layout()
    atomic_savefig(fig, path)


def figure_trajectories(
    path: Path,
    res: EpisodeResults,
    *,
    r: float,
    title: str,
    r_bar: Sequence[float] | None = None,
    dt: float | None = None,
):
    """A few recorded episodes' paths (:func:`train.figures.plot_trajectories`): starts,
    goals, Ω and W_i at the closest approach, axes in metres, one shared legend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from train.figures import closest_approach, plot_trajectories

    k = len(res.trajectories)
    if k == 0:
        raise ValueError("no trajectories recorded (record > 0)")
    cols = min(k, 3)
    rows = math.ceil(k / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4 * cols, 4 * rows + 0.6), squeeze=False)
    handles = []
    for e, traj in enumerate(res.trajectories):
        ax = axes[e // cols][e % cols]
        goals = res.goals[e] if e < len(res.goals) and res.goals[e].size else None
        handles = plot_trajectories(ax, traj, goals=goals, r=r, r_bar=r_bar, dt=dt, legend=False)
        step, _, _, d = closest_approach(traj)
        when = f" at t = {step * dt:.2f} s" if dt else ""
        ax.set_title(f"episode {e}: min {d:.2f} m{when}", fontsize=9)
    for e in range(k, rows * cols):
        axes[e // cols][e % cols].axis("off")
    fig.legend(handles=handles, loc="lower center", ncol=4, fontsize=8)
    fig.suptitle(title)
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    atomic_savefig(fig, path)


def record_video(
    path: Path,
    *,
    policy: str = "goal",
    shield: bool = True,
    seed: int = 10_000,
    error_scale: float = 1.0,
    shielded: Sequence[str] | None = None,
    trust_pickle: bool = False,
    crosstalk: float = 0.0,
    rule: str = "law",
    **env_kwargs: Any,
):
    """Record the evaluation's first episode (seed ``seed``) as an mp4, with the same env,
    design, rule, shielded agents and policy as :func:`evaluate` (bit-identical to its
    episode 0).
    """
    from colav_env import colav_v0
    from colav_env.render import record_episode

    base = make_config(**env_kwargs)
    config = stress_config(base, error_scale)
    pol = load_policy(policy, config, seed, trust_pickle=trust_pickle)
    env = colav_v0.parallel_env(render_mode="rgb_array", config=config)
    check_rule_options(rule, crosstalk)
    if shield and rule == "crowd":
        import warnings

        from shields import CrowdShield, crowd_design

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # outside the theorem is evaluate's note
            env = CrowdShield(env, crowd_design(base), strict=False, shielded=shielded)
    elif shield:
        import warnings

        from shields import AvoidanceShield
        from shields.shield import design_for

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # outside the theorem is evaluate's note
            design = design_for(base, **_design_options(crosstalk))
            env = AvoidanceShield(env, design, strict=False, shielded=shielded)
    try:
        return record_episode(env, pol, path, seed=seed)
    finally:
        env.close()


#: the panels of :func:`figure_error_sweep` by default: (summary key, what it counts)
SWEEP_PANELS = (("collision_rate", "collision (≤ r*)"), ("violation_rate", "Ω violation (≤ r)"))


def figure_error_sweep(path: Path, sweep: dict[str, list[tuple[float, dict[str, Any]]]],
                       panels: Sequence[tuple[str, str]] = SWEEP_PANELS) -> None:  # fmt: skip
    """One panel per (key, label) of ``panels``: that rate (with its 95% CI) of every run of
    ``sweep`` against the sensing-error scale; a point marked ``not_applicable`` is left out."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(panels), figsize=(5 * len(panels), 3.8), squeeze=False)
    for name, pts in sweep.items():
        pts = [p for p in pts if "not_applicable" not in p[1]]
        if not pts:
            continue
        x = np.array([p[0] for p in pts])
        for ax, (key, _) in zip(axes[0], panels, strict=True):
            y = np.array([p[1][key] for p in pts])
            ci = np.array([p[1][key + "_ci95"] for p in pts])
            ax.errorbar(x, y, yerr=[y - ci[:, 0], ci[:, 1] - y], marker="o", capsize=3, label=name)
    for ax, (_, what) in zip(axes[0], panels, strict=True):
        ax.axvline(1.0, color="gray", ls=":", lw=1)
        ax.set(xlabel="sensing error / designed Δ", ylabel=f"{what} rate", ylim=(-0.02, 1.02))
        ax.legend(fontsize=8)
    fig.tight_layout()
    atomic_savefig(fig, path)


# ---------------------------------------------------------------------- CLI
def run_label(
    policy: str,
    *,
    shield: bool,
    error_scale: float = 1.0,
    shielded: Sequence[str] | None = None,
    scenario: str = "random",
    max_cycles: int = 300,
    seed: int = 10_000,
    default_seed: int = 10_000,
    n_agents: int = 2,
    R: float | None = None,
    crosstalk: float = 0.0,
    rule: str = "law",
    obstacles: str | None = None,
) -> str:
    """A run's name, carrying every option that changes the run (defaults left out)."""
    parts = [policy, "shielded" if shield else "unshielded"]
    if rule != "law":  # unshielded, the rule still sets the radius violations count
        parts.append(f"({rule} rule)" if shield else f"(r_g of the {rule} rule)")
    every = {f"agent_{i}" for i in range(n_agents)}
    if shield and shielded is not None and set(shielded) != every:
        parts.append(f"(shielded: {', '.join(shielded) or 'none'})")
    if n_agents != 2:
        parts.append(f"N = {n_agents}")
    if error_scale != 1.0:
        parts.append(f"errors {error_scale:g}×Δ")
    if scenario != "random":
        parts.append(f"scenario {scenario}")
    if max_cycles != 300:
        parts.append(f"max_cycles {max_cycles}")
    if seed != default_seed:
        parts.append(f"seed {seed}")
    if R is not None:
        parts.append(f"R {R:g} m")
    if shield and crosstalk:
        parts.append(f"crosstalk {crosstalk:g}")
    if obstacles is not None:
        parts.append(f"obstacles {obstacles}")
    return " ".join(parts)


@dataclass(frozen=True)
class Args(RayArgs, EnvArgs):
    """Command-line arguments of ``python -m train.evaluate`` (each field is a ``--flag``; the
    env's from :class:`train.env_args.EnvArgs`)."""

    policy: str = "goal"
    """random, goal, aggressive, or a train.ppo run directory (policy.safetensors); see
    --trust-pickle for SB3 .zip and RLlib checkpoints"""
    trust_pickle: bool = False
    """allow pickled policies (an SB3 .zip with vecnormalize.pkl, an RLlib checkpoint):
    loading them runs any code they hold, so only for files from a trusted source"""
    shield: bool = True
    """evaluate behind the avoidance shield"""
    episodes: int = 1000
    """number of episodes"""
    seed: int = 10_000
    """episode e uses seed + e"""
    n_scenes: int = 256
    """episodes run in parallel"""
    crosstalk: float = 0.0
    """the crosstalk share rho the shield's design must tolerate (shields.design(crosstalk=),
    docs/n_agents.md); 0: the default minimax design. The law's only: refused with --rule
    crowd"""
    rule: str = "law"
    """the shield's rule: law (the paper's eqs. 2-5) or crowd (the crowd rule for any N,
    docs/crowds.md); with crowd, violations count entries into its r_g (shield on or off) and
    the certified split uses its certificate"""
    error_scale: float = 1.0
    """multiply every sensing error (design kept for scale 1)"""
    shielded: tuple[str, ...] | None = None
    """the agents that apply the avoidance law (None: all of them); ``--shielded agent_1`` leaves
    agent_0 without it (Remark 4.2)"""
    json: Path | None = None
    """write the summary JSON here"""
    csv: Path | None = None
    """write per-episode results here"""
    md: Path | None = None
    """write a markdown table here"""
    figures: Path | None = None
    """directory for the figures"""
    video: Path | None = None
    """record the first episode as an mp4 here"""
    progress: bool = True
    """show a progress bar"""


def main(argv: list[str] | None = None) -> int:
    from train.cli import Interrupts, dataclass_parser, parse_into
    from train.ray_cluster import Evaluation, maybe_ray

    p = dataclass_parser(Args, prog="python -m train.evaluate", description=__doc__.split("\n")[0])
    a = parse_into(Args, p, argv)

    def work():
        if a.episodes < 1 or a.n_scenes < 1:
            raise ValueError("--episodes and --n-scenes must be >= 1")
        check_rule_options(a.rule, a.crosstalk)
        return maybe_ray(
            Evaluation.of(sys.modules[__name__]),  # this module's functions, run on Ray
            a.ray,  # None: the plain local evaluate(), no Ray at all
            chunks=a.ray_chunks,
            policy=a.policy,
            shield=a.shield,
            episodes=a.episodes,
            seed=a.seed,
            n_scenes=a.n_scenes,
            error_scale=a.error_scale,
            shielded=a.shielded,
            record=6 if a.figures else 0,
            progress=a.progress,
            allow_partial=True,  # SIGINT/SIGTERM: keep the finished episodes
            trust_pickle=a.trust_pickle,
            crosstalk=a.crosstalk,
            rule=a.rule,
            **a.env_options(),
        )

    with Interrupts() as stop:
        out, code = stop.run("train.evaluate", work)
        if code is not None:
            return code
        summary, res = out
        # a second signal while writing cannot leave a half-written file: each is atomic
        name = run_label(a.policy, shield=a.shield, error_scale=a.error_scale,
                         shielded=a.shielded, scenario=a.scenario,
                         max_cycles=a.max_cycles, seed=a.seed, n_agents=a.n_agents,
                         R=a.R, crosstalk=a.crosstalk, rule=a.rule,
                         obstacles=a.obstacles)  # fmt: skip
        if summary["partial"]:
            lo, hi = summary["seeds"]
            print(f"train.evaluate: {stop.name or 'interrupted'}: PARTIAL, {summary['episodes']} "
                  f"of {a.episodes} episodes (seeds {lo}…{hi})", file=sys.stderr)  # fmt: skip
            name += " (partial)"
        violations = VIOLATIONS[a.rule]
        table = markdown_table({name: summary}, violations=violations)
        if a.shield:  # which episodes the theorem's claim covers, and what the rest did
            table += "\n" + certificate_table({name: summary}, violations=violations)
        print(table, end="")
        if a.json:
            atomic_write_json(a.json, summary)
        if a.csv:
            write_csv(a.csv, res)
        if a.md:
            atomic_write_text(a.md, table)
        if a.figures:
            figure_min_distance(
                a.figures / "min_distance.png",
                {name: res.min_distance},
                r=summary["r"],
                r_star=summary["r_star"],
            )
            design = summary["config"]["design"]
            figure_trajectories(a.figures / "trajectories.png", res, r=summary["r"], title=name,
                                r_bar=None if design is None else design.get("r_bar"),
                                dt=make_config(max_cycles=a.max_cycles).dt)  # fmt: skip
        if a.video:
            video = record_video(a.video, policy=a.policy, shield=a.shield, seed=a.seed,
                                 error_scale=a.error_scale, shielded=a.shielded,
                                 trust_pickle=a.trust_pickle, crosstalk=a.crosstalk,
                                 rule=a.rule, **a.env_options())  # fmt: skip
            print(f"wrote {video.path} ({video.frames} frames, {video.steps} steps)")
    return stop.exit_code() if summary["partial"] else 0


if __name__ == "__main__":
    raise SystemExit(main())
