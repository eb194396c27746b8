"""The exact inter-sample monitor: the smallest distance within a zero-order hold.

Under a hold of length h the relative position of two agents is the parabola
p + wτ + ½ατ², τ ∈ [0, h]; :func:`hold_min` finds its interior minimum exactly (the roots of
a cubic), and :func:`monotone_over_hold` is the cheap test that rules one out. The step
takes the sampled ends itself, so ``min_distance``, ``collision`` and ``cost`` see every
instant, not only the samples (``docs/sampled_data.md``).
"""

from __future__ import annotations

import math

from colav_env._jit import inline, jit

__all__ = ["cubic_coefficients", "monotone_over_hold", "hold_min", "hold_min_rows"]


@inline
def _cubic(c0, c1, c2, c3, t):
    return c0 + t * (c1 + t * (c2 + t * c3))


@inline
def cubic_coefficients(p, w, al, n):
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


@inline
def monotone_over_hold(c0, c1, c2, c3, hsub):
    """True when g keeps one sign on [0, h] (the common case): a lower bound >= 0 (the
    distance grows) or an upper bound < 0 (it shrinks) — then no interior minimum."""
    hh = hsub * hsub
    if c0 + min(c1, 0.0) * hsub + min(c2, 0.0) * hh >= 0.0:
        return True
    return c0 + max(c1, 0.0) * hsub + max(c2, 0.0) * hh + c3 * hh * hsub < 0.0


@jit
def hold_min(p, w, al, hsub, n):
    """Smallest distance ‖p + w τ + ½ α τ²‖ at an interior local minimum τ ∈ (0, h), or 1e300.

    Under a zero-order hold the relative position of two agents is this parabola in τ (p, w,
    α = relative position, velocity, acceleration at the hold's start, each (n,)). The
    squared distance has derivative 2 g(τ), g the cubic (p + wτ + ½ατ²)·(w + ατ); its interior
    minima are the −→+ sign changes of g. [0, h] is split at the roots of g' into pieces on
    which g is monotone, and a sign change on a piece is bisected to the last bit. The caller
    takes the end points (the substep samples) itself.
    """
    c0, c1, c2, c3 = cubic_coefficients(p, w, al, n)
    if monotone_over_hold(c0, c1, c2, c3, hsub):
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


@inline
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


@jit
def hold_min_rows(p, w, al, hsub, out):
    """:func:`_hold_min` for each row of p, w, α (M, n) into out (M,)."""
    for m in range(p.shape[0]):
        out[m] = hold_min(p[m], w[m], al[m], hsub, p.shape[1])
