"""The CBF-QP shield baseline (issue 13): the braking-distance control barrier function of
Wang, Ames & Egerstedt (IEEE T-RO 2017) for double integrators, filtered decentrally at every
physics substep, as an env controller (:mod:`colav_env.controller`) and a PettingZoo wrapper.

Agent i's applied control is split as in the paper's law and the env's own controller,
``u_i = w_i − k_i q̇_i`` with ``‖w_i‖ ≤ μ̄_i`` (so ‖u_i‖ ≤ μ_i and Lemma 3.1's ‖q̇_i‖ ≤ η_i
hold); unfiltered, ``w_i = u^o_i`` is the env's damped objective. Per detected neighbour j,
with Δp = q_i − q_j, Δv = q̇_i − q̇_j, s = ‖Δp‖, ŝ = Δp/s and α = α_i + α_j::

    h_ij = √(2 α (s − D_s)) + ŝᵀΔv                                   (braking distance)
    ḣ_ij = α ŝᵀΔv / √(2α(s − D_s)) + (‖Δv‖² − (ŝᵀΔv)²)/s + ŝᵀ(u_i − u_j) ≥ −γ h_ij³

and with u = w − k q̇ the pair's constraint is ``ŝᵀ(w_i − w_j) ≥ c_ij`` where
``c_ij = −γh³ − α ŝᵀΔv/√(2α(s − D_s)) − (‖Δv‖² − (ŝᵀΔv)²)/s + ŝᵀ(k_i q̇_i − k_j q̇_j)``.
Agent i takes its share ``ŝᵀw_i ≥ α_i/(α_i + α_j) · c_ij`` and solves
``min ‖w_i − u^o_i‖² s.t. its constraints, ‖w_i‖ ≤ μ̄_i`` exactly (:mod:`shields.qp`).
The default α_i = μ̄_i: each agent's authority on w; the damping enters as known drift, so
the braking model is the true dynamics'. ``docs/baselines.md`` derives it all.

Variants (each its own compiled control function), on the *measured* Δp = q_i − q̂_j:

- ``cbf``: Δv from the measurements, by a fading-memory (critically damped α-β) filter of
  the measured neighbour position, time constant ``velocity_tau`` (0: plain one-substep
  finite differences), what a real agent could know; at a neighbour's first detection (and
  the first substep after a reset) the filter starts from the neighbour closing in at its
  top speed η_j (the cautious prior);
- ``cbf_privileged``: the true Δv = q̇_i − q̇_j (an upper bound on what the CBF could do);
- ``cbf_robust``: the estimated Δv, with h replaced by its lower bound over every state
  consistent with the measurement (‖d_i‖ ≤ Δ_i, after Dean et al., CoRL 2020): D_s + Δ_i,
  and the velocity term minimised over the cone of directions within asin(Δ_i/s) of the
  measured one, less a velocity margin.

Static obstacles B(c, ρ) are slots of the neighbour table (:mod:`colav_env.topology`; the
filter reads each slot's kind and radius from it): a partner at rest that takes no share,
h_io = √(2α_i(‖q_i − ĉ‖ − ρ − D_s)) + ŝᵀq̇_i with the whole constraint agent i's, its velocity
0 in every variant (no filter memory, no prior, no velocity margin), ``cbf_robust`` adding
Δ_i to D_s + ρ (``docs/baselines.md`` §5b).

A neighbour measured inside the barrier's domain boundary (‖x‖ ≤ D_s, + Δ_i robust: h is
undefined there) gets the constraint of full braking, ŝᵀw_i ≥ μ̄_i (counted in
``outside_barrier``). Infeasibility (the constraints and the ball have no common point): the
least-violating point (:func:`shields.qp.least_violating`; one neighbour: full push μ̄_i ŝ away
from it), counted in the ``infeasible`` info.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from pettingzoo.utils.wrappers import BaseParallelWrapper

from colav_env._jit import file_digest, jit, renamed
from colav_env.config import EnvConfig
from colav_env.controller import (
    REDUCE_MAX,
    REDUCE_MEAN,
    Controller,
    control_function,
    memory_layout,
    param_columns,
)
from colav_env.topology import AGENT
from shields.crowd import TABLE_DIGEST, table_arrays
from shields.qp import INFEASIBLE, beta_at, g_at, least_violating, out_at, solve, work_size
from shields.shield import shielded_flags, unshielded_base

__all__ = [
    "VARIANTS",
    "CBF_INFO",
    "CBF_REDUCE",
    "DEFAULT_GAMMA",
    "DEFAULT_D_MARGIN",
    "DEFAULT_VELOCITY_TAU",
    "CBFParams",
    "cbf_controller",
    "CBFShield",
    "memory_size",
    "memory_blocks",
    "PARAM_NAMES",
    "barrier",
    "cbf_control",
    "cbf_privileged_control",
    "cbf_robust_control",
]

VARIANTS = ("cbf", "cbf_privileged", "cbf_robust")
#: the infos the filter reports, and how each is reduced over a step's substeps: the
#: fraction of substeps it changed the control; the mean ‖u − u_nominal‖/μ̄_i (u_nominal =
#: u^o − k q̇, the env's unfiltered control); the fraction of substeps it fell back to the
#: least-violating point; the fraction of substeps some neighbour was measured inside the
#: barrier's domain boundary D_s (+ Δ_i); the largest error of its relative-velocity estimate
#: [m/s] (0 for cbf_privileged; a diagnostic the filter never reads)
CBF_INFO = ("shield_active", "intervention", "infeasible", "outside_barrier", "velocity_error")
CBF_REDUCE = (REDUCE_MEAN, REDUCE_MEAN, REDUCE_MEAN, REDUCE_MEAN, REDUCE_MAX)
# The defaults were tuned on the random scenario with the goal policy: fewest collisions
# under the paper's sensing and under exact sensing, then highest success, then shortest time
# to goal under the paper's sensing, over a grid (500 episodes) and its best eight again on
# 2000 fresh episodes (docs/baselines.md §8).
#: γ [s/m²] of ḣ ≥ −γh³ per variant
DEFAULT_GAMMA = {"cbf": 0.03, "cbf_privileged": 0.03, "cbf_robust": 10.0}
#: D_s = r* + this [m] per variant (cbf_robust adds Δ_i on top)
DEFAULT_D_MARGIN = {"cbf": 1.0, "cbf_privileged": 1.0, "cbf_robust": 0.25}
#: the velocity filter's time constant [s] of the estimating variants
DEFAULT_VELOCITY_TAU = {"cbf": 0.05, "cbf_robust": 0.0}

#: the names of an agent's parameters, in the column order of the filter's ``par``: shielded
#: (1.0 or 0.0), μ̄_i, α_i, k_i, η_i, D_s, γ, Δ_i (0 but for cbf_robust), the velocity margin,
#: the hold h and θ = exp(−h/τ) of the velocity filter (0 without one)
PARAM_NAMES = ("shielded", "mu_bar", "alpha", "k", "eta", "D_s", "gamma", "delta",
               "velocity_margin", "hold", "theta")  # fmt: skip
_COLUMN = param_columns(PARAM_NAMES)
#: the columns the compiled filter reads (numba compiles them in as constants)
P_SHIELDED = _COLUMN["shielded"]
P_MU_BAR = _COLUMN["mu_bar"]
P_ALPHA = _COLUMN["alpha"]
P_K = _COLUMN["k"]
P_ETA = _COLUMN["eta"]
P_DS = _COLUMN["D_s"]
P_GAMMA = _COLUMN["gamma"]
P_DELTA = _COLUMN["delta"]
P_VMARGIN = _COLUMN["velocity_margin"]
P_HOLD = _COLUMN["hold"]
P_THETA = _COLUMN["theta"]
N_PAR = len(PARAM_NAMES)
C = len(CBF_INFO)
#: where the memory starts in an agent's ``sv`` row: after the C infos. The filter computes
#: the offsets of :func:`memory_blocks` from the shapes it gets: ``started`` at _OWN,
#: ``velocity`` at _OWN + 1, ``tracks`` at _OWN + 1 + n, ``qp`` at _OWN + 1 + n + (N − 1)(2n + 1)
_OWN = C


def memory_blocks(n_agents: int, n: int, n_obstacles: int = 0) -> tuple[tuple[str, int], ...]:
    """The filter's memory for N agents and K static obstacles in n dimensions, as named
    blocks (:func:`colav_env.controller.memory_layout`): ``started`` (1: set at the first
    substep since the reset), ``velocity`` (n: q̇_i at the last substep), ``tracks`` (per other
    agent, the table's first N − 1 slots (:mod:`colav_env.topology`): tracking, x̂ (n), v̂_j
    (n); an obstacle needs no velocity filter), ``qp`` (the QP's buffer,
    :func:`shields.qp.work_size` of max(N − 1, 1) + K slots) and ``spare`` (the 2n + 1 a lone
    agent's buffer is sized past its empty table; 0 for N ≥ 2)."""
    A = max(n_agents - 1, 1)
    return (
        ("started", 1),
        ("velocity", n),
        ("tracks", (n_agents - 1) * (2 * n + 1)),
        ("qp", work_size(A + n_obstacles, n)),
        ("spare", (A - (n_agents - 1)) * (2 * n + 1)),
    )


def memory_size(n_agents: int, n: int, n_obstacles: int = 0) -> int:
    """Q, the numbers of memory per agent the filter keeps for N agents and K static
    obstacles in n dimensions: the total of :func:`memory_blocks`."""
    return sum(size for _, size in memory_layout(memory_blocks(n_agents, n, n_obstacles)).values())


# ------------------------------------------------------------------ the compiled filter
def _cbf_impl(b, i, x, det, uo, v, par, u, sv, others, kind, radius, ESTIMATE, ROBUST):
    """The filter for agent i of scene b (module docstring), with the velocity estimated
    (``ESTIMATE``) or true, the barrier nominal or robust (``ROBUST``); ``others``, ``kind``,
    ``radius`` are the neighbour table (:mod:`colav_env.topology`). A static obstacle's slot
    is a partner at rest that takes no share: its velocity 0 (known, not estimated), α_j = 0
    and the barrier's distance D + ρ from its measured centre (``docs/baselines.md``)."""
    n = uo.shape[2]
    M = x.shape[1]
    mu = par[i, P_MU_BAR]
    kg = par[i, P_K]
    nb_at = _OWN + 1 + n
    qp = nb_at + (uo.shape[1] - 1) * (2 * n + 1)
    gq = qp + g_at(n, M)
    bq = qp + beta_at(n, M)
    oq = qp + out_at(n, M)
    for k in range(n):
        sv[b, i, qp + k] = uo[b, i, k]
    if par[i, P_SHIELDED] == 0.0:
        for k in range(n):
            u[b, i, k] = uo[b, i, k] - kg * v[b, i, k]
        for c in range(C):
            sv[b, i, c] = 0.0
        return
    hold = par[i, P_HOLD]
    if ESTIMATE and sv[b, i, _OWN] == 0.0:  # first substep since the reset
        sv[b, i, _OWN] = 1.0
        for k in range(n):
            sv[b, i, _OWN + 1 + k] = v[b, i, k]
    theta = par[i, P_THETA]
    gain_x = 1.0 - theta * theta
    gain_v = (1.0 - theta) * (1.0 - theta) / hold
    alpha_i = par[i, P_ALPHA]
    delta = par[i, P_DELTA] if ROBUST else 0.0
    D = par[i, P_DS] + delta
    gamma = par[i, P_GAMMA]
    vmargin = par[i, P_VMARGIN] if ROBUST else 0.0
    m_rows = 0
    domain = False
    verr = 0.0
    for m in range(M):
        j = others[i, m]
        static = kind[i, m] != AGENT
        f = nb_at + m * (2 * n + 1)  # an agent's filter: flag, x̂, v̂_j (agents' slots first)
        if det[b, m] <= 0.0:
            if not static:
                sv[b, i, f] = 0.0
            continue
        s2 = 0.0
        for k in range(n):
            s2 += x[b, m, k] * x[b, m, k]
        s = math.sqrt(s2)
        # the constraint's row: first the line of sight ŝ = x/s from j to i (s = 0: the
        # first axis, the law's convention)
        row = gq + m_rows * n
        for k in range(n):
            if s > 0.0:
                sv[b, i, row + k] = x[b, m, k] / s
            else:
                sv[b, i, row + k] = 1.0 if k == 0 else 0.0
        # the relative velocity Δv goes to u[b, i] (scratch until the control is written)
        if static:  # an obstacle never moves: Δv = q̇_i, exactly
            for k in range(n):
                u[b, i, k] = v[b, i, k]
        elif ESTIMATE:
            eta_j = par[j, P_ETA]
            if sv[b, i, f] == 0.0:  # first detection: x̂ = x, j closing at top speed
                sv[b, i, f] = 1.0
                for k in range(n):
                    sv[b, i, f + 1 + k] = x[b, m, k]
                    sv[b, i, f + 1 + n + k] = eta_j * sv[b, i, row + k]
            else:  # predict with own exact ZOH displacement and j's constant velocity
                for k in range(n):
                    disp = 0.5 * hold * (sv[b, i, _OWN + 1 + k] + v[b, i, k])
                    pred = sv[b, i, f + 1 + k] + disp - hold * sv[b, i, f + 1 + n + k]
                    res = x[b, m, k] - pred
                    sv[b, i, f + 1 + k] = pred + gain_x * res
                    sv[b, i, f + 1 + n + k] -= gain_v * res
            vj2 = 0.0
            for k in range(n):
                vj2 += sv[b, i, f + 1 + n + k] * sv[b, i, f + 1 + n + k]
            clip = eta_j / math.sqrt(vj2) if vj2 > eta_j * eta_j else 1.0  # ‖q̇_j‖ ≤ η_j
            e2 = 0.0
            for k in range(n):
                vj = clip * sv[b, i, f + 1 + n + k]
                u[b, i, k] = v[b, i, k] - vj
                e2 += (vj - v[b, j, k]) * (vj - v[b, j, k])
            verr = max(verr, math.sqrt(e2))
        else:
            for k in range(n):
                u[b, i, k] = v[b, i, k] - v[b, j, k]
        Dm = D + radius[i, m] if static else D  # from an obstacle's centre: D + ρ
        if not s - Dm > 1e-9 * (1.0 + Dm):  # outside the barrier's domain: push away at full
            domain = True
            sv[b, i, bq + m_rows] = mu
            m_rows += 1
            continue
        a = 0.0
        for k in range(n):
            a += sv[b, i, row + k] * u[b, i, k]
        bb = 0.0
        for k in range(n):
            e = u[b, i, k] - a * sv[b, i, row + k]
            bb += e * e
        bperp = math.sqrt(bb)
        alpha = alpha_i if static else alpha_i + par[j, P_ALPHA]  # an obstacle brakes nothing
        gs = math.sqrt(2.0 * alpha * (s - Dm))
        vm = 0.0 if static else vmargin  # an obstacle's velocity is known: no estimate error
        if not ROBUST:
            h = gs + a
            drift = alpha * a / gs + bb / s
        else:
            phi = math.asin(min(delta / s, 1.0)) if n > 1 else 0.0
            psi = math.atan2(bperp, a)
            if psi + phi <= math.pi:
                cph = math.cos(phi)
                sph = math.sin(phi)
                h = gs + a * cph - bperp * sph - vm
                drift = alpha * a / gs + (a * sph + bperp * cph) * (bperp + a * sph / cph) / s
                # the worst direction: ŝ rotated by φ away from Δv's perpendicular part
                if bperp > 0.0:
                    for k in range(n):
                        e = (u[b, i, k] - a * sv[b, i, row + k]) / bperp
                        sv[b, i, oq + k] = e
                else:  # Δv ∥ ŝ: any perpendicular direction (the axis least along ŝ)
                    kk = 0
                    for k in range(n):
                        if abs(sv[b, i, row + k]) < abs(sv[b, i, row + kk]):
                            kk = k
                    ee = 0.0
                    for k in range(n):
                        e = (1.0 if k == kk else 0.0) - sv[b, i, row + kk] * sv[b, i, row + k]
                        sv[b, i, oq + k] = e
                        ee += e * e
                    for k in range(n):
                        sv[b, i, oq + k] /= math.sqrt(ee)
                for k in range(n):
                    sv[b, i, row + k] = cph * sv[b, i, row + k] - sph * sv[b, i, oq + k]
            else:  # the cone holds −Δv: the worst direction is −Δv/‖Δv‖
                vv = math.sqrt(a * a + bb)
                h = gs - vv - vm
                drift = alpha * a / gs
                for k in range(n):
                    sv[b, i, row + k] = -u[b, i, k] / vv
        # c = −γh³ − (ḣ's drift) + dirᵀ(k_i q̇_i − k_j q̇_j), with q̇_j = q̇_i − Δv (0 for an
        # obstacle); agent i's share α_i/α of it (the whole of it against an obstacle)
        damp = 0.0
        kj = 0.0 if static else par[j, P_K]
        for k in range(n):
            damp += sv[b, i, row + k] * (kg * v[b, i, k] - kj * (v[b, i, k] - u[b, i, k]))
        cij = -gamma * h * h * h - drift + damp
        beta = (alpha_i / alpha) * cij
        if beta > -mu:  # else never active inside the ball: dropped
            sv[b, i, bq + m_rows] = beta
            m_rows += 1
    if ESTIMATE:
        for k in range(n):
            sv[b, i, _OWN + 1 + k] = v[b, i, k]
    status = solve(sv, b, i, qp, m_rows, n, M, mu)
    if status == INFEASIBLE:
        least_violating(sv, b, i, qp, m_rows, n, M, mu)
    dev = 0.0
    for k in range(n):
        w = sv[b, i, oq + k]
        dev += (w - uo[b, i, k]) * (w - uo[b, i, k])
        u[b, i, k] = w - kg * v[b, i, k]
    dev = math.sqrt(dev)
    sv[b, i, 0] = 1.0 if dev > 0.0 else 0.0
    sv[b, i, 1] = dev / mu
    sv[b, i, 2] = 1.0 if status == INFEASIBLE else 0.0
    sv[b, i, 3] = 1.0 if domain else 0.0
    sv[b, i, 4] = verr


#: numba checks only the time stamp of a cached function's own file: the filter's and the
#: control functions' names carry a digest of the solver's file (the control functions' also
#: :data:`shields.crowd.TABLE_DIGEST`), so an edit to it recompiles them and their step
#: kernels. The filter is one compiled function the three variants call
#: (not inlined into each step kernel: that took 400 s to compile, this takes seconds).
_QP_DIGEST = file_digest(Path(__file__).with_name("qp.py"))
_cbf = jit(renamed(_cbf_impl, f"_cbf_{_QP_DIGEST}"))


def _control(func):
    return control_function(renamed(func, f"{func.__name__}_{_QP_DIGEST}_{TABLE_DIGEST}"))


# Each variant reads the neighbour table ``topo`` (called without it, the first interface's
# nine arguments, the obstacle-free table: shields.crowd.table_arrays).
@_control
def cbf_control(b, i, x, det, uo, v, par, u, sv, topo=None):
    """The ``cbf`` variant: measured position, filtered finite-difference velocity."""
    others, kind, radius = table_arrays(topo)
    _cbf(b, i, x, det, uo, v, par, u, sv, others, kind, radius, True, False)


@_control
def cbf_privileged_control(b, i, x, det, uo, v, par, u, sv, topo=None):
    """The ``cbf_privileged`` variant: measured position, true relative velocity."""
    others, kind, radius = table_arrays(topo)
    _cbf(b, i, x, det, uo, v, par, u, sv, others, kind, radius, False, False)


@_control
def cbf_robust_control(b, i, x, det, uo, v, par, u, sv, topo=None):
    """The ``cbf_robust`` variant: the barrier's lower bound over the measurement error."""
    others, kind, radius = table_arrays(topo)
    _cbf(b, i, x, det, uo, v, par, u, sv, others, kind, radius, True, True)


_CONTROLS = {
    "cbf": cbf_control,
    "cbf_privileged": cbf_privileged_control,
    "cbf_robust": cbf_robust_control,
}


# ------------------------------------------------------------------ array forms
def barrier(
    dp: np.ndarray,
    dv: np.ndarray,
    *,
    alpha: np.ndarray | float,
    D: np.ndarray | float,
    delta: np.ndarray | float = 0.0,
    velocity_margin: np.ndarray | float = 0.0,
    robust: bool = False,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The barrier h, the drift of ḣ and ∂h/∂Δv, as the compiled filter computes them.

    Nominal: ``h = √(2α(s − D)) + ŝᵀΔv`` and ``ḣ = drift + ŝᵀΔu`` with
    ``drift = αŝᵀΔv/√(2α(s − D)) + (‖Δv‖² − (ŝᵀΔv)²)/s``. Robust (``docs/baselines.md``):
    the velocity term minimised over the directions within φ = asin(Δ/s) of ŝ, less the
    margin (D already includes Δ).

    :param dp: measured relative positions q_i − q̂_j (..., n) [m], with ‖dp‖ > D
    :param dv: relative velocities (..., n) [m/s]
    :param alpha: α_i + α_j [m/s²]; ``D`` the barrier's distance [m]; ``delta`` Δ_i [m];
        ``velocity_margin`` [m/s] (robust only); all broadcast against ``...``
    :return: h (...) [m/s], drift (...) [m/s²], the direction ∂h/∂Δv (..., n) (unit)
    """
    dp = np.asarray(dp, dtype=float)
    dv = np.asarray(dv, dtype=float)
    n = dp.shape[-1]
    s = np.linalg.norm(dp, axis=-1)
    e = dp / s[..., None]
    a = np.sum(e * dv, axis=-1)
    perp = dv - a[..., None] * e
    b = np.linalg.norm(perp, axis=-1)
    alpha = np.asarray(alpha, dtype=float)
    gs = np.sqrt(2.0 * alpha * (s - np.asarray(D, dtype=float)))
    if not robust:
        return gs + a, alpha * a / gs + b * b / s, e
    phi = np.arcsin(np.minimum(np.asarray(delta, dtype=float) / s, 1.0)) if n > 1 else 0 * s
    psi = np.arctan2(b, a)
    cph, sph = np.cos(phi), np.sin(phi)
    inside = psi + phi <= np.pi
    # the perpendicular unit: Δv's, or (Δv ∥ ŝ) the axis least along ŝ made perpendicular
    kk = np.argmin(np.abs(e), axis=-1)
    axis = np.zeros_like(e)
    np.put_along_axis(axis, kk[..., None], 1.0, axis=-1)
    axis = axis - np.take_along_axis(e, kk[..., None], axis=-1) * e
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    u_perp = np.where((b > 0)[..., None], perp / np.where(b > 0, b, 1.0)[..., None], axis)
    vv = np.sqrt(a * a + b * b)
    margin = np.asarray(velocity_margin, dtype=float)
    h = np.where(inside, gs + a * cph - b * sph, gs - vv) - margin
    drift = alpha * a / gs + np.where(inside, (a * sph + b * cph) * (b + a * sph / cph) / s, 0.0)
    worst = np.where((vv > 0)[..., None], -dv / np.where(vv > 0, vv, 1.0)[..., None], e)
    direction = np.where(inside[..., None], cph[..., None] * e - sph[..., None] * u_perp, worst)
    return h, drift, direction


# ------------------------------------------------------------------ the Python front
@dataclasses.dataclass(frozen=True)
class CBFParams:
    """What a CBF controller runs (its :attr:`Controller.owner`).

    :param variant: one of :data:`VARIANTS`
    :param gamma: γ of ḣ ≥ −γh³ [s/m²]
    :param alpha: α_i per agent, the braking authority of the barrier [m/s²]
    :param D_s: the barrier's safety distance [m]
    :param D_eff: per agent, the distance its barrier keeps on the measurement: D_s, plus
        Δ_i for ``cbf_robust`` [m]
    :param velocity_tau: the velocity filter's time constant [s] (0 for cbf_privileged)
    :param velocity_margin: ``cbf_robust``'s velocity-error margin [m/s]
    :param shielded: per agent, whether it filters (else it runs the damped objective)
    """

    variant: str
    gamma: float
    alpha: tuple[float, ...]
    D_s: float
    D_eff: tuple[float, ...]
    velocity_tau: float
    velocity_margin: float
    shielded: tuple[bool, ...]


def _finite(name: str, value: Any, *, positive: bool) -> float:
    """``value`` as a finite float (> 0 if ``positive``, else >= 0), or ValueError naming
    ``name``: a real number only (an int, a float, a numpy number), not a bool or a string
    that ``float()`` would turn into one."""
    if isinstance(value, bool | np.bool_) or not isinstance(value, numbers.Real):
        raise ValueError(f"{name} must be a number, got {value!r} (a {type(value).__name__})")
    x = float(value)
    if not math.isfinite(x) or (x <= 0 if positive else x < 0):
        raise ValueError(f"{name} must be finite and {'> 0' if positive else '>= 0'}, got {x!r}")
    return x


def cbf_controller(
    config: EnvConfig,
    *,
    variant: str = "cbf",
    gamma: float | None = None,
    alpha: float | Sequence[float] | None = None,
    D_s: float | None = None,
    shielded: Sequence[str] | None = None,
    velocity_tau: float | None = None,
    velocity_margin: float = 0.0,
) -> Controller:
    """The CBF-QP filter (module docstring) as an env controller for ``config``.

    :param config: the env's :class:`colav_env.EnvConfig`
    :param variant: ``"cbf"``, ``"cbf_privileged"`` or ``"cbf_robust"``
    :param gamma: γ > 0 of ḣ ≥ −γh³ [s/m²] (``None``: :data:`DEFAULT_GAMMA`)
    :param alpha: α_i > 0, one number or one per agent [m/s²] (``None``: μ̄_i, each agent's
        authority on w; larger makes the braking model optimistic)
    :param D_s: the safety distance ≥ r* [m] (``None``: r* + :data:`DEFAULT_D_MARGIN`);
        ``cbf_robust`` keeps D_s + Δ_i on the measurement
    :param shielded: the names of the agents that filter (default: all); the others run the
        env's damped objective
    :param velocity_tau: time constant ≥ 0 [s] of the velocity filter of ``cbf`` and
        ``cbf_robust`` (``None``: :data:`DEFAULT_VELOCITY_TAU`; 0: one-substep finite
        differences)
    :param velocity_margin: ``cbf_robust``'s margin ≥ 0 [m/s] for the velocity estimate's
        error
    :raises ValueError: naming the bad argument and its value
    """
    if not isinstance(config, EnvConfig):
        raise TypeError(f"cbf_controller takes an EnvConfig, got {type(config).__name__}")
    if not isinstance(variant, str) or variant not in VARIANTS:
        raise ValueError(f"unknown CBF variant {variant!r}; choose one of {VARIANTS}")
    agents = config.agents
    N, n = config.n_agents, config.n_dof
    mu_bar = np.array([a.mu_bar for a in agents])
    gamma = _finite("gamma", DEFAULT_GAMMA[variant] if gamma is None else gamma, positive=True)
    if alpha is None:
        alpha_v = mu_bar.copy()
    else:
        values = np.atleast_1d(np.asarray(alpha, dtype=object))
        if values.ndim != 1 or len(values) not in (1, N):
            raise ValueError(f"alpha must be one number or {N} (one per agent), got {alpha!r}")
        alpha_v = np.array([_finite("alpha", x, positive=True) for x in values])
        alpha_v = np.broadcast_to(alpha_v, (N,)).copy()
    if D_s is None:
        D_s = config.r_star + DEFAULT_D_MARGIN[variant]
    D_s = _finite("D_s", D_s, positive=True)
    if D_s < config.r_star:
        raise ValueError(
            f"D_s = {D_s} m is below the collision radius r* = {config.r_star} m: the barrier "
            "would allow collisions"
        )
    delta = np.array(config.delta, dtype=float) if variant == "cbf_robust" else np.zeros(N)
    D_eff = D_s + delta
    for i, a in enumerate(agents):
        if not D_eff[i] < a.R:
            raise ValueError(
                f"agent_{i}: the barrier's distance D_s{' + Delta' if delta[i] else ''} = "
                f"{D_eff[i]:.4g} m must be below its detection radius R = {a.R:.4g} m"
            )
    if variant == "cbf_privileged":
        if velocity_tau is not None:
            raise ValueError(
                f"velocity_tau = {velocity_tau!r} is for the estimating variants cbf and "
                "cbf_robust; cbf_privileged reads the true velocities"
            )
        tau = 0.0
    else:
        tau = _finite(
            "velocity_tau",
            DEFAULT_VELOCITY_TAU[variant] if velocity_tau is None else velocity_tau,
            positive=False,
        )
    vmargin = _finite("velocity_margin", velocity_margin, positive=False)
    if vmargin and variant != "cbf_robust":
        raise ValueError(f"velocity_margin = {vmargin} applies to cbf_robust only, not {variant!r}")
    flags = shielded_flags(config, shielded)
    hold = config.hold
    named = {
        "shielded": np.asarray(flags, dtype=float),
        "mu_bar": mu_bar,
        "alpha": alpha_v,
        "k": [a.k for a in agents],
        "eta": [a.eta for a in agents],
        "D_s": D_s,
        "gamma": gamma,
        "delta": delta,
        "velocity_margin": vmargin,
        "hold": hold,
        "theta": math.exp(-hold / tau) if tau > 0 else 0.0,
    }
    params = CBFParams(
        variant=variant,
        gamma=gamma,
        alpha=tuple(float(x) for x in alpha_v),
        D_s=D_s,
        D_eff=tuple(float(x) for x in D_eff),
        velocity_tau=tau,
        velocity_margin=vmargin,
        shielded=tuple(flags),
    )
    return Controller(
        _CONTROLS[variant],
        named,
        param_names=PARAM_NAMES,
        info_keys=CBF_INFO,
        reduce=CBF_REDUCE,
        start_clearance=float(max(D_eff)),
        regions=(D_s, tuple(float(x) for x in D_eff)),
        memory=memory_blocks(N, n, len(config.all_obstacles)),
        name=f"CBF-QP ({variant})",
        owner=params,
    )


class CBFShield(BaseParallelWrapper):
    """Shield a colav env with the CBF-QP filter (module docstring, ``docs/baselines.md``).

    The contract of :class:`shields.AvoidanceShield`: the policy's action keeps its meaning
    (it becomes the objective u_i^o, the filter's nominal together with the damping), and the
    filter, installed as the core's per-substep controller, runs on every fresh
    measurement. No theorem comes with it: ``cbf`` and ``cbf_robust`` estimate the
    neighbour's velocity from measurements, and a violation is measured, not excluded.

    Infos gain :data:`CBF_INFO`: ``shield_active`` (fraction of the step's substeps the
    filter changed the control), ``intervention`` (mean ‖u − u_nominal‖/μ̄_i), ``infeasible``
    (fraction of substeps on the least-violating fallback), ``outside_barrier`` (fraction of
    substeps a neighbour was measured inside D_s (+ Δ_i), where the filter brakes fully) and
    ``velocity_error`` (largest error of the relative-velocity estimate, m/s). Rendering
    draws D_s and each agent's D_s (+ Δ_i).

    :param env: a colav parallel env (possibly wrapped)
    :param variant: ``"cbf"``, ``"cbf_privileged"`` or ``"cbf_robust"``
    :param gamma, alpha, D_s, shielded, velocity_tau, velocity_margin: as in
        :func:`cbf_controller`
    """

    def __init__(
        self,
        env,
        *,
        variant: str = "cbf",
        gamma: float | None = None,
        alpha: float | Sequence[float] | None = None,
        D_s: float | None = None,
        shielded: Sequence[str] | None = None,
        velocity_tau: float | None = None,
        velocity_margin: float = 0.0,
    ) -> None:
        base = unshielded_base(env, "CBFShield")
        controller = cbf_controller(
            base.config,
            variant=variant,
            gamma=gamma,
            alpha=alpha,
            D_s=D_s,
            shielded=shielded,
            velocity_tau=velocity_tau,
            velocity_margin=velocity_margin,
        )
        super().__init__(env)
        self.controller = controller
        self.params: CBFParams = controller.owner
        self.variant = variant
        named = zip(base.possible_agents, self.params.shielded, strict=True)
        self.shielded_agents = tuple(a for a, f in named if f)
        base.core.use_controller(controller)

    def render(self, mode: str | None = None):
        """The wrapped env's frame (``mode`` as in :meth:`ColavParallelEnv.render`)."""
        return self.env.render() if mode is None else self.env.render(mode)
