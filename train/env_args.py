"""The env options of every ``train`` CLI, declared once (issue 20).

:class:`EnvArgs` is a base of each CLI's ``Args`` dataclass (as
:class:`train.ray_cluster.RayArgs` is of the evaluation CLIs'): ``--n-agents``,
``--scenario``, ``--max-cycles``, ``--R``, ``--obs-neighbours``, the reward weights
``--reward-*``, ``--obstacles`` and ``--sensing``, with one docstring (its ``--help``) and
one default each.
:meth:`EnvArgs.env_options` turns them into the keyword arguments of
``colav_env.config.make_config(**...)`` and ``colav_v0.parallel_env(**...)``, so every CLI
builds the env it is told to. A CLI that needs another default overrides the field in its
own ``Args`` (and says so there); one that cannot honour an option refuses it.

The shield's options (``--rule``, ``--crosstalk``) are not env options: the env is the same
whichever shield runs, so they stay with the CLIs that run a shield of their choosing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

__all__ = ["EnvArgs", "parse_obstacles", "parse_sensing", "SENSING_KINDS"]

#: the ``--sensing`` kinds: each agent's model (``paper``: agent i runs the paper's model of
#: agent i mod 2, Sec. V), and the value after the colon where the kind takes one [m or s]
SENSING_KINDS = {
    "paper": "the paper's models (agent 1 delayed 0.3 s; agent 2 0.2 s, noise 0.5 m, bias)",
    "exact": "no error (Delta = 0)",
    "noise": "uniform noise in the open ball of radius RHO m (noise:RHO)",
    "delay": "every other agent seen T s late (delay:T)",
    "tangent": "the tangent adversary of Lemma 4.1 at Delta m (tangent:DELTA)",
    "far": "every neighbour reported Delta m farther away (far:DELTA)",
    "greedy": "every neighbour moved Delta m off the observer's path ahead (greedy:DELTA)",
}


#: an obstacle as ``make_config(obstacles=...)`` takes it: (its centre (x, y) [m], its radius [m])
Obstacle = tuple[tuple[float, ...], float]


def parse_obstacles(text: str, *, flag: str = "--obstacles") -> list[Obstacle]:
    """The obstacles of ``text``, ``"0,0,1.5;4,2,1"``, as ``[((0.0, 0.0), 1.5), ((4.0, 2.0),
    1.0)]``: obstacles separated by semicolons, each its centre's coordinates then its radius
    [m], separated by commas (spaces around them are ignored).

    A ``ValueError`` names ``flag`` and the entry that is not one: empty, a value that is no
    number, fewer than three values (x, y, radius), a coordinate that is not finite, a radius
    that is not finite and > 0. Whether the centres have the agents' dimension is the env
    config's check.
    """
    out: list[Obstacle] = []
    for k, entry in enumerate(text.split(";")):
        if not entry.strip():
            raise ValueError(f"{flag} {text!r}: obstacle {k} is empty; give each obstacle as "
                             "X,Y,RADIUS, separated by ';'")  # fmt: skip
        where = f"{flag}: obstacle {k} ({entry.strip()!r})"
        values = []
        for part in entry.split(","):
            try:
                values.append(float(part))
            except ValueError:
                raise ValueError(f"{where}: {part.strip()!r} is not a number") from None
        if len(values) < 3:
            raise ValueError(f"{where} has {len(values)} value(s); want its centre's coordinates "
                             "then its radius, e.g. 4,2,1 (x, y, radius in m)")  # fmt: skip
        *centre, radius = values
        if not all(math.isfinite(c) for c in centre):
            raise ValueError(f"{where}: the centre's coordinates must be finite")
        if not (math.isfinite(radius) and radius > 0):
            raise ValueError(f"{where}: the radius must be finite and > 0, got {radius:g}")
        out.append((tuple(centre), radius))
    return out


def parse_sensing(text: str, *, flag: str = "--sensing"):
    """Every agent's sensing model from ``text``: ``paper`` (``None``: the env's default),
    ``exact``, or ``KIND:VALUE`` for ``noise``, ``delay``, ``tangent``, ``far``, ``greedy``
    (:data:`SENSING_KINDS`). A ``ValueError`` names ``flag``, the text and what is wrong."""
    from colav_env import sensing as s

    kind, _, raw = text.strip().partition(":")
    kind = kind.strip()
    if kind not in SENSING_KINDS:
        raise ValueError(f"{flag} {text!r}: the kind must be one of {', '.join(SENSING_KINDS)}")
    if kind in ("paper", "exact"):
        if raw:
            raise ValueError(f"{flag} {text!r}: {kind} takes no value")
        return None if kind == "paper" else s.Exact()
    try:
        value = float(raw)
    except ValueError:
        raise ValueError(
            f"{flag} {text!r}: {kind} needs a number after ':', e.g. {kind}:1.5"
        ) from None
    if not (math.isfinite(value) and value >= 0):
        raise ValueError(f"{flag} {text!r}: the value must be finite and >= 0, got {value:g}")
    if kind == "noise":
        return s.UniformNoise(value)
    if kind == "delay":
        return s.Delay(value)
    return s.TangentAdversary(value, mode="tangent" if kind == "tangent" else kind)


@dataclass(frozen=True)
class EnvArgs:
    """The env flags of a ``train`` CLI: a base of its ``Args``
    (:func:`train.cli.dataclass_parser` lists them after the CLI's own flags); the env is
    ``colav_v0.parallel_env(**args.env_options())``."""

    n_agents: int = 2
    """agents per scene N (N >= 2; N > 2: fixed-size observations of the K nearest
    neighbours, so one policy runs at any N)"""
    scenario: str = "random"
    """random (crossing paths), circle (N agents on a circle, goals antipodal), pillars (the
    circle swap around a static pillar) or paper (the paper's Sec. V, N = 2 only)"""
    max_cycles: int = 300
    """policy steps (0.05 s each) before an episode is truncated"""
    R: float | None = None
    """detection radius R_i of every agent [m] (None: the paper's 5.5 m; N > 3 agents need
    more for a feasible design with the paper's sensing, e.g. 7)"""
    obs_neighbours: int | None = None
    """K, the nearest detected neighbours an observation shows (None: 1 for two agents, 4
    otherwise); a policy runs at another N only with the same K"""
    reward_progress: float = 1.0
    """reward per metre of progress toward the own goal (colav_env.RewardConfig.progress)"""
    reward_success: float = 10.0
    """bonus to every agent when all are at their goals (RewardConfig.success)"""
    reward_collision: float = 20.0
    """penalty to every agent on a collision (RewardConfig.collision)"""
    reward_effort: float = 0.0
    """penalty per unit of squared action norm (RewardConfig.effort)"""
    reward_time: float = 0.0
    """penalty per policy step (RewardConfig.time)"""
    obstacles: str | None = field(default=None, metadata={"metavar": "X,Y,RADIUS;..."})
    """static obstacles every agent must keep clear of, separated by ';', each its centre's
    coordinates then its radius [m], separated by ',': 0,0,1.5;4,2,1 (None: none)"""

    sensing: str = "paper"
    """every agent's sensing model: paper (agent i runs the paper's model of agent i mod 2),
    exact, noise:RHO, delay:T, tangent:DELTA, far:DELTA or greedy:DELTA (the adversaries at
    their full bound)"""

    def __post_init__(self) -> None:
        if self.obstacles is not None:
            parse_obstacles(self.obstacles)  # a bad entry is refused with the command line
        parse_sensing(self.sensing)

    def env_options(self) -> dict[str, Any]:
        """The keyword arguments of ``make_config(**...)`` / ``colav_v0.parallel_env(**...)``:
        ``n_agents``, ``scenario``, ``max_cycles`` and ``reward`` (a
        :class:`colav_env.config.RewardConfig`) always; ``R``, ``obs_neighbours`` and
        ``obstacles`` (``[(centre, radius), ...]``) only when given (the env's own defaults
        otherwise)."""
        from colav_env.config import RewardConfig

        opts: dict[str, Any] = {
            "n_agents": self.n_agents,
            "scenario": self.scenario,
            "max_cycles": self.max_cycles,
            "reward": RewardConfig(
                progress=self.reward_progress,
                success=self.reward_success,
                collision=self.reward_collision,
                effort=self.reward_effort,
                time=self.reward_time,
            ),
        }
        if self.R is not None:
            opts["R"] = self.R
        if self.obs_neighbours is not None:
            opts["obs_neighbours"] = self.obs_neighbours
        if self.obstacles is not None:
            opts["obstacles"] = parse_obstacles(self.obstacles)
        model = parse_sensing(self.sensing)
        if model is not None:
            opts["sensing"] = model
        return opts
