"""The shielded SB3 VecEnv: :class:`colav_env.vec_env.ColavVecEnv` with the law as its
controller (needs stable-baselines3)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from colav_env.config import EnvConfig, make_config
from colav_env.vec_env import ColavVecEnv
from colav_env.vec_env import make_vec_env as _make_vec_env
from shields.conditions import Design
from shields.shield import checked_controller

__all__ = ["make_vec_env"]


def make_vec_env(
    n_scenes: int,
    design: Design | None = None,
    *,
    shielded: Sequence[str] | None = None,
    strict: bool = True,
    seed: int | None = None,
    config: EnvConfig | None = None,
    **env_kwargs: Any,
) -> ColavVecEnv:
    """A shielded :class:`colav_env.vec_env.ColavVecEnv` of ``n_scenes`` scenes.

    :param n_scenes: number of scenes
    :param design: the :class:`shields.Design`; ``None`` solves it for the env
        (:func:`shields.design_for`)
    :param shielded: the names of the agents that apply the law (``None``: all)
    :param strict: raise (True) or warn when a hypothesis of Theorem 4.1 fails
    :param seed: if given, the next ``reset()`` seeds scene b with ``seed + b``
    :param config: a base :class:`colav_env.EnvConfig`
    :param env_kwargs: the same options as ``colav_v0.parallel_env``
    """
    cfg = make_config(config, **env_kwargs)
    _, controller = checked_controller(cfg, design, strict=strict, shielded=shielded, stacklevel=2)
    return _make_vec_env(n_scenes, seed=seed, config=cfg, controller=controller)
