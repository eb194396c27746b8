"""The policy step in compiled code: every physics substep of every scene in one call.

Per scene, per substep of length ``hsub`` (the data path of ``docs/architecture.md``):

1. **control** — every agent's controller maps its objective u^o, its velocity and its
   *measured* relative positions q_i − q̂_j of its M = N − 1 neighbours to a control u_i
   (:func:`kernels_for` binds the
   controller in; the environment's own is the damped objective of
   :mod:`colav_env.controller`);
2. **ZOH** — the exact zero-order-hold step of eq. (1), positions into the delay history;
3. **measurement** — each agent's fresh q̂_j = q_j + d_i (:mod:`colav_env.sensing_terms`);
4. **monitor** — the errors against their declared bounds, the exact smallest distance of
   every pair over the hold (:mod:`colav_env.hold`), each agent's smallest over its
   neighbours, the controller's per-substep values reduced.

Then rewards, episode end, infos and observations. The kernels take and return named
records (:class:`State`, :class:`Sensing`, :class:`Params`, :class:`Control`, :class:`Out`,
:class:`Scratch`); infos are addressed by the names of :data:`BASE_INFO` and the
controller's :attr:`~colav_env.controller.Controller.info_keys`.

A user-defined (Python) sensing model runs the same pieces with its measurement taken
between them in Python (:meth:`colav_env.core.BatchedCore.step`, :func:`begin_rows`,
``control_rows``, :func:`monitor_rows`, :func:`finish_rows`): every piece exists once, but
its argument wiring is written twice, here in :func:`_step_impl` and in those row functions
(``tests/test_kernels.py`` and ``tests/test_obstacles.py`` compare the two paths).

Who is whose neighbour is data: the neighbour table :class:`colav_env.topology.Topology`
(``topo``), read by the measurement, the detection, the monitor, the observations and the
controller; agent i's M = N − 1 + K slots hold the other agents, then the static obstacles.
"""

from __future__ import annotations

import hashlib
import inspect
import math
import re
from collections import namedtuple

import numba as nb
import numpy as np

from colav_env._jit import KERNEL_FLAGS, SOURCE_DIGEST, file_digest, inline, jit, part, renamed
from colav_env.hold import cubic_coefficients, hold_min, monotone_over_hold
from colav_env.numerics import norm_plain, norm_scaled
from colav_env.sensing_terms import entity, err_norms, measure_scene

__all__ = [
    "BASE_INFO",
    "OBSTACLE_INFO",
    "DIAG_COLUMNS",
    "BOUND_RTOL",
    "V_TINY",
    "REDUCE_MEAN",
    "REDUCE_MAX",
    "REDUCE_MIN",
    "State",
    "Sensing",
    "Params",
    "Control",
    "Out",
    "Scratch",
    "Kernels",
    "kernels_for",
    "objective_rows",
    "observations_rows",
]

#: the infos every step reports, per agent, in this order (a controller's follow them)
BASE_INFO = (
    "distance",
    "min_distance",
    "measured_distance",
    "collision",
    "cost",
    "detected",
    "at_goal",
    "success",
    "sensing_bound_exceeded",
)
_COLUMN = {name: c for c, name in enumerate(BASE_INFO)}
I_DISTANCE = _COLUMN["distance"]
I_MIN_DISTANCE = _COLUMN["min_distance"]
I_MEASURED = _COLUMN["measured_distance"]
I_COLLISION = _COLUMN["collision"]
I_COST = _COLUMN["cost"]
I_DETECTED = _COLUMN["detected"]
I_AT_GOAL = _COLUMN["at_goal"]
I_SUCCESS = _COLUMN["success"]
I_EXCEEDED = _COLUMN["sensing_bound_exceeded"]
#: the infos a scene with static obstacles adds (after :data:`BASE_INFO`), per agent: the
#: distance to the nearest obstacle's surface at the step's end and its exact minimum over
#: every hold of the episode [m] (an obstacle-free env has the columns, shows no keys)
OBSTACLE_INFO = ("obstacle_distance", "obstacle_min_distance")
I_OBS_DISTANCE = len(BASE_INFO)
I_OBS_MIN = len(BASE_INFO) + 1
#: the first column of a controller's infos
N_BASE = len(BASE_INFO) + len(OBSTACLE_INFO)

#: per-agent diagnostics of a step (:attr:`colav_env.core.BatchedCore.diagnostics`), each the
#: largest over its substeps (and neighbours): the measurement error ‖d_ij‖ [m], the speed
#: ‖q̇_i‖ at a hold's end [m/s] (it is affine within a hold, so largest at an end), the
#: applied control ‖u_i‖ [m/s²] and the measured distance ‖q_i − q̂_j‖ the controller was
#: given [m]
DIAG_COLUMNS = ("max_error", "max_speed", "max_control", "max_measured")
#: a measurement error counts as exceeding its declared bound Δ_i beyond Δ_i (1 + this)
BOUND_RTOL = 1e-9
#: Velocity components below this [m/s] are set to exactly 0 after each substep. The
#: damping of eq. (2) decays a resting agent's velocity geometrically; without this it
#: reaches subnormal floats, where every arithmetic operation becomes ~100x slower. 1e-150
#: keeps squares normal and is physically zero (a metre in 3e142 years).
V_TINY = 1e-150
#: how a controller's per-substep value becomes its info: the mean over the step's
#: substeps, the maximum or the minimum
REDUCE_MEAN, REDUCE_MAX, REDUCE_MIN = 0, 1, 2

#: the state of B scenes of N agents in n dimensions: q, v, goal (B, N, n) [m, m/s, m];
#: hist (B, H, N, n) past positions; q_meas (B, N, M, n) agent i's measurement of the
#: entity in its m-th neighbour slot (:mod:`colav_env.topology`, M = N − 1 + K); err_norm
#: (B, N, M) its error ‖d_ij‖; t (B,) steps since reset; min_dist (B, N) each agent's exact
#: minimum distance to any other agent this episode, min_obs (B, N) to any obstacle's
#: surface; rng (B, 4) uint64 streams
State = namedtuple("State", "q v goal hist q_meas err_norm t min_dist rng min_obs")
#: the compiled sensing terms (:func:`colav_env.sensing.pack_terms`) and the declared
#: bounds Δ_i (1 + :data:`BOUND_RTOL`) (N,)
Sensing = namedtuple("Sensing", "types coef kdel fpar bound")
#: per-agent μ̄_i and R_i (N,), reward weights w (progress, success, collision, effort,
#: time), substeps, hold [s], r* and the cost radius [m], goal and speed tolerances,
#: terminate_on_success, max_cycles, the K neighbour slots of an observation and whether it
#: ends with the agent one-hot, the K_o obstacle slots of an observation
Params = namedtuple(
    "Params",
    "mu_bar Rdet w substeps hsub r_star r_cost goal_tol speed_tol term_on_success max_cycles "
    "k_obs obs_id k_obst",
)
#: a controller's parameters (N, P) — row i is agent i's — and the reduction of each of its
#: C per-substep values (C,) int64 (:data:`REDUCE_MEAN` or :data:`REDUCE_MAX`)
Control = namedtuple("Control", "par reduce")
#: obs (B, N, obs_dim) float32, reward (B, N), terminated, truncated (B,) bool,
#: info (B, N, len(BASE_INFO) + C), diag (B, N, len(DIAG_COLUMNS))
Out = namedtuple("Out", "obs reward terminated truncated info diag")
#: scratch space, so the kernels allocate nothing: vec (B, 6, 3n + 2), agent (B, 4, N),
#: uo and u (B, N, n) the objective and applied controls, nbr (B, M, n) and det (B, M) an
#: agent's M = N − 1 measured neighbours, stats (B, N, C), sv (B, N, max(C + memory, 1))
#: (this substep's values, then the controller's memory, zeroed at reset), prev (B, 2, N, n)
#: positions and velocities at a hold's start, amin (B, N) each agent's smallest distance
#: to another agent over the step so far and omin (B, N) to an obstacle's surface, pd
#: (B, N, M) each agent's true distance to its m-th neighbour (an obstacle's surface) at the
#: latest sample (written at a step's start and by the monitor after each substep, read by
#: the next substep's detection: one square root per pair and substep)
Scratch = namedtuple("Scratch", "vec agent uo u nbr det stats sv prev amin pd omin")
# rows of Scratch.vec / .agent
_D, _TMP, _REL, _P0, _W0, _A0 = 0, 1, 2, 3, 4, 5
_G_BEFORE, _EXCEEDED, _AT_GOAL, _G_AFTER = 0, 1, 2, 3


def scratch(B: int, N: int, n: int, C: int, memory: int = 0, M: int | None = None) -> Scratch:
    """Zeroed :class:`Scratch` for B scenes of N agents with M neighbour slots each (default
    N − 1), n DOF, a controller with C values and ``memory`` numbers of memory per agent."""
    M = max(N - 1 if M is None else M, 1)
    return Scratch(
        np.zeros((B, 6, 3 * n + 2)),
        np.zeros((B, 4, N)),
        np.zeros((B, N, n)),
        np.zeros((B, N, n)),
        np.zeros((B, M, n)),
        np.zeros((B, M)),
        np.zeros((B, N, C)),
        np.zeros((B, N, max(C + memory, 1))),
        np.zeros((B, 2, N, n)),
        np.zeros((B, N)),
        np.zeros((B, N, M)),
        np.zeros((B, N)),
    )


# ---------------------------------------------------------------------- pieces of a step
# The substep pieces take plain arrays, made once per scene by their caller: a view or a
# record field taken inside the substep loop costs a reference-count update each time,
# which measured 2.4x slower on the whole step.
@jit
def _objective(a, mu_bar, n, out):
    """u^o = μ̄ a / max(1, ‖a‖) (the action map of eq. 2's objective) into out (n,)."""
    an = max(1.0, norm_scaled(a, n))
    for k in range(n):
        out[k] = mu_bar * (a[k] / an)  # a/‖a‖ first: μ̄·a overflows for huge finite a


@jit
def objective_rows(a, mu_bar, out):
    """:func:`_objective` for each row of a (M, n) with μ̄ (M,) into out (M, n)."""
    for m in range(a.shape[0]):
        _objective(a[m], mu_bar[m], a.shape[1], out[m])


@inline
def _distance(b, q, i, j, n, rel):
    """‖q_i − q_j‖ of scene b (rel is scratch)."""
    for k in range(n):
        rel[k] = q[b, i, k] - q[b, j, k]
    return norm_plain(rel, n)


@inline
def _slot_distance(b, q, i, m, others, centres, radius, n, rel):
    """Agent i's true distance to the entity in its slot m: to another agent, or to an
    obstacle's surface ‖q_i − c‖ − ρ (:mod:`colav_env.topology`)."""
    N = q.shape[1]
    j = others[i, m]
    for k in range(n):
        rel[k] = q[b, i, k] - entity(b, q, centres, N, j, k)
    return norm_plain(rel, n) - radius[i, m]


@inline
def _nearest(b, q, i, n, others, rel):
    """Agent i's distance to its nearest other agent in scene b."""
    best = 1e300
    for m in range(q.shape[1] - 1):
        best = min(best, _distance(b, q, i, others[i, m], n, rel))
    return best


@inline
def _nearest_obstacle(b, q, i, n, others, centres, radius, rel):
    """Agent i's distance to the nearest obstacle's surface in scene b (1e300: none)."""
    best = 1e300
    for m in range(q.shape[1] - 1, others.shape[1]):
        best = min(best, _slot_distance(b, q, i, m, others, centres, radius, n, rel))
    return best


@inline
def _nearest_measured(b, q, q_meas, i, n, rel):
    """Agent i's smallest measured distance ‖q_i − q̂_j‖ over the other agents in scene b."""
    best = 1e300
    for m in range(q.shape[1] - 1):
        for k in range(n):
            rel[k] = q[b, i, k] - q_meas[b, i, m, k]
        best = min(best, norm_plain(rel, n))
    return best


@part
def _begin_scene(b, q, goal, actions, mu_bar, uo, g_before, exceeded, reduce, stats, diag, amin,
                 pd, omin, topo, rel):  # fmt: skip
    """Start of scene b's step: accumulators zeroed (a minimum's set to 1e300), objective
    controls u^o, the distances to goal before the step and to every neighbour (pd; ``topo``
    is the :class:`colav_env.topology.Topology`)."""
    N, n = q.shape[1], q.shape[2]
    others, radius, centres = topo[0], topo[2], topo[4]
    for i in range(N):
        for m in range(pd.shape[2]):
            pd[b, i, m] = _slot_distance(b, q, i, m, others, centres, radius, n, rel)
        exceeded[i] = 0.0
        amin[b, i] = 1e300  # finite: the kernels assume no inf operands
        omin[b, i] = 1e300
        for c in range(stats.shape[2]):
            stats[b, i, c] = 1e300 if reduce[c] == REDUCE_MIN else 0.0
        for c in range(diag.shape[2]):
            diag[b, i, c] = 0.0
        _objective(actions[b, i], mu_bar[i], n, uo[b, i])
        for k in range(n):
            rel[k] = goal[b, i, k] - q[b, i, k]
        g_before[i] = norm_plain(rel, n)


@inline
def _advance_scene(b, q, v, u, hist, slot, hsub, n):
    """Exact ZOH step of eq. (1) for every agent under u (B, N, n), velocities below V_TINY
    set to 0 (no subnormals), and the new positions written to history slot ``slot``."""
    for i in range(q.shape[1]):
        for k in range(n):
            q[b, i, k] += v[b, i, k] * hsub + (0.5 * hsub * hsub) * u[b, i, k]
            v[b, i, k] += u[b, i, k] * hsub
            if abs(v[b, i, k]) < V_TINY:
                v[b, i, k] = 0.0
            hist[b, slot, i, k] = q[b, i, k]


_control = None  # the controller: bound per controller by kernels_for


def _control_scene(b, slot, q, v, q_meas, hist, Rdet, hsub, cpar, reduce, uo, u, x, det, sv,
                   stats, diag, prev, pd, topo):  # fmt: skip
    """Steps 1–2 of a substep of scene b: every agent's control (neighbour j detected while
    its true distance pd ≤ R_i), then the ZOH step into history slot ``slot``. The hold's
    start (q, v) goes to prev for the monitor."""
    N, n = q.shape[1], q.shape[2]
    for i in range(N):
        m2 = 0.0
        for m in range(q_meas.shape[2]):  # agent i's measured relative position of slot m
            for k in range(n):
                x[b, m, k] = q[b, i, k] - q_meas[b, i, m, k]
            det[b, m] = 1.0 if pd[b, i, m] <= Rdet[i] else 0.0
            x2 = 0.0
            for k in range(n):
                x2 += x[b, m, k] * x[b, m, k]
            m2 = max(m2, x2)
        _control(b, i, x, det, uo, v, cpar, u, sv, topo)
        c2 = 0.0
        for k in range(n):
            c2 += u[b, i, k] * u[b, i, k]
        diag[b, i, 2] = max(diag[b, i, 2], c2)  # squares; the step's end takes the roots
        diag[b, i, 3] = max(diag[b, i, 3], m2)
        for c in range(reduce.shape[0]):
            if reduce[c] == REDUCE_MEAN:
                stats[b, i, c] += sv[b, i, c]
            elif reduce[c] == REDUCE_MAX:
                stats[b, i, c] = max(stats[b, i, c], sv[b, i, c])
            else:
                stats[b, i, c] = min(stats[b, i, c], sv[b, i, c])
    for i in range(N):
        for k in range(n):
            prev[b, 0, i, k] = q[b, i, k]
            prev[b, 1, i, k] = v[b, i, k]
    _advance_scene(b, q, v, u, hist, slot, hsub, n)


@inline
def _check_scene(b, q, v, q_meas, bound, n, exceeded, diag, others, centres):
    """Run-time checks after a substep of scene b: ‖d_ij‖ = ‖q̂_j − q_j‖ against agent i's
    declared bound (``exceeded``), and the step's largest squared error and speed into
    ``diag``."""
    N = q.shape[1]
    for i in range(N):
        s2 = 0.0
        for k in range(n):
            s2 += v[b, i, k] * v[b, i, k]
        for m in range(q_meas.shape[2]):
            j = others[i, m]
            e2 = 0.0
            for k in range(n):
                x = q_meas[b, i, m, k] - entity(b, q, centres, N, j, k)
                e2 += x * x
            if not e2 <= bound[i] * bound[i]:  # NaN counts as exceeded
                exceeded[i] = 1.0
            diag[b, i, 0] = max(diag[b, i, 0], e2)  # squares; the step's end takes roots
        diag[b, i, 1] = max(diag[b, i, 1], s2)


@inline
def _monitor_scene(b, q, v, q_meas, u, bound, hsub, amin, exceeded, diag, prev, pd, omin, topo,
                   rel, p0, w0, a0):  # fmt: skip
    """Step 4 of a substep of scene b (after its measurement): the run-time checks and, for
    every pair of agents and every agent and obstacle, the distance at the new sample (into
    pd) and the exact smallest distance over the hold just taken (from its start in prev and
    the held u), into each agent's running minimum amin (omin: to an obstacle's surface)."""
    N, n = q.shape[1], q.shape[2]
    others, radius, slot, centres = topo[0], topo[2], topo[3], topo[4]
    _check_scene(b, q, v, q_meas, bound, n, exceeded, diag, others, centres)
    for i in range(N):
        for j in range(i + 1, N):
            pmin = _distance(b, q, i, j, n, rel)
            pd[b, i, slot[i, j]] = pmin
            pd[b, j, slot[j, i]] = pmin
            for k in range(n):
                p0[k] = prev[b, 0, i, k] - prev[b, 0, j, k]
                w0[k] = prev[b, 1, i, k] - prev[b, 1, j, k]
                a0[k] = u[b, i, k] - u[b, j, k]
            c0, c1, c2, c3 = cubic_coefficients(p0, w0, a0, n)
            if not monotone_over_hold(c0, c1, c2, c3, hsub):  # rare: a closest approach
                pmin = min(pmin, hold_min(p0, w0, a0, hsub, n))
            amin[b, i] = min(amin[b, i], pmin)
            amin[b, j] = min(amin[b, j], pmin)
        for m in range(N - 1, pd.shape[2]):  # the obstacles: static, so the relative motion
            o = others[i, m] - N  # is agent i's own
            for k in range(n):
                rel[k] = q[b, i, k] - centres[o, k]
                p0[k] = prev[b, 0, i, k] - centres[o, k]
                w0[k] = prev[b, 1, i, k]
                a0[k] = u[b, i, k]
            pmin = norm_plain(rel, n)
            pd[b, i, m] = pmin - radius[i, m]
            c0, c1, c2, c3 = cubic_coefficients(p0, w0, a0, n)
            if not monotone_over_hold(c0, c1, c2, c3, hsub):
                pmin = min(pmin, hold_min(p0, w0, a0, hsub, n))
            omin[b, i] = min(omin[b, i], pmin - radius[i, m])


@part
def _obs_scene(b, q, v, goal, q_meas, Rdet, n, K, ids, obs, topo, k_obst, rel):
    """The observations of scene b (layout of :class:`colav_env.ColavParallelEnv`): own
    goal offset and velocity, the K nearest detected other agents' measured relative
    positions q̂_j − q_i (nearest measured first, ties by slot) and their mask, with ``ids``
    the agent one-hot, then the K_o = ``k_obst`` nearest detected obstacles' measured
    relative centres, their radii and their mask (nearest measured surface first)."""
    N = q.shape[1]
    others, radius, centres = topo[0], topo[2], topo[4]
    for i in range(N):
        for k in range(n):
            obs[b, i, k] = goal[b, i, k] - q[b, i, k]
            obs[b, i, n + k] = v[b, i, k]
        last_d = -1.0
        last_m = -1
        for s in range(K):
            best = -1
            best_d = 0.0
            for m in range(N - 1):
                if not _distance(b, q, i, others[i, m], n, rel) <= Rdet[i]:
                    continue
                for k in range(n):
                    rel[k] = q_meas[b, i, m, k] - q[b, i, k]
                md = norm_plain(rel, n)
                after = md > last_d or (md == last_d and m > last_m)
                if after and (best < 0 or md < best_d or (md == best_d and m < best)):
                    best = m
                    best_d = md
            base = 2 * n + s * n
            if best >= 0:
                for k in range(n):
                    obs[b, i, base + k] = q_meas[b, i, best, k] - q[b, i, k]
                obs[b, i, 2 * n + K * n + s] = 1.0
                last_d = best_d
                last_m = best
            else:
                for k in range(n):
                    obs[b, i, base + k] = 0.0
                obs[b, i, 2 * n + K * n + s] = 0.0
        if ids:
            for a in range(N):
                obs[b, i, 2 * n + K * (n + 1) + a] = 1.0 if a == i else 0.0
        if k_obst > 0:
            _obs_obstacles(b, q, q_meas, Rdet, n, i, 2 * n + K * (n + 1) + (N if ids else 0),
                           k_obst, obs, others, centres, radius, rel)  # fmt: skip


@part
def _obs_obstacles(b, q, q_meas, Rdet, n, i, base, K, obs, others, centres, radius, rel):
    """Agent i's obstacle slots of its observation from column ``base`` on: the K nearest
    detected obstacles (surface within R_i) by measured surface distance (ties by slot),
    each its measured relative centre (n), then the K radii, then the K flags."""
    N = q.shape[1]
    last_d = -1e300
    last_m = -1
    for s in range(K):
        best = -1
        best_d = 0.0
        for m in range(N - 1, q_meas.shape[2]):
            if not _slot_distance(b, q, i, m, others, centres, radius, n, rel) <= Rdet[i]:
                continue
            for k in range(n):
                rel[k] = q_meas[b, i, m, k] - q[b, i, k]
            md = norm_plain(rel, n) - radius[i, m]
            after = md > last_d or (md == last_d and m > last_m)
            if after and (best < 0 or md < best_d or (md == best_d and m < best)):
                best = m
                best_d = md
        if best >= 0:
            for k in range(n):
                obs[b, i, base + s * n + k] = q_meas[b, i, best, k] - q[b, i, k]
            obs[b, i, base + K * n + s] = radius[i, best]
            obs[b, i, base + K * (n + 1) + s] = 1.0
            last_d = best_d
            last_m = best
        else:
            for k in range(n):
                obs[b, i, base + s * n + k] = 0.0
            obs[b, i, base + K * n + s] = 0.0
            obs[b, i, base + K * (n + 1) + s] = 0.0


@jit
def observations_rows(q, v, goal, q_meas, Rdet, K, ids, obs, topo, k_obst):
    """:func:`_obs_scene` for every scene into obs (B, N, obs_dim) float32."""
    n = q.shape[2]
    rel = np.empty(n)
    for b in range(q.shape[0]):
        _obs_scene(b, q, v, goal, q_meas, Rdet, n, K, ids, obs, topo, k_obst, rel)


@part
def _arrivals(b, q, v, goal, goal_tol, speed_tol, g_after, at_goal, rel):
    """Which agents of scene b are at their goals (within ``goal_tol``, slower than
    ``speed_tol``) into at_goal, their distances to goal into g_after; returns whether all
    are."""
    N, n = q.shape[1], q.shape[2]
    both = True
    for i in range(N):
        for k in range(n):
            rel[k] = goal[b, i, k] - q[b, i, k]
        g_after[i] = norm_plain(rel, n)
        sp = norm_plain(v[b, i], n)
        at_goal[i] = 1.0 if (g_after[i] <= goal_tol and sp <= speed_tol) else 0.0
        both = both and at_goal[i] == 1.0
    return both


@part
def _end_scene(b, q, v, goal, t, min_dist, actions, amin, g_before, g_after, at_goal, w,
               goal_tol, speed_tol, r_star, term_on_success, max_cycles, reward, terminated,
               truncated, min_obs, omin, rel):  # fmt: skip
    """End of scene b's policy step: counters, arrivals, rewards and episode end; returns
    whether all agents arrived. ``amin`` is each agent's exact smallest distance to another
    agent over every hold interval of the step, not only at the samples (``omin`` to an
    obstacle's surface); a collision (any pair, or an agent and an obstacle's surface,
    within r*) ends the episode, and the agents in it are penalised."""
    N, n = q.shape[1], q.shape[2]
    t[b] += 1
    collision = False
    for i in range(N):
        min_dist[b, i] = min(min_dist[b, i], amin[b, i])
        min_obs[b, i] = min(min_obs[b, i], omin[b, i])
        collision = collision or amin[b, i] <= r_star or omin[b, i] <= r_star
    both = _arrivals(b, q, v, goal, goal_tol, speed_tol, g_after, at_goal, rel)
    term = (both and term_on_success) or collision
    terminated[b] = term
    truncated[b] = (t[b] >= max_cycles) and not term
    for i in range(N):
        asq = 0.0  # effort of the saturated action u^o/μ̄ = a / max(1, ‖a‖) (no overflow)
        an = max(1.0, norm_scaled(actions[b, i], n))
        for k in range(n):
            asq += (actions[b, i, k] / an) * (actions[b, i, k] / an)
        reward[b, i] = (
            w[0] * (g_before[i] - g_after[i])
            + w[1] * (1.0 if both else 0.0)
            - w[2] * (1.0 if (amin[b, i] <= r_star or omin[b, i] <= r_star) else 0.0)
            - w[3] * asq
            - w[4]
        )
    return both


@part
def _close_scene(b, q, q_meas, err_norm, diag, topo, tmp):
    """The step's diagnostics (kept as squares over the substeps) to their roots, and the
    latest errors ‖d_ij‖."""
    for i in range(q.shape[1]):
        for c in range(diag.shape[2]):
            diag[b, i, c] = math.sqrt(diag[b, i, c])
    err_norms(b, q, q_meas, err_norm, topo[0], topo[4], q.shape[2], tmp)


@part
def _info_scene(b, q, q_meas, min_dist, Rdet, amin, r_star, both, at_goal, exceeded, r_cost, S,
                reduce, stats, info, topo, min_obs, omin, rel):  # fmt: skip
    """Scene b's infos (:data:`BASE_INFO`, :data:`OBSTACLE_INFO`, then the controller's
    reduced values); at a reset (:func:`reset_info_rows`) and at the end of every step alike.
    Per agent: distances to its nearest other agent (true, episode minimum, measured),
    whether it was in a collision or within the cost radius of a neighbour (an agent or an
    obstacle's surface) at any instant of the step, whether it detects another agent, and
    its distances to the nearest obstacle's surface (now, episode minimum)."""
    N, n = q.shape[1], q.shape[2]
    others, radius, centres = topo[0], topo[2], topo[4]
    for i in range(N):
        dist_end = _nearest(b, q, i, n, others, rel)
        info[b, i, I_DISTANCE] = dist_end
        info[b, i, I_MIN_DISTANCE] = min_dist[b, i]
        info[b, i, I_MEASURED] = _nearest_measured(b, q, q_meas, i, n, rel)
        close = min(amin[b, i], omin[b, i])
        info[b, i, I_COLLISION] = 1.0 if close <= r_star else 0.0
        info[b, i, I_COST] = 1.0 if close <= r_cost else 0.0
        info[b, i, I_DETECTED] = 1.0 if dist_end <= Rdet[i] else 0.0
        info[b, i, I_AT_GOAL] = at_goal[i]
        info[b, i, I_SUCCESS] = 1.0 if both else 0.0
        info[b, i, I_EXCEEDED] = exceeded[i]
        info[b, i, I_OBS_DISTANCE] = _nearest_obstacle(b, q, i, n, others, centres, radius, rel)
        info[b, i, I_OBS_MIN] = min_obs[b, i]
        for c in range(reduce.shape[0]):
            s = stats[b, i, c]
            info[b, i, N_BASE + c] = s / S if reduce[c] == REDUCE_MEAN else s


# ---------------------------------------------------------------------- whole steps
def _step_impl(st, ptr, actions, sens, par, ctl, out, sc, topo):
    """One policy step of every scene (see the module docstring); writes ``st`` and ``out``.
    ``ptr`` is the history slot of the latest sample; ``topo`` the neighbour table
    (:class:`colav_env.topology.Topology`, read only).

    The records are opened here, before the loop over scenes, and the loop body works on
    plain arrays: inlined into numba's parallel loop, writes through record fields are lost
    (numba 0.68.1; tests/test_kernels.py compares the parallel and the serial kernel), and
    a called per-scene function instead runs 1.5x slower than code inlined in the loop."""
    q, v, goal, hist, q_meas, err_norm, t, min_dist, rng, min_obs = st
    types, coef, kdel, fpar, bound = sens
    mu_bar, Rdet, w, S, hsub, r_star, r_cost, goal_tol, speed_tol, term, cycles, k_obs, obs_id, \
        k_obst = par  # fmt: skip
    cpar, reduce = ctl
    obs, reward, terminated, truncated, info, diag = out
    vec, agent, uo, u, nbr, det, stats, sv, prev, amin, pd, omin = sc
    others, centres = topo[0], topo[4]
    B, n, H = q.shape[0], q.shape[2], hist.shape[1]
    for b in nb.prange(B):
        d, tmp, rel = vec[b, _D], vec[b, _TMP], vec[b, _REL]
        p0, w0, a0 = vec[b, _P0], vec[b, _W0], vec[b, _A0]
        g_before, exceeded = agent[b, _G_BEFORE], agent[b, _EXCEEDED]
        at_goal, g_after = agent[b, _AT_GOAL], agent[b, _G_AFTER]
        _begin_scene(b, q, goal, actions, mu_bar, uo, g_before, exceeded, reduce, stats, diag,
                     amin, pd, omin, topo, rel)  # fmt: skip
        for sub in range(S):
            slot = (ptr + sub + 1) % H
            _control_scene(b, slot, q, v, q_meas, hist, Rdet, hsub, cpar, reduce, uo, u, nbr,
                           det, sv, stats, diag, prev, pd, topo)  # fmt: skip
            measure_scene(b, q, v, hist, slot, H, n, types, coef, kdel, fpar, rng, q_meas,
                          others, centres, d, tmp)  # fmt: skip
            _monitor_scene(b, q, v, q_meas, u, bound, hsub, amin, exceeded, diag, prev, pd, omin,
                           topo, rel, p0, w0, a0)  # fmt: skip
        both = _end_scene(b, q, v, goal, t, min_dist, actions, amin, g_before, g_after, at_goal,
                          w, goal_tol, speed_tol, r_star, term, cycles, reward, terminated,
                          truncated, min_obs, omin, rel)  # fmt: skip
        _close_scene(b, q, q_meas, err_norm, diag, topo, tmp)
        _info_scene(b, q, q_meas, min_dist, Rdet, amin, r_star, both, at_goal, exceeded, r_cost,
                    S, reduce, stats, info, topo, min_obs, omin, rel)  # fmt: skip
        _obs_scene(b, q, v, goal, q_meas, Rdet, n, k_obs, obs_id, obs, topo, k_obst, rel)


def _control_rows(slot, st, par, ctl, out, sc, topo):
    """Steps 1–2 of one substep for every scene (the Python-sensing path)."""
    q, v, q_meas, hist = st.q, st.v, st.q_meas, st.hist
    for b in range(q.shape[0]):
        _control_scene(b, slot, q, v, q_meas, hist, par.Rdet, par.hsub, ctl.par, ctl.reduce,
                       sc.uo, sc.u, sc.nbr, sc.det, sc.sv, sc.stats, out.diag, sc.prev,
                       sc.pd, topo)  # fmt: skip


@jit
def begin_rows(st, actions, par, ctl, out, sc, topo):
    """:func:`_begin_scene` for every scene (the Python-sensing path)."""
    q = st.q
    for b in range(q.shape[0]):
        _begin_scene(b, q, st.goal, actions, par.mu_bar, sc.uo, sc.agent[b, _G_BEFORE],
                     sc.agent[b, _EXCEEDED], ctl.reduce, sc.stats, out.diag, sc.amin, sc.pd,
                     sc.omin, topo, sc.vec[b, _REL])  # fmt: skip


@jit
def monitor_rows(st, sens, par, out, sc, topo):
    """:func:`_monitor_scene` for every scene (the Python-sensing path)."""
    for b in range(st.q.shape[0]):
        _monitor_scene(b, st.q, st.v, st.q_meas, sc.u, sens.bound, par.hsub, sc.amin,
                       sc.agent[b, _EXCEEDED], out.diag, sc.prev, sc.pd, sc.omin, topo,
                       sc.vec[b, _REL], sc.vec[b, _P0], sc.vec[b, _W0],
                       sc.vec[b, _A0])  # fmt: skip


@jit
def finish_rows(st, actions, par, ctl, out, sc, topo):
    """:func:`_end_scene`, :func:`_info_scene` and :func:`_obs_scene` for every scene (the
    Python-sensing path)."""
    q = st.q
    for b in range(q.shape[0]):
        rel, tmp = sc.vec[b, _REL], sc.vec[b, _TMP]
        at_goal, exceeded = sc.agent[b, _AT_GOAL], sc.agent[b, _EXCEEDED]
        both = _end_scene(
            b, q, st.v, st.goal, st.t, st.min_dist, actions, sc.amin, sc.agent[b, _G_BEFORE],
            sc.agent[b, _G_AFTER], at_goal, par.w, par.goal_tol, par.speed_tol, par.r_star,
            par.term_on_success, par.max_cycles, out.reward, out.terminated, out.truncated,
            st.min_obs, sc.omin, rel,
        )  # fmt: skip
        _close_scene(b, q, st.q_meas, st.err_norm, out.diag, topo, tmp)
        _info_scene(b, q, st.q_meas, st.min_dist, par.Rdet, sc.amin, par.r_star, both, at_goal,
                    exceeded, par.r_cost, par.substeps, ctl.reduce, sc.stats, out.info, topo,
                    st.min_obs, sc.omin, rel)  # fmt: skip
        _obs_scene(b, q, st.v, st.goal, st.q_meas, par.Rdet, q.shape[2], par.k_obs, par.obs_id,
                   out.obs, topo, par.k_obst, rel)  # fmt: skip


@jit
def reset_info_rows(st, sens, par, ctl, sc, info, topo):
    """The infos of freshly reset scenes into info (B, N, N_BASE + C): the same writer as a
    step's (:func:`_info_scene`), with no step behind them (no collision, no success, no
    cost, the controller's values 0 — 1 for a minimum, a flag that held) and a start's
    measurements checked against their bounds."""
    q = st.q
    N = q.shape[1]
    B = q.shape[0]
    zero = np.zeros((B, N, ctl.reduce.shape[0]))  # a mean's or maximum's value at reset
    for c in range(ctl.reduce.shape[0]):
        if ctl.reduce[c] == REDUCE_MIN:  # a minimum's: a flag that held (nothing happened)
            zero[:, :, c] = 1.0
    far = np.full((B, N), 1e300)  # no step: nothing came within any radius
    for b in range(q.shape[0]):
        rel = sc.vec[b, _REL]
        at_goal, exceeded = sc.agent[b, _AT_GOAL], sc.agent[b, _EXCEEDED]
        _arrivals(b, q, st.v, st.goal, par.goal_tol, par.speed_tol, sc.agent[b, _G_AFTER],
                  at_goal, rel)  # fmt: skip
        for i in range(N):
            exceeded[i] = 0.0
            for m in range(st.err_norm.shape[2]):
                if not st.err_norm[b, i, m] <= sens.bound[i]:  # NaN: exceeded
                    exceeded[i] = 1.0
        _info_scene(b, q, st.q_meas, st.min_dist, par.Rdet, far, par.r_star, False, at_goal,
                    exceeded, par.r_cost, par.substeps, ctl.reduce, zero, info, topo, st.min_obs,
                    far, rel)  # fmt: skip


_KERNEL_FLAGS = KERNEL_FLAGS

#: the compiled step of one controller: ``serial`` and ``parallel`` (over scenes) whole
#: steps ``(st, ptr, actions, sens, par, ctl, out, sc, topo)``, and ``control_rows`` for the
#: Python-sensing path
Kernels = namedtuple("Kernels", "serial parallel control_rows tag")
_BOUND: dict = {}
#: the parameters of a control function (:mod:`colav_env.controller`); one written before
#: the neighbour table (without ``topo``) is called through :func:`_control_adapter`
CONTROL_ARGS = ("b", "i", "x", "det", "uo", "v", "par", "u", "sv", "topo")
_control_v1 = None  # a control function without topo: bound per controller by kernels_for


def _control_adapter(b, i, x, det, uo, v, par, u, sv, topo):
    """A control function of the first interface (no neighbour table) under the current."""
    _control_v1(b, i, x, det, uo, v, par, u, sv)


def kernels_for(control) -> Kernels:
    """The step kernels with the compiled controller ``control`` bound in (built once).

    ``control`` is a numba-jitted ``control(b, i, x, det, uo, v, par, u, sv, topo)`` (the
    interface of :class:`colav_env.controller.Controller`; one without ``topo``, the first
    interface, still works). It becomes a global of a copy
    of this module's substep loop, so numba inlines it and caches the result on disk under
    a name of its own: the controller's qualified name and the digests of its file and of
    the kernel sources. (Passed as a first-class function argument instead it is called
    through a pointer and not inlined, 1.5x slower per call of the law, and a
    dispatcher-typed argument misses the on-disk cache in every new process:
    ``benchmarks/controller_carrier.py``, ``docs/architecture.md``.)
    """
    key = control
    if key in _BOUND:
        return _BOUND[key]
    py = getattr(control, "py_func", None)
    if py is None:
        raise TypeError(
            f"a controller's control function must be numba-jitted (numba.njit), got {control!r}"
        )
    where = re.sub(r"\W", "_", f"{py.__module__}_{py.__qualname__}")
    try:
        source = file_digest(inspect.getfile(py))
    except (OSError, TypeError):  # defined in a REPL or exec'd text: digest its code instead
        code = py.__code__
        source = hashlib.sha1(code.co_code + repr(code.co_consts).encode()).hexdigest()[:12]
    tag = f"{where}_{source}_{SOURCE_DIGEST}"
    g = dict(globals())
    args = tuple(inspect.signature(py).parameters)
    if args == CONTROL_ARGS[:-1] or len(args) == len(CONTROL_ARGS) - 1:
        g["_control_v1"] = control
        g["_control"] = nb.njit(cache=True, nogil=True, inline="always")(
            renamed(_control_adapter, f"_control_adapter_{tag}", g)
        )
    elif len(args) == len(CONTROL_ARGS):
        g["_control"] = control
    else:
        raise TypeError(
            f"a control function takes {len(CONTROL_ARGS)} arguments "
            f"({', '.join(CONTROL_ARGS)}); {py.__qualname__} takes {len(args)}: {args}"
        )
    g["_control_scene"] = nb.njit(cache=True, nogil=True, inline="always")(
        renamed(_control_scene, f"_control_scene_{tag}", g)
    )
    kernels = Kernels(
        serial=nb.njit(**_KERNEL_FLAGS)(renamed(_step_impl, f"_step_serial_{tag}", g)),
        parallel=nb.njit(parallel=True, **_KERNEL_FLAGS)(
            renamed(_step_impl, f"_step_parallel_{tag}", g)
        ),
        control_rows=nb.njit(cache=True, nogil=True)(
            renamed(_control_rows, f"_control_rows_{tag}", g)
        ),
        tag=tag,
    )
    _BOUND[key] = kernels
    return kernels
