"""Built-in scripted policies, batched over observations, and the fixed-size batches
trained networks run in.

Each maps observations (..., obs_dim) — the layout of :class:`colav_env.ColavParallelEnv` —
to actions (..., n) in the action space, so they run on the PettingZoo env, the VecEnv and
any batch alike. ``n`` is inferred from the observation length 3n + 3.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from colav_env import paper
from colav_env.paper import goal_seeking_action

__all__ = [
    "goal_policy",
    "aggressive_policy",
    "random_policy",
    "EpisodeRandomPolicy",
    "BUILTIN",
    "dof_of",
    "FORWARD_BLOCK",
    "forward_in_blocks",
]


def dof_of(obs: np.ndarray) -> int:
    """n from an observation of length 3n + 3."""
    n, rem = divmod(obs.shape[-1] - 3, 3)
    if rem or n < 1:
        raise ValueError(f"observation length {obs.shape[-1]} is not 3n + 3")
    return n


def goal_policy(
    obs: np.ndarray, *, kp: float = paper.KP, mu_bar: tuple[float, float] = paper.MU_BAR
) -> np.ndarray:
    """Sec. V's objective: ũ = K_p (q^d − q) saturated at μ̄ (erratum fixed: μ̄ ũ/‖ũ‖).

    In action units (u^o = μ̄_i a for ‖a‖ ≤ 1) that is a = (K_p/μ̄_i)(q^d − q) radially
    clipped to norm 1; the agent index comes from the observation's one-hot.

    :param kp: K_p [1/s²] (default: the paper's)
    :param mu_bar: (μ̄_1, μ̄_2) [m/s²] of the env the policy drives (default: the paper's)
    """
    n = dof_of(obs)
    mu_i = obs[..., 3 * n + 1 :] @ np.asarray(mu_bar, dtype=float)
    return goal_seeking_action(obs, mu_bar=mu_i, kp=kp)


def aggressive_policy(obs: np.ndarray) -> np.ndarray:
    """Straight at the other agent's measured position at full authority once it is
    detected; toward the own goal (whose path crosses the other's) before that."""
    n = dof_of(obs)
    detected = obs[..., 3 * n : 3 * n + 1] > 0.5
    target = np.where(detected, obs[..., 2 * n : 3 * n], obs[..., :n])
    norm = np.linalg.norm(target, axis=-1, keepdims=True)
    unit = np.where(norm > 0, target / np.where(norm > 0, norm, 1.0), 0.0)
    return unit.astype(np.float32)


def random_policy(obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Uniform in [-1, 1]^n, from the given Generator."""
    n = dof_of(obs)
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
    """

    per_episode = True

    def __init__(self, seed: int) -> None:
        self.key = np.uint64(seed & 0xFFFFFFFFFFFFFFFF)

    def __call__(self, obs: np.ndarray, *, episode: np.ndarray, t: np.ndarray) -> np.ndarray:
        """obs (B, N, obs_dim), episode (B,), t (B,) -> actions (B, N, n) in [-1, 1)."""
        n = dof_of(obs)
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
