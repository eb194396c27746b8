"""The controller interface: what turns an agent's objective control into its applied one.

At every physics substep, for every scene b and agent i, the core calls the controller's
compiled ``control`` function (inlined into the step kernel,
:func:`colav_env.step.kernels_for`)::

    control(b, i, x, det, uo, v, par, u, sv, topo)

It reads and writes row ``[b, i]`` (or ``[b, m]``) of whole arrays, so the hot loop makes no
array views:

=========  =============  ====================================================================
``x``      (B, M, n) in   ``x[b, m]``: agent i's *measured* relative position q_i − q̂_j of the
                          entity j in its m-th neighbour slot [m] (M = N − 1 + K: the other
                          agents, then the K static obstacles, whose q̂_j is the measured
                          centre; for two agents and no obstacles j = 1 − i)
``det``    (B, M) in      1.0 where that neighbour is detected (true distance ≤ R_i; an
                          obstacle's: to its surface)
``uo``     (B, N, n) in   the objective control u^o_i = μ̄_i a / max(1, ‖a‖) [m/s²]
``v``      (B, N, n) in   the velocities q̇ [m/s]
``par``    (N, P) in      :attr:`Controller.params`; row i is agent i's
``u``      (B, N, n) out  ``u[b, i]``: the applied control u_i [m/s²]
``sv``     (B, N, C+Q)    ``sv[b, i, :C]`` out: this substep's values of the controller's C
                          infos; ``sv[b, i, C:]`` in/out: Q = :attr:`Controller.memory`
                          numbers the controller keeps between substeps (e.g. a last
                          measurement), zeroed when the scene is reset
``topo``   in             the neighbour table (:class:`colav_env.topology.Topology`):
                          ``topo.others[i, m]`` the entity in slot m (agent j < N, obstacle
                          N + o), ``topo.kind[i, m]`` :data:`~colav_env.topology.AGENT` or
                          :data:`~colav_env.topology.OBSTACLE`, ``topo.radius[i, m]`` its
                          radius ρ (0 for an agent)
=========  =============  ====================================================================

The controller sees measurements and the table, never the true state of another entity.
A control function written for the first interface (nine arguments, no ``topo``) still
runs: the step calls it through an adapter (:func:`colav_env.step.kernels_for`).
It must be a ``numba.njit`` function (decorate it with :data:`control_function`, which
inlines it so the step stays as fast as the built-in one) that reads nothing else and
allocates nothing. The core reduces each ``sv`` entry over the step's substeps
(:data:`colav_env.step.REDUCE_MEAN`, ``REDUCE_MAX`` or ``REDUCE_MIN``) into the info named by
:attr:`Controller.info_keys`. What the env shows of a controller — its infos, the radius of
the ``cost`` signal, the start clearance and the regions it draws — comes from the
:class:`Controller` too; nothing outside the env writes its attributes.

The environment's own controller, :func:`damped`, is eq. (2) without avoidance:
u = u^o − k_i q̇_i. The paper's law is :func:`shields.law.avoidance_controller`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numba as nb
import numpy as np

from colav_env._jit import inline
from colav_env.step import BASE_INFO, REDUCE_MAX, REDUCE_MEAN, REDUCE_MIN

__all__ = [
    "Controller",
    "control_function",
    "damped",
    "damped_controller",
    "REDUCE_MEAN",
    "REDUCE_MAX",
    "REDUCE_MIN",
]


def control_function(func):
    """The decorator of a control function: ``numba.njit(inline="always")``, cached on disk
    under a name that changes whenever colav's kernel sources do. A function with no source
    file (typed at a prompt, ``exec``'d) is not cached itself; the step kernel it is inlined
    into still is, named by a digest of its code."""
    try:
        return inline(func)
    except RuntimeError as exc:  # numba: "cannot cache function ...: no locator available"
        if "no locator" not in str(exc):
            raise
        return nb.njit(cache=False, fastmath=False, nogil=True, inline="always")(func)


@control_function
def damped(b, i, x, det, uo, v, par, u, sv, topo):
    """Eq. (2) with u^a ≡ 0: ``u = u^o − k_i q̇_i`` with ``par[i] = [k_i]`` (no infos)."""
    for k in range(uo.shape[2]):
        u[b, i, k] = uo[b, i, k] - par[i, 0] * v[b, i, k]


@dataclass(frozen=True, eq=False)
class Controller:
    """A compiled per-substep controller and what the env shows of it.

    :param control: the compiled ``control(b, i, x, det, uo, v, par, u, sv, topo)`` (module
        docstring)
    :param params: (N, P) float parameters, row i for agent i
    :param info_keys: names of the C infos the controller reports (beside
        :data:`colav_env.step.BASE_INFO`)
    :param reduce: per info, :data:`REDUCE_MEAN`, :data:`REDUCE_MAX` or :data:`REDUCE_MIN`
        over the substeps (at a reset a minimum reads 1, a flag that held; the others 0)
    :param cost_radius: radius [m] of the ``cost`` signal (true distance within it at any
        instant of the step); ``None`` keeps the config's ``r``
    :param start_clearance: starts must be farther apart than this [m] (random ones are
        redrawn, fixed ones raise); ``None``: only the config's ``start_min_distance``
    :param regions: ``(r, r_bar)`` the renderer draws as Ω and the W_i, or ``None``
    :param memory: Q, numbers per agent the controller keeps between substeps in
        ``sv[b, i, C:]`` (zeroed at each reset of the scene)
    :param name: a short label for messages and reprs
    :param owner: the object that built it (e.g. the shield), for introspection
    """

    control: Any
    params: np.ndarray
    info_keys: tuple[str, ...] = ()
    reduce: tuple[int, ...] = ()
    cost_radius: float | None = None
    start_clearance: float | None = None
    regions: tuple[float, tuple[float, ...]] | None = None
    memory: int = 0
    name: str = "controller"
    owner: Any = field(default=None, repr=False)

    def __post_init__(self) -> None:
        if getattr(self.control, "py_func", None) is None:
            raise TypeError(
                f"Controller.control must be a numba.njit function, got {self.control!r}"
            )
        params = np.ascontiguousarray(self.params, dtype=np.float64)
        if params.ndim != 2 or not np.isfinite(params).all():
            raise ValueError(
                f"Controller.params must be a finite (N, P) array, got shape {params.shape}: "
                f"{params.tolist()!r}"
            )
        params.setflags(write=False)
        object.__setattr__(self, "params", params)
        keys = tuple(self.info_keys)
        if len(self.reduce) != len(keys):
            raise ValueError(
                f"Controller.reduce needs one entry per info key: {len(self.reduce)} for {keys}"
            )
        bad = [r for r in self.reduce if r not in (REDUCE_MEAN, REDUCE_MAX, REDUCE_MIN)]
        if bad:
            raise ValueError(
                f"Controller.reduce entries must be REDUCE_MEAN, REDUCE_MAX or REDUCE_MIN: {bad}"
            )
        if (
            isinstance(self.memory, bool)
            or not isinstance(self.memory, (int, np.integer))
            or (self.memory < 0)
        ):
            raise ValueError(f"Controller.memory must be an int >= 0, got {self.memory!r}")
        object.__setattr__(self, "memory", int(self.memory))
        clash = sorted(set(keys) & set(BASE_INFO)) or sorted(k for k in keys if keys.count(k) > 1)
        if clash:
            raise ValueError(f"Controller.info_keys repeat or shadow the env's infos: {clash}")
        object.__setattr__(self, "info_keys", keys)
        object.__setattr__(self, "reduce", tuple(int(r) for r in self.reduce))
        for name in ("cost_radius", "start_clearance"):
            value = getattr(self, name)
            if value is not None and not (np.isfinite(value) and value > 0):
                raise ValueError(f"Controller.{name} must be None or finite > 0, got {value!r}")

    @property
    def reduce_array(self) -> np.ndarray:
        """:attr:`reduce` as the kernels take it, (C,) int64."""
        return np.asarray(self.reduce, dtype=np.int64)


def damped_controller(k) -> Controller:
    """The environment's default: :func:`damped` with gains ``k`` (N,) [1/s]."""
    k = np.asarray(k, dtype=float)
    return Controller(damped, k.reshape(-1, 1), name="damped objective")
