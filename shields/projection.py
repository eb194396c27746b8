"""The exact Euclidean projection onto a halfspace ∩ ball, in closed form (compiled).

A single-neighbour CBF-QP filter solves ``min ‖u − u⁰‖² s.t. aᵀu ≥ β, ‖u‖ ≤ μ`` at every
substep: the projection of the nominal control u⁰ onto the intersection of the CBF's
halfspace and the input ball. Both sets are convex, so the minimiser is unique and one of
four cases (KKT):

1. u⁰ is feasible: u = u⁰;
2. only the halfspace is active: u = u⁰ + (β − aᵀu⁰)/‖a‖² a, if that lies in the ball;
3. only the ball is active: u = μ u⁰/‖u⁰‖, if that lies in the halfspace;
4. both are active: u lies on the sphere ‖u‖ = μ and on the hyperplane aᵀu = β, i.e. on the
   (n−2)-sphere of centre c = β a/‖a‖² and radius ρ = √(μ² − β²/‖a‖²) in the hyperplane; the
   closest point to u⁰ is c + ρ d/‖d‖ with d the in-plane part of u⁰ − c (d ≠ 0 here: u⁰
   parallel to a is case 2 or 3; a rounding d = 0 takes a fixed in-plane direction).

If β > μ‖a‖ the halfspace misses the ball: the problem is infeasible (status
:data:`INFEASIBLE`; ``out`` is left to the caller's fallback). ``tests/test_projection.py``
checks every case against the QP solver daqp (through qpsolvers) on random instances.
"""

from __future__ import annotations

import math

import numpy as np

from colav_env._jit import inline, jit

__all__ = ["FEASIBLE", "HALFSPACE", "BALL", "BOTH", "INFEASIBLE", "project", "project_rows"]

#: which constraints are active at the projection (the case of the module docstring)
FEASIBLE, HALFSPACE, BALL, BOTH, INFEASIBLE = 0, 1, 2, 3, -1


@inline
def project(u0, a, beta, mu, n, out):
    """The projection of u0 (n,) onto {u: aᵀu ≥ β, ‖u‖ ≤ μ} into out (n,); returns the case
    (:data:`FEASIBLE` … :data:`BOTH`, or :data:`INFEASIBLE` with out untouched)."""
    aa = 0.0
    au = 0.0
    uu = 0.0
    for k in range(n):
        aa += a[k] * a[k]
        au += a[k] * u0[k]
        uu += u0[k] * u0[k]
    mu2 = mu * mu
    if aa == 0.0:  # no halfspace constraint (a = 0): feasible iff β ≤ 0
        if beta > 0.0:
            return INFEASIBLE
        scale = 1.0 if uu <= mu2 else mu / math.sqrt(uu)
        for k in range(n):
            out[k] = u0[k] * scale
        return FEASIBLE if uu <= mu2 else BALL
    if beta * beta > mu2 * aa and beta > 0.0:
        return INFEASIBLE
    if au >= beta and uu <= mu2:
        for k in range(n):
            out[k] = u0[k]
        return FEASIBLE
    # 2. the halfspace alone
    if au < beta:
        t = (beta - au) / aa
        pp = 0.0
        for k in range(n):
            out[k] = u0[k] + t * a[k]
            pp += out[k] * out[k]
        if pp <= mu2:
            return HALFSPACE
    # 3. the ball alone
    if uu > mu2:
        s = mu / math.sqrt(uu)
        if s * au >= beta:
            for k in range(n):
                out[k] = u0[k] * s
            return BALL
    # 4. both: the closest point of the sphere's section by the hyperplane
    rho = math.sqrt(max(mu2 - beta * beta / aa, 0.0))
    dd = 0.0  # d = the in-plane part of u0 − c = u0 − (aᵀu0/‖a‖²) a
    for k in range(n):
        d = u0[k] - (au / aa) * a[k]
        out[k] = d
        dd += d * d
    if dd == 0.0:  # only by rounding (u0 ∥ a is case 2 or 3): a fixed direction in the plane
        j = 0
        for k in range(n):
            if abs(a[k]) < abs(a[j]):
                j = k
        dd = 0.0
        for k in range(n):
            e = (1.0 if k == j else 0.0) - (a[j] / aa) * a[k]
            out[k] = e
            dd += e * e
    nd = math.sqrt(dd)
    for k in range(n):  # (n = 1: the section is the point c itself)
        out[k] = (beta / aa) * a[k] + (rho * (out[k] / nd) if nd > 0.0 else 0.0)
    return BOTH


@jit
def project_rows(u0, a, beta, mu, out, case):
    """:func:`project` for each row: u0, a, out (M, n); beta, mu (M,); case (M,) int64."""
    n = u0.shape[1]
    for m in range(u0.shape[0]):
        case[m] = project(u0[m], a[m], beta[m], mu[m], n, out[m])


def project_batch(u0, a, beta, mu) -> tuple[np.ndarray, np.ndarray]:
    """:func:`project_rows` on arrays (M, n), (M, n), (M,), (M,): (projections, cases)."""
    u0 = np.ascontiguousarray(u0, dtype=float)
    out = np.full_like(u0, np.nan)
    case = np.empty(len(u0), dtype=np.int64)
    project_rows(u0, np.ascontiguousarray(a, dtype=float), np.ascontiguousarray(beta, float),
                 np.ascontiguousarray(mu, float), out, case)  # fmt: skip
    return out, case
