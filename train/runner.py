"""The episode runner of :mod:`train.evaluate`: :func:`run_episodes` runs a policy on the
batched core (:class:`colav_env.core.BatchedCore`), ``n_scenes`` episodes at a time, behind
the shield's law, the crowd rule, another controller or none, and returns the per-episode
arrays (:class:`EpisodeResults`, columns :data:`PER_EPISODE`) with the design used; episode e
is seeded ``seed + e``, so results never depend on how many scenes run at once. Beside it the
run's setup: :func:`stress_config` (every sensing error scaled), :func:`check_rule_options`
and :func:`design_options` (the shield's options) and :func:`crowd_hypothesis_problems` (which
of the crowd rule's hypotheses a run violates, for the certified count).
"""

from __future__ import annotations

import dataclasses
import math
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from colav_env.config import EnvConfig
from colav_env.controller import Controller
from colav_env.core import BatchedCore
from colav_env.sensing import Scaled
from train.cli import check_rule

__all__ = [
    "PER_EPISODE",
    "EpisodeResults",
    "check_rule_options",
    "crowd_hypothesis_problems",
    "design_options",
    "run_episodes",
    "stress_config",
]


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
    #: within r* (collision) or r (violation) of another agent or of an obstacle's surface
    collision: np.ndarray
    violation: np.ndarray
    success: np.ndarray
    truncated: np.ndarray
    #: the exact smallest distance between two agents (obstacles: ``collision``)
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
            # a contact with a static obstacle's surface is a collision too (1e300: none)
            closest = np.minimum(md, core.min_obs[ended].min(axis=1))
            res["collision"][e] = closest <= config.r_star
            res["violation"][e] = closest <= r_omega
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


def design_options(crosstalk: float) -> dict[str, Any]:
    """``design_for``'s options for a crosstalk share (none at 0: the default design)."""
    if not (math.isfinite(crosstalk) and crosstalk >= 0):
        raise ValueError(f"crosstalk must be finite and >= 0, got {crosstalk}")
    return {"crosstalk": float(crosstalk)} if crosstalk else {}
