"""The batched core: B scenes of two agents, stepped together.

Every front (the PettingZoo env, the SB3 VecEnv) is a thin view of this class; the physics,
the sensing and the per-substep controller exist here only.

State arrays have the scene axis first: ``q, v, goal`` are (B, N, n) with N = 2 agents.
Per policy step (``dt``), for each of ``substeps`` physics substeps of ``h = dt/substeps``:

1. the controller maps (u^o, q, q̇, q_i − q̂_j, detected) to u (DESIGN §2), using the
   measurement taken at the start of the substep;
2. the exact zero-order-hold step integrates eq. (1);
3. positions enter the delay history and each agent takes a fresh measurement
   ``q̂_j = q_j + d_i`` from its sensing model.

Randomness: scene b owns a xoshiro256** stream (``rng_state[b]``, seeded from
``numpy.random.SeedSequence``); scenario draws and sensing noise for that scene come from it
alone, so a scene's trajectory does not depend on how many other scenes run beside it.

Execution: with built-in sensing models and controllers the whole policy step runs in the
compiled kernel (:mod:`colav_env.kernels`), parallel over scenes for large batches; a
user-defined sensing model or controller runs the NumPy path :meth:`BatchedCore._step_numpy`
through the Python protocols. Both consume the same random numbers in the same order and
agree to rounding (tested).
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from colav_env import kernels as K
from colav_env.config import EnvConfig
from colav_env.dynamics import damped_objective
from colav_env.sensing import SensingContext

__all__ = ["Controller", "DampedController", "BatchedCore", "StepOutput", "obs_dim"]

N_AGENTS = 2
#: largest |coordinate| a fixed start may have [m, m/s]: squares of distances stay finite
MAX_COORDINATE = 1e9


class Controller(Protocol):
    """Per-substep controller hook.

    Called with arrays over all scenes: ``u_o, q, v, q_hat_rel`` (B, N, n) where
    ``q_hat_rel[:, i] = q_i − q̂_j`` is agent i's *measured* relative position, and
    ``detected`` (B, N) bool. Returns ``(u, ua_frac, in_conflict)``: the control (B, N, n)
    [m/s²], ‖u^a‖/μ̄_i (B, N) in [0, 1], and whether the perceived distance is inside the
    full-avoidance radius h_i (B, N) bool.
    """

    def __call__(
        self,
        u_o: np.ndarray,
        q: np.ndarray,
        v: np.ndarray,
        q_hat_rel: np.ndarray,
        detected: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...


class DampedController:
    """The default controller: eq. (2) with u^a ≡ 0, ``u = u^o − k_i q̇_i`` (no avoidance).

    :param k: gains k_i, shape (N,) [1/s]
    """

    def __init__(self, k: np.ndarray) -> None:
        self.k = np.asarray(k, dtype=float).reshape(N_AGENTS)

    def __call__(self, u_o, q, v, q_hat_rel, detected):
        zeros = np.zeros(detected.shape)
        return damped_objective(u_o, v, self.k), zeros, zeros.astype(bool)


def obs_dim(n: int) -> int:
    """Observation length for n DOF: goal-relative position, velocity, measured relative
    position of the other agent (n each), the detection flag and a 2-way agent one-hot."""
    return 3 * n + 1 + N_AGENTS


@dataclass
class StepOutput:
    """Arrays produced by one policy step over all scenes (see :meth:`BatchedCore.step`)."""

    obs: np.ndarray  # (B, N, obs_dim) float32
    reward: np.ndarray  # (B, N) float
    terminated: np.ndarray  # (B,) bool
    truncated: np.ndarray  # (B,) bool
    info: dict[str, np.ndarray]  # each (B, N) float


class BatchedCore:
    """B scenes of the two-agent system.

    :param config: the environment configuration
    :param n_scenes: B
    """

    def __init__(self, config: EnvConfig, n_scenes: int = 1) -> None:
        if not (isinstance(n_scenes, (int, np.integer)) and n_scenes >= 1):
            raise ValueError(f"n_scenes must be an int >= 1, got {n_scenes!r}")
        self.config = config
        self.B = B = int(n_scenes)
        self.n = n = config.n_dof
        self.h = config.h
        self.substeps = config.substeps
        agents = config.agents
        self.mu_bar = np.array([a.mu_bar for a in agents])
        self.k = np.array([a.k for a in agents])
        self.eta = np.array([a.eta for a in agents])
        self.R = np.array([a.R for a in agents])
        self.delta = np.array(config.delta)
        self.models = [a.sensing for a in agents]
        self.n_uniform = [m.n_uniform(n) for m in self.models]
        self.H = 1 + max(m.history_substeps(self.h) for m in self.models)
        self.r = config.r
        self.r_star = config.r_star
        #: starts must be farther apart than this (the shield raises it to its r̄_i)
        self.hypothesis_radius: float | None = None
        self.controller: Controller = DampedController(self.k)

        self.q = np.zeros((B, N_AGENTS, n))
        self.v = np.zeros((B, N_AGENTS, n))
        self.goal = np.zeros((B, N_AGENTS, n))
        self.hist = np.zeros((B, self.H, N_AGENTS, n))  # scene-major: contiguous per scene
        self.ptr = 0
        self.q_meas = np.zeros((B, N_AGENTS, n))  # agent i's measurement of agent j's position
        self.err_norm = np.zeros((B, N_AGENTS))  # ‖d_i‖ of the latest measurement
        self.t = np.zeros(B, dtype=np.int64)  # policy steps since reset
        self.min_dist = np.full(B, np.finfo(float).max)  # finite (the kernels assume it)
        self.rng_state = K.seed_states([None] * B)
        try:
            progs = [K.compile_sensing(m, n, self.h) for m in self.models]
            self._terms = K.pack_terms(progs, n)
        except K.NotCompilable:
            self._terms = None  # a user-defined model: the NumPy path
        #: run compiled kernels when possible (set False to force the NumPy path)
        self.use_kernels = True
        self._out_obs = np.zeros((B, N_AGENTS, obs_dim(n)), dtype=np.float32)
        self._out_reward = np.zeros((B, N_AGENTS))
        self._out_term = np.zeros(B, dtype=np.bool_)
        self._out_trunc = np.zeros(B, dtype=np.bool_)
        self._out_info = np.zeros((B, N_AGENTS, len(K.INFO_COLUMNS)))
        #: (B, N, len(kernels.DIAG_COLUMNS)) per-agent diagnostics of the last step, from the
        #: kernel itself: the largest measurement error ‖d_i‖ [m] and speed ‖q̇_i‖ [m/s] over
        #: its substeps (the speed is largest at a hold's end: it is affine within a hold)
        self.diagnostics = np.zeros((B, N_AGENTS, len(K.DIAG_COLUMNS)))
        #: declared Δ_i with the run-time check's tolerance (``kernels.BOUND_RTOL``)
        self._bound = self.delta * (1.0 + K.BOUND_RTOL)
        self._warned_bound = False
        self._sc_vec = np.zeros((B, 11, 3 * n + 2))
        self._sc_agent = np.zeros((B, 8, N_AGENTS))
        w = config.reward
        self._w = np.array([w.progress, w.success, w.collision, w.effort, w.time])

    # ------------------------------------------------------------------ controller hook
    def set_controller(self, controller: Controller | None) -> None:
        """Install the per-substep controller (``None`` restores the default)."""
        self.controller = DampedController(self.k) if controller is None else controller

    # ------------------------------------------------------------------ measurement
    def _measure(self, idx, uniforms: np.ndarray) -> None:
        """Fresh measurements for scenes ``idx`` from ``uniforms`` (len(idx), sum n_uniform)."""
        q, v = self.q[idx], self.v[idx]
        hist_ptr = self.ptr
        off = 0
        for i, model in enumerate(self.models):
            j = 1 - i
            k_u = self.n_uniform[i]
            ctx = SensingContext(
                q_self=q[:, i],
                v_self=v[:, i],
                q_other=q[:, j],
                v_other=v[:, j],
                past_other=lambda k, j=j: self.hist[idx, (hist_ptr - k) % self.H, j],
                uniform=uniforms[:, off : off + k_u],
                h=self.h,
            )
            off += k_u
            d = np.asarray(model.error(ctx), dtype=float)
            if d.shape != q[:, j].shape:
                raise ValueError(
                    f"sensing model of agent_{i} returned shape {d.shape}, expected {q[:, j].shape}"
                )
            self.q_meas[idx, i] = q[:, j] + d
            self.err_norm[idx, i] = np.linalg.norm(d, axis=-1)

    def _draw(self, scenes: Sequence[int], rows: int) -> np.ndarray:
        """U[0,1) draws (rows, len(scenes), K) from each scene's own stream."""
        return K.draw_uniforms(self.rng_state, np.asarray(scenes), rows, sum(self.n_uniform))

    # ------------------------------------------------------------------ reset
    def seed(self, seeds: Sequence[int | None]) -> None:
        """Seed scene b's stream from ``SeedSequence(seeds[b])`` (``None``: fresh entropy)."""
        if len(seeds) != self.B:
            raise ValueError(f"need {self.B} seeds, got {len(seeds)}")
        self.rng_state = K.seed_states(list(seeds))

    def seed_scene(self, b: int, seed: int | None) -> None:
        """Seed scene b's stream alone."""
        self.rng_state[b] = K.seed_states([seed])[0]

    def _draw_random_scenarios(self, scenes: np.ndarray, q: np.ndarray, goal: np.ndarray):
        """Starts and goals whose straight paths cross at a common point (so they interact),
        into rows ``scenes`` of ``q`` and ``goal``; see
        :func:`colav_env.kernels.reset_random_kernel`.
        """
        L = self.config.arena
        clearance = self._start_clearance()
        failed = K.reset_random_kernel(
            np.asarray(scenes, dtype=np.int64), self.rng_state, L, clearance, q, goal, 12_800
        )
        if failed >= 0:
            raise RuntimeError(
                f"could not draw a random scenario with starts and goals {clearance} m apart "
                f"in an arena of half-width {L} m; enlarge `arena` or lower "
                "`start_min_distance`"
            )

    def _start_clearance(self) -> float:
        c = self.config.start_min_distance
        return c if self.hypothesis_radius is None else max(c, self.hypothesis_radius)

    def _check_start(self, q0: np.ndarray, v0: np.ndarray, what: str) -> None:
        dist = float(np.linalg.norm(q0[0] - q0[1]))
        if self.hypothesis_radius is not None and not dist > self.hypothesis_radius:
            raise ValueError(
                f"{what}: initial distance {dist:.4g} m is inside the conflict region; "
                f"Theorem 4.1 needs it > max r_bar_i = {self.hypothesis_radius:.4g} m"
            )
        if not dist > self.r_star:
            raise ValueError(f"{what}: initial distance {dist:.4g} m <= r_star = {self.r_star}")
        speed = np.linalg.norm(v0, axis=-1)
        for i in range(N_AGENTS):
            if not speed[i] <= self.eta[i]:
                raise ValueError(
                    f"{what}: agent_{i} initial speed {speed[i]:.4g} m/s exceeds "
                    f"eta_{i} = {self.eta[i]:.4g} m/s (Lemma 3.1 needs ||q'(0)|| <= eta)"
                )

    def reset_scenes(self, scenes: Sequence[int], options: dict | None = None) -> None:
        """Start new episodes in ``scenes`` from the configured scenario.

        ``options`` may fix the initial state instead: ``{"q": (N, n), "v": (N, n),
        "goal": (N, n)}`` in metres and m/s (``v`` defaults to rest, ``goal`` to the
        scenario's). The theorem's hypotheses are checked for fixed starts (ValueError).
        """
        scenes = list(scenes)
        n = self.n
        if options:
            options = dict(options)
            unknown = set(options) - {"q", "v", "goal"}
            if unknown:  # other wrappers' options pass through; say so, once per call
                warnings.warn(
                    f"colav ignores reset option(s) {sorted(unknown)}; it reads q, v, goal",
                    stacklevel=3,
                )
        fixed = bool(options) and bool({"q", "v", "goal"} & set(options))
        idx = np.asarray(scenes, dtype=np.int64)
        if self.config.scenario == "random" and not fixed:  # the common case, vectorized
            self._draw_random_scenarios(idx, self.q, self.goal)
            self.v[idx] = 0.0
        else:  # build and check every start first, so a bad one changes nothing
            saved_rng = self.rng_state[idx].copy()
            q_new, g_new = self.q.copy(), self.goal.copy()
            try:
                if self.config.scenario == "random":
                    self._draw_random_scenarios(idx, q_new, g_new)
                staged = []
                for b in scenes:
                    if self.config.scenario == "paper":
                        q0 = np.array([np.full(n, -8.0), np.full(n, 8.0)])
                        g0 = q0[::-1].copy()
                    else:
                        q0, g0 = q_new[b].copy(), g_new[b].copy()
                    v0 = np.zeros((N_AGENTS, n))
                    if fixed:
                        q0 = self._option(options, "q", q0)
                        v0 = self._option(options, "v", v0)
                        g0 = self._option(options, "goal", g0)
                    what = "reset options" if fixed else f"scenario {self.config.scenario!r}"
                    self._check_start(q0, v0, what)
                    staged.append((b, q0, v0, g0))
            except ValueError:
                self.rng_state[idx] = saved_rng
                raise
            for b, q0, v0, g0 in staged:
                self.q[b], self.v[b], self.goal[b] = q0, v0, g0
        self.hist[idx] = self.q[idx][:, None]  # at rest at the start before t = 0
        self.t[idx] = 0
        self.min_dist[idx] = np.linalg.norm(self.q[idx, 0] - self.q[idx, 1], axis=-1)
        if self._terms is not None and self.use_kernels:
            types, coef, kdel, fpar = self._terms
            K.measure_kernel(
                np.asarray(scenes, dtype=np.int64), self.q, self.v, self.hist, self.ptr, types,
                coef, kdel, fpar, self.rng_state, self.q_meas, self.err_norm,
            )  # fmt: skip
        else:
            u = self._draw(scenes, 1)[0]
            self._measure(scenes, u)

    def _option(self, options: dict, key: str, default: np.ndarray) -> np.ndarray:
        if key not in options:
            return default
        raw = np.asarray(options[key])
        if raw.dtype.kind not in "iuf":
            raise ValueError(f"reset option {key!r} must be real numbers, got {options[key]!r}")
        val = raw.astype(float)
        if val.shape != default.shape or not np.isfinite(val).all():
            raise ValueError(
                f"reset option {key!r} must be finite with shape {default.shape}, got "
                f"{val.tolist()!r}"
            )
        if np.abs(val).max(initial=0.0) > MAX_COORDINATE:
            raise ValueError(
                f"reset option {key!r} has a coordinate beyond +-{MAX_COORDINATE:g} "
                f"(m or m/s): {val.tolist()!r}; distances would overflow"
            )
        return val.copy()

    # ------------------------------------------------------------------ step
    def detected(self) -> np.ndarray:
        """(B, N) bool: agent i detects j when their true distance is ≤ R_i."""
        dist = np.linalg.norm(self.q[:, 0] - self.q[:, 1], axis=-1)
        return dist[:, None] <= self.R[None, :]

    def _controller_params(self):
        """(mode, shielded, r, h, K^a) of a built-in controller, or None for another one."""
        c = self.controller
        if isinstance(c, DampedController) and np.array_equal(c.k, self.k):
            return 0, np.zeros(N_AGENTS, np.bool_), 1.0, np.ones(N_AGENTS), np.zeros(N_AGENTS)
        kernel_params = getattr(c, "kernel_params", None)
        return None if kernel_params is None else kernel_params(self)

    def step(self, actions: np.ndarray) -> StepOutput:
        """Advance every scene one policy step under ``actions`` (B, N, n) in [-1, 1].

        The caller validates the actions (finite, right shape); this method assumes them.
        """
        ctrl = self._controller_params() if (self._terms is not None and self.use_kernels) else None
        if ctrl is None:
            return self._step_numpy(actions)
        mode, shielded, r_law, h_law, ka = ctrl
        cfg = self.config
        types, coef, kdel, fpar = self._terms
        K.step_kernel(
            self.q, self.v, self.goal, self.hist, self.ptr, self.q_meas, self.err_norm, self.t,
            self.min_dist, self.rng_state, np.ascontiguousarray(actions, dtype=np.float64),
            self.mu_bar, self.k, self.R, self._bound, types, coef, kdel, fpar,
            mode, shielded, r_law, h_law, ka,
            self.substeps, self.h, self.r_star, self.r, cfg.goal_tolerance, cfg.speed_tolerance,
            cfg.terminate_on_success, cfg.max_cycles, self._w,
            self._out_obs, self._out_reward, self._out_term, self._out_trunc, self._out_info,
            self.diagnostics, self._sc_vec, self._sc_agent, parallel=self.B >= 64,
        )  # fmt: skip
        self.ptr = (self.ptr + self.substeps) % self.H
        return self._outputs()

    def _step_numpy(self, actions: np.ndarray) -> StepOutput:
        """The NumPy path of :meth:`step`: the user-defined sensing models and controller run
        through their Python protocols at every substep; the objective map, the integrator,
        rewards, infos and observations are the compiled core's own (``kernels.*_rows``)."""
        cfg = self.config
        B, S, h = self.B, self.substeps, self.h
        actions = np.ascontiguousarray(actions, dtype=np.float64)
        u_o = np.empty((B, N_AGENTS, self.n))
        goal_before = np.empty((B, N_AGENTS))
        K.begin_rows(self.q, self.goal, actions, self.mu_bar, u_o, goal_before)
        U = self._draw(range(B), S)
        step_min = np.full(B, 1e300)
        active = np.zeros((B, N_AGENTS))
        avoid = np.zeros((B, N_AGENTS))
        conflict = np.zeros((B, N_AGENTS))
        exceeded = np.zeros((B, N_AGENTS))
        interior = np.empty(B)
        self.diagnostics[:] = 0.0
        detected = self.detected()
        for s in range(S):
            q_hat_rel = self.q - self.q_meas
            u, frac, conf = self.controller(u_o, self.q, self.v, q_hat_rel, detected)
            u = np.ascontiguousarray(u, dtype=np.float64)
            p0 = np.ascontiguousarray(self.q[:, 0] - self.q[:, 1])
            w0 = np.ascontiguousarray(self.v[:, 0] - self.v[:, 1])
            a0 = np.ascontiguousarray(u[:, 0] - u[:, 1])
            self.ptr = (self.ptr + 1) % self.H
            K.advance_rows(self.q, self.v, u, self.hist, self.ptr, h)
            self._measure(slice(None), U[s])
            K.check_rows(self.q, self.v, self.q_meas, self._bound, exceeded, self.diagnostics)
            dist = np.linalg.norm(self.q[:, 0] - self.q[:, 1], axis=-1)
            detected = dist[:, None] <= self.R[None, :]
            K.hold_min_rows(p0, w0, a0, h, interior)
            np.minimum(step_min, np.minimum(dist, interior), out=step_min)
            active += frac > 0
            np.maximum(avoid, np.minimum(frac, 1.0), out=avoid)
            conflict = np.maximum(conflict, conf)
        K.diag_roots_rows(self.diagnostics)
        K.finish_rows(
            self.q, self.v, self.goal, self.q_meas, self.err_norm, self.t, self.min_dist,
            actions, self.R, step_min, active, avoid, conflict, exceeded, goal_before, S,
            self.r_star, self.r, cfg.goal_tolerance, cfg.speed_tolerance,
            cfg.terminate_on_success, cfg.max_cycles, self._w,
            self._out_obs, self._out_reward, self._out_term, self._out_trunc, self._out_info,
        )  # fmt: skip
        return self._outputs()

    def _outputs(self) -> StepOutput:
        """Copies of the step's output buffers (the next step overwrites them).

        Raises ``FloatingPointError`` if the state is no longer finite (it cannot become so
        from validated inputs; a user-defined sensing model or controller can make it so),
        and warns once per core when a measurement exceeded its declared bound Δ_i."""
        if not (np.isfinite(self.q).all() and np.isfinite(self.v).all()):
            bad = np.flatnonzero(~(np.isfinite(self.q).all(axis=(1, 2))
                                   & np.isfinite(self.v).all(axis=(1, 2))))  # fmt: skip
            raise FloatingPointError(
                f"the state of scene(s) {bad[:8].tolist()} is not finite after the step: a "
                "sensing model or controller returned NaN/inf or an overflowing value"
            )
        info_arr = self._out_info.copy()
        col = K.INFO_COLUMNS.index("sensing_bound_exceeded")
        if not self._warned_bound and info_arr[:, :, col].any():
            self._warned_bound = True
            b, i = np.argwhere(info_arr[:, :, col] > 0)[0]
            warnings.warn(
                f"scene {b}: agent_{i}'s measurement error {self.diagnostics[b, i, 0]:.6g} m "
                f"exceeded its declared bound Delta_{i} = {self.delta[i]:.6g} m; Theorem 4.1's "
                "guarantee is void where info['sensing_bound_exceeded'] = 1 (warned once)",
                RuntimeWarning,
                stacklevel=4,
            )
        info = {k: info_arr[:, :, c] for c, k in enumerate(K.INFO_COLUMNS)}
        return StepOutput(
            self._out_obs.copy(), self._out_reward.copy(), self._out_term.copy(),
            self._out_trunc.copy(), info,
        )  # fmt: skip

    # ------------------------------------------------------------------ views
    def reset_info(self) -> dict[str, np.ndarray]:
        """Info arrays for freshly reset scenes: same keys and shapes as :meth:`step`'s."""
        dist = np.linalg.norm(self.q[:, 0] - self.q[:, 1], axis=-1)
        zeros = np.zeros((self.B, N_AGENTS))
        goal = np.linalg.norm(self.goal - self.q, axis=-1)
        at_goal = (goal <= self.config.goal_tolerance) & (
            np.linalg.norm(self.v, axis=-1) <= self.config.speed_tolerance
        )
        return {
            "distance": np.repeat(dist[:, None], N_AGENTS, axis=1),
            "min_distance": np.repeat(self.min_dist[:, None], N_AGENTS, axis=1),
            "measured_distance": np.linalg.norm(self.q - self.q_meas, axis=-1),
            "collision": zeros.copy(),
            "cost": zeros.copy(),
            "detected": self.detected().astype(float),
            "at_goal": at_goal.astype(float),
            "success": zeros.copy(),
            "sensing_bound_exceeded": (~(self.err_norm <= self._bound[None, :])).astype(float),
            "shield_active": zeros.copy(),
            "avoidance": zeros.copy(),
            "in_conflict": zeros.copy(),
        }

    def observations(self) -> np.ndarray:
        """(B, N, obs_dim) float32; the layout is documented on the PettingZoo env."""
        obs = np.empty((self.B, N_AGENTS, obs_dim(self.n)), dtype=np.float32)
        K.observations_rows(self.q, self.v, self.goal, self.q_meas, self.R, obs)
        return obs

    def obs_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Low/high of one agent's observation: every reachable observation lies inside.

        Positions relative to the goal stay within the start-goal span plus the distance an
        agent can cover at speed η in ``max_cycles`` steps; measured relative positions
        (only reported within R_i) within R_i + Δ_i; speeds within η_i (Lemma 3.1; the
        discrete bound holds because k_i h ≤ 1). 1% slack absorbs float32 rounding.
        """
        cfg, n = self.config, self.n
        span = 2 * max(cfg.arena, 8.0) * np.sqrt(n)
        travel = float(self.eta.max()) * cfg.dt * cfg.max_cycles
        high = np.empty(obs_dim(n), dtype=np.float32)
        high[0:n] = 1.01 * (span + travel)
        high[n : 2 * n] = 1.01 * float(self.eta.max())
        high[2 * n : 3 * n] = 1.01 * float(np.max(self.R + self.delta))
        high[3 * n :] = 1.0
        low = -high
        low[3 * n :] = 0.0
        return low, high

    def state(self) -> np.ndarray:
        """(B, N*3n) float32: per agent in order its position, velocity and goal."""
        s = np.concatenate([self.q, self.v, self.goal], axis=-1)
        return s.reshape(self.B, -1).astype(np.float32)
