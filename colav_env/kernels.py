"""Compiled (numba) kernels of the batched core.

The core runs a whole policy step — every physics substep of every scene: sensing, the
controller (default damped objective or the paper's law), exact ZOH integration, delay
history, then rewards, terminations, infos and observations — in one call of
:func:`step_kernel`, parallel over scenes. Built-in sensing models (``Exact``, ``Delay``,
``UniformNoise``, ``Bias``, ``TangentAdversary``, and ``Sum``/``Scaled`` of them) and
built-in controllers are compiled into flat parameter arrays by :func:`compile_sensing`;
any other model or controller makes the core take its NumPy path (``BatchedCore._step_numpy``),
which calls the Python protocol — same random stream, agreeing to rounding (tested).

The math exists once: the avoidance law (:func:`_law`), the noise sampler
(:func:`_ball_point`) and the adversary (:func:`_adversary_error`) are the functions
``shields.law.avoidance_control``, ``UniformNoise.error`` and ``TangentAdversary.error``
call too (through :func:`law_rows`, :func:`noise_rows`, :func:`adversary_rows`).

Randomness: each scene owns a xoshiro256** state (4 × uint64), seeded from
``numpy.random.SeedSequence(seed)``; :func:`draw_uniforms` and the kernels draw from it in
the same order, so both paths consume identical numbers.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from colav_env import sensing as S

__all__ = [
    "NotCompilable",
    "compile_sensing",
    "seed_states",
    "draw_uniforms",
    "reset_random_kernel",
    "measure_kernel",
    "step_kernel",
    "INFO_COLUMNS",
    "T_DELAY",
    "T_NOISE",
    "T_BIAS",
    "T_TANGENT",
    "T_FAR",
]

_jit = nb.njit(cache=True, fastmath=False, nogil=True)
_inline = nb.njit(cache=True, fastmath=False, nogil=True, inline="always")

INFO_COLUMNS = (
    "distance",
    "min_distance",
    "measured_distance",
    "collision",
    "cost",
    "detected",
    "at_goal",
    "success",
    "sensing_bound_exceeded",
    "shield_active",
    "avoidance",
    "in_conflict",
)
T_DELAY, T_NOISE, T_BIAS, T_TANGENT, T_FAR = 0, 1, 2, 3, 4
#: a measurement error counts as exceeding its declared bound Δ_i beyond Δ_i (1 + this)
BOUND_RTOL = 1e-9
#: per-agent diagnostics of a step (:attr:`colav_env.core.BatchedCore.diagnostics`)
DIAG_COLUMNS = ("max_error", "max_speed")

#: Velocity components below this [m/s] are set to exactly 0 after each substep. The
#: damping of eq. (2) decays a resting agent's velocity geometrically; without this it
#: reaches subnormal floats, where every arithmetic operation becomes ~100x slower. 1e-150
#: keeps squares normal and is physically zero (a metre in 3e142 years).
V_TINY = 1e-150
MAX_TERMS = 8


# ---------------------------------------------------------------------- RNG
def seed_states(seeds) -> np.ndarray:
    """(B, 4) uint64 xoshiro256** states, scene b from ``SeedSequence(seeds[b])``."""
    out = np.empty((len(seeds), 4), dtype=np.uint64)
    for b, s in enumerate(seeds):
        st = np.random.SeedSequence(s).generate_state(4, dtype=np.uint64)
        if not st.any():  # the all-zero state is the one xoshiro cannot leave
            st[0] = 1
        out[b] = st
    return out


@_inline
def _rotl(x, k):
    return (x << np.uint64(k)) | (x >> np.uint64(64 - k))


@_inline
def _next_uniform(state, b):
    """xoshiro256** step of scene b's state; returns a float64 in [0, 1)."""
    s0, s1, s2, s3 = state[b, 0], state[b, 1], state[b, 2], state[b, 3]
    result = _rotl(s1 * np.uint64(5), 7) * np.uint64(9)
    t = s1 << np.uint64(17)
    s2 ^= s0
    s3 ^= s1
    s1 ^= s2
    s0 ^= s3
    s2 ^= t
    s3 = _rotl(s3, 45)
    state[b, 0], state[b, 1], state[b, 2], state[b, 3] = s0, s1, s2, s3
    return float(result >> np.uint64(11)) * (1.0 / 9007199254740992.0)


@_jit
def _draw_uniforms(state, scenes, rows, K, out):
    for col in range(scenes.shape[0]):
        b = scenes[col]
        for r in range(rows):
            for k in range(K):
                out[r, col, k] = _next_uniform(state, b)


def draw_uniforms(state: np.ndarray, scenes: np.ndarray, rows: int, K: int) -> np.ndarray:
    """(rows, len(scenes), K) U[0,1) draws, each scene from its own stream, row-major."""
    out = np.empty((rows, len(scenes), K))
    if K:
        _draw_uniforms(state, np.asarray(scenes, dtype=np.int64), rows, K, out)
    return out


# ---------------------------------------------------------------------- sensing programs
class NotCompilable(TypeError):
    """A sensing model or controller the kernels do not know (the NumPy path runs it)."""


def compile_sensing(model, n: int, h: float, coef: float = 1.0) -> list[tuple]:
    """Flatten a built-in sensing model into terms ``(type, coef, k, rho, bias, radius,
    side)``; raises :class:`NotCompilable` for anything else."""
    if isinstance(model, S.Exact):
        return []
    if isinstance(model, S.Delay):
        return [(T_DELAY, coef, model.history_substeps(h), 0.0, None, 0.0, 0)]
    if isinstance(model, S.UniformNoise):
        return [(T_NOISE, coef, 0, model.rho, None, 0.0, 0)]
    if isinstance(model, S.Bias):
        model.n_uniform(n)  # checks the dimension
        return [(T_BIAS, coef, 0, 0.0, np.asarray(model.offset, float), 0.0, 0)]
    if isinstance(model, S.TangentAdversary):
        kind = T_TANGENT if model.mode == "tangent" else T_FAR
        return [(kind, coef, 0, 0.0, None, model.radius, model.side)]
    if isinstance(model, S.Sum):
        return [t for m in model.models for t in compile_sensing(m, n, h, coef)]
    if isinstance(model, S.Scaled):
        return compile_sensing(model.model, n, h, coef * model.factor)
    raise NotCompilable(f"{type(model).__name__} is not a built-in sensing model")


def pack_terms(programs: list[list[tuple]], n: int):
    """Arrays of the two agents' terms: types (2, T) int64 (-1 = none), coef (2, T),
    kdelay (2, T) int64, fparam (2, T, n + 2) = [rho or radius, side, bias...]."""
    T = max(1, max(len(p) for p in programs))
    if T > MAX_TERMS:
        raise NotCompilable(f"more than {MAX_TERMS} sensing terms")
    types = np.full((2, T), -1, dtype=np.int64)
    coef = np.zeros((2, T))
    kdel = np.zeros((2, T), dtype=np.int64)
    fpar = np.zeros((2, T, n + 2))
    for i, prog in enumerate(programs):
        for j, (kind, c, k, rho, bias, radius, side) in enumerate(prog):
            types[i, j] = kind
            coef[i, j] = c
            kdel[i, j] = k
            fpar[i, j, 0] = rho if kind == T_NOISE else radius
            fpar[i, j, 1] = side
            if bias is not None:
                fpar[i, j, 2:] = bias
    return types, coef, kdel, fpar


@_inline
def _norm(x, n):
    """‖x‖ as m‖x/m‖ (m = max|x_k|), as the NumPy path's scaled norms."""
    m = 0.0
    for k in range(n):
        a = abs(x[k])
        if a > m:
            m = a
    if m == 0.0:
        return 0.0
    acc = 0.0
    for k in range(n):
        y = x[k] / m
        acc += y * y
    return m * math.sqrt(acc)


@_inline
def _pnorm(x, n):
    """Plain ‖x‖ = sqrt(Σ x_k²), as ``np.linalg.norm`` on the NumPy path."""
    acc = 0.0
    for k in range(n):
        acc += x[k] * x[k]
    return math.sqrt(acc)


@_inline
def n_uniform_of(n):
    """U[0,1) draws per noise sample in n dimensions (``UniformNoise.n_uniform``)."""
    return 2 if n == 2 else 2 * ((n + 1) // 2) + 1


@_jit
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
    nrm = _pnorm(out, n)
    radius = u[m] ** (1.0 / n)
    for k in range(n):
        dirk = out[k] / nrm if nrm > 0 else (1.0 if k == 0 else 0.0)  # |z| = 0: probability 0
        out[k] = rho * (dirk * radius)


@_jit
def _adversary_error(rel, n, delta, far, side, out):
    """The worst-case error of :class:`colav_env.sensing.TangentAdversary` into out (n,).

    rel = q_i − q_j (overwritten with its unit vector e). far: d = −Δ e. Tangent: for
    ‖rel‖ = D > Δ, d = (Δ²/D) e + Δ√(1 − Δ²/D²) p with p ⟂ e (e rotated +90° by ``side`` in
    the plane; in n ≥ 3 Gram–Schmidt of the first axis, or the second if e is along the
    first), so ∠(q_ij, q̂_ij) = asin(Δ/D); for D ≤ Δ, d = Δ e."""
    dist = _pnorm(rel, n)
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


@_jit
def noise_rows(u, n, rho, out):
    """:func:`_ball_point` for each row of u (B, n_uniform) into out (B, n)."""
    for b in range(u.shape[0]):
        _ball_point(u[b], n, rho, out[b])


@_jit
def adversary_rows(rel, delta, far, side, out):
    """:func:`_adversary_error` for each row of rel (B, n) (not modified) into out (B, n)."""
    n = rel.shape[1]
    tmp = np.empty(n)
    for b in range(rel.shape[0]):
        for k in range(n):
            tmp[k] = rel[b, k]
        _adversary_error(tmp, n, delta, far, side, out[b])


@_inline
def _measure_agent(i, b, q, v, hist, ptr, H, n, types, coef, kdel, fpar, state, d, tmp):
    """Error d (n,) of agent i's measurement of agent j in scene b, drawing from state.

    ``tmp`` (3n + 2,) is scratch: one term's error, its uniforms, a relative position."""
    j = 1 - i
    e = tmp[0:n]
    ub = tmp[n : 2 * n + 2]
    rel = tmp[2 * n + 2 : 3 * n + 2]
    for k in range(n):
        d[k] = 0.0
    for t in range(types.shape[1]):
        kind = types[i, t]
        if kind < 0:
            break
        c = coef[i, t]
        if kind == T_DELAY:
            slot = (ptr - kdel[i, t]) % H
            for k in range(n):
                d[k] += c * (hist[b, slot, j, k] - q[b, j, k])
        elif kind == T_NOISE:
            for k in range(n_uniform_of(n)):
                ub[k] = _next_uniform(state, b)
            _ball_point(ub, n, fpar[i, t, 0], e)
            for k in range(n):
                d[k] += c * e[k]
        elif kind == T_BIAS:
            for k in range(n):
                d[k] += c * fpar[i, t, 2 + k]
        else:  # tangent / far adversary
            for k in range(n):
                rel[k] = q[b, i, k] - q[b, j, k]
            _adversary_error(rel, n, fpar[i, t, 0], kind == T_FAR, fpar[i, t, 1], e)
            for k in range(n):
                d[k] += c * e[k]


@_inline
def _measure_scene(b, q, v, hist, ptr, H, n, types, coef, kdel, fpar, state, q_meas, err_norm,
                   d, tmp):  # fmt: skip
    for i in range(2):
        _measure_agent(i, b, q, v, hist, ptr, H, n, types, coef, kdel, fpar, state, d, tmp)
        for k in range(n):
            q_meas[b, i, k] = q[b, 1 - i, k] + d[k]


@_inline
def _err_norms(b, q, q_meas, err_norm, n, tmp):
    """‖d_i‖ = ‖q̂_j − q_j‖ of the latest measurements of scene b."""
    for i in range(2):
        for k in range(n):
            tmp[k] = q_meas[b, i, k] - q[b, 1 - i, k]
        err_norm[b, i] = _pnorm(tmp, n)


@_jit
def measure_kernel(scenes, q, v, hist, ptr, types, coef, kdel, fpar, state, q_meas, err_norm):
    """Fresh measurements (both agents) for the listed scenes."""
    H, n = hist.shape[1], q.shape[2]
    d = np.empty(n)
    tmp = np.empty(3 * n + 2)
    for col in range(scenes.shape[0]):
        _measure_scene(scenes[col], q, v, hist, ptr, H, n, types, coef, kdel, fpar, state,
                       q_meas, err_norm, d, tmp)  # fmt: skip
        _err_norms(scenes[col], q, q_meas, err_norm, n, tmp)


# ---------------------------------------------------------------------- scenario
@_jit
def _normal_pair(state, b):
    u1 = 1.0 - _next_uniform(state, b)
    u2 = _next_uniform(state, b)
    rad = math.sqrt(-2.0 * math.log(u1))
    return rad * math.cos(2 * math.pi * u2), rad * math.sin(2 * math.pi * u2)


@_jit
def reset_random_kernel(scenes, state, L, clearance, q, goal, attempts):
    """Random crossing scenario for each listed scene; returns the first scene that failed
    to find a valid draw within ``attempts`` candidates, or -1.

    Each agent's path is a line through a crossing point c uniform in [-L/2, L/2]^n, in a
    uniform random direction; start and goal lie 0.4–0.9 L before and after c. A candidate
    is accepted when starts and goals lie in [-L, L]^n and are more than ``clearance``
    apart.
    """
    n = q.shape[2]
    c = np.empty(n)
    dirs = np.empty((2, n))
    st = np.empty((2, n))
    gl = np.empty((2, n))
    for col in range(scenes.shape[0]):
        b = scenes[col]
        ok = False
        for _ in range(attempts):
            for k in range(n):
                c[k] = -L / 2 + L * _next_uniform(state, b)
            for a in range(2):
                k = 0
                while k < n:
                    z0, z1 = _normal_pair(state, b)
                    dirs[a, k] = z0
                    if k + 1 < n:
                        dirs[a, k + 1] = z1
                    k += 2
                nrm = max(_pnorm(dirs[a], n), 1e-12)
                s = (0.4 + 0.5 * _next_uniform(state, b)) * L
                g = (0.4 + 0.5 * _next_uniform(state, b)) * L
                for k in range(n):
                    u = dirs[a, k] / nrm
                    st[a, k] = c[k] - s * u
                    gl[a, k] = c[k] + g * u
            inside = True
            for a in range(2):
                for k in range(n):
                    if abs(st[a, k]) > L or abs(gl[a, k]) > L:
                        inside = False
            if not inside:
                continue
            ds = 0.0
            dg = 0.0
            for k in range(n):
                ds += (st[0, k] - st[1, k]) ** 2
                dg += (gl[0, k] - gl[1, k]) ** 2
            if math.sqrt(ds) > clearance and math.sqrt(dg) > clearance:
                ok = True
                break
        if not ok:
            return b
        for a in range(2):
            for k in range(n):
                q[b, a, k] = st[a, k]
                goal[b, a, k] = gl[a, k]
    return -1


# ---------------------------------------------------------------------- exact monitor
@_inline
def _cubic(c0, c1, c2, c3, t):
    return c0 + t * (c1 + t * (c2 + t * c3))


@_inline
def _cubic_coefficients(p, w, al, n):
    """(c0, c1, c2, c3) of g(τ) = (p + wτ + ½ατ²)·(w + ατ) = c0 + c1 τ + c2 τ² + c3 τ³."""
    pw = 0.0
    pa = 0.0
    ww = 0.0
    wa = 0.0
    aa = 0.0
    for k in range(n):
        pw += p[k] * w[k]
        pa += p[k] * al[k]
        ww += w[k] * w[k]
        wa += w[k] * al[k]
        aa += al[k] * al[k]
    return pw, pa + ww, 1.5 * wa, 0.5 * aa


@_inline
def _monotone_over_hold(c0, c1, c2, c3, hsub):
    """True when g keeps one sign on [0, h] (the common case): a lower bound >= 0 (the
    distance grows) or an upper bound < 0 (it shrinks) — then no interior minimum."""
    hh = hsub * hsub
    if c0 + min(c1, 0.0) * hsub + min(c2, 0.0) * hh >= 0.0:
        return True
    return c0 + max(c1, 0.0) * hsub + max(c2, 0.0) * hh + c3 * hh * hsub < 0.0


@_jit
def _hold_min(p, w, al, hsub, n):
    """Smallest distance ‖p + w τ + ½ α τ²‖ at an interior local minimum τ ∈ (0, h), or 1e300.

    Under a zero-order hold the relative position of two agents is this parabola in τ (p, w,
    α = relative position, velocity, acceleration at the hold's start, each (n,)). The
    squared distance has derivative 2 g(τ), g the cubic (p + wτ + ½ατ²)·(w + ατ); its interior
    minima are the −→+ sign changes of g. [0, h] is split at the roots of g' into pieces on
    which g is monotone, and a sign change on a piece is bisected to the last bit. The caller
    takes the end points (the substep samples) itself.
    """
    c0, c1, c2, c3 = _cubic_coefficients(p, w, al, n)
    if _monotone_over_hold(c0, c1, c2, c3, hsub):
        return 1e300
    # roots of g'(τ) = c1 + 2 c2 τ + 3 c3 τ² inside (0, h) split [0, h] into monotone pieces
    qa, qb, qc = 3.0 * c3, 2.0 * c2, c1
    r1 = -1.0
    r2 = -1.0
    if qa != 0.0:
        disc = qb * qb - 4.0 * qa * qc
        if disc > 0.0:
            sq = math.sqrt(disc)
            qq = -0.5 * (qb + (sq if qb >= 0.0 else -sq))
            r1 = qq / qa
            r2 = qc / qq if qq != 0.0 else -1.0
    elif qb != 0.0:
        r1 = -qc / qb
    if r1 > r2:
        r1, r2 = r2, r1
    lo = 0.0
    best = 1e300
    if 0.0 < r1 < hsub:
        best = min(best, _piece_min(c0, c1, c2, c3, lo, r1, p, w, al, n))
        lo = r1
    if 0.0 < r2 < hsub and r2 > lo:
        best = min(best, _piece_min(c0, c1, c2, c3, lo, r2, p, w, al, n))
        lo = r2
    return min(best, _piece_min(c0, c1, c2, c3, lo, hsub, p, w, al, n))


@_inline
def _piece_min(c0, c1, c2, c3, lo, hi, p, w, al, n):
    """Distance at the −→+ sign change of the cubic g on [lo, hi] (g monotone there), by
    bisection to the last bit; 1e300 if g does not change sign from − to +."""
    if not (_cubic(c0, c1, c2, c3, lo) < 0.0 and _cubic(c0, c1, c2, c3, hi) > 0.0):
        return 1e300
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if mid <= lo or mid >= hi:
            break
        if _cubic(c0, c1, c2, c3, mid) < 0.0:
            lo = mid
        else:
            hi = mid
    best = 1e300
    for tau in (lo, hi):
        acc = 0.0
        for k in range(n):
            x = p[k] + tau * (w[k] + (0.5 * tau) * al[k])
            acc += x * x
        best = min(best, math.sqrt(acc))
    return best


@_jit
def hold_min_rows(p, w, al, hsub, out):
    """:func:`_hold_min` for each row of p, w, α (M, n) into out (M,)."""
    for m in range(p.shape[0]):
        out[m] = _hold_min(p[m], w[m], al[m], hsub, p.shape[1])


# ---------------------------------------------------------------------- the policy step
@_inline
def _law(x, n, mu_bar, r, h, R, ka, out):
    """u^a of eq. (5) into out (n,); returns ‖u^a‖/μ̄ (the shields.law arithmetic)."""
    m = 0.0
    for k in range(n):
        m = max(m, abs(x[k]))
    msafe = m if m > 0 else 1.0
    t = 0.0
    for k in range(n):
        y = x[k] / msafe
        t += y * y
    t = math.sqrt(t)
    s = m * t
    if s < h:
        if t > 0:
            for k in range(n):
                out[k] = mu_bar * ((x[k] / msafe) / t)
        else:
            for k in range(n):
                out[k] = mu_bar if k == 0 else 0.0
        return 1.0
    sc = min(max(s, h), R)
    s2c = sc * sc
    den = s2c - r * r
    gain = ka * (R * R - s2c) / den**3
    for k in range(n):
        out[k] = gain * x[k]
    return min(_pnorm(out, n) / mu_bar, 1.0)


@_jit
def law_rows(x, mu_bar, r, h, R, ka, out):
    """u^a of eq. (5) (:func:`_law`) for each row of x (M, n); parameters (M,)."""
    n = x.shape[1]
    for m in range(x.shape[0]):
        _law(x[m], n, mu_bar[m], r[m], h[m], R[m], ka[m], out[m])


@_jit
def _objective(a, mu_bar, n, out):
    """u^o = μ̄ a / max(1, ‖a‖) (the action map of eq. 2's objective) into out (n,)."""
    an = max(1.0, _norm(a, n))
    for k in range(n):
        out[k] = mu_bar * (a[k] / an)  # a/‖a‖ first: μ̄·a overflows for huge finite a


@_inline
def _begin_scene(b, q, goal, actions, mu_bar, n, uo, g_before, rel):
    """Objective controls of both agents into uo (2, n) and the distances to goal before the
    step into g_before (2,)."""
    for i in range(2):
        _objective(actions[b, i], mu_bar[i], n, uo[i])
        for k in range(n):
            rel[k] = goal[b, i, k] - q[b, i, k]
        g_before[i] = _pnorm(rel, n)


@_jit
def objective_rows(a, mu_bar, out):
    """:func:`_objective` for each row of a (M, n) with μ̄ (M,) into out (M, n)."""
    for m in range(a.shape[0]):
        _objective(a[m], mu_bar[m], a.shape[1], out[m])


@_inline
def _advance_scene(b, q, v, u, hist, slot, hsub, n):
    """Exact ZOH step of eq. (1) for both agents under u (2, n), velocities below V_TINY set
    to 0 (no subnormals), and the new positions written to history slot ``slot``."""
    for i in range(2):
        for k in range(n):
            q[b, i, k] += v[b, i, k] * hsub + (0.5 * hsub * hsub) * u[i, k]
            v[b, i, k] += u[i, k] * hsub
            if abs(v[b, i, k]) < V_TINY:
                v[b, i, k] = 0.0
            hist[b, slot, i, k] = q[b, i, k]


@_jit
def _obs_scene(b, q, v, goal, q_meas, Rdet, n, obs, rel):
    """The observations of scene b (layout of :class:`colav_env.ColavParallelEnv`)."""
    for k in range(n):
        rel[k] = q[b, 0, k] - q[b, 1, k]
    dist = _pnorm(rel, n)
    for i in range(2):
        det = dist <= Rdet[i]
        for k in range(n):
            obs[b, i, k] = goal[b, i, k] - q[b, i, k]
            obs[b, i, n + k] = v[b, i, k]
            obs[b, i, 2 * n + k] = (q_meas[b, i, k] - q[b, i, k]) if det else 0.0
        obs[b, i, 3 * n] = 1.0 if det else 0.0
        obs[b, i, 3 * n + 1] = 1.0 if i == 0 else 0.0
        obs[b, i, 3 * n + 2] = 1.0 if i == 1 else 0.0


@_jit
def _finish_scene(
    b, q, v, goal, q_meas, err_norm, t, min_dist, actions, Rdet, n,
    step_min, active, avoid, conflict, exceeded, g_before, S,
    r_star, r_cost, goal_tol, speed_tol, term_on_success, max_cycles, w,
    obs, reward, terminated, truncated, info, rel, tmp, at_goal, g_after,
):  # fmt: skip
    """End of a policy step of scene b: counters, rewards, episode end, infos, observations.

    ``step_min`` is the exact minimum true distance over the step (every hold interval, not
    only its samples); ``active`` (2,) the number of substeps with u^a ≠ 0, ``avoid`` (2,) the
    max ‖u^a‖/μ̄, ``conflict`` (2,) 1 if the perceived distance was inside h_i, ``exceeded``
    (2,) 1 if a measurement error exceeded its declared bound Δ_i."""
    _err_norms(b, q, q_meas, err_norm, n, tmp)
    t[b] += 1
    min_dist[b] = min(min_dist[b], step_min)
    both = True
    for i in range(2):
        for k in range(n):
            rel[k] = goal[b, i, k] - q[b, i, k]
        g_after[i] = _pnorm(rel, n)
        sp = _pnorm(v[b, i], n)
        at_goal[i] = 1.0 if (g_after[i] <= goal_tol and sp <= speed_tol) else 0.0
        both = both and at_goal[i] == 1.0
    collision = step_min <= r_star
    term = (both and term_on_success) or collision
    terminated[b] = term
    truncated[b] = (t[b] >= max_cycles) and not term
    for k in range(n):
        rel[k] = q[b, 0, k] - q[b, 1, k]
    dist_end = _pnorm(rel, n)
    for i in range(2):
        asq = 0.0  # effort of the saturated action u^o/μ̄ = a / max(1, ‖a‖) (no overflow)
        an = max(1.0, _norm(actions[b, i], n))
        for k in range(n):
            asq += (actions[b, i, k] / an) * (actions[b, i, k] / an)
        reward[b, i] = (
            w[0] * (g_before[i] - g_after[i])
            + w[1] * (1.0 if both else 0.0)
            - w[2] * (1.0 if collision else 0.0)
            - w[3] * asq
            - w[4]
        )
        for k in range(n):
            tmp[k] = q[b, i, k] - q_meas[b, i, k]
        info[b, i, 0] = dist_end
        info[b, i, 1] = min_dist[b]
        info[b, i, 2] = _pnorm(tmp, n)
        info[b, i, 3] = 1.0 if collision else 0.0
        info[b, i, 4] = 1.0 if step_min <= r_cost else 0.0
        info[b, i, 5] = 1.0 if dist_end <= Rdet[i] else 0.0
        info[b, i, 6] = at_goal[i]
        info[b, i, 7] = 1.0 if both else 0.0
        info[b, i, 8] = exceeded[i]
        info[b, i, 9] = active[i] / S
        info[b, i, 10] = avoid[i]
        info[b, i, 11] = conflict[i]
    _obs_scene(b, q, v, goal, q_meas, Rdet, n, obs, rel)


def _step_impl(
    q, v, goal, hist, ptr, q_meas, err_norm, t, min_dist, state, actions,
    mu_bar, k_gain, Rdet, bound, types, coef, kdel, fpar,
    shield_mode, shielded, r_law, h_law, ka,
    S, hsub, r_star, r_cost, goal_tol, speed_tol, term_on_success, max_cycles, w,
    obs, reward, terminated, truncated, info, diag, sc_vec, sc_agent,
):  # fmt: skip
    """One policy step of every scene (see the module docstring); writes the outputs.

    ``bound`` (2,) holds the declared Δ_i (1 + :data:`BOUND_RTOL`); ``diag`` (B, 2, 2) gets
    :data:`DIAG_COLUMNS` per agent. ``sc_vec`` (B, 11, 3n + 2) and ``sc_agent`` (B, 8, 2) are
    scratch space, so the loop allocates nothing.
    """
    B, n = q.shape[0], q.shape[2]
    H = hist.shape[1]
    for b in nb.prange(B):
        d = sc_vec[b, 0]
        tmp = sc_vec[b, 1]
        rel = sc_vec[b, 2]
        ua = sc_vec[b, 3]
        uo = sc_vec[b, 4:6]
        u = sc_vec[b, 6:8]
        p0 = sc_vec[b, 8]
        w0 = sc_vec[b, 9]
        a0 = sc_vec[b, 10]
        frac = sc_agent[b, 0]
        active = sc_agent[b, 1]
        avoid = sc_agent[b, 2]
        conflict = sc_agent[b, 3]
        g_before = sc_agent[b, 4]
        exceeded = sc_agent[b, 7]
        for i in range(2):
            active[i] = 0.0
            avoid[i] = 0.0
            conflict[i] = 0.0
            exceeded[i] = 0.0
            diag[b, i, 0] = 0.0
            diag[b, i, 1] = 0.0
        _begin_scene(b, q, goal, actions, mu_bar, n, uo, g_before, rel)
        step_min = 1e300  # finite: the kernel assumes no inf operands
        for k in range(n):
            rel[k] = q[b, 0, k] - q[b, 1, k]
        dist = _pnorm(rel, n)  # at the start of each substep: the previous substep's end
        for sub in range(S):
            for i in range(2):
                detected = dist <= Rdet[i]
                frac[i] = 0.0
                for k in range(n):
                    ua[k] = 0.0
                if shield_mode == 1 and shielded[i] and detected:
                    for k in range(n):
                        tmp[k] = q[b, i, k] - q_meas[b, i, k]
                    frac[i] = _law(tmp, n, mu_bar[i], r_law, h_law[i], Rdet[i], ka[i], ua)
                    if _pnorm(tmp, n) < h_law[i]:
                        conflict[i] = 1.0
                factor = max(1.0 - frac[i], 0.0)
                for k in range(n):
                    u[i, k] = factor * uo[i, k] + ua[k] - k_gain[i] * v[b, i, k]
            for k in range(n):
                p0[k] = q[b, 0, k] - q[b, 1, k]
                w0[k] = v[b, 0, k] - v[b, 1, k]
                a0[k] = u[0, k] - u[1, k]
            slot = (ptr + sub + 1) % H
            _advance_scene(b, q, v, u, hist, slot, hsub, n)
            _measure_scene(b, q, v, hist, slot, H, n, types, coef, kdel, fpar, state, q_meas,
                           err_norm, d, tmp)  # fmt: skip
            _check_scene(b, q, v, q_meas, bound, n, exceeded, diag)
            for k in range(n):
                rel[k] = q[b, 0, k] - q[b, 1, k]
            dist = _pnorm(rel, n)
            step_min = min(step_min, dist)
            c0, c1, c2, c3 = _cubic_coefficients(p0, w0, a0, n)
            if not _monotone_over_hold(c0, c1, c2, c3, hsub):  # rare: a closest approach
                step_min = min(step_min, _hold_min(p0, w0, a0, hsub, n))
            for i in range(2):
                if frac[i] > 0:
                    active[i] += 1.0
                avoid[i] = max(avoid[i], min(frac[i], 1.0))
        _diag_roots(b, diag)
        _finish_scene(
            b, q, v, goal, q_meas, err_norm, t, min_dist, actions, Rdet, n,
            step_min, active, avoid, conflict, exceeded, g_before, S,
            r_star, r_cost, goal_tol, speed_tol, term_on_success, max_cycles, w,
            obs, reward, terminated, truncated, info, rel, tmp, sc_agent[b, 5], sc_agent[b, 6],
        )  # fmt: skip


@_inline
def _check_scene(b, q, v, q_meas, bound, n, exceeded, diag):
    """Run-time checks after a substep of scene b: ‖d_i‖ = ‖q̂_j − q_j‖ against the declared
    bound (``exceeded``), and the step's largest squared error and speed into ``diag``."""
    for i in range(2):
        e2 = 0.0
        s2 = 0.0
        for k in range(n):
            x = q_meas[b, i, k] - q[b, 1 - i, k]
            e2 += x * x
            s2 += v[b, i, k] * v[b, i, k]
        if not e2 <= bound[i] * bound[i]:  # NaN counts as exceeded
            exceeded[i] = 1.0
        diag[b, i, 0] = max(diag[b, i, 0], e2)  # squares here; _diag_roots takes the roots
        diag[b, i, 1] = max(diag[b, i, 1], s2)


@_inline
def _diag_roots(b, diag):
    for i in range(2):
        diag[b, i, 0] = math.sqrt(diag[b, i, 0])
        diag[b, i, 1] = math.sqrt(diag[b, i, 1])


# ---- the same pieces row by row, for the NumPy path (user-defined models or controllers)
@_jit
def begin_rows(q, goal, actions, mu_bar, uo, g_before):
    """:func:`_begin_scene` for every scene: uo (B, 2, n), g_before (B, 2)."""
    n = q.shape[2]
    rel = np.empty(n)
    for b in range(q.shape[0]):
        _begin_scene(b, q, goal, actions, mu_bar, n, uo[b], g_before[b], rel)


@_jit
def advance_rows(q, v, u, hist, slot, hsub):
    """:func:`_advance_scene` for every scene under u (B, 2, n)."""
    for b in range(q.shape[0]):
        _advance_scene(b, q, v, u[b], hist, slot, hsub, q.shape[2])


@_jit
def diag_roots_rows(diag):
    """:func:`_diag_roots` for every scene (the NumPy path's end of step)."""
    for b in range(diag.shape[0]):
        _diag_roots(b, diag)


@_jit
def check_rows(q, v, q_meas, bound, exceeded, diag):
    """:func:`_check_scene` for every scene: exceeded (B, 2), diag (B, 2, 2)."""
    n = q.shape[2]
    for b in range(q.shape[0]):
        _check_scene(b, q, v, q_meas, bound, n, exceeded[b], diag)


@_jit
def finish_rows(
    q, v, goal, q_meas, err_norm, t, min_dist, actions, Rdet,
    step_min, active, avoid, conflict, exceeded, g_before, S,
    r_star, r_cost, goal_tol, speed_tol, term_on_success, max_cycles, w,
    obs, reward, terminated, truncated, info,
):  # fmt: skip
    """:func:`_finish_scene` for every scene; step_min (B,), the others (B, 2)."""
    n = q.shape[2]
    rel = np.empty(n)
    tmp = np.empty(3 * n + 2)
    at_goal = np.empty(2)
    g_after = np.empty(2)
    for b in range(q.shape[0]):
        _finish_scene(
            b, q, v, goal, q_meas, err_norm, t, min_dist, actions, Rdet, n,
            step_min[b], active[b], avoid[b], conflict[b], exceeded[b], g_before[b], S,
            r_star, r_cost, goal_tol, speed_tol, term_on_success, max_cycles, w,
            obs, reward, terminated, truncated, info, rel, tmp, at_goal, g_after,
        )  # fmt: skip


@_jit
def observations_rows(q, v, goal, q_meas, Rdet, obs):
    """:func:`_obs_scene` for every scene into obs (B, 2, 3n + 3) float32."""
    n = q.shape[2]
    rel = np.empty(n)
    for b in range(q.shape[0]):
        _obs_scene(b, q, v, goal, q_meas, Rdet, n, obs, rel)


# The state is finite by construction (actions are validated, every division is guarded), so
# the kernel may assume no NaN/inf operands; with NumPy's error model (no Python exception
# checks on divisions) that lets LLVM keep the substep loop branch-light: ~3x faster.
# Neither flag reorders arithmetic, so results stay those of the NumPy path (tested).
_KERNEL_FLAGS = dict(cache=True, nogil=True, error_model="numpy", fastmath={"nnan", "ninf"})


def _variant(func, name: str):
    """A copy of ``func`` under its own name. numba keys its on-disk cache by the Python
    function's qualified name: two dispatchers built from one function (serial and
    ``parallel=True``) would share one cache entry, and whichever compiled first would be
    served to both (measured: a 4096-scene step 7x slower after a small-batch run)."""
    import types

    copy = types.FunctionType(func.__code__, func.__globals__, name, func.__defaults__)
    copy.__qualname__ = name
    copy.__doc__ = func.__doc__
    return copy


step_kernel_serial = nb.njit(**_KERNEL_FLAGS)(_variant(_step_impl, "_step_impl_serial"))
step_kernel_parallel = nb.njit(parallel=True, **_KERNEL_FLAGS)(
    _variant(_step_impl, "_step_impl_parallel")
)


def step_kernel(*args, parallel: bool) -> None:
    """Run :func:`_step_impl` serially (small batches) or over numba's thread pool."""
    (step_kernel_parallel if parallel else step_kernel_serial)(*args)
