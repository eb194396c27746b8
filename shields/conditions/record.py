"""The ``Design`` record: a design (r, θ_i, r̄_i) for Theorem 4.1 with the specification it was
solved for, its derived quantities, :meth:`Design.verify` (every hypothesis re-checked on the
stored numbers) and its JSON form (``to_dict`` / ``from_dict``); also the names of the
conditions and the crosstalk-limit message that the record and the solver both print.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from shields.conditions._inputs import Agents, InfeasibleDesignError
from shields.conditions._inputs import as_agents as _as_agents
from shields.conditions._inputs import as_scalar as _as_scalar
from shields.conditions._inputs import as_shares as _as_shares
from shields.conditions._inputs import check_inputs as _check_inputs
from shields.conditions.crosstalk import RHO_LIMIT, tolerance
from shields.conditions.formulas import (
    _others_max,
    condition_10_slack,
    lemma_slack,
    theta_upper_bound,
)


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
