"""Safety layers head to head under the same bounded sensing errors: no shield, the paper's
avoidance law, the three CBF-QP filters and a PPO-Lagrangian policy with no filter.

    python -m train.compare_shields --episodes 1000 --seed 10000 --json OUT/compare.json \\
        --md OUT/compare.md --figures OUT/figures [--model ppo=PATH ...] [--lagrangian PATH]

Rows: shield ∈ {none, avoidance, cbf, cbf_privileged, cbf_robust} × sensing ∈ {exact,
paper (Sec. V: delay + noise + bias), adversary (``TangentAdversary`` at the paper's full
Δ = 1.5 m)} × policy ∈ {goal, aggressive, every ``--model``}, plus the ``--lagrangian``
policy unshielded. Every row runs the same episodes (episode e seeded ``seed + e``) on the
batched core (:func:`train.evaluate.run_episodes`) and reports:

- collisions (≤ r*) and Ω violations (≤ r, the avoidance design's r for that sensing, the
  same Ω for every shield) with exact Clopper–Pearson 95% intervals, the success rate and the
  time to goal, the minimum-distance statistics;
- ``intervention``: the mean over substeps of ‖u − (u^o − k q̇)‖/μ̄_i, how far the layer moved
  the control from the env's own (0 for no shield);
- ``infeasible``: the share of substeps a CBF's fallback ran (its constraints and the input
  bound had no common point); ``outside_barrier`` (JSON only): the share of substeps a CBF
  started outside its safe set (some h_ij < 0 on its measurement);
- ``hypotheses_hold``: for the avoidance law, whether Theorem 4.1's hypotheses hold for the
  row (its design covers the row's sensing and hold, every agent shielded);
- ``us_per_agent_substep``: the whole step's cost per agent-substep with the layer, timed in
  this run on one batch, beside the unshielded step's (``filter_us`` is the difference).

Figures: Ω violations and success against the sensing-error scale (0.5–3 × Δ, paper
sensing, goal policy) per shield, and one trajectory panel per shield on the paper's
head-on swap (its Sec. V sensing, goal policy).
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from colav_env import make_config
from colav_env.atomic import atomic_savefig, atomic_write_json, atomic_write_text
from colav_env.config import EnvConfig
from colav_env.controller import Controller
from colav_env.core import BatchedCore
from colav_env.sensing import Exact, TangentAdversary
from shields.cbf import VARIANTS, cbf_controller
from shields.shield import checked_controller, design_for, hypothesis_problems
from train import evaluate as ev
from train.cli import dataclass_parser, parse_into

__all__ = ["SHIELDS", "SENSINGS", "Args", "compare", "main", "controller_for", "sensing_config"]

SHIELDS = ("none", "avoidance", *VARIANTS)
SENSINGS = ("exact", "paper", "adversary")
#: the controller infos averaged per episode (when the layer reports them); a layer without
#: one gets 0 for the first two (no shield moves nothing, the law has no fallback) and
#: ``None`` for ``outside_barrier`` (a CBF's share of substeps with some h_ij < 0)
MEANS = ("intervention", "infeasible", "outside_barrier")
_ZERO_IF_ABSENT = ("intervention", "infeasible")


def sensing_config(base: EnvConfig, sensing: str) -> EnvConfig:
    """``base`` with the named sensing: ``exact``, ``paper`` (the default Sec. V models) or
    ``adversary`` (a tangent adversary at Δ = 1.5 m, the paper's Δ, for every agent)."""
    if sensing == "paper":
        return base
    if sensing == "exact":
        return make_config(base, sensing=Exact())
    if sensing == "adversary":
        return make_config(base, sensing=TangentAdversary(1.5))
    raise ValueError(f"unknown sensing {sensing!r}; choose one of {SENSINGS}")


def controller_for(shield: str, config: EnvConfig, design_config: EnvConfig | None = None):
    """(controller or ``None``, whether Theorem 4.1's hypotheses hold or ``None``) of a
    shield for ``config``; the avoidance law's design is solved for ``design_config``
    (default ``config``: a stress run keeps the design of the unstressed sensing)."""
    if shield == "none":
        return None, None
    if shield == "avoidance":
        d = design_for(design_config or config)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # recorded as hypotheses_hold instead
            _, ctl = checked_controller(config, d, strict=False)
        return ctl, not hypothesis_problems(config, d)
    if shield in VARIANTS:
        return cbf_controller(config, variant=shield), None
    raise ValueError(f"unknown shield {shield!r}; choose one of {SHIELDS}")


def step_cost(config: EnvConfig, controller: Controller | None, *, scenes: int = 256,
              steps: int = 40) -> float:  # fmt: skip
    """Microseconds per agent-substep of the whole step with ``controller`` (best of three
    timings of ``steps`` steps on ``scenes`` scenes, compiled beforehand), goal policy."""
    core = BatchedCore(config, scenes, controller)
    core.seed(list(range(scenes)))
    core.reset_scenes(range(scenes))
    pol = ev.load_policy("goal", config, 0)
    core.step(pol(core.observations()))  # compile / load outside the timing
    best = math.inf
    for _ in range(3):
        t0 = time.perf_counter()
        for _ in range(steps):
            core.step(pol(core.observations()))
        best = min(best, time.perf_counter() - t0)
    return best * 1e6 / (steps * scenes * config.n_agents * config.substeps)


def _row(res: ev.EpisodeResults, *, r: float, r_star: float) -> dict[str, Any]:
    out = ev.summarize(res, r=r, r_star=r_star)
    for key in MEANS:
        vals = res.extra.get(key)
        if vals is not None:
            out[key] = float(np.mean(vals))
        else:
            out[key] = 0.0 if key in _ZERO_IF_ABSENT else None
    return out


def compare(
    *,
    episodes: int,
    seed: int,
    models: dict[str, str] | None = None,
    lagrangian: str | None = None,
    shields: Sequence[str] = SHIELDS,
    sensings: Sequence[str] = SENSINGS,
    policies: Sequence[str] = ("goal", "aggressive"),
    trust_pickle: bool = False,
    n_scenes: int = 256,
    **env_kwargs: Any,
) -> list[dict[str, Any]]:
    """Every row of the comparison (module docstring), in order."""
    base = make_config(**env_kwargs)
    pols = dict.fromkeys(policies) | dict(models or {})
    rows = []
    for sensing in sensings:
        config = sensing_config(base, sensing)
        r = design_for(config).r  # Ω of this sensing: the same for every shield
        cost = {"none": step_cost(config, None)}
        for shield in shields:
            ctl, hyp = controller_for(shield, config)
            if shield not in cost:
                cost[shield] = step_cost(config, ctl)
            for pname, spec in pols.items():
                pol = ev.load_policy(spec or pname, config, seed, trust_pickle=trust_pickle)
                res, _ = ev.run_episodes(config, pol, episodes=episodes, seed=seed,
                                         shield=False, controller=ctl, r=r,
                                         info_means=MEANS, n_scenes=n_scenes)  # fmt: skip
                rows.append(_labelled(res, shield, sensing, pname, hyp, r, config, cost))
        if lagrangian:
            pol = ev.load_policy(lagrangian, config, seed, trust_pickle=trust_pickle)
            res, _ = ev.run_episodes(config, pol, episodes=episodes, seed=seed, shield=False,
                                     r=r, info_means=MEANS, n_scenes=n_scenes)  # fmt: skip
            rows.append(_labelled(res, "none", sensing, "ppo_lagrangian", None, r, config, cost))
    return rows


def _labelled(res, shield, sensing, policy, hyp, r, config, cost) -> dict[str, Any]:
    row = {"shield": shield, "sensing": sensing, "policy": policy, "hypotheses_hold": hyp}
    row |= _row(res, r=r, r_star=config.r_star)
    row["us_per_agent_substep"] = cost[shield]
    row["filter_us"] = cost[shield] - cost["none"]
    return row


# ---------------------------------------------------------------------- tables, figures
def _ci(k: int, ci: Sequence[float]) -> str:
    return f"{k} [{100 * ci[0]:.2f}, {100 * ci[1]:.2f}]%"


def markdown(rows: list[dict[str, Any]]) -> str:
    """The comparison as a markdown table (counts with their 95% intervals)."""
    head = ("| shield | sensing | policy | episodes | collisions [95% CI] | Ω violations [95% CI] "
            "| success | time to goal [s] | intervention | infeasible | min distance [m] "
            "| µs/agent-substep (filter) |")  # fmt: skip
    lines = [head, "|" + "---|" * 12]
    for w in rows:
        ttg = w["time_to_goal"]["mean"]
        hyp = "" if w["hypotheses_hold"] is None else (" ✓" if w["hypotheses_hold"] else " ✗")
        lines.append(
            f"| {w['shield']}{hyp} | {w['sensing']} | {w['policy']} | {w['episodes']} "
            f"| {_ci(w['collisions'], w['collision_rate_ci95'])} "
            f"| {_ci(w['violations'], w['violation_rate_ci95'])} "
            f"| {100 * w['success_rate']:.1f}% | {'–' if ttg is None else f'{ttg:.2f}'} "
            f"| {w['intervention']:.3f} | {100 * w['infeasible']:.2f}% "
            f"| {w['min_distance']['min']:.2f} (q05 {w['min_distance']['q05']:.2f}) "
            f"| {w['us_per_agent_substep']:.3f} ({w['filter_us']:+.3f}) |"
        )
    lines.append("")
    lines.append("✓/✗: Theorem 4.1's hypotheses hold / fail for the avoidance row.")
    radii = {w["sensing"]: w["r"] for w in rows}
    lines.append(
        "Ω is the avoidance design's for each sensing, the same for every shield: "
        + ", ".join(f"r = {r:.3f} m ({s})" for s, r in radii.items())
        + f"; collisions are within r* = {rows[0]['r_star']:g} m."
        if rows
        else ""
    )
    return "\n".join(lines) + "\n"


def error_sweep(*, episodes: int, seed: int, scales: Sequence[float], shields: Sequence[str],
                **env_kwargs: Any) -> dict[str, list[tuple[float, dict[str, Any]]]]:  # fmt: skip
    """Each shield at every sensing-error scale (paper sensing, goal policy), with Ω and the
    avoidance design of the unscaled sensing. A shield that cannot be built at a scale
    (``cbf_robust``'s D_s + Δ_i reaching R_i) gets ``{"not_applicable": why}`` there."""
    base = make_config(**env_kwargs)
    r = design_for(base).r
    out: dict[str, list[tuple[float, dict[str, Any]]]] = {s: [] for s in shields}
    for scale in scales:
        config = ev.stress_config(base, scale)
        for shield in shields:
            try:
                ctl, _ = controller_for(shield, config, design_config=base)
            except ValueError as exc:
                out[shield].append((scale, {"not_applicable": str(exc)}))
                continue
            pol = ev.load_policy("goal", config, seed)
            res, _ = ev.run_episodes(config, pol, episodes=episodes, seed=seed, shield=False,
                                     controller=ctl, r=r, info_means=MEANS)  # fmt: skip
            out[shield].append((scale, _row(res, r=r, r_star=config.r_star)))
    return out


#: the panels of the error-scale figure: Ω violations and success
SWEEP_PANELS = (("violation_rate", "Ω violation (≤ r)"), ("success_rate", "success"))


def figure_head_on(path: Path, shields: Sequence[str], *, seed: int, **env_kwargs: Any) -> None:
    """One panel per shield: the paper's head-on swap (Sec. V starts and sensing: delay,
    noise and bias), goal policy, with Ω of the avoidance design for that sensing."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from train.figures import plot_trajectories

    env_kwargs = {"scenario": "paper", "terminate_on_success": False} | env_kwargs
    config = make_config(**env_kwargs)
    d = design_for(config)
    fig, axes = plt.subplots(1, len(shields), figsize=(3.6 * len(shields), 4.2), squeeze=False)
    handles = []
    for ax, shield in zip(axes[0], shields, strict=True):
        ctl, _ = controller_for(shield, config)
        pol = ev.load_policy("goal", config, seed)
        res, _ = ev.run_episodes(config, pol, episodes=1, seed=seed, shield=False,
                                 controller=ctl, r=d.r, record=1, n_scenes=1)  # fmt: skip
        handles = plot_trajectories(ax, res.trajectories[0], goals=res.goals[0], r=d.r,
                                    dt=config.dt, legend=False)  # fmt: skip
        entered = " (enters Ω)" if res.min_distance[0] <= d.r else ""
        ax.set_title(f"{shield}: min {res.min_distance[0]:.2f} m{entered}", fontsize=9)
    fig.legend(handles=handles, loc="lower center", ncol=4, fontsize=8)
    fig.suptitle("the paper's head-on swap, its sensing (delay + noise + bias), goal policy")
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    atomic_savefig(fig, path)


# ---------------------------------------------------------------------- CLI
@dataclass(frozen=True)
class Args:
    """Command-line arguments of ``python -m train.compare_shields``."""

    episodes: int = 1000
    """episodes per row"""
    seed: int = 10_000
    """episode e of every row is seeded seed + e"""
    json: str = "results/compare_shields.json"
    """where the rows go (JSON)"""
    md: str | None = None
    """also write the markdown table here"""
    figures: str | None = None
    """also draw the error-scale sweep and the head-on panels into this directory"""
    model: tuple[str, ...] = ()
    """trained policies as NAME=PATH (safetensors/npz/pt; .zip needs --trust-pickle)"""
    lagrangian: str | None = None
    """a PPO-Lagrangian policy (train.ppo --lagrangian) run unshielded under every sensing"""
    sweep_episodes: int = 200
    """episodes per point of the error-scale sweep (with --figures)"""
    sweep_scales: tuple[float, ...] = (0.5, 1.0, 1.5, 2.0, 3.0)
    """sensing-error scales of the sweep, relative to the designed Δ"""
    max_cycles: int = 300
    """policy steps per episode"""
    trust_pickle: bool = False
    """allow loading pickled (SB3 .zip) models, which can run code"""

    def __post_init__(self) -> None:
        for name in ("episodes", "sweep_episodes", "max_cycles"):
            if getattr(self, name) < 1:
                raise ValueError(
                    f"--{name.replace('_', '-')} must be >= 1, got {getattr(self, name)}"
                )
        for spec in self.model:
            if "=" not in spec or not spec.split("=", 1)[0]:
                raise ValueError(f"--model takes NAME=PATH, got {spec!r}")


def main(argv: list[str] | None = None) -> int:
    p = dataclass_parser(Args, prog="python -m train.compare_shields",
                         description=__doc__.split("\n")[0])  # fmt: skip
    args = parse_into(Args, p, argv)
    models = dict(spec.split("=", 1) for spec in args.model)
    t0 = time.perf_counter()
    rows = compare(episodes=args.episodes, seed=args.seed, models=models,
                   lagrangian=args.lagrangian, trust_pickle=args.trust_pickle,
                   max_cycles=args.max_cycles)  # fmt: skip
    out: dict[str, Any] = {"rows": rows, "episodes": args.episodes, "seed": args.seed}
    table = markdown(rows)
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    atomic_write_json(Path(args.json), out | {"wall_s": time.perf_counter() - t0})
    if args.md:  # the rows are saved before the figures: a failing figure loses none
        atomic_write_text(Path(args.md), table)
    if args.figures:
        fig_dir = Path(args.figures)
        fig_dir.mkdir(parents=True, exist_ok=True)
        sweep = error_sweep(episodes=args.sweep_episodes, seed=args.seed,
                            scales=args.sweep_scales, shields=SHIELDS,
                            max_cycles=args.max_cycles)  # fmt: skip
        ev.figure_error_sweep(fig_dir / "compare_error_sweep.png", sweep, SWEEP_PANELS)
        figure_head_on(fig_dir / "compare_head_on.png", SHIELDS, seed=args.seed)
        out["sweep"] = {k: [[s, v] for s, v in pts] for k, pts in sweep.items()}
    out["wall_s"] = time.perf_counter() - t0
    atomic_write_json(Path(args.json), out)
    print(table)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
