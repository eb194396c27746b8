"""The compiled sensing errors d_i of the built-in models (:mod:`colav_env.sensing`).

A model is flattened into *terms* (:func:`colav_env.sensing.compile_sensing`): each a
delay (``T_DELAY``: the observed agent's position k substeps ago from the history), a
uniform-ball noise (``T_NOISE``), a constant bias (``T_BIAS``) or an adversary
(``T_TANGENT``, ``T_FAR``, ``T_GREEDY``), with a coefficient (``Scaled``) — a ``Sum`` is its
terms in order. :func:`measure_scene` adds the terms of every agent's model. The NumPy forms of the
models (``UniformNoise.error``, ``TangentAdversary.error``) call :func:`noise_rows` and
:func:`adversary_rows`, so each formula exists once.

Neighbours: agent i observes every entity in its row of the neighbour table
(:mod:`colav_env.topology`: the other agents, slot m holding agent m for m < i and m + 1
otherwise — for the paper's two agents j = 1 − i — then the static obstacles) through its
own model, with fresh noise draws per observed neighbour, drawn in the order (i, m, term).
An obstacle's position is its centre and never changes, so a delay term adds nothing to its
measurement. ``q_meas`` is (B, N, M, n) with M = N − 1 + K.
"""

from __future__ import annotations

import math

import numpy as np

from colav_env._jit import inline, jit
from colav_env.numerics import norm_plain
from colav_env.rng import next_uniform

__all__ = [
    "T_DELAY",
    "T_NOISE",
    "T_BIAS",
    "T_TANGENT",
    "T_FAR",
    "T_GREEDY",
    "MAX_TERMS",
    "n_uniform_of",
    "noise_rows",
    "adversary_rows",
    "greedy_rows",
    "neighbour",
    "entity",
    "measure_scene",
    "err_norms",
    "measure_kernel",
]

T_DELAY, T_NOISE, T_BIAS, T_TANGENT, T_FAR, T_GREEDY = 0, 1, 2, 3, 4, 5
#: most terms one agent's model may flatten into
MAX_TERMS = 8


@inline
def n_uniform_of(n):
    """U[0,1) draws per noise sample in n dimensions (``UniformNoise.n_uniform``)."""
    return 2 if n == 2 else 2 * ((n + 1) // 2) + 1


@jit
def _ball_point(u, n, rho, out):
    """A point uniform in the open n-ball of radius rho from U[0,1) draws u, into out (n,).

    n = 2: polar, angle 2πu₀ and radius ρ√u₁. Otherwise: a Box–Muller Gaussian direction
    (pairs u₂ₚ, u₂ₚ₊₁) and radius ρ u_m^(1/n) (m = 2⌈n/2⌉). u < 1 keeps it open."""
    if n == 2:
        ang = 2 * math.pi * u[0]
        rad = rho * math.sqrt(u[1])
        out[0] = rad * math.cos(ang)
        out[1] = rad * math.sin(ang)
        return
    m = 2 * ((n + 1) // 2)
    for p in range(m // 2):
        rad = math.sqrt(-2.0 * math.log(1.0 - u[2 * p]))  # 1 - u in (0, 1]
        out[2 * p] = rad * math.cos(2 * math.pi * u[2 * p + 1])
        if 2 * p + 1 < n:
            out[2 * p + 1] = rad * math.sin(2 * math.pi * u[2 * p + 1])
    nrm = norm_plain(out, n)
    radius = u[m] ** (1.0 / n)
    for k in range(n):
        dirk = out[k] / nrm if nrm > 0 else (1.0 if k == 0 else 0.0)  # |z| = 0: probability 0
        out[k] = rho * (dirk * radius)


@jit
def _adversary_error(rel, n, delta, far, side, out):
    """The worst-case error of :class:`colav_env.sensing.TangentAdversary` into out (n,).

    rel = q_i − q_j (overwritten with its unit vector e). far: d = −Δ e. Tangent: for
    ‖rel‖ = D > Δ, d = (Δ²/D) e + Δ√(1 − Δ²/D²) p with p ⟂ e (e rotated +90° by ``side`` in
    the plane; in n ≥ 3 Gram–Schmidt of the first axis, or the second if e is along the
    first), so ∠(q_ij, q̂_ij) = asin(Δ/D); for D ≤ Δ, d = Δ e."""
    dist = norm_plain(rel, n)
    for k in range(n):
        rel[k] = rel[k] / dist if dist > 0 else (1.0 if k == 0 else 0.0)
    if far:
        for k in range(n):
            out[k] = -delta * rel[k]
        return
    if not dist > delta:
        for k in range(n):
            out[k] = delta * rel[k]
        return
    ratio = delta / dist
    perp = math.sqrt(min(max(1.0 - ratio * ratio, 0.0), 1.0))
    if n == 2:
        out[0] = delta * ratio * rel[0] + delta * perp * (-rel[1] * side)
        out[1] = delta * ratio * rel[1] + delta * perp * (rel[0] * side)
        return
    first = abs(rel[0]) <= 0.9
    dot = rel[0] if first else rel[1]
    pn = 0.0
    for k in range(n):
        ak = (1.0 if k == 0 else 0.0) if first else (1.0 if k == 1 else 0.0)
        pk = ak - dot * rel[k]
        pn += pk * pk
    pn = math.sqrt(pn)
    for k in range(n):
        ak = (1.0 if k == 0 else 0.0) if first else (1.0 if k == 1 else 0.0)
        out[k] = delta * ratio * rel[k] + delta * perp * ((ak - dot * rel[k]) / pn * side)


@jit
def _greedy_error(rel, vel, n, delta, side, out):
    """The error of :class:`colav_env.sensing.TangentAdversary` ``mode="greedy"`` into out
    (n,): the point of the error ball farthest from the observer's straight path ahead,
    i.e. the measurement moved Δ off the ray q_i + σ v̂_i (σ ≥ 0). rel = q_j − q_i
    (overwritten), vel = q̇_i. Observed agent behind the observer, or an observer at rest:
    straight away from it (the far error, sign reversed: rel points to j). Ahead on the line
    itself: Δ along the perpendicular of :func:`_adversary_error` (turned by ``side``)."""
    vn = norm_plain(vel, n)
    along = 0.0
    if vn > 0:
        for k in range(n):
            along += rel[k] * vel[k] / vn
    if along <= 0.0:
        dist = norm_plain(rel, n)
        for k in range(n):
            out[k] = delta * rel[k] / dist if dist > 0 else (delta if k == 0 else 0.0)
        return
    for k in range(n):
        rel[k] = rel[k] - along * vel[k] / vn  # the offset from the line
    pn = norm_plain(rel, n)
    if pn > 0:
        for k in range(n):
            out[k] = delta * rel[k] / pn
        return
    for k in range(n):  # on the line: any perpendicular, the tangent adversary's
        rel[k] = -vel[k] / vn
    _adversary_error(rel, n, 1.0, False, side, out)  # d = e/D + √(1 − 1/D²)p at D = 1: p
    for k in range(n):
        out[k] = delta * out[k]


@jit
def greedy_rows(rel, vel, delta, side, out):
    """:func:`_greedy_error` for rows rel = q_j − q_i, vel = q̇_i (B, n) (not modified)."""
    n = rel.shape[1]
    tmp = np.empty(n)
    for b in range(rel.shape[0]):
        for k in range(n):
            tmp[k] = rel[b, k]
        _greedy_error(tmp, vel[b], n, delta, side, out[b])


@jit
def noise_rows(u, n, rho, out):
    """:func:`_ball_point` for each row of u (B, n_uniform) into out (B, n)."""
    for b in range(u.shape[0]):
        _ball_point(u[b], n, rho, out[b])


@jit
def adversary_rows(rel, delta, far, side, out):
    """:func:`_adversary_error` for each row of rel (B, n) (not modified) into out (B, n)."""
    n = rel.shape[1]
    tmp = np.empty(n)
    for b in range(rel.shape[0]):
        for k in range(n):
            tmp[k] = rel[b, k]
        _adversary_error(tmp, n, delta, far, side, out[b])


@inline
def neighbour(i, m):
    """The agent in agent slot m of agent i: m for m < i, else m + 1 (the layout of
    :func:`colav_env.topology.topology`, which the kernels read)."""
    return m if m < i else m + 1


@inline
def entity(b, q, centres, N, j, k):
    """Coordinate k of entity j of scene b: agent j's position (j < N) or obstacle j − N's
    centre."""
    return q[b, j, k] if j < N else centres[j - N, k]


@inline
def measure_scene(b, q, v, hist, ptr, H, n, types, coef, kdel, fpar, state, q_meas, others,
                  centres, d, tmp):  # fmt: skip
    """Every agent's fresh measurement of every neighbour in scene b into q_meas (B, N, M, n)
    (``others`` (N, M): the neighbour table; ``centres`` the obstacles').

    ``d`` (n,) holds one pair's error; ``tmp`` (3n + 2,) is scratch: one term's error, its
    uniforms, a relative position. The per-pair body is written in the loop, not called, and
    the views are made once here: an ``inline="always"`` helper of this many array arguments
    cost its argument handling at each of the N(N − 1) calls per substep when this loop is
    compiled on its own (``measure_kernel``: 108 -> 42 ns per pair at N = 16, paper sensing,
    timed by ``benchmarks/measure_inline.py`` — in git before commit c1269f3, which removed
    it with the helper; inside the fused step kernel the two forms ran alike)."""
    N, M = q.shape[1], q_meas.shape[2]
    e = tmp[0:n]
    ub = tmp[n : 2 * n + 2]
    rel = tmp[2 * n + 2 : 3 * n + 2]
    for i in range(N):
        for m in range(M):
            j = others[i, m]
            for k in range(n):
                d[k] = 0.0
            for t in range(types.shape[1]):
                kind = types[i, t]
                if kind < 0:
                    break
                c = coef[i, t]
                if kind == T_DELAY:
                    if j < N:  # an obstacle's past position is its position
                        slot = (ptr - kdel[i, t]) % H
                        for k in range(n):
                            d[k] += c * (hist[b, slot, j, k] - q[b, j, k])
                elif kind == T_NOISE:
                    for k in range(n_uniform_of(n)):
                        ub[k] = next_uniform(state, b)
                    _ball_point(ub, n, fpar[i, t, 0], e)
                    for k in range(n):
                        d[k] += c * e[k]
                elif kind == T_BIAS:
                    for k in range(n):
                        d[k] += c * fpar[i, t, 2 + k]
                elif kind == T_GREEDY:
                    for k in range(n):
                        rel[k] = entity(b, q, centres, N, j, k) - q[b, i, k]
                    _greedy_error(rel, v[b, i], n, fpar[i, t, 0], fpar[i, t, 1], e)
                    for k in range(n):
                        d[k] += c * e[k]
                else:  # tangent / far adversary
                    for k in range(n):
                        rel[k] = q[b, i, k] - entity(b, q, centres, N, j, k)
                    _adversary_error(rel, n, fpar[i, t, 0], kind == T_FAR, fpar[i, t, 1], e)
                    for k in range(n):
                        d[k] += c * e[k]
            for k in range(n):
                q_meas[b, i, m, k] = entity(b, q, centres, N, j, k) + d[k]


@inline
def err_norms(b, q, q_meas, err_norm, others, centres, n, tmp):
    """‖d_ij‖ = ‖q̂_j − q_j‖ of the latest measurements of scene b into err_norm (B, N, M)."""
    N = q.shape[1]
    for i in range(N):
        for m in range(q_meas.shape[2]):
            j = others[i, m]
            for k in range(n):
                tmp[k] = q_meas[b, i, m, k] - entity(b, q, centres, N, j, k)
            err_norm[b, i, m] = norm_plain(tmp, n)


@jit
def measure_kernel(scenes, q, v, hist, ptr, types, coef, kdel, fpar, state, q_meas, err_norm,
                   others, centres):  # fmt: skip
    """Fresh measurements (every agent of every neighbour) for the listed scenes."""
    H, n = hist.shape[1], q.shape[2]
    d = np.empty(n)
    tmp = np.empty(3 * n + 2)
    for col in range(scenes.shape[0]):
        measure_scene(scenes[col], q, v, hist, ptr, H, n, types, coef, kdel, fpar, state,
                      q_meas, others, centres, d, tmp)  # fmt: skip
        err_norms(scenes[col], q, q_meas, err_norm, others, centres, n, tmp)
