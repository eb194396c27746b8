"""The action map and the damped objective, as array functions.

The integrator of eq. (1) itself lives in the compiled core (``kernels._advance_scene``:
``q ← q + v h + ½ u h²``, ``v ← v + u h``, exact for a control held over the substep).

Shapes: vectors are (..., n) with a leading batch ``...`` (the core uses (B, N, n));
per-agent parameters broadcast against ``...``, e.g. shape (N,) against (B, N) — the same
convention as :mod:`shields.law`.
"""

from __future__ import annotations

import numpy as np

from colav_env.kernels import V_TINY, objective_rows

__all__ = ["action_to_objective", "damped_objective", "V_TINY"]


def action_to_objective(a: np.ndarray, mu_bar: np.ndarray | float) -> np.ndarray:
    """Map a policy action ``a ∈ [-1, 1]^n`` to the objective control u^o of eq. (2).

    ``u^o = μ̄ · a / max(1, ‖a‖)`` so ‖u^o‖ ≤ μ̄ (the hypothesis of eq. 2), and every
    direction is reachable at full authority.

    :param a: actions (..., n), unitless
    :param mu_bar: μ̄_i [m/s²], broadcastable to ``...``
    :return: u^o (..., n) [m/s²]
    """
    a = np.asarray(a, dtype=float)
    batch, n = a.shape[:-1], a.shape[-1]
    mu = np.ascontiguousarray(np.broadcast_to(np.asarray(mu_bar, dtype=float), batch))
    out = np.empty((int(np.prod(batch, dtype=int)), n))
    objective_rows(np.ascontiguousarray(a).reshape(-1, n), mu.reshape(-1), out)  # the core's
    return out.reshape(a.shape)


def damped_objective(u_o: np.ndarray, v: np.ndarray, k: np.ndarray | float) -> np.ndarray:
    """Eq. (2) with u^a ≡ 0: ``u = u^o − k q̇`` — the environment's default controller.

    :param u_o: objective controls (..., n) [m/s²]
    :param v: velocities (..., n) [m/s]
    :param k: gains k_i [1/s], broadcastable to ``...``
    """
    return u_o - np.asarray(k, dtype=float)[..., None] * v
