"""Frozen, validated configuration of the colav environment.

Defaults are the paper's Sec. V example: μ = (50, 60) m/s², k = (6.25, 6.0) 1/s (so
μ̄ = (25, 30) m/s², η = (4, 5) m/s), R = 5.5 m, r* = 1 m, agent 1 seeing agent 2 0.3 s late,
agent 2 seeing agent 1 0.2 s late plus 0.5 m uniform noise minus ξ = (0.2, 0) m.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from colav_env import paper
from colav_env.scenarios import BUILTIN, Scenario, resolve
from colav_env.sensing import check_model, paper_sensing
from colav_env.topology import MAX_OBSTACLES, Obstacle, as_obstacles

__all__ = ["AgentConfig", "RewardConfig", "EnvConfig", "SCENARIOS", "MAX_AGENTS", "make_config"]

#: the built-in scenarios' names (``scenario=`` also takes a
#: :class:`colav_env.scenarios.Scenario`)
SCENARIOS = tuple(BUILTIN)
#: K, the neighbour slots of an observation, when N > 2 and none is given (N = 2 keeps one,
#: the paper's layout); fixed, so a shared policy trained at one N runs at any other
DEFAULT_OBS_NEIGHBOURS = 4
#: the random scenario's arena half-width at N = 2 [m]; for N > 2 the default grows as
#: √(N/2) so the starts keep their density
BASE_ARENA = 10.0
#: K_o, the obstacle slots of an observation when none is given: min(K, this)
DEFAULT_OBS_OBSTACLES = 4


#: the longest delay history (substeps) a sensing model may need; beyond it the substep is
#: absurdly short for the delay and the history would take gigabytes
MAX_HISTORY = 100_000


#: The most agents one scene may hold. A scene keeps every agent's measurement of every
#: other, (N, N − 1, n) numbers, and runs the all-pairs hold monitor each substep, so its
#: memory and its step time grow as N²: measured, one scene of N = 1024 agents takes 0.7 s
#: per policy step (10 substeps) on one core and 16 MiB per (N, N − 1, 2) array; N = 10⁵
#: would need 160 GB per array.
MAX_AGENTS = 1024


def _is_number(value: Any) -> bool:
    """A real number: an int, a float or a numpy integer/floating scalar (not a bool)."""
    if isinstance(value, (bool, np.bool_)):
        return False
    return isinstance(value, (int, float, np.integer, np.floating))


def _positive(name: str, value: Any, hint: str = "") -> None:
    if isinstance(value, (np.ndarray, list, tuple)):
        shape = np.shape(value) if isinstance(value, np.ndarray) else (len(value),)
        raise ValueError(
            f"{name} must be a single finite number > 0, got a sequence of shape {shape}: "
            f"{value!r}{hint}"
        )
    if not (_is_number(value) and math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")


def _check_n_agents(n: int, where: str) -> None:
    if n > MAX_AGENTS:
        raise ValueError(
            f"{where} = {n} exceeds MAX_AGENTS = {MAX_AGENTS} (colav_env.config): a scene's "
            f"memory and step time grow as N^2 (N(N - 1) measurements and the all-pairs "
            f"monitor every substep); run several scenes of at most {MAX_AGENTS} agents instead"
        )


@dataclass(frozen=True)
class AgentConfig:
    """One agent: double integrator (eq. 1) with ‖u‖ ≤ μ and velocity gain k (eq. 2).

    Give exactly one of ``k`` and ``eta``; the other follows from k = μ̄ / η (Lemma 3.1).

    :param mu: control bound μ_i [m/s²]
    :param k: velocity-damping gain k_i [1/s]
    :param eta: speed bound η_i [m/s]
    :param R: detection radius R_i [m]: agent i measures agent j only while their true
        distance is ≤ R_i
    :param sensing: the sensing model producing d_i (see :mod:`colav_env.sensing`);
        ``None`` takes the paper's model for this agent's index
    """

    mu: float = 50.0
    k: float | None = None
    eta: float | None = None
    R: float = 5.5
    sensing: Any = None

    def __post_init__(self) -> None:
        hint = (
            " (an AgentConfig is one agent: give make_config / colav_v0.parallel_env one "
            "value per agent, e.g. mu=(50, 60) or a 1-D array, or one AgentConfig per agent)"
        )
        _positive("mu", self.mu, hint)
        _positive("R", self.R, hint)
        if (self.k is None) == (self.eta is None):
            if self.k is None:
                raise ValueError("give exactly one of k and eta, got neither")
            _positive("k", self.k, hint)
            _positive("eta", self.eta, hint)
            if not math.isclose(self.k, self.mu / 2 / self.eta, rel_tol=1e-12):
                raise ValueError(
                    f"k = {self.k} and eta = {self.eta} disagree with k = mu/2/eta = "
                    f"{self.mu / 2 / self.eta}; give one of them"
                )
        if self.k is None:
            _positive("eta", self.eta, hint)
            object.__setattr__(self, "k", self.mu / 2 / self.eta)
        else:
            _positive("k", self.k, hint)
            object.__setattr__(self, "eta", self.mu / 2 / self.k)
        for name in ("mu", "k", "eta", "R"):  # numpy scalars stored as Python floats
            if isinstance(getattr(self, name), np.generic):
                object.__setattr__(self, name, float(getattr(self, name)))
        if self.sensing is not None:
            check_model(self.sensing)

    @property
    def mu_bar(self) -> float:
        """μ̄_i = μ_i / 2 [m/s²], the bound on u^o and on u^a."""
        return self.mu / 2


@dataclass(frozen=True)
class RewardConfig:
    """Per-agent reward weights (all >= 0; the sign is in the formula).

    r_i = progress·(‖g_i − q_i‖_before − ‖g_i − q_i‖_after) + success·[all at goal]
          − collision·[agent i in a collision] − effort·‖a_i‖² − time

    :param progress: per metre of progress toward the own goal
    :param success: bonus to every agent when all are at their goals (episode ends)
    :param collision: penalty to each agent in a collision (within r* of a neighbour; the
        episode ends for all)
    :param effort: penalty per unit of squared norm of the saturated action a/max(1, ‖a‖)
    :param time: penalty per policy step
    """

    progress: float = 1.0
    success: float = 10.0
    collision: float = 20.0
    effort: float = 0.0
    time: float = 0.0

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"RewardConfig.{f.name} must be finite and >= 0, got {v}")


def _default_agents(n_agents: int = 2) -> tuple[AgentConfig, ...]:
    """The paper's two agents; for N agents agent i is the paper's agent i mod 2 (its μ, k,
    R and, by default, its sensing model)."""
    rows = list(zip(paper.MU, paper.K, paper.R, strict=True))
    return tuple(AgentConfig(mu=m, k=k, R=R) for m, k, R in (rows[i % 2] for i in range(n_agents)))


@dataclass(frozen=True)
class EnvConfig:
    """Whole-environment configuration.

    :param agents: one :class:`AgentConfig` per agent, N ≥ 2 (default: the paper's two)
    :param n_dof: degrees of freedom n of each agent (eq. 1)
    :param r_star: antitarget radius r* [m]; true distance ≤ r* is a collision
    :param r: avoidance-region radius r [m] used for the ``cost`` signal; an installed shield
        replaces it with its design's r
    :param arena: half-width [m] of the square (cube) where random starts and goals lie; the
        smallest radius of the ``"circle"`` scenario
    :param dt: policy step [s]
    :param substeps: physics substeps per policy step; the controller runs at each
    :param max_cycles: policy steps before truncation
    :param scenario: ``"random"``, ``"paper"`` (Sec. V exactly; N = 2 only), ``"circle"``
        (N agents evenly on a circle, each bound for the antipodal point, at rest),
        ``"pillars"`` (the circle swap through five static pillars) or a
        :class:`colav_env.scenarios.Scenario` of your own
    :param start_min_distance: random scenario: minimum start (and goal) separation [m]
    :param goal_tolerance: distance to goal counting as arrived [m]
    :param speed_tolerance: speed below which an arrived agent counts as stopped [m/s]
    :param terminate_on_success: end the episode when all agents are at their goals
        (``False`` keeps running to ``max_cycles``, e.g. to plot the paper's full 20 s)
    :param reward: :class:`RewardConfig`
    :param obs_neighbours: K, the nearest detected neighbours an observation shows; ``None``
        takes 1 for two agents and :data:`DEFAULT_OBS_NEIGHBOURS` otherwise
    :param agent_id: end each observation with the agent's one-hot index (N numbers; its
        size then depends on N); ``None`` takes ``True`` for two agents, ``False`` otherwise
    :param obstacles: static balls every agent must keep clear of
        (:class:`colav_env.topology.Obstacle`, or ``(centre, radius)`` pairs); agents
        measure them through their sensing models like any neighbour, and distances to
        them are to their surface
    :param obs_obstacles: K_o, the nearest detected obstacles an observation shows;
        ``None`` takes min(K, 4) for K obstacles (0 without obstacles: the layout is
        unchanged)
    """

    agents: tuple[AgentConfig, AgentConfig] = field(default_factory=_default_agents)
    n_dof: int = 2
    r_star: float = paper.R_STAR
    r: float = paper.R_AVOID
    arena: float = 10.0
    dt: float = paper.DT
    substeps: int = 10
    max_cycles: int = paper.HORIZON
    scenario: str | Scenario = "random"
    start_min_distance: float = 6.0
    goal_tolerance: float = 0.5
    speed_tolerance: float = 0.5
    terminate_on_success: bool = True
    reward: RewardConfig = field(default_factory=RewardConfig)
    obs_neighbours: int | None = None
    agent_id: bool | None = None
    obstacles: tuple[Obstacle, ...] = ()
    obs_obstacles: int | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "obstacles", as_obstacles(self.obstacles))
        agents_in = tuple(self.agents) if isinstance(self.agents, (tuple, list)) else ()
        if len(agents_in) < 2 or not all(isinstance(a, AgentConfig) for a in agents_in):
            raise ValueError(f"agents must be two or more AgentConfig, got {self.agents!r}")
        object.__setattr__(self, "agents", agents_in)
        N = len(agents_in)
        _check_n_agents(N, "the number of agents")
        if self.obs_neighbours is None:
            object.__setattr__(self, "obs_neighbours", 1 if N == 2 else DEFAULT_OBS_NEIGHBOURS)
        k_obs = self.obs_neighbours
        if isinstance(k_obs, bool) or not isinstance(k_obs, (int, np.integer)) or k_obs < 1:
            raise ValueError(f"obs_neighbours must be an int >= 1, got {k_obs!r}")
        object.__setattr__(self, "obs_neighbours", int(k_obs))
        if self.agent_id is None:
            object.__setattr__(self, "agent_id", N == 2)
        if not isinstance(self.agent_id, (bool, np.bool_)):
            raise ValueError(f"agent_id must be a bool, got {self.agent_id!r}")
        object.__setattr__(self, "agent_id", bool(self.agent_id))
        for name in ("n_dof", "substeps", "max_cycles"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f"{name} must be an int >= 1, got {value!r}")
            object.__setattr__(self, name, int(value))  # numpy integers welcome, stored as int
        for name in (
            "r_star",
            "r",
            "arena",
            "dt",
            "start_min_distance",
            "goal_tolerance",
            "speed_tolerance",
        ):
            _positive(name, getattr(self, name))
        if self.r < self.r_star:
            raise ValueError(f"r = {self.r} must be >= r_star = {self.r_star}")
        defaults = paper_sensing(self.n_dof)
        agents = tuple(
            a if a.sensing is not None else dataclasses.replace(a, sensing=defaults[i % 2])
            for i, a in enumerate(self.agents)
        )
        object.__setattr__(self, "agents", agents)
        h = self.hold
        for i, a in enumerate(agents):
            if a.k * h > 1.0:
                raise ValueError(
                    f"agent {i}: k*h = {a.k} * {h} = {a.k * h} > 1; the discrete velocity "
                    "bound of Lemma 3.1 needs k_i * (dt/substeps) <= 1: use more substeps"
                )
            hist = a.sensing.history_substeps(h)  # raises unless a delay is whole substeps
            if hist > MAX_HISTORY:
                raise ValueError(
                    f"agent {i}'s sensing model needs a position history of {hist} substeps "
                    f"at h = dt/substeps = {h:.3g} s (more than {MAX_HISTORY}): the substep is "
                    "far too short for its delay; use a larger dt or fewer substeps"
                )
            a.sensing.n_uniform(self.n_dof)  # raises if a bias has the wrong dimension
        scene = resolve(self.scenario)  # ValueError for an unknown name or a wrong object
        scene.check(self)
        try:
            own = as_obstacles(list(scene.obstacles(self)))
        except ValueError as exc:
            raise ValueError(f"scenario {scene.name!r}: {exc}") from None
        every = own + self.obstacles
        if len(every) > MAX_OBSTACLES:
            raise ValueError(f"{len(every)} obstacles exceed MAX_OBSTACLES = {MAX_OBSTACLES}")
        object.__setattr__(self, "_scene", scene)
        object.__setattr__(self, "_all_obstacles", every)
        K = len(every)
        if self.obs_obstacles is None:
            object.__setattr__(self, "obs_obstacles", min(K, DEFAULT_OBS_OBSTACLES))
        k_o = self.obs_obstacles
        if isinstance(k_o, bool) or not isinstance(k_o, (int, np.integer)) or not 0 <= k_o <= K:
            raise ValueError(
                f"obs_obstacles must be an int in [0, {K}] (the number of obstacles), got {k_o!r}"
            )
        object.__setattr__(self, "obs_obstacles", int(k_o))
        for o, ob in enumerate(every):
            if ob.n_dof != self.n_dof:
                raise ValueError(
                    f"obstacle {o}'s centre {list(ob.centre)} has {ob.n_dof} coordinates; the "
                    f"agents have n_dof = {self.n_dof}"
                )
        if self.start_min_distance <= self.r_star:
            raise ValueError(
                f"start_min_distance = {self.start_min_distance} must exceed r_star = {self.r_star}"
            )

    @property
    def scene(self) -> Scenario:
        """The scenario as a :class:`colav_env.scenarios.Scenario` (a built-in's, by name)."""
        return self._scene

    @property
    def scenario_name(self) -> str:
        """The scenario's name (a built-in's, or a custom scenario's ``name``)."""
        return self._scene.name

    @property
    def all_obstacles(self) -> tuple[Obstacle, ...]:
        """Every static obstacle of the scene: the scenario's, then :attr:`obstacles`."""
        return self._all_obstacles

    @property
    def n_agents(self) -> int:
        """N, the number of agents (two by default: the paper's system)."""
        return len(self.agents)

    @property
    def h(self) -> float:
        raise AttributeError(
            "EnvConfig.h is now EnvConfig.hold (the zero-order hold dt / substeps); h_i is the "
            "design's full-avoidance radius"
        )

    @property
    def hold(self) -> float:
        """The physics substep, i.e. the zero-order hold of the control: dt / substeps [s]."""
        return self.dt / self.substeps

    @property
    def eta_other(self) -> tuple[float, ...]:
        """max_{j≠i} η_j: the fastest neighbour of each agent [m/s] (for two agents, the
        other one's η). O(N): the largest η, and for the agent holding it the largest of
        the others."""
        eta = [a.eta for a in self.agents]
        top = max(range(len(eta)), key=eta.__getitem__)
        second = max(e for j, e in enumerate(eta) if j != top)
        return tuple(second if i == top else eta[top] for i in range(len(eta)))

    @property
    def delta(self) -> tuple[float, ...]:
        """Δ_i implied by each agent's sensing model, using its fastest neighbour's η_j [m]
        (a delayed measurement's error is at most η_j T)."""
        return tuple(
            float(a.sensing.bound(e)) for a, e in zip(self.agents, self.eta_other, strict=True)
        )


_PAIR_FIELDS = ("mu", "k", "eta", "R", "sensing")


def make_config(config: EnvConfig | None = None, **overrides: Any) -> EnvConfig:
    """Build an :class:`EnvConfig` from keyword arguments.

    ``n_agents=N`` (N ≥ 2) sets the number of agents: agent i starts as the paper's agent
    i mod 2, and the random scenario's ``arena`` grows as √(N/2) unless given. Per-agent
    values are a scalar for every agent or one per agent: ``mu=(50, 60)``,
    ``k=(6.25, 6.0)`` or ``eta=(4, 5)``, ``R=(5.5, 5.5)``, ``sensing=(model_1, model_2)``.
    Any :class:`EnvConfig` field may be given too (``dt=0.05``,
    ``reward=RewardConfig(...)``, ...). Unknown names raise ``TypeError``.
    """
    base = config if config is not None else EnvConfig()
    env_fields = {f.name for f in dataclasses.fields(EnvConfig)}
    unknown = set(overrides) - env_fields - set(_PAIR_FIELDS) - {"n_agents"}
    if unknown:
        raise TypeError(
            f"unknown colav option(s) {sorted(unknown)}; valid: "
            f"{sorted(env_fields | set(_PAIR_FIELDS) | {'n_agents'})}"
        )
    if "n_agents" in overrides:
        N = overrides.pop("n_agents")
        if isinstance(N, bool) or not isinstance(N, (int, np.integer)) or N < 2:
            raise ValueError(f"n_agents must be an int >= 2, got {N!r}")
        N = int(N)
        _check_n_agents(N, "n_agents")
        if "agents" in overrides and len(overrides["agents"]) != N:
            raise ValueError(f"n_agents={N} but {len(overrides['agents'])} agents were given")
        if N != base.n_agents and "agents" not in overrides:
            overrides["agents"] = _default_agents(N)
            if "arena" not in overrides and base.arena == BASE_ARENA:
                overrides["arena"] = BASE_ARENA * math.sqrt(max(N, 2) / 2)
            for name in ("obs_neighbours", "agent_id"):  # the defaults of N
                if getattr(base, name) == getattr(EnvConfig(), name):
                    overrides.setdefault(name, None)
    if ("obstacles" in overrides or "scenario" in overrides) and "obs_obstacles" not in overrides:
        overrides["obs_obstacles"] = None  # the default of the new obstacles
    pair = {k: overrides.pop(k) for k in _PAIR_FIELDS if k in overrides}
    if "reward" in overrides and isinstance(overrides["reward"], dict):
        overrides["reward"] = RewardConfig(**overrides["reward"])
    agents = list(overrides.pop("agents", base.agents))
    N = len(agents)
    for name, value in pair.items():  # numpy arrays: a scalar or one value per agent
        if isinstance(value, np.ndarray):
            if value.ndim == 0:
                pair[name] = value.item()
            elif value.ndim == 1:
                pair[name] = tuple(value.tolist())
            else:
                raise ValueError(
                    f"{name} must be a scalar or one value per agent ({N}), got an array of "
                    f"shape {value.shape}"
                )
    if pair:
        for i in range(N):
            kw = {}
            for name, value in pair.items():
                if isinstance(value, (tuple, list)) and len(value) == N:
                    kw[name] = value[i]
                elif isinstance(value, (tuple, list)):
                    raise ValueError(
                        f"{name} must be a scalar or one value per agent ({N}), got {value!r}"
                    )
                else:
                    kw[name] = value
            if "eta" in kw:
                kw.setdefault("k", None)  # eta given: k follows from mu/2/eta
            elif "k" in kw or "mu" in kw:
                kw["eta"] = None  # k kept (or given): eta follows from mu/2/k
            agents[i] = dataclasses.replace(agents[i], **kw)
    if "n_dof" in overrides and "sensing" not in pair:
        # the paper's bias has n components: re-derive the default sensing for this n
        agents = [
            dataclasses.replace(a, sensing=None)
            if a.sensing is None or a.sensing == paper_sensing(base.n_dof)[i % 2]
            else a
            for i, a in enumerate(agents)
        ]
    return dataclasses.replace(base, agents=tuple(agents), **overrides)
