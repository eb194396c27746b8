"""colav_env: double-integrator agents with bounded sensing error (PettingZoo); two, as in
the paper. The shield and its fronts are in :mod:`shields`, which builds on this package.

>>> from colav_env import colav_v0
>>> env = colav_v0.parallel_env()
"""

from __future__ import annotations

from colav_env import colav_v0, sensing
from colav_env.colav_v0 import env, parallel_env, raw_env
from colav_env.config import AgentConfig, EnvConfig, RewardConfig, make_config
from colav_env.controller import Controller
from colav_env.core import BatchedCore
from colav_env.env import BASE_INFO_KEYS, ColavParallelEnv

__all__ = [
    "colav_v0",
    "sensing",
    "env",
    "parallel_env",
    "raw_env",
    "AgentConfig",
    "EnvConfig",
    "RewardConfig",
    "make_config",
    "BatchedCore",
    "ColavParallelEnv",
    "Controller",
    "BASE_INFO_KEYS",
    "make_vec_env",
    "ColavVecEnv",
]


def __getattr__(name: str):
    # the SB3 VecEnv needs stable-baselines3 (and torch): import it only when asked for
    if name in ("make_vec_env", "ColavVecEnv"):
        from colav_env import vec_env

        return getattr(vec_env, name)
    if name in _MOVED:
        raise AttributeError(
            f"colav_env.{name} moved to {_MOVED[name]} (shields builds on colav_env)"
        )
    raise AttributeError(f"module 'colav_env' has no attribute {name!r}")


_MOVED = {
    "ColavSingleEnv": "shields.ColavSingleEnv",
    "register_gymnasium": "shields.register_gymnasium",
    "SHIELD_INFO_KEYS": "shields.SHIELD_INFO_KEYS",
}


def _register() -> None:
    from pettingzoo import aec_registry, parallel_registry, register

    if "colav/Colav-v0" not in parallel_registry:
        register("parallel", "colav/Colav-v0", entry_point="colav_env.colav_v0:parallel_env")
    if "colav/Colav-v0" not in aec_registry:
        register("aec", "colav/Colav-v0", entry_point="colav_env.colav_v0:env")


_register()
