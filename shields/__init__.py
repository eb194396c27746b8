"""shields: the avoidance law of eqs. (2)–(5), its design solver for (9)–(10), and the
PettingZoo shield that runs it at every physics substep.

>>> from colav_env import colav_v0
>>> from shields import AvoidanceShield
>>> env = AvoidanceShield(colav_v0.parallel_env())
>>> round(env.design.r, 2)
2.3
"""

from __future__ import annotations

from shields import law
from shields.design import Design, InfeasibleDesignError, design
from shields.shield import (
    AvoidanceShield,
    ShieldController,
    design_for,
    hypothesis_problems,
    install,
)

__all__ = [
    "law",
    "Design",
    "InfeasibleDesignError",
    "design",
    "design_for",
    "AvoidanceShield",
    "ShieldController",
    "hypothesis_problems",
    "install",
]
