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

**Named parameters.** A controller declares the names of its parameters once, in the order
of ``par``'s columns (e.g. ``NAMES = ("k", "radius")``); :func:`param_columns` gives each
name's column, which the control function reads as a module constant (numba compiles a
global int into the code as a literal, so a named column costs nothing)::

    NAMES = ("k", "radius")
    _COL = param_columns(NAMES)
    K, RADIUS = _COL["k"], _COL["radius"]          # read as par[i, K], par[i, RADIUS]

    Controller(control, params={"k": k, "radius": 4.0}, param_names=NAMES, ...)

Given by name, every declared name must be given exactly once, each value finite and
broadcastable to (N,) (a scalar is every agent's); :func:`params_table` builds the (N, P)
array and raises a ``ValueError`` naming the missing, unknown or bad names.
:attr:`Controller.param_names` lists the columns and :meth:`Controller.param` reads one by
name. A plain (N, P) array still works as it did: its columns are named ``p0``, ``p1``, ...
unless ``param_names`` names them.

**Named memory.** ``memory`` is either Q or the controller's memory declared as named blocks
``((name, size), ...)``, whose sizes may depend on N, n and the number of obstacles (the
controller's module computes them for the env at hand). :func:`memory_layout` lays the
blocks out one after the other; :attr:`Controller.memory` is their total Q and
:meth:`Controller.memory_offset` the index in ``sv[b, i]`` where a block starts (after the
C infos). A control function that needs an offset computes it from the array shapes it
gets; the tests check those formulas against the declared layout.

The environment's own controller, :func:`damped`, is eq. (2) without avoidance:
u = u^o − k_i q̇_i. The paper's law is :func:`shields.law.avoidance_controller`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numba as nb
import numpy as np

from colav_env._jit import inline
from colav_env.step import BASE_INFO, REDUCE_MAX, REDUCE_MEAN, REDUCE_MIN

__all__ = [
    "Controller",
    "control_function",
    "param_columns",
    "params_table",
    "memory_layout",
    "damped",
    "damped_controller",
    "DAMPED_PARAMS",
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


def _check_names(what: str, names: Any) -> tuple[str, ...]:
    """``names`` as a tuple of distinct non-empty strings, or a ValueError naming ``what``."""
    if isinstance(names, str) or not isinstance(names, Sequence):
        raise ValueError(f"{what} must be a sequence of names, got {names!r}")
    names = tuple(names)
    bad = [x for x in names if not (isinstance(x, str) and x)]
    if bad:
        raise ValueError(f"{what} must be non-empty strings, got {bad!r} in {names!r}")
    repeated = sorted({x for x in names if names.count(x) > 1})
    if repeated:
        raise ValueError(f"{what} repeat {repeated} in {names!r}")
    return names


def param_columns(names: Sequence[str]) -> dict[str, int]:
    """The column of ``par`` each declared parameter name is: its position in ``names``.

    :param names: the controller's parameter names, in column order (distinct strings)
    :raises ValueError: if a name is repeated or not a non-empty string
    """
    return {name: c for c, name in enumerate(_check_names("parameter names", names))}


def params_table(
    names: Sequence[str], values: Mapping[str, Any], n_agents: int | None = None
) -> np.ndarray:
    """The (N, P) parameter array of the declared ``names`` from their ``values``.

    :param names: the declared parameter names, in column order (:func:`param_columns`)
    :param values: one value per declared name: a finite float or an array broadcastable to
        (N,) (row i is agent i's)
    :param n_agents: N; ``None`` takes it from the values of length > 1 (all of one length;
        without any, a value of length 1 makes N = 1)
    :raises ValueError: naming the declared names missing from ``values``, the names given
        but not declared, and each value that is not finite or not broadcastable to (N,)
    """
    columns = param_columns(names)
    if not isinstance(values, Mapping):
        raise ValueError(f"parameter values must be a mapping of name to value, got {values!r}")
    missing = [name for name in columns if name not in values]
    extra = [name for name in values if name not in columns]
    if missing or extra:
        raise ValueError(
            f"the parameters must be exactly the declared {tuple(columns)}: "
            f"missing {missing}, not declared {extra}"
        )
    arrays = {}
    for name in columns:
        try:
            arrays[name] = np.asarray(values[name], dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError(
                f"parameter {name!r} must be a float or an (N,) array, got {values[name]!r}"
            ) from exc
    deep = {name: a.shape for name, a in arrays.items() if a.ndim > 1}
    if deep:
        raise ValueError(f"parameters must be scalars or (N,) arrays, got shapes {deep}")
    if n_agents is None:
        lengths = {a.shape[0] for a in arrays.values() if a.ndim == 1}
        if not lengths:
            raise ValueError(
                f"cannot tell the number of agents N: every parameter of {tuple(columns)} is a "
                "scalar; give one as an (N,) array, or pass n_agents to params_table"
            )
        if len(lengths - {1}) > 1:
            shapes = {name: a.shape for name, a in arrays.items() if a.ndim == 1}
            raise ValueError(f"parameters must share one length N, got shapes {shapes}")
        n_agents = max(lengths)
    if isinstance(n_agents, bool) or not isinstance(n_agents, (int, np.integer)) or n_agents < 1:
        raise ValueError(f"n_agents must be an int >= 1, got {n_agents!r}")
    N = int(n_agents)
    wrong = {
        name: a.shape for name, a in arrays.items() if a.ndim == 1 and a.shape[0] not in (1, N)
    }
    if wrong:
        raise ValueError(f"parameters must broadcast to ({N},), got shapes {wrong}")
    table = np.empty((N, len(columns)))
    for name, c in columns.items():
        table[:, c] = arrays[name]
    bad = {name: arrays[name].tolist() for name, c in columns.items()
           if not np.isfinite(table[:, c]).all()}  # fmt: skip
    if bad:
        raise ValueError(f"parameters must be finite, got {bad}")
    return table


def memory_layout(blocks: Sequence[tuple[str, int]]) -> dict[str, tuple[int, int]]:
    """Where each named memory block lies: ``{name: (offset, size)}``, the blocks one after
    the other in the declared order, offsets counted from the start of the memory.

    :param blocks: ``((name, size), ...)``, distinct names, sizes ints >= 0
    :raises ValueError: naming a repeated name or a bad size
    """
    if isinstance(blocks, (str, Mapping)) or not isinstance(blocks, Sequence):
        raise ValueError(f"memory blocks must be a sequence of (name, size), got {blocks!r}")
    blocks = tuple(blocks)
    if not all(isinstance(blk, tuple) and len(blk) == 2 for blk in blocks):
        raise ValueError(f"memory blocks must be (name, size) pairs, got {blocks!r}")
    _check_names("memory block names", [name for name, _ in blocks])
    bad = [
        (name, size) for name, size in blocks
        if isinstance(size, bool) or not isinstance(size, (int, np.integer)) or size < 0
    ]  # fmt: skip
    if bad:
        raise ValueError(f"memory block sizes must be ints >= 0, got {bad}")
    layout, offset = {}, 0
    for name, size in blocks:
        layout[name] = (offset, int(size))
        offset += int(size)
    return layout


#: the parameter of :func:`damped`: the damping gain k_i [1/s]
DAMPED_PARAMS = ("k",)
_DAMPED_K = param_columns(DAMPED_PARAMS)["k"]


@control_function
def damped(b, i, x, det, uo, v, par, u, sv, topo):
    """Eq. (2) with u^a ≡ 0: ``u = u^o − k_i q̇_i`` with ``par[i] = [k_i]``
    (:data:`DAMPED_PARAMS`; no infos)."""
    for k in range(uo.shape[2]):
        u[b, i, k] = uo[b, i, k] - par[i, _DAMPED_K] * v[b, i, k]


@dataclass(frozen=True, eq=False)
class Controller:
    """A compiled per-substep controller and what the env shows of it.

    :param control: the compiled ``control(b, i, x, det, uo, v, par, u, sv, topo)`` (module
        docstring)
    :param params: the parameters, row i for agent i: ``{name: value}`` of every name in
        ``param_names`` (:func:`params_table`), or an (N, P) float array
    :param info_keys: names of the C infos the controller reports (beside
        :data:`colav_env.step.BASE_INFO`)
    :param reduce: per info, :data:`REDUCE_MEAN`, :data:`REDUCE_MAX` or :data:`REDUCE_MIN`
        over the substeps (at a reset a minimum reads 1, a flag that held; the others 0)
    :param cost_radius: radius [m] of the ``cost`` signal (true distance within it at any
        instant of the step); ``None`` keeps the config's ``r``
    :param start_clearance: starts must be farther apart than this [m] (random ones are
        redrawn, fixed ones raise); ``None``: only the config's ``start_min_distance``
    :param regions: ``(r, r_bar)`` the renderer draws as Ω and the W_i, or ``None``
    :param memory: the numbers per agent the controller keeps between substeps in
        ``sv[b, i, C:]`` (zeroed at each reset of the scene): their count Q, or named blocks
        ``((name, size), ...)`` laid out in order (:func:`memory_layout`); after construction
        it is the total Q either way, and :attr:`memory_blocks` the blocks
    :param name: a short label for messages and reprs
    :param owner: the object that built it (e.g. the shield), for introspection
    :param param_names: the names of the P columns of ``params``, in order; required when
        ``params`` is given by name, and ``("p0", "p1", ...)`` for an array without them
    """

    control: Any
    params: np.ndarray
    info_keys: tuple[str, ...] = ()
    reduce: tuple[int, ...] = ()
    cost_radius: float | None = None
    start_clearance: float | None = None
    regions: tuple[float, tuple[float, ...]] | None = None
    memory: Any = 0
    name: str = "controller"
    owner: Any = field(default=None, repr=False)
    param_names: tuple[str, ...] | None = None
    #: the memory's named blocks ``((name, size), ...)``; an int ``memory`` Q > 0 is one
    #: block ``("memory", Q)``
    memory_blocks: tuple[tuple[str, int], ...] = field(init=False, default=())

    def __post_init__(self) -> None:
        if getattr(self.control, "py_func", None) is None:
            raise TypeError(
                f"Controller.control must be a numba.njit function, got {self.control!r}"
            )
        if isinstance(self.params, Mapping):
            if self.param_names is None:
                raise ValueError(
                    f"Controller.params given by name {tuple(self.params)} need param_names, "
                    "the declared names in column order"
                )
            params = params_table(self.param_names, self.params)
        else:
            params = np.ascontiguousarray(self.params, dtype=np.float64)
            if params.ndim != 2 or not np.isfinite(params).all():
                raise ValueError(
                    f"Controller.params must be a finite (N, P) array, got shape "
                    f"{params.shape}: {params.tolist()!r}"
                )
        if self.param_names is None:
            names = tuple(f"p{c}" for c in range(params.shape[1]))
        else:
            names = tuple(param_columns(self.param_names))
            if len(names) != params.shape[1]:
                raise ValueError(
                    f"Controller.param_names {names} name {len(names)} columns, params has "
                    f"{params.shape[1]}"
                )
        object.__setattr__(self, "param_names", names)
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
        if isinstance(self.memory, (int, np.integer)) and not isinstance(self.memory, bool):
            if self.memory < 0:
                raise ValueError(
                    f"Controller.memory must be an int >= 0 or ((name, size), ...) blocks, "
                    f"got {self.memory!r}"
                )
            total = int(self.memory)
            blocks = (("memory", total),) if total else ()
        else:  # named blocks (memory_layout refuses anything else, naming it)
            layout = memory_layout(self.memory)
            blocks = tuple((name, size) for name, (_, size) in layout.items())
            total = sum(size for _, size in blocks)
        object.__setattr__(self, "memory", total)
        object.__setattr__(self, "memory_blocks", blocks)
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

    def param(self, name: str) -> np.ndarray:
        """The column of parameter ``name`` (:attr:`param_names`): (N,), read-only."""
        if name not in self.param_names:
            raise ValueError(
                f"controller {self.name!r} has no parameter {name!r}; its parameters are "
                f"{self.param_names}"
            )
        return self.params[:, self.param_names.index(name)]

    def memory_offset(self, name: str) -> int:
        """The index in ``sv[b, i]`` where memory block ``name`` (:attr:`memory_blocks`)
        starts: after the C infos, then the blocks declared before it."""
        layout = memory_layout(self.memory_blocks)
        if name not in layout:
            raise ValueError(
                f"controller {self.name!r} has no memory block {name!r}; its blocks are "
                f"{tuple(layout)}"
            )
        return len(self.info_keys) + layout[name][0]


def damped_controller(k) -> Controller:
    """The environment's default: :func:`damped` with gains ``k`` (N,) [1/s]."""
    k = np.asarray(k, dtype=float).reshape(-1)
    return Controller(damped, {"k": k}, param_names=DAMPED_PARAMS, name="damped objective")
