"""Scenarios: where the agents start and go, and the static obstacles of a scene.

:class:`Scenario` is the API (subclass it, pass an instance as ``scenario=``); the built-ins
are written on it: ``"random"`` (:class:`RandomCrossing`, drawn in compiled code from each
scene's own stream, :func:`colav_env.random_scene.reset_random_kernel`), ``"paper"``
(:class:`PaperScenario`), ``"circle"`` (:class:`Circle`) and ``"pillars"``
(:class:`Pillars`, the circle swap through static pillars).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from colav_env import paper
from colav_env.random_scene import reset_random_kernel
from colav_env.topology import Obstacle

__all__ = [
    "reset_random_kernel",
    "Scenario",
    "ScenarioContext",
    "RandomCrossing",
    "PaperScenario",
    "Circle",
    "Pillars",
    "BUILTIN",
    "resolve",
    "circle_radius",
]


# ---------------------------------------------------------------------- the scenario API
@dataclass(frozen=True)
class ScenarioContext:
    """What a scenario's :meth:`Scenario.reset` knows of the env it draws a scene for.

    :param n_agents: N
    :param n_dof: n
    :param arena: the config's ``arena`` half-width [m]
    :param clearance: starts (and goals) must be farther apart than this [m]: the config's
        ``start_min_distance`` or, behind a shield, its largest conflict radius if larger
    :param obstacle_clearance: a start's distance to an obstacle's surface must exceed this
        [m] (a goal's: the ``cost`` radius r)
    :param obstacles: every obstacle of the scene (the scenario's and the config's)
    :param config: the whole :class:`colav_env.EnvConfig`
    """

    n_agents: int
    n_dof: int
    arena: float
    clearance: float
    obstacle_clearance: float
    obstacles: tuple[Obstacle, ...]
    config: Any


class Scenario:
    """A scene as data: where the N agents start and go, and its static obstacles.

    Subclass it (in the spirit of MPE2's ``BaseScenario`` and VMAS's scenario hooks) and
    pass an instance as ``scenario=``; the env calls :meth:`obstacles` once and
    :meth:`reset` at every reset of a scene, and checks what they return (shapes, finite
    values, the starts' separation from each other and from the obstacles, the theorem's
    hypotheses) with a ``ValueError`` naming the scenario and the values::

        import numpy as np
        from colav_env import colav_v0
        from colav_env.scenarios import Scenario


        class Swap(Scenario):
            name = "swap"

            def obstacles(self, config):
                return [((0.0, 0.0), 1.0)]  # a pillar between them

            def reset(self, ctx, rng):
                y = rng.uniform(-1.0, 1.0)  # every draw from the scene's own stream
                starts = np.array([[-8.0, y], [8.0, -y]])
                return starts, -starts


        env = colav_v0.parallel_env(scenario=Swap())

    ``rng`` is a ``numpy.random.Generator`` seeded from the scene's own stream, so a seeded
    reset gives the same scene bit for bit and no other scene's draws change. Reward terms
    stay the env's (:class:`colav_env.RewardConfig`).
    """

    #: a short label for messages, reprs and result files
    name: str = "custom"
    #: whether the scenario works for N agents (False: only the paper's two)
    any_n: bool = True

    def obstacles(self, config) -> Sequence[Any]:
        """The scene's static obstacles: :class:`colav_env.topology.Obstacle` or
        ``(centre, radius)`` pairs (default: none). Called once, at construction."""
        return ()

    def reset(self, ctx: ScenarioContext, rng: np.random.Generator) -> tuple[Any, Any]:
        """Starts and goals, each (N, n) [m], for a new episode (agents start at rest)."""
        raise NotImplementedError(f"scenario {self.name!r} must define reset(ctx, rng)")

    def extent(self, ctx: ScenarioContext) -> float:
        """A half-width [m] of the cube that holds every start and goal (default: the
        arena's); the env refuses a reset outside it, and its observation bounds rest on it."""
        return ctx.arena

    def check(self, config) -> None:
        """Raise ``ValueError`` if the scenario cannot serve ``config`` (default: only
        :attr:`any_n`)."""
        if not self.any_n and config.n_agents != 2:
            raise ValueError(
                f"scenario {self.name!r} is for two agents; got {config.n_agents} agents"
            )

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r})"


class RandomCrossing(Scenario):
    """``"random"``: straight paths through a common random point (so the agents interact),
    starts and goals inside the arena and apart by the clearance (:func:`reset_random_kernel`,
    drawn for all scenes at once in compiled code)."""

    name = "random"

    def reset(self, ctx: ScenarioContext, rng: np.random.Generator):
        raise NotImplementedError("the random scenario is drawn by the core, in compiled code")


class PaperScenario(Scenario):
    """``"paper"``: Sec. V exactly: agent 1 from (−S, …, −S) to (S, …, S), agent 2 the other
    way (N = 2 only)."""

    name = "paper"
    any_n = False
    _no_draw = True

    def extent(self, ctx: ScenarioContext) -> float:
        return max(ctx.arena, paper.START)

    def check(self, config) -> None:
        if config.n_agents != 2:
            raise ValueError(
                f"scenario 'paper' is the paper's two-agent example (Sec. V); got "
                f"{config.n_agents} agents: use scenario='circle' or 'random' for N agents"
            )

    def reset(self, ctx: ScenarioContext, rng: np.random.Generator):
        n = ctx.n_dof
        q0 = np.array([np.full(n, -paper.START), np.full(n, paper.START)])
        return q0, q0[::-1].copy()


def circle_radius(ctx: ScenarioContext) -> float:
    """Radius [m] of the circle scenarios: ``arena``, or more so that neighbours on the
    circle (chord 2ρ sin(π/N)) start 10% farther apart than the clearance."""
    need = 1.1 * ctx.clearance / (2.0 * math.sin(math.pi / ctx.n_agents))
    return float(max(ctx.arena, need))


class Circle(Scenario):
    """``"circle"``: N agents evenly on a circle (a random rotation of the formation), each
    bound for the antipodal point, at rest (n ≥ 2)."""

    name = "circle"
    #: the formation's phase is one U[0, 1) draw from the scene's own stream
    _phase_draw = True

    def extent(self, ctx: ScenarioContext) -> float:
        return circle_radius(ctx)

    def check(self, config) -> None:
        if config.n_dof < 2:
            raise ValueError(f"scenario 'circle' needs n_dof >= 2, got n_dof={config.n_dof}")

    def reset(self, ctx: ScenarioContext, rng: np.random.Generator):
        return circle_points(ctx, float(rng.random()))


def circle_points(ctx: ScenarioContext, u: float) -> tuple[np.ndarray, np.ndarray]:
    """The circle formation at phase 2πu: starts on the circle, goals antipodal."""
    N, n = ctx.n_agents, ctx.n_dof
    ang = 2.0 * np.pi * u + 2.0 * np.pi * np.arange(N) / N
    q0 = np.zeros((N, n))
    q0[:, 0], q0[:, 1] = np.cos(ang), np.sin(ang)
    q0 *= circle_radius(ctx)
    return q0, -q0


class Pillars(Scenario):
    """``"pillars"``: the circle swap around static pillars: one at the centre, where every
    straight path crosses, so no agent reaches its goal on a straight line, and optionally
    a ring of more (n ≥ 2).

    The law keeps an agent's *measured* surface distance ≥ h_i = r̄_i + Δ_i (about 5.4 m at
    the paper's numbers) before its objective acts at all, so a lane between two pillars
    must be wider than about 2 h_i to be passable: ``ring`` pillars need a large
    ``arena``. The circle's radius is the one without a shield (a scene's obstacles may not
    depend on the shield); a shield whose conflict radius does not fit between the circle
    and the pillars is refused at reset, with the values.

    :param radius: each pillar's radius ρ [m]
    :param ring: pillars evenly on a ring around the centre (0: the central pillar alone)
    :param ring_fraction: the ring's radius as a fraction of the circle's
    """

    name = "pillars"
    _phase_draw = True

    def __init__(self, radius: float = 1.0, ring: int = 0, ring_fraction: float = 0.5) -> None:
        if not (isinstance(radius, (int, float)) and math.isfinite(radius) and radius > 0):
            raise ValueError(f"Pillars radius must be a finite number > 0, got {radius!r}")
        if isinstance(ring, bool) or not isinstance(ring, int) or ring < 0:
            raise ValueError(f"Pillars ring must be an int >= 0, got {ring!r}")
        if not (isinstance(ring_fraction, (int, float)) and 0 < ring_fraction < 1):
            raise ValueError(f"Pillars ring_fraction must be in (0, 1), got {ring_fraction!r}")
        self.radius = float(radius)
        self.ring = ring
        self.ring_fraction = float(ring_fraction)

    def check(self, config) -> None:
        Circle.check(self, config)

    def extent(self, ctx: ScenarioContext) -> float:
        return circle_radius(ctx)

    def obstacles(self, config) -> list:
        n = config.n_dof
        ctx = ScenarioContext(config.n_agents, n, config.arena, config.start_min_distance,
                              config.r_star, (), config)  # fmt: skip
        ring = self.ring_fraction * circle_radius(ctx)
        out = [(np.zeros(n), self.radius)]
        for p in range(self.ring):
            a = 2.0 * math.pi * (p + 0.5) / self.ring
            c = np.zeros(n)
            c[0], c[1] = ring * math.cos(a), ring * math.sin(a)
            out.append((c, self.radius))
        return out

    def reset(self, ctx: ScenarioContext, rng: np.random.Generator):
        return circle_points(ctx, float(rng.random()))

    def __repr__(self) -> str:
        return (
            f"Pillars(radius={self.radius!r}, ring={self.ring!r}, "
            f"ring_fraction={self.ring_fraction!r})"
        )


#: the built-in scenarios by name
BUILTIN = {"random": RandomCrossing, "paper": PaperScenario, "circle": Circle,
           "pillars": Pillars}  # fmt: skip


def resolve(scenario: Any) -> Scenario:
    """``scenario`` (a built-in's name or a :class:`Scenario`) as a :class:`Scenario`."""
    if isinstance(scenario, str):
        if scenario not in BUILTIN:
            raise ValueError(f"scenario must be one of {tuple(BUILTIN)}, got {scenario!r}")
        return BUILTIN[scenario]()
    if isinstance(scenario, Scenario):
        return scenario
    raise ValueError(
        f"scenario must be a name {tuple(BUILTIN)} or a colav_env.scenarios.Scenario "
        f"instance (with reset(ctx, rng)), got {scenario!r}"
    )
