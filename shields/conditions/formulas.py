"""The closed forms of Theorem 4.1's conditions: the θ_i interval, the slack of (10), the
certified bound of Lemma 4.1 at a hold and under crosstalk, and the exact search for the
smallest admissible θ_i at a given r_ε; pure functions of numbers, no solver and no record.

Given the agents' control bounds μ_i [m/s²], velocity bounds η_i [m/s], sensing-error bounds
Δ_i [m], detection radii R_i [m], the antitarget radius r* [m] and the margin ε [m], Theorem
4.1 guarantees ``‖q_1 - q_2‖ > r`` for all t if, for both agents i (j the other one; for N
agents see :mod:`shields.conditions.solver`),

- ``r >= r*`` and ``r > Δ_i`` (Lemma 4.1),
- ``θ_i ∈ (0, asin(√(r_ε² - Δ_i²) / r_ε))`` with ``r_ε = r + ε``,
- (9)  ``r̄_i = (θ_i + 1) r_ε < R_i - Δ_i``,
- (10) ``(k_i + ω_ij Δ_i/S_i) cos θ_i + (ω_ij - k_i Δ_i/S_i) sin θ_i
  <= (k_i + ω_ij Δ_i/S_i) e^{k_i δ_i} - r_ε (k_i² + ω_ij²) / (k_i S_i)``,

where ``k_i = μ̄_i / η_i`` [1/s], ``μ̄_i = μ_i / 2``, ``S_i = √(r_ε² - Δ_i²)`` [m],
``ω_ij = -(η_i + η_j) / r_ε`` [rad/s] and ``δ_i = θ_i r_ε / (η_i + η_j)`` [s].

(10) is "the lower bound (6) on β_ij(t_f) is >= 0" rearranged. Writing
``A_i = k_i + ω_ij Δ_i/S_i`` and ``B_i = ω_ij - k_i Δ_i/S_i``, the bracket of (6) is::

    -η_i e^{-k_i δ_i} + μ̄_i S_i / (r_ε (k_i² + ω_ij²)) · (A_i - e^{-k_i δ_i}(A_i cos θ_i
                                                          + B_i sin θ_i))
      = μ̄_i S_i e^{-k_i δ_i} / (r_ε (k_i² + ω_ij²)) · slack_i,

    slack_i = A_i e^{k_i δ_i} - r_ε (k_i² + ω_ij²)/(k_i S_i) - (A_i cos θ_i + B_i sin θ_i),

using ``η_i / μ̄_i = 1 / k_i``. The prefactor is positive, so (6) >= 0 ⟺ slack_i >= 0 ⟺ (10):
the printed (10) is exactly (6) >= 0. (The intermediate display (8) has two typos -- ``e^{+kδ}``
and ``cos φ̄(t_f)`` in its second term -- but the expansion that follows it, and (6), are right.)
:func:`condition_10_slack` evaluates ``slack_i`` [1/s].

At θ → 0 the slack is ``-r_ε (k² + ω²)/(k S) < 0``, so θ_i = 0 never satisfies (10). The
bound (6) is non-decreasing in Lemma 4.1's window δ_i (its δ-derivative is
``e^{-kδ}(1 + cos(c δ + φ)) >= 0``, ``docs/sampled_data.md``), so the admissible θ_i form an
interval [θ_min, θ_max): the solver decides feasibility at θ_max and bisects to θ_min to the
last bit — an exact search, never a grid.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from shields.conditions._inputs import Agents, others_max
from shields.conditions.sampled import certified_slack, minimal_window

Array = NDArray[np.floating]


def theta_upper_bound(r_eps: ArrayLike, delta: ArrayLike) -> Array:
    """Upper end of θ_i's interval in Lemma 4.1 / Theorem 4.1: ``asin(√(r_ε² - Δ_i²) / r_ε)``.

    :param r_eps: r_ε = r + ε [m], any shape; must exceed ``delta``.
    :param delta: sensing-error bound Δ_i [m], broadcastable against ``r_eps``.
    :return: the (open) upper bound on θ_i [rad], broadcast shape.
    """
    r_eps = np.asarray(r_eps, dtype=float)
    delta = np.asarray(delta, dtype=float)
    return np.arcsin(np.sqrt(r_eps**2 - delta**2) / r_eps)


def condition_10_slack(
    theta: ArrayLike,
    *,
    r_eps: ArrayLike,
    k: ArrayLike,
    eta_sum: ArrayLike,
    delta: ArrayLike,
) -> Array:
    """Slack of inequality (10): right-hand side minus left-hand side [1/s].

    ``slack >= 0`` ⟺ (10) holds ⟺ the lower bound (6) on β_ij(t_f) is non-negative (see the
    module docstring for the derivation). All arguments broadcast together.

    :param theta: θ_i [rad].
    :param r_eps: r_ε = r + ε [m]; must exceed ``delta``.
    :param k: k_i = μ̄_i / η_i [1/s].
    :param eta_sum: η_i + η_j [m/s], so ω_ij = -eta_sum / r_ε and δ_i = θ_i r_ε / eta_sum.
    :param delta: Δ_i [m].
    :return: ``A e^{k δ_i} - r_ε (k² + ω²)/(k S) - (A cos θ + B sin θ)`` with
        ``S = √(r_ε² - Δ²)``, ``A = k + ω Δ/S``, ``B = ω - k Δ/S``; broadcast shape.
    """
    theta = np.asarray(theta, dtype=float)
    r_eps = np.asarray(r_eps, dtype=float)
    k = np.asarray(k, dtype=float)
    eta_sum = np.asarray(eta_sum, dtype=float)
    delta = np.asarray(delta, dtype=float)
    s = np.sqrt(r_eps**2 - delta**2)
    omega = -eta_sum / r_eps
    delta_t = theta * r_eps / eta_sum
    a = k + omega * delta / s
    b = omega - k * delta / s
    with np.errstate(over="ignore"):  # e^{k δ} -> inf gives slack -> ±inf: the right sign
        rhs = a * np.exp(k * delta_t) - r_eps * (k**2 + omega**2) / (k * s)
    lhs = a * np.cos(theta) + b * np.sin(theta)
    return rhs - lhs


def _theta_min_rows(
    r_eps: Array,
    *,
    k: float,
    eta_sum: float,
    delta: float,
    hold: float,
    target: float,
    crosstalk: float = 0.0,
) -> Array:
    """The smallest θ satisfying Lemma 4.1's condition at each r_ε (shape (M,)); NaN where
    no θ in (0, asin(√(r_ε² − Δ²)/r_ε)) does.

    The condition is "the certified lower bound on β_ij/(μ̄_i ‖q_ij‖) at the first contact
    with r_ε exceeds ``target``" (:func:`shields.conditions.sampled.certified_slack`): for
    ``hold == 0`` that is (6) > target, i.e. (10) when target = 0; for ``hold > 0`` the
    sampled-data bound (S1) of ``docs/sampled_data.md``; with ``crosstalk=ρ`` either bound
    less 2ρ times its push weight (``docs/n_agents.md``). All are non-decreasing in θ, so
    the search is exact (feasibility decided at the upper end of the θ interval, then
    bisection), never a grid.
    """
    r_eps = np.asarray(r_eps, dtype=float)
    c = eta_sum / r_eps
    phi = np.arcsin(delta / r_eps)
    ub = theta_upper_bound(r_eps, delta)
    window = minimal_window(
        target=target, k=k, c=c, phi=phi, hold=hold, delta_max=ub / c, crosstalk=crosstalk
    )
    theta = window * c
    if hold == 0.0:  # the printed (10) must hold on the stored θ too, despite rounding
        for _ in range(64):
            bad = condition_10_slack(theta, r_eps=r_eps, k=k, eta_sum=eta_sum, delta=delta) < 0
            if not np.any(bad):
                break
            theta = np.where(bad, np.nextafter(theta, np.inf), theta)
    return np.where(theta < ub, theta, np.nan)


def _minimal_theta(
    r_eps: float,
    *,
    k: float,
    eta_sum: float,
    delta: float,
    hold: float = 0.0,
    target: float = 0.0,
    crosstalk: float = 0.0,
) -> float | None:
    """:func:`_theta_min_rows` for one r_ε: the smallest admissible θ, or None."""
    t = _theta_min_rows(
        np.array([r_eps]),
        k=k,
        eta_sum=eta_sum,
        delta=delta,
        hold=hold,
        target=target,
        crosstalk=crosstalk,
    )[0]
    if np.isnan(t):
        return None
    # the bound evaluated on the stored θ as verify() does (θ/c need not give back the
    # window to the last bit)
    c, phi = eta_sum / r_eps, math.asin(delta / r_eps)
    ub = float(theta_upper_bound(r_eps, delta))
    for _ in range(64):
        if certified_slack(t / c, k=k, c=c, phi=phi, hold=hold, crosstalk=crosstalk) > target:
            break
        t = float(np.nextafter(t, np.inf))
    return float(t) if t < ub else None


def _ceil_to_step(x: float, step: float) -> float:
    """Round ``x`` up to a multiple of ``step`` (robust to ``x`` already on the grid)."""
    n = math.ceil(x / step - 1e-9)
    return round(n * step, 12)


def lemma_slack(
    theta: ArrayLike, *, r_eps: ArrayLike, k: ArrayLike, eta_sum: ArrayLike, delta: ArrayLike,
    hold: float, crosstalk: ArrayLike = 0.0,
) -> Array:  # fmt: skip
    """Certified lower bound on β_ij(t_f)/(μ̄_i ‖q_ij(t_f)‖) [s] at the first contact with
    r_ε, for θ_i at ``hold`` (:func:`shields.conditions.sampled.certified_slack`; at hold 0 the
    bound (6) over μ̄_i ‖q_ij‖), under a crosstalk push of up to ``crosstalk`` ρ μ̄_i
    (``docs/n_agents.md``; 0: the two-agent bound). Broadcasts; μ̄_i times it is the
    worst-case separating speed.
    """
    arrays = (theta, r_eps, k, eta_sum, delta, crosstalk)
    theta, r_eps, k, eta_sum, delta, rho = np.broadcast_arrays(
        *(np.asarray(x, dtype=float) for x in arrays)
    )
    out = np.empty(theta.shape)
    for idx in np.ndindex(theta.shape):
        c = float(eta_sum[idx] / r_eps[idx])
        phi = math.asin(delta[idx] / r_eps[idx])
        out[idx] = certified_slack(
            theta[idx] / c, k=float(k[idx]), c=c, phi=phi, hold=hold, crosstalk=float(rho[idx])
        )
    return out


def _others_max(eta: Agents) -> Agents:
    """η_i + max_{j≠i} η_j per agent: the fastest relative speed agent i must design for."""
    return tuple(e + o for e, o in zip(eta, others_max(eta), strict=True))
