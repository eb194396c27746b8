"""The shielded SB3 VecEnv: :class:`colav_env.vec_env.ColavVecEnv` with the law (or the crowd
rule) as its controller (needs stable-baselines3)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from colav_env.config import EnvConfig, make_config
from colav_env.vec_env import ColavVecEnv
from colav_env.vec_env import make_vec_env as _make_vec_env
from shields.conditions import Design
from shields.crowd import CrowdDesign, crowd_controller
from shields.shield import checked_controller

__all__ = ["make_vec_env", "RULES"]


#: the safety layers :func:`make_vec_env` runs: the paper's law and the crowd rule
RULES = ("law", "crowd")


def make_vec_env(
    n_scenes: int,
    design: Design | CrowdDesign | None = None,
    *,
    rule: str = "law",
    shielded: Sequence[str] | None = None,
    strict: bool = True,
    seed: int | None = None,
    config: EnvConfig | None = None,
    **env_kwargs: Any,
) -> ColavVecEnv:
    """A shielded :class:`colav_env.vec_env.ColavVecEnv` of ``n_scenes`` scenes.

    :param n_scenes: number of scenes
    :param design: the :class:`shields.Design` (``rule="law"``) or
        :class:`shields.CrowdDesign` (``rule="crowd"``); ``None`` solves it for the env
        (:func:`shields.design_for`, :func:`shields.crowd_design`)
    :param rule: ``"law"``, the paper's eqs. (2)-(5), or ``"crowd"``, the crowd rule of
        ``docs/crowds.md``
    :param shielded: the names of the agents that apply the law (``None``: all)
    :param strict: raise (True) or warn when a hypothesis of the rule's guarantee fails
    :param seed: if given, the next ``reset()`` seeds scene b with ``seed + b``
    :param config: a base :class:`colav_env.EnvConfig`
    :param env_kwargs: the same options as ``colav_v0.parallel_env``
    """
    if rule not in RULES:
        raise ValueError(f"rule must be one of {RULES}, got {rule!r}")
    cfg = make_config(config, **env_kwargs)
    if rule == "crowd":
        controller = crowd_controller(cfg, design, strict=strict, shielded=shielded)
    else:
        _, controller = checked_controller(
            cfg, design, strict=strict, shielded=shielded, stacklevel=2
        )
    return _make_vec_env(n_scenes, seed=seed, config=cfg, controller=controller)
