"""Design solver for Theorem 4.1: pick r, θ_i and the conflict radii r̄_i from (9)-(10).

Given the agents' control bounds μ_i [m/s²], velocity bounds η_i [m/s], sensing-error bounds
Δ_i [m], detection radii R_i [m], the antitarget radius r* [m] and the margin ε [m], Theorem
4.1 guarantees ``‖q_1 - q_2‖ > r`` for all t if, for both agents i (j the other one; for N
agents see below),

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

**Sampled data.** ``design(..., hold=h)`` replaces (10) by the sampled-data condition (S1) of
``docs/sampled_data.md`` (:mod:`shields.conditions.sampled`): the law evaluated every h seconds
and held in between keeps the true distance > r + ε at all times. ``speed_margin`` asks the
worst-case separating speed at r_ε to exceed a margin [m/s].

**Objective.** With ``r=None`` the solver minimises the largest conflict radius,
``max_i r̄_i``, over r (θ_i minimal for (10) at each r), by a grid scan over the admissible
r interval (completed with every r where an agent's solvability changes, found by bisection)
refined with :func:`scipy.optimize.minimize_scalar` (bounded). Why minimax: the paper
"minimises the conflict radii" without saying how; among the candidates, only this one
reproduces its reported r = 2.33 m when evaluated the way its numbers are reported (r on a
0.01 m grid, θ_i rounded *up* to 0.01 rad): ``max r̄`` over that grid is smallest at r = 2.33
(θ = (0.63, 0.66), r̄ = (3.814, 3.884) m), whereas ``r̄_1 + r̄_2`` is smallest at r = 2.25.
Without the rounding the objective is very flat: the continuous minimax optimum is
r ≈ 2.29 m with ``max r̄`` ≈ 3.8813 m, versus 3.8839 m at r = 2.33 m.

**The paper's numbers at r = 2.33 m, ε = 0.01 m** (μ = (50, 60), η = (4, 5), Δ = (1.5, 1.5)):
the minimal θ are (0.62493, 0.65980) rad and r̄ = (3.8023, 3.8839) m. The paper reports
θ = (0.63, 0.66), i.e. θ rounded *up* (θ_1 = 0.6249 rounds to nearest as 0.62), and
r̄ = (3.81, 3.88) = ((0.63 + 1), (0.66 + 1)) · 2.34 computed from the rounded θ.
``design(..., theta_step=0.01)`` reproduces that reporting convention exactly.

**N agents** (``docs/n_agents.md``). Every per-agent argument is a sequence of length N >= 2
(the paper: N = 2). Agent i designs against its fastest neighbour: η_j in ω_ij, δ_i, (10)
and (S1) becomes ``max_{j≠i} η_j`` (Lemma 4.1 holds for any bound on the other agent's
speed), so for N = 2 everything is the paper's. r is common to all agents; (9) and the
θ_i interval are per agent. ``design(..., crosstalk=ρ)`` asks each agent to keep its bound
when its other neighbours push with up to ρ_i μ̄_i (:mod:`shields.conditions.crosstalk`);
:attr:`Design.crosstalk` is the share a design tolerates, which the N-agent shield's run-time
certificate checks.

Run ``python -m shields.conditions --help`` for the command-line front end.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import minimize_scalar

from shields.conditions._inputs import (
    Agents,
    InfeasibleDesignError,
    as_agents,
    as_scalar,
    as_shares,
    check_hold_margin,
    check_inputs,
    check_k_hold,
    others_max,
)
from shields.conditions.crosstalk import RHO_LIMIT, largest_crosstalk, tolerance
from shields.conditions.sampled import certified_slack, minimal_window

__all__ = [
    "Design",
    "InfeasibleDesignError",
    "design",
    "condition_10_slack",
    "crosstalk_tolerance",
    "largest_crosstalk",
    "lemma_slack",
    "theta_upper_bound",
    "OBJECTIVE_MINIMAX",
    "main",
]

Array = NDArray[np.floating]
Pair = Agents  # the name from the two-agent solver

#: The ``objective`` string of designs whose r was chosen by :func:`design` (``r=None``).
OBJECTIVE_MINIMAX = (
    "minimise max_i r_bar_i over r >= max(r_star, Delta_i) with r + eps < "
    "R_i - Delta_i, theta_i = the smallest theta satisfying (10) at that r"
)

# r grid for the global scan before the bounded refinement of the objective (θ_i(r) itself
# is exact at every r).
_N_R = 400


# --------------------------------------------------------------------------------------------
# Pure math
# --------------------------------------------------------------------------------------------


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


# --------------------------------------------------------------------------------------------
# Design record
# --------------------------------------------------------------------------------------------


_as_agents = as_agents
_as_pair = _as_agents  # the two-agent solver's name
_as_shares = as_shares
_as_scalar = as_scalar
_check_inputs = check_inputs


def _others_max(eta: Agents) -> Agents:
    """η_i + max_{j≠i} η_j per agent: the fastest relative speed agent i must design for."""
    return tuple(e + o for e, o in zip(eta, others_max(eta), strict=True))


@dataclass(frozen=True, kw_only=True)
class Design:
    """A design (r, θ_i, r̄_i) for Theorem 4.1 and the specification it was solved for.

    Per-agent fields are tuples of length N >= 2, ``(agent 1, ..., agent N)``; the paper's
    pairs are N = 2. Construct with :func:`design`; check with :meth:`verify`.
    ``__post_init__`` only normalises and sign-checks the numbers; the theorem's conditions are
    checked by :meth:`verify` (which :func:`design` calls before returning).

    :param r: radius of the avoidance region Ω [m]; the guarantee is ``‖q_i - q_j‖ > r``.
    :param theta: θ_i [rad] (Lemma 4.1).
    :param r_bar: conflict radii r̄_i = (θ_i + 1)(r + ε) [m] (9).
    :param h: h_i = r̄_i + Δ_i [m], where the avoidance law (4)-(5) saturates.
    :param k: damping gains k_i = μ̄_i / η_i [1/s] (Lemma 3.1).
    :param eta: velocity bounds η_i [m/s].
    :param mu: control bounds μ_i [m/s²].
    :param delta: sensing-error bounds Δ_i [m] (``‖d_i‖ <= Δ_i``).
    :param R: detection radii R_i [m].
    :param eps: ε > 0 [m], r_ε = r + ε.
    :param r_star: antitarget radius r* [m] (collision at distance <= r*).
    :param objective: how r was chosen (:data:`OBJECTIVE_MINIMAX` or a fixed-r note).
    :param hold: the zero-order hold h [s] the design was solved for (0: continuous time).
    :param speed_margin: the worst-case separating speed kept at r_ε [m/s].
    :param crosstalk_target: the crosstalk share ρ_i each agent was solved to tolerate
        (``design(crosstalk=...)``; default zeros: the two-agent condition).
    """

    r: float
    theta: Agents
    r_bar: Agents
    h: Agents
    k: Agents
    eta: Agents
    mu: Agents
    delta: Agents
    R: Agents
    eps: float
    r_star: float
    objective: str
    hold: float = 0.0
    speed_margin: float = 0.0
    crosstalk_target: Agents = ()

    def __post_init__(self) -> None:
        mu = _as_agents("mu", self.mu)
        object.__setattr__(self, "mu", mu)
        for name in ("theta", "r_bar", "h", "k", "eta", "delta", "R"):
            object.__setattr__(self, name, _as_agents(name, getattr(self, name), len(mu)))
        target = self.crosstalk_target
        if isinstance(target, tuple | list) and len(target) == 0:
            target = 0.0
        target = _as_shares("crosstalk_target", target, len(mu))
        object.__setattr__(self, "crosstalk_target", target)
        for name in ("r", "eps", "r_star", "hold", "speed_margin"):
            object.__setattr__(self, name, _as_scalar(name, getattr(self, name)))
        if self.hold < 0 or self.speed_margin < 0:
            raise ValueError(
                f"hold and speed_margin must be >= 0, got hold={self.hold}, "
                f"speed_margin={self.speed_margin}"
            )
        if not isinstance(self.objective, str):
            raise ValueError(f"objective must be a str, got {self.objective!r}")
        _check_inputs(
            mu=self.mu, eta=self.eta, delta=self.delta, R=self.R, r_star=self.r_star, eps=self.eps
        )

    # ---- derived quantities ---------------------------------------------------------------

    @property
    def n_agents(self) -> int:
        """N, the number of agents."""
        return len(self.mu)

    @property
    def mu_bar(self) -> Agents:
        """μ̄_i = μ_i / 2 [m/s²], the bound on the objective and avoidance inputs (eq. 2)."""
        return tuple(m / 2.0 for m in self.mu)

    @property
    def r_eps(self) -> float:
        """r_ε = r + ε [m]."""
        return self.r + self.eps

    @property
    def eta_sum(self) -> Agents:
        """η_i + max_{j≠i} η_j [m/s]: the largest relative speed agent i designs for (for
        N = 2, η_1 + η_2 for both agents)."""
        return _others_max(self.eta)

    @property
    def omega(self) -> float:
        """ω = -(η_i + η_j) / r_ε [rad/s] of the fastest pair: for N = 2 the paper's ω_12
        (the same for both agents); per agent it is ``-eta_sum[i] / r_eps``."""
        return -max(self.eta_sum) / self.r_eps

    @property
    def delta_time(self) -> Agents:
        """δ_i = θ_i r_ε / (η_i + max_j η_j) [s], Lemma 4.1's look-back time (not Δ_i)."""
        return tuple(t * self.r_eps / s for t, s in zip(self.theta, self.eta_sum, strict=True))

    @property
    def theta_max(self) -> Agents:
        """Open upper bounds asin(√(r_ε² - Δ_i²)/r_ε) on θ_i [rad] (requires r_ε > Δ_i)."""
        ub = theta_upper_bound(self.r_eps, np.asarray(self.delta))
        return tuple(float(x) for x in ub)

    @property
    def slack_10(self) -> Agents:
        """Slack of (10) per agent [1/s] (>= 0 iff (10) holds); see :func:`condition_10_slack`."""
        s = condition_10_slack(
            np.asarray(self.theta),
            r_eps=self.r_eps,
            k=np.asarray(self.k),
            eta_sum=np.asarray(self.eta_sum),
            delta=np.asarray(self.delta),
        )
        return tuple(float(x) for x in s)

    def separation_speed(self, hold: float | None = None, crosstalk: Any = 0.0) -> Agents:
        """Certified worst-case β_ij/‖q_ij‖ [m/s] per agent when the distance first reaches
        r_ε, with the law held for ``hold`` seconds (default: the design's own hold) and the
        other neighbours pushing with up to ``crosstalk`` ρ_i μ̄_i (scalar or per agent;
        default 0, the two-agent lemma).

        Positive for every agent ⟺ the guarantee ‖q_i − q_j‖ > r_ε holds at that hold
        (``docs/sampled_data.md``, ``docs/n_agents.md``); the design keeps it above
        ``speed_margin`` at its ``crosstalk_target``.
        """
        hold = self.hold if hold is None else _as_scalar("hold", hold)
        rho = _as_shares("crosstalk", crosstalk, self.n_agents)
        s = lemma_slack(
            np.asarray(self.theta),
            r_eps=self.r_eps,
            k=np.asarray(self.k),
            eta_sum=np.asarray(self.eta_sum),
            delta=np.asarray(self.delta),
            hold=hold,
            crosstalk=np.asarray(rho),
        )
        return tuple(float(m * x) for m, x in zip(self.mu_bar, s, strict=True))

    @property
    def crosstalk(self) -> Agents:
        """ρ_i [-]: the largest crosstalk share each agent tolerates at the design's hold and
        speed margin (:meth:`crosstalk_tolerance`). The N-agent certificate: while agent j is
        in conflict with i (‖q̂_ij‖ < h_i), the sum p_ij of i's other avoidance terms must
        satisfy ‖p_ij‖ <= ρ_i μ̄_i. 0 where the design has no slack to spare."""
        return self.crosstalk_tolerance()

    def crosstalk_tolerance(
        self, hold: float | None = None, speed_margin: float | None = None
    ) -> Agents:
        """ρ_i >= 0 per agent: the largest share with certified separating speed
        > ``speed_margin`` (default: the design's) at ``hold`` (default: the design's) under
        a crosstalk push ‖p_ij‖ <= ρ_i μ̄_i (:func:`shields.conditions.crosstalk.tolerance`;
        ``docs/n_agents.md``). 0 for an agent with no slack above the margin, and for every
        agent if k_i h > 1 at that hold."""
        hold = self.hold if hold is None else _as_scalar("hold", hold)
        margin = self.speed_margin if speed_margin is None else speed_margin
        margin = _as_scalar("speed_margin", margin)
        if hold < 0 or margin < 0:
            raise ValueError(f"hold and speed_margin must be >= 0, got {hold}, {margin}")
        if any(k * hold > 1.0 for k in self.k):
            return (0.0,) * self.n_agents
        out = []
        for i in range(self.n_agents):
            c = self.eta_sum[i] / self.r_eps
            phi = math.asin(self.delta[i] / self.r_eps)
            rho = tolerance(
                self.theta[i] / c,
                k=self.k[i],
                c=c,
                phi=phi,
                hold=hold,
                target=margin / self.mu_bar[i],
            )
            out.append(float(rho))
        return tuple(out)

    def covers_hold(self, hold: float) -> list[str]:
        """Why this design does not guarantee safety at ``hold`` [s] (empty if it does):
        k_i h <= 1 and a positive :meth:`separation_speed` at that hold."""
        out = []
        for i in range(self.n_agents):
            if self.k[i] * hold > 1.0:
                out.append(f"k_{i + 1} * h = {self.k[i] * hold:.6g} > 1 (Lemma 3.1)")
        if not out:
            sep = self.separation_speed(hold)
            for i in range(self.n_agents):
                if not sep[i] > 0.0:
                    out.append(
                        f"agent {i + 1}'s certified separating speed at r_eps is "
                        f"{sep[i]:.4g} m/s <= 0"
                    )
        return out

    # ---- checks ----------------------------------------------------------------------------

    def verify(self, margin: float = 0.0) -> None:
        """Re-check every hypothesis of Theorem 4.1 and (9)-(10) on the stored numbers.

        Checked, for every agent i: k_i = μ̄_i/η_i (which (10)'s derivation from (6) uses);
        r >= r*; r > Δ_i; 0 < θ_i < asin(√(r_ε² - Δ_i²)/r_ε); the stored r̄_i and h_i equal
        (θ_i + 1) r_ε and r̄_i + Δ_i; k_i h <= 1; the certified separating speed at the
        design's hold and crosstalk target exceeds ``speed_margin``; (10) at hold 0; (9)
        r̄_i < R_i - Δ_i. The strict inequalities must hold with room ``margin`` (in each
        condition's own units: m, rad, or 1/s for the slack of (10)); r >= r* and (10) must
        hold with at least ``margin`` to spare.

        :param margin: required slack, >= 0.
        :raises InfeasibleDesignError: naming the first failed condition and its numbers.
        """
        margin = _as_scalar("margin", margin)
        if margin < 0:
            raise ValueError(f"margin must be >= 0, got {margin}")
        agents = range(self.n_agents)
        mu_bar = self.mu_bar
        for i in agents:
            n = i + 1
            k_expected = mu_bar[i] / self.eta[i]
            if not math.isclose(self.k[i], k_expected, rel_tol=1e-9, abs_tol=0.0):
                raise InfeasibleDesignError(
                    f"k_{n} = {self.k[i]:.6g} 1/s must equal mu_bar_{n}/eta_{n} = "
                    f"{mu_bar[i]:.6g}/{self.eta[i]:.6g} = {k_expected:.6g} 1/s (Lemma 3.1)"
                )
        if self.r < self.r_star + margin:
            raise InfeasibleDesignError(
                f"r = {self.r:.6g} m must be >= r_star = {self.r_star:.6g} m"
                + (f" + margin {margin:.3g}" if margin else "")
            )
        for i in agents:
            n = i + 1
            if not self.r > self.delta[i] + margin:
                raise InfeasibleDesignError(
                    f"r = {self.r:.6g} m must exceed Delta_{n} = {self.delta[i]:.6g} m"
                    + (f" + margin {margin:.3g}" if margin else "")
                )
        ub = self.theta_max
        for i in agents:
            n = i + 1
            if not (self.theta[i] > margin and self.theta[i] < ub[i] - margin):
                raise InfeasibleDesignError(
                    f"theta_{n} = {self.theta[i]:.6g} rad must lie in (0, {ub[i]:.6g}) rad, "
                    f"the interval asin(sqrt(r_eps^2 - Delta_{n}^2)/r_eps) of Theorem 4.1"
                    + (f" with margin {margin:.3g}" if margin else "")
                )
        r_eps = self.r_eps
        for i in agents:
            n = i + 1
            r_bar = (self.theta[i] + 1.0) * r_eps
            if not math.isclose(self.r_bar[i], r_bar, rel_tol=1e-12, abs_tol=1e-12):
                raise InfeasibleDesignError(
                    f"stored r_bar_{n} = {self.r_bar[i]:.12g} m != (theta_{n} + 1)(r + eps) = "
                    f"{r_bar:.12g} m (9)"
                )
            h = self.r_bar[i] + self.delta[i]
            if not math.isclose(self.h[i], h, rel_tol=1e-12, abs_tol=1e-12):
                raise InfeasibleDesignError(
                    f"stored h_{n} = {self.h[i]:.12g} m != r_bar_{n} + Delta_{n} = {h:.12g} m"
                )
        for i in agents:
            if self.k[i] * self.hold > 1.0:
                raise InfeasibleDesignError(
                    f"k_{i + 1} * hold = {self.k[i] * self.hold:.6g} > 1: Lemma 3.1 in discrete "
                    f"time needs k_i h <= 1"
                )
        for i in agents:
            if self.crosstalk_target[i] >= RHO_LIMIT:
                raise InfeasibleDesignError(_rho_limit_message(self.crosstalk_target))
        sep = self.separation_speed(crosstalk=self.crosstalk_target)
        for i in agents:
            if not sep[i] > self.speed_margin:
                raise InfeasibleDesignError(
                    f"{_condition(self.hold, self.crosstalk_target[i])} fails for agent "
                    f"{i + 1}: theta_{i + 1} = {self.theta[i]:.6g} rad at r = {self.r:.6g} m "
                    f"leaves a certified separating speed of {sep[i]:.6g} m/s at r_eps, not > "
                    f"{self.speed_margin:.6g} m/s"
                )
        slack = self.slack_10 if self.hold == 0.0 else (margin,) * self.n_agents
        for i in agents:
            n = i + 1
            if not slack[i] >= margin:
                raise InfeasibleDesignError(
                    f"(10) fails for agent {n}: theta_{n} = {self.theta[i]:.6g} rad at "
                    f"r = {self.r:.6g} m leaves slack {slack[i]:.6g} 1/s < {margin:.3g} "
                    f"(the lower bound (6) on beta_{n}j is negative)"
                )
        for i in agents:
            n = i + 1
            limit = self.R[i] - self.delta[i]
            if not self.r_bar[i] < limit - margin:
                raise InfeasibleDesignError(
                    f"(9) fails for agent {n}: r_bar_{n} = {self.r_bar[i]:.6g} m >= "
                    f"R_{n} - Delta_{n} = {limit:.6g} m"
                    + (f" - margin {margin:.3g}" if margin else "")
                )

    def to_dict(self) -> dict[str, Any]:
        """The fields as a JSON-ready dict (tuples as lists), plus the derived ``crosstalk``
        (ρ_i, :attr:`crosstalk`) for the record; :meth:`from_dict` rebuilds the design."""
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            out[f.name] = list(v) if isinstance(v, tuple) else v
        out["crosstalk"] = list(self.crosstalk)
        return out

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], *, verify: bool = True) -> Design:
        """The design of a :meth:`to_dict` record, checked as input read from outside is.

        Every field must be there with the type it has in :meth:`to_dict` (numbers, lists of
        numbers; no strings or booleans for numbers) and no key may be unknown. With
        ``verify`` (the default) the record must pass :meth:`verify`: its derived fields
        (k_i, r̄_i, h_i) are recomputed from θ_i, r, ε and the specification and compared,
        and the theorem's conditions re-checked; the recorded ``crosstalk`` (ρ_i, derived)
        must equal the share the design tolerates, recomputed.

        :param d: a :meth:`to_dict` record (e.g. read from JSON)
        :param verify: re-check the record (``False`` only to inspect a record that fails)
        :raises ValueError: a malformed record (names the key and the value)
        :raises InfeasibleDesignError: a record whose stored numbers disagree with what
            they derive from, or that fails a condition of the theorem
        """
        if not isinstance(d, Mapping):
            raise ValueError(
                f"a design record must be a dict (Design.to_dict()), got {type(d).__name__}"
            )
        fields = dataclasses.fields(cls)
        names = {f.name for f in fields}
        unknown = sorted(str(k) for k in d if k not in names and k != "crosstalk")
        if unknown:
            raise ValueError(
                f"design record has unknown key(s) {unknown}; a Design.to_dict() record has "
                f"{sorted(names | {'crosstalk'})}"
            )
        required = {f.name for f in fields if f.default is dataclasses.MISSING}
        missing = sorted(required - set(d))
        if missing:
            raise ValueError(f"design record lacks the key(s) {missing}")
        out = cls(**{k: v for k, v in d.items() if k in names})
        if not verify:
            return out
        out.verify()
        if "crosstalk" in d:
            stored = _as_agents("crosstalk", d["crosstalk"], out.n_agents)
            for i, (a, b) in enumerate(zip(stored, out.crosstalk, strict=True)):
                if not math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12):
                    raise InfeasibleDesignError(
                        f"stored crosstalk_{i + 1} = {a:.12g} != {b:.12g}, the share the "
                        f"design tolerates at its hold {out.hold:.6g} s and speed margin "
                        f"{out.speed_margin:.6g} m/s (Design.crosstalk, recomputed)"
                    )
        return out


# --------------------------------------------------------------------------------------------
# Solver
# --------------------------------------------------------------------------------------------


def design(
    *,
    mu: Sequence[float] | NDArray,
    eta: Sequence[float] | NDArray,
    delta: Sequence[float] | NDArray,
    R: Sequence[float] | NDArray,
    r_star: float,
    eps: float = 0.01,
    r: float | None = None,
    theta_step: float | None = None,
    hold: float = 0.0,
    speed_margin: float = 0.0,
    crosstalk: float | Sequence[float] = 0.0,
) -> Design:
    """Solve Theorem 4.1's conditions (9)-(10) for r, θ_i and the conflict radii r̄_i.

    ``hold=0`` is the paper's continuous time: θ_i must satisfy (10) (strictly, with
    ``speed_margin``). ``hold=h > 0`` designs for the system we simulate, the law evaluated
    every h seconds and held in between (zero-order hold): θ_i must satisfy the sampled-data
    condition (S1) of ``docs/sampled_data.md``, which keeps the true distance > r + ε at
    *all* times, between samples too.

    N agents: every per-agent argument has length N >= 2; agent i designs against
    η_i + max_{j≠i} η_j (``docs/n_agents.md``). ``crosstalk=ρ`` (one share for every agent,
    or one per agent, in [0, 1)) asks each agent to keep the condition when its other
    neighbours push with up to ρ_i μ̄_i while one is in conflict; the result then has
    :attr:`Design.crosstalk` >= ρ_i.

    With ``r`` given, each θ_i is the smallest θ in (0, asin(√(r_ε² - Δ_i²)/r_ε)) satisfying
    (10) at that r. With ``r=None``, r is chosen to minimise ``max_i r̄_i``
    (:data:`OBJECTIVE_MINIMAX`; see the module docstring for why this objective) over
    ``r >= max(r*, Δ_i)``, ``r > Δ_i``, ``r + ε < R_i - Δ_i``. The result is re-checked with
    :meth:`Design.verify` before it is returned.

    >>> d = design(mu=(50, 60), eta=(4, 5), delta=(1.5, 1.5), R=(5.5, 5.5), r_star=1.0, r=2.33)
    >>> [round(t, 4) for t in d.theta], [round(x, 4) for x in d.r_bar]
    ([0.6249, 0.6598], [3.8023, 3.8839])

    :param mu: control bounds μ_i > 0 [m/s²], length N >= 2 (μ̄_i = μ_i / 2).
    :param eta: velocity bounds η_i > 0 [m/s], length N (k_i = μ̄_i / η_i).
    :param delta: sensing-error bounds Δ_i >= 0 [m], length N.
    :param R: detection radii R_i > 0 [m], length N.
    :param r_star: antitarget radius r* > 0 [m]; the design keeps r >= r*.
    :param eps: ε > 0 [m], r_ε = r + ε (the paper's "arbitrarily small" constant; 0.01 in V).
    :param r: avoidance radius [m] to design for, or ``None`` to optimise it.
    :param theta_step: if given (> 0, rad), round each θ_i *up* to the next multiple of
        ``theta_step`` that still satisfies (10) -- the paper reports θ this way with 0.01.
        Applied after r is chosen; the objective is not re-optimised for the rounding.
    :param hold: the zero-order hold h >= 0 [s] the law runs at (the env's physics substep
        ``dt/substeps``); 0 = continuous time. Needs k_i h <= 1 (Lemma 3.1 in discrete time).
    :param speed_margin: m >= 0 [m/s]: in the worst case each agent still moves away from
        the other at more than m when their distance first reaches r_ε (β_ij/‖q_ij‖ > m);
        0 asks only for the strict inequality the proof needs.
    :param crosstalk: ρ ∈ [0, 1), scalar or per agent: the crosstalk share to tolerate
        (0: the two-agent condition; >= 1/2 is infeasible for every design).
    :return: the verified :class:`Design`.
    :raises ValueError: malformed inputs (wrong length, non-finite, wrong sign).
    :raises InfeasibleDesignError: no θ_i / r satisfies the conditions (names which, with the
        numbers).
    """
    mu_p = _as_agents("mu", mu)
    n = len(mu_p)
    eta_p = _as_agents("eta", eta, n)
    delta_p, R_p = _as_agents("delta", delta, n), _as_agents("R", R, n)
    r_star, eps = _as_scalar("r_star", r_star), _as_scalar("eps", eps)
    _check_inputs(mu=mu_p, eta=eta_p, delta=delta_p, R=R_p, r_star=r_star, eps=eps)
    if theta_step is not None:
        theta_step = _as_scalar("theta_step", theta_step)
        if theta_step <= 0:
            raise ValueError(f"theta_step must be positive, got {theta_step}")
    rho = _as_shares("crosstalk", crosstalk, n)
    agents = range(n)
    k = tuple(mu_p[i] / 2.0 / eta_p[i] for i in agents)
    hold, speed_margin = _check_hold(hold, speed_margin, k)
    if max(rho) >= RHO_LIMIT:
        raise InfeasibleDesignError(_rho_limit_message(rho))
    target = tuple(speed_margin / (mu_p[i] / 2.0) for i in agents)
    cond = _condition(hold, max(rho))
    eta_sum = _others_max(eta_p)
    limit = tuple(R_p[i] - delta_p[i] for i in agents)

    if r is not None:
        r = _as_scalar("r", r)
        if r < r_star:
            raise InfeasibleDesignError(f"r = {r:.6g} m must be >= r_star = {r_star:.6g} m")
        for i in agents:
            if not r > delta_p[i]:
                raise InfeasibleDesignError(
                    f"r = {r:.6g} m must exceed Delta_{i + 1} = {delta_p[i]:.6g} m"
                )
        objective = f"none: r = {r:.6g} m fixed by the caller; theta_i = smallest satisfying {cond}"
    else:
        r = _optimise_r(
            k=k,
            eta_sum=eta_sum,
            delta=delta_p,
            limit=limit,
            r_star=r_star,
            eps=eps,
            hold=hold,
            target=target,
            crosstalk=rho,
        )
        objective = OBJECTIVE_MINIMAX if cond == "(10)" else OBJECTIVE_MINIMAX.replace("(10)", cond)
    if speed_margin:
        objective += f"; separating speed > {speed_margin:.6g} m/s at r_eps"
    if max(rho) > 0:
        objective += f"; crosstalk rho_i = {_fmt_list(rho)} tolerated"

    r_eps = r + eps
    theta = []
    for i in agents:
        t = _minimal_theta(
            r_eps,
            k=k[i],
            eta_sum=eta_sum[i],
            delta=delta_p[i],
            hold=hold,
            target=target[i],
            crosstalk=rho[i],
        )
        if t is None:
            ub = float(theta_upper_bound(r_eps, delta_p[i]))
            raise InfeasibleDesignError(
                f"no theta_{i + 1} in (0, {ub:.6g}) rad satisfies {_condition(hold, rho[i])} "
                f"at r = {r:.6g} m (eps = {eps:.6g} m, k_{i + 1} = {k[i]:.6g} 1/s, "
                f"Delta_{i + 1} = {delta_p[i]:.6g} m)"
            )
        if theta_step is not None:
            t = _round_theta_up(
                t,
                theta_step,
                r_eps=r_eps,
                k=k[i],
                eta_sum=eta_sum[i],
                delta=delta_p[i],
                agent=i + 1,
                r=r,
                hold=hold,
                target=target[i],
                crosstalk=rho[i],
            )
        theta.append(t)
    r_bar = tuple((t + 1.0) * r_eps for t in theta)
    for i in agents:
        if not r_bar[i] < limit[i]:
            raise InfeasibleDesignError(
                f"(9) fails for agent {i + 1}: r_bar_{i + 1} = {r_bar[i]:.6g} m >= "
                f"R_{i + 1} - Delta_{i + 1} = {limit[i]:.6g} m at r = {r:.6g} m"
                + (f" with crosstalk rho_{i + 1} = {rho[i]:.6g}" if rho[i] else "")
            )
    if theta_step is not None:
        objective += f"; theta_i rounded up to a multiple of {theta_step:.6g} rad"
    d = Design(
        r=r,
        theta=tuple(theta),
        r_bar=r_bar,
        h=tuple(r_bar[i] + delta_p[i] for i in agents),
        k=k,
        eta=eta_p,
        mu=mu_p,
        delta=delta_p,
        R=R_p,
        eps=eps,
        r_star=r_star,
        objective=objective,
        hold=hold,
        speed_margin=speed_margin,
        crosstalk_target=rho,
    )
    d.verify()
    return d


def crosstalk_tolerance(design: Design, hold: float | None = None) -> Agents:
    """ρ_i per agent: the largest crosstalk share ``design`` tolerates at ``hold`` (default:
    its own) with its speed margin; :meth:`Design.crosstalk_tolerance`."""
    return design.crosstalk_tolerance(hold)


def _fmt_list(xs: Sequence[float]) -> str:
    return "(" + ", ".join(f"{x:.6g}" for x in xs) + ")"


def _rho_limit_message(rho: Sequence[float]) -> str:
    return (
        f"crosstalk rho_i = {_fmt_list(rho)}: no design tolerates rho >= {RHO_LIMIT:g}, since "
        f"cos(phi) - 2 rho cos(phi/2) < 0 at every angle phi and the bound of Lemma 4.1 is then "
        f"negative for every window (docs/n_agents.md)"
    )


def _condition(hold: float, crosstalk: float = 0.0) -> str:
    """The name of the condition θ_i must satisfy at ``hold`` (for messages)."""
    name = "(10)" if hold == 0.0 else f"the sampled-data condition (S1) at hold h = {hold:.6g} s"
    if crosstalk:
        name += f" with crosstalk rho = {crosstalk:.6g}"
    return name


def _check_hold(hold: Any, speed_margin: Any, k: Agents) -> tuple[float, float]:
    """Validated (hold, speed_margin); InfeasibleDesignError if k_i h > 1."""
    hold, speed_margin = check_hold_margin(hold, speed_margin)
    check_k_hold(k, hold)
    return hold, speed_margin


def _round_theta_up(
    t: float,
    step: float,
    *,
    r_eps: float,
    k: float,
    eta_sum: float,
    delta: float,
    agent: int,
    r: float,
    hold: float,
    target: float,
    crosstalk: float = 0.0,
) -> float:
    """θ rounded up to a multiple of ``step`` that satisfies the condition inside the θ
    interval."""
    ub = float(theta_upper_bound(r_eps, delta))
    cand = _ceil_to_step(t, step)
    while cand < ub:
        lemma = lemma_slack(
            cand,
            r_eps=r_eps,
            k=k,
            eta_sum=eta_sum,
            delta=delta,
            hold=hold,
            crosstalk=crosstalk,
        )
        ok10 = (
            hold > 0
            or condition_10_slack(cand, r_eps=r_eps, k=k, eta_sum=eta_sum, delta=delta) >= 0
        )
        if lemma > target and ok10:
            return cand
        cand = round(cand + step, 12)
    raise InfeasibleDesignError(
        f"no multiple of theta_step = {step:.6g} rad in [{t:.6g}, {ub:.6g}) rad satisfies "
        f"{_condition(hold, crosstalk)} for agent {agent} at r = {r:.6g} m"
    )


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


def _optimise_r(
    *,
    k: Agents,
    eta_sum: Agents,
    delta: Agents,
    limit: Agents,
    r_star: float,
    eps: float,
    hold: float,
    target: Agents,
    crosstalk: Agents,
) -> float:
    """r minimising max_i r̄_i subject to Theorem 4.1 (grid scan + bounded Brent refinement)."""
    n = len(k)
    agents = range(n)
    lim = np.array(limit)
    d_max = max(delta)
    lo = max(r_star, d_max)
    hi = min(limit) - eps  # (9) needs r_ε < r̄_i < R_i - Δ_i
    if not hi > lo:
        i = int(np.argmin(limit))
        raise InfeasibleDesignError(
            f"(9) fails for agent {i + 1} for every admissible r: needs r + eps < "
            f"R_{i + 1} - Delta_{i + 1} = {limit[i]:.6g} m, but r >= max(r_star, Delta) = "
            f"{lo:.6g} m and eps = {eps:.6g} m"
        )
    rs = np.linspace(lo, hi, _N_R)
    if lo <= d_max:  # r > Δ_i is strict; r >= r* is not
        rs[0] = np.nextafter(lo, np.inf)
    r_eps = rs + eps

    def theta_rows(i: int, r_eps: Array) -> Array:
        return _theta_min_rows(
            r_eps,
            k=k[i],
            eta_sum=eta_sum[i],
            delta=delta[i],
            hold=hold,
            target=target[i],
            crosstalk=crosstalk[i],
        )

    # agents with the same parameters have the same θ_i(r): solve each distinct one once
    key = [(k[i], eta_sum[i], delta[i], target[i], crosstalk[i]) for i in agents]
    first = {kk: key.index(kk) for kk in key}

    def rbar_rows(r_eps: Array) -> Array:
        """(N, M) conflict radii at minimal θ_i (inf where agent i is unsolvable)."""
        out = np.empty((n, r_eps.size))
        for i in agents:
            j = first[key[i]]
            if j < i:
                out[i] = out[j]
                continue
            t = theta_rows(i, r_eps)
            out[i] = np.where(np.isnan(t), np.inf, (t + 1.0) * r_eps)
        return out

    # Scan: θ_i(r) exact at every grid r. Then the grid is completed with every point where an
    # agent's solvability changes (bisection between neighbours to the last bit, on the
    # solvable side) and with the minimiser of the (9) violation next to its grid minimum,
    # so a feasible r interval narrower than the grid spacing is still found.
    rbar = rbar_rows(r_eps)
    extra = []
    for i in sorted(set(first.values())):
        ok = np.isfinite(rbar[i])
        for j in np.flatnonzero(ok[1:] != ok[:-1]):
            a, b = (rs[j], rs[j + 1]) if ok[j + 1] else (rs[j + 1], rs[j])  # b solvable
            for _ in range(64):  # to ~1e-16 relative of the grid spacing
                mid = 0.5 * (a + b)
                if mid in (a, b):
                    break
                if not np.isnan(theta_rows(i, np.array([mid + eps]))[0]):
                    b = mid
                else:
                    a = mid
            extra.append(b)

    def violation(r_: float) -> float:
        rb = rbar_rows(np.array([r_ + eps]))[:, 0]
        return float(np.max(rb - lim))

    viol_grid = np.max(rbar - lim[:, None], axis=0)
    if np.isfinite(viol_grid).any() and not (viol_grid < 0).any():
        j = int(np.argmin(viol_grid))
        res = minimize_scalar(
            violation,
            bounds=(rs[max(j - 1, 0)], rs[min(j + 1, rs.size - 1)]),
            method="bounded",
            options={"xatol": 1e-12},
        )
        extra.append(float(res.x))
    if extra:
        rs = np.unique(np.concatenate([rs, np.asarray(extra)]))
        r_eps = rs + eps
        rbar = rbar_rows(r_eps)
    feasible10 = np.isfinite(rbar).all(axis=0)
    feasible = feasible10 & (rbar < lim[:, None]).all(axis=0)
    if not feasible.any():
        cond = _condition(hold, max(crosstalk))
        if not feasible10.any():
            bad = [i + 1 for i in agents if not np.isfinite(rbar[i]).any()]
            bad = bad or [i + 1 for i in agents]
            raise InfeasibleDesignError(
                f"no theta in (0, asin(sqrt(r_eps^2 - Delta^2)/r_eps)) satisfies "
                f"{cond} for agent(s) {bad} at any r in [{lo:.6g}, {hi:.6g}) m "
                f"(the range allowed by r_star, Delta and (9)); every agent must be solvable "
                f"at the same r"
            )
        viol = np.where(feasible10, np.max(rbar - lim[:, None], axis=0), np.inf)
        j = int(np.argmin(viol))
        i = int(np.argmax(rbar[:, j] - lim))
        raise InfeasibleDesignError(
            f"(9) fails for agent {i + 1} at every r where {cond} is solvable: "
            f"best is "
            f"r_bar_{i + 1} = {rbar[i, j]:.6g} m at r = {rs[j]:.6g} m, needs < "
            f"R_{i + 1} - Delta_{i + 1} = {limit[i]:.6g} m"
            + (
                " (a larger R_i, a smaller crosstalk share or a shorter hold may help; "
                "shields.conditions.largest_crosstalk gives the largest feasible share)"
                if max(crosstalk) > 0
                else ""
            )
        )
    obj = np.where(feasible, rbar.max(axis=0), np.inf)
    j = int(np.argmin(obj))

    def exact(r_: float) -> float:
        """max_i r̄_i at r_ (exact θ), or a large penalty where infeasible."""
        out = 0.0
        for i in sorted(set(first.values())):
            t = _minimal_theta(
                r_ + eps,
                k=k[i],
                eta_sum=eta_sum[i],
                delta=delta[i],
                hold=hold,
                target=target[i],
                crosstalk=crosstalk[i],
            )
            if t is None:
                return 1e6
            rb = (t + 1.0) * (r_ + eps)
            if not rb < min(limit[m] for m in agents if first[key[m]] == i):
                return 1e6 + rb
            out = max(out, rb)
        return out

    a, b = rs[max(j - 1, 0)], rs[min(j + 1, rs.size - 1)]
    best_r, best = float(rs[j]), exact(float(rs[j]))
    if b > a:
        res = minimize_scalar(exact, bounds=(a, b), method="bounded", options={"xatol": 1e-10})
        if res.fun < best:
            best_r, best = float(res.x), float(res.fun)
    return best_r


# --------------------------------------------------------------------------------------------
# Command line
# --------------------------------------------------------------------------------------------


def _format_table(d: Design) -> str:
    """A readable per-agent table of ``d`` (one row per agent)."""
    tmax, dt, slack = d.theta_max, d.delta_time, d.slack_10
    cols: list[tuple[str, str, Agents]] = [
        ("mu[m/s^2]", "{:.4g}", d.mu),
        ("mu_bar", "{:.4g}", d.mu_bar),
        ("eta[m/s]", "{:.4g}", d.eta),
        ("k[1/s]", "{:.4g}", d.k),
        ("Delta[m]", "{:.4g}", d.delta),
        ("R[m]", "{:.4g}", d.R),
        ("omega[rad/s]", "{:.6f}", tuple(-s / d.r_eps for s in d.eta_sum)),
        ("theta[rad]", "{:.6f}", d.theta),
        ("theta_max[rad]", "{:.6f}", tmax),
        ("delta_i[s]", "{:.6f}", dt),
        ("r_bar[m]", "{:.6f}", d.r_bar),
        ("h[m]", "{:.6f}", d.h),
        ("R-Delta[m]", "{:.4f}", tuple(R - x for R, x in zip(d.R, d.delta, strict=True))),
        ("slack(10)[1/s]", "{:.3e}", slack),
        ("sep_speed[m/s]", "{:.4f}", d.separation_speed()),
        ("crosstalk_rho", "{:.3e}", d.crosstalk),
    ]
    n = d.n_agents
    table = [["agent", *(str(i + 1) for i in range(n))]]
    table += [[name, *(fmt.format(x) for x in v)] for name, fmt, v in cols]
    widths = [max(len(c[row]) for row in range(n + 1)) for c in table]
    rows = [
        "  ".join(f"{c[row]:>{w}}" for c, w in zip(table, widths, strict=True))
        for row in range(n + 1)
    ]
    head = [
        "Collision-avoidance design, Theorem 4.1 (conditions (9)-(10))",
        f"  r = {d.r:.6f} m   r_eps = r + eps = {d.r_eps:.6f} m   r_star = {d.r_star:g} m   "
        f"eps = {d.eps:g} m   hold = {d.hold:g} s   speed margin = {d.speed_margin:g} m/s",
        f"  objective: {d.objective}",
        "  crosstalk_rho: the share of mu_bar_i the other neighbours may push with while one is "
        "in conflict (docs/n_agents.md)",
        "",
    ]
    return "\n".join(head + rows)


class _UsageError(Exception):
    """A command-line value the design CLI refuses (one line, exit status 2)."""


class _Parser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors are one line (raised to :func:`main`, which
    prints it and returns 2) instead of the usage block and ``SystemExit``."""

    def error(self, message: str):  # type: ignore[override]
        raise _UsageError(message)


#: the design CLI's numeric flags: (argparse dest, flag, range): "positive" (finite, > 0),
#: "non-negative" (finite, >= 0) or "share" ([0, 1))
_FLAG_RANGES = (
    ("mu", "--mu", "positive"),
    ("eta", "--eta", "positive"),
    ("delta", "--delta", "non-negative"),
    ("R", "--R", "positive"),
    ("r_star", "--r-star", "positive"),
    ("eps", "--eps", "positive"),
    ("r", "--r", "positive"),
    ("theta_step", "--theta-step", "positive"),
    ("hold", "--hold", "non-negative"),
    ("speed_margin", "--speed-margin", "non-negative"),
    ("crosstalk", "--crosstalk", "share"),
)


def _check_flags(args: argparse.Namespace) -> None:
    """ValueError naming the first numeric flag whose value is NaN, infinite or out of its
    range (:data:`_FLAG_RANGES`), with the value; argparse's ``float`` takes "nan" and "inf"."""
    for dest, flag, kind in _FLAG_RANGES:
        value = getattr(args, dest)
        if value is None:  # an optional flag not given
            continue
        for x in value if isinstance(value, list) else [value]:
            if kind == "positive" and not (math.isfinite(x) and x > 0):
                raise ValueError(f"{flag} must be positive and finite, got {x:g}")
            if kind == "non-negative" and not (math.isfinite(x) and x >= 0):
                raise ValueError(f"{flag} must be finite and >= 0, got {x:g}")
            if kind == "share" and not (math.isfinite(x) and 0 <= x < 1):
                raise ValueError(f"{flag} must lie in [0, 1) (a share of mu_bar_i), got {x:g}")


def _parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="python -m shields.conditions",
        description="Solve Theorem 4.1's conditions (9)-(10) for the avoidance radius r, theta_i "
        "and the conflict radii r_bar_i. Defaults are the paper's Sec. V example. Per-agent "
        "options take one value per agent (N = the longest list; one value = every agent). "
        "Every number must be finite and in its range (given in its help).",
    )
    per_agent = [
        ("--mu", [50.0, 60.0], "MU", "control bounds mu_i > 0 [m/s^2] (default: 50 60)"),
        ("--eta", [4.0, 5.0], "ETA", "velocity bounds eta_i > 0 [m/s] (default: 4 5)"),
        ("--delta", [1.5, 1.5], "D", "sensing-error bounds Delta_i >= 0 [m] (default: 1.5 1.5)"),
        ("--R", [5.5, 5.5], "R", "detection radii R_i > 0 [m] (default: 5.5 5.5)"),
    ]
    for flag, default, metavar, help_ in per_agent:
        p.add_argument(
            flag,
            type=float,
            nargs="+",
            default=default,
            metavar=metavar,
            help=help_,
        )
    p.add_argument(
        "--r-star", type=float, default=1.0, help="antitarget radius r* > 0 [m] (default: 1)"
    )
    p.add_argument(
        "--eps",
        type=float,
        default=0.01,
        help="epsilon > 0 [m] (default: 0.01)",
    )
    p.add_argument(
        "--r",
        type=float,
        default=None,
        help="fix the avoidance radius r > 0 [m] instead of optimising it",
    )
    p.add_argument(
        "--theta-step",
        type=float,
        default=None,
        help="round theta_i up to a multiple of this > 0 [rad] (the paper uses 0.01)",
    )
    p.add_argument(
        "--hold",
        type=float,
        default=0.0,
        help="zero-order hold h >= 0 [s] the law runs at (the env's dt/substeps); 0 = "
        "continuous time, the paper's (10) (default: 0)",
    )
    p.add_argument(
        "--speed-margin",
        type=float,
        default=0.0,
        help="worst-case separating speed >= 0 to keep at r_eps [m/s] (default: 0)",
    )
    p.add_argument(
        "--crosstalk",
        type=float,
        nargs="+",
        default=[0.0],
        metavar="RHO",
        help="crosstalk share rho_i in [0, 1) each agent must tolerate, one value or one per "
        "agent (default: 0, the two-agent condition)",
    )
    p.add_argument(
        "--largest-crosstalk",
        action="store_true",
        help="print the largest crosstalk share any design for this specification tolerates "
        "(and the r where it is reached) instead of a design",
    )
    p.add_argument("--json", action="store_true", help="print Design.to_dict() as one JSON object")
    return p


def _broadcast_lists(args: argparse.Namespace) -> dict[str, list[float]]:
    """The per-agent lists with N = the longest; a one-value list applies to every agent."""
    lists = {name: list(getattr(args, name)) for name in ("mu", "eta", "delta", "R")}
    n = max(len(v) for v in lists.values())
    for name, v in lists.items():
        if len(v) == 1:
            lists[name] = v * n
        elif len(v) != n:
            raise ValueError(
                f"--{name} has {len(v)} values but another per-agent option has {n}: give one "
                f"value per agent, or one for all"
            )
    return lists


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point: print the design, or one error line on stderr and return 2.

    :param argv: arguments (default ``sys.argv[1:]``).
    :return: process exit status (0 success, 2 infeasible or invalid specification).
    """
    try:
        args = _parser().parse_args(argv)
    except _UsageError as exc:
        print(f"python -m shields.conditions: error: {exc} (see --help)", file=sys.stderr)
        return 2
    try:
        _check_flags(args)
        lists = _broadcast_lists(args)
        if args.largest_crosstalk:
            rho, r = largest_crosstalk(
                **lists,
                r_star=args.r_star,
                eps=args.eps,
                hold=args.hold,
                speed_margin=args.speed_margin,
            )
            if math.isnan(r):
                raise InfeasibleDesignError(
                    "no r admits a design for this specification at all (r >= max(r_star, "
                    "Delta_i), r + eps < R_i - Delta_i and the condition solvable), so no "
                    "crosstalk share is tolerated; run without --largest-crosstalk for the "
                    "reason"
                )
            out = {"largest_crosstalk": rho, "r": r}
            print(
                json.dumps(out)
                if args.json
                else f"largest crosstalk share rho = {rho:.6g} (a supremum), at r = {r:.6g} m"
            )
            return 0
        crosstalk = args.crosstalk[0] if len(args.crosstalk) == 1 else args.crosstalk
        d = design(
            **lists,
            r_star=args.r_star,
            eps=args.eps,
            r=args.r,
            theta_step=args.theta_step,
            hold=args.hold,
            speed_margin=args.speed_margin,
            crosstalk=crosstalk,
        )
    except InfeasibleDesignError as exc:
        print(f"infeasible design: {exc}", file=sys.stderr)
        return 2
    except ValueError as exc:
        print(f"invalid specification: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(d.to_dict()) if args.json else _format_table(d))
    return 0
