"""Sensing models for tests: user-defined (so the core takes its NumPy path) and wrong on
purpose."""

from __future__ import annotations

import numpy as np


class ConstantError:
    """Declares ``bound`` [m] but returns the error ``value`` along the first axis (NaN
    allowed): a model that breaks its own declared bound."""

    def __init__(self, bound: float, value: float) -> None:
        self._bound, self.value = bound, value

    def bound(self, eta_other):
        return self._bound

    def history_substeps(self, h):
        return 0

    def n_uniform(self, n):
        return 0

    def error(self, ctx):
        d = np.zeros_like(ctx.q_other)
        d[:, 0] = self.value
        return d
