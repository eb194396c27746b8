"""shields: the avoidance law of eqs. (2)–(5), its design solver for (9)–(10), and the
PettingZoo shield that runs it at every physics substep; the crowd rule for any number of
agents (:class:`CrowdShield`, :func:`crowd_design`, ``docs/crowds.md``); the CBF-QP baseline
(:class:`CBFShield`, :func:`cbf_controller`, ``docs/baselines.md``); the shielded fronts (the SB3
VecEnv :func:`make_vec_env`, the Gymnasium single-agent env :class:`ColavSingleEnv`, the
TorchRL env :func:`shields.torchrl.make_env`).

>>> from colav_env import colav_v0
>>> from shields import AvoidanceShield
>>> env = AvoidanceShield(colav_v0.parallel_env())
>>> round(env.design.r, 2)
2.3
"""

from __future__ import annotations

from shields import law
from shields.arrays import shield_filter
from shields.cbf import CBFShield, cbf_controller
from shields.conditions import Design, InfeasibleDesignError, design
from shields.crowd import CrowdDesign, CrowdShield, crowd_controller, crowd_design
from shields.shield import (
    SHIELD_INFO_KEYS,
    AvoidanceShield,
    checked_controller,
    design_for,
    design_of,
    hypothesis_problems,
    install,
    shield_controller,
)
from shields.single import ColavSingleEnv, register_gymnasium

__all__ = [
    "law",
    "filter",
    "Design",
    "InfeasibleDesignError",
    "design",
    "design_for",
    "design_of",
    "AvoidanceShield",
    "CBFShield",
    "cbf_controller",
    "CrowdShield",
    "CrowdDesign",
    "crowd_design",
    "crowd_controller",
    "SHIELD_INFO_KEYS",
    "checked_controller",
    "shield_controller",
    "hypothesis_problems",
    "install",
    "ColavSingleEnv",
    "register_gymnasium",
    "make_vec_env",
]


def __getattr__(name: str):
    if name == "make_vec_env":  # needs stable-baselines3 (and torch): imported when asked for
        from shields.vec_env import make_vec_env

        return make_vec_env
    if name == "ShieldController":
        raise AttributeError(
            "shields.ShieldController is gone: the law runs as an env controller, "
            "shields.shield_controller(config, design, shielded) (colav_env.controller)"
        )
    raise AttributeError(f"module 'shields' has no attribute {name!r}")


#: the law as an array function for any environment (:func:`shields.arrays.shield_filter`)
filter = shield_filter  # noqa: A001  (the name users call: shields.filter)

register_gymnasium()
