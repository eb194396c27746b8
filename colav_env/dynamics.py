"""Pure functions of the double-integrator dynamics (eq. 1) and the action map.

Shapes: vectors are (..., n) with a leading batch ``...`` (the core uses (B, N, n));
per-agent parameters broadcast against ``...``, e.g. shape (N,) against (B, N) — the same
convention as :mod:`shields.law`.
"""

from __future__ import annotations

import numpy as np

__all__ = ["zoh_step", "action_to_objective", "damped_objective", "V_TINY"]

#: Velocity components below this [m/s] are set to exactly 0 after each step. The damping
#: of eq. (2) decays a resting agent's velocity geometrically; without this it reaches
#: subnormal floats, where every arithmetic operation becomes ~100x slower. 1e-150 keeps
#: squares normal and is physically zero (a metre in 3e142 years).
V_TINY = 1e-150


def zoh_step(q: np.ndarray, v: np.ndarray, u: np.ndarray, h: float) -> None:
    """Exact zero-order-hold step of q̈ = u (eq. 1) over ``h`` seconds, in place.

    ``q ← q + v h + ½ u h²``, ``v ← v + u h``; exact because u is constant over the step.
    Velocity components below :data:`V_TINY` are then set to 0 (see there).

    :param q: positions (..., n) [m], updated in place
    :param v: velocities (..., n) [m/s], updated in place
    :param u: controls (..., n) [m/s²]
    :param h: step [s]
    """
    q += v * h + (0.5 * h * h) * u
    v += u * h
    v[np.abs(v) < V_TINY] = 0.0


def action_to_objective(a: np.ndarray, mu_bar: np.ndarray | float) -> np.ndarray:
    """Map a policy action ``a ∈ [-1, 1]^n`` to the objective control u^o of eq. (2).

    ``u^o = μ̄ · a / max(1, ‖a‖)`` so ‖u^o‖ ≤ μ̄ (the hypothesis of eq. 2), and every
    direction is reachable at full authority.

    :param a: actions (..., n), unitless
    :param mu_bar: μ̄_i [m/s²], broadcastable to ``...``
    :return: u^o (..., n) [m/s²]
    """
    a = np.asarray(a, dtype=float)
    # ‖a‖ as m‖a/m‖ (m = max|a_k|): no overflow for huge finite actions
    m = np.max(np.abs(a), axis=-1, keepdims=True)
    norm = m * np.linalg.norm(a / np.where(m > 0, m, 1.0), axis=-1, keepdims=True)
    return np.asarray(mu_bar, dtype=float)[..., None] * a / np.maximum(1.0, norm)


def damped_objective(u_o: np.ndarray, v: np.ndarray, k: np.ndarray | float) -> np.ndarray:
    """Eq. (2) with u^a ≡ 0: ``u = u^o − k q̇`` — the environment's default controller.

    :param u_o: objective controls (..., n) [m/s²]
    :param v: velocities (..., n) [m/s]
    :param k: gains k_i [1/s], broadcastable to ``...``
    """
    return u_o - np.asarray(k, dtype=float)[..., None] * v
