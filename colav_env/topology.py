"""Who is whose neighbour, as data: the agents and static obstacles of a scene and the
neighbour table every kernel reads.

An *entity* is an agent (index 0..N−1) or a static obstacle (index N..N+K−1). Agent i has
M = N − 1 + K neighbour slots: first the other agents in increasing index (slot m holds agent
m for m < i, else m + 1 — the paper's two agents see each other in slot 0), then the
obstacles in the order given. :class:`Topology` holds that table; the measurement, the
detection, the monitor, the observations and every controller read it, and nothing else
computes "the other agent".

An obstacle is a ball B(c, ρ) that never moves and never cooperates. Distances to it are
taken to its surface: agent i's distance to obstacle o is ‖q_i − c_o‖ − ρ_o, and everything
the env says of an agent's distance to a neighbour (detection within R_i, a collision
within r*, the ``cost`` radius) reads that distance for an obstacle. ``docs/obstacles.md``
derives why the paper's law keeps ‖q_i − c_o‖ − ρ_o > r.
"""

from __future__ import annotations

import math
from collections import namedtuple
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = [
    "AGENT",
    "OBSTACLE",
    "MAX_OBSTACLES",
    "Obstacle",
    "Topology",
    "as_obstacles",
    "topology",
]

#: the kinds of a neighbour slot (:attr:`Topology.kind`)
AGENT, OBSTACLE = 0, 1
#: the most static obstacles one env may hold (each agent measures every one each substep)
MAX_OBSTACLES = 1024
#: largest |coordinate| of an obstacle's centre and largest radius [m]: squares stay finite
_MAX_COORDINATE = 1e9


@dataclass(frozen=True)
class Obstacle:
    """A static ball B(centre, radius) (a disc in 2-D).

    :param centre: its centre (n,) [m]
    :param radius: ρ > 0 [m]; an agent's distance to the obstacle is to its surface
    """

    centre: tuple[float, ...]
    radius: float

    def __post_init__(self) -> None:
        try:
            c = np.asarray(self.centre, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(
                f"an obstacle's centre must be real numbers, got {self.centre!r}"
            ) from None
        if c.ndim != 1 or c.size < 1 or not np.isfinite(c).all():
            raise ValueError(f"an obstacle's centre must be a finite vector, got {self.centre!r}")
        if np.abs(c).max() > _MAX_COORDINATE:
            raise ValueError(
                f"an obstacle's centre {c.tolist()} has a coordinate beyond "
                f"+-{_MAX_COORDINATE:g} m; distances would overflow"
            )
        r = self.radius
        ok = isinstance(r, (int, float, np.integer, np.floating)) and not isinstance(r, bool)
        if not (ok and math.isfinite(r) and 0 < r <= _MAX_COORDINATE):
            raise ValueError(
                f"an obstacle's radius must be a finite number in (0, {_MAX_COORDINATE:g}] m, "
                f"got {r!r}"
            )
        object.__setattr__(self, "centre", tuple(float(x) for x in c))
        object.__setattr__(self, "radius", float(r))

    @property
    def n_dof(self) -> int:
        """The dimension n of its centre."""
        return len(self.centre)


def as_obstacles(items: Any) -> tuple[Obstacle, ...]:
    """``items`` as a tuple of :class:`Obstacle`: each an :class:`Obstacle`, a
    ``(centre, radius)`` pair or a ``{"centre": ..., "radius": ...}`` mapping."""
    if items is None:
        return ()
    if isinstance(items, (str, bytes)) or not isinstance(items, Sequence):
        raise ValueError(
            f"obstacles must be a sequence of (centre, radius) pairs or Obstacle, got {items!r}"
        )
    out = []
    for k, item in enumerate(items):
        if isinstance(item, Obstacle):
            out.append(item)
        elif isinstance(item, dict) and set(item) == {"centre", "radius"}:
            out.append(Obstacle(item["centre"], item["radius"]))
        elif isinstance(item, (tuple, list)) and len(item) == 2:
            out.append(Obstacle(item[0], item[1]))
        else:
            raise ValueError(
                f"obstacle {k} must be an Obstacle or a (centre, radius) pair, got {item!r}"
            )
    if len(out) > MAX_OBSTACLES:
        raise ValueError(f"{len(out)} obstacles exceed MAX_OBSTACLES = {MAX_OBSTACLES}")
    return tuple(out)


#: the neighbour table of N agents and K obstacles, built once from the config
#: (:func:`topology`): ``others`` (N, M) int64, the entity in each of agent i's M = N − 1 + K
#: slots; ``kind`` (N, M) int8, :data:`AGENT` or :data:`OBSTACLE`; ``radius`` (N, M), 0 for
#: an agent, ρ for an obstacle [m]; ``slot`` (N, N) int64, agent j's slot in agent i's row
#: (−1 on the diagonal); ``centres`` (max(K, 1), n) the obstacles' centres [m]
Topology = namedtuple("Topology", "others kind radius slot centres")


def topology(n_agents: int, obstacles: Sequence[Obstacle] = (), n_dof: int = 2) -> Topology:
    """The neighbour table of ``n_agents`` agents and ``obstacles`` (module docstring)."""
    N, K = int(n_agents), len(obstacles)
    M = N - 1 + K
    others = np.empty((N, max(M, 1)), dtype=np.int64)
    kind = np.zeros((N, max(M, 1)), dtype=np.int8)
    radius = np.zeros((N, max(M, 1)))
    slot = np.full((N, N), -1, dtype=np.int64)
    for i in range(N):
        m = 0
        for j in range(N):
            if j != i:
                others[i, m] = j
                slot[i, j] = m
                m += 1
        for o, ob in enumerate(obstacles):
            others[i, m] = N + o
            kind[i, m] = OBSTACLE
            radius[i, m] = ob.radius
            m += 1
    centres = np.zeros((max(K, 1), n_dof))
    for o, ob in enumerate(obstacles):
        if ob.n_dof != n_dof:
            raise ValueError(
                f"obstacle {o}'s centre {list(ob.centre)} has {ob.n_dof} coordinates; the "
                f"agents have n_dof = {n_dof}"
            )
        centres[o] = ob.centre
    for a in (others, kind, radius, slot, centres):
        a.setflags(write=False)
    return Topology(others, kind, radius, slot, centres)
