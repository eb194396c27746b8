"""TorchRL front: the colav env, plain or shielded, as a TorchRL ``PettingZooWrapper``.

Needs the ``torchrl`` extra. The wrapper is TorchRL's own; this module only builds it the
same way everywhere (the training script, the BenchMARL task, the tests) and reads the
safety metrics back out of a rollout.

Layout of a TensorDict from :func:`make_env` (T steps, the single group ``"agent"`` of
both agents, n = ``n_dof``):

| key                                  | shape       | meaning                          |
|--------------------------------------|-------------|----------------------------------|
| ``("agent", "observation")``         | (T, 2, 3n+3)| the env's observation table      |
| ``("agent", "action")``              | (T, 2, n)   | in [-1, 1]                       |
| ``("next", "agent", "reward")``      | (T, 2, 1)   | per-agent reward                 |
| ``("next", "agent", "info", KEY)``   | (T, 2)      | float32, every key of ``INFO``   |
| ``"state"``                          | (T, 6n)     | the true global state            |
| ``("next", "done")``                 | (T, 1)      | episode ended (any agent)        |

The info keys come from the env's own ``info_keys`` (the plain env's
:data:`colav_env.BASE_INFO_KEYS`, plus :data:`colav_env.SHIELD_INFO_KEYS` when shielded):
all floats, present at reset and at every step, which is what the wrapper needs to build
its info specs from the reset infos.

>>> from colav_env.torchrl import make_env
>>> env = make_env(shield=True, seed=0)
>>> td = env.rollout(5)
>>> td["next", "agent", "info", "shield_active"].shape
torch.Size([5, 2])
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from typing import Any

import torch
from tensordict import TensorDictBase
from torchrl.envs.libs.pettingzoo import PettingZooWrapper

from colav_env import colav_v0
from colav_env.env import BASE_INFO_KEYS, SHIELD_INFO_KEYS

__all__ = ["GROUP", "info_keys", "make_env", "env_factory", "rollout_metrics"]

#: the TorchRL group holding both agents (PettingZooWrapper's default for agent_0, agent_1)
GROUP = "agent"


def info_keys(shield: bool) -> tuple[str, ...]:
    """The info keys a rollout of :func:`make_env` carries under ``(GROUP, "info")``."""
    return BASE_INFO_KEYS + (SHIELD_INFO_KEYS if shield else ())


def make_env(
    *,
    shield: bool = True,
    seed: int | None = None,
    device: str | torch.device = "cpu",
    design=None,
    strict: bool = True,
    **options: Any,
) -> PettingZooWrapper:
    """One colav env as a TorchRL env, with the global state (``return_state=True``).

    :param shield: wrap the env in :class:`shields.AvoidanceShield` first
    :param seed: passed to the wrapper, which resets the env with it once at construction
    :param device: TorchRL device of the env's tensors
    :param design: the shield's :class:`shields.Design` (``None`` solves it for the env)
    :param strict: the shield's ``strict`` (raise when a hypothesis of Theorem 4.1 fails)
    :param options: :func:`colav_env.colav_v0.parallel_env` keyword arguments
        (``max_cycles``, ``scenario``, ``config``, ...)
    """
    pz_env = colav_v0.parallel_env(**options)
    if shield:
        from shields import AvoidanceShield

        pz_env = AvoidanceShield(pz_env, design, strict=strict)
    elif design is not None:
        raise ValueError("a shield design was given with shield=False; drop one of the two")
    with warnings.catch_warnings():
        # TorchRL warns on every construction that it was tested with pettingzoo 1.24.3;
        # this project tests the integration itself (tests/test_torchrl.py)
        warnings.filterwarnings("ignore", message="PettingZoo in TorchRL is tested")
        return PettingZooWrapper(pz_env, return_state=True, seed=seed, device=device)


def env_factory(**kwargs: Any) -> Callable[[], PettingZooWrapper]:
    """A no-argument constructor of :func:`make_env` (for ``SerialEnv`` / ``ParallelEnv``)."""

    def factory() -> PettingZooWrapper:
        return make_env(**kwargs)

    return factory


def rollout_metrics(td: TensorDictBase) -> dict[str, float]:
    """Safety and return metrics of a rollout or collector batch (any leading batch dims).

    ``reward``: mean per-agent reward per step; ``cost``: fraction of steps that entered Ω
    (the safe-RL cost signal); ``episodes``: episodes that ended in ``td``;
    ``collision_rate``: fraction of those that ended in a collision (NaN when none ended);
    ``min_distance``: the smallest true distance seen [m]; with a shield also
    ``shield_active`` (mean fraction of substeps with avoidance on).
    """
    nxt = td.get("next")
    info = nxt.get((GROUP, "info"))
    done = nxt.get("done").squeeze(-1)
    # collision and cost are the same for both agents (a pair property): max over agents
    collision = info.get("collision").amax(-1) > 0.5
    episodes = int(done.sum())
    out = {
        "reward": float(nxt.get((GROUP, "reward")).mean()),
        "cost": float(info.get("cost").amax(-1).mean()),
        "episodes": float(episodes),
        "collision_rate": float((done & collision).sum()) / episodes if episodes else float("nan"),
        "min_distance": float(info.get("min_distance").min()),
    }
    if "shield_active" in info.keys():
        out["shield_active"] = float(info.get("shield_active").mean())
    return out
