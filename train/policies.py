"""Built-in scripted policies, batched over observations, and the fixed-size batches
trained networks run in.

Each maps observations (..., obs_dim) — the layout of :class:`colav_env.ColavParallelEnv` —
to actions (..., n) in the action space, so they run on the PettingZoo env, the VecEnv and
any batch alike. The layout (:class:`ObsLayout`) is, for n DOF and K neighbour slots: the
goal offset ``obs[:n]``, the own velocity ``obs[n:2n]``, K measured relative positions
q̂_j − q_i (n each, nearest detected neighbour first), K detection flags, then (optionally)
an N-way agent one-hot. The two defaults are told apart by their length alone: two agents
(K = 1 with the one-hot, 3n + 3) and N > 2 agents (K = 4, no one-hot, 6n + 4); any other
layout is given with ``layout=`` (:meth:`ObsLayout.of`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from colav_env import paper
from colav_env.paper import goal_seeking_action

__all__ = [
    "ObsLayout",
    "goal_policy",
    "aggressive_policy",
    "random_policy",
    "EpisodeRandomPolicy",
    "BUILTIN",
    "dof_of",
    "FORWARD_BLOCK",
    "forward_in_blocks",
]

#: K of the N-agent observation when none is given (``colav_env.config``'s default)
_N_AGENT_K = 4


@dataclass(frozen=True)
class ObsLayout:
    """Where each quantity sits in one agent's observation.

    :param n: degrees of freedom
    :param k: neighbour slots K
    :param n_id: length of the agent one-hot after the neighbours (N, or 0 without one)
    :param k_obst: obstacle slots K_o at the end: K_o measured relative centres (n each),
        their K_o radii and K_o flags (0 without obstacles)
    """

    n: int
    k: int = 1
    n_id: int = 2
    k_obst: int = 0

    @property
    def size(self) -> int:
        """obs_dim = 2n + K(n + 1) + n_id + K_o(n + 2)."""
        return 2 * self.n + self.k * (self.n + 1) + self.n_id + self.k_obst * (self.n + 2)

    @property
    def flags(self) -> slice:
        """The K detection flags."""
        start = 2 * self.n + self.k * self.n
        return slice(start, start + self.k)

    def neighbour(self, s: int) -> slice:
        """The measured relative position q̂_j − q_i of neighbour slot s (0: the nearest)."""
        return slice(2 * self.n + s * self.n, 2 * self.n + (s + 1) * self.n)

    @property
    def agent_id(self) -> slice | None:
        """The agent one-hot, or ``None``."""
        start = 2 * self.n + self.k * (self.n + 1)
        return slice(start, start + self.n_id) if self.n_id else None

    def obstacle(self, s: int) -> slice:
        """The measured relative centre ĉ_o − q_i of obstacle slot s (0: the nearest)."""
        start = self.size - self.k_obst * (self.n + 2) + s * self.n
        return slice(start, start + self.n)

    @property
    def obstacle_radii(self) -> slice:
        """The K_o obstacle radii [m]."""
        start = self.size - self.k_obst * 2
        return slice(start, start + self.k_obst)

    @property
    def obstacle_flags(self) -> slice:
        """The K_o obstacle detection flags."""
        return slice(self.size - self.k_obst, self.size)

    @classmethod
    def of(cls, config) -> ObsLayout:
        """The layout of an env's observations, from its :class:`colav_env.EnvConfig`."""
        return cls(
            n=config.n_dof,
            k=config.obs_neighbours,
            n_id=config.n_agents if config.agent_id else 0,
            k_obst=config.obs_obstacles,
        )

    @classmethod
    def infer(cls, obs_dim: int) -> ObsLayout:
        """The default layout of this length: 3n + 3 (two agents) or 6n + 4 (N > 2 agents,
        K = 4, no one-hot); the two never coincide (their lengths differ mod 3)."""
        n, rem = divmod(obs_dim - 3, 3)
        if not rem and n >= 1:
            return cls(n=n, k=1, n_id=2)
        n, rem = divmod(obs_dim - _N_AGENT_K, 2 + _N_AGENT_K)  # n (2 + K) + K
        if not rem and n >= 1:
            return cls(n=n, k=_N_AGENT_K, n_id=0)
        raise ValueError(
            f"observation length {obs_dim} is neither 3n + 3 (two agents) nor 6n + 4 (N agents, "
            "K = 4 neighbours, no one-hot): pass layout=ObsLayout.of(env.config)"
        )


def _layout(obs: np.ndarray, layout: ObsLayout | None) -> ObsLayout:
    if layout is None:
        return ObsLayout.infer(obs.shape[-1])
    if obs.shape[-1] != layout.size:
        raise ValueError(
            f"observation length {obs.shape[-1]} does not fit {layout} (length {layout.size})"
        )
    return layout


def dof_of(obs: np.ndarray, layout: ObsLayout | None = None) -> int:
    """n from an observation of a default layout (3n + 3 or 6n + 4) or of ``layout``."""
    return _layout(obs, layout).n


def _agent_mu_bar(
    obs: np.ndarray, lay: ObsLayout, mu_bar: float | Sequence[float]
) -> np.ndarray | float:
    """μ̄_i of the agent behind each observation: a scalar as given; per agent, read from
    the one-hot, or (without one) along the agent axis of (..., N, obs_dim)."""
    mu = np.asarray(mu_bar, dtype=float)
    if mu.ndim == 0:
        return float(mu)
    if lay.n_id:
        if mu.shape != (lay.n_id,):
            raise ValueError(f"mu_bar has {mu.size} values, the one-hot {lay.n_id} agents")
        return obs[..., lay.agent_id] @ mu
    if obs.ndim >= 2 and obs.shape[-2] == mu.size:
        return np.broadcast_to(mu, obs.shape[:-1])
    raise ValueError(
        f"the observations carry no agent one-hot, so {mu.size} per-agent mu_bar values "
        f"need the agent axis: observations (..., {mu.size}, {obs.shape[-1]}), got "
        f"{obs.shape}; or give this agent's mu_bar as one number"
    )


def goal_policy(
    obs: np.ndarray,
    *,
    kp: float = paper.KP,
    mu_bar: float | Sequence[float] = paper.MU_BAR,
    layout: ObsLayout | None = None,
) -> np.ndarray:
    """Sec. V's objective: ũ = K_p (q^d − q) saturated at μ̄ (erratum fixed: μ̄ ũ/‖ũ‖).

    In action units (u^o = μ̄_i a for ‖a‖ ≤ 1) that is a = (K_p/μ̄_i)(q^d − q) radially
    clipped to norm 1, from the goal offset ``obs[..., :n]``.

    :param kp: K_p [1/s²] (default: the paper's)
    :param mu_bar: μ̄_i [m/s²]: one number, or one per agent (default: the paper's two),
        read by the agent one-hot or, without one, along the agent axis of observations
        (..., N, obs_dim) as the batched core gives them
    :param layout: the observation layout (default: inferred, see :class:`ObsLayout`)
    """
    lay = _layout(obs, layout)
    mu_i = _agent_mu_bar(obs, lay, mu_bar)
    if lay.size == 3 * lay.n + 3:  # the paper's layout: its own function, bit for bit
        return goal_seeking_action(obs, mu_bar=mu_i, kp=kp)
    view = np.zeros(obs.shape[:-1] + (3 * lay.n + 3,), dtype=obs.dtype)
    view[..., : lay.n] = obs[..., : lay.n]  # the goal offset is all the objective reads
    return goal_seeking_action(view, mu_bar=mu_i, kp=kp)


def aggressive_policy(obs: np.ndarray, *, layout: ObsLayout | None = None) -> np.ndarray:
    """Straight at the nearest detected neighbour's measured position at full authority;
    toward the own goal (whose path crosses the others') while none is detected."""
    lay = _layout(obs, layout)
    detected = obs[..., lay.flags.start : lay.flags.start + 1] > 0.5  # slot 0: the nearest
    target = np.where(detected, obs[..., lay.neighbour(0)], obs[..., : lay.n])
    norm = np.linalg.norm(target, axis=-1, keepdims=True)
    unit = np.where(norm > 0, target / np.where(norm > 0, norm, 1.0), 0.0)
    return unit.astype(np.float32)


def random_policy(
    obs: np.ndarray, rng: np.random.Generator, *, layout: ObsLayout | None = None
) -> np.ndarray:
    """Uniform in [-1, 1]^n, from the given Generator."""
    n = dof_of(obs, layout)
    return rng.uniform(-1.0, 1.0, obs.shape[:-1] + (n,)).astype(np.float32)


_M1, _M2, _GOLD = (
    np.uint64(0xBF58476D1CE4E5B9),
    np.uint64(0x94D049BB133111EB),
    np.uint64(0x9E3779B97F4A7C15),
)


def _splitmix64(x: np.ndarray) -> np.ndarray:
    """SplitMix64's output mix of a uint64 array (a bijection with good avalanche)."""
    x = x ^ (x >> np.uint64(30))
    x = x * _M1
    x = x ^ (x >> np.uint64(27))
    x = x * _M2
    return x ^ (x >> np.uint64(31))


class EpisodeRandomPolicy:
    """Uniform random actions that depend only on (seed + episode, step, agent, component).

    The evaluation loop passes each scene's episode index and step count, so episode e gets
    the same actions whichever batch or Ray chunk runs it — ``random`` then gives the same
    totals however the episodes are split, like the deterministic policies.

    :param seed: the evaluation seed
    :param layout: the observation layout (default: inferred, see :class:`ObsLayout`)
    """

    per_episode = True

    def __init__(self, seed: int, layout: ObsLayout | None = None) -> None:
        self.key = np.uint64(seed & 0xFFFFFFFFFFFFFFFF)
        self.layout = layout

    def __call__(self, obs: np.ndarray, *, episode: np.ndarray, t: np.ndarray) -> np.ndarray:
        """obs (B, N, obs_dim), episode (B,), t (B,) -> actions (B, N, n) in [-1, 1)."""
        n = dof_of(obs, self.layout)
        B, N = obs.shape[0], obs.shape[1]
        with np.errstate(over="ignore"):  # uint64 arithmetic wraps by design
            e = np.asarray(episode, dtype=np.int64).astype(np.uint64)[:, None, None]
            step = np.asarray(t, dtype=np.uint64)[:, None, None]
            lane = np.arange(N * n, dtype=np.uint64).reshape(1, N, n)
            x = _splitmix64((self.key + e) * _GOLD)  # depends on the episode's seed + e only
            x = _splitmix64(x + step * _GOLD)
            x = _splitmix64(x + lane + np.uint64(1))
        u = (x >> np.uint64(11)).astype(np.float64) * (1.0 / 9007199254740992.0)
        return (2.0 * u - 1.0).astype(np.float32).reshape(B, N, n)


BUILTIN: dict[str, Callable] = {
    "goal": goal_policy,
    "aggressive": aggressive_policy,
    "random": random_policy,
}


#: rows per forward pass of a trained network: every call has this shape, so an episode's
#: action does not depend on how many scenes share its batch (torch's CPU kernels round
#: small batches differently; measured here below 8 rows)
FORWARD_BLOCK = 256


def forward_in_blocks(fn: Callable[[np.ndarray], np.ndarray], flat: np.ndarray) -> np.ndarray:
    """``fn`` over (M, obs_dim) rows in blocks of :data:`FORWARD_BLOCK` (the last zero-padded),
    so each row's result is computed in a call of the same shape whatever M is."""
    out = []
    for i in range(0, len(flat), FORWARD_BLOCK):
        block = flat[i : i + FORWARD_BLOCK]
        n = len(block)
        if n < FORWARD_BLOCK:
            block = np.concatenate(
                [block, np.zeros((FORWARD_BLOCK - n, flat.shape[1]), block.dtype)]
            )
        out.append(np.asarray(fn(block))[:n])
    return np.concatenate(out) if out else np.zeros((0, 0), np.float32)
