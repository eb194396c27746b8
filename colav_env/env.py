"""The PettingZoo parallel front of the batched core (the B = 1 case of the same code)."""

from __future__ import annotations

import operator
import warnings
from collections import deque
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from colav_env.config import EnvConfig, make_config
from colav_env.core import BatchedCore
from colav_env.step import BASE_INFO

__all__ = ["ColavParallelEnv", "BASE_INFO_KEYS", "validate_actions", "TRAIL_STEPS"]

#: the most positions the render trail keeps: the last ``TRAIL_STEPS`` policy steps (100 s
#: at the default 0.05 s step, longer than any default episode); an env without a
#: ``render_mode`` keeps none, so a long episode's memory does not grow with its length
TRAIL_STEPS = 2000

#: info keys of the plain env, present at reset and at every step, each a float (a
#: controller adds its own, :attr:`colav_env.controller.Controller.info_keys`)
BASE_INFO_KEYS = BASE_INFO


def __getattr__(name: str):
    if name == "SHIELD_INFO_KEYS":
        raise AttributeError(
            "colav_env.env.SHIELD_INFO_KEYS moved to shields.SHIELD_INFO_KEYS (the shield "
            "owns its infos; colav_env does not know the shield)"
        )
    raise AttributeError(f"module 'colav_env.env' has no attribute {name!r}")


def validate_actions(actions: Any, agents: list[str], n: int) -> np.ndarray:
    """Check a parallel action dict and stack it to (N, n) float64.

    Raises ``ValueError`` naming the agent and the value for a missing or unknown agent, a
    wrong shape, or a non-finite entry. Nothing is modified.
    """
    if not isinstance(actions, dict):
        raise ValueError(f"actions must be a dict agent -> array, got {type(actions).__name__}")
    missing = [a for a in agents if a not in actions]
    extra = [a for a in actions if a not in agents]
    if missing or extra:
        raise ValueError(
            f"actions must have exactly the live agents {agents}: missing {missing}, "
            f"unexpected {extra}"
        )
    out = np.empty((len(agents), n))
    for i, agent in enumerate(agents):
        raw = actions[agent]
        if type(raw) is np.ndarray and raw.shape == (n,) and raw.dtype.kind in "fiu":
            out[i] = raw  # the common case; finiteness is checked for all rows below
            continue
        kind = np.asarray(raw).dtype.kind if raw is not None else "O"
        if kind not in "iuf":  # not bool, complex, str or object: no silent conversion
            raise ValueError(
                f"action of {agent} must be real numbers (int or float), got {raw!r} "
                f"(dtype kind {kind!r})"
            )
        try:
            a = np.asarray(raw, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"action of {agent} is not numeric: {raw!r}") from exc
        if a.shape != (n,):
            raise ValueError(f"action of {agent} must have shape ({n},), got {a.shape}: {a!r}")
        out[i] = a
    if not np.isfinite(out).all():
        i = int(np.flatnonzero(~np.isfinite(out).all(axis=1))[0])
        raise ValueError(f"action of {agents[i]} must be finite, got {out[i].tolist()}")
    return out


class ColavParallelEnv(ParallelEnv):
    """Double-integrator agents (two by default, N on request) that must cross paths safely
    while sensing each other with bounded error — the system of "Collision Avoidance Control
    with Sensing Uncertainties" (eqs. 1–5) as a PettingZoo parallel environment.

    ## Description
    Agents ``agent_0 … agent_{N−1}`` are n-DOF double integrators q̈_i = u_i (eq. 1). Agent
    i measures every other agent j at q̂_j = q_j + d_ij with ‖d_ij‖ ≤ Δ_i (its sensing model,
    fresh noise per neighbour) and only while their true distance is ≤ R_i (the detection
    radius). Each policy step (``dt``) runs
    ``substeps`` physics substeps; at every substep the controller turns the policy's
    objective control u_i^o into u_i. The default controller is eq. (2) without avoidance,
    u_i = u_i^o − k_i q̇_i, which keeps ‖q̇_i‖ ≤ η_i = μ̄_i/k_i (Lemma 3.1) but avoids
    nothing; :class:`shields.AvoidanceShield` installs the paper's full law.

    ## Action space
    ``Box(-1, 1, (n,), float32)`` per agent, mapped to u_i^o = μ̄_i · a / max(1, ‖a‖) with
    μ̄_i = μ_i/2 [m/s²]. A non-finite or wrongly shaped action, or a missing agent, raises
    ``ValueError`` and leaves the state untouched.

    ## Observation space
    ``Box(low, high, (2n + K(n + 1) [+ N],), float32)``, the same object for every agent,
    with K = ``obs_neighbours`` (1 for two agents, 4 otherwise) and the agent one-hot only
    with ``agent_id`` (default for two agents only, so that for N > 2 the size does not
    depend on N and one shared policy runs at any N). Two agents: ``(3n + 3,)``, 9 for n = 2.

    | index              | meaning                                                 | units |
    |--------------------|---------------------------------------------------------|-------|
    | 0 … n−1            | own goal minus own position, g_i − q_i                   | m     |
    | n … 2n−1           | own velocity q̇_i (‖·‖ ≤ η_i)                             | m/s   |
    | 2n + sn … 2n+sn+n−1| s-th nearest detected neighbour's measured relative      | m     |
    |                    | position q̂_j − q_i (s = 0 … K−1, nearest measured first);|       |
    |                    | zeros for an empty slot                                 |       |
    | 2n + Kn + s        | 1 if slot s holds a detected neighbour (true distance   | –     |
    |                    | ≤ R_i) else 0                                           |       |
    | 2n + K(n+1) + a    | one-hot agent index a = 0 … N−1 (with ``agent_id``)      | –     |

    ``state()`` / ``state_space``: ``Box((3nN,), float32)``, the true global state: per agent
    in order position (n), velocity (n), goal (n).

    ## Rewards (per agent, weights in :class:`colav_env.RewardConfig`)
    progress · (decrease of the own distance to goal) + success · [all at goal]
    − collision · [this agent in a collision] − effort · ‖a‖² − time.

    ## Episode end
    All agents terminate on a collision (any pair at true distance ≤ r* at any instant) or
    on success (all within ``goal_tolerance`` of their goals and slower than
    ``speed_tolerance``; ``terminate_on_success=False`` disables the latter); all are
    truncated after ``max_cycles`` policy steps.

    ## Infos (per agent, floats, identical keys at reset and every step)
    ``distance`` true distance to the nearest neighbour at the end of the step [m];
    ``min_distance`` the exact minimum true distance to any neighbour so far this episode,
    between physics samples too (the relative motion under a zero-order hold is a parabola;
    its minimum is solved exactly) [m]; ``measured_distance`` the smallest ‖q_i − q̂_j‖ of
    the latest measurements [m]; ``collision`` 1 if this agent was within r* of a neighbour
    in the step; ``cost`` 1 if within r (the avoidance region Ω, the safe-RL cost signal);
    ``detected`` (any neighbour within R_i); ``at_goal`` (this agent within tolerance and
    slow); ``success`` (1 when the episode ended with all at their goals);
    ``sensing_bound_exceeded`` (1 if a measurement's error exceeded this agent's declared
    Δ_i in the step: the theorem's guarantee is void there; warned once per env). A shield
    adds ``shield_active``, ``avoidance``, ``in_conflict``, ``certified`` and
    ``intervention``.

    ## Starting state
    ``scenario="random"``: straight paths through a common random point, starts and goals
    in the arena and pairwise farther apart than ``start_min_distance`` (and than the
    shield's r̄_i), at rest. ``scenario="circle"``: the N agents evenly spaced on a circle
    (radius ``arena`` or more, so neighbours start clear; a random rotation), each bound for
    the antipodal point, at rest. ``scenario="paper"`` (N = 2): Sec. V,
    q_1(0) = −q_2(0) = (−8, −8) m, goals swapped, at rest.
    ``reset(options={"q": ..., "v": ..., "goal": ...})`` fixes the state; the theorem's
    hypotheses are then checked.

    ## Arguments
    ``parallel_env(render_mode=None, config=None, **options)``: ``config`` an
    :class:`colav_env.EnvConfig`; options override its fields (``dt``, ``substeps``,
    ``max_cycles``, ``scenario``, ``n_dof``, ``r_star``, ``reward``, ``obs_neighbours``,
    ``agent_id``, ...), set ``n_agents=N``, or give per-agent values, a scalar or one per
    agent (``mu``, ``k`` or ``eta``, ``R``, ``sensing``). Defaults: the paper's Sec. V; for
    N agents agent i is the paper's agent i mod 2.

    ## Rendering
    ``render_mode="rgb_array"`` returns a frame (H, W, 3) uint8, ``"human"`` shows it in a
    matplotlib window at every step. The frame draws each agent's trail: its positions over
    the last :data:`TRAIL_STEPS` policy steps at most (older ones are dropped). Without a
    ``render_mode`` no trail is kept.

    ## Version history
    * v0: initial release; ``min_distance``/``collision``/``cost`` exact between samples and
      the ``sensing_bound_exceeded`` info added (the shield's design covers the hold); N
      agents (``n_agents``, the ``circle`` scenario, K-nearest-neighbour observations).

    ## Example
    >>> from colav_env import colav_v0
    >>> env = colav_v0.parallel_env(scenario="paper")
    >>> obs, infos = env.reset(seed=0)
    >>> obs["agent_0"].shape
    (9,)
    >>> actions = {a: env.action_space(a).sample() for a in env.agents}
    >>> obs, rewards, terms, truncs, infos = env.step(actions)
    >>> sorted(infos["agent_0"])[:3]
    ['at_goal', 'collision', 'cost']
    """

    metadata = {
        "name": "colav_v0",
        "render_modes": ["human", "rgb_array"],
        "render_fps": 20,
        "is_parallelizable": True,
    }

    def __init__(
        self, render_mode: str | None = None, config: EnvConfig | None = None, **options: Any
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be one of {self.metadata['render_modes']} or None, "
                f"got {render_mode!r}"
            )
        self.config = make_config(config, **options)
        self.render_mode = render_mode
        self.core = BatchedCore(self.config, n_scenes=1)
        self.possible_agents = [f"agent_{i}" for i in range(self.config.n_agents)]
        self.agents: list[str] = []
        n = self.config.n_dof
        low, high = self.core.obs_bounds()
        self._obs_space = spaces.Box(low, high, dtype=np.float32)
        self._act_space = spaces.Box(-1.0, 1.0, (n,), dtype=np.float32)
        self.observation_spaces = {a: self._obs_space for a in self.possible_agents}
        self.action_spaces = {a: self._act_space for a in self.possible_agents}
        self.state_space = spaces.Box(
            -np.inf, np.inf, (self.config.n_agents * 3 * n,), dtype=np.float32
        )
        # past positions (N, n) for the renderer, oldest first; bounded, and only kept when
        # rendering (without a render_mode it stays empty)
        self._trail: deque[np.ndarray] = deque(maxlen=TRAIL_STEPS)
        self._viewer = None
        self._collided = False
        self._columns = None  # the core's info columns the two below were made for

    # ------------------------------------------------------------------ attributes
    @property
    def dt(self) -> float:
        """Policy step [s]."""
        return self.config.dt

    @property
    def substeps(self) -> int:
        """Physics substeps per policy step."""
        return self.config.substeps

    @property
    def delta(self) -> tuple[float, ...]:
        """Δ_i implied by the sensing models [m]."""
        return self.config.delta

    @property
    def info_keys(self) -> tuple[str, ...]:
        """The keys of every agent's info dict: :data:`BASE_INFO_KEYS` and the controller's."""
        return self.core.info_keys

    @property
    def render_regions(self) -> tuple[float, tuple[float, ...]] | None:
        """(r, r̄_i) the renderer draws as Ω and W_i: the controller's, or ``None``."""
        return self.core.controller.regions

    @property
    def time(self) -> float:
        """Seconds since reset."""
        return float(self.core.t[0]) * self.config.dt

    def observation_space(self, agent: str) -> spaces.Box:
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Box:
        return self.action_spaces[agent]

    # ------------------------------------------------------------------ API
    def reset(self, seed: int | None = None, options: dict | None = None):
        saved = self.core.rng_state.copy()
        try:
            if seed is not None:
                self.core.seed([seed])
            self.core.reset_scenes([0], options)
        except Exception:  # a rejected reset leaves the stream as it was, unseeded too
            self.core.rng_state = saved
            raise
        self.agents = list(self.possible_agents)
        self._trail.clear()
        self._remember_positions()
        self._collided = False
        info = self.core.reset_info()
        return self._obs(), self._infos(info)

    def step(self, actions: dict):
        if not self.agents:
            raise RuntimeError("the episode is over: call reset() before step()")
        a = validate_actions(actions, self.agents, self.config.n_dof)
        obs_arr, reward, terminated, truncated, info = self.core.step_arrays(a[None])
        if self.core.info_columns is not self._columns:  # new, or a controller installed
            self._columns = self.core.info_columns
            self._info_names = tuple(k for k, _ in self._columns)
            self._info_row = operator.itemgetter(*(c for _, c in self._columns))
            self._collision_column = dict(self._columns)["collision"]
        self._remember_positions()
        self._collided = bool(info[0, 0, self._collision_column])
        obs = self._obs(obs_arr)
        rewards = dict(zip(self.agents, reward[0].tolist(), strict=True))
        term = bool(terminated[0])
        trunc = bool(truncated[0])
        terms = dict.fromkeys(self.agents, term)
        truncs = dict.fromkeys(self.agents, trunc)
        # every agent's info floats in one call: the same values as float(info[k][0, i])
        rows = map(self._info_row, info[0].tolist())
        infos = {
            agent: dict(zip(self._info_names, row, strict=True))
            for agent, row in zip(self.possible_agents, rows, strict=True)
        }
        if term or trunc:
            self.agents = []
        if self.render_mode == "human":
            self.render()
        return obs, rewards, terms, truncs, infos

    def _remember_positions(self) -> None:
        """Append the current positions to the render trail (only when rendering)."""
        if self.render_mode is not None:
            self._trail.append(self.core.q[0].copy())

    def _obs(self, obs: np.ndarray | None = None) -> dict[str, np.ndarray]:
        obs = self.core.observations() if obs is None else obs
        return {agent: obs[0, i] for i, agent in enumerate(self.possible_agents)}

    def _infos(self, info: dict[str, np.ndarray]) -> dict[str, dict[str, float]]:
        return {
            agent: {k: float(info[k][0, i]) for k in self.info_keys}
            for i, agent in enumerate(self.possible_agents)
        }

    def state(self) -> np.ndarray:
        return self.core.state()[0]

    # ------------------------------------------------------------------ rendering
    def render(self, mode: str | None = None) -> np.ndarray | None:
        """Render in ``render_mode``; ``mode`` (RLlib passes one) must be None or that mode."""
        if mode is not None and mode != self.render_mode:
            raise ValueError(
                f"render(mode) must be None or the env's render_mode {self.render_mode!r}, "
                f"got {mode!r}"
            )
        if self.render_mode is None:
            warnings.warn(  # not gymnasium.logger: no ANSI colour codes in logs
                "render() called without render_mode; returning None", UserWarning, stacklevel=2
            )
            return None
        from colav_env.render import HumanViewer, render_rgb, scene_of

        frame = render_rgb(
            scene_of(
                self.core,
                0,
                trail=self._trail,
                regions=self.render_regions,
                collided=self._collided,
            )  # fmt: skip
        )
        if self.render_mode == "rgb_array":
            return frame
        if self._viewer is None:
            self._viewer = HumanViewer(fps=self.metadata["render_fps"])
        self._viewer.show(frame)
        return None

    def close(self) -> None:
        if self._viewer is not None:
            self._viewer.close()
            self._viewer = None
