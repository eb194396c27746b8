"""Reproduce the paper's Sec. V example (Figs. 4 and 5) through the public API.

Two 2-DOF double integrators swap places head-on: q_1(0) = -q_2(0) = (-8, -8) m, goals
swapped, at rest. Both run the Sec. V objective (saturated proportional control, K_p = 8 1/s²,
erratum fixed) behind :class:`shields.AvoidanceShield`; agent 1 sees agent 2 0.3 s late,
agent 2 sees agent 1 0.2 s late plus uniform noise in a 0.5 m disc minus ξ = (0.2, 0) m,
so Δ = (1.5, 1.5) m. The paper's claims: the agents never enter Ω (distance ≤ r = 2.33 m),
they decelerate in the conflict region, slide past each other and reach their goals; the
noise is what breaks the symmetry (the noise-free swap is safe but stalls, ``docs/paper.md``).

Writes into ``--out``:

- ``fig4_trajectories.png``: the motion in t ∈ [0, 2.4] s and [2.4, 20] s, a mark every
  0.15 s, the regions Ω (bold), W_i (thin) and D_i (dashed) at the end of each interval;
- ``fig5_distance.png``: the distance between the agents, Ω shaded, r* and the conflict
  radii r̄_i marked (each series its own colour and line style), and a zoom on the closest
  approach where r̄_1 and r̄_2 are told apart;
- ``summary.json``: per noise seed and physics substep size, the minimum distance (over every
  substep) and its time, the goal errors at t = 20 s, when both agents reached their goals,
  whether Ω was entered; the noise-free run; the design used;
- ``paper.gif``: the first seed's episode, as the env renders it.

Run ``python -m train.reproduce_paper --help``. The default run takes ~25 s
(one core).
"""

from __future__ import annotations

import dataclasses
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402

import shields  # noqa: E402
from colav_env import EnvConfig, colav_v0, paper, sensing  # noqa: E402
from colav_env.atomic import atomic_savefig, atomic_write_json  # noqa: E402
from colav_env.render import AGENT_COLORS, save_gif  # noqa: E402
from train.cli import dataclass_parser, parse_into  # noqa: E402
from train.policies import goal_policy  # noqa: E402

__all__ = [
    "Args",
    "Episode",
    "fig4_figure",
    "fig5_figure",
    "make_design",
    "simulate",
    "summarise",
    "main",
]

# ---- Sec. V constants (the paper's numbers, not options: colav_env.paper) ------------------
MAX_CYCLES = paper.HORIZON  # policy steps of dt = 0.05 s: the paper's 20 s horizon
KP = paper.KP  # K_p [1/s²]
MU_BAR = paper.MU_BAR  # μ̄_i = μ_i / 2 [m/s²]
PAPER = {  # what Sec. V reports, for the summary
    "r": paper.R_AVOID,
    "theta": list(paper.THETA),
    "r_bar": list(paper.R_BAR),
    "eps": paper.EPS,
    "claim": "Omega is never entered; the agents decelerate in the conflict region, "
    "oscillate toward opposite sides and then reach their goals",
}
FIG4_SPLIT = 2.4  # [s], the boundary between Fig. 4's two panels
FIG4_MARK = 0.15  # [s] between marks in Fig. 4
OMEGA_COLOR = "#cc5500"  # the paper's dark orange Ω band
# "Reached the goal" uses the env's own success test (within 0.5 m, slower than 0.5 m/s).
GOAL_TOL = EnvConfig.goal_tolerance
SPEED_TOL = EnvConfig.speed_tolerance
# The env ends an episode once both agents are at their goals; the paper plots the full 20 s,
# so the runs pass terminate_on_success=False and the arrival time is read off the record.
STALL_SPEED = 0.05  # [m/s]: slower than this at t = 20 s without arriving counts as stalled


@dataclass(frozen=True)
class Args:
    """Command-line arguments (``python -m train.reproduce_paper --help``)."""

    out: str | None = None
    """output directory for fig4_trajectories.png, fig5_distance.png, summary.json, paper.gif
    (None: results/paper, or results/paper_optimal with --design optimal, so the two designs'
    results do not overwrite each other)"""
    design: Literal["paper", "optimal"] = "paper"
    """'paper': the paper's design, r = 2.33 m with theta rounded up to 0.01 rad (theta =
    (0.63, 0.66) rad, r_bar = (3.81, 3.88) m); 'optimal': the solver's own optimum for this
    env (what AvoidanceShield(env, design=None) solves)"""
    seeds: tuple[int, ...] = (0, 1, 2, 3, 4)
    """noise seeds for the summary; the figures and the GIF show the first"""
    substeps: tuple[int, ...] = (10, 50)
    """physics substeps per 0.05 s policy step (10 = 5 ms, 50 = 1 ms); figures use the first"""
    gif: bool = True
    """write paper.gif (disable with --no-gif)"""
    gif_every: int = 2
    """policy steps between GIF frames"""

    def __post_init__(self) -> None:
        if self.design not in ("paper", "optimal"):
            raise ValueError(f"--design must be 'paper' or 'optimal', got {self.design!r}")
        if self.out is None:
            default = "results/paper" if self.design == "paper" else "results/paper_optimal"
            object.__setattr__(self, "out", default)
        for name in ("seeds", "substeps"):
            vals = getattr(self, name)
            if not vals:
                raise ValueError(f"--{name} needs at least one value")
            if len(set(vals)) != len(vals):
                raise ValueError(f"--{name} has duplicates: {list(vals)}")
        if min(self.seeds) < 0:
            raise ValueError(f"--seeds must be >= 0 (numpy seeds), got {list(self.seeds)}")
        if min(self.substeps) < 1:
            raise ValueError(f"--substeps must be >= 1, got {list(self.substeps)}")
        if self.gif_every < 1:
            raise ValueError(f"--gif-every must be >= 1, got {self.gif_every}")
        if Path(self.out).exists() and not Path(self.out).is_dir():
            raise ValueError(f"--out {self.out!r} exists and is not a directory")


# ---- simulation ----------------------------------------------------------------------------


def make_design(which: str) -> shields.Design:
    """The shield design: ``"paper"`` (r = 2.33 m, θ rounded up to 0.01 rad as the paper
    reports it) or ``"optimal"`` (the solver's minimax optimum for the Sec. V env, i.e. what
    ``AvoidanceShield(env, design=None)`` would solve). Returned explicitly so every run —
    including the noise-free one, whose own Δ is 0 — uses the same shield."""
    if which == "paper":
        return shields.design(
            mu=paper.MU,
            eta=paper.ETA,
            delta=paper.DELTA,
            R=paper.R,
            r_star=paper.R_STAR,
            eps=paper.EPS,
            r=paper.R_AVOID,
            theta_step=0.01,  # the paper reports θ to 0.01 rad
        )
    if which == "optimal":
        return shields.design_for(colav_v0.parallel_env(scenario="paper"))
    raise ValueError(f"design must be 'paper' or 'optimal', got {which!r}")


@dataclass
class Episode:
    """One recorded run. T policy steps; arrays index time k = 0 (reset) … T.

    :param seed: the noise seed
    :param substeps: physics substeps per policy step
    :param dt: policy step [s]
    :param t: (T+1,) times k·dt [s]
    :param q: (T+1, 2, 2) true positions [m]
    :param v: (T+1, 2, 2) true velocities [m/s]
    :param goal: (2, 2) goals [m]
    :param R: (2,) detection radii R_i [m]
    :param distance: (T+1,) true distance at each policy step [m]
    :param min_distance: (T+1,) ``info["min_distance"]``: running minimum over every
        physics substep so far [m]
    :param frames: rendered RGB frames (empty unless requested)
    """

    seed: int
    substeps: int
    dt: float
    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    goal: np.ndarray
    R: np.ndarray
    distance: np.ndarray
    min_distance: np.ndarray
    frames: list[np.ndarray]

    @property
    def goal_error(self) -> np.ndarray:
        """(T+1, 2) distance of each agent to its goal [m]."""
        return np.linalg.norm(self.goal[None] - self.q, axis=-1)

    @property
    def goal_time(self) -> float | None:
        """First time both agents are within GOAL_TOL of their goals and slower than
        SPEED_TOL (the env's success test) [s], or None if that never happens."""
        speed = np.linalg.norm(self.v, axis=-1)
        ok = ((self.goal_error <= GOAL_TOL) & (speed <= SPEED_TOL)).all(axis=1)
        return float(self.t[np.argmax(ok)]) if ok.any() else None

    @property
    def min_time(self) -> float:
        """End of the policy step in which the overall minimum distance occurred [s]
        (the minimum itself is over substeps; this time has the resolution dt)."""
        return float(self.t[np.argmax(self.min_distance <= self.min_distance[-1])])


def simulate(
    seed: int,
    design: shields.Design,
    *,
    substeps: int = 10,
    exact: bool = False,
    render_every: int = 0,
) -> Episode:
    """Run Sec. V for 20 s behind the shield with the goal policy, recording every step.

    :param seed: seed of the env's Generator (the sensing noise)
    :param design: the shield design
    :param substeps: physics substeps per 0.05 s policy step
    :param exact: noise-free sensing (``Exact`` for both agents) instead of the paper's
    :param render_every: render an RGB frame every this many steps (0: none)
    """
    kwargs: dict[str, Any] = dict(
        scenario="paper",
        max_cycles=MAX_CYCLES,
        substeps=substeps,
        terminate_on_success=False,
    )
    if exact:
        kwargs["sensing"] = (sensing.Exact(), sensing.Exact())
    base = colav_v0.parallel_env(render_mode="rgb_array" if render_every else None, **kwargs)
    # The paper's design is continuous-time (hold 0) and no hold > 0 is covered by its
    # certificate (docs/sampled_data.md): it runs outside the sampled-data theorem, and
    # episode_record says so ("certified_at_this_hold"). Any other design is strict.
    strict = not (design.hold == 0.0 and design.covers_hold(base.unwrapped.config.hold))
    if not strict:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            env = shields.AvoidanceShield(base, design, strict=False)
    else:
        env = shields.AvoidanceShield(base, design)
    core = env.unwrapped.core
    obs, infos = env.reset(seed=seed)
    q, v = [core.q[0].copy()], [core.v[0].copy()]
    dist = [infos["agent_0"]["distance"]]
    mind = [infos["agent_0"]["min_distance"]]
    frames = [env.unwrapped.render()] if render_every else []
    k = 0
    while env.agents:
        actions = {a: goal_policy(obs[a], kp=KP, mu_bar=MU_BAR) for a in env.agents}
        obs, _, _, _, infos = env.step(actions)  # a collision would end it early
        k += 1
        q.append(core.q[0].copy())
        v.append(core.v[0].copy())
        dist.append(infos["agent_0"]["distance"])
        mind.append(infos["agent_0"]["min_distance"])
        if render_every and k % render_every == 0:
            frames.append(env.unwrapped.render())
    dt = env.unwrapped.dt
    env.close()
    return Episode(
        seed=seed,
        substeps=substeps,
        dt=dt,
        t=np.round(np.arange(len(q)) * dt, 9),  # k·dt without float noise
        q=np.array(q),
        v=np.array(v),
        goal=core.goal[0].copy(),
        R=core.R.copy(),
        distance=np.array(dist),
        min_distance=np.array(mind),
        frames=frames,
    )


def episode_record(ep: Episode, design: shields.Design) -> dict[str, Any]:
    """The JSON row of one episode."""
    speed = np.linalg.norm(ep.v[-1], axis=-1)
    return {
        "seed": ep.seed,
        "substeps": ep.substeps,
        "substep_s": ep.dt / ep.substeps,
        "certified_at_this_hold": not design.covers_hold(ep.dt / ep.substeps),
        "duration_s": float(ep.t[-1]),
        "min_distance": float(ep.min_distance[-1]),
        "min_distance_time": ep.min_time,
        "entered_omega": bool(ep.min_distance[-1] <= design.r),
        "collision": bool(ep.min_distance[-1] <= design.r_star),
        "final_distance": float(ep.distance[-1]),
        "final_goal_error": [float(x) for x in ep.goal_error[-1]],
        "final_speed": [float(x) for x in speed],
        "goal_time": ep.goal_time,
        "max_off_diagonal": float(np.max(np.abs(ep.q[..., 0] - ep.q[..., 1]))),
    }


def summarise(runs: Sequence[Episode], noise_free: Episode, design: shields.Design, args: Args):
    """The summary.json content."""
    rows = [episode_record(ep, design) for ep in runs]
    nf = episode_record(noise_free, design)
    # Stalled: never reaches the goals and has come to rest (a deadlock, not a slow arrival).
    nf["stalled"] = nf["goal_time"] is None and max(nf["final_speed"]) <= STALL_SPEED
    nf["final_positions"] = noise_free.q[-1].tolist()
    return {
        "paper": PAPER,
        "setup": {
            "scenario": "paper",
            "dt": runs[0].dt,
            "max_cycles": MAX_CYCLES,
            "kp": KP,
            "mu_bar": list(MU_BAR),
            "design_choice": args.design,
            "goal_tolerance": GOAL_TOL,
            "speed_tolerance": SPEED_TOL,
            "stall_speed": STALL_SPEED,
            "seeds": list(args.seeds),
            "substeps": list(args.substeps),
        },
        "design": design.to_dict(),
        "runs": rows,
        "all_outside_omega": all(not r["entered_omega"] for r in rows),
        "all_reached_goals": all(r["goal_time"] is not None for r in rows),
        "noise_free": nf,
    }


# ---- figures ---------------------------------------------------------------------------------


def _color(i: int) -> tuple[float, float, float]:
    return tuple(c / 255 for c in AGENT_COLORS[i])


def _step(ep: Episode, t: float) -> int:
    return min(int(round(t / ep.dt)), len(ep.t) - 1)


def _closest(ep: Episode) -> int:
    """Index k of the policy step in which the overall minimum distance occurred."""
    return int(np.argmax(ep.min_distance <= ep.min_distance[-1]))


def fig4_figure(ep: Episode, design: shields.Design):
    """Fig. 4 as a matplotlib figure (see :func:`fig4_trajectories`)."""
    split, end, mark = _step(ep, FIG4_SPLIT), len(ep.t) - 1, _step(ep, FIG4_MARK)
    k_min = _closest(ep)
    fig, axes = plt.subplots(1, 2, figsize=(12, 6.6), constrained_layout=True)
    for ax, (k0, k1) in zip(axes, [(0, split), (split, end)], strict=True):
        for i in range(2):
            c = _color(i)
            ax.plot(*ep.q[k0 : k1 + 1, i].T, color=c, lw=0.8, alpha=0.5)
            ax.plot(*ep.q[k0 : k1 + 1 : mark, i].T, "o", color=c, ms=3.5, mfc="none", mew=0.9)
            ax.plot(*ep.q[k0, i], "o", color=tuple(0.55 * x for x in c), ms=8)
            ax.plot(*ep.goal[i], "x", color=c, ms=9, mew=2)
            centre = ep.q[k1, i]
            ax.plot(*centre, "o", color=c, ms=5)
            for radius, style, lw in (
                (design.r, "-", 2.4),
                (design.r_bar[i], "-", 0.9),
                (ep.R[i], "--", 0.9),
            ):
                ax.add_patch(
                    plt.Circle(centre, radius, fill=False, color=c, ls=style, lw=lw, alpha=0.9)
                )
        if k0 <= k_min <= k1:  # the closest approach, in the panel whose interval holds it
            pair = ep.q[k_min]
            ax.plot(pair[:, 0], pair[:, 1], ":", color="k", lw=1.4, zorder=5)
            ax.plot(pair[:, 0], pair[:, 1], "D", color="k", ms=5, ls="none", zorder=5)
        ax.set_title(f"t ∈ [{ep.t[k0]:.1f} s, {ep.t[k1]:.1f} s]")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_aspect("equal")
        ax.set_xlim(-13.5, 13.5)
        ax.set_ylim(-13.5, 13.5)
        ax.grid(alpha=0.3)
    grey = "0.3"
    handles = [
        Line2D([], [], color=_color(i), marker="o", mfc="none", ls="-", lw=0.8,
               label=f"agent {i + 1} (agent_{i}), a mark every {FIG4_MARK} s")
        for i in range(2)
    ] + [
        Line2D([], [], color=grey, marker="o", ls="none", ms=8, label="start of interval"),
        Line2D([], [], color=grey, marker="o", ls="none", ms=5,
               label="end of interval (regions drawn there)"),
        Line2D([], [], color=grey, marker="x", ls="none", mew=2, label="goal"),
        Line2D([], [], color="k", marker="D", ms=5, ls=":", lw=1.4,
               label=f"closest approach: {float(ep.min_distance[-1]):.2f} m at "
               f"t ≈ {ep.min_time:.2f} s"),
        Line2D([], [], color=grey, lw=2.4, label=f"Ω (r = {design.r:.2f} m)"),
        Line2D([], [], color=grey, lw=0.9,
               label=f"$W_i$ ($\\bar r_i$ = {design.r_bar[0]:.2f}, {design.r_bar[1]:.2f} m)"),
        Line2D([], [], color=grey, lw=0.9, ls="--", label=f"$D_i$ ($R_i$ = {ep.R[0]:g} m)"),
    ]  # fmt: skip
    axes[0].legend(handles=handles, loc="upper left", fontsize=8, framealpha=0.92)
    fig.suptitle(
        f"Sec. V example (seed {ep.seed}, {ep.substeps} substeps): Ω, $W_i$, $D_i$ around each "
        "agent at the end of each interval"
    )
    return fig


def fig4_trajectories(ep: Episode, design: shields.Design, path: Path) -> None:
    """Fig. 4: both agents' motion in [0, 2.4] s and [2.4, 20] s, a mark every 0.15 s, the
    start of each interval a dark dot, Ω (bold), W_i (thin), D_i (dashed) around each agent
    at the end of the interval, and the closest approach (both agents' positions in the
    policy step of the minimum distance, joined by a dotted line). Legend, axes in metres."""
    _save(fig4_figure(ep, design), path)


FIG5_ZOOM_HALF_WIDTH = 0.5  # [s] either side of the closest approach in Fig. 5's zoom panel


def _level_styles(design: shields.Design) -> list[tuple[float, dict[str, Any]]]:
    """Fig. 5's horizontal lines: (level [m], Line2D style and label). Each has its own
    (colour, line style) pair, so W_1 and W_2 stay apart even where they overlap."""
    styles: list[tuple[float, dict[str, Any]]] = [
        (design.r_star, dict(color="k", ls="-.", lw=1.0,
                             label=f"r* = {design.r_star:.3f} m (antitarget)")),
    ]  # fmt: skip
    for i, ls in ((0, "--"), (1, ":")):  # W_1 dashed, W_2 dotted
        styles.append((design.r_bar[i], dict(
            color=_color(i), ls=ls, lw=1.6,
            label=f"$\\bar{{r}}_{i + 1}$ = {design.r_bar[i]:.3f} m ($W_{i + 1}$)",
        )))  # fmt: skip
    return styles


def _label_levels(ax, levels: Sequence[tuple[float, dict[str, Any]]], x: float) -> list:
    """Direct labels for horizontal lines at ``x`` (data), right-aligned: each above its line,
    except where two lines are closer than a text line on screen: then the lower one's label
    goes below it and the upper one's above, so both stay readable. Returns the Text objects."""
    ax.figure.canvas.draw()  # the limits and the layout are final: pixel gaps are real
    to_px = ax.transData.transform
    ys = sorted((float(to_px((x, y))[1]), k) for k, (y, _) in enumerate(levels))
    text_px = 1.35 * 7.5 * ax.figure.dpi / 72.0  # one line of 7.5 pt text
    below = set()
    for (y_lo, k_lo), (y_hi, _) in zip(ys, ys[1:], strict=False):
        if y_hi - y_lo < text_px:
            below.add(k_lo)
    texts = []
    for k, (y, style) in enumerate(levels):
        under = k in below
        texts.append(ax.annotate(
            style["label"], (x, y), xytext=(-3, -2 if under else 2), textcoords="offset points",
            ha="right", va="top" if under else "bottom", fontsize=7.5, color=style["color"],
            bbox=dict(boxstyle="square,pad=0.1", fc="white", ec="none", alpha=0.8),
        ))  # fmt: skip
    return texts


def fig5_figure(ep: Episode, design: shields.Design):
    """Fig. 5 as a matplotlib figure (see :func:`fig5_distance`).

    Left: the whole run. Right: a zoom on the closest approach, where the conflict radii
    r̄_1 and r̄_2 (a few hundredths of a metre apart, one line at the full scale) and the
    minimum distance are pixels apart. Every series has its own (colour, line style) and a
    label with its value; the r̄_i lines carry direct labels in both panels."""
    fig, (ax, zoom) = plt.subplots(
        1, 2, figsize=(11, 4.8), width_ratios=[2.7, 1], constrained_layout=True
    )
    d_min, t_min = float(ep.min_distance[-1]), ep.min_time
    levels = _level_styles(design)
    closest = f"closest approach (over substeps): {d_min:.3f} m at t ≈ {t_min:.2f} s"
    for a in (ax, zoom):
        a.axhspan(0, design.r, color=OMEGA_COLOR, alpha=0.85, lw=0,
                  label=f"Ω: distance ≤ r = {design.r:.3f} m")  # fmt: skip
        for y, style in levels:
            a.axhline(y, **style)
        a.plot(ep.t, ep.distance, color="k", lw=1.4, ls="-",
               label=f"‖q₁ − q₂‖, every {ep.dt:g} s")  # fmt: skip
        a.plot([t_min], [d_min], marker="o", ls="none", color="tab:red", ms=6,
               label=closest)  # fmt: skip
        a.grid(alpha=0.3)
        a.set_xlabel("t [s]")
    ax.annotate(
        f"closest approach: {d_min:.3f} m at t ≈ {t_min:.2f} s",
        (t_min, d_min),
        xytext=(t_min + 2.0, d_min + 5.0),
        arrowprops={"arrowstyle": "->", "color": "tab:red"},
        color="tab:red",
    )
    ax.set_xlim(0, ep.t[-1])
    ax.set_ylim(0, 1.45 * float(ep.distance.max()))
    ax.set_ylabel("distance between the agents [m]")
    ax.set_title(f"Distance between the agents (seed {ep.seed}, {ep.substeps} substeps)")
    ax.legend(loc="upper center", ncol=3, fontsize=8, framealpha=0.92)

    # the zoom: the closest approach and the conflict radii, with room for their labels
    near = [d_min, *design.r_bar]
    span = max(max(near) - min(near), 0.05)
    z_lo, z_hi = min(near) - 0.8 * span, max(near) + 1.0 * span
    t0, t1 = (
        max(0.0, t_min - FIG5_ZOOM_HALF_WIDTH),
        min(float(ep.t[-1]), t_min + FIG5_ZOOM_HALF_WIDTH),
    )
    zoom.set_xlim(t0, t1)
    zoom.set_ylim(z_lo, z_hi)
    zoom.set_ylabel("distance [m]")
    zoom.set_title("zoom on the closest approach\n(outlined at left)", fontsize=9)
    # the zoomed window, outlined in the full view (no connectors: they would cross the data)
    ax.add_patch(plt.Rectangle((t0, z_lo), t1 - t0, z_hi - z_lo, fill=False, ec="0.3", lw=0.8))
    w_levels = levels[1:]  # the r̄_i; r* is far below both panels' region of interest
    _label_levels(ax, w_levels, x=0.99 * float(ep.t[-1]))
    _label_levels(zoom, w_levels, x=t1 - 0.01 * (t1 - t0))
    return fig


def fig5_distance(ep: Episode, design: shields.Design, path: Path) -> None:
    """Fig. 5: the distance between the agents vs time, Ω = [0, r] shaded, r* and the
    conflict radii r̄_i (W_i) marked, the minimum (over substeps) annotated; a second panel
    zooms on the closest approach, where r̄_1 and r̄_2 are apart."""
    _save(fig5_figure(ep, design), path)


# ---- output ----------------------------------------------------------------------------------


def _save(fig, path: Path) -> None:
    atomic_savefig(fig, path)


def print_table(summary: dict[str, Any]) -> None:
    """A short readable table of the runs and the noise-free case."""
    d = summary["design"]
    print(
        f"design ({summary['setup']['design_choice']}): r = {d['r']:.3f} m, theta = "
        f"({d['theta'][0]:.4f}, {d['theta'][1]:.4f}) rad, r_bar = ({d['r_bar'][0]:.3f}, "
        f"{d['r_bar'][1]:.3f}) m   [paper: r = {PAPER['r']}, theta = {tuple(PAPER['theta'])}, "
        f"r_bar = {tuple(PAPER['r_bar'])}]"
    )
    head = (
        f"{'seed':>4} {'substep':>8} {'min dist':>9} {'at t':>6} {'in Omega':>8} "
        f"{'goals at':>8} {'goal err @20 s [m]':>19}"
    )
    print(head)
    print("-" * len(head))

    def row(name: str, r: dict[str, Any]) -> None:
        goal = "never" if r["goal_time"] is None else f"{r['goal_time']:.2f} s"
        err = ", ".join(f"{e:.3g}" for e in r["final_goal_error"])
        print(
            f"{name:>4} {1000 * r['substep_s']:>6.0f}ms {r['min_distance']:>7.3f} m "
            f"{r['min_distance_time']:>5.2f}s {('yes' if r['entered_omega'] else 'no'):>8} "
            f"{goal:>8} {err:>19}"
        )

    for r in summary["runs"]:
        row(str(r["seed"]), r)
    nf = summary["noise_free"]
    row("none", nf)
    print(
        f"noise-free swap: {'stalls' if nf['stalled'] else 'does not stall'} "
        f"(final positions {np.round(nf['final_positions'], 2).tolist()} m, speeds "
        f"{np.round(nf['final_speed'], 4).tolist()} m/s)"
    )


# ---- command line ----------------------------------------------------------------------------


def parse_args(argv: Sequence[str] | None = None) -> Args:
    """Parse the command line into :class:`Args` (argparse exits with status 2 on error)."""
    p = dataclass_parser(
        Args,
        prog="python -m train.reproduce_paper",
        description=__doc__,
    )
    return parse_into(Args, p, argv)


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    """Run everything and write the outputs; returns the summary."""
    args = parse_args(argv)
    start = time.perf_counter()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    design = make_design(args.design)
    print(f"args: {dataclasses.asdict(args)}")

    runs = []
    for substeps in args.substeps:
        for seed in args.seeds:
            first = seed == args.seeds[0] and substeps == args.substeps[0]
            render_every = args.gif_every if (first and args.gif) else 0
            runs.append(simulate(seed, design, substeps=substeps, render_every=render_every))
    noise_free = simulate(args.seeds[0], design, substeps=args.substeps[0], exact=True)

    shown = runs[0]
    fig4_trajectories(shown, design, out / "fig4_trajectories.png")
    fig5_distance(shown, design, out / "fig5_distance.png")
    if args.gif:
        save_gif(shown.frames, out / "paper.gif", fps=1.0 / (args.gif_every * shown.dt))
    summary = summarise(runs, noise_free, design, args)
    atomic_write_json(out / "summary.json", summary)

    print_table(summary)
    written = ["fig4_trajectories.png", "fig5_distance.png", "summary.json"]
    written += ["paper.gif"] if args.gif else []
    print(
        f"wrote {', '.join(str(out / f) for f in written)} in {time.perf_counter() - start:.1f} s"
    )
    return summary


if __name__ == "__main__":
    main()
