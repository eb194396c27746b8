"""The law on other simulators: their integrator mapped onto the paper's model, a design
solved from their own constants, and a shield for any PettingZoo parallel env
(:class:`ShieldedParallelEnv`), with MPE2's ``simple_spread`` as the built-in case
(:func:`mpe2_shield`). The derivation is ``docs/other_envs.md``.

A peer's agent is a damped double integrator stepped by Euler: every step of τ seconds its
velocity is multiplied by (1 − d) and the commanded acceleration w (force / mass, at most
μ̄_i in norm) is added times τ; its position moves by τ times a velocity. That is the
paper's q̈ = w − k q̇ with k = d/τ, sampled every τ:

- ``"semi-implicit"`` (v first, then q with the new v; VMAS with one substep): the design
  for a zero-order hold of τ (:func:`shields.design` with ``hold=τ``) certifies it, between
  samples too (``docs/other_envs.md``, "semi-implicit Euler").
- ``"explicit"`` (q with the old v first, then v; MPE2): the command computed at a sample
  moves the agent one step later, which is the semi-implicit system measuring one step
  late: the same design with Δ_i + τ (η_i + max_j η_j) (``docs/other_envs.md``,
  "explicit Euler").

Between samples both move every agent on a straight segment, so the distance over a step
is checked exactly (:func:`segment_min_distance`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from pettingzoo.utils import BaseParallelWrapper

from shields.arrays import FILTER_INFO, shield_filter
from shields.conditions import Design, design
from shields.law import saturate

__all__ = [
    "Integrator",
    "peer_design",
    "segment_min_distance",
    "bound_semi_implicit",
    "bound_substeps",
    "certified_slack_substeps",
    "substeps_tolerance",
    "peer_crosstalk",
    "ShieldedParallelEnv",
    "mpe2_shield",
    "mpe2_reserve",
    "soft_contact_reserve",
    "mpe2_pursuit",
    "VmasShield",
    "vmas_pursuit",
    "PEER_INFO",
]

ORDERS = ("semi-implicit", "explicit")
#: the infos :class:`ShieldedParallelEnv` adds to every agent's: the law's
#: (:data:`shields.arrays.FILTER_INFO`) and the exact minimum distance to another agent over
#: the step, and whether it was a collision (<= r*)
PEER_INFO = (*FILTER_INFO, "min_distance", "collision")


@dataclass(frozen=True)
class Integrator:
    """A peer simulator's update of one agent per step.

    :param dt: τ [s], the time between two evaluations of the law (one env step of the
        peer; its policy step)
    :param damping: d ∈ [0, 1]: the velocity is multiplied by (1 − d) every step
    :param order: ``"semi-implicit"`` or ``"explicit"`` (module docstring)
    :param substeps: S >= 1 (semi-implicit only): the damping applied once per step, then
        S semi-implicit substeps of τ/S with the command held (VMAS's ``World.step``)
    """

    dt: float
    damping: float
    order: str
    substeps: int = 1

    def __post_init__(self) -> None:
        if not (math.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"Integrator.dt must be finite > 0, got {self.dt!r}")
        if not (0 < self.damping <= 1):
            raise ValueError(
                f"Integrator.damping must be in (0, 1] (k = d/dt > 0 bounds the speed, "
                f"Lemma 3.1; d > 1 reverses the velocity), got {self.damping!r}"
            )
        if self.order not in ORDERS:
            raise ValueError(f"Integrator.order must be one of {ORDERS}, got {self.order!r}")
        if (
            isinstance(self.substeps, bool)
            or not isinstance(self.substeps, int)
            or (self.substeps < 1 or (self.substeps > 1 and self.order != "semi-implicit"))
        ):
            raise ValueError(
                f"Integrator.substeps must be an int >= 1, and 1 unless order is "
                f"'semi-implicit', got {self.substeps!r} with order {self.order!r}"
            )

    @property
    def k(self) -> float:
        """k = d/τ [1/s], the damping gain of eq. (2)."""
        return self.damping / self.dt


def peer_design(
    integrator: Integrator,
    *,
    n_agents: int,
    mu_bar: float,
    r_star: float,
    R: float,
    delta: float = 0.0,
    max_speed: float | None = None,
    eps: float = 0.01,
    speed_margin: float = 0.0,
    crosstalk: float = 0.0,
) -> Design:
    """The design of Theorem 4.1 for a peer's integrator (``docs/other_envs.md``).

    :param integrator: the peer's step (:class:`Integrator`)
    :param n_agents: N >= 2
    :param mu_bar: μ̄ [m/s²], the largest acceleration the shield commands (at most the
        peer's force limit over the mass, as a disc); the speed bound is η = μ̄/k
    :param r_star: collision distance r* [m] (e.g. the sum of two agents' radii)
    :param R: detection radius [m] (the law reads neighbours within R)
    :param delta: Δ [m], the bound on the shield's measurement error of a position
    :param max_speed: the peer's speed clamp [m/s], if any: it must not bind (η <= it),
        since a clamp that acts is not the model
    :param eps, speed_margin, crosstalk: as in :func:`shields.design`
    :raises ValueError: a hypothesis that cannot hold, with the values
    :raises shields.InfeasibleDesignError: no design fits (from :func:`shields.design`)
    """
    if not (math.isfinite(mu_bar) and mu_bar > 0):
        raise ValueError(f"mu_bar must be finite > 0, got {mu_bar!r}")
    eta = mu_bar / integrator.k
    if max_speed is not None and eta > max_speed:
        raise ValueError(
            f"the speed bound eta = mu_bar/k = {mu_bar}/{integrator.k} = {eta} m/s exceeds the "
            f"peer's max_speed {max_speed} m/s: its clamp would act, which the proof does not "
            f"model; use mu_bar <= {max_speed * integrator.k}"
        )
    if not (math.isfinite(delta) and delta >= 0):
        raise ValueError(f"delta must be finite >= 0, got {delta!r}")
    stale = 2.0 * eta * integrator.dt if integrator.order == "explicit" else 0.0
    N = int(n_agents)
    d = design(
        mu=(2.0 * mu_bar,) * N,
        eta=(eta,) * N,
        delta=(delta + stale,) * N,
        R=(R,) * N,
        r_star=r_star,
        eps=eps,
        hold=integrator.dt,
        speed_margin=speed_margin,
        crosstalk=crosstalk,
    )
    if integrator.substeps == 1:
        return d
    return _raise_for_substeps(d, integrator, crosstalk)


def bound_substeps(m, sigma, *, k: float, c: float, phi: float, dt: float, substeps: int,
                   crosstalk: float = 0.0):  # fmt: skip
    """G_i(m, σ) [s] of the damped step with S substeps (``docs/other_envs.md``, "Substeps"):
    at a first contact t_N + σ, σ ∈ ((j−1)τ/S, jτ/S], ``a X + j (τ/S) g(cσ + φ)`` with
    X = −a^m/k + τ Σ_{l=1}^{m} a^{l−1} g(c(σ + lτ) + φ), a = 1 − kτ. j is taken from σ
    rounded up (a cell's closed end belongs to its substep: pass ``sigma`` inside it)."""
    m = np.asarray(m)
    sigma = np.asarray(sigma, dtype=float)
    j = np.maximum(np.ceil(sigma * substeps / dt - 1e-12), 1.0)
    return _bound_substeps_j(m, sigma, j, k=k, c=c, phi=phi, dt=dt, substeps=substeps,
                             crosstalk=crosstalk)  # fmt: skip


def _bound_substeps_j(m, sigma, j, *, k, c, phi, dt, substeps, crosstalk, half=False):
    """:func:`bound_substeps` with the substep index j given (``half``: the push weight,
    cos(ψ/2) for g, and no −a^m/k term)."""
    a = 1.0 - k * dt

    def g(psi):
        if half:
            return np.cos(0.5 * psi)
        return np.cos(psi) - 2.0 * crosstalk * np.cos(0.5 * psi)

    m = np.asarray(m)
    total = np.zeros(np.broadcast(m, sigma).shape)
    top = int(np.max(m)) if m.size else 0
    for l in range(1, top + 1):
        total = total + np.where(l <= m, a ** (l - 1) * g(c * (sigma + l * dt) + phi), 0.0)
    head = 0.0 if half else -np.power(a, m) / k
    return a * (head + dt * total) + j * (dt / substeps) * g(c * sigma + phi)


#: cells per substep in the certified minimum over σ
SUBSTEP_CELLS = 32


def _cells(delta_t, *, k, c, phi, dt, substeps):
    """Per cell [σ_a, σ_b] of every substep: m_g = ⌊(δ − σ_b)/τ⌋ (fewest window samples on
    the cell), the bound and the push weight at both ends, and their curvature bounds."""
    tau_s = dt / substeps
    a = 1.0 - k * dt
    rows = []
    for j in range(1, substeps + 1):
        edges = np.linspace((j - 1) * tau_s, j * tau_s, SUBSTEP_CELLS + 1)
        for sa, sb in zip(edges[:-1], edges[1:], strict=True):
            m_g = math.floor((delta_t - sb) / dt)
            if m_g < 0:
                return None  # a step with no full-avoidance sample: no bound
            ends = np.array([sa, sb])
            f = _bound_substeps_j(m_g, ends, j, k=k, c=c, phi=phi, dt=dt, substeps=substeps,
                                  crosstalk=0.0)  # fmt: skip
            p = _bound_substeps_j(m_g, ends, j, k=k, c=c, phi=phi, dt=dt, substeps=substeps,
                                  crosstalk=0.0, half=True)  # fmt: skip
            rows.append((f.min(), p.max(), (sb - sa) ** 2 / 8.0))
    weight = a / k + dt  # Σ of the weights of g over the window, at most
    return rows, c * c * weight, 0.25 * c * c * weight


def certified_slack_substeps(delta_t: float, *, k: float, c: float, phi: float, dt: float,
                             substeps: int, crosstalk: float = 0.0) -> float:  # fmt: skip
    """A certified lower bound [s] on min over σ ∈ (0, τ] of G_i(m(σ), σ) at window δ
    (:func:`bound_substeps`, m(σ) = ⌊(δ − σ)/τ⌋): per cell, the smaller end value of the
    bound with the cell's fewest window samples (G is non-decreasing in m) minus its
    curvature bound (c²(a/k + τ) for the cosines, a quarter of it for the push weight)
    times Δσ²/8. −inf when some step has no window sample."""
    cells = _cells(delta_t, k=k, c=c, phi=phi, dt=dt, substeps=substeps)
    if cells is None:
        return -math.inf
    rows, L0, LP = cells
    out = math.inf
    for f, p, w in rows:
        out = min(out, f - L0 * w - 2.0 * crosstalk * (p + LP * w))
    return out


def substeps_tolerance(delta_t: float, *, k: float, c: float, phi: float, dt: float,
                       substeps: int, target: float = 0.0) -> float:  # fmt: skip
    """The largest crosstalk share ρ ∈ [0, 1/2) whose certified bound
    (:func:`certified_slack_substeps`) stays above ``target`` [s]; 0 when none."""
    cells = _cells(delta_t, k=k, c=c, phi=phi, dt=dt, substeps=substeps)
    if cells is None:
        return 0.0
    rows, L0, LP = cells
    best = 0.5
    for f, p, w in rows:
        num = f - L0 * w - target
        if num <= 0:
            return 0.0
        best = min(best, num / (2.0 * (p + LP * w)))
    return float(np.nextafter(best, 0.0))


def _agent_terms(d: Design, i: int):
    c = d.eta_sum[i] / d.r_eps
    return c, math.asin(d.delta[i] / d.r_eps), d.k[i]


def peer_crosstalk(d: Design, integrator: Integrator) -> tuple[float, ...]:
    """ρ_i per agent for the integrator: :meth:`Design.crosstalk_tolerance` for one
    substep (the hold's bound covers it), :func:`substeps_tolerance` for several. Pass it to
    :func:`shields.filter` as ``crosstalk``."""
    if integrator.substeps == 1:
        return tuple(d.crosstalk_tolerance())
    out = []
    for i in range(d.n_agents):
        c, phi, k = _agent_terms(d, i)
        out.append(substeps_tolerance(d.theta[i] / c, k=k, c=c, phi=phi, dt=integrator.dt,
                                      substeps=integrator.substeps,
                                      target=d.speed_margin / d.mu_bar[i]))  # fmt: skip
    return tuple(out)


def _raise_for_substeps(d: Design, integrator: Integrator, crosstalk: float) -> Design:
    """The hold's design with each θ_i raised (bisection; the bound is non-decreasing in θ)
    until the substeps' certified bound is above the margin at the crosstalk share asked
    for; r̄_i and h_i follow (9)."""
    from shields.conditions import InfeasibleDesignError

    thetas, raised = [], False
    for i in range(d.n_agents):
        c, phi, k = _agent_terms(d, i)
        target = d.speed_margin / d.mu_bar[i]

        def ok(theta, c=c, phi=phi, k=k, target=target):
            return certified_slack_substeps(
                theta / c, k=k, c=c, phi=phi, dt=integrator.dt, substeps=integrator.substeps,
                crosstalk=crosstalk) > target  # fmt: skip

        lo, hi = d.theta[i], float(np.nextafter(d.theta_max[i], 0.0))
        if not ok(hi):
            raise InfeasibleDesignError(
                f"no theta below theta_max = {d.theta_max[i]:.6g} satisfies the bound of "
                f"{integrator.substeps} substeps (dt = {integrator.dt} s) for agent {i}"
            )
        if not ok(lo):
            raised = True
            for _ in range(60):
                mid = 0.5 * (lo + hi)
                lo, hi = (mid, hi) if not ok(mid) else (lo, mid)
            lo = hi
        thetas.append(lo)
    if not raised:
        return d
    r_bar = tuple((t + 1.0) * d.r_eps for t in thetas)
    h = tuple(rb + dl for rb, dl in zip(r_bar, d.delta, strict=True))
    bad = [i for i in range(d.n_agents) if not h[i] < d.R[i]]
    if bad:
        raise InfeasibleDesignError(
            f"with {integrator.substeps} substeps the conflict radii need h_i = "
            f"{[h[i] for i in bad]} m >= R_i = {[d.R[i] for i in bad]} m for agents {bad}"
        )
    return replace(d, theta=tuple(thetas), r_bar=r_bar, h=h,
                   objective=f"{d.objective}; theta raised for {integrator.substeps} "
                   f"substeps")  # fmt: skip


def bound_semi_implicit(m, s, *, k: float, c: float, phi: float, hold: float,
                        crosstalk: float = 0.0):  # fmt: skip
    """G_i(m, s) [s]: the lower bound on β_ij(t_f)/(μ̄_i ‖q_ij(t_f)‖) at a first contact
    t_f = t_N + s, s ∈ (0, τ], of the semi-implicit Euler system (``docs/other_envs.md``):
    ``a [−a^m/k + τ Σ_{l=1}^{m} a^{l−1} g(c(s + lτ) + φ)] + τ g(cs + φ)`` with a = 1 − kτ,
    g(ψ) = cos ψ − 2ρ cos(ψ/2) (ρ = ``crosstalk``). It is at least the zero-order hold's
    F_i(m, s) of (S1) (:func:`shields.conditions.sampled.bound_hold`) wherever every angle
    c(s + lτ) + φ, l <= m, is below π/2, which is why a design for the hold τ covers it.
    It is :func:`bound_substeps` with one substep."""
    s = np.asarray(s, dtype=float)
    return _bound_substeps_j(m, s, np.ones_like(s), k=k, c=c, phi=phi, dt=hold, substeps=1,
                             crosstalk=crosstalk)  # fmt: skip


def segment_min_distance(p0: np.ndarray, p1: np.ndarray) -> np.ndarray:
    """The exact smallest distance over a step between agents that each move on a straight
    segment from ``p0`` (..., N, n) to ``p1`` (..., N, n): (..., N, N), +inf on the
    diagonal."""
    d0 = p0[..., :, None, :] - p0[..., None, :, :]
    w = (p1[..., :, None, :] - p1[..., None, :, :]) - d0
    ww = np.sum(w * w, -1)
    safe = np.where(ww > 0, ww, 1.0)
    t = np.where(ww > 0, np.clip(-np.sum(d0 * w, -1) / safe, 0.0, 1.0), 0.0)
    out = np.linalg.norm(d0 + t[..., None] * w, axis=-1)
    N = p0.shape[-2]
    return np.where(np.eye(N, dtype=bool), np.inf, out)


class ShieldedParallelEnv(BaseParallelWrapper):
    """The law of eqs. (2)–(5) on any PettingZoo parallel env of point agents: every step it
    reads the agents' true positions and velocities, measures them (exactly, or with a
    bounded error drawn from the wrapper's own Generator), turns each agent's action into its
    objective acceleration, filters (:func:`shields.filter` with the peer's damping left to
    the peer) and steps the env with the actions that command the filtered accelerations.

    :param env: the parallel env
    :param design: from :func:`peer_design` for this env's integrator and constants
    :param state: ``state(env) -> (q, v)``, (N, n) arrays in ``env.possible_agents`` order
    :param to_accel: ``to_accel(action) -> (n,)`` the acceleration an action commands
    :param to_action: ``to_action(w) -> action`` commanding acceleration w (n,)
    :param r_star: collision distance [m], for the ``collision`` info
    :param noise: Δ_n [m]: each observer measures each other agent's position with an error
        uniform in the ball of radius Δ_n (0: exact); must be <= the bound the design was
        solved for
    :param start_clearance: starts closer than this [m] are redrawn (a fresh reset of the
        env, continuing its own random stream), since the theorem assumes starts outside
        the conflict regions; default the design's largest h_i
    :param shielded: as in :func:`shields.filter`
    :param reserve: as in :func:`shields.filter`: the share of μ̄_i the env may add to a
        command (e.g. :func:`mpe2_reserve`)
    """

    def __init__(
        self,
        env,
        *,
        design: Design,
        state: Callable[[Any], tuple[np.ndarray, np.ndarray]],
        to_accel: Callable[[Any], np.ndarray],
        to_action: Callable[[np.ndarray], Any],
        r_star: float,
        noise: float = 0.0,
        start_clearance: float | None = None,
        shielded=None,
        reserve: float = 0.0,
        max_redraws: int = 1000,
    ):
        super().__init__(env)
        self.design = design
        self._state, self._to_accel, self._to_action = state, to_accel, to_action
        self.r_star = float(r_star)
        if not (math.isfinite(noise) and 0 <= noise):
            raise ValueError(f"noise must be finite >= 0, got {noise!r}")
        if noise > min(design.delta):
            raise ValueError(
                f"noise = {noise} m exceeds the sensing bound the design was solved for, "
                f"min Delta_i = {min(design.delta)} m"
            )
        self.noise = float(noise)
        self.start_clearance = (
            float(max(design.h)) if start_clearance is None else float(start_clearance)
        )
        self.shielded = shielded
        self.reserve = float(reserve)
        self.max_redraws = int(max_redraws)
        self._rng = np.random.default_rng()
        self.mu_bar = np.asarray(design.mu_bar, dtype=float)

    def _measure(self, q: np.ndarray) -> np.ndarray:
        N, n = q.shape
        if self.noise == 0:
            return q
        d = self._rng.normal(size=(N, N, n))
        d /= np.linalg.norm(d, axis=-1, keepdims=True)
        d *= self.noise * self._rng.uniform(size=(N, N, 1)) ** (1.0 / n)
        return q[None] + d

    def reset(self, seed=None, options=None):
        self._rng = np.random.default_rng(seed)
        obs, infos = self.env.reset(seed=seed, options=options)
        for _ in range(self.max_redraws):
            q, _ = self._state(self.env)
            gaps = segment_min_distance(q, q)
            if gaps.min() > self.start_clearance:
                return obs, infos
            obs, infos = self.env.reset(seed=None, options=options)
        raise RuntimeError(
            f"no start with every pair farther apart than {self.start_clearance} m in "
            f"{self.max_redraws} draws: the design's conflict radii are too large for this "
            f"env's start distribution"
        )

    def step(self, actions):
        agents = list(self.env.possible_agents)
        q, v = (np.asarray(a, dtype=float) for a in self._state(self.env))
        u_o = np.stack([np.asarray(self._to_accel(actions[a]), dtype=float) for a in agents])
        u_o = saturate(u_o, self.mu_bar)
        w, info = shield_filter(q, v, self._measure(q), u_o, self.design,
                                shielded=self.shielded, damping=False,
                                reserve=self.reserve)  # fmt: skip
        sent = {a: self._to_action(w[i]) for i, a in enumerate(agents) if a in actions}
        obs, rew, term, trunc, infos = self.env.step(sent)
        q1, _ = self._state(self.env)
        gaps = segment_min_distance(q, np.asarray(q1, dtype=float))
        low = gaps.min(axis=1)
        for i, a in enumerate(agents):
            if a in infos:
                extra = {k: float(info[k][i]) for k in FILTER_INFO}
                extra["min_distance"] = float(low[i])
                extra["collision"] = float(low[i] <= self.r_star)
                infos[a] = {**infos[a], **extra}
        return obs, rew, term, trunc, infos


# ------------------------------------------------------------------------------ MPE2
def _mpe2_world(env):
    world = getattr(env.unwrapped, "world", None)
    if world is None:
        raise TypeError(f"not an MPE2 env (no .unwrapped.world): {type(env.unwrapped).__name__}")
    return world


def soft_contact_reserve(design: Design, *, r_star: float, force: float, margin: float,
                         mass: float) -> float:  # fmt: skip
    """The share D of μ̄ a simulator with float32 actions and softplus contacts may add to a
    command (``docs/other_envs.md``): the rounding (at most 2⁻²³ of the command's norm) plus
    every other agent's contact force at a distance of at least r + ε, where the theorem keeps
    them until a first contact, ``force · margin · log(1 + e^{−(r_ε − r*)/margin})`` each,
    over the (smallest) mass."""
    gap = design.r_eps - r_star
    contact = force * margin * math.log1p(math.exp(-gap / margin)) / mass
    return 2.0**-23 + (design.n_agents - 1) * contact / float(min(design.mu_bar))


def mpe2_reserve(world, design: Design) -> float:
    """The share D of μ̄ an MPE2 world may add to a command (``docs/other_envs.md``): the
    float32 rounding of the action (at most 2⁻²³ of the command's norm) plus the soft
    contact force of every other agent at a distance of at least r + ε, where the theorem
    keeps them until a first contact: ``contact_force · m · log(1 + e^{−(r_ε − r*)/m})``
    each (m the contact margin), over the mass."""
    agents = list(world.agents)
    return soft_contact_reserve(design, r_star=2.0 * max(float(a.size) for a in agents),
                                force=float(world.contact_force),
                                margin=float(world.contact_margin),
                                mass=min(float(a.mass) for a in agents))  # fmt: skip


def mpe2_shield(env, *, mu_bar: float = 1.0, R: float = 1.0, noise: float = 0.0,
                speed_margin: float = 0.01, crosstalk: float = 0.0,
                shielded=None) -> ShieldedParallelEnv:  # fmt: skip
    """The shield on an MPE2 parallel env with continuous actions (e.g.
    ``mpe2.simple_spread_v3.parallel_env(continuous_actions=True)``), its design solved from
    the env's own constants: dt, damping, each agent's mass, accel (sensitivity, 5 when
    unset), max_speed and size (r* = twice the largest), its explicit Euler order
    (``docs/other_envs.md``).

    The action ``[no-op, +x, −x, +y, −y]`` ∈ [0, 1]⁵ commands the acceleration
    ``sensitivity/mass · (a₁ − a₂, a₃ − a₄)`` (a box); the objective is that, saturated to
    the disc μ̄, and the filtered w is sent back as the action of the same form (float64,
    within [0, 1] since ‖w‖ <= μ̄ <= sensitivity/mass).

    :param mu_bar: μ̄ [m/s²] the shield commands (η = μ̄ dt/damping)
    :param R: the law's detection radius [m] (MPE2's agents see every other agent)
    :param noise: Δ [m] of the shield's measurements (:class:`ShieldedParallelEnv`)
    :param speed_margin, crosstalk: as in :func:`shields.design`; the crosstalk share asked
        for is at least 4 D (D = :func:`mpe2_reserve`), so the env's own disturbance fits in
        it
    :raises ValueError: continuous actions off, u_noise set, or μ̄ beyond the force limit
    """
    world = _mpe2_world(env)
    agents = list(world.agents)
    if not getattr(env.unwrapped, "continuous_actions", False):
        raise ValueError("mpe2_shield needs continuous_actions=True (the law commands a "
                         "continuous acceleration)")  # fmt: skip
    if any(getattr(a, "u_noise", None) for a in agents):
        raise ValueError("mpe2_shield: an agent has u_noise set; the proof assumes the "
                         "commanded acceleration is applied as sent")  # fmt: skip
    sens = np.array([5.0 if a.accel is None else float(a.accel) for a in agents])
    mass = np.array([float(a.mass) for a in agents])
    limit = float(np.min(sens / mass))
    if mu_bar > limit:
        raise ValueError(f"mu_bar = {mu_bar} exceeds the force limit accel/mass = {limit} "
                         f"m/s^2 of an MPE2 agent")  # fmt: skip
    speeds = [a.max_speed for a in agents if a.max_speed is not None]
    integ = Integrator(dt=float(world.dt), damping=float(world.damping), order="explicit")
    r_star = 2.0 * max(float(a.size) for a in agents)

    def solve(share):
        return peer_design(integ, n_agents=len(agents), mu_bar=mu_bar, r_star=r_star, R=R,
                           delta=noise, max_speed=min(speeds) if speeds else None,
                           speed_margin=speed_margin, crosstalk=share)  # fmt: skip

    d = solve(crosstalk)
    if 3.0 * mpe2_reserve(world, d) >= min(d.crosstalk_tolerance()):
        d = solve(max(crosstalk, 4.0 * mpe2_reserve(world, d)))
    scale = float(sens[0] / mass[0])
    if not np.allclose(sens / mass, scale):
        raise ValueError(f"mpe2_shield needs one accel/mass for every agent, got {sens / mass}")

    def state(e):
        w = _mpe2_world(e)
        return (np.array([a.state.p_pos for a in w.agents], dtype=float),
                np.array([a.state.p_vel for a in w.agents], dtype=float))  # fmt: skip

    def to_accel(action):
        a = np.asarray(action, dtype=float)
        return scale * np.array([a[2] - a[1], a[4] - a[3]])  # MPE2: u = (a2 − a1, a4 − a3)

    def to_action(w):
        x, y = w / scale
        return np.array(
            [0.0, max(-x, 0.0), max(x, 0.0), max(-y, 0.0), max(y, 0.0)], dtype=np.float32
        )  # fmt: skip  (the action space's dtype)

    return ShieldedParallelEnv(env, design=d, state=state, to_accel=to_accel,
                               to_action=to_action, r_star=r_star, noise=noise,
                               shielded=shielded, reserve=mpe2_reserve(world, d))  # fmt: skip


def mpe2_pursuit(env, agents) -> dict:
    """A colliding objective for an MPE2 env (the stress test of ``tests/test_peers.py`` and
    ``benchmarks/peer_shield.py``): every agent of ``agents`` drives at full force toward the
    next one, as float32 actions ``[no-op, −x, +x, −y, +y]``."""
    q = np.array([a.state.p_pos for a in _mpe2_world(env).agents])
    out = {}
    for i, a in enumerate(agents):
        t = q[(i + 1) % len(q)] - q[i]
        act = np.zeros(5, dtype=np.float32)
        act[2], act[1], act[4], act[3] = max(t[0], 0), max(-t[0], 0), max(t[1], 0), max(-t[1], 0)
        out[a] = np.clip(act * 5, 0, 1).astype(np.float32)
    return out


# ------------------------------------------------------------------------------ VMAS
class VmasShield:
    """The shield on a VMAS environment (``vmas.make_env(..., continuous_actions=True)``,
    holonomic agents), batched in torch on the env's device: every step it filters each
    agent's action as the objective (``shields.filter`` on the tensors, float64), sends the
    actions that command the filtered accelerations, and checks the distance over the step
    exactly (the substeps' straight segments: with 2 substeps the midpoint is
    q⁺ − (τ/2) v⁺). The design is solved from the env's own dt, substeps, drag, mass,
    u_range, u_multiplier, max_speed and agent radii (:func:`peer_design`,
    ``docs/other_envs.md``, "Substeps").

    Use it as the env: ``reset(seed)``, ``reset_at(index)``, ``step(actions)`` (a list of
    (B, 2) tensors in ``env.agents`` order) return what VMAS returns; each agent's info dict
    gains (B,) tensors of :data:`PEER_INFO`. Starts closer than the design's largest h_i are
    redrawn with ``reset_at`` (VMAS's own random state).

    :param mu_bar: μ̄ [m/s²] (default the force limit u_range · u_multiplier / mass)
    :param R: the law's detection radius [m]
    :param noise: Δ [m]: the shield measures positions with an error uniform in that ball,
        from its own torch Generator (seeded by ``reset``)
    :raises ValueError: what the model cannot cover: discrete actions, bounds
        (``enforce_bounds``), friction, gravity, action noise, a binding speed clamp, more
        than 2 substeps, agents of different limits
    """

    def __init__(self, env, *, mu_bar: float | None = None, R: float = 1.0,
                 noise: float = 0.0, speed_margin: float = 0.01, crosstalk: float = 0.0,
                 shielded=None, max_redraws: int = 1000):  # fmt: skip
        import torch

        self.env, self.torch = env, torch
        world = env.world
        agents = list(world.agents)
        problems = []
        if not env.continuous_actions:
            problems.append("continuous_actions=False")
        if world._x_semidim is not None or world._y_semidim is not None:
            problems.append(f"world bounds (x_semidim={world._x_semidim}, "
                            f"y_semidim={world._y_semidim}) clamp positions")  # fmt: skip
        if world._linear_friction or any(a.linear_friction for a in agents):
            problems.append("linear friction")
        if bool((world._gravity != 0).any()):
            problems.append(f"gravity {world._gravity.tolist()}")
        if world._substeps > 2:
            problems.append(f"substeps = {world._substeps} (the exact check needs <= 2)")
        for a in agents:
            if type(a.dynamics).__name__ != "Holonomic":
                problems.append(f"{a.name}: dynamics {type(a.dynamics).__name__}")
            if a.u_noise and float(np.max(a.u_noise)) > 0:
                problems.append(f"{a.name}: u_noise {a.u_noise}")
            if a.drag is not None and a.drag != world._drag:
                problems.append(f"{a.name}: its own drag {a.drag}")
            if a.max_f is not None or a.f_range is not None or a.v_range is not None:
                problems.append(f"{a.name}: max_f/f_range/v_range set")
        if problems:
            raise ValueError("VmasShield cannot cover this env: " + "; ".join(problems))
        limits = {float(np.min(np.asarray(a.u_range) * np.asarray(a.u_multiplier))) / a.mass
                  for a in agents}  # fmt: skip
        if len(limits) != 1:
            raise ValueError(f"VmasShield needs one force limit per mass, got {sorted(limits)}")
        limit = limits.pop()
        mu_bar = limit if mu_bar is None else float(mu_bar)
        if mu_bar > limit:
            raise ValueError(f"mu_bar = {mu_bar} exceeds the force limit u_range * u_multiplier"
                             f" / mass = {limit} m/s^2")  # fmt: skip
        self.integrator = Integrator(
            dt=float(world._dt),
            damping=float(world._drag),
            order="semi-implicit",
            substeps=int(world._substeps),
        )
        speeds = [a.max_speed for a in agents if a.max_speed is not None]
        radius = max(float(a.shape.radius) for a in agents)
        self.r_star = 2.0 * radius
        self.noise = float(noise)
        self.design = peer_design(self.integrator, n_agents=len(agents), mu_bar=mu_bar,
                                  r_star=self.r_star, R=R, delta=noise,
                                  max_speed=min(speeds) if speeds else None,
                                  speed_margin=speed_margin, crosstalk=crosstalk)  # fmt: skip
        self.reserve = soft_contact_reserve(self.design, r_star=self.r_star,
                                            force=float(world._collision_force),
                                            margin=float(world._contact_margin),
                                            mass=min(float(a.mass) for a in agents))  # fmt: skip
        self.crosstalk = peer_crosstalk(self.design, self.integrator)
        if not all(3.0 * self.reserve < r for r in self.crosstalk):
            raise ValueError(
                f"the env's disturbance share {self.reserve:.3g} needs a crosstalk tolerance "
                f"above {3 * self.reserve:.3g}, the design has {self.crosstalk}: ask for "
                f"crosstalk >= {4 * self.reserve:.3g}"
            )
        self.scale = [float(np.asarray(a.u_multiplier).reshape(-1)[0]) / a.mass for a in agents]
        self.u_range = [float(np.min(a.u_range)) for a in agents]
        self.shielded = shielded
        self.max_redraws = int(max_redraws)
        self._gen = torch.Generator(device=env.device)

    # -- state
    def _state(self):
        t = self.torch
        q = t.stack([a.state.pos for a in self.env.world.agents], dim=1).to(t.float64)
        v = t.stack([a.state.vel for a in self.env.world.agents], dim=1).to(t.float64)
        return q, v

    def _clear(self, q):
        d = q[:, :, None] - q[:, None]
        dist = self.torch.linalg.vector_norm(d, dim=-1)
        N = q.shape[1]
        dist = dist + self.torch.eye(N, dtype=dist.dtype, device=dist.device) * 1e9
        return dist.amin(dim=(1, 2)) > max(self.design.h)

    def _redraw(self, indices):
        for b in indices:
            for _ in range(self.max_redraws):
                if bool(self._clear(self._state()[0][b : b + 1])[0]):
                    break
                self.env.reset_at(b, return_observations=False)
            else:
                raise RuntimeError(
                    f"no start with every pair farther apart than {max(self.design.h)} m in "
                    f"{self.max_redraws} draws for scene {b}"
                )

    def reset(self, seed=None):
        if seed is not None:
            self._gen.manual_seed(int(seed))
        self.env.reset(seed=seed, return_observations=False)
        self._redraw(range(self.env.num_envs))
        return self.env.get_from_scenario(get_observations=True, get_rewards=False,
                                          get_infos=False, get_dones=False)[0]  # fmt: skip

    def reset_at(self, index: int):
        self.env.reset_at(index, return_observations=False)
        self._redraw([index])
        obs = self.env.get_from_scenario(get_observations=True, get_rewards=False,
                                         get_infos=False, get_dones=False)[0]  # fmt: skip
        return [o[index] for o in obs]

    # -- step
    def _measure(self, q):
        if self.noise == 0:
            return q
        t = self.torch
        B, N, n = q.shape
        d = t.randn((B, N, N, n), generator=self._gen, dtype=q.dtype, device=q.device)
        d = d / t.linalg.vector_norm(d, dim=-1, keepdim=True)
        rad = t.rand((B, N, N, 1), generator=self._gen, dtype=q.dtype, device=q.device)
        return q[:, None] + d * self.noise * rad ** (1.0 / n)

    def step(self, actions):
        t = self.torch
        if isinstance(actions, dict):
            actions = [actions[a.name] for a in self.env.agents]
        q0, v0 = self._state()
        scale = t.as_tensor(self.scale, dtype=t.float64, device=q0.device)[:, None]
        u_o = t.stack([t.as_tensor(a, device=q0.device) for a in actions], 1).to(t.float64)
        u_o = u_o * scale  # the acceleration each action asks for
        mu = t.as_tensor(self.design.mu_bar, dtype=t.float64, device=q0.device)[:, None]
        norm = t.linalg.vector_norm(u_o, dim=-1, keepdim=True)
        u_o = u_o * t.where(norm > mu, mu / t.where(norm > 0, norm, 1.0), 1.0)
        w, info = shield_filter(q0, v0, self._measure(q0), u_o, self.design, damping=False,
                                shielded=self.shielded, reserve=self.reserve,
                                crosstalk=self.crosstalk)  # fmt: skip
        sent = [(w[:, i] / self.scale[i]).clamp(-self.u_range[i], self.u_range[i]).to(t.float32)
                for i in range(w.shape[1])]  # fmt: skip
        obs, rews, dones, infos = self.env.step(sent)
        q1, v1 = self._state()
        points = [q0, q1]
        if self.integrator.substeps == 2:
            points = [q0, q1 - 0.5 * self.integrator.dt * v1, q1]
        low = None
        for p0, p1 in zip(points[:-1], points[1:], strict=True):
            gap = segment_min_distance(p0.cpu().numpy(), p1.cpu().numpy())
            low = gap.min(-1) if low is None else np.minimum(low, gap.min(-1))
        low_t = t.as_tensor(low, device=q0.device)
        for i, extra in enumerate(infos):
            for k in FILTER_INFO:
                extra[k] = info[k][:, i]
            extra["min_distance"] = low_t[:, i]
            extra["collision"] = (low_t[:, i] <= self.r_star).to(t.float64)
        return obs, rews, dones, infos


def vmas_pursuit(env) -> list:
    """A colliding objective for a VMAS env (the stress test of ``tests/test_peers.py`` and
    ``benchmarks/peer_shield.py``): every agent drives at full force toward the next one,
    a list of (B, 2) actions in ``env.agents`` order."""
    import torch

    q = torch.stack([a.state.pos for a in env.world.agents], 1)
    out = []
    for i, agent in enumerate(env.world.agents):
        d = q[:, (i + 1) % q.shape[1]] - q[:, i]
        u = d / torch.linalg.vector_norm(d, dim=-1, keepdim=True).clamp_min(1e-12)
        out.append(u * float(np.min(agent.u_range)))
    return out
