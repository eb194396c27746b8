"""The design solver: :func:`design` picks r, θ_i and the conflict radii r̄_i from (9)-(10)
(or from the sampled-data condition (S1), with a speed margin and a crosstalk share) and
returns a verified :class:`~shields.conditions.record.Design`; ``_optimise_r`` chooses r
when the caller does not, ``_round_theta_up`` applies the paper's θ reporting convention.
The closed forms it solves are in :mod:`shields.conditions.formulas`.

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
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import minimize_scalar

from shields.conditions._inputs import (
    Agents,
    InfeasibleDesignError,
    check_hold_margin,
    check_k_hold,
)
from shields.conditions._inputs import as_agents as _as_agents
from shields.conditions._inputs import as_scalar as _as_scalar
from shields.conditions._inputs import as_shares as _as_shares
from shields.conditions._inputs import check_inputs as _check_inputs
from shields.conditions.crosstalk import RHO_LIMIT
from shields.conditions.formulas import (
    Array,
    _ceil_to_step,
    _minimal_theta,
    _others_max,
    _theta_min_rows,
    condition_10_slack,
    lemma_slack,
    theta_upper_bound,
)
from shields.conditions.record import Design, _condition, _fmt_list, _rho_limit_message

#: The ``objective`` string of designs whose r was chosen by :func:`design` (``r=None``).
OBJECTIVE_MINIMAX = (
    "minimise max_i r_bar_i over r >= max(r_star, Delta_i) with r + eps < "
    "R_i - Delta_i, theta_i = the smallest theta satisfying (10) at that r"
)

# r grid for the global scan before the bounded refinement of the objective (θ_i(r) itself
# is exact at every r).
_N_R = 400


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
