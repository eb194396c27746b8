"""colav_v0: the versioned module, as PettingZoo's environment modules are laid out.

``parallel_env(**kwargs)`` is the native parallel env; ``env(**kwargs)`` its AEC view via
``parallel_to_aec``; ``raw_env`` the AEC conversion without PettingZoo's checking wrappers.
"""

from __future__ import annotations

from typing import Any

from pettingzoo.utils import wrappers
from pettingzoo.utils.conversions import parallel_to_aec

from colav_env.env import ColavParallelEnv

__all__ = ["parallel_env", "env", "raw_env", "ColavParallelEnv"]


def parallel_env(**kwargs: Any) -> ColavParallelEnv:
    """The parallel environment; see :class:`colav_env.env.ColavParallelEnv` for the spec."""
    return ColavParallelEnv(**kwargs)


def raw_env(**kwargs: Any):
    """The AEC conversion of :func:`parallel_env`, unwrapped."""
    return parallel_to_aec(parallel_env(**kwargs))


def env(**kwargs: Any):
    """The AEC environment with PettingZoo's order-enforcing wrapper."""
    return wrappers.OrderEnforcingWrapper(raw_env(**kwargs))
