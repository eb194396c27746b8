"""Norms shared by the compiled kernels (inlined into them)."""

from __future__ import annotations

import math

from colav_env._jit import inline

__all__ = ["norm_scaled", "norm_plain"]


@inline
def norm_scaled(x, n):
    """‖x‖ as m‖x/m‖ (m = max|x_k|), as the NumPy path's scaled norms."""
    m = 0.0
    for k in range(n):
        a = abs(x[k])
        if a > m:
            m = a
    if m == 0.0:
        return 0.0
    acc = 0.0
    for k in range(n):
        y = x[k] / m
        acc += y * y
    return m * math.sqrt(acc)


@inline
def norm_plain(x, n):
    """Plain ‖x‖ = sqrt(Σ x_k²), as ``np.linalg.norm`` on the NumPy path."""
    acc = 0.0
    for k in range(n):
        acc += x[k] * x[k]
    return math.sqrt(acc)
