"""Single-agent Gymnasium front of the batched core: one learner, one scripted, shielded
partner.

``gymnasium.make("colav/ColavSingle-v0", **options)`` (after ``import shields``) or
:class:`ColavSingleEnv` directly. Like the PettingZoo env and the SB3 VecEnv this is a thin
view of :class:`colav_env.core.BatchedCore` (here B = 1): dynamics, sensing, rewards, the
shield and the info values are the core's, never a copy.
"""

from __future__ import annotations

import math
import warnings
from collections import deque
from collections.abc import Callable
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from colav_env import paper
from colav_env.config import EnvConfig, make_config
from colav_env.core import BatchedCore
from colav_env.env import TRAIL_STEPS, validate_actions
from colav_env.paper import goal_seeking_action
from shields.conditions import InfeasibleDesignError
from shields.shield import design_for, hypothesis_problems, install

__all__ = [
    "ColavSingleEnv",
    "DEFAULT_PARTNER_KP",
    "GYMNASIUM_ID",
    "register_gymnasium",
]

#: the id under which :func:`register_gymnasium` registers :class:`ColavSingleEnv`
GYMNASIUM_ID = "colav/ColavSingle-v0"

#: K_p [1/s²] of the default scripted partner, Sec. V's objective gain
DEFAULT_PARTNER_KP = paper.KP

PartnerPolicy = Callable[[np.ndarray], Any]


class ColavSingleEnv(gymnasium.Env):
    """The colav system with one learned agent and one scripted, shielded partner.

    ## Description
    The two double integrators of :class:`colav_env.ColavParallelEnv` (same dynamics, sensing,
    rewards and episode end). The learner is ``agent_<learner>``; the partner — the other
    agent — is driven by ``partner_policy`` from its own observation and always runs the
    paper's avoidance law (eqs. 2–5, installed with :func:`shields.shield.install`). By
    default (``shielded=None``: both agents) the learner runs it too, which is the hypothesis
    of Theorem 4.1: the true distance stays > r whatever the learner does. With
    ``shielded=("agent_<partner>",)`` the learner acts unshielded — Remark 4.2's
    non-cooperative case, outside the theorem (a warning says so).

    The default partner is goal-seeking: ``goal_seeking_action`` with K_p =
    ``partner_kp`` (default 8 1/s², Sec. V), i.e. u^o = μ̄ ũ/max(μ̄, ‖ũ‖), ũ = K_p (q^d − q).

    ## Action space
    ``Box(-1, 1, (n,), float32)``: the learner's action, mapped to u^o = μ̄ a / max(1, ‖a‖).
    A non-finite or wrongly shaped action raises ``ValueError`` naming the value and leaves
    the state untouched (also for a bad action returned by ``partner_policy``).

    ## Observation space
    ``Box(low, high, (3n + 3,), float32)``: the learner's observation, the layout and bounds
    of :class:`colav_env.ColavParallelEnv` (goal − position, velocity, measured relative
    position of the partner or zeros, detection flag, one-hot of the learner's index).

    ## Rewards
    The learner's reward in the parallel env (weights in :class:`colav_env.RewardConfig`).

    ## Episode end
    As the parallel env: terminated on a collision or on success (both agents at their
    goals), truncated after ``max_cycles`` policy steps — the env truncates itself, so it is
    registered without a ``TimeLimit``. Calling ``step`` after the end raises ``RuntimeError``.

    ## Infos
    The learner's info dict of the shielded parallel env: ``colav_env.BASE_INFO_KEYS +
    shields.SHIELD_INFO_KEYS``, floats, the same keys at reset and at every step.

    ## Seeding
    ``reset(seed=s)`` seeds the core's random stream exactly as the parallel env's
    ``reset(seed=s)`` does (and ``self.np_random``, as Gymnasium asks; the dynamics do not
    draw from it). Every draw — random scenario, sensing noise — comes from the core's
    stream, so a seed fixes the trajectory bit for bit, and it is the trajectory of
    ``AvoidanceShield(colav_v0.parallel_env())`` reset with the same seed and fed the same
    partner actions. ``reset()`` without a seed continues the stream.

    ## Arguments
    ``ColavSingleEnv(render_mode=None, config=None, *, learner=0, shielded=None,
    partner_policy=None, partner_kp=None, design=None, strict=True, **options)``

    * ``render_mode``: ``None`` or ``"rgb_array"`` (``gymnasium.make(..., render_mode=
      "human")`` then shows the frames through Gymnasium's ``HumanRendering``); see
      Rendering and video below
    * ``config``, ``**options``: as ``colav_v0.parallel_env`` (:func:`colav_env.make_config`)
    * ``learner``: 0 or 1, the index of the learned agent
    * ``shielded``: the names of the agents that run the avoidance law; ``None`` for both.
      The partner always does; leaving the learner out makes it non-cooperative
    * ``partner_policy``: ``obs (3n+3,) float32 -> action (n,)``; the batched policies of
      ``train.policies`` (``goal_policy``, ``aggressive_policy``) fit as they are
    * ``partner_kp``: K_p of the default partner [1/s²] (only without ``partner_policy``)
    * ``design``: a :class:`shields.Design`; ``None`` solves (9)–(10) for the config
    * ``strict``: raise (True) or warn when a hypothesis of Theorem 4.1 other than "both
      shielded" fails (that one only warns, as leaving the learner out asks for it)

    ## Rendering and video
    ``render()`` returns a (600, 600, 3) uint8 frame of the scene with Ω and W_i (the
    drawing of :mod:`colav_env.render`); at reset it shows the initial state. The instance's
    ``metadata["render_fps"]`` is ``1 / dt`` (20 at the default dt = 0.05 s), so
    ``gymnasium.wrappers.RecordVideo`` (which needs ``moviepy``, ``pip install "moviepy<2"``)
    records episodes in real time, one frame at reset and one per step::

        env = gymnasium.make("colav/ColavSingle-v0", render_mode="rgb_array")
        env = gymnasium.wrappers.RecordVideo(env, "videos", episode_trigger=lambda e: e == 0)

    ## Version history
    * v0: initial release.

    ## Example
    >>> import gymnasium, shields
    >>> env = gymnasium.make("colav/ColavSingle-v0", scenario="paper")
    >>> obs, info = env.reset(seed=0)
    >>> obs.shape
    (9,)
    >>> obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    >>> sorted(info)[:3]
    ['at_goal', 'avoidance', 'collision']
    """

    #: class default; each instance's ``metadata["render_fps"]`` is its own ``1 / dt``
    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(
        self,
        render_mode: str | None = None,
        config: EnvConfig | None = None,
        *,
        learner: int = 0,
        shielded: Any = None,
        partner_policy: PartnerPolicy | None = None,
        partner_kp: float | None = None,
        design: Any = None,
        strict: bool = True,
        **options: Any,
    ) -> None:
        if "shield_learner" in options:
            raise TypeError(
                "ColavSingleEnv(shield_learner=...) is now shielded=: the names of the agents "
                "that run the law, e.g. shielded=('agent_1',) for an unshielded learner 0"
            )
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be one of {self.metadata['render_modes']} or None, "
                f"got {render_mode!r}"
            )
        if (
            not isinstance(learner, (int, np.integer))
            or isinstance(learner, bool)
            or not (0 <= learner < 2)
        ):
            raise ValueError(f"learner must be 0 or 1 (the learned agent's index), got {learner!r}")
        if partner_policy is not None and not callable(partner_policy):
            raise ValueError(f"partner_policy must be callable obs -> action: {partner_policy!r}")
        if partner_policy is not None and partner_kp is not None:
            raise ValueError(
                f"partner_kp = {partner_kp!r} sets the default partner's gain; it has no effect "
                "with a partner_policy: give one of them"
            )
        if partner_kp is not None and not (
            isinstance(partner_kp, (int, float)) and math.isfinite(partner_kp) and partner_kp > 0
        ):
            raise ValueError(f"partner_kp must be a finite number > 0 [1/s^2], got {partner_kp!r}")
        self.config = make_config(config, **options)
        self.render_mode = render_mode
        # one frame per policy step: videos (RecordVideo) play in real time at any dt
        self.metadata = {**type(self).metadata, "render_fps": 1.0 / self.config.dt}
        self.learner = int(learner)
        self.partner = 1 - self.learner
        self.learner_agent = f"agent_{self.learner}"
        self.partner_agent = f"agent_{self.partner}"
        names = (self.learner_agent, self.partner_agent)
        if shielded is None:
            shielded = names
        if isinstance(shielded, str) or not set(shielded) <= set(names):
            raise ValueError(
                f"shielded must be a sequence of names among {names}, got {shielded!r}"
            )
        if self.partner_agent not in shielded:
            raise ValueError(
                f"the scripted partner {self.partner_agent} always runs the avoidance law: "
                f"shielded = {tuple(shielded)!r} must name it"
            )
        #: whether the learner runs the avoidance law too
        self.shield_learner = self.learner_agent in shielded
        self.core = BatchedCore(self.config, n_scenes=1)
        self.partner_kp = DEFAULT_PARTNER_KP if partner_kp is None else float(partner_kp)
        self.partner_policy: PartnerPolicy = (
            self._goal_seeking_partner if partner_policy is None else partner_policy
        )
        self.design, self.controller = self._install_shield(design, strict)
        #: the learner's info keys: the env's and the shield's
        self.info_keys: tuple[str, ...] = self.core.info_keys

        low, high = self.core.obs_bounds()
        self.observation_space = spaces.Box(low, high, dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (self.config.n_dof,), dtype=np.float32)
        self._done = True  # step() needs a reset() first
        #: positions for rendering: kept only with a render_mode, the last TRAIL_STEPS steps
        self._trail: deque[np.ndarray] = deque(maxlen=TRAIL_STEPS)
        self._collided = False

    def _install_shield(self, design: Any, strict: bool):
        d = design_for(self.config) if design is None else design
        shielded = [self.partner_agent] + ([self.learner_agent] if self.shield_learner else [])
        if strict and not self.shield_learner:
            # only "both shielded" may fail here: that one is asked for, so install() warns
            problems = hypothesis_problems(self.config, d)
            if problems:
                raise InfeasibleDesignError(problems[0] + " (strict=False to run anyway)")
        return install(
            self.core, d, strict=strict and self.shield_learner, shielded=shielded, stacklevel=3
        )

    def _goal_seeking_partner(self, obs: np.ndarray) -> np.ndarray:
        return goal_seeking_action(
            obs, mu_bar=float(self.core.mu_bar[self.partner]), kp=self.partner_kp
        )

    # ------------------------------------------------------------------ attributes
    @property
    def dt(self) -> float:
        """Policy step [s]."""
        return self.config.dt

    @property
    def time(self) -> float:
        """Seconds since reset."""
        return float(self.core.t[0]) * self.config.dt

    # ------------------------------------------------------------------ API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start an episode; ``options`` as the parallel env's (``q``, ``v``, ``goal``,
        each (2, n) over both agents, agent_0 first)."""
        super().reset(seed=seed)
        if seed is not None:  # as the parallel env: the core's own stream, seeded by the seed
            self.core.seed([seed])
        self.core.reset_scenes([0], options)
        self._done = False
        self._trail.clear()
        if self.render_mode is not None:
            self._trail.append(self.core.q[0].copy())
        self._collided = False
        return self._learner_obs(self.core.observations()), self._info(self.core.reset_info())

    def step(self, action):
        if self._done:
            raise RuntimeError("the episode is over (or never started): call reset() first")
        n = self.config.n_dof
        a = np.empty((1, self.core.N, n))
        learner = self.learner_agent
        a[0, self.learner] = validate_actions({learner: action}, [learner], n)[0]
        partner_obs = self.core.observations()[0, self.partner].copy()
        partner_action = self.partner_policy(partner_obs)
        try:
            a[0, self.partner] = validate_actions(
                {self.partner_agent: partner_action}, [self.partner_agent], n
            )[0]
        except ValueError as exc:
            raise ValueError(f"partner_policy returned a bad action: {exc}") from exc
        out = self.core.step(a)
        if self.render_mode is not None:
            self._trail.append(self.core.q[0].copy())
        self._collided = bool(out.info["collision"][0, self.learner])
        terminated = bool(out.terminated[0])
        truncated = bool(out.truncated[0])
        self._done = terminated or truncated
        reward = float(out.reward[0, self.learner])
        return self._learner_obs(out.obs), reward, terminated, truncated, self._info(out.info)

    def _learner_obs(self, obs: np.ndarray) -> np.ndarray:
        return obs[0, self.learner].copy()

    def _info(self, info: dict[str, np.ndarray]) -> dict[str, float]:
        return {k: float(info[k][0, self.learner]) for k in self.info_keys}

    # ------------------------------------------------------------------ rendering
    def render(self) -> np.ndarray | None:
        """An RGB frame (H, W, 3) uint8 of the scene with Ω and W_i (``"rgb_array"``)."""
        if self.render_mode is None:
            warnings.warn(  # not gymnasium.logger: no ANSI colour codes in logs
                "render() called without render_mode; returning None", UserWarning, stacklevel=2
            )
            return None
        from colav_env.render import render_rgb, scene_of

        trail = list(self._trail) if self._trail else [self.core.q[0]]
        regions = (self.design.r, np.array(self.design.r_bar))
        return render_rgb(scene_of(self.core, 0, trail=trail, regions=regions,
                                   collided=self._collided))  # fmt: skip


def register_gymnasium() -> None:
    """Register :class:`ColavSingleEnv` as ``"colav/ColavSingle-v0"`` (idempotent).

    No ``max_episode_steps``: the env truncates itself after ``max_cycles`` (an option), so
    a fixed ``TimeLimit`` would disagree with it whenever ``max_cycles`` is overridden.
    """
    if GYMNASIUM_ID not in gymnasium.registry:
        gymnasium.register(
            id=GYMNASIUM_ID,
            entry_point="shields.single:ColavSingleEnv",
            max_episode_steps=None,
        )
