"""Drawing of a colav scene: RGB frames, a live viewer, animated GIFs and MP4 videos.
No physics here.

The picture follows the paper's Fig. 1 and Fig. 4: around each agent ``i`` (a filled disc in
its colour) the Antitarget radius ``r*`` is a light filled disc, the Avoidance Region Omega
(radius ``r``) a bold circle, the Conflict Region W_i (radius ``r̄_i``) a thin circle and the
Detection Region D_i (radius ``R_i``) a dashed circle. Goals are crosses, past positions a
polyline, and each agent's (noisy) measurement of the other agent a small hollow marker in
the observer's colour.

The regions are sets of *relative* positions (``‖q_i - q_j‖ ≤ ρ``); drawing a circle of
radius ρ centred on agent ``i`` shows where agent ``j`` must not be.

Conventions:

- World coordinates are metres; ``extent = (xmin, xmax, ymin, ymax)`` is mapped onto the
  canvas with equal aspect, centred, the rest letterboxed in light grey; +y points up.
- ``n >= 3`` DOF: the projection onto the first two axes ``(q[0], q[1])`` is drawn (circles
  are the projected regions' outlines only for motion in that plane). ``n == 1``: the single
  axis is drawn horizontally at y = 0.
- Geometry outside the canvas is culled analytically (circles are drawn only on their
  visible arcs), so agents far outside ``extent`` cost nothing and never stall the drawing.
- Everything is deterministic: the same scene and size give byte-identical frames.
- A key (legend) in the bottom-right corner names what the frame draws (each agent, its
  goal, trail, measurements, r*, Omega, W_i, D_i, obstacles, with the radii in metres) and
  ends with a scale bar of a round length (1, 2 or 5 x 10^k m). It is on by default;
  ``render_rgb(scene, legend=False)`` draws the scene alone. It is left out when it would
  cover more than half the frame (then only the scale bar is drawn, if that fits).

Only numpy and Pillow are needed; :class:`HumanViewer` imports matplotlib and
:func:`save_mp4` / :func:`record_episode` import ``imageio-ffmpeg`` lazily (both are part of
the optional ``train`` extra).

Video:

- :func:`save_mp4` writes frames as an H.264 MP4 (streamed: frames are encoded as they
  come, so an episode's frames need not all be in memory).
- :func:`record_episode` runs one episode of a colav PettingZoo env (``render_mode=
  "rgb_array"``, shielded or not) under a policy and writes it as an MP4::

      env = shields.AvoidanceShield(colav_v0.parallel_env(render_mode="rgb_array"))
      record_episode(env, goal_policy, "episode.mp4", seed=0)

- The Gymnasium front ``colav/ColavSingle-v0`` works with
  ``gymnasium.wrappers.RecordVideo`` (which needs ``moviepy``; ``pip install "moviepy<2"``,
  as moviepy 2.x requires pillow < 12).
"""

from __future__ import annotations

import functools
import math
import os
import tempfile
import warnings
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from colav_env.atomic import atomic_write

__all__ = [
    "AGENT_COLORS",
    "EpisodeVideo",
    "HumanViewer",
    "RenderScene",
    "record_episode",
    "render_rgb",
    "save_gif",
    "save_mp4",
    "scene_of",
]

#: RGB colour of agent i is ``AGENT_COLORS[i % len(AGENT_COLORS)]`` (agent_0 blue, agent_1
#: orange, as matplotlib's tab10).
AGENT_COLORS: tuple[tuple[int, int, int], ...] = (
    (31, 119, 180),
    (255, 127, 14),
    (44, 160, 44),
    (148, 103, 189),
    (140, 86, 75),
    (227, 119, 194),
)

_WHITE = (255, 255, 255)
_LETTERBOX = (232, 232, 232)
_GRID = (222, 222, 222)
_TEXT = (20, 20, 20)
_RED = (214, 39, 40)

_GRID_STEP_M = 2.0  # grid spacing [m]; doubled until lines are >= _GRID_MIN_PX apart
_GRID_MIN_PX = 8.0
_R_STAR_ALPHA = 0.35  # opacity of the antitarget disc
_OBSTACLE = (110, 110, 120)  # static obstacles: filled grey discs
_OBSTACLE_ALPHA = 0.55
_COLLISION_TINT = 0.18  # opacity of the red wash over a collided frame
_DASH_PERIOD_PX = 14.0  # dash + gap length along a Detection circle [px]
_DASH_DUTY = 0.55  # fraction of a period that is drawn
_ARC_STEP_PX = 3.0  # polyline step along circles [px]
_MAX_ARC_POINTS = 4096

# the key (legend) and scale bar in the bottom-right corner; sizes in line-width units
_KEY = (70, 70, 70)  # neutral colour of the key's symbols (regions are in agent colours)
_SCALE_BAR = (0, 0, 0)  # the scale bar (pure black: nothing else in the key is)
_KEY_BORDER = (170, 170, 170)
_KEY_BG_ALPHA = 0.88  # opacity of the key's white box over the scene
_KEY_FONT_PX = 11  # font size [px] per line-width unit
_KEY_MARGIN = 6  # gap between the key's box and the frame edge
_KEY_PAD = 4  # padding inside the box
_KEY_SYMBOL = 22  # width of the symbol column
_KEY_GAP = 5  # between symbol and text
_KEY_MAX_FRACTION = 0.5  # the key is left out if its box is wider/taller than this
_SCALE_BAR_FRACTION = 0.2  # the scale bar is at most this fraction of the plot's width
_SCALE_BAR_MIN_PX = 8.0  # no scale bar shorter than this


# --------------------------------------------------------------------------------------
# Scene
# --------------------------------------------------------------------------------------


def _as_array(name: str, value: Any, shape: tuple[int | None, ...], shape_doc: str) -> np.ndarray:
    """Return ``value`` as a read-only float64 copy whose shape matches ``shape`` (None = any)."""
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(
            f"RenderScene.{name} must be a numeric array of shape {shape_doc}: {exc}"
        ) from exc
    ok = arr.ndim == len(shape) and all(
        want is None or got == want for got, want in zip(arr.shape, shape, strict=True)
    )
    if not ok:
        raise ValueError(f"RenderScene.{name} must have shape {shape_doc}, got {arr.shape}")
    arr.flags.writeable = False
    return arr


def _check_finite(name: str, arr: np.ndarray) -> None:
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"RenderScene.{name} must be finite, got {arr}")


def _check_radius(name: str, value: Any) -> float:
    x = float(value)
    if not (math.isfinite(x) and x > 0.0):
        raise ValueError(f"RenderScene.{name} must be a finite radius > 0 [m], got {x}")
    return x


@dataclass(frozen=True, eq=False)
class RenderScene:
    """One frame's worth of state to draw. ``N`` agents, ``n`` DOF, ``T`` trail samples.

    Array fields are copied to read-only float64 arrays and validated on construction; a
    wrong shape raises ``ValueError`` naming the field and the shape received.

    :param positions: (N, n) true positions q_i [m].
    :param goals: (N, n) goal positions [m], drawn as crosses.
    :param trails: (T, N, n) past positions [m], oldest first; ``T = 0`` draws no trail.
    :param measured: (N, M, n), (N, n) (one neighbour each) or None. ``[i, m]`` is agent
        i's measured position q̂_j of its m-th neighbour; an all-NaN row means "not
        detected" (not drawn).
    :param r_star: antitarget radius r* > 0 [m] (light filled disc around each agent).
    :param r: avoidance radius r [m] (bold circle, Omega), or None when no shield runs.
    :param r_bar: (N,) conflict radii r̄_i [m] (thin circles, W_i), or None.
    :param R: (N,) detection radii R_i [m] (dashed circles, D_i); ``inf`` (unlimited
        sensing) is allowed and not drawn.
    :param extent: (xmin, xmax, ymin, ymax) [m] of the world window drawn.
    :param time: simulation time [s], shown as text.
    :param collided: when true the frame is tinted red and outlined in red.
    :param obstacles: (K, n + 1) static obstacles, each its centre then its radius [m]
        (filled grey discs), or None.
    """

    positions: np.ndarray
    goals: np.ndarray
    trails: np.ndarray
    measured: np.ndarray | None
    r_star: float
    r: float | None
    r_bar: np.ndarray | None
    R: np.ndarray
    extent: tuple[float, float, float, float]
    time: float
    collided: bool
    obstacles: np.ndarray | None = None

    def __post_init__(self) -> None:
        pos = _as_array("positions", self.positions, (None, None), "(N, n)")
        if pos.ndim != 2 or pos.shape[0] < 1 or pos.shape[1] < 1:
            raise ValueError(f"RenderScene.positions must have shape (N, n), got {pos.shape}")
        n_agents, n_dof = pos.shape
        vec = f"(N, n) = ({n_agents}, {n_dof})"
        put = functools.partial(object.__setattr__, self)

        put("positions", _as_array("positions", pos, (n_agents, n_dof), vec))
        put("goals", _as_array("goals", self.goals, (n_agents, n_dof), vec))
        trail_doc = f"(T, N, n) = (T, {n_agents}, {n_dof})"
        put("trails", _as_array("trails", self.trails, (None, n_agents, n_dof), trail_doc))
        for name in ("positions", "goals", "trails"):
            _check_finite(name, getattr(self, name))

        if self.measured is not None:
            raw = np.asarray(self.measured, dtype=np.float64)
            if raw.ndim == 2:  # one neighbour each
                raw = _as_array("measured", raw, (n_agents, n_dof), vec)[:, None, :]
            meas = _as_array(
                "measured", raw, (n_agents, None, n_dof), f"(N, M, n) = ({n_agents}, M, {n_dof})"
            )
            missing = np.all(np.isnan(meas), axis=-1)
            if not np.all(np.isfinite(meas[~missing])):
                raise ValueError(
                    "RenderScene.measured rows must be finite, or all-NaN for 'no measurement'; "
                    f"got {meas}"
                )
            put("measured", meas)

        put("r_star", _check_radius("r_star", self.r_star))
        if self.r is not None:
            put("r", _check_radius("r", self.r))
        radii = f"(N,) = ({n_agents},)"
        if self.r_bar is not None:
            r_bar = _as_array("r_bar", self.r_bar, (n_agents,), radii)
            if not np.all(np.isfinite(r_bar) & (r_bar > 0.0)):
                raise ValueError(f"RenderScene.r_bar must be finite radii > 0 [m], got {r_bar}")
            put("r_bar", r_bar)
        big_r = _as_array("R", self.R, (n_agents,), radii)
        if not np.all(~np.isnan(big_r) & (big_r > 0.0)):
            raise ValueError(f"RenderScene.R must be radii > 0 [m] (inf allowed), got {big_r}")
        put("R", big_r)

        ext = np.array(self.extent, dtype=np.float64)
        if ext.shape != (4,):
            raise ValueError(
                f"RenderScene.extent must have shape (4,) = (xmin, xmax, ymin, ymax), "
                f"got {ext.shape}"
            )
        xmin, xmax, ymin, ymax = (float(v) for v in ext)
        if not (np.all(np.isfinite(ext)) and xmin < xmax and ymin < ymax):
            raise ValueError(
                "RenderScene.extent must be finite with xmin < xmax and ymin < ymax, "
                f"got {(xmin, xmax, ymin, ymax)}"
            )
        put("extent", (xmin, xmax, ymin, ymax))

        t = float(self.time)
        if not math.isfinite(t):
            raise ValueError(f"RenderScene.time must be finite [s], got {t}")
        put("time", t)
        put("collided", bool(self.collided))
        if self.obstacles is not None:
            obst = _as_array("obstacles", self.obstacles, (None, n_dof + 1),
                             f"(K, n + 1) = (K, {n_dof + 1})")  # fmt: skip
            _check_finite("obstacles", obst)
            if not np.all(obst[:, -1] > 0.0):
                raise ValueError(f"RenderScene.obstacles radii must be > 0 [m], got {obst[:, -1]}")
            put("obstacles", obst)

    @property
    def n_agents(self) -> int:
        """Number of agents N."""
        return int(self.positions.shape[0])

    @property
    def n_dof(self) -> int:
        """Degrees of freedom n per agent."""
        return int(self.positions.shape[1])


# --------------------------------------------------------------------------------------
# Geometry helpers (pixel space: x right, y down)
# --------------------------------------------------------------------------------------


def _plane(q: np.ndarray) -> np.ndarray:
    """(..., n) -> (..., 2): first two axes; n == 1 is padded with y = 0."""
    if q.shape[-1] >= 2:
        return q[..., :2]
    return np.concatenate([q, np.zeros_like(q)], axis=-1)


@dataclass(frozen=True)
class _Frame:
    """Metres -> plot-image pixels for an extent drawn at ``scale`` px/m."""

    xmin: float
    ymax: float
    scale: float
    width: int
    height: int

    def px(self, xy: np.ndarray) -> np.ndarray:
        """(..., 2) metres -> (..., 2) float pixels."""
        xy = np.asarray(xy, dtype=np.float64)
        out = np.empty_like(xy)
        out[..., 0] = (xy[..., 0] - self.xmin) * self.scale
        out[..., 1] = (self.ymax - xy[..., 1]) * self.scale
        return out

    @property
    def centre(self) -> tuple[float, float]:
        return self.width / 2.0, self.height / 2.0

    @property
    def half_diag(self) -> float:
        return 0.5 * math.hypot(self.width, self.height)


def _visible_arc(frame: _Frame, cx: float, cy: float, rho: float, margin: float):
    """Angular window ``(phi, half_span)`` of the circle (c, rho) that can be on the image.

    The image is enclosed by the disc of radius ``h`` = half diagonal + margin around its
    centre C. A circle point at angle phi + theta has ``|p - C|^2 = rho^2 + d^2 -
    2 rho d cos(theta)`` (d = |c - C|, phi the direction c -> C), so it can be visible only
    when ``cos(theta) >= (rho^2 + d^2 - h^2) / (2 rho d)``. Returns None if no point can be.
    """
    if not (math.isfinite(rho) and rho > 0.0):
        return None
    ccx, ccy = frame.centre
    h = frame.half_diag + margin
    dx, dy = ccx - cx, ccy - cy
    d = math.hypot(dx, dy)
    if d <= 1e-12:
        return (0.0, math.pi) if rho <= h else None
    k = (rho * rho + d * d - h * h) / (2.0 * rho * d)
    if k > 1.0:
        return None
    return math.atan2(dy, dx), math.acos(max(k, -1.0))


def _arc_points(cx: float, cy: float, rho: float, a0: float, a1: float) -> list[tuple]:
    n = int(min(_MAX_ARC_POINTS, max(8, math.ceil((a1 - a0) * rho / _ARC_STEP_PX)))) + 1
    ang = np.linspace(a0, a1, n)
    xs, ys = (cx + rho * np.cos(ang)).tolist(), (cy + rho * np.sin(ang)).tolist()
    return list(zip(xs, ys, strict=True))


def _circle(draw, frame, centre, rho, color, width: int) -> None:
    """Solid circle outline, drawn on its visible arc only."""
    cx, cy = float(centre[0]), float(centre[1])
    arc = _visible_arc(frame, cx, cy, rho, margin=width + 2.0)
    if arc is None:
        return
    phi, half = arc
    draw.line(_arc_points(cx, cy, rho, phi - half, phi + half), fill=color, width=width)


def _dashed_circle(draw, frame, centre, rho, color, width: int) -> None:
    """Dashed circle outline: arc segments at fixed angles, so dashes don't crawl."""
    cx, cy = float(centre[0]), float(centre[1])
    arc = _visible_arc(frame, cx, cy, rho, margin=width + 2.0)
    if arc is None:
        return
    phi, half = arc
    n_dash = max(12, round(2.0 * math.pi * rho / _DASH_PERIOD_PX))
    period = 2.0 * math.pi / n_dash
    lo, hi = phi - half, phi + half
    for k in range(math.floor(lo / period), math.ceil(hi / period) + 1):
        a0 = max(k * period, lo)
        a1 = min(k * period + _DASH_DUTY * period, hi)
        if a1 > a0:
            draw.line(_arc_points(cx, cy, rho, a0, a1), fill=color, width=width)


def _clip_segments(p: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Liang-Barsky: clip segments p (S, 2, 2) to the box [lo, hi]; returns (S', 2, 2)."""
    a, b = p[:, 0], p[:, 1]
    d = b - a
    t0 = np.zeros(len(p))
    t1 = np.ones(len(p))
    keep = np.ones(len(p), dtype=bool)
    for ax in range(2):
        for q_num, sign in ((a[:, ax] - lo[ax], -1.0), (hi[ax] - a[:, ax], 1.0)):
            den = sign * d[:, ax]
            parallel = den == 0.0
            keep &= ~(parallel & (q_num < 0.0))
            with np.errstate(divide="ignore", invalid="ignore"):
                t = np.where(parallel, 0.0, q_num / np.where(parallel, 1.0, den))
            t1 = np.where(~parallel & (den > 0.0), np.minimum(t1, t), t1)
            t0 = np.where(~parallel & (den < 0.0), np.maximum(t0, t), t0)
    keep &= t0 <= t1
    a, d, t0, t1 = a[keep], d[keep], t0[keep], t1[keep]
    return np.stack([a + t0[:, None] * d, a + t1[:, None] * d], axis=1)


def _polyline(draw, frame, pts: np.ndarray, color, width: int) -> None:
    """Polyline (M, 2) px, clipped segment by segment to the image (plus a margin)."""
    if len(pts) < 2:
        return
    m = width + 2.0
    lo = np.array([-m, -m])
    hi = np.array([frame.width + m, frame.height + m])
    segs = np.stack([pts[:-1], pts[1:]], axis=1)
    inside = np.all((segs >= lo) & (segs <= hi), axis=(1, 2))
    if np.all(inside):
        draw.line([tuple(p) for p in pts.tolist()], fill=color, width=width, joint="curve")
        return
    for seg in _clip_segments(segs, lo, hi).tolist():
        draw.line([tuple(seg[0]), tuple(seg[1])], fill=color, width=width)


def _on_image(frame: _Frame, c: np.ndarray, rad: float) -> bool:
    return bool(-rad <= c[0] <= frame.width + rad and -rad <= c[1] <= frame.height + rad)


def _blend_disc(img: np.ndarray, c: np.ndarray, rho: float, color, alpha: float) -> None:
    """Alpha-blend a filled disc into float image (H, W, 3) in place, 1-px soft edge."""
    h, w = img.shape[:2]
    x0, x1 = max(0, math.floor(c[0] - rho - 1)), min(w, math.ceil(c[0] + rho + 2))
    y0, y1 = max(0, math.floor(c[1] - rho - 1)), min(h, math.ceil(c[1] + rho + 2))
    if x0 >= x1 or y0 >= y1:
        return
    yy, xx = np.mgrid[y0:y1, x0:x1]
    dist = np.hypot(xx + 0.5 - c[0], yy + 0.5 - c[1])
    cov = (np.clip(rho + 0.5 - dist, 0.0, 1.0) * alpha)[..., None]
    patch = img[y0:y1, x0:x1]
    img[y0:y1, x0:x1] = patch * (1.0 - cov) + np.asarray(color, dtype=np.float64) * cov


def _lighter(color, t: float) -> tuple[int, int, int]:
    """Mix ``color`` with white: t = 0 -> color, t = 1 -> white."""
    return tuple(round(c + (255 - c) * t) for c in color)


def _darker(color, t: float) -> tuple[int, int, int]:
    return tuple(round(c * (1.0 - t)) for c in color)


@functools.lru_cache(maxsize=1)
def _font():
    return ImageFont.load_default()


@functools.lru_cache(maxsize=8)
def _font_px(size: int):
    """Pillow's bundled default font at ``size`` px (the bitmap fallback without FreeType).
    Bundled, so frames do not depend on the fonts a machine has installed."""
    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow < 10.1: no sizes
        return ImageFont.load_default()


def _grid(draw, frame: _Frame, extent, color, width: int) -> None:
    xmin, xmax, ymin, ymax = extent
    step = _GRID_STEP_M
    while step * frame.scale < _GRID_MIN_PX:
        step *= 2.0
    for x in np.arange(math.ceil(xmin / step), math.floor(xmax / step) + 1) * step:
        px = (x - xmin) * frame.scale
        draw.line([(px, 0), (px, frame.height)], fill=color, width=width)
    for y in np.arange(math.ceil(ymin / step), math.floor(ymax / step) + 1) * step:
        py = (ymax - y) * frame.scale
        draw.line([(0, py), (frame.width, py)], fill=color, width=width)


# --------------------------------------------------------------------------------------
# Key (legend) and scale bar
# --------------------------------------------------------------------------------------

#: a piece of label text and its style: "" plain, "sub" subscript, "bar" overbar (r̄)
_Segment = tuple[str, str]


@dataclass(frozen=True)
class _KeyRow:
    """One row of the key: a symbol drawn like the frame draws the element, and its label."""

    symbol: str  # agent, agents, goal, trail, measured, antitarget, omega, w, d, obstacle
    label: tuple[_Segment, ...]
    colors: tuple[tuple[int, int, int], ...] = (_KEY,)


@dataclass(frozen=True)
class _KeyLayout:
    """Where the key goes on a (height, width) frame and what it holds.

    :param box: (x0, y0, x1, y1) canvas pixels of the key's box, x1 and y1 exclusive; the
        key draws nothing outside it.
    :param rows: the legend rows, top to bottom (empty when only the scale bar fits).
    :param scale_m: the scale bar's round length [m], or None (no bar).
    :param scale_px: the bar's length [px], ``round(scale_m * px_per_m)``.
    :param scale_label: the bar's text, e.g. ``"2 m"``.
    :param row_h: height of a row [px]; :param lw: the frame's line-width unit [px].
    """

    box: tuple[int, int, int, int]
    rows: tuple[_KeyRow, ...]
    row_h: int
    lw: int
    scale_m: float | None
    scale_px: int
    scale_label: str


def _plot_size(extent, width: int, height: int) -> tuple[float, int, int]:
    """(px per metre, plot width, plot height) of ``extent`` drawn on a width x height canvas."""
    xmin, xmax, ymin, ymax = extent
    scale = min(width / (xmax - xmin), height / (ymax - ymin))
    pw = min(width, max(1, round((xmax - xmin) * scale)))
    ph = min(height, max(1, round((ymax - ymin) * scale)))
    return scale, pw, ph


def _nice_length(max_m: float) -> float | None:
    """The largest 1, 2 or 5 x 10^k metres that is <= ``max_m`` (None if max_m is not > 0)."""
    if not (math.isfinite(max_m) and max_m > 0.0):
        return None
    k = math.floor(math.log10(max_m))
    for mant in (5, 2, 1):
        length = float(f"{mant * 10.0**k:.12g}")
        if length <= max_m * (1.0 + 1e-12):
            return length
    return float(f"{5 * 10.0 ** (k - 1):.12g}")  # log10 rounded up at a power of ten


def _metres(x: float) -> str:
    return f"{np.format_float_positional(x, trim='-')} m"


def _radii_text(values: np.ndarray, fmt: str) -> str:
    """``"3.84, 3.92 m"`` (up to 3 agents), one value if all equal, else ``"a to b m"``."""
    vals = [format(float(v), fmt) for v in values]
    if len(set(vals)) == 1:
        return f"{vals[0]} m"
    if len(vals) <= 3:
        return f"{', '.join(vals)} m"
    return f"{format(float(np.min(values)), fmt)} to {format(float(np.max(values)), fmt)} m"


def _key_rows(scene: RenderScene) -> list[_KeyRow]:
    """The legend rows for what ``render_rgb`` draws of ``scene``, in drawing order."""
    n = scene.n_agents
    colors = [AGENT_COLORS[i % len(AGENT_COLORS)] for i in range(n)]
    if n <= 4:
        rows = [_KeyRow("agent", ((f"agent_{i}", ""),), (colors[i],)) for i in range(n)]
    else:
        cycle = "" if n <= len(AGENT_COLORS) else f" mod {len(AGENT_COLORS)}"
        label = ((f"agents 0 to {n - 1} (agent i: colour i{cycle})", ""),)
        rows = [_KeyRow("agents", label, tuple(AGENT_COLORS[:3]))]
    rows.append(_KeyRow("goal", (("goal of agent i", ""),)))
    if scene.trails.shape[0] > 1:
        rows.append(_KeyRow("trail", (("trail of agent i", ""),)))
    if scene.measured is not None and np.any(np.isfinite(scene.measured)):
        rows.append(_KeyRow("measured", (("other agent as agent i measures it", ""),)))
    rows.append(_KeyRow("antitarget", ((f"r* = {scene.r_star:.2f} m (antitarget)", ""),)))
    if scene.r is not None:
        rows.append(_KeyRow("omega", ((f"Omega: r = {scene.r:.2f} m", ""),)))
    if scene.r_bar is not None:
        label = (("W", ""), ("i", "sub"), (": ", ""), ("r", "bar"), ("i", "sub"),
                 (f" = {_radii_text(scene.r_bar, '.2f')}", ""))  # fmt: skip
        rows.append(_KeyRow("w", label))
    finite_R = scene.R[np.isfinite(scene.R)]
    if finite_R.size:
        label = (("D", ""), ("i", "sub"), (": R", ""), ("i", "sub"),
                 (f" = {_radii_text(finite_R, 'g')}", ""))  # fmt: skip
        rows.append(_KeyRow("d", label))
    if scene.obstacles is not None and len(scene.obstacles):
        rows.append(_KeyRow("obstacle", (("static obstacle", ""),), (_OBSTACLE,)))
    return rows


def _key_fonts(lw: int):
    return _font_px(_KEY_FONT_PX * lw), _font_px(max(6, round(0.75 * _KEY_FONT_PX * lw)))


def _label_width(label: Sequence[_Segment], lw: int) -> float:
    font, small = _key_fonts(lw)
    return sum((small if style == "sub" else font).getlength(text) for text, style in label)


def _key_layout(
    scene: RenderScene, width: int, height: int, *, legend: bool = True
) -> _KeyLayout | None:
    """The key's layout on a ``width`` x ``height`` frame of ``scene`` (None: nothing fits).

    The legend rows and the scale bar share one box in the bottom-right corner. If the box
    would be wider or taller than half the frame the rows are left out, and the scale bar
    too if even it alone does not fit. ``legend=False`` gives None.
    """
    if not legend:
        return None
    lw = max(1, round(min(width, height) / 600))
    scale, pw, _ = _plot_size(scene.extent, width, height)
    font, _ = _key_fonts(lw)
    row_h = round(1.4 * _KEY_FONT_PX * lw)
    pad, gap, sym = _KEY_PAD * lw, _KEY_GAP * lw, _KEY_SYMBOL * lw

    scale_m = _nice_length(_SCALE_BAR_FRACTION * pw / scale)
    scale_px = 0 if scale_m is None else round(scale_m * scale)
    if scale_px < _SCALE_BAR_MIN_PX:
        scale_m, scale_px = None, 0
    scale_label = "" if scale_m is None else _metres(scale_m)
    bar_w = scale_px + gap + font.getlength(scale_label) if scale_m is not None else 0.0

    def box(rows: Sequence[_KeyRow]) -> tuple[int, int, int, int] | None:
        n_rows = len(rows) + (scale_m is not None)
        if n_rows == 0:
            return None
        text_w = max((_label_width(r.label, lw) for r in rows), default=0.0)
        w = math.ceil(2 * pad + max(sym + gap + text_w if rows else 0.0, bar_w))
        h = 2 * pad + n_rows * row_h
        if w > _KEY_MAX_FRACTION * width or h > _KEY_MAX_FRACTION * height:
            return None
        x1, y1 = width - _KEY_MARGIN * lw, height - _KEY_MARGIN * lw
        return (x1 - w, y1 - h, x1, y1)

    rows = _key_rows(scene)
    found = box(rows)
    if found is None:
        rows = []
        found = box(rows)
    if found is None:
        return None
    return _KeyLayout(found, tuple(rows), row_h, lw, scale_m, scale_px, scale_label)


def _draw_label(draw, x: float, y: float, label: Sequence[_Segment], lw: int) -> None:
    """Draw ``label`` with its top-left at (x, y): subscripts smaller and lower, an overbar
    above a ``"bar"`` segment (the bundled font has no combining characters)."""
    font, small = _key_fonts(lw)
    for text, style in label:
        f = small if style == "sub" else font
        dy = round(0.4 * _KEY_FONT_PX * lw) if style == "sub" else 0
        draw.text((x, y + dy), text, fill=_TEXT, font=f)
        if style == "bar":
            left, top, right, _ = f.getbbox(text)
            yb = y + top - 2 * lw
            draw.line([(x + left, yb), (x + right - 1, yb)], fill=_TEXT, width=lw)
        x += f.getlength(text)


def _draw_key(canvas: Image.Image, layout: _KeyLayout) -> Image.Image:
    """Blend the key's box onto ``canvas`` and draw its rows and scale bar inside it."""
    x0, y0, x1, y1 = layout.box
    lw, row_h = layout.lw, layout.row_h
    arr = np.asarray(canvas, dtype=np.float64).copy()
    patch = arr[y0:y1, x0:x1]
    arr[y0:y1, x0:x1] = patch * (1.0 - _KEY_BG_ALPHA) + 255.0 * _KEY_BG_ALPHA
    canvas = Image.fromarray(np.round(arr).astype(np.uint8), "RGB")
    draw = ImageDraw.Draw(canvas)
    draw.rectangle([x0, y0, x1 - 1, y1 - 1], outline=_KEY_BORDER, width=lw)

    font, _ = _key_fonts(lw)
    t_top, t_bottom = font.getbbox("Ag")[1::2]
    pad, gap, sym = _KEY_PAD * lw, _KEY_GAP * lw, _KEY_SYMBOL * lw
    sx0, sx1 = x0 + pad, x0 + pad + sym
    sxc = (sx0 + sx1) / 2.0
    for k, row in enumerate(layout.rows):
        top = y0 + pad + k * row_h
        cy = top + row_h / 2.0
        c = row.colors[0]
        if row.symbol in ("agent", "agents"):
            ar = 5 * lw if row.symbol == "agent" else 3 * lw
            xs = [sxc] if row.symbol == "agent" else [sxc - 7 * lw, sxc, sxc + 7 * lw]
            for xc, col in zip(xs, row.colors, strict=True):
                draw.ellipse([xc - ar, cy - ar, xc + ar, cy + ar], fill=col,
                             outline=_darker(col, 0.45), width=lw)  # fmt: skip
        elif row.symbol == "goal":
            arm = 4 * lw
            for sgn in (1, -1):
                draw.line([(sxc - arm, cy - sgn * arm), (sxc + arm, cy + sgn * arm)],
                          fill=c, width=2 * lw)  # fmt: skip
        elif row.symbol == "trail":
            draw.line([(sx0, cy), (sx1, cy)], fill=_lighter(c, 0.35), width=2 * lw)
        elif row.symbol == "measured":
            mr = 4 * lw
            draw.ellipse([sxc - mr, cy - mr, sxc + mr, cy + mr], outline=c, width=2 * lw)
        elif row.symbol == "antitarget":
            ar = 5 * lw
            draw.ellipse(
                [sxc - ar, cy - ar, sxc + ar, cy + ar], fill=_lighter(c, 1 - _R_STAR_ALPHA)
            )
        elif row.symbol == "omega":
            draw.line([(sx0, cy), (sx1, cy)], fill=c, width=3 * lw)
        elif row.symbol == "w":
            draw.line([(sx0, cy), (sx1, cy)], fill=c, width=lw)
        elif row.symbol == "d":
            dash = sym * _DASH_DUTY / 2.0
            for a in (sx0, sx0 + sym / 2.0):
                draw.line([(a, cy), (a + dash, cy)], fill=c, width=lw)
        elif row.symbol == "obstacle":
            ar = 5 * lw
            draw.ellipse([sxc - ar, cy - ar, sxc + ar, cy + ar],
                         fill=_lighter(c, 1 - _OBSTACLE_ALPHA))  # fmt: skip
        ty = top + (row_h - (t_bottom - t_top)) / 2.0 - t_top
        _draw_label(draw, sx1 + gap, ty, row.label, lw)
    if layout.scale_m is not None:
        top = y0 + pad + len(layout.rows) * row_h
        cy = round(top + row_h / 2.0)
        bx0, bx1 = x0 + pad, x0 + pad + layout.scale_px - 1  # exactly scale_px pixels wide
        draw.rectangle([bx0, cy - lw, bx1, cy + lw - 1], fill=_SCALE_BAR)
        for bx in (bx0, bx1 - lw + 1):  # end ticks, inside the bar's length
            draw.rectangle([bx, cy - 4 * lw, bx + lw - 1, cy + 4 * lw - 1], fill=_SCALE_BAR)
        ty = top + (row_h - (t_bottom - t_top)) / 2.0 - t_top
        draw.text((bx1 + 1 + gap, ty), layout.scale_label, fill=_TEXT, font=font)
    return canvas


# --------------------------------------------------------------------------------------
# Public drawing API
# --------------------------------------------------------------------------------------


def render_rgb(
    scene: RenderScene, *, width: int = 600, height: int = 600, legend: bool = True
) -> np.ndarray:
    """Draw ``scene`` (Fig. 1/4 style) and return a uint8 RGB image of shape (height, width, 3).

    :param scene: the validated scene.
    :param width: image width [px], >= 16.
    :param height: image height [px], >= 16.
    :param legend: draw the key in the bottom-right corner: what each drawn element is
        (agent i, goal, trail, measurement, r*, Omega with r, W_i with r̄_i, D_i with R_i,
        obstacle: only those the scene draws) and a scale bar of a round length (1, 2 or
        5 x 10^k m, at most a fifth of the plot's width). Where the key would cover more
        than half the frame only the scale bar is drawn (or nothing, on tiny frames);
        ``False`` draws the scene alone. The frame's size is the same either way.
    :return: a fresh (height, width, 3) uint8 array; identical bytes for identical input.
    """
    if not isinstance(scene, RenderScene):
        raise TypeError(f"render_rgb expects a RenderScene, got {type(scene).__name__}")
    for name, v in (("width", width), ("height", height)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 16:
            raise ValueError(f"render_rgb {name} must be an int >= 16 [px], got {v!r}")
    width, height = int(width), int(height)

    xmin, xmax, ymin, ymax = scene.extent
    scale, pw, ph = _plot_size(scene.extent, width, height)
    frame = _Frame(xmin=xmin, ymax=ymax, scale=scale, width=pw, height=ph)
    lw = max(1, round(min(width, height) / 600))  # line-width unit [px]

    # 1. background, grid, translucent antitarget discs (numpy blend)
    plot = Image.new("RGB", (pw, ph), _WHITE)
    draw = ImageDraw.Draw(plot)
    _grid(draw, frame, scene.extent, _GRID, lw)
    pos = frame.px(_plane(scene.positions))
    colors = [AGENT_COLORS[i % len(AGENT_COLORS)] for i in range(scene.n_agents)]
    arr = np.asarray(plot, dtype=np.float64).copy()
    if scene.obstacles is not None:
        centres = frame.px(_plane(scene.obstacles[:, :-1]))
        for c, rho in zip(centres, scene.obstacles[:, -1], strict=True):
            _blend_disc(arr, c, rho * scale, _OBSTACLE, _OBSTACLE_ALPHA)
    for i in range(scene.n_agents):
        _blend_disc(arr, pos[i], scene.r_star * scale, colors[i], _R_STAR_ALPHA)
    plot = Image.fromarray(np.round(arr).astype(np.uint8), "RGB")
    draw = ImageDraw.Draw(plot)

    # 2. trails, then the region outlines around each agent
    if scene.trails.shape[0] > 0:
        trails = frame.px(_plane(scene.trails))
        for i in range(scene.n_agents):
            _polyline(draw, frame, trails[:, i], _lighter(colors[i], 0.35), 2 * lw)
    for i in range(scene.n_agents):
        if np.isfinite(scene.R[i]):
            _dashed_circle(draw, frame, pos[i], scene.R[i] * scale, colors[i], lw)
        if scene.r_bar is not None:
            _circle(draw, frame, pos[i], scene.r_bar[i] * scale, colors[i], lw)
        if scene.r is not None:
            _circle(draw, frame, pos[i], scene.r * scale, colors[i], 3 * lw)

    # 3. goals (crosses), measurements (hollow markers), agents (filled discs)
    goals = frame.px(_plane(scene.goals))
    arm = 6 * lw
    for i in range(scene.n_agents):
        gx, gy = goals[i]
        if _on_image(frame, goals[i], arm + 2 * lw):
            c = _darker(colors[i], 0.15)
            draw.line([(gx - arm, gy - arm), (gx + arm, gy + arm)], fill=c, width=2 * lw)
            draw.line([(gx - arm, gy + arm), (gx + arm, gy - arm)], fill=c, width=2 * lw)
    if scene.measured is not None:
        meas = frame.px(_plane(scene.measured))
        mr = 4 * lw
        for i in range(scene.n_agents):
            for m in meas[i]:
                if np.all(np.isfinite(m)) and _on_image(frame, m, mr + lw):
                    box = [m[0] - mr, m[1] - mr, m[0] + mr, m[1] + mr]
                    draw.ellipse(box, outline=colors[i], width=2 * lw)
    ar = 5 * lw
    for i in range(scene.n_agents):
        p = pos[i]
        if _on_image(frame, p, ar + lw):
            box = [p[0] - ar, p[1] - ar, p[0] + ar, p[1] + ar]
            draw.ellipse(box, fill=colors[i], outline=_darker(colors[i], 0.45), width=lw)

    # 4. compose onto the letterboxed canvas, label, collision marking
    canvas = Image.new("RGB", (width, height), _LETTERBOX)
    ox, oy = (width - pw) // 2, (height - ph) // 2
    canvas.paste(plot, (ox, oy))
    if scene.collided:
        out = np.asarray(canvas, dtype=np.float64)
        out = out * (1.0 - _COLLISION_TINT) + np.asarray(_RED, dtype=np.float64) * _COLLISION_TINT
        canvas = Image.fromarray(np.round(out).astype(np.uint8), "RGB")
    draw = ImageDraw.Draw(canvas)
    font = _font()
    draw.text((ox + 6, oy + 4), f"t = {scene.time:.2f} s", fill=_TEXT, font=font)
    if scene.collided:
        draw.text((ox + 6, oy + 18), "COLLISION", fill=_RED, font=font)
    layout = _key_layout(scene, width, height, legend=bool(legend))
    if layout is not None:
        canvas = _draw_key(canvas, layout)
    if scene.collided:
        draw = ImageDraw.Draw(canvas)
        draw.rectangle([0, 0, width - 1, height - 1], outline=_RED, width=4 * lw)
    return np.array(canvas, dtype=np.uint8)


def _check_frame(frame: Any, where: str) -> np.ndarray:
    arr = np.asarray(frame)
    if arr.dtype != np.uint8 or arr.ndim != 3 or arr.shape[2] != 3:
        raise ValueError(
            f"{where} must be a uint8 array of shape (H, W, 3), got dtype {arr.dtype} "
            f"and shape {arr.shape}"
        )
    return arr


def save_gif(frames: Sequence[np.ndarray], path: str | os.PathLike, *, fps: float = 20) -> Path:
    """Write ``frames`` as an animated GIF that loops forever, atomically.

    The GIF is written to a temporary file in the target directory and moved into place
    with ``os.replace``, so a crash leaves either the old file or the complete new one.
    Note: GIF delays are whole centiseconds, and Pillow merges identical consecutive frames
    into one (their durations are added), so ``n_frames`` can be less than ``len(frames)``.

    :param frames: sequence of uint8 (H, W, 3) arrays, all the same shape.
    :param path: destination file (its directory is created if missing).
    :param fps: playback rate [frames/s], > 0.
    :return: the destination path.
    """
    frames = list(frames)
    if not frames:
        raise ValueError("save_gif needs at least one frame, got an empty sequence")
    fps = float(fps)
    if not (math.isfinite(fps) and fps > 0.0):
        raise ValueError(f"save_gif fps must be finite and > 0, got {fps}")
    arrays = [_check_frame(f, f"save_gif frames[{k}]") for k, f in enumerate(frames)]
    for k, a in enumerate(arrays):
        if a.shape != arrays[0].shape:
            raise ValueError(
                f"save_gif frames must share one shape: frames[{k}] has shape {a.shape}, "
                f"frames[0] has shape {arrays[0].shape}"
            )
    images = [Image.fromarray(np.ascontiguousarray(a), "RGB") for a in arrays]
    dest = Path(path)
    duration_ms = max(10, round(1000.0 / fps))
    atomic_write(
        dest,
        lambda fh: images[0].save(
            fh,
            format="GIF",
            save_all=True,
            append_images=images[1:],
            loop=0,
            duration=duration_ms,
        ),
        mode="wb",
    )
    return dest


def _imageio_ffmpeg():
    try:
        import imageio_ffmpeg
    except ImportError as exc:
        raise ImportError(
            "writing MP4 video needs imageio-ffmpeg, an optional extra: "
            "pip install -e '.[train]' in the colav checkout (or pip install imageio-ffmpeg; "
            "save_gif needs nothing)"
        ) from exc
    return imageio_ffmpeg


def save_mp4(
    frames: Iterable[np.ndarray],
    path: str | os.PathLike,
    *,
    fps: float = 20,
    quality: float = 7,
) -> Path:
    """Write ``frames`` as an H.264 MP4 video (yuv420p, plays in browsers), atomically.

    Frames are validated and encoded one by one as ``frames`` yields them, so a generator
    of an episode's frames is never held in memory whole. The video is written to a
    temporary file in the target directory and moved into place with ``os.replace``: a bad
    frame, a failing generator or an encoder error leaves either the old file or nothing,
    and no temporary file. Needs ``imageio-ffmpeg`` (the ``train`` extra:
    ``pip install -e ".[train]"``), which ships its own ffmpeg binary.

    :param frames: iterable of uint8 (H, W, 3) arrays, all the same shape, H and W even
        (H.264 in yuv420p has half-resolution chroma; ``render_rgb``'s default 600 x 600 is).
    :param path: destination file, ending in ``.mp4`` (its directory is created if missing).
    :param fps: playback rate [frames/s], > 0 (``1 / dt`` plays an episode in real time).
    :param quality: encoder quality in [1, 10], 10 best (libx264 CRF = 51·(1 − quality/10));
        7 keeps the thin region outlines crisp at about 2 MB per 200 frames of 600 x 600.
    :return: the destination path.
    """
    dest = Path(path)
    if dest.suffix.lower() != ".mp4":
        raise ValueError(f"save_mp4 writes MP4 video: path must end in .mp4, got {str(dest)!r}")
    fps = float(fps)
    if not (math.isfinite(fps) and fps > 0.0):
        raise ValueError(f"save_mp4 fps must be finite and > 0, got {fps}")
    if isinstance(quality, bool) or not isinstance(quality, (int, float, np.integer, np.floating)):
        raise ValueError(f"save_mp4 quality must be a number in [1, 10], got {quality!r}")
    quality = float(quality)
    if not (1.0 <= quality <= 10.0):
        raise ValueError(f"save_mp4 quality must be in [1, 10] (10 best), got {quality}")
    iio = _imageio_ffmpeg()

    dest.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{dest.name}.", suffix=".tmp", dir=dest.parent)
    os.close(fd)
    writer = None
    try:
        shape: tuple[int, ...] | None = None
        for k, frame in enumerate(frames):
            arr = _check_frame(frame, f"save_mp4 frames[{k}]")
            if shape is None:
                shape = arr.shape
                height, width = shape[:2]
                if height % 2 or width % 2:
                    raise ValueError(
                        f"save_mp4 frames need an even width and height (H.264 yuv420p), got "
                        f"(H, W) = ({height}, {width}): render with even sizes, e.g. "
                        f"render_rgb(scene, width={width + width % 2}, "
                        f"height={height + height % 2})"
                    )
                writer = iio.write_frames(
                    tmp,
                    (width, height),
                    fps=fps,
                    codec="libx264",
                    quality=quality,
                    macro_block_size=2,  # even sizes checked above: ffmpeg never rescales
                    output_params=["-f", "mp4", "-movflags", "+faststart"],
                )
                writer.send(None)  # start ffmpeg
            elif arr.shape != shape:
                raise ValueError(
                    f"save_mp4 frames must share one shape: frames[{k}] has shape {arr.shape}, "
                    f"frames[0] has shape {shape}"
                )
            writer.send(np.ascontiguousarray(arr))
        if writer is None:
            raise ValueError("save_mp4 needs at least one frame, got an empty sequence")
        writer.close()  # waits for ffmpeg to finish the file; raises if it failed
        writer = None
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, dest)
    except BaseException:
        if writer is not None:
            writer.close()
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return dest


@dataclass(frozen=True)
class EpisodeVideo:
    """What :func:`record_episode` wrote.

    :param path: the MP4 file
    :param frames: frames in the video
    :param steps: policy steps the episode lasted
    :param fps: playback rate [frames/s]
    :param terminated: the episode ended by termination (collision or success), not by
        truncation at ``max_cycles``
    """

    path: Path
    frames: int
    steps: int
    fps: float
    terminated: bool


def record_episode(
    env: Any,
    policy: Callable[..., Any],
    path: str | os.PathLike,
    *,
    seed: int | None = None,
    options: dict | None = None,
    every: int = 1,
    fps: float | None = None,
    episode: int = 0,
    quality: float = 7,
) -> EpisodeVideo:
    """Run one episode of ``env`` under ``policy`` and write it as an MP4 (:func:`save_mp4`).

    The first frame is the state at reset, then one frame every ``every`` policy steps, and
    always the final state. Frames are encoded as the episode runs (not held in memory).
    The env is reset with ``seed`` and ``options`` and left open (the caller closes it).

    :param env: a colav PettingZoo parallel env made with ``render_mode="rgb_array"``,
        shielded (:class:`shields.AvoidanceShield`, which draws Ω and W_i) or not.
    :param policy: ``obs (N, obs_dim) -> actions (N, n)``: the observations of
        ``env.agents`` stacked in that order, one row per agent. The batched policies of
        ``train.policies`` and ``train.evaluate.load_policy`` fit as they are; a policy
        with a true ``per_episode`` attribute (``train.policies.EpisodeRandomPolicy``) is
        called ``policy(obs[None], episode=[episode], t=[k])`` at step k, as the
        evaluation loop calls it, and its (1, N, n) result used.
    :param path: destination ``.mp4``.
    :param seed: ``env.reset(seed=seed)``; ``None`` continues the env's stream.
    :param options: ``env.reset(options=options)``.
    :param every: policy steps between frames, >= 1.
    :param fps: playback rate [frames/s]; ``None``: real time, ``1 / (every * env.dt)``.
    :param episode: the episode index passed to a ``per_episode`` policy.
    :param quality: encoder quality in [1, 10], as :func:`save_mp4`.
    :return: an :class:`EpisodeVideo` (path, frame and step counts, fps, how it ended).
    """
    render_mode = getattr(env, "render_mode", None)
    if render_mode != "rgb_array":
        raise ValueError(
            f"record_episode needs an env made with render_mode='rgb_array', got "
            f"render_mode={render_mode!r}: e.g. colav_v0.parallel_env(render_mode='rgb_array')"
        )
    if not callable(policy):
        raise ValueError(f"record_episode policy must be callable obs -> actions, got {policy!r}")
    if isinstance(every, bool) or not isinstance(every, (int, np.integer)) or every < 1:
        raise ValueError(f"record_episode every must be an int >= 1 [steps], got {every!r}")
    every = int(every)
    if fps is None:
        fps = 1.0 / (every * float(env.unwrapped.dt))
    per_episode = bool(getattr(policy, "per_episode", False))
    counts = {"frames": 0, "steps": 0, "terminated": False}

    def act(obs: dict, k: int) -> dict:
        agents = list(env.agents)
        stacked = np.stack([np.asarray(obs[a]) for a in agents])
        if per_episode:
            raw = np.asarray(policy(stacked[None], episode=np.array([episode]), t=np.array([k])))
            if raw.ndim != 3 or raw.shape[0] != 1:
                raise ValueError(
                    f"record_episode: a per_episode policy must return actions of shape "
                    f"(1, N, n) for observations of shape {stacked[None].shape}, got shape "
                    f"{raw.shape}"
                )
            acts = raw[0]
        else:
            acts = np.asarray(policy(stacked))
        if acts.ndim != 2 or acts.shape[0] != len(agents):
            raise ValueError(
                f"record_episode policy must return actions of shape (N, n) = "
                f"({len(agents)}, n) for observations of shape {stacked.shape}, got shape "
                f"{acts.shape}"
            )
        return {a: acts[i] for i, a in enumerate(agents)}

    def frames():
        obs, _ = env.reset(seed=seed, options=options)
        counts["frames"] += 1
        yield env.render()
        k = 0
        while env.agents:
            obs, _, terms, _, _ = env.step(act(obs, k))
            k += 1
            counts["steps"] = k
            if not env.agents:
                counts["terminated"] = any(terms.values())
            if k % every == 0 or not env.agents:
                counts["frames"] += 1
                yield env.render()

    out = save_mp4(frames(), path, fps=fps, quality=quality)
    return EpisodeVideo(
        path=out,
        frames=counts["frames"],
        steps=counts["steps"],
        fps=float(fps),
        terminated=bool(counts["terminated"]),
    )


class HumanViewer:
    """A matplotlib window showing frames as they come (``render_mode="human"``).

    Headless (matplotlib on a non-interactive backend such as Agg, e.g. no display): the
    first :meth:`show` warns once, naming the backend and what to use instead, and no
    window is drawn nor any pause taken from then on — nothing could be seen, and drawing
    to Agg cost ~0.1 s per step. Frames are still validated.

    :param fps: display rate [frames/s]; each :meth:`show` pauses ``1 / fps`` seconds.
    :param title: window title.
    """

    def __init__(self, *, fps: float = 20, title: str = "colav") -> None:
        fps = float(fps)
        if not (math.isfinite(fps) and fps > 0.0):
            raise ValueError(f"HumanViewer fps must be finite and > 0, got {fps}")
        self.fps = fps
        self.title = title
        self._fig: Any = None
        self._image: Any = None
        #: the non-interactive backend found on first use (then nothing is drawn), or None
        self.headless_backend: str | None = None

    @staticmethod
    def _pyplot():
        try:
            import matplotlib.pyplot as plt
        except ImportError as exc:
            raise ImportError(
                "HumanViewer (render_mode='human') needs matplotlib, an optional extra: "
                "pip install -e '.[train]' in the colav checkout (or use "
                "render_mode='rgb_array')"
            ) from exc
        return plt

    @staticmethod
    def _non_interactive_backend(fig) -> str | None:
        """The backend's name if ``fig``'s canvas cannot show a window (Agg, PDF, SVG, ...:
        no interactive framework), else None."""
        if type(fig.canvas).required_interactive_framework is None:
            import matplotlib

            return str(matplotlib.get_backend())
        return None

    def show(self, frame: np.ndarray) -> None:
        """Display a uint8 (H, W, 3) frame, opening the window on first use (or if closed)."""
        arr = _check_frame(frame, "HumanViewer.show frame")
        if self.headless_backend is not None:
            return  # warned once already: nothing can be shown
        plt = self._pyplot()
        if self._fig is None or not plt.fignum_exists(self._fig.number):
            fig, ax = plt.subplots(num=self.title)
            backend = self._non_interactive_backend(fig)
            if backend is not None:
                plt.close(fig)
                self.headless_backend = backend
                warnings.warn(
                    f"render_mode='human' cannot show anything: matplotlib's backend "
                    f"{backend!r} is non-interactive (no display?). Frames are not drawn from "
                    "now on. Use render_mode='rgb_array' and write a video "
                    "(colav_env.render.record_episode / save_mp4), or select an interactive "
                    "backend (MPLBACKEND=TkAgg or QtAgg, with a display).",
                    UserWarning,
                    stacklevel=2,
                )
                return
            self._fig = fig
            ax.set_axis_off()
            self._fig.subplots_adjust(left=0, right=1, bottom=0, top=1)
            self._image = ax.imshow(arr)
            plt.show(block=False)
        else:
            self._image.set_data(arr)
        plt.pause(1.0 / self.fps)

    def close(self) -> None:
        """Close the window (no-op if never opened)."""
        if self._fig is not None:
            self._pyplot().close(self._fig)
        self._fig = None
        self._image = None


def scene_of(core, b: int = 0, *, trail, regions=None, collided: bool = False) -> RenderScene:
    """The :class:`RenderScene` of scene ``b`` of a :class:`colav_env.core.BatchedCore`.

    Shared by every front that renders. A neighbour's measured position is drawn only where
    it is detected.

    :param trail: past positions of scene b (T, N, n)
    :param regions: ``(r, r_bar)`` of an installed shield, drawn as Ω and W_i, or ``None``
    :param collided: tint the frame as a collision
    """
    cfg = core.config
    reach = max(core.scene_extent(), 8.0) + 2.0
    r, r_bar = regions if regions is not None else (None, None)
    obstacles = None
    if core.K:
        obstacles = np.array([[*o.centre, o.radius] for o in core.obstacles])
    return RenderScene(
        positions=core.q[b].copy(),
        goals=core.goal[b].copy(),
        trails=np.asarray(trail),
        measured=np.where(core.detected()[b][:, :, None], core.q_meas[b], np.nan),
        r_star=cfg.r_star,
        r=r,
        r_bar=None if r_bar is None else np.asarray(r_bar),
        R=core.R.copy(),
        extent=(-reach, reach, -reach, reach),
        time=float(core.t[b]) * cfg.dt,
        collided=collided,
        obstacles=obstacles,
    )
