"""Built-in scripted policies, batched over observations.

Each maps observations (..., obs_dim) — the layout of :class:`colav_env.ColavParallelEnv` —
to actions (..., n) in the action space, so they run on the PettingZoo env, the VecEnv and
any batch alike. ``n`` is inferred from the observation length 3n + 3.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from colav_env.single import goal_seeking_action

__all__ = ["goal_policy", "aggressive_policy", "random_policy", "BUILTIN", "dof_of"]


def dof_of(obs: np.ndarray) -> int:
    """n from an observation of length 3n + 3."""
    n, rem = divmod(obs.shape[-1] - 3, 3)
    if rem or n < 1:
        raise ValueError(f"observation length {obs.shape[-1]} is not 3n + 3")
    return n


def goal_policy(
    obs: np.ndarray, *, kp: float = 8.0, mu_bar: tuple[float, float] = (25.0, 30.0)
) -> np.ndarray:
    """Sec. V's objective: ũ = K_p (q^d − q) saturated at μ̄ (erratum fixed: μ̄ ũ/‖ũ‖).

    In action units (u^o = μ̄_i a for ‖a‖ ≤ 1) that is a = (K_p/μ̄_i)(q^d − q) radially
    clipped to norm 1; the agent index comes from the observation's one-hot.

    :param kp: K_p [1/s²]
    :param mu_bar: (μ̄_1, μ̄_2) [m/s²] of the env the policy drives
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


BUILTIN: dict[str, Callable] = {
    "goal": goal_policy,
    "aggressive": aggressive_policy,
    "random": random_policy,
}
