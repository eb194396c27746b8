"""Matplotlib drawing shared by the result figures: one episode's trajectories with a legend.

:func:`plot_trajectories` draws on an ``Axes`` it is given (it creates no figure and saves
nothing), so a caller lays out as many episodes as it likes and keeps its own file output.
The picture uses the regions of the paper's Fig. 1 as :mod:`colav_env.render` draws them:
around an agent, the Avoidance Region Ω (radius r) is a bold circle and the Conflict Region
W_i (radius r̄_i) a thin one. A circle of radius ρ centred on agent i shows where the other
agent must not be (the regions are sets of relative positions). Colours are
:data:`colav_env.render.AGENT_COLORS`. Axes are in metres.

Example::

    fig, ax = plt.subplots()
    handles = plot_trajectories(ax, traj, goals=goals, r=2.33, r_bar=(3.81, 3.88), dt=0.05)
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from colav_env.render import AGENT_COLORS

__all__ = ["agent_color", "closest_approach", "plot_trajectories"]

OMEGA_LW = 2.2  # line width of Ω circles [pt]
W_LW = 0.9  # line width of W_i circles [pt]
PATH_LW = 1.3  # line width of the paths [pt]
NEUTRAL = "0.3"  # grey of the legend's shape-only entries


def agent_color(i: int) -> tuple[float, float, float]:
    """Agent i's colour as matplotlib RGB in [0, 1] (the renderer's ``AGENT_COLORS``)."""
    return tuple(c / 255 for c in AGENT_COLORS[i % len(AGENT_COLORS)])


def _checked_traj(traj: Any) -> np.ndarray:
    try:
        arr = np.array(traj, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(
            f"plot_trajectories traj must be a numeric (T, N, n) array [m]: {exc}"
        ) from exc
    if arr.ndim != 3 or arr.shape[0] < 1 or arr.shape[1] < 2 or arr.shape[2] < 1:
        raise ValueError(
            "plot_trajectories traj must have shape (T, N, n) with T >= 1 samples and N >= 2 "
            f"agents, got shape {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise ValueError(
            f"plot_trajectories traj must be finite, got {arr[tuple(bad)]} at "
            f"(t, agent, axis) = {tuple(int(x) for x in bad)}"
        )
    return arr


def closest_approach(traj: np.ndarray) -> tuple[int, int, int, float]:
    """The sample and pair of the smallest distance between any two agents.

    :param traj: (T, N, n) positions [m]
    :return: ``(k, i, j, d)``: sample index k, agents i < j, distance d [m] (first
        occurrence in (k, i, j) order on ties)
    """
    traj = _checked_traj(traj)
    n_agents = traj.shape[1]
    i_idx, j_idx = np.triu_indices(n_agents, k=1)
    d = np.linalg.norm(traj[:, i_idx] - traj[:, j_idx], axis=-1)  # (T, pairs)
    k, p = np.unravel_index(int(np.argmin(d)), d.shape)
    return int(k), int(i_idx[p]), int(j_idx[p]), float(d[k, p])


def _plane(q: np.ndarray) -> np.ndarray:
    """(..., n) -> (..., 2): the first two axes; n == 1 is drawn at y = 0."""
    if q.shape[-1] >= 2:
        return q[..., :2]
    return np.concatenate([q, np.zeros_like(q)], axis=-1)


def _radius(name: str, value: Any) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"plot_trajectories {name} must be a radius [m], got {value!r}") from exc
    if not (math.isfinite(x) and x > 0.0):
        raise ValueError(f"plot_trajectories {name} must be a finite radius > 0 [m], got {x}")
    return x


def plot_trajectories(
    ax: Any,
    traj: Any,
    *,
    goals: Any | None,
    r: float,
    r_bar: Sequence[float] | np.ndarray | None = None,
    dt: float | None = None,
    legend: bool = True,
    legend_kwargs: dict[str, Any] | None = None,
    obstacles: Sequence[Any] = (),
) -> list[Any]:
    """Draw one episode's paths on ``ax``, with Ω and W_i at the closest approach.

    Drawn: each agent's path (line, its colour), start (filled dot), goal (cross), and its
    position at the closest approach (small dot); the two closest agents joined by a dotted
    black line, each with Ω (bold circle, radius r) and, when ``r_bar`` is given, its W_i
    (thin circle, radius r̄_i) around it. The closest approach is the smallest distance
    between any two agents over the samples of ``traj`` (policy-step samples: the minimum
    over physics substeps an env reports can be smaller). Axes are labelled in metres and
    drawn with equal aspect; ``n >= 3`` shows the first two axes, ``n == 1`` the one axis
    at y = 0.

    :param ax: a matplotlib ``Axes``.
    :param traj: (T, N, n) positions [m], sample k at time k·dt, T >= 1, N >= 2.
    :param goals: (N, n) goals [m], or None when they were not recorded (then no goal is
        drawn and the legend has no goal entry).
    :param r: avoidance radius r [m] (Ω), > 0.
    :param r_bar: (N,) conflict radii r̄_i [m] (W_i), or None (an unshielded run has none).
    :param dt: time between samples [s], > 0: the closest approach's label gains its time.
    :param legend: draw the legend on ``ax``, its closest-approach entry carrying this
        episode's distance and time. With False nothing is added to ``ax``'s legend and the
        returned handles are episode-independent (labels name only r and r̄_i), for one
        ``fig.legend(handles=...)`` shared by many panels; :func:`closest_approach` gives
        the numbers for a panel title.
    :param obstacles: static obstacles drawn as filled grey discs:
        :class:`colav_env.topology.Obstacle` or ``(centre, radius)`` pairs.
    :param legend_kwargs: extra keywords for ``ax.legend``; the default puts it outside the
        axes, right of them, so it never hides a start or a goal (``fontsize=7``,
        ``loc="upper left"``, ``bbox_to_anchor=(1.02, 1)``; lay the figure out with
        ``constrained_layout`` or ``tight_layout`` to make room).
    :return: the legend handles (matplotlib artists with labels), in legend order.
    """
    from matplotlib.lines import Line2D
    from matplotlib.patches import Circle

    q = _checked_traj(traj)
    n_steps, n_agents, n_dof = q.shape
    r = _radius("r", r)
    g = None
    if goals is not None:
        g = np.array(goals, dtype=np.float64)
        if g.shape != (n_agents, n_dof) or not np.all(np.isfinite(g)):
            raise ValueError(
                f"plot_trajectories goals must be a finite (N, n) = ({n_agents}, {n_dof}) array "
                f"[m] (or None), got shape {g.shape}: {g.tolist()}"
            )
    rb = None
    if r_bar is not None:
        rb = np.array(r_bar, dtype=np.float64)
        if rb.shape != (n_agents,) or not np.all(np.isfinite(rb) & (rb > 0.0)):
            raise ValueError(
                f"plot_trajectories r_bar must be (N,) = ({n_agents},) finite radii > 0 [m] "
                f"(or None), got {rb.tolist()}"
            )
    if dt is not None:
        dt = float(dt)
        if not (math.isfinite(dt) and dt > 0.0):
            raise ValueError(f"plot_trajectories dt must be finite and > 0 [s], got {dt}")

    k, i0, j0, d_min = closest_approach(q)
    xy = _plane(q)
    from colav_env.topology import as_obstacles

    shown = as_obstacles(list(obstacles))
    for ob in shown:
        c = _plane(np.asarray(ob.centre, dtype=np.float64)[None])[0]
        ax.add_patch(Circle(c, ob.radius, color="0.55", alpha=0.6, lw=0, zorder=1))
    goal_xy = None if g is None else _plane(g)
    colors = [agent_color(i) for i in range(n_agents)]
    handles: list[Any] = []
    for i in range(n_agents):
        c = colors[i]
        (path,) = ax.plot(xy[:, i, 0], xy[:, i, 1], color=c, lw=PATH_LW, label=f"agent_{i}")
        handles.append(path)
        ax.plot(*xy[0, i], "o", color=c, ms=7, mec="k", mew=0.6, zorder=4)
        if goal_xy is not None:
            ax.plot(*goal_xy[i], "x", color=c, ms=9, mew=2.2, zorder=4)
        ax.plot(*xy[k, i], "o", color=c, ms=4, zorder=5)
    for i in (i0, j0):
        ax.add_patch(Circle(xy[k, i], r, fill=False, color=colors[i], lw=OMEGA_LW, zorder=3))
        if rb is not None:
            ax.add_patch(Circle(xy[k, i], rb[i], fill=False, color=colors[i], lw=W_LW, zorder=3))
    pair = xy[k, [i0, j0]]
    ax.plot(pair[:, 0], pair[:, 1], ":", color="k", lw=1.2, zorder=5)

    when = f" at t = {k * dt:.2f} s" if dt is not None else f" (sample {k})"
    # a legend on ax describes this episode; handles for a legend shared by many panels
    # must not carry one episode's numbers
    closest_label = f"closest approach: {d_min:.2f} m{when}" if legend else "closest approach"
    handles.append(
        Line2D([], [], color=NEUTRAL, marker="o", ms=7, mec="k", mew=0.6, ls="none", label="start")
    )
    if goal_xy is not None:
        handles.append(
            Line2D([], [], color=NEUTRAL, marker="x", ms=9, mew=2.2, ls="none", label="goal")
        )
    if shown:
        handles.append(
            Line2D(
                [], [], color="0.55", alpha=0.6, marker="o", ms=10, ls="none", label="obstacle"
            )  # fmt: skip
        )
    handles.append(
        Line2D(
            [],
            [],
            color="k",
            ls=":",
            lw=1.2,
            marker="o",
            ms=4,
            label=closest_label,
        )  # fmt: skip
    )
    handles.append(
        Line2D([], [], color=NEUTRAL, lw=OMEGA_LW, label=f"Ω at closest approach (r = {r:.2f} m)")
    )
    if rb is not None:
        shown = ", ".join(f"{rb[i]:.2f}" for i in (i0, j0))
        handles.append(
            Line2D(
                [],
                [],
                color=NEUTRAL,
                lw=W_LW,
                label=f"$W_i$ at closest approach ($\\bar r_i$ = {shown} m)",
            )  # fmt: skip
        )

    if n_dof == 2:
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
    elif n_dof == 1:
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m] (1 DOF: y = 0)")
    else:
        ax.set_xlabel("$q_1$ [m] (first two of n axes)")
        ax.set_ylabel("$q_2$ [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    if legend:
        where = {"loc": "upper left", "bbox_to_anchor": (1.02, 1.0), "borderaxespad": 0.0}
        ax.legend(handles=handles, **{"fontsize": 7, **where, **(legend_kwargs or {})})
    return handles
