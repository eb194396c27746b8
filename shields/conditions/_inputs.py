"""Input checks shared by the design solver, its records and :mod:`.crosstalk`.

A number here is a real number: a Python ``int``/``float``, a numpy integer or floating
scalar, or a 0-d numeric array. ``True``, ``"1"`` and ``None`` are not numbers, whatever
``float()`` makes of them: a design record read from a file must say what it means.
"""

from __future__ import annotations

import math
import numbers
from typing import Any

import numpy as np

#: One value per agent (length N >= 2; the paper's pairs are N = 2).
Agents = tuple[float, ...]


class InfeasibleDesignError(ValueError):
    """No design satisfies Theorem 4.1 / (9)-(10), or a design fails :meth:`Design.verify`.

    The message names the violated condition and the numbers involved.
    """


InfeasibleDesignError.__module__ = "shields.conditions"  # where users import it from


def is_number(value: Any) -> bool:
    """Whether ``value`` is a real number (not a bool, a string or an array of several)."""
    if isinstance(value, bool | np.bool_):
        return False
    if isinstance(value, np.ndarray):
        return value.ndim == 0 and value.dtype.kind in "iuf"
    return isinstance(value, numbers.Real)


def as_scalar(name: str, value: Any) -> float:
    """``value`` as a finite float, or ValueError naming ``name`` and the value."""
    if not is_number(value):
        raise ValueError(f"{name} must be a number, got {value!r}")
    x = float(value)
    if not math.isfinite(x):
        raise ValueError(f"{name} must be finite, got {x}")
    return x


def _numbers(name: str, value: Any, what: str) -> list[float] | None:
    """The elements of a 1-D sequence of numbers as floats, ``None`` for a single number,
    or ValueError naming ``name``, what it must be and the value."""
    if is_number(value):
        return None
    if isinstance(value, np.ndarray):
        if value.dtype.kind not in "iuf" or value.ndim != 1:
            raise ValueError(f"{name} must be {what}, got {value!r}")
        return [float(x) for x in value]
    if not isinstance(value, tuple | list):
        raise ValueError(f"{name} must be {what}, got {value!r}")
    bad = [x for x in value if not is_number(x)]
    if bad:
        raise ValueError(
            f"{name} must be {what}, got {value!r} ({bad[0]!r} is a {type(bad[0]).__name__})"
        )
    return [float(x) for x in value]


def as_agents(name: str, value: Any, n: int | None = None) -> Agents:
    """``value`` as one finite float per agent (length N >= 2, or ``n`` if given), or
    ValueError naming ``name`` and the value."""
    vals = _numbers(name, value, "a sequence of numbers (one per agent)")
    if vals is None or len(vals) < 2:
        raise ValueError(
            f"{name} must have one value per agent (a sequence of length N >= 2), got {value!r}"
        )
    if n is not None and len(vals) != n:
        raise ValueError(
            f"{name} has {len(vals)} values but mu has {n}: every per-agent argument needs "
            f"one value per agent, got {name} = {value!r}"
        )
    if not all(math.isfinite(x) for x in vals):
        raise ValueError(f"{name} must be finite, got {vals}")
    return tuple(vals)


def as_shares(name: str, value: Any, n: int) -> Agents:
    """A crosstalk share ρ ∈ [0, 1): one number for every agent, or one per agent."""
    vals = _numbers(name, value, f"a number or one number per agent ({n} agents)")
    if vals is None:
        vals = [float(value)] * n
    elif len(vals) != n:
        raise ValueError(
            f"{name} must be a number or one number per agent ({n} agents), got {value!r}"
        )
    if not all(math.isfinite(x) and 0.0 <= x < 1.0 for x in vals):
        raise ValueError(f"{name} must lie in [0, 1) (a share of mu_bar_i), got {vals}")
    return tuple(vals)


def check_inputs(
    *, mu: Agents, eta: Agents, delta: Agents, R: Agents, r_star: float, eps: float
) -> None:
    """Sign checks shared by the solver and the design record (ValueError with the values)."""
    for name, vals in (("mu", mu), ("eta", eta), ("R", R)):
        if min(vals) <= 0:
            raise ValueError(f"{name} must be positive for every agent, got {list(vals)}")
    if min(delta) < 0:
        raise ValueError(f"delta (sensing-error bounds Delta_i) must be >= 0, got {list(delta)}")
    if r_star <= 0:
        raise ValueError(f"r_star must be positive, got {r_star}")
    if eps <= 0:
        raise ValueError(f"eps must be positive, got {eps}")


def check_hold_margin(hold: Any, speed_margin: Any) -> tuple[float, float]:
    """(hold, speed_margin) as finite floats >= 0, or ValueError naming the bad one."""
    hold = as_scalar("hold", hold)
    speed_margin = as_scalar("speed_margin", speed_margin)
    if hold < 0:
        raise ValueError(f"hold must be >= 0 s (0 = continuous time), got {hold}")
    if speed_margin < 0:
        raise ValueError(f"speed_margin must be >= 0 m/s, got {speed_margin}")
    return hold, speed_margin


def others_max(values: Agents) -> Agents:
    """max_{j≠i} values_j per agent, in O(N): the largest value, and for the agent holding
    it the largest of the others (the same numbers as the O(N²) definition)."""
    n = len(values)
    top = max(range(n), key=values.__getitem__)
    second = max(values[j] for j in range(n) if j != top)
    return tuple(second if i == top else values[top] for i in range(n))


def check_k_hold(k: Agents, hold: float) -> None:
    """InfeasibleDesignError unless k_i h <= 1 for every agent (Lemma 3.1 under the hold)."""
    for i in range(len(k)):
        if k[i] * hold > 1.0:
            raise InfeasibleDesignError(
                f"k_{i + 1} * hold = {k[i]:.6g} * {hold:.6g} = {k[i] * hold:.6g} > 1: the "
                f"discrete velocity bound of Lemma 3.1 needs k_i h <= 1 (use a shorter hold, "
                f"i.e. more substeps)"
            )
