"""The crowd rule: a braking-tube gatekeeper that keeps any number of agents apart, provably,
under the zero-order hold and bounded sensing error (``docs/crowds.md`` is the proof).

The paper's law is proven for two agents; summed over a crowd it is not (``docs/n_agents.md``).
This rule commits each agent only to what a backup manoeuvre keeps safe. Its objects, for
agent i with speed bound η_i, damping k_i, μ̄_i = μ_i/2 and the env's hold h:

- **braking** (:func:`brake_input`): w = −μ̄_i v̂ while the speed s satisfies
  (1 − k_i h) s > h μ̄_i, then the w that stops the agent exactly at the end of the hold;
  the applied control is u = w − k_i q̇ (as in eq. 2), so ‖u‖ ≤ μ_i. The path is a straight
  segment along v̂ of length at most :func:`braking_length`
  ``L_i(s) = s/k − (μ̄/k²) ln(1 + k s/μ̄) + s h/2``.
- **the tube** T_i(t): the segment [q_i, q_i + L_i(‖q̇_i‖) v̂_i] the agent covers if it
  brakes from now on; **the sweep** d_i = η_i h + L_i(η_i) bounds how far from q_i(t_k) the
  agent can be during one hold and the tube after it, whatever it does.
- **the invariant**: every two agents' tubes are more than r_g apart at every sample. At
  each sample agent i takes the first candidate input w (the objective u^o, u^o rotated to
  the right, then to the left, in steps; a receding move; coasting) that, against every
  detected neighbour j at its measured position q̂_j, either

  * **clears** it: the hold's path and the tube after it stay outside the ball
    B(q̂_j, Δ_i + d_j + r_g), which holds every place j can be in meanwhile, inflated by
    r_g; or
  * **recedes** from it: the motion over the hold and the tube is a straight ray whose
    direction ê has (q_i − q̂_j)·ê > Δ_i + d_j, so every point of the ray is at least as far
    from every point of B(q̂_j, Δ_i + d_j) as q_i is;

  and brakes when no candidate passes. Braking keeps the tube inside the old one, so it
  needs no check. ``docs/crowds.md`` shows the invariant holds by induction for any N, any
  objective and any sensing within Δ_i, and that it implies ‖q_i(t) − q_j(t)‖ > r_g at every
  instant, between samples too. No neighbour velocity is read, and nothing can be
  infeasible.
- **static obstacles** B(c, ρ) (:mod:`colav_env.topology`; the rule reads which slot holds
  one from the neighbour table): a neighbour that never moves, d_j = 0, with its radius in
  the sweep's place — clear B(ĉ, Δ_i + ρ + r_g), recede from B(ĉ, Δ_i + ρ). The same
  induction keeps every agent's tube, hence the agent, more than r_g from every obstacle's
  surface (``docs/crowds.md``, static obstacles).

Design conditions (:func:`crowd_design`, refused with the values): k_i h ≤ 1 (the discrete
Lemma 3.1 and a braking direction that does not flip), r_g ≥ r*, and
R_i > d_i + max_j d_j + r_g (an undetected neighbour is cleared whatever either agent does);
with obstacles also R_i > d_i + r_g (:meth:`CrowdDesign.obstacle_problems`; implied by the
previous one for N ≥ 2).

The rule runs on the controller interface (:mod:`colav_env.controller`), so the PettingZoo
env (:class:`CrowdShield`), the SB3 VecEnv (``shields.make_vec_env(rule="crowd")``) and every
front built on them get it unchanged. At N = 2 the paper's law stays the default shield; the
two rules are separate and no combined guarantee is claimed.
"""

from __future__ import annotations

import hashlib
import inspect
import math
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numba import types
from numba.extending import overload
from pettingzoo.utils.wrappers import BaseParallelWrapper

from colav_env._jit import renamed
from colav_env.config import EnvConfig
from colav_env.controller import (
    REDUCE_MAX,
    REDUCE_MEAN,
    REDUCE_MIN,
    Controller,
    control_function,
    param_columns,
)
from colav_env.topology import AGENT, topology
from shields.conditions import InfeasibleDesignError
from shields.shield import _config_of, shielded_flags, unshielded_base

__all__ = [
    "CrowdDesign",
    "CrowdShield",
    "crowd_design",
    "crowd_controller",
    "crowd_control",
    "crowd_problems",
    "braking_length",
    "brake_input",
    "CROWD_INFO",
    "CROWD_SLACK",
    "PARAM_NAMES",
    "memory_blocks",
]

#: numerical slack [m] added to every radius the rule checks: it covers the rounding of the
#: predicted hold (the same formulas as the integrator, evaluated in another order) and of
#: the velocity flush at 1e-150 m/s (``colav_env.step.V_TINY``)
CROWD_SLACK = 1e-9
#: the infos the rule reports, per agent: the fraction of substeps on which the objective
#: was not taken as it was, the fraction on which the agent braked, the largest
#: ‖w − u^o‖/μ̄_i, whether a neighbour was near (its check could fail) at any substep, and
#: whether the certificate held at every substep (every detected neighbour measured farther
#: than r_g − Δ_i, an obstacle's surface too: the invariant's consequence, false only if a
#: hypothesis failed; never for an unshielded agent)
CROWD_INFO = ("shield_active", "braking", "intervention", "in_conflict", "certified")
CROWD_REDUCE = (REDUCE_MEAN, REDUCE_MEAN, REDUCE_MAX, REDUCE_MAX, REDUCE_MIN)

#: the names of an agent's parameters, in the column order of the rule's ``par``: shielded
#: (1.0 or 0.0), μ̄_i, k_i, the hold h, r_g, Δ_i, the sweep, the rotation step, the number of
#: rotations, the bias and its range (:class:`CrowdDesign`)
PARAM_NAMES = ("shielded", "mu_bar", "k", "hold", "r_g", "delta", "sweep", "rotation_step",
               "rotations", "bias", "bias_range")  # fmt: skip
_COLUMN = param_columns(PARAM_NAMES)
#: the columns the compiled rule reads (numba compiles them in as constants)
P_SHIELDED = _COLUMN["shielded"]
P_MU_BAR = _COLUMN["mu_bar"]
P_K = _COLUMN["k"]
P_HOLD = _COLUMN["hold"]
P_RG = _COLUMN["r_g"]
P_DELTA = _COLUMN["delta"]
P_SWEEP = _COLUMN["sweep"]
P_STEP = _COLUMN["rotation_step"]
P_NROT = _COLUMN["rotations"]
P_BIAS = _COLUMN["bias"]
P_BIAS_RANGE = _COLUMN["bias_range"]
N_PAR = len(PARAM_NAMES)
#: where the memory starts in an agent's ``sv`` row (after the infos): the rule reads the
#: blocks of :func:`memory_blocks` at _BASE (``away``) and _BASE + n (``objective``)
_BASE = len(CROWD_INFO)


def memory_blocks(n: int) -> tuple[tuple[str, int], ...]:
    """The rule's memory in n dimensions, as named blocks
    (:func:`colav_env.controller.memory_layout`): ``away`` (n: the receding direction, away
    from the near neighbours) and ``objective`` (n: the biased objective the candidates start
    from)."""
    return (("away", n), ("objective", n))


#: the neighbour table a control function reads when it is called without one (the first
#: interface, ``control(b, i, x, det, uo, v, par, u, sv)``: no obstacles) is
#: :func:`colav_env.topology.topology` of this many agents, whose first N rows and N − 1
#: columns are the table of N agents
FIRST_INTERFACE_AGENTS = 64
_FIRST_TABLE = topology(FIRST_INTERFACE_AGENTS)
_FIRST_OTHERS, _FIRST_KIND, _FIRST_RADIUS = _FIRST_TABLE[:3]


def table_arrays(topo):
    """``(others, kind, radius)`` of the neighbour table ``topo``
    (:class:`colav_env.topology.Topology`), or, for ``None`` (a control function called with
    the first interface's nine arguments), of the obstacle-free table of
    :data:`FIRST_INTERFACE_AGENTS` agents (a direct call with more agents and no table would
    read past it). Compiled code only; chosen when it is typed, so a step kernel, which
    always passes the table, carries no branch for the other case."""
    raise TypeError("table_arrays runs in compiled code only")


@overload(table_arrays, inline="always")
def _table_arrays(topo):
    if isinstance(topo, (types.NoneType, types.Omitted)):
        return lambda topo: (_FIRST_OTHERS, _FIRST_KIND, _FIRST_RADIUS)
    return lambda topo: (topo.others, topo.kind, topo.radius)


def _table_digest() -> str:
    h = hashlib.sha1()
    try:
        h.update(inspect.getsource(_table_arrays).encode())
    except (OSError, TypeError):  # no source file: the whole module's bytes
        h.update(Path(__file__).read_bytes())
    for a in (_FIRST_OTHERS, _FIRST_KIND, _FIRST_RADIUS):
        h.update(a.tobytes())
    return h.hexdigest()[:12]


#: 12 hex digits naming what :func:`table_arrays` compiles to (its overload and the frozen
#: first-interface table, built by :mod:`colav_env.topology`): numba checks only the time
#: stamp of a cached function's own file, so every control function that calls it carries
#: this in its name, and a change to either recompiles it
TABLE_DIGEST = _table_digest()


# ---------------------------------------------------------------------- the backup manoeuvre
def braking_length(s, mu_bar, k, hold):
    """L(s) = s/k − (μ̄/k²) ln(1 + k s/μ̄) + s h/2 [m]: an upper bound on the distance the
    braking manoeuvre (:func:`brake_input`) covers from speed s [m/s] under a hold h [s]
    (``docs/crowds.md``, Lemma 2). Array-friendly; ``mu_bar`` [m/s²], ``k`` [1/s]."""
    s = np.asarray(s, dtype=float)
    y = k * s / mu_bar
    return (mu_bar / (k * k)) * (y - np.log1p(y)) + 0.5 * s * hold


@control_function
def _braking_length(s, mu, k, h):
    """:func:`braking_length` compiled (scalars). y − ln(1 + y) by its series for small y,
    where the difference would cancel."""
    y = k * s / mu
    if y < 1e-4:
        g = y * y * (0.5 - y * (1.0 / 3.0 - 0.25 * y))
    else:
        g = y - math.log1p(y)
    return (mu / (k * k)) * g + 0.5 * s * h


def brake_input(v, mu_bar, k, hold):
    """The braking input w (..., n) for velocities v (..., n): −μ̄ v̂ while
    (1 − k h)‖v‖ > h μ̄, else −(1 − k h) v / h (the agent stops at the hold's end); the applied
    control is w − k v. ``docs/crowds.md``, Lemma 2."""
    v = np.asarray(v, dtype=float)
    s = np.linalg.norm(v, axis=-1, keepdims=True)
    a = 1.0 - k * hold
    last = a * s <= hold * mu_bar
    safe = np.where(s > 0, s, 1.0)
    return np.where(last, -(a / hold) * v, -mu_bar * v / safe)


# ---------------------------------------------------------------------- the compiled rule
@control_function
def _seg_dist2(px, pd, dd, t_hi):
    """Squared distance from the origin to the segment p + t d, t ∈ [0, t_hi], from the dot
    products px = p·p, pd = p·d, dd = d·d."""
    t = 0.0
    if dd > 0.0:
        t = min(max(-pd / dd, 0.0), t_hi)
    return max(px + 2.0 * t * pd + t * t * dd, 0.0)


@control_function
def _candidate(c, k, b, i, v, sv, n, mu, K, cs, sn, vs):
    """Component k of candidate c of agent i: 0 the (biased) objective kept in
    sv[b, i, _BASE + n:]; 1..2K that objective rotated in the plane of the first two axes
    (odd: to the right, even: to the left) by the angle whose cosine and sine are cs, sn;
    2K + 1 the receding move (μ̄ along the velocity, or at rest along the direction kept in
    sv[b, i, _BASE:]); 2K + 2 coasting (w = 0)."""
    o = _BASE + n
    if c == 0:
        return sv[b, i, o + k]
    if c <= 2 * K:
        if k == 0:
            return cs * sv[b, i, o] - sn * sv[b, i, o + 1]
        if k == 1:
            return sn * sv[b, i, o] + cs * sv[b, i, o + 1]
        return sv[b, i, o + k]
    if c == 2 * K + 1:
        return mu * (v[b, i, k] / vs) if vs > 0.0 else mu * sv[b, i, _BASE + k]
    return 0.0


@control_function
def _rotation(c, K, step):
    """(cos, sin) of candidate c's rotation of u^o: odd c to the right (clockwise) by
    step·(c + 1)/2, even c to the left by step·c/2; none for the others."""
    if not 1 <= c <= 2 * K:
        return 1.0, 0.0
    ang = step * ((c + 1) // 2)
    return math.cos(ang), (-math.sin(ang) if c % 2 == 1 else math.sin(ang))


@control_function
def _extent(i, m, par, others, kind, radius):
    """How far beyond its measured position the entity in agent i's slot m reaches [m]: an
    agent's sweep d_j (its parameter row), a static obstacle's radius ρ (its sweep is 0)."""
    if kind[i, m] != AGENT:
        return radius[i, m]
    return par[others[i, m], P_SWEEP]


@control_function
def _admissible(c, b, i, x, det, v, par, sv, n, K, cs, sn, vs, vv, others, kind, radius):
    """Whether candidate c of agent i clears or recedes from every detected neighbour
    (``docs/crowds.md``, the two checks; ``vs``, ``vv`` are ‖q̇_i‖ and its square; ``others``,
    ``kind``, ``radius`` the neighbour table, :mod:`colav_env.topology`)."""
    mu = par[i, P_MU_BAR]
    kg = par[i, P_K]
    h = par[i, P_HOLD]
    rg = par[i, P_RG]
    dl = par[i, P_DELTA]
    di = par[i, P_SWEEP]
    # the candidate's own motion: a = w − k v, the speed at the hold's end, the tube after it
    va = 0.0
    aa = 0.0
    ww = 0.0
    for k in range(n):
        wk = _candidate(c, k, b, i, v, sv, n, mu, K, cs, sn, vs)
        ak = wk - kg * v[b, i, k]
        va += v[b, i, k] * ak
        aa += ak * ak
        ww += wk * wk
    vh = math.sqrt(max(vv + 2.0 * h * va + h * h * aa, 0.0))
    tube = _braking_length(vh, mu, kg, h)
    bow = 0.125 * h * h * math.sqrt(aa)  # the hold's arc is within this of its chord
    ee = h * h * vv + h * h * h * va + 0.25 * h**4 * aa  # chord e = h v + h²a/2
    # straight: the motion keeps one direction (at rest any w; moving, only along v)
    straight = vs == 0.0 or c >= 2 * K + 1
    for m in range(x.shape[1]):
        if det[b, m] == 0.0:
            continue
        xx = 0.0
        xv = 0.0
        xa = 0.0
        xw = 0.0
        for k in range(n):
            wk = _candidate(c, k, b, i, v, sv, n, mu, K, cs, sn, vs)
            xm = x[b, m, k]
            xx += xm * xm
            xv += xm * v[b, i, k]
            xa += xm * (wk - kg * v[b, i, k])
            xw += xm * wk
        rho_r = dl + _extent(i, m, par, others, kind, radius) + CROWD_SLACK
        rho_a = rho_r + rg
        if math.sqrt(xx) > rho_a + di:
            continue  # farther than the agent's own sweep: cleared whatever it does
        # clear: the chord x -> x_h less the bow, then the tube from x_h along v_h
        xe = h * xv + 0.5 * h * h * xa
        if math.sqrt(_seg_dist2(xx, xe, ee, 1.0)) - bow > rho_a:
            if vh == 0.0:
                continue
            xhxh = xx + 2.0 * xe + ee
            xhvh = xv + h * xa + h * vv + 1.5 * h * h * va + 0.5 * h * h * h * aa
            if math.sqrt(_seg_dist2(xhxh, xhvh / vh, 1.0, tube)) > rho_a:
                continue
        # recede: a straight ray along ê that stays more than r_g from every point of
        # B(q̂_j, Δ_i + d_j) (an obstacle's B(ĉ, Δ_i + ρ)) farther than r_g from q_i
        # (docs/crowds.md, Lemma 5)
        if not straight:
            return False
        if vs > 0.0:
            along = -xv / vs  # (q̂_j − q_i)·ê
        elif ww > 0.0:
            along = -xw / math.sqrt(ww)
        else:
            return False
        side = math.sqrt(max(xx - along * along, 0.0))
        if along >= 0.0:
            if not side - rg > rho_r:
                return False
        elif not along * along + (side - rg) * (side - rg) > rho_r * rho_r:
            return False
    return True


@control_function
def _bias(b, i, x, det, uo, par, n, rho_i, others, kind, radius):
    """The roundabout bias [rad], to the right, of agent i's objective: for each detected
    neighbour ahead of it (measured within 90° of u^o), P_BIAS × cos(its bearing) × how far
    it has come into the band of width P_BIAS_RANGE outside its clear radius
    Δ_i + d_j + r_g (an obstacle's Δ_i + ρ + r_g; ``rho_i`` is Δ_i + r_g + slack); the
    largest. 0 in one dimension, with no objective, or with P_BIAS = 0. A liveness device
    only: the checks do not rely on it."""
    top = par[i, P_BIAS]
    band = par[i, P_BIAS_RANGE]
    if n < 2 or top == 0.0 or band <= 0.0:
        return 0.0
    un = 0.0
    for k in range(n):
        un += uo[b, i, k] * uo[b, i, k]
    un = math.sqrt(un)
    if un == 0.0:
        return 0.0
    best = 0.0
    for m in range(x.shape[1]):
        if det[b, m] == 0.0:
            continue
        xx = 0.0
        ahead = 0.0
        for k in range(n):
            xx += x[b, m, k] * x[b, m, k]
            ahead -= x[b, m, k] * uo[b, i, k]
        dist = math.sqrt(xx)
        if ahead <= 0.0 or dist == 0.0:
            continue
        inner = rho_i + _extent(i, m, par, others, kind, radius)
        depth = min(max((inner + band - dist) / band, 0.0), 1.0)
        best = max(best, top * depth * (ahead / (dist * un)))
    return best


def _crowd_control(b, i, x, det, uo, v, par, u, sv, topo=None):
    """The crowd rule for the env's controller interface (:mod:`colav_env.controller`):
    agent i's first admissible candidate w (module docstring), or braking, applied as
    u = w − k_i q̇_i. ``sv[b, i]`` gets :data:`CROWD_INFO`, then keeps the receding
    direction (n numbers). Reads the neighbour table ``topo``: an agent's sweep d_j from its
    parameter row, an obstacle's radius ρ (sweep 0). Called without ``topo`` (the first
    interface, obstacle-free), it reads the table of :func:`colav_env.topology.topology`
    for up to :data:`FIRST_INTERFACE_AGENTS` agents (:func:`table_arrays`)."""
    others, kind, radius = table_arrays(topo)
    _crowd(b, i, x, det, uo, v, par, u, sv, others, kind, radius)


crowd_control = control_function(renamed(_crowd_control, f"crowd_control_{TABLE_DIGEST}"))


@control_function
def _crowd(b, i, x, det, uo, v, par, u, sv, others, kind, radius):
    """:func:`crowd_control` on the neighbour table's arrays (:mod:`colav_env.topology`)."""
    n = uo.shape[2]
    mu = par[i, P_MU_BAR]
    kg = par[i, P_K]
    h = par[i, P_HOLD]
    K = int(par[i, P_NROT]) if n >= 2 else 0
    vv = 0.0
    for k in range(n):
        vv += v[b, i, k] * v[b, i, k]
    vs = math.sqrt(vv)
    cert = 0.0
    near = False
    active = False
    chosen = 0
    for k in range(n):  # the objective the candidates start from (biased below)
        sv[b, i, _BASE + n + k] = uo[b, i, k]
    if par[i, P_SHIELDED] != 0.0:
        cert = 1.0
        rg = par[i, P_RG]
        dl = par[i, P_DELTA]
        reach_i = dl + rg + par[i, P_SWEEP] + CROWD_SLACK
        for k in range(n):
            sv[b, i, _BASE + k] = 0.0
        for m in range(x.shape[1]):  # near neighbours, and the direction away from them
            if det[b, m] > 0.0:
                xx = 0.0
                for k in range(n):
                    xx += x[b, m, k] * x[b, m, k]
                dist = math.sqrt(xx)
                rho = radius[i, m]  # 0 for an agent: the surface distance is dist
                if not dist - rho > rg - dl:
                    cert = 0.0  # the invariant excludes it: a hypothesis failed
                if dist <= reach_i + _extent(i, m, par, others, kind, radius) and dist > 0.0:
                    near = True
                    if kind[i, m] == AGENT:
                        for k in range(n):
                            sv[b, i, _BASE + k] += x[b, m, k] / xx
                    else:  # away from the centre, weighted by the measured surface distance
                        wo = 1.0 / (dist * max(dist - rho, CROWD_SLACK))
                        for k in range(n):
                            sv[b, i, _BASE + k] += x[b, m, k] * wo
                elif dist == 0.0:
                    near = True
        en = 0.0
        for k in range(n):
            en += sv[b, i, _BASE + k] * sv[b, i, _BASE + k]
        en = math.sqrt(en)
        for k in range(n):
            sv[b, i, _BASE + k] = sv[b, i, _BASE + k] / en if en > 0.0 else 0.0
        bias = _bias(b, i, x, det, uo, par, n, reach_i - par[i, P_SWEEP], others, kind, radius)
        if bias > 0.0:
            active = True
            cb, sb = math.cos(bias), -math.sin(bias)  # to the right (clockwise)
            o = _BASE + n
            sv[b, i, o] = cb * uo[b, i, 0] - sb * uo[b, i, 1]
            sv[b, i, o + 1] = sb * uo[b, i, 0] + cb * uo[b, i, 1]
            for k in range(2, n):
                sv[b, i, o + k] = uo[b, i, k]
        if near:
            chosen = -1
            slow = (1.0 - kg * h) * vs <= h * mu  # braking would stop it within this hold
            for c in range(2 * K + 3):
                if c == 2 * K + 1 and vs == 0.0 and en == 0.0:
                    continue  # at rest with nothing to recede from in one direction
                if c == 2 * K + 2 and vs > 0.0 and slow:
                    continue  # brake to rest instead: from rest every candidate is straight
                cs, sn = _rotation(c, K, par[i, P_STEP])
                if _admissible(c, b, i, x, det, v, par, sv, n, K, cs, sn, vs, vv, others, kind,
                               radius):  # fmt: skip
                    chosen = c
                    break
    moved = 0.0
    if chosen >= 0:
        cs, sn = _rotation(chosen, K, par[i, P_STEP])
        for k in range(n):
            wk = _candidate(chosen, k, b, i, v, sv, n, mu, K, cs, sn, vs)
            moved += (wk - uo[b, i, k]) ** 2
            u[b, i, k] = wk - kg * v[b, i, k]
    else:  # brake (Lemma 2): stop at a hold's end, at full μ̄ until then
        a_h = 1.0 - kg * h
        last = a_h * vs <= h * mu
        for k in range(n):
            if vs == 0.0:
                wk = 0.0
            elif last:
                wk = -(a_h / h) * v[b, i, k]
            else:
                wk = -mu * (v[b, i, k] / vs)
            moved += (wk - uo[b, i, k]) ** 2
            u[b, i, k] = wk - kg * v[b, i, k]
    sv[b, i, 0] = 1.0 if (chosen != 0 or active) else 0.0
    sv[b, i, 1] = 1.0 if chosen < 0 else 0.0
    sv[b, i, 2] = math.sqrt(moved) / mu
    sv[b, i, 3] = 1.0 if near else 0.0
    sv[b, i, 4] = cert


# ---------------------------------------------------------------------- design and fronts
#: defaults of the candidate set: u^o rotated right, then left, in steps of π/8 all round
DEFAULT_ROTATION_STEP = math.pi / 8
DEFAULT_ROTATIONS = 8
#: the roundabout bias: up to π/2 to the right, growing over 4 m outside the clear radius
#: (chosen on the circle at N = 16 under the paper's sensing from bias {0, π/4, 1, 1.2, π/2}
#: × band {2, 4} m — success 0, 9, 19, 20, 20 of 20 at 2 m, the band of 4 m fastest;
#: ``docs/crowds.md``, liveness)
DEFAULT_BIAS = math.pi / 2
DEFAULT_BIAS_RANGE = 4.0
#: the default r_g is this times the pair-live radius (:attr:`CrowdDesign.pair_live_radius`):
#: slack so that a measurement at the boundary does not hold a stopped pair
LIVE_MARGIN = 1.05
#: the sweep d_i is computed at η_i (1 + this): rounding may put a speed a few ulps above η_i
ETA_RTOL = 1e-9


@dataclass(frozen=True)
class CrowdDesign:
    """The crowd rule's design for one env: primitives, from which everything it checks
    is derived (properties), so a record cannot carry a derived value that disagrees.

    :param r_g: the guaranteed separation [m]: ‖q_i − q_j‖ > r_g at every instant
    :param mu: μ_i per agent [m/s²]
    :param k: k_i per agent [1/s]
    :param delta: Δ_i per agent [m], the sensing bound the rule inflates by
    :param R: R_i per agent [m]
    :param hold: the zero-order hold h [s] the rule predicts with (the env's, exactly)
    :param r_star: the env's collision radius r* [m]
    :param rotation_step: the candidates' rotation step [rad]
    :param rotations: rotations of u^o per side
    :param bias: the roundabout bias's largest angle [rad], to the right (0: none)
    :param bias_range: the width [m] of the band outside a neighbour's clear radius in which
        the bias grows from 0 to ``bias``
    """

    r_g: float
    mu: tuple[float, ...]
    k: tuple[float, ...]
    delta: tuple[float, ...]
    R: tuple[float, ...]
    hold: float
    r_star: float
    rotation_step: float = DEFAULT_ROTATION_STEP
    rotations: int = DEFAULT_ROTATIONS
    bias: float = DEFAULT_BIAS
    bias_range: float = DEFAULT_BIAS_RANGE

    def __post_init__(self) -> None:
        for name in ("mu", "k", "delta", "R"):
            vals = tuple(float(x) for x in np.atleast_1d(np.asarray(getattr(self, name), float)))
            object.__setattr__(self, name, vals)
        N = len(self.mu)
        bad = [nm for nm in ("k", "delta", "R") if len(getattr(self, nm)) != N]
        if bad:
            raise ValueError(f"CrowdDesign: {bad} need one value per agent ({N})")
        for name in ("r_g", "hold", "r_star", "rotation_step"):
            x = getattr(self, name)
            if isinstance(x, bool) or not isinstance(x, (int, float, np.floating, np.integer)):
                raise ValueError(f"CrowdDesign.{name} must be a number, got {x!r}")
            if not (math.isfinite(x) and x > 0):
                raise ValueError(f"CrowdDesign.{name} must be finite and > 0, got {x!r}")
            object.__setattr__(self, name, float(x))
        for name in ("mu", "k", "R"):
            vals = getattr(self, name)
            if not all(math.isfinite(x) and x > 0 for x in vals):
                raise ValueError(f"CrowdDesign.{name} must be finite and > 0, got {vals}")
        if not all(math.isfinite(x) and x >= 0 for x in self.delta):
            raise ValueError(f"CrowdDesign.delta must be finite and >= 0, got {self.delta}")
        for name, top in (("bias", math.pi / 2), ("bias_range", 1e6)):
            x = getattr(self, name)
            if isinstance(x, bool) or not isinstance(x, (int, float, np.floating, np.integer)):
                raise ValueError(f"CrowdDesign.{name} must be a number, got {x!r}")
            if not (math.isfinite(x) and 0 <= x <= top):
                raise ValueError(f"CrowdDesign.{name} must be in [0, {top:.6g}], got {x!r}")
            object.__setattr__(self, name, float(x))
        r = self.rotations
        if isinstance(r, bool) or not isinstance(r, (int, np.integer)) or not 0 <= r <= 64:
            raise ValueError(f"CrowdDesign.rotations must be an int in [0, 64], got {r!r}")
        object.__setattr__(self, "rotations", int(r))
        if not self.rotation_step * self.rotations <= math.pi:
            raise ValueError(
                f"CrowdDesign: rotations x rotation_step = {self.rotations} x "
                f"{self.rotation_step:.4g} rad exceeds pi (a rotation would repeat the other side)"
            )

    @property
    def mu_bar(self) -> np.ndarray:
        """μ̄_i = μ_i / 2 [m/s²]."""
        return np.asarray(self.mu) / 2.0

    @property
    def eta(self) -> np.ndarray:
        """η_i = μ̄_i / k_i [m/s] (Lemma 3.1)."""
        return self.mu_bar / np.asarray(self.k)

    @property
    def braking(self) -> np.ndarray:
        """L_i(η_i) [m]: the longest tube (Lemma 2)."""
        eta = self.eta * (1.0 + ETA_RTOL)
        return braking_length(eta, self.mu_bar, np.asarray(self.k), self.hold)

    @property
    def sweep(self) -> np.ndarray:
        """d_i = η_i h + L_i(η_i) [m]: how far from q_i(t_k) agent i can be during one hold
        and the tube after it (Lemma 3)."""
        return self.eta * (1.0 + ETA_RTOL) * self.hold + self.braking

    @property
    def clear_radius(self) -> np.ndarray:
        """(N, N) Δ_i + d_j + r_g [m]: the ball around q̂_j that agent i's committed path must
        stay out of (the clear check)."""
        return np.asarray(self.delta)[:, None] + self.sweep[None, :] + self.r_g

    @property
    def pair_live_radius(self) -> np.ndarray:
        """(N,) the smallest r_g at which agent i, at rest, can always recede straight away
        from any one neighbour: (r_g − Δ_i)² + r_g² ≥ (Δ_i + d_j)² for its largest d_j
        (the recede check with the neighbour measured at r_g − Δ_i, the closest the
        invariant allows; ``docs/crowds.md``, liveness). Below it a stopped pair can wait
        for a favourable measurement."""
        delta = np.asarray(self.delta)
        rho = delta + self.sweep.max()
        return 0.5 * (delta + np.sqrt(2.0 * rho * rho - delta * delta))

    @property
    def start_clearance(self) -> float:
        """Starts must be farther apart than r_g + 2 max L_i(η_i) [m]: any two tubes are then
        more than r_g apart at t = 0 whatever the initial velocities (≤ η_i). The core asks
        it of a start's distance to an obstacle's surface too, more than that needs
        (:attr:`obstacle_start_clearance`)."""
        return float(self.r_g + 2.0 * self.braking.max())

    @property
    def obstacle_start_clearance(self) -> float:
        """A start's surface distance to a static obstacle must exceed r_g + max L_i(η_i) [m]
        for every tube to be more than r_g from the obstacle at t = 0 (``docs/crowds.md``,
        static obstacles). Below :attr:`start_clearance`, which the core asks of obstacles
        too (one clearance for both, the larger)."""
        return float(self.r_g + self.braking.max())

    def obstacle_live_radius(self, radius: float) -> np.ndarray:
        """(N,) the smallest r_g at which agent i, at rest, can always recede straight away
        from a static obstacle of this radius ρ [m]: (r_g − Δ_i + ρ)² + r_g² ≥ (Δ_i + ρ)²
        (the obstacle measured at surface distance r_g − Δ_i, the closest the invariant
        allows), i.e. (√((ρ − Δ_i)² + 8Δ_iρ) − (ρ − Δ_i))/2: Δ_i for ρ → 0, 2Δ_i for
        ρ → ∞. A liveness measure only (``docs/crowds.md``)."""
        delta = np.asarray(self.delta)
        rho = float(radius)
        return 0.5 * (np.sqrt((rho - delta) ** 2 + 8.0 * delta * rho) - (rho - delta))

    def problems(self) -> list[str]:
        """The design conditions it violates (``docs/crowds.md``), each with its values."""
        out = []
        k, h = np.asarray(self.k), self.hold
        for i in range(len(self.mu)):
            if not k[i] * h <= 1.0:
                out.append(
                    f"agent_{i}: k_{i} h = {k[i]:.4g} x {h:.4g} = {k[i] * h:.4g} > 1: the held "
                    "damping would reverse the velocity (Lemma 1); use more substeps"
                )
        if not self.r_g >= self.r_star:
            out.append(f"r_g = {self.r_g:.4g} m is below the collision radius r* = {self.r_star} m")
        d = self.sweep
        for i in range(len(self.mu)):
            others = np.delete(d, i)
            need = d[i] + (others.max() if len(others) else 0.0) + self.r_g
            if not self.R[i] > need:
                out.append(
                    f"agent_{i}: R_{i} = {self.R[i]:.4g} m must exceed d_{i} + max_j d_j + r_g = "
                    f"{d[i]:.4g} + {need - d[i] - self.r_g:.4g} + {self.r_g:.4g} = {need:.4g} m "
                    "(the sweeps and the separation), or an undetected neighbour could close in"
                )
        return out

    def obstacle_problems(self) -> list[str]:
        """The condition static obstacles add (``docs/crowds.md``, static obstacles), each
        violation with its values: R_i > d_i + r_g, so that an obstacle agent i does not
        detect (true surface distance > R_i) is more than r_g from everything i commits to
        (an obstacle never moves: its sweep is 0; detection reads the true distance, so Δ_i
        does not enter). Implied by the agents' R_i > d_i + max_j d_j + r_g when N ≥ 2."""
        out = []
        d = self.sweep
        for i in range(len(self.mu)):
            need = d[i] + self.r_g
            if not self.R[i] > need:
                out.append(
                    f"agent_{i}: R_{i} = {self.R[i]:.4g} m must exceed d_{i} + r_g = {d[i]:.4g} + "
                    f"{self.r_g:.4g} = {need:.4g} m, or an undetected static obstacle could be "
                    "within r_g of its committed path"
                )
        return out

    def to_dict(self) -> dict[str, Any]:
        """The primitives as JSON-ready values (:meth:`from_dict` reads them back)."""
        return {
            "r_g": self.r_g, "mu": list(self.mu), "k": list(self.k), "delta": list(self.delta),
            "R": list(self.R), "hold": self.hold, "r_star": self.r_star,
            "rotation_step": self.rotation_step, "rotations": self.rotations,
            "bias": self.bias, "bias_range": self.bias_range,
        }  # fmt: skip

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> CrowdDesign:
        """A design from :meth:`to_dict`'s record; unknown or missing keys are refused."""
        if not isinstance(d, dict):
            raise ValueError(f"a CrowdDesign record must be a dict, got {type(d).__name__}")
        need = set(cls.__dataclass_fields__)
        extra, missing = set(d) - need, {"r_g", "mu", "k", "delta", "R", "hold", "r_star"} - set(d)
        if extra or missing:
            raise ValueError(
                f"CrowdDesign record: unknown keys {sorted(extra)}, missing {sorted(missing)}"
            )
        return cls(**d)


def crowd_design(
    env_or_config,
    *,
    r_g: float | None = None,
    rotation_step: float = DEFAULT_ROTATION_STEP,
    rotations: int = DEFAULT_ROTATIONS,
    bias: float = DEFAULT_BIAS,
    bias_range: float = DEFAULT_BIAS_RANGE,
) -> CrowdDesign:
    """The crowd rule's design for an env's own μ_i, k_i, Δ_i, R_i, r* and hold.

    :param env_or_config: a colav env (possibly wrapped) or its :class:`colav_env.EnvConfig`
    :param r_g: the guaranteed separation [m] (``None``: the larger of r* and
        :data:`LIVE_MARGIN` times :attr:`CrowdDesign.pair_live_radius`, so that two stopped
        agents can always recede from each other)
    :param rotation_step: the candidates' rotation step [rad]
    :param rotations: rotations of u^o per side
    :param bias: the roundabout bias's largest angle [rad] (0: none)
    :param bias_range: the band [m] in which the bias grows
    :raises InfeasibleDesignError: naming each violated condition and its values
    """
    cfg = _config_of(env_or_config)
    if r_g is None:
        probe = CrowdDesign(
            r_g=cfg.r_star, mu=tuple(a.mu for a in cfg.agents), k=tuple(a.k for a in cfg.agents),
            delta=tuple(cfg.delta), R=tuple(a.R for a in cfg.agents), hold=cfg.hold,
            r_star=cfg.r_star,
        )  # fmt: skip
        r_g = max(cfg.r_star, LIVE_MARGIN * float(probe.pair_live_radius.max()))
    d = CrowdDesign(
        r_g=r_g,
        mu=tuple(a.mu for a in cfg.agents),
        k=tuple(a.k for a in cfg.agents),
        delta=tuple(cfg.delta),
        R=tuple(a.R for a in cfg.agents),
        hold=cfg.hold,
        r_star=cfg.r_star,
        rotation_step=rotation_step,
        rotations=rotations,
        bias=bias,
        bias_range=bias_range,
    )
    problems = d.problems() + (d.obstacle_problems() if cfg.all_obstacles else [])
    if problems:
        raise InfeasibleDesignError("; ".join(problems))
    return d


def crowd_problems(config: EnvConfig, d: CrowdDesign) -> list[str]:
    """What makes design ``d`` not cover an env with ``config``: its own conditions (with
    the env's static obstacles, :meth:`CrowdDesign.obstacle_problems` too), and every
    primitive it predicts with compared with the env's (the hold and μ_i, k_i exactly, R_i
    not above the env's, Δ_i not below it, r* not below it)."""
    out = list(d.problems())
    if config.all_obstacles:
        out += d.obstacle_problems()
    N = config.n_agents
    if len(d.mu) != N:
        return out + [f"the design is for {len(d.mu)} agents, the env has {N}"]
    if not d.hold == config.hold:
        out.append(
            f"the design predicts with hold {d.hold:.9g} s, the env holds for "
            f"h = dt/substeps = {config.hold:.9g} s"
        )
    for i, a in enumerate(config.agents):
        if not (d.mu[i] == a.mu and d.k[i] == a.k):
            out.append(
                f"agent_{i}: the design's mu = {d.mu[i]:.6g}, k = {d.k[i]:.6g} differ from the "
                f"env's mu = {a.mu:.6g}, k = {a.k:.6g}"
            )
        if not d.R[i] <= a.R:
            out.append(f"agent_{i}: the design's R = {d.R[i]:.6g} m exceeds the env's {a.R:.6g} m")
        if not d.delta[i] >= config.delta[i]:
            out.append(
                f"agent_{i}: the env's sensing bound Delta_{i} = {config.delta[i]:.6g} m exceeds "
                f"the design's {d.delta[i]:.6g} m"
            )
    if not d.r_star >= config.r_star:
        out.append(f"the design's r* = {d.r_star} m is below the env's {config.r_star} m")
    return out


def crowd_controller(
    config: EnvConfig,
    design: CrowdDesign | None = None,
    *,
    strict: bool = True,
    shielded: Any = None,
) -> Controller:
    """The crowd rule (:func:`crowd_control`) as an env controller for ``config``.

    :param config: the env's :class:`colav_env.EnvConfig`
    :param design: a :class:`CrowdDesign` (``None``: :func:`crowd_design`)
    :param strict: refuse (True) or warn when the design does not cover the env
    :param shielded: the names of the agents that run the rule (default: all); the others
        run the damped objective, and the guarantee needs them all
    :raises InfeasibleDesignError: naming each violated condition and its values
    """
    if not isinstance(config, EnvConfig):
        raise TypeError(f"crowd_controller takes an EnvConfig, got {type(config).__name__}")
    d = crowd_design(config) if design is None else design
    if not isinstance(d, CrowdDesign):
        raise TypeError(f"design must be a CrowdDesign, got {type(d).__name__}")
    if len(d.mu) != config.n_agents:  # no rule to run at all, strict or not
        raise InfeasibleDesignError(
            f"the design is for {len(d.mu)} agents, the env has {config.n_agents}: solve it for "
            "this env (crowd_design(env))"
        )
    flags = shielded_flags(config, shielded)
    problems = crowd_problems(config, d)
    if not all(flags):
        problems.append("not every agent runs the rule; the guarantee needs all of them")
    for p in problems:
        if strict:
            raise InfeasibleDesignError(p + " (strict=False to run anyway)")
        warnings.warn(f"the crowd rule's guarantee does not apply: {p}", stacklevel=3)
    values = {
        "shielded": np.asarray(flags, dtype=float),
        "mu_bar": d.mu_bar,
        "k": d.k,
        "hold": d.hold,
        "r_g": d.r_g,
        "delta": d.delta,
        "sweep": d.sweep,
        "rotation_step": d.rotation_step,
        "rotations": d.rotations,
        "bias": d.bias,
        "bias_range": d.bias_range,
    }
    return Controller(
        crowd_control,
        values,
        param_names=PARAM_NAMES,
        info_keys=CROWD_INFO,
        reduce=CROWD_REDUCE,
        cost_radius=d.r_g,
        start_clearance=d.start_clearance,
        regions=(d.r_g, tuple(float(x) for x in d.clear_radius.max(axis=1))),
        memory=memory_blocks(config.n_dof),
        name="crowd rule (braking-tube gatekeeper)",
        owner=d,
    )


class CrowdShield(BaseParallelWrapper):
    """Shield a colav env with the crowd rule (module docstring, ``docs/crowds.md``).

    The contract of :class:`shields.AvoidanceShield`: the policy's action keeps its meaning
    (it becomes the objective u_i^o), and the rule, installed as the core's per-substep
    controller, runs on every fresh measurement. Under its hypotheses (every agent runs it,
    ‖d_i‖ ≤ Δ_i, the design's conditions, starts more than :attr:`CrowdDesign.start_clearance`
    apart and from every obstacle's surface at speeds ≤ η_i) the true distance of every pair,
    and of every agent to every static obstacle's surface, stays > r_g at every instant, for
    any N. Infos gain :data:`CROWD_INFO`; ``cost`` counts a step within r_g. Rendering draws
    r_g and each agent's largest clear radius.

    :param env: a colav parallel env (possibly wrapped)
    :param design: the :class:`CrowdDesign`; ``None`` solves it with :func:`crowd_design`
    :param strict: raise (True) or warn (False) when the design does not cover the env
    :param shielded: the names of the agents that run the rule (default: all)
    """

    def __init__(
        self,
        env,
        design: CrowdDesign | None = None,
        *,
        strict: bool = True,
        shielded: Any = None,
    ) -> None:
        base = unshielded_base(env, "CrowdShield")
        controller = crowd_controller(base.config, design, strict=strict, shielded=shielded)
        super().__init__(env)
        self.controller = controller
        self.design: CrowdDesign = controller.owner
        self.strict = strict
        base.core.use_controller(controller)

    def render(self, mode: str | None = None):
        """The wrapped env's frame (``mode`` as in :meth:`ColavParallelEnv.render`)."""
        return self.env.render() if mode is None else self.env.render(mode)
