"""The outputs of an evaluation: the per-episode CSV (:func:`write_csv`, columns
:data:`train.runner.PER_EPISODE`), the markdown tables of summaries (:func:`markdown_table`,
:func:`certificate_table`; :data:`VIOLATIONS` names the violations column per shield rule), the
figures (:func:`figure_min_distance`, :func:`figure_trajectories`, :func:`figure_error_sweep`)
and the video of an evaluation's first episode (:func:`record_video`). Every file is written
atomically (:mod:`colav_env.atomic`); matplotlib and the renderer are imported only when a
figure or a video is made.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from colav_env.atomic import atomic_savefig, atomic_write
from colav_env.config import make_config
from train.policy_loading import load_policy
from train.runner import (
    PER_EPISODE,
    EpisodeResults,
    check_rule_options,
    design_options,
    stress_config,
)

__all__ = [
    "SWEEP_PANELS",
    "VIOLATIONS",
    "certificate_table",
    "figure_error_sweep",
    "figure_min_distance",
    "figure_trajectories",
    "markdown_table",
    "record_video",
    "write_csv",
]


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
    obstacles: Sequence = (),
):
    """A few recorded episodes' paths (:func:`train.figures.plot_trajectories`): starts,
    goals, the static obstacles, Ω and W_i at the closest approach, axes in metres, one
    shared legend."""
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
        handles = plot_trajectories(ax, traj, goals=goals, r=r, r_bar=r_bar, dt=dt, legend=False,
                                    obstacles=obstacles)  # fmt: skip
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
    design, rule, shielded agents and policy as :func:`train.evaluate.evaluate`
    (bit-identical to its episode 0).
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
            design = design_for(base, **design_options(crosstalk))
            env = AvoidanceShield(env, design, strict=False, shielded=shielded)
    try:
        return record_episode(env, pol, path, seed=seed)
    finally:
        env.close()


#: the panels of :func:`figure_error_sweep` by default: (summary key, what it counts)
SWEEP_PANELS = (("collision_rate", "collision (≤ r*)"), ("violation_rate", "Ω violation (≤ r)"))


#: (marker, line style) of the i-th series of a figure with several: no two alike, so a
#: series drawn over another (equal rates) still shows
SERIES_STYLES = tuple(zip("osD^vPX*", ("-", "--", "-.", ":") * 2, strict=True))
#: the horizontal offset between neighbouring series of the error sweep, as a share of the
#: smallest gap between scales (coincident points side by side, not on top of each other)
DODGE = 0.06


def figure_error_sweep(path: Path, sweep: dict[str, list[tuple[float, dict[str, Any]]]],
                       panels: Sequence[tuple[str, str]] = SWEEP_PANELS, *,
                       title: str | None = None) -> None:  # fmt: skip
    """One panel per (key, label) of ``panels``: that rate (with its 95% CI) of every run of
    ``sweep`` against the sensing-error scale; a point marked ``not_applicable`` is left out.
    Each series has its own marker and line style (:data:`SERIES_STYLES`) and is shifted
    sideways by a small, labelled offset (:data:`DODGE`), so equal rates stay visible;
    ``title`` says what was swept (e.g. the policy and sensing)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(panels), figsize=(5 * len(panels), 3.8), squeeze=False)
    scales = sorted({p[0] for pts in sweep.values() for p in pts})
    gap = min(np.diff(scales)) if len(scales) > 1 else 1.0
    names = [name for name, pts in sweep.items() if any("not_applicable" not in p[1] for p in pts)]
    for i, name in enumerate(names):
        pts = [p for p in sweep[name] if "not_applicable" not in p[1]]
        shift = (i - (len(names) - 1) / 2) * DODGE * gap
        x = np.array([p[0] for p in pts]) + shift
        marker, ls = SERIES_STYLES[i % len(SERIES_STYLES)]
        for ax, (key, _) in zip(axes[0], panels, strict=True):
            y = np.array([p[1][key] for p in pts])
            ci = np.array([p[1][key + "_ci95"] for p in pts])
            ax.errorbar(x, y, yerr=[y - ci[:, 0], ci[:, 1] - y], marker=marker, ls=ls,
                        capsize=3, label=name, color=f"C{i}")  # fmt: skip
    for ax, (_, what) in zip(axes[0], panels, strict=True):
        ax.axvline(1.0, color="gray", ls=":", lw=1)
        ax.set(xlabel="sensing error / designed Δ (series offset sideways for legibility)",
               ylabel=f"{what} rate", ylim=(-0.02, 1.02))  # fmt: skip
        if names:
            ax.legend(fontsize=8)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    atomic_savefig(fig, path)
