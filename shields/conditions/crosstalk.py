"""How much crosstalk a design tolerates: Lemma 4.1 with N agents (``docs/n_agents.md``).

With N agents, agent i sums its detected neighbours' avoidance terms u^a_ij of eq. (5) and
scales the sum S_i into the ball of radius μ̄_i: u^a_i = S_i min(1, μ̄_i/‖S_i‖). While agent
j is in conflict (‖q̂_ij‖ < h_i, the term is μ̄_i ê_ij), the other terms add the *crosstalk*
p_ij = Σ_{l≠j} u^a_il. If ‖p_ij‖ <= ρ μ̄_i, then for any unit e with e·ê_ij >= cos φ,
0 <= φ < π/2, and any objective input ‖u^o_i‖ <= μ̄_i (:func:`pointwise_bound`),

    e·[(1 − ‖u^a_i‖/μ̄_i) u^o_i + u^a_i] >= μ̄_i (cos φ − 2ρ cos(φ/2)),

against μ̄_i cos φ for the lone pair. Lemma 4.1's bound (6) and the sampled-data bound (S1)
are integrals (sums) of that component with non-negative weights, so each loses 2ρ μ̄_i G_i,
G_i the *push weight* (:func:`shields.conditions.sampled.push_continuous`, ``push_hold``):

    β_ij(t_f)/‖q_ij(t_f)‖ >= μ̄_i (F_i − 2ρ G_i).

The largest tolerated share is therefore ρ_i = (F_i − t_i)/(2 G_i) with t_i the required
separating speed over μ̄_i (:func:`tolerance`); for ``hold > 0`` the same ratio over the
certified cells of ``docs/sampled_data.md`` Step 8, minimised. :func:`largest_crosstalk` is
the largest ρ any design with given detection radii can tolerate.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from shields.conditions._inputs import (
    as_agents,
    as_scalar,
    check_hold_margin,
    check_inputs,
    check_k_hold,
    others_max,
)
from shields.conditions.sampled import (
    _grid,
    bound_continuous,
    bound_hold,
    certified_slack,
    curvature_bound,
    push_continuous,
    push_curvature_bound,
    push_hold,
)

__all__ = ["RHO_LIMIT", "pointwise_bound", "tolerance", "largest_crosstalk"]

Array = NDArray[np.floating]

#: No design tolerates a crosstalk share ρ >= 1/2: cos φ − 2ρ cos(φ/2) = (2y + 1)(y − 1) <= 0
#: at ρ = 1/2 (y = cos(φ/2)), so the bound is negative for every window.
RHO_LIMIT = 0.5


def pointwise_bound(cos_phi: ArrayLike, rho: ArrayLike) -> Array:
    """The lower bound ``cos φ − ρ √(2 (1 + cos φ))`` = cos φ − 2ρ cos(φ/2) on the component,
    along a unit e with e·ê >= cos φ, of agent i's avoidance-plus-objective input over μ̄_i,
    for crosstalk ‖p‖ <= ρ μ̄_i (``docs/n_agents.md``, "The pointwise lemma").

    Valid for cos φ >= −1/2 and 0 <= ρ < 1, where it is increasing in cos φ; tight to first
    order in ρ. Broadcasts.
    """
    c = np.asarray(cos_phi, dtype=float)
    return c - np.asarray(rho, dtype=float) * np.sqrt(2.0 * (1.0 + c))


def tolerance(
    delta_t: ArrayLike, *, k: float, c: float, phi: float, hold: float, target: float = 0.0
) -> Array:
    """The largest crosstalk share ρ >= 0 with certified slack > ``target`` at window δ.

    ``hold == 0``: ρ = (F^c(δ) − t)/(2 G^c(δ)). ``hold > 0``: on each certified cell of the
    hold (``sampled.certified_slack``) both chord ends must clear the curvature allowance,
    which is affine in ρ, so ρ = min over cells and ends of
    (F − L_F Δs²/8 − t) / (2 (G + L_G Δs²/8)). The result is then lowered by a few ulps
    until ``certified_slack(δ, crosstalk=ρ) > target`` holds as computed; 0 where even ρ = 0
    leaves no slack above ``target`` (the design does not tolerate any push there).

    :param delta_t: Lemma 4.1's window δ_i [s], any shape.
    :param k: k_i [1/s].
    :param c: (η_i + max_j η_j)/r_ε [1/s].
    :param phi: asin(Δ_i/r_ε) [rad].
    :param hold: zero-order hold h >= 0 [s].
    :param target: required β_ij/(μ̄_i ‖q_ij‖) [s] (speed margin over μ̄_i).
    :return: ρ, the shape of ``delta_t``, in [0, 1/2).
    """
    d = np.asarray(delta_t, dtype=float)
    if hold == 0.0:
        num = bound_continuous(d, k=k, c=c, phi=phi) - target
        den = 2.0 * push_continuous(d, k=k, c=c, phi=phi)
        with np.errstate(divide="ignore", invalid="ignore"):
            rho = np.where(num > 0, num / den, 0.0)
    else:
        s, ds = _grid(hold)
        m = np.floor((d[..., None] - s[1:]) / hold)
        valid = (m >= 0).all(axis=-1)
        m = np.where(m >= 0, m, 0).astype(np.int64)
        allow_f = curvature_bound(k=k, c=c, hold=hold) * ds * ds / 8.0
        allow_g = push_curvature_bound(k=k, c=c, hold=hold) * ds * ds / 8.0
        rho = np.full(d.shape, np.inf)
        for ends in (s[:-1], s[1:]):
            num = bound_hold(m, ends, k=k, c=c, phi=phi, hold=hold) - allow_f - target
            den = 2.0 * (push_hold(m, ends, k=k, c=c, phi=phi, hold=hold) + allow_g)
            with np.errstate(divide="ignore", invalid="ignore"):
                r_ = np.where(num > 0, num / den, 0.0)
            rho = np.minimum(rho, r_.min(axis=-1))
        rho = np.where(valid, rho, 0.0)
    rho = np.clip(rho, 0.0, np.nextafter(RHO_LIMIT, 0.0))
    # the ratio is exact up to rounding: make the computed certified slack clear the target
    out = np.array(rho, dtype=float)
    for idx in np.ndindex(out.shape):
        r_ = float(out[idx])
        step = float(np.spacing(r_)) if r_ > 0 else 0.0
        while r_ > 0 and not (
            float(certified_slack(d[idx], k=k, c=c, phi=phi, hold=hold, crosstalk=r_)) > target
        ):
            r_ = max(r_ - step, 0.0)
            step *= 2.0
        out[idx] = r_
    return out


def largest_crosstalk(
    *,
    mu: Sequence[float],
    eta: Sequence[float],
    delta: Sequence[float],
    R: Sequence[float],
    r_star: float,
    eps: float = 0.01,
    hold: float = 0.0,
    speed_margin: float = 0.0,
    n_r: int = 400,
) -> tuple[float, float]:
    """The largest crosstalk share ρ (the same for every agent) that any design for this
    specification tolerates, and the r where it is reached: sup over r of min_i ρ_i at the
    largest window (9) allows, θ_i → min(R_i − Δ_i, ...)/r_ε − 1 (ρ_i is non-decreasing in
    θ_i, so the largest θ gives the largest tolerance).

    It is a supremum: :func:`shields.conditions.design` with ``crosstalk`` slightly below it
    succeeds, at or above it raises. Grid scan over r refined by bounded Brent. The inputs
    are checked as :func:`shields.conditions.design` checks them (ValueError naming the
    argument and its values; InfeasibleDesignError if k_i h > 1).

    :return: ``(rho, r)``; ``(0.0, nan)`` if no r admits a design at all.
    """
    from scipy.optimize import minimize_scalar

    mu_t = as_agents("mu", mu)
    n = len(mu_t)
    eta_t, delta_t, R_t = (as_agents(name, x, n) for name, x in
                           (("eta", eta), ("delta", delta), ("R", R)))  # fmt: skip
    r_star, eps = as_scalar("r_star", r_star), as_scalar("eps", eps)
    check_inputs(mu=mu_t, eta=eta_t, delta=delta_t, R=R_t, r_star=r_star, eps=eps)
    hold, speed_margin = check_hold_margin(hold, speed_margin)
    if isinstance(n_r, bool) or not isinstance(n_r, int | np.integer) or n_r < 2:
        raise ValueError(f"n_r must be an int >= 2 (grid points over r), got {n_r!r}")
    mu, eta, delta, R = (np.asarray(x, dtype=float) for x in (mu_t, eta_t, delta_t, R_t))
    k = mu / 2.0 / eta
    check_k_hold(tuple(float(x) for x in k), hold)
    eta_sum = eta + np.asarray(others_max(eta_t))
    limit = R - delta
    lo = max(r_star, float(delta.max()))
    hi = float(limit.min()) - eps
    if not hi > lo:
        return 0.0, math.nan
    target = speed_margin / (mu / 2.0)

    def rho_at(r: float) -> float:
        r_eps = r + eps
        if r < r_star or not r > delta.max() or not r_eps < limit.min():
            return -1.0
        out = math.inf
        for i in range(n):
            c = eta_sum[i] / r_eps
            phi = math.asin(delta[i] / r_eps)
            ub = math.asin(math.sqrt(r_eps**2 - delta[i] ** 2) / r_eps)
            theta = np.nextafter(min(limit[i] / r_eps - 1.0, ub), 0.0)
            base = float(certified_slack(theta / c, k=k[i], c=c, phi=phi, hold=hold))
            if not base > target[i]:
                return -1.0
            rho = float(tolerance(theta / c, k=k[i], c=c, phi=phi, hold=hold, target=target[i]))
            out = min(out, rho)
        return out

    rs = np.linspace(lo, hi, n_r)
    rs[0] = np.nextafter(lo, np.inf)
    vals = np.array([rho_at(float(r)) for r in rs])
    j = int(np.argmax(vals))
    if not vals[j] >= 0:
        return 0.0, math.nan
    a, b = rs[max(j - 1, 0)], rs[min(j + 1, rs.size - 1)]
    best_r, best = float(rs[j]), float(vals[j])
    res = minimize_scalar(lambda r: -rho_at(r), bounds=(a, b), method="bounded",
                          options={"xatol": 1e-10})  # fmt: skip
    if -res.fun > best:
        best_r, best = float(res.x), float(-res.fun)
    return best, best_r
