"""The sampled-data lower bound of Lemma 4.1: the law (2)-(5) under a zero-order hold.

The simulation evaluates the law at sample times t_p = p·h (h = the physics substep, the
*hold*) and holds u constant until t_p + h. ``docs/sampled_data.md`` derives, in the steps of
the paper's proof of Lemma 4.1, that at any time t_f = t_N + s (s ∈ [0, h)) at which the
true distance first reaches r_ε, agent i's velocity component away from agent j satisfies

    β_ij(t_f) / ‖q_ij(t_f)‖  >=  μ̄_i F_i(m, s),                                   (S1)

    F_i(m, s) = (1 − k s) [ −a^m / k + h Σ_{l=1}^{m} a^{l−1} cos(c (s + l h) + φ) ]
                + s cos(c s + φ),

with ``a = 1 − k h``, ``c = (η_i + η_j)/r_ε``, ``φ = asin(Δ_i/r_ε)`` and
``m = ⌊(δ_i − s)/h⌋`` the number of whole holds in Lemma 4.1's window δ_i = θ_i r_ε/(η_i+η_j)
that precede the current one. Its h → 0 limit is the continuous bound

    F_i^c(δ) = −e^{−k δ}/k + ∫_0^δ e^{−k τ} cos(c τ + φ) dτ                        (S2)

which is (6) divided by μ̄_i ‖q_ij‖, i.e. ``S e^{−kδ}/(r_ε (k² + ω²))`` times the slack of
(10) (tested). Both bounds are non-decreasing in the window (F(m+1, s) − F(m, s) =
(1 − ks) h a^m (1 + cos(c(s + (m+1)h) + φ)) >= 0, dF^c/dδ = e^{−kδ}(1 + cos(cδ + φ)) >= 0),
so the admissible θ_i form an interval [θ_min, θ_max) and the smallest is found exactly.

All times are seconds, F is in seconds (μ̄ F is a speed, m/s). Functions here are pure
NumPy and vectorised over their array arguments.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "bound_hold",
    "bound_continuous",
    "curvature_bound",
    "certified_slack",
    "minimal_window",
    "N_CELLS",
]

Array = NDArray[np.floating]

#: cells per hold in the certified minimum over s ∈ [0, h] (see :func:`certified_slack`)
N_CELLS = 64


def bound_hold(m: ArrayLike, s: ArrayLike, *, k: float, c: float, phi: float, hold: float):
    """F_i(m, s) of (S1) [s], broadcast over ``m`` (int >= 0) and ``s`` (∈ [0, h]).

    :param m: whole holds in the window before the current one.
    :param s: time since the current hold began [s].
    :param k: k_i [1/s] with k h <= 1.
    :param c: (η_i + η_j)/r_ε [1/s].
    :param phi: asin(Δ_i/r_ε) [rad].
    :param hold: h [s] > 0.
    """
    m = np.asarray(m)
    s = np.asarray(s, dtype=float)
    a = 1.0 - k * hold
    z = a * np.exp(1j * c * hold)
    am = np.power(a, m)  # 0**0 = 1: the velocity at the window's first sample is unknown
    # Σ_{l=1}^{m} a^{l−1} e^{i(c(s + l h) + φ)} = e^{i(cs + ch + φ)} (1 − z^m)/(1 − z)
    geo = np.exp(1j * (c * s + c * hold + phi)) * (1.0 - np.power(z, m)) / (1.0 - z)
    return (1.0 - k * s) * (-am / k + hold * geo.real) + s * np.cos(c * s + phi)


def bound_continuous(delta_t: ArrayLike, *, k: float, c: float, phi: float):
    """F_i^c(δ) of (S2) [s]: the paper's bound (6) over μ̄_i ‖q_ij‖, for window δ [s]."""
    d = np.asarray(delta_t, dtype=float)
    lam = -k + 1j * np.asarray(c, dtype=float)
    integral = (np.exp(1j * phi) * np.expm1(lam * d) / lam).real
    return -np.exp(-k * d) / k + integral


def curvature_bound(*, k: float, c: ArrayLike, hold: float):
    """A bound on |∂²F_i(m, s)/∂s²| valid for every m [1/s]: 4c + c²/k + h c².

    From |∂_s Σ| <= c/k and |∂²_s Σ| <= c²/k for the bracket's sum (its weights add up to
    at most 1/k), ∂²[(1 − ks)g] = −2k g' + (1 − ks) g'' and ∂²[s cos(cs + φ)] =
    −2c sin − s c² cos.
    """
    c = np.asarray(c, dtype=float)
    return 4.0 * c + c * c / k + hold * c * c


def _grid(hold: float) -> tuple[Array, float]:
    s = hold * np.arange(N_CELLS + 1) / N_CELLS
    return s, hold / N_CELLS


def certified_slack(
    delta_t: ArrayLike, *, k: float, c: float, phi: float, hold: float
) -> NDArray[np.floating]:
    """A certified lower bound on min_{s ∈ [0, h)} F_i(⌊(δ − s)/h⌋, s) [s].

    On each of :data:`N_CELLS` cells [s_g, s_g+1] of the hold, the window holds at least
    m_g = ⌊(δ − s_g+1)/h⌋ whole holds (F is non-decreasing in m), and a smooth function lies
    above its chord minus L₂ (Δs)²/8 with L₂ = :func:`curvature_bound`; the bound is the
    smallest such value over the cells. For ``hold == 0`` it is F_i^c(δ) of (S2).

    :param delta_t: Lemma 4.1's window δ_i = θ_i r_ε/(η_i + η_j) [s], any shape.
    :return: the bound [s], the shape of ``delta_t``.
    """
    d = np.asarray(delta_t, dtype=float)
    if hold == 0.0:
        return bound_continuous(d, k=k, c=c, phi=phi)
    s, ds = _grid(hold)
    m = np.floor((d[..., None] - s[1:]) / hold)  # (..., G) whole holds in cell g
    valid = m >= 0
    m = np.where(valid, m, 0).astype(np.int64)
    lo = bound_hold(m, s[:-1], k=k, c=c, phi=phi, hold=hold)
    hi = bound_hold(m, s[1:], k=k, c=c, phi=phi, hold=hold)
    cell = np.minimum(lo, hi) - curvature_bound(k=k, c=c, hold=hold) * ds * ds / 8.0
    # a window shorter than the cell's end leaves that part of the hold uncovered
    cell = np.where(valid, cell, -np.inf)
    return cell.min(axis=-1)


def minimal_window(
    *, target: float, k: float, c: ArrayLike, phi: ArrayLike, hold: float, delta_max: ArrayLike
) -> Array:
    """The smallest window δ [s] whose :func:`certified_slack` exceeds ``target`` [s], per
    row of ``c``, ``phi``, ``delta_max`` (shape (M,)); NaN where no δ < ``delta_max`` does.

    An exact search, because the slack is non-decreasing in δ: feasibility is decided at
    δ_max itself, then

    - ``hold == 0``: bisection of F^c(δ) − target on [0, δ_max] (F^c(0) = −1/k < 0) to the
      last bit, returning the feasible end;
    - ``hold > 0``: per cell g, bisection on the least m with both chord ends above
      target + L₂Δs²/8 (F is non-decreasing in m), then δ = max_g (s_g+1 + m_g h).
    """
    c = np.atleast_1d(np.asarray(c, dtype=float))
    phi = np.atleast_1d(np.asarray(phi, dtype=float))
    dmax = np.atleast_1d(np.asarray(delta_max, dtype=float))
    if hold == 0.0:
        top = np.nextafter(dmax, 0.0)
        feasible = bound_continuous(top, k=k, c=c, phi=phi) > target
        lo, hi = np.zeros_like(top), top.copy()
        for _ in range(200):
            mid = 0.5 * (lo + hi)
            if not np.any((mid > lo) & (mid < hi)):
                break
            good = bound_continuous(mid, k=k, c=c, phi=phi) > target
            hi = np.where(good, mid, hi)
            lo = np.where(good, lo, mid)
        return np.where(feasible, hi, np.nan)
    s, ds = _grid(hold)
    c2, phi2 = c[:, None], phi[:, None]
    need = target + curvature_bound(k=k, c=c2, hold=hold) * ds * ds / 8.0  # (M, 1)
    m_top = np.floor(dmax / hold).astype(np.int64)[:, None] + 1  # (M, 1)

    def ok(m: NDArray) -> NDArray:
        lo_ = bound_hold(m, s[:-1], k=k, c=c2, phi=phi2, hold=hold)
        hi_ = bound_hold(m, s[1:], k=k, c=c2, phi=phi2, hold=hold)
        return np.minimum(lo_, hi_) > need

    top = np.broadcast_to(m_top, (c.size, N_CELLS))
    feasible = ok(top).all(axis=1)
    lo = np.full(top.shape, -1, dtype=np.int64)  # m = -1: not a window (never ok)
    hi = top.copy()  # ok where feasible
    while np.any(hi - lo > 1):
        mid = (lo + hi) // 2
        good = ok(np.maximum(mid, 0)) & (mid >= 0)
        hi = np.where(good, mid, hi)
        lo = np.where(good, lo, mid)
    window = np.max(s[1:] + hi * hold, axis=1)
    # floor((δ − s)/h) must see the m found despite rounding: nudge δ up by a few ulps
    window = window * (1.0 + 1e-12) + 1e-15
    return np.where(feasible & (window < dmax), window, np.nan)
