"""The action map, as an array function.

The integrator of eq. (1) itself lives in the compiled core (``step._advance_scene``:
``q ← q + v h + ½ u h²``, ``v ← v + u h``, exact for a control held over the substep).

Shapes: vectors are (..., n) with a leading batch ``...`` (the core uses (B, N, n));
per-agent parameters broadcast against ``...``, e.g. shape (N,) against (B, N) — the same
convention as :mod:`shields.law`.
"""

from __future__ import annotations

import numpy as np

from colav_env.step import V_TINY, objective_rows

__all__ = ["action_to_objective", "V_TINY"]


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
