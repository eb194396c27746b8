"""Sensing-error models: what agent *i* measures of agent *j*.

The paper (Sec. II-A) lets agent *i* sense agent *j* at ``q̂_j = q_j + d_i`` with
``‖d_i(t)‖ ≤ Δ_i`` for all *t*. A sensing model produces ``d_i`` at every physics substep
and declares the bound ``Δ_i`` it guarantees. The environment adds up those bounds, exposes
them, and the shield designs against them.

The protocol (any object with these members works, see :class:`SensingModel`):

``bound(eta_other) -> float``
    Δ contribution [m]. ``eta_other`` is the other agent's speed bound η_j [m/s]
    (Lemma 3.1), needed by delay-type errors whose size depends on how far *j* moves.
``history_substeps(h) -> int``
    How many past substeps of the other agent's position the model reads (0 if none).
    ``h`` is the physics substep [s].
``n_uniform(n) -> int``
    How many U[0, 1) numbers the model consumes per substep and scene, for an ``n``-DOF
    agent. The environment draws them from its own seeded Generator, so a model never
    touches global randomness.
``error(ctx) -> ndarray (B, n)``
    The error ``d_i`` at the current substep for every scene, from a
    :class:`SensingContext`.

Worked example of a user model (a worst-case adversary is :class:`TangentAdversary`)::

    @dataclass(frozen=True)
    class Quantized:
        step: float  # grid size [m]

        def bound(self, eta_other):       # rounding each axis moves at most step/2
            return 0.5 * self.step * math.sqrt(2)   # for n = 2

        def history_substeps(self, h):
            return 0

        def n_uniform(self, n):
            return 0

        def error(self, ctx):
            q = ctx.q_other
            return np.round(q / self.step) * self.step - q

Built-in models, and ``Sum``/``Scaled`` of them, compile into the step kernel
(:func:`compile_sensing`). A user-defined model's ``error`` runs in Python between the
compiled pieces of the same substep loop (:meth:`colav_env.core.BatchedCore.step`): slower,
with the same random stream and the same results to rounding.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from colav_env import paper
from colav_env.sensing_terms import (
    MAX_TERMS,
    T_BIAS,
    T_DELAY,
    T_FAR,
    T_GREEDY,
    T_NOISE,
    T_TANGENT,
    adversary_rows,
    greedy_rows,
    noise_rows,
)

__all__ = [
    "SensingContext",
    "SensingModel",
    "Exact",
    "Delay",
    "UniformNoise",
    "Bias",
    "Sum",
    "TangentAdversary",
    "Scaled",
    "paper_sensing",
    "check_model",
    "NotCompilable",
    "compile_sensing",
    "pack_terms",
]


@dataclass(frozen=True)
class SensingContext:
    """Everything a sensing model may read at one substep, for one observing agent.

    All arrays have a leading scene axis ``B``.

    :param q_self: observer's true position, (B, n) [m]
    :param v_self: observer's true velocity, (B, n) [m/s]
    :param q_other: observed agent's true position, (B, n) [m]
    :param v_other: observed agent's true velocity, (B, n) [m/s]
    :param past_other: ``past_other(k)`` is the observed agent's position ``k`` substeps
        ago, (B, n) [m]; before the episode started the agent is taken to have been at rest
        at its initial position. ``k`` must not exceed the model's ``history_substeps``.
    :param uniform: this model's U[0, 1) draws for this substep, (B, n_uniform)
    :param h: physics substep [s]
    """

    q_self: np.ndarray
    v_self: np.ndarray
    q_other: np.ndarray
    v_other: np.ndarray
    past_other: Callable[[int], np.ndarray]
    uniform: np.ndarray
    h: float


@runtime_checkable
class SensingModel(Protocol):
    """The sensing-model protocol; see the module docstring."""

    def bound(self, eta_other: float) -> float: ...

    def history_substeps(self, h: float) -> int: ...

    def n_uniform(self, n: int) -> int: ...

    def error(self, ctx: SensingContext) -> np.ndarray: ...


def check_model(model: object) -> None:
    """Raise ``TypeError`` if ``model`` lacks a member of the sensing protocol."""
    missing = [
        m for m in ("bound", "history_substeps", "n_uniform", "error") if not hasattr(model, m)
    ]
    if missing:
        raise TypeError(
            f"sensing model {model!r} lacks {', '.join(missing)}; see colav_env.sensing"
        )


def _nonneg_finite(name: str, value: float) -> float:
    value = float(value)
    if not math.isfinite(value) or value < 0:
        raise ValueError(f"{name} must be finite and >= 0, got {value}")
    return value


@dataclass(frozen=True)
class Exact:
    """No error: ``d_i = 0``, Δ contribution 0."""

    def bound(self, eta_other: float) -> float:
        return 0.0

    def history_substeps(self, h: float) -> int:
        return 0

    def n_uniform(self, n: int) -> int:
        return 0

    def error(self, ctx: SensingContext) -> np.ndarray:
        return np.zeros_like(ctx.q_other)


@dataclass(frozen=True)
class Delay:
    """The other agent is seen ``T`` seconds late (Sec. V): ``d_i = q_j(t − T) − q_j(t)``.

    Bound: ``η_j · T`` since ‖q̇_j‖ ≤ η_j (Lemma 3.1). ``T`` must be a whole number of physics
    substeps so the delayed position is an exact sample, never an interpolation.

    :param T: delay [s], >= 0
    """

    T: float

    def __post_init__(self) -> None:
        _nonneg_finite("Delay.T", self.T)

    def bound(self, eta_other: float) -> float:
        return float(eta_other) * self.T

    def history_substeps(self, h: float) -> int:
        k = round(self.T / h)
        if abs(k * h - self.T) > 1e-9 * max(1.0, self.T):
            raise ValueError(
                f"Delay.T = {self.T} s is not a whole number of physics substeps "
                f"h = {h} s (T/h = {self.T / h}); choose dt/substeps so that it is"
            )
        return int(k)

    def n_uniform(self, n: int) -> int:
        return 0

    def error(self, ctx: SensingContext) -> np.ndarray:
        k = self.history_substeps(ctx.h)
        return ctx.past_other(k) - ctx.q_other


@dataclass(frozen=True)
class UniformNoise:
    """Noise uniform in the open ball of radius ``rho`` (Sec. V's ζ), fresh every substep.

    :param rho: ball radius [m], >= 0; the Δ contribution
    """

    rho: float

    def __post_init__(self) -> None:
        _nonneg_finite("UniformNoise.rho", self.rho)

    def bound(self, eta_other: float) -> float:
        return self.rho

    def history_substeps(self, h: float) -> int:
        return 0

    def n_uniform(self, n: int) -> int:
        return 2 if n == 2 else 2 * ((n + 1) // 2) + 1  # polar in the plane, else Box-Muller

    def error(self, ctx: SensingContext) -> np.ndarray:
        out = np.empty_like(ctx.q_other, dtype=float)  # the compiled core's own sampler
        noise_rows(np.ascontiguousarray(ctx.uniform, dtype=float), out.shape[1], self.rho, out)
        return out


@dataclass(frozen=True)
class Bias:
    """A constant offset ``d_i = offset`` (Sec. V's −ξ: ``Bias((-0.2, 0.0))``).

    :param offset: the error vector [m]; its length must equal the number of DOF
    """

    offset: tuple[float, ...]

    def __post_init__(self) -> None:
        off = tuple(float(x) for x in self.offset)
        if not all(math.isfinite(x) for x in off):
            raise ValueError(f"Bias.offset must be finite, got {off}")
        object.__setattr__(self, "offset", off)

    def bound(self, eta_other: float) -> float:
        return float(np.linalg.norm(self.offset))

    def history_substeps(self, h: float) -> int:
        return 0

    def n_uniform(self, n: int) -> int:
        if len(self.offset) != n:
            raise ValueError(f"Bias.offset has {len(self.offset)} components, the env has n = {n}")
        return 0

    def error(self, ctx: SensingContext) -> np.ndarray:
        return np.broadcast_to(np.asarray(self.offset), ctx.q_other.shape).copy()


@dataclass(frozen=True)
class Sum:
    """The sum of several models' errors; its bound is the sum of theirs (triangle inequality).

    :param models: the component models, applied to the same context
    """

    models: tuple

    def __init__(self, *models: object) -> None:
        if len(models) == 1 and isinstance(models[0], Sequence):
            models = tuple(models[0])
        for m in models:
            check_model(m)
        object.__setattr__(self, "models", tuple(models))

    def bound(self, eta_other: float) -> float:
        return float(sum(m.bound(eta_other) for m in self.models))

    def history_substeps(self, h: float) -> int:
        return max((m.history_substeps(h) for m in self.models), default=0)

    def n_uniform(self, n: int) -> int:
        return sum(m.n_uniform(n) for m in self.models)

    def error(self, ctx: SensingContext) -> np.ndarray:
        n = ctx.q_other.shape[1]
        total = np.zeros_like(ctx.q_other)
        start = 0
        for m in self.models:
            k = m.n_uniform(n)
            sub = SensingContext(
                q_self=ctx.q_self,
                v_self=ctx.v_self,
                q_other=ctx.q_other,
                v_other=ctx.v_other,
                past_other=ctx.past_other,
                uniform=ctx.uniform[:, start : start + k],
                h=ctx.h,
            )
            total = total + m.error(sub)
            start += k
        return total


@dataclass(frozen=True)
class Scaled:
    """Another model's error multiplied by ``factor``; bound scales alike.

    Used to stress a shield beyond its design: ``Scaled(paper_model, 2.0)`` has twice the Δ
    while the shield keeps the design made for the original.

    :param model: the wrapped model
    :param factor: >= 0
    """

    model: object
    factor: float

    def __post_init__(self) -> None:
        check_model(self.model)
        _nonneg_finite("Scaled.factor", self.factor)

    def bound(self, eta_other: float) -> float:
        return self.factor * self.model.bound(eta_other)

    def history_substeps(self, h: float) -> int:
        return self.model.history_substeps(h)

    def n_uniform(self, n: int) -> int:
        return self.model.n_uniform(n)

    def error(self, ctx: SensingContext) -> np.ndarray:
        return self.factor * self.model.error(ctx)


@dataclass(frozen=True)
class TangentAdversary:
    """Worst-case error of size ``radius`` that maximises the angle between the true and the
    measured relative position (the extreme case of Lemma 4.1, Fig. 2-3).

    With ``q_ij = q_i − q_j`` at distance ``D > radius`` the measured relative position
    ``q̂_ij = q_ij − d`` is tangent to the error ball: ``d = (Δ²/D) e + Δ√(1 − Δ²/D²) p`` where
    ``e = q_ij / D`` and ``p`` is the unit vector orthogonal to ``e`` in the plane of ``e`` and
    the first axis not parallel to it (rotated by ``side``). Then ‖d‖ = Δ and
    ``∠(q_ij, q̂_ij) = asin(Δ/D)``. For ``D ≤ radius`` the error points straight at the
    observer, ``d = Δ e`` (the measurement moves ``radius`` closer to it).

    ``mode="far"`` instead reports the other agent ``radius`` farther away (``d = −Δ e``),
    delaying the avoidance as long as the bound allows.

    ``mode="greedy"`` reports the other agent at the point of its error ball farthest from
    the observer's straight path ahead (the ray q_i + σ q̇_i/‖q̇_i‖, σ ≥ 0): moved Δ off the
    line when it is ahead, straight away when it is behind or the observer is at rest. It
    makes every neighbour look out of the way of where the observer is going (the attack on
    a rule that checks the observer's own path, :mod:`shields.crowd`).

    :param radius: Δ contribution [m], >= 0
    :param mode: ``"tangent"``, ``"far"`` or ``"greedy"``
    :param side: +1 or -1, which way the tangent error rotates the measurement
    """

    radius: float
    mode: str = "tangent"
    side: int = 1

    def __post_init__(self) -> None:
        _nonneg_finite("TangentAdversary.radius", self.radius)
        if self.mode not in ("tangent", "far", "greedy"):
            raise ValueError(
                f"TangentAdversary.mode must be 'tangent', 'far' or 'greedy', got {self.mode!r}"
            )
        if self.side not in (1, -1):
            raise ValueError(f"TangentAdversary.side must be +1 or -1, got {self.side!r}")

    def bound(self, eta_other: float) -> float:
        return self.radius

    def history_substeps(self, h: float) -> int:
        return 0

    def n_uniform(self, n: int) -> int:
        return 0

    def error(self, ctx: SensingContext) -> np.ndarray:
        rel = np.ascontiguousarray(ctx.q_self - ctx.q_other, dtype=float)
        out = np.empty_like(rel)  # the compiled core's own formula
        if self.mode == "greedy":
            vel = np.ascontiguousarray(np.broadcast_to(ctx.v_self, rel.shape), dtype=float)
            greedy_rows(-rel, vel, self.radius, float(self.side), out)
            return out
        adversary_rows(rel, self.radius, self.mode == "far", float(self.side), out)
        return out


def paper_sensing(n: int = 2) -> tuple[object, object]:
    """The sensing of Sec. V: agent 1 sees agent 2 0.3 s late; agent 2 sees agent 1 0.2 s late
    plus noise uniform in the 0.5 m disc minus the constant ξ = (0.2, 0) m.

    For ``n != 2`` the bias is (−0.2, 0, …, 0).
    """
    xi = np.zeros(n)
    xi[0] = paper.BIAS
    d1, d2 = paper.DELAY
    return (Delay(d1), Sum(Delay(d2), UniformNoise(paper.NOISE_RADIUS), Bias(tuple(-xi))))


# ---------------------------------------------------------------------- compiled terms
class NotCompilable(TypeError):
    """A sensing model the compiled kernels do not know (its ``error`` runs in Python)."""


def compile_sensing(model, n: int, h: float, coef: float = 1.0) -> list[tuple]:
    """Flatten a built-in sensing model into terms ``(type, coef, k, rho, bias, radius,
    side)``; raises :class:`NotCompilable` for anything else."""
    if isinstance(model, Exact):
        return []
    if isinstance(model, Delay):
        return [(T_DELAY, coef, model.history_substeps(h), 0.0, None, 0.0, 0)]
    if isinstance(model, UniformNoise):
        return [(T_NOISE, coef, 0, model.rho, None, 0.0, 0)]
    if isinstance(model, Bias):
        model.n_uniform(n)  # checks the dimension
        return [(T_BIAS, coef, 0, 0.0, np.asarray(model.offset, float), 0.0, 0)]
    if isinstance(model, TangentAdversary):
        kind = {"tangent": T_TANGENT, "far": T_FAR, "greedy": T_GREEDY}[model.mode]
        return [(kind, coef, 0, 0.0, None, model.radius, model.side)]
    if isinstance(model, Sum):
        return [t for m in model.models for t in compile_sensing(m, n, h, coef)]
    if isinstance(model, Scaled):
        return compile_sensing(model.model, n, h, coef * model.factor)
    raise NotCompilable(f"{type(model).__name__} is not a built-in sensing model")


def pack_terms(programs: list[list[tuple]], n: int):
    """Arrays of the N agents' terms: types (N, T) int64 (-1 = none), coef (N, T),
    kdelay (N, T) int64, fparam (N, T, n + 2) = [rho or radius, side, bias...]."""
    N = len(programs)
    T = max(1, max(len(p) for p in programs))
    if T > MAX_TERMS:
        raise NotCompilable(f"more than {MAX_TERMS} sensing terms")
    types = np.full((N, T), -1, dtype=np.int64)
    coef = np.zeros((N, T))
    kdel = np.zeros((N, T), dtype=np.int64)
    fpar = np.zeros((N, T, n + 2))
    for i, prog in enumerate(programs):
        for j, (kind, c, k, rho, bias, radius, side) in enumerate(prog):
            types[i, j] = kind
            coef[i, j] = c
            kdel[i, j] = k
            fpar[i, j, 0] = rho if kind == T_NOISE else radius
            fpar[i, j, 1] = side
            if bias is not None:
                fpar[i, j, 2:] = bias
    return types, coef, kdel, fpar
