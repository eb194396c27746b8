"""The batched core: B scenes of N agents (two by default: the paper's system), stepped
together.

Every front (the PettingZoo env, the SB3 VecEnv) is a thin view of this class; the physics,
the sensing and the per-substep controller exist here only.

State arrays have the scene axis first: ``q, v, goal`` are (B, N, n). Per policy step
(``dt``), for each of ``substeps`` physics substeps of ``h = dt/substeps``:

1. the controller (:mod:`colav_env.controller`) maps (u^o, q̇_i, q_i − q̂_j and detected
   for each neighbour j) to u_i, using the measurements taken at the start of the substep;
2. the exact zero-order-hold step integrates eq. (1);
3. positions enter the delay history and each agent takes a fresh measurement
   ``q̂_j = q_j + d_ij`` of every neighbour from its sensing model;
4. the monitor checks the errors against their bounds and finds the exact smallest distance
   of every pair over the hold.

Randomness: scene b owns a xoshiro256** stream (``rng_state[b]``, seeded from
``numpy.random.SeedSequence``); scenario draws and sensing noise for that scene come from it
alone, so a scene's trajectory does not depend on how many other scenes run beside it.

Execution: the whole policy step is one compiled kernel (:mod:`colav_env.step`), parallel
over scenes for large batches, with the controller inlined. A user-defined (Python) sensing
model runs the same compiled pieces with its ``error`` called in Python in between; both
consume the same random numbers in the same order and agree to rounding (tested).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from colav_env.compile_notice import notice
from colav_env.config import EnvConfig
from colav_env.controller import Controller, damped_controller
from colav_env.random_scene import reset_random_kernel
from colav_env.rng import draw_uniforms, seed_states
from colav_env.scenarios import RandomCrossing, ScenarioContext, circle_points, circle_radius
from colav_env.sensing import NotCompilable, SensingContext, compile_sensing, pack_terms
from colav_env.sensing_terms import measure_kernel
from colav_env.step import (
    BASE_INFO,
    BOUND_RTOL,
    DIAG_COLUMNS,
    N_BASE,
    OBSTACLE_INFO,
    Control,
    Out,
    Params,
    Sensing,
    State,
    begin_rows,
    finish_rows,
    kernels_for,
    monitor_rows,
    observations_rows,
    reset_info_rows,
    scratch,
)
from colav_env.topology import Topology, topology

__all__ = ["BatchedCore", "StepOutput", "obs_dim", "MAX_COORDINATE"]

#: largest |coordinate| a fixed start may have [m, m/s]: squares of distances stay finite
MAX_COORDINATE = 1e9
#: from this many scenes on, a step runs over numba's thread pool
PARALLEL_FROM = 64
#: rounds of redrawing a random scenario's scenes whose starts or goals hit an obstacle
_OBSTACLE_REDRAWS = 200


def obs_dim(n: int, n_agents: int, k_obs: int = 1, agent_id: bool = True, k_obst: int = 0) -> int:
    """Observation length for n DOF: goal-relative position and velocity (n each), the
    measured relative positions of the K = ``k_obs`` nearest detected other agents (n each)
    and their K detection flags, with ``agent_id`` an N-way agent one-hot, and the K_o =
    ``k_obst`` nearest detected obstacles' measured relative centres (n each), radii and
    flags."""
    return 2 * n + k_obs * (n + 1) + (n_agents if agent_id else 0) + k_obst * (n + 2)


@dataclass
class StepOutput:
    """Arrays produced by one policy step over all scenes (see :meth:`BatchedCore.step`)."""

    obs: np.ndarray  # (B, N, obs_dim) float32
    reward: np.ndarray  # (B, N) float
    terminated: np.ndarray  # (B,) bool
    truncated: np.ndarray  # (B,) bool
    info: dict[str, np.ndarray]  # each (B, N) float


class BatchedCore:
    """B scenes of the N-agent system.

    :param config: the environment configuration
    :param n_scenes: B
    :param controller: the per-substep :class:`colav_env.controller.Controller`; ``None``
        for the env's own (the damped objective)
    """

    def __init__(
        self, config: EnvConfig, n_scenes: int = 1, controller: Controller | None = None
    ) -> None:
        if not (isinstance(n_scenes, (int, np.integer)) and n_scenes >= 1):
            raise ValueError(f"n_scenes must be an int >= 1, got {n_scenes!r}")
        self.config = config
        self.B = B = int(n_scenes)
        self.N = N = config.n_agents
        self.n = n = config.n_dof
        #: the static obstacles (:class:`colav_env.topology.Obstacle`) and their number K
        self.obstacles = config.all_obstacles
        #: the scenario (:class:`colav_env.scenarios.Scenario`)
        self.scene = config.scene
        self.K = K = len(self.obstacles)
        #: the neighbour table (:class:`colav_env.topology.Topology`), built once
        self.topology: Topology = topology(N, self.obstacles, n)
        self.M = M = N - 1 + K  # neighbour slots per agent: the other agents, the obstacles
        self.k_obs = config.obs_neighbours
        self.k_obst = config.obs_obstacles
        self.agent_id = config.agent_id
        self.obs_dim = obs_dim(n, N, self.k_obs, self.agent_id, self.k_obst)
        #: the zero-order hold (physics substep) dt / substeps [s]
        self.hold = config.hold
        self.substeps = config.substeps
        agents = config.agents
        self.mu_bar = np.array([a.mu_bar for a in agents])
        self.k = np.array([a.k for a in agents])
        self.eta = np.array([a.eta for a in agents])
        self.R = np.array([a.R for a in agents])
        self.delta = np.array(config.delta)
        self.models = [a.sensing for a in agents]
        self.n_uniform = [m.n_uniform(n) for m in self.models]
        self.H = 1 + max(m.history_substeps(self.hold) for m in self.models)
        self.r_star = config.r_star

        self.q = np.zeros((B, N, n))
        self.v = np.zeros((B, N, n))
        self.goal = np.zeros((B, N, n))
        self.hist = np.zeros((B, self.H, N, n))  # scene-major: contiguous per scene
        self.ptr = 0
        #: agent i's measurement of the entity in its m-th neighbour slot (B, N, M, n)
        #: (:attr:`topology`)
        self.q_meas = np.zeros((B, N, M, n))
        self.err_norm = np.zeros((B, N, M))  # ‖d_ij‖ of the latest measurements
        self.t = np.zeros(B, dtype=np.int64)  # policy steps since reset
        #: each agent's exact smallest distance to any other agent this episode (B, N)
        self.min_dist = np.full((B, N), np.finfo(float).max)  # finite (the kernels assume it)
        #: and to any obstacle's surface (B, N); 1e300 without obstacles
        self.min_obs = np.full((B, N), 1e300)
        self.rng_state = seed_states([None] * B)
        try:
            progs = [compile_sensing(m, n, self.hold) for m in self.models]
            self._terms = pack_terms(progs, n)
        except NotCompilable:
            self._terms = None  # a user-defined model: its error runs in Python
        #: run the built-in models' compiled measurement (False: their Python ``error``)
        self.use_kernels = True
        #: (B, N, len(step.DIAG_COLUMNS)) per-agent diagnostics of the last step, from the
        #: kernel itself (:data:`colav_env.step.DIAG_COLUMNS`): the largest measurement
        #: error, speed, applied control and measured distance over its substeps
        self.diagnostics = np.zeros((B, N, len(DIAG_COLUMNS)))
        #: declared Δ_i with the run-time check's tolerance (``step.BOUND_RTOL``)
        self._bound = self.delta * (1.0 + BOUND_RTOL)
        #: the kernels' sensing record (a Python model's terms are empty: its error runs in
        #: Python, between the compiled pieces)
        terms = pack_terms([[]] * N, n) if self._terms is None else self._terms
        self._sens = Sensing(*terms, self._bound)
        self._warned_bound = False
        self._entry = None  # (kernel, its compiled entry point for this core's argument types)
        w = config.reward
        self._w = np.array([w.progress, w.success, w.collision, w.effort, w.time])
        self.use_controller(controller)

    # ------------------------------------------------------------------ the controller
    def use_controller(self, controller: Controller | None) -> None:
        """Run ``controller`` at every substep from the next step on (``None``: the env's
        own damped objective). Its infos, ``cost`` radius, start clearance and regions
        become the core's (:attr:`info_keys`, :attr:`r`, :attr:`start_clearance`)."""
        if controller is None:
            controller = damped_controller(self.k)
        if not isinstance(controller, Controller):
            raise TypeError(f"expected a colav_env.controller.Controller, got {controller!r}")
        if controller.params.shape[0] != self.N:
            raise ValueError(
                f"controller {controller.name!r} has parameters for "
                f"{controller.params.shape[0]} agents, the env has {self.N}"
            )
        kernels = kernels_for(controller.control)  # compiles (or loads) before any change
        self.controller = controller
        self._kernels = kernels
        B, N, n, C = self.B, self.N, self.n, len(controller.info_keys)
        cfg = self.config
        self._ctl = Control(controller.params, controller.reduce_array)
        self._par = Params(
            self.mu_bar, self.R, self._w, int(self.substeps), float(self.hold), float(self.r_star),
            float(self.r), float(cfg.goal_tolerance), float(cfg.speed_tolerance),
            bool(cfg.terminate_on_success), int(cfg.max_cycles), int(self.k_obs),
            bool(self.agent_id), int(self.k_obst),
        )  # fmt: skip
        self._out = Out(
            np.zeros((B, N, self.obs_dim), dtype=np.float32), np.zeros((B, N)),
            np.zeros(B, dtype=np.bool_), np.zeros(B, dtype=np.bool_),
            np.zeros((B, N, N_BASE + C)), self.diagnostics,
        )  # fmt: skip
        self._sc = scratch(B, N, n, C, controller.memory, self.M)
        keys = BASE_INFO + (OBSTACLE_INFO if self.K else ())
        cols = list(range(len(keys))) if self.K else list(range(len(BASE_INFO)))
        cols += [N_BASE + c for c in range(C)]
        self._info_columns = tuple(zip(keys + controller.info_keys, cols, strict=True))

    @property
    def info_keys(self) -> tuple[str, ...]:
        """The info keys of every step: :data:`colav_env.step.BASE_INFO`, with obstacles
        :data:`colav_env.step.OBSTACLE_INFO`, and the controller's."""
        return tuple(k for k, _ in self._info_columns)

    @property
    def r(self) -> float:
        """Radius [m] of the ``cost`` signal: the controller's (a shield's avoidance radius)
        or the config's ``r``."""
        c = self.controller.cost_radius
        return self.config.r if c is None else c

    @property
    def start_clearance(self) -> float | None:
        """Starts must be farther apart than this [m] (a shield's max r̄_i), or ``None``."""
        return self.controller.start_clearance

    # ------------------------------------------------------------------ measurement
    def _measure(self, idx, uniforms: np.ndarray) -> None:
        """Fresh measurements for scenes ``idx`` from ``uniforms`` (len(idx), M sum
        n_uniform), drawn in the order of the compiled path: agent, neighbour, term."""
        q, v = self.q[idx], self.v[idx]
        hist_ptr = self.ptr
        off = 0
        others, N = self.topology.others, self.N
        for i, model in enumerate(self.models):
            k_u = self.n_uniform[i]
            for m in range(self.M):
                j = int(others[i, m])
                if j < N:
                    q_j, v_j = q[:, j], v[:, j]
                    past = lambda k, j=j: self.hist[idx, (hist_ptr - k) % self.H, j]  # noqa: E731
                else:  # an obstacle: its centre, at rest, at every past instant too
                    q_j = np.broadcast_to(self.topology.centres[j - N], q[:, i].shape).copy()
                    v_j = np.zeros_like(q_j)
                    past = lambda k, q_j=q_j: q_j.copy()  # noqa: E731
                ctx = SensingContext(
                    q_self=q[:, i],
                    v_self=v[:, i],
                    q_other=q_j,
                    v_other=v_j,
                    past_other=past,
                    uniform=uniforms[:, off : off + k_u],
                    h=self.hold,
                )
                off += k_u
                d = np.asarray(model.error(ctx), dtype=float)
                if d.shape != q_j.shape:
                    raise ValueError(
                        f"sensing model of agent_{i} returned shape {d.shape}, expected {q_j.shape}"
                    )
                self.q_meas[idx, i, m] = q_j + d
                self.err_norm[idx, i, m] = np.linalg.norm(d, axis=-1)

    def _draw(self, scenes: Sequence[int], rows: int) -> np.ndarray:
        """U[0,1) draws (rows, len(scenes), K) from each scene's own stream."""
        return draw_uniforms(self.rng_state, np.asarray(scenes), rows, self.M * sum(self.n_uniform))

    # ------------------------------------------------------------------ reset
    def seed(self, seeds: Sequence[int | None]) -> None:
        """Seed scene b's stream from ``SeedSequence(seeds[b])`` (``None``: fresh entropy)."""
        if len(seeds) != self.B:
            raise ValueError(f"need {self.B} seeds, got {len(seeds)}")
        self.rng_state = seed_states(list(seeds))

    def seed_scene(self, b: int, seed: int | None) -> None:
        """Seed scene b's stream alone."""
        self.rng_state[b] = seed_states([seed])[0]

    def _draw_random_scenarios(self, scenes: np.ndarray, q: np.ndarray, goal: np.ndarray):
        """Starts and goals whose straight paths cross at a common point (so they interact),
        into rows ``scenes`` of ``q`` and ``goal``; see
        :func:`colav_env.scenarios.reset_random_kernel`.
        """
        L = self.config.arena
        clearance = self._start_clearance()
        todo = np.asarray(scenes, dtype=np.int64)
        for _ in range(_OBSTACLE_REDRAWS if self.K else 1):
            failed = reset_random_kernel(todo, self.rng_state, L, clearance, q, goal, 12_800)
            if failed >= 0:
                raise RuntimeError(
                    f"could not draw a random scenario with starts and goals {clearance} m "
                    f"apart in an arena of half-width {L} m; enlarge `arena` or lower "
                    "`start_min_distance`"
                )
            if not self.K:
                return
            # with obstacles: redraw, from the same streams, the scenes whose starts lie
            # within the start clearance of an obstacle's surface or whose goals within r
            bad = [b for b in todo if self._obstacle_problem(q[b], goal[b]) is not None]
            if not bad:
                return
            todo = np.asarray(bad, dtype=np.int64)
        raise RuntimeError(
            f"could not draw a random scenario clear of the {self.K} obstacles in "
            f"{_OBSTACLE_REDRAWS} rounds (scene {int(todo[0])}: "
            f"{self._obstacle_problem(q[todo[0]], goal[todo[0]])}); enlarge `arena`"
        )

    def _obstacle_problem(self, q0: np.ndarray, g0: np.ndarray) -> str | None:
        """Why starts q0 or goals g0 (N, n) are too close to an obstacle, or ``None``: a
        start's distance to a surface must exceed the start clearance (a shield's max r̄_i,
        at least r*), a goal's the ``cost`` radius r (else no agent could arrive safely)."""
        if not self.K:
            return None
        c = self.topology.centres[: self.K]
        rho = np.array([o.radius for o in self.obstacles])
        for what, pts, need in (("start", q0, self._obstacle_clearance()), ("goal", g0, self.r)):
            gap = np.linalg.norm(pts[:, None] - c[None], axis=-1) - rho[None]  # (N, K)
            i, o = np.unravel_index(int(np.argmin(gap)), gap.shape)
            if not gap[i, o] > need:
                return (
                    f"agent_{i}'s {what} {np.round(pts[i], 4).tolist()} is {gap[i, o]:.4g} m from "
                    f"obstacle {o}'s surface (centre {list(self.obstacles[o].centre)}, radius "
                    f"{rho[o]:g} m); it must be > {need:.4g} m"
                    + (
                        f" (the start clearance of the {self.controller.name!r} controller: "
                        "the law's max r_bar_i, the crowd rule's braking tubes)"
                        if what == "start" and self.start_clearance is not None
                        else ""
                    )  # fmt: skip
                )
        return None

    def _obstacle_clearance(self) -> float:
        """A start's distance to an obstacle's surface must exceed this [m]: the
        controller's start clearance (a shield's max r̄_i) or r*."""
        return self.r_star if self.start_clearance is None else self.start_clearance

    def _start_clearance(self) -> float:
        c = self.config.start_min_distance
        return c if self.start_clearance is None else max(c, self.start_clearance)

    def scenario_context(self) -> ScenarioContext:
        """What the scenario knows of this env (:class:`colav_env.scenarios.ScenarioContext`)."""
        cfg = self.config
        return ScenarioContext(self.N, self.n, cfg.arena, self._start_clearance(),
                               self._obstacle_clearance(), self.obstacles, cfg)  # fmt: skip

    def circle_radius(self) -> float:
        """Radius [m] of the circle scenarios: ``config.arena``, or more so that neighbours
        on the circle (chord 2ρ sin(π/N)) start 10% farther apart than the start clearance."""
        return circle_radius(self.scenario_context())

    def scene_extent(self) -> float:
        """Half-width [m] of the cube holding every start and goal of the scenario."""
        return float(self.scene.extent(self.scenario_context()))

    def _scene_start(self, b: int) -> tuple[np.ndarray, np.ndarray]:
        """Scene b's starts and goals from the scenario, every draw from the scene's own
        stream: the circle formations' phase is one U[0, 1) draw; another scenario gets a
        ``numpy.random.Generator`` seeded from two."""
        ctx = self.scenario_context()
        scene, name = self.scene, self.scene.name
        if getattr(scene, "_phase_draw", False):
            u = float(draw_uniforms(self.rng_state, np.array([b]), 1, 1)[0, 0, 0])
            return circle_points(ctx, u)
        if getattr(scene, "_no_draw", False):  # a fixed scene (the paper's) draws nothing
            out = scene.reset(ctx, None)
        else:
            words = draw_uniforms(self.rng_state, np.array([b]), 1, 2)[0, 0]
            out = scene.reset(ctx, np.random.default_rng([int(w * 2.0**53) for w in words]))
        if not (isinstance(out, tuple) and len(out) == 2):
            raise ValueError(
                f"scenario {name!r}: reset must return (starts, goals), got {type(out).__name__}"
            )
        shaped = []
        for what, raw in zip(("starts", "goals"), out, strict=True):
            arr = np.asarray(raw)
            if arr.dtype.kind not in "iuf" or arr.shape != (self.N, self.n):
                raise ValueError(
                    f"scenario {name!r}: reset's {what} must be real numbers of shape "
                    f"({self.N}, {self.n}), got {arr.dtype} {arr.shape}"
                )
            arr = arr.astype(float)
            if not np.isfinite(arr).all():
                raise ValueError(
                    f"scenario {name!r}: reset's {what} are not finite: {arr.tolist()}"
                )
            reach = self.scene_extent()
            if np.abs(arr).max() > reach:
                raise ValueError(
                    f"scenario {name!r}: reset's {what} leave its extent +-{reach:g} m "
                    f"(Scenario.extent): {arr.tolist()}"
                )
            shaped.append(arr)
        return shaped[0], shaped[1]

    def _check_start(self, q0: np.ndarray, v0: np.ndarray, g0: np.ndarray, what: str) -> None:
        iu, ju = np.triu_indices(self.N, 1)
        pair = np.linalg.norm(q0[iu] - q0[ju], axis=-1)
        worst = int(np.argmin(pair))
        dist, i, j = float(pair[worst]), int(iu[worst]), int(ju[worst])
        which = f"agents {i} and {j}: " if self.N > 2 else ""
        clear = self.start_clearance
        if clear is not None and not dist > clear:
            raise ValueError(
                f"{what}: {which}initial distance {dist:.4g} m is inside the conflict region; "
                f"Theorem 4.1 needs it > max r_bar_i = {clear:.4g} m"
            )
        if not dist > self.r_star:
            raise ValueError(
                f"{what}: {which}initial distance {dist:.4g} m <= r_star = {self.r_star}"
            )
        problem = self._obstacle_problem(q0, g0)
        if problem is not None:
            raise ValueError(f"{what}: {problem}")
        speed = np.linalg.norm(v0, axis=-1)
        for i in range(self.N):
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
        random = isinstance(self.scene, RandomCrossing)
        if random and not fixed:  # the common case, vectorized
            self._draw_random_scenarios(idx, self.q, self.goal)
            self.v[idx] = 0.0
        else:  # build and check every start first, so a bad one changes nothing
            saved_rng = self.rng_state[idx].copy()
            q_new, g_new = self.q.copy(), self.goal.copy()
            try:
                if random:
                    self._draw_random_scenarios(idx, q_new, g_new)
                staged = []
                for b in scenes:
                    if random:
                        q0, g0 = q_new[b].copy(), g_new[b].copy()
                    else:
                        q0, g0 = self._scene_start(b)
                    v0 = np.zeros((self.N, n))
                    if fixed:
                        q0 = self._option(options, "q", q0)
                        v0 = self._option(options, "v", v0)
                        g0 = self._option(options, "goal", g0)
                    what = "reset options" if fixed else f"scenario {self.scene.name!r}"
                    self._check_start(q0, v0, g0, what)
                    staged.append((b, q0, v0, g0))
            except ValueError:
                self.rng_state[idx] = saved_rng
                raise
            for b, q0, v0, g0 in staged:
                self.q[b], self.v[b], self.goal[b] = q0, v0, g0
        self.hist[idx] = self.q[idx][:, None]  # at rest at the start before t = 0
        self._sc.sv[idx, :, len(self.controller.info_keys) :] = 0.0  # the controller's memory
        self.t[idx] = 0
        qi = self.q[idx]
        gap = np.linalg.norm(qi[:, :, None] - qi[:, None], axis=-1)  # (len, N, N)
        gap[:, np.arange(self.N), np.arange(self.N)] = np.finfo(float).max
        self.min_dist[idx] = gap.min(axis=-1)
        self.min_obs[idx] = 1e300
        if self.K:
            c = self.topology.centres[: self.K]
            rho = np.array([o.radius for o in self.obstacles])
            surf = np.linalg.norm(qi[:, :, None] - c[None, None], axis=-1) - rho  # (len, N, K)
            self.min_obs[idx] = surf.min(axis=-1)
        if self._terms is not None and self.use_kernels:
            types, coef, kdel, fpar = self._terms
            args = (
                np.asarray(scenes, dtype=np.int64), self.q, self.v, self.hist, self.ptr, types,
                coef, kdel, fpar, self.rng_state, self.q_meas, self.err_norm,
                self.topology.others, self.topology.centres,
            )  # fmt: skip
            if measure_kernel.signatures:
                measure_kernel(*args)
            else:
                with notice("measure_kernel", "the measurement kernel"):
                    measure_kernel(*args)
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
    @property
    def scene_min_distance(self) -> np.ndarray:
        """(B,) the exact smallest distance between any two agents of each scene this
        episode [m] (the minimum of :attr:`min_dist` over its agents)."""
        return self.min_dist.min(axis=1)

    def neighbours(self) -> np.ndarray:
        """(N, M) int: the entity in each neighbour slot (the layout of :attr:`q_meas`): an
        agent's index, or N + o for obstacle o (:attr:`topology`)."""
        return np.array(self.topology.others[:, : self.M])

    def entity_positions(self) -> np.ndarray:
        """(B, N + K, n): every agent's position, then every obstacle's centre."""
        c = np.broadcast_to(self.topology.centres[: self.K], (self.B, self.K, self.n))
        return np.concatenate([self.q, c], axis=1)

    def slot_distances(self) -> np.ndarray:
        """(B, N, M) each agent's true distance to the entity in each of its slots (an
        obstacle's: to its surface)."""
        pos = self.entity_positions()[:, self.neighbours()]  # (B, N, M, n)
        return np.linalg.norm(self.q[:, :, None] - pos, axis=-1) - self.topology.radius[:, : self.M]

    def detected(self) -> np.ndarray:
        """(B, N, M) bool: agent i detects the entity in its m-th slot when their true
        distance (an obstacle's: to its surface) is ≤ R_i."""
        return self.slot_distances() <= self.R[None, :, None]

    def _state(self) -> State:
        return State(self.q, self.v, self.goal, self.hist, self.q_meas, self.err_norm, self.t,
                     self.min_dist, self.rng_state, self.min_obs)  # fmt: skip

    def step(self, actions: np.ndarray) -> StepOutput:
        """Advance every scene one policy step under ``actions`` (B, N, n) in [-1, 1].

        The caller validates the actions (finite, right shape); this method assumes them.
        """
        self._advance(actions)
        return self._outputs()

    def step_arrays(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`step` without the info dict: ``(obs, reward, terminated, truncated,
        info)``, ``info`` the (B, N, C) array whose columns :attr:`info_columns` names (the
        PettingZoo env reads its per-agent floats from it in one call)."""
        self._advance(actions)
        return self._checked_outputs()

    def _advance(self, actions: np.ndarray) -> None:
        actions = np.ascontiguousarray(actions, dtype=np.float64)
        if actions.shape != (self.B, self.N, self.n):
            raise ValueError(
                f"actions must have shape (B, N, n) = {(self.B, self.N, self.n)}, "
                f"got {actions.shape}"
            )
        st, sens = self._state(), self._sens
        if self._terms is not None and self.use_kernels:
            kernel = self._kernels.parallel if self.B >= PARALLEL_FROM else self._kernels.serial
            args = (st, self.ptr, actions, sens, self._par, self._ctl, self._out, self._sc,
                    self.topology)  # fmt: skip
            if self._entry is not None and self._entry[0] is kernel:
                self._entry[1](*args)
            else:
                if kernel.signatures:  # compiled or loaded in this process already
                    kernel(*args)
                else:
                    kind = "parallel" if kernel is self._kernels.parallel else "serial"
                    with notice(f"{self._kernels.tag}:{kind}",
                                f"the {kind} step kernel with the {self.controller.name!r} "
                                "controller"):  # fmt: skip
                        kernel(*args)
                # Later steps call the compiled function for these argument types directly:
                # the dispatcher's typing of the nine records costs ~10 us per call, as much
                # as the two-agent step itself. The types cannot change: the records are this
                # core's own buffers and ``actions`` is checked above.
                sig = tuple(kernel.typeof_pyval(x) for x in args)
                self._entry = (kernel, kernel.overloads[sig].entry_point)
            self.ptr = (self.ptr + self.substeps) % self.H
            return
        # a sensing model in Python: the same pieces, its measurement taken in between
        topo = self.topology
        begin_rows(st, actions, self._par, self._ctl, self._out, self._sc, topo)
        U = self._draw(range(self.B), self.substeps)
        for s in range(self.substeps):
            self.ptr = (self.ptr + 1) % self.H
            self._kernels.control_rows(self.ptr, st, self._par, self._ctl, self._out, self._sc,
                                       topo)  # fmt: skip
            self._measure(slice(None), U[s])
            monitor_rows(st, sens, self._par, self._out, self._sc, topo)
        finish_rows(st, actions, self._par, self._ctl, self._out, self._sc, topo)

    def _outputs(self) -> StepOutput:
        """Copies of the step's output buffers (the next step overwrites them), the infos as
        a dict of (B, N) views; checked as :meth:`_checked_outputs`."""
        obs, reward, terminated, truncated, info_arr = self._checked_outputs()
        info = {k: info_arr[:, :, c] for k, c in self._info_columns}
        return StepOutput(obs, reward, terminated, truncated, info)

    @property
    def info_columns(self) -> tuple[tuple[str, int], ...]:
        """(key, column) of every info in the arrays :meth:`step_arrays` returns."""
        return self._info_columns

    def _checked_outputs(self):
        """Copies of the step's output buffers, the infos as one (B, N, C) array.

        Raises ``FloatingPointError`` if the state is no longer finite (it cannot become so
        from validated inputs; a user-defined sensing model or controller can make it so),
        and warns once per core when a measurement exceeded its declared bound Δ_i."""
        # one sum per array first (NaN and inf propagate into it); only a non-finite sum,
        # which an overflowing but finite state can also give, takes the exact check
        if not math.isfinite(self.q.sum() + self.v.sum()) and not (
            np.isfinite(self.q).all() and np.isfinite(self.v).all()
        ):
            bad = np.flatnonzero(~(np.isfinite(self.q).all(axis=(1, 2))
                                   & np.isfinite(self.v).all(axis=(1, 2))))  # fmt: skip
            raise FloatingPointError(
                f"the state of scene(s) {bad[:8].tolist()} is not finite after the step: a "
                "sensing model or controller returned NaN/inf or an overflowing value"
            )
        out = self._out
        info_arr = out.info.copy()
        col = BASE_INFO.index("sensing_bound_exceeded")
        if not self._warned_bound and np.count_nonzero(info_arr[:, :, col]):
            self._warned_bound = True
            b, i = np.argwhere(info_arr[:, :, col] > 0)[0]
            err = self.diagnostics[b, i, 0]  # the step's largest; a NaN error shows as such
            err = err if err > self._bound[i] else self.err_norm[b, i]
            warnings.warn(
                f"scene {b}: agent_{i}'s measurement error {err:.6g} m "
                f"exceeded its declared bound Delta_{i} = {self.delta[i]:.6g} m; Theorem 4.1's "
                "guarantee is void where info['sensing_bound_exceeded'] = 1 (warned once)",
                RuntimeWarning,
                stacklevel=4,
            )
        return (
            out.obs.copy(),
            out.reward.copy(),
            out.terminated.copy(),
            out.truncated.copy(),
            info_arr,
        )

    # ------------------------------------------------------------------ views
    def reset_info(self) -> dict[str, np.ndarray]:
        """Info arrays for freshly reset scenes: same keys and shapes as :meth:`step`'s,
        written by the step's own info writer (:func:`colav_env.step.reset_info_rows`)."""
        info = np.empty(self._out.info.shape)
        reset_info_rows(self._state(), self._sens, self._par, self._ctl, self._sc, info,
                        self.topology)  # fmt: skip
        return {k: info[:, :, c] for k, c in self._info_columns}

    def observations(self) -> np.ndarray:
        """(B, N, obs_dim) float32; the layout is documented on the PettingZoo env."""
        obs = np.empty((self.B, self.N, self.obs_dim), dtype=np.float32)
        observations_rows(self.q, self.v, self.goal, self.q_meas, self.R, self.k_obs,
                          self.agent_id, obs, self.topology, self.k_obst)  # fmt: skip
        return obs

    def obs_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Low/high of one agent's observation: every reachable observation lies inside.

        Positions relative to the goal stay within the start-goal span plus the distance an
        agent can cover at speed η in ``max_cycles`` steps; measured relative positions
        (only reported within R_i) within R_i + Δ_i; speeds within η_i (Lemma 3.1; the
        discrete bound holds because k_i h ≤ 1). 1% slack absorbs float32 rounding.
        """
        cfg, n, K = self.config, self.n, self.k_obs
        reach = self.scene_extent()
        span = 2 * max(reach, 8.0) * np.sqrt(n)
        travel = float(self.eta.max()) * cfg.dt * cfg.max_cycles
        high = np.empty(self.obs_dim, dtype=np.float32)
        high[0:n] = 1.01 * (span + travel)
        high[n : 2 * n] = 1.01 * float(self.eta.max())
        flags = 2 * n + K * n
        high[2 * n : flags] = 1.01 * float(np.max(self.R + self.delta))
        high[flags:] = 1.0
        low = -high
        low[flags:] = 0.0
        if self.k_obst:  # measured centres within R_i + ρ + Δ_i, radii within the largest
            Ko, base = self.k_obst, self.obs_dim - self.k_obst * (n + 2)
            rho = max(o.radius for o in self.obstacles)
            high[base : base + Ko * n] = 1.01 * float(np.max(self.R + self.delta) + rho)
            low[base : base + Ko * n] = -high[base : base + Ko * n]
            high[base + Ko * n : base + Ko * (n + 1)] = 1.01 * rho
            low[base + Ko * n :] = 0.0
        return low, high

    def state(self) -> np.ndarray:
        """(B, N*3n) float32: per agent in order its position, velocity and goal."""
        s = np.concatenate([self.q, self.v, self.goal], axis=-1)
        return s.reshape(self.B, -1).astype(np.float32)
