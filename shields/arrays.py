"""The law of eqs. (2)–(5) as an array function for any environment: :func:`shield_filter`
(exported as ``shields.filter``).

colav's own env runs the law inside its compiled step. Another simulator (VMAS, MPE2, a
robot's controller) has its own state and its own step; what it needs is the law as a
function of arrays it already holds::

    u, info = shields.filter(q, v, q_meas, u_o, design)

over a batch of scenes, in NumPy or in torch (the tensors stay on their device). NumPy
arrays run the compiled controller the env runs, :func:`shields.law.avoidance_controller`
(through :func:`shields.law.law_scenes`). Torch tensors, which may live on a GPU, run its
one twin in torch, term by term the same arithmetic: the scaled norm, the s = 0
convention, the clip of s to [h, R], the sum of the detected neighbours' terms scaled back
to μ̄_i, the N-agent certificate of ``docs/n_agents.md``; ``tests/test_filter.py`` compares
it to the compiled law to 1e-12.

What the guarantee needs from the caller, and what this function cannot check for it:
``design`` must be solved for the caller's dynamics (their damping k_i, their bound μ_i, the
speed bound η_i = μ̄_i/k_i, their step as the hold, ``docs/other_envs.md``), the law must run
at every step, and every measurement's error must be within Δ_i. The last one it can check,
because it is given the true positions: the info ``sensing_bound_exceeded`` says where a
detected neighbour's measurement was off by more than Δ_i.
"""

from __future__ import annotations

import weakref
from typing import Any

import numpy as np

from colav_env.controller import params_table
from colav_env.topology import topology
from shields.conditions import Design
from shields.law import (
    CONTROLLER_INFO,
    CROSSTALK_RTOL,
    PARAM_NAMES,
    check_law_parameters,
    k_a,
    law_scenes,
)

__all__ = ["shield_filter", "FILTER_INFO"]

#: the infos :func:`shield_filter` returns, each (..., N): the law's own
#: (:data:`shields.law.CONTROLLER_INFO`: ``shield_active``, ``avoidance``, ``in_conflict``,
#: ``certified``, ``intervention``) and ``sensing_bound_exceeded``
FILTER_INFO = (*CONTROLLER_INFO, "sensing_bound_exceeded")
#: a measurement counts as out of its bound above Δ_i (1 + this), as in the env's kernel
_BOUND_RTOL = 1e-9


class _Numpy:
    """The few array operations the law needs, for NumPy arrays."""

    def __init__(self, like: np.ndarray):
        self.dtype = like.dtype

    def const(self, x):
        return np.asarray(x, dtype=self.dtype)

    abs = staticmethod(np.abs)
    sqrt = staticmethod(np.sqrt)
    where = staticmethod(np.where)
    maximum = staticmethod(np.maximum)
    minimum = staticmethod(np.minimum)

    @staticmethod
    def amax(x, axis):
        return np.max(x, axis=axis)

    @staticmethod
    def sum(x, axis):
        return np.sum(x, axis=axis)

    @staticmethod
    def any(x, axis):
        return np.any(x, axis=axis)

    @staticmethod
    def all_finite(x) -> bool:
        return bool(np.isfinite(x).all())

    @staticmethod
    def to_float(x):
        return x.astype(float)


class _Torch:
    """The same operations for torch tensors, on the tensors' device and dtype."""

    def __init__(self, like):
        import torch

        self.torch = torch
        self.dtype = like.dtype
        self.device = like.device

    def const(self, x):
        return self.torch.as_tensor(np.asarray(x, dtype=float), dtype=self.dtype,
                                    device=self.device)  # fmt: skip

    def abs(self, x):
        return self.torch.abs(x)

    def sqrt(self, x):
        return self.torch.sqrt(x)

    def where(self, c, a, b):
        a = a if self.torch.is_tensor(a) else self.const(a)
        b = b if self.torch.is_tensor(b) else self.const(b)
        return self.torch.where(c, a, b)

    def maximum(self, a, b):
        b = b if self.torch.is_tensor(b) else self.const(b)
        return self.torch.maximum(a, b)

    def minimum(self, a, b):
        b = b if self.torch.is_tensor(b) else self.const(b)
        return self.torch.minimum(a, b)

    def amax(self, x, axis):
        return self.torch.amax(x, dim=axis)

    def sum(self, x, axis):
        return self.torch.sum(x, dim=axis)

    def any(self, x, axis):
        return self.torch.any(x, dim=axis)

    def all_finite(self, x) -> bool:
        return bool(self.torch.isfinite(x).all())

    def to_float(self, x):
        return x.to(self.dtype)


def _backend(arrays: dict[str, Any]):
    """The namespace of the inputs: all NumPy (anything array-like) or all torch tensors of
    one device and floating dtype."""
    tensors = {k: type(a).__module__.startswith("torch") for k, a in arrays.items()}
    if any(tensors.values()):
        if not all(tensors.values()):
            raise TypeError(
                "shields.filter takes all NumPy arrays or all torch tensors; torch tensors: "
                f"{sorted(k for k, t in tensors.items() if t)}, others: "
                f"{sorted(k for k, t in tensors.items() if not t)}"
            )
        first = arrays["q"]
        bad = {k: (str(a.device), str(a.dtype)) for k, a in arrays.items()
               if a.device != first.device or a.dtype != first.dtype}  # fmt: skip
        if bad or not first.is_floating_point():
            raise TypeError(
                f"shields.filter needs tensors of one device and one floating dtype; q is on "
                f"{first.device} as {first.dtype}, differing: {bad}"
            )
        return _Torch(first), dict(arrays)
    out = {}
    for k, a in arrays.items():
        try:
            out[k] = np.asarray(a, dtype=float)
        except (TypeError, ValueError) as exc:
            raise TypeError(f"shields.filter: {k} must be an array of floats, got {a!r}") from exc
    return _Numpy(out["q"]), out


_TOLERANCES: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _tolerance(design: Design) -> np.ndarray:
    """The design's crosstalk tolerance (its certified minimum over the hold: milliseconds
    per call), computed once per design object."""
    try:
        return _TOLERANCES[design]
    except (KeyError, TypeError):
        rho = np.asarray(design.crosstalk_tolerance(), dtype=float)
        rho.setflags(write=False)
        try:
            _TOLERANCES[design] = rho
        except TypeError:  # not weakly referenceable: computed per call
            pass
        return rho


def _per_agent(name: str, values, N: int) -> np.ndarray:
    arr = np.asarray(values, dtype=float).reshape(-1)
    if arr.shape == (1,):
        arr = np.repeat(arr, N)
    if arr.shape != (N,):
        raise ValueError(f"{name} needs one value per agent ({N}), got {arr.tolist()}")
    return arr


def _law_torch(xp, x, det, u_o, mu_bar, h, Rd, ka, r_av, rho, flags, n):
    """Eq. (2) without −k q̇ for torch tensors (on any device), term by term as
    :func:`shields.law.avoidance_controller` computes it (``tests/test_filter.py`` compares
    them to 1e-12): the applied w (..., N, n) and the law's infos (..., N)."""
    mu_c = xp.const(mu_bar)[:, None]  # (N, 1) against (..., N, M)
    h_c = xp.const(h)[:, None]
    R_c = xp.const(Rd)[:, None]
    ka_c = xp.const(ka)[:, None]
    r = xp.const(r_av)
    # the term of eq. (5) per pair, as shields.law._law computes it
    m = xp.amax(xp.abs(x), -1)
    msafe = xp.where(m > 0, m, 1.0)
    xs = x / msafe[..., None]
    t = xp.sqrt(xp.sum(xs * xs, -1))
    s = m * t
    inside = s < h_c
    tsafe = xp.where(t > 0, t, 1.0)
    e0 = xp.const(np.eye(n)[0])
    unit = xp.where((t > 0)[..., None], xs / tsafe[..., None], e0)
    sc = xp.minimum(xp.maximum(s, h_c), R_c)
    s2c = sc * sc
    gain = ka_c * (R_c * R_c - s2c) / (s2c - r * r) ** 3
    outer = gain[..., None] * x
    term = xp.where(inside[..., None], mu_c[..., None] * unit, outer)
    f_one = xp.where(inside, 1.0, xp.minimum(xp.sqrt(xp.sum(outer * outer, -1)) / mu_c, 1.0))

    detf = xp.to_float(det)
    calls = xp.sum(detf, -1)  # (..., N)
    S = xp.sum(term * detf[..., None], -2)  # (..., N, n): Σ over detected neighbours
    total = xp.sqrt(xp.sum(S * S, -1))
    mu_n = xp.const(mu_bar)
    scaled = xp.where((total > mu_n)[..., None], S * (mu_n / xp.where(total > 0, total, 1.0))
                      [..., None], S)  # fmt: skip
    frac_one = xp.sum(f_one * detf, -1)  # the one detected term's ratio when calls == 1
    several = calls > 1.5
    frac = xp.where(several, xp.minimum(total / mu_n, 1.0), xp.where(calls > 0.5, frac_one, 0.0))
    ua = xp.where(several[..., None], scaled, S)
    # the certificate: every detected neighbour in conflict sees the others' push within ρ_i
    plain = xp.sqrt(xp.sum(x * x, -1))
    conflict_pair = det & (plain < h_c)
    push = S[..., None, :] - mu_c[..., None] * unit
    crosstalk = xp.sqrt(xp.sum(push * push, -1))
    limit = xp.const((rho + CROSSTALK_RTOL) * mu_bar)[:, None]
    broken = xp.any(conflict_pair & ~(crosstalk <= limit) & several[..., None], -1)
    on = xp.const(flags) != 0
    cert = xp.where(on & ~broken, 1.0, 0.0)
    conflict = xp.where(on & xp.any(conflict_pair, -1), 1.0, 0.0)
    frac = xp.where(on, frac, 0.0)
    ua = xp.where(on[:, None], ua, 0.0)

    factor = xp.maximum(1.0 - frac, 0.0)
    moved_vec = (factor - 1.0)[..., None] * u_o + ua
    intervention = xp.sqrt(xp.sum(moved_vec * moved_vec, -1)) / mu_n
    u = factor[..., None] * u_o + ua
    info = {
        "shield_active": xp.where(frac > 0, 1.0, 0.0),
        "avoidance": xp.minimum(frac, 1.0),
        "in_conflict": conflict,
        "certified": cert,
        "intervention": intervention,
    }
    return u, info


def _law_compiled(x, det, u_o, par, n):
    """The same for NumPy arrays with the compiled controller itself
    (:func:`shields.law.law_scenes`): the env's arithmetic, not a copy of it."""
    batch = x.shape[:-3]
    N, M = x.shape[-3], x.shape[-2]
    B = int(np.prod(batch, dtype=int))
    xs = np.ascontiguousarray(x, dtype=float).reshape(B, N, M, n)
    ds = np.ascontiguousarray(det, dtype=float).reshape(B, N, M)
    uo = np.ascontiguousarray(u_o, dtype=float).reshape(B, N, n)
    w = np.zeros((B, N, n))
    sv = np.zeros((B, N, len(CONTROLLER_INFO)))
    topo = topology(N, (), n)
    law_scenes(xs, ds, uo, par, w, sv, (topo.others, topo.kind, topo.radius))
    info = {k: sv[..., c].reshape(*batch, N) for c, k in enumerate(CONTROLLER_INFO)}
    return w.reshape(*batch, N, n), info


def shield_filter(
    q,
    v,
    q_meas,
    u_o,
    design: Design,
    *,
    shielded=None,
    R=None,
    damping: bool = True,
    reserve: float = 0.0,
    crosstalk=None,
) -> tuple[Any, dict[str, Any]]:
    """The applied controls of eq. (2) for every agent of a batch of scenes, and the law's
    infos.

    Agent i's avoidance term sums, over every other agent j it detects (true distance
    ‖q_i − q_j‖ <= R_i), the term of eq. (5) at its measured relative position
    q_i − q̂_j, scaled back to ‖u^a_i‖ <= μ̄_i when there are several (the env's summed law,
    ``docs/n_agents.md``); then ``u_i = (1 − ‖u^a_i‖/μ̄_i) u^o_i + u^a_i − k_i q̇_i``.

    :param q: true positions (..., N, n) [m] (for detection and the sensing check only; the
        law itself sees only ``q_meas`` and each agent's own position)
    :param v: velocities (..., N, n) [m/s]
    :param q_meas: the measured positions: (..., N, N, n), ``q_meas[..., i, j]`` agent i's
        measurement of agent j (the diagonal is not read), or (..., N, n), one measurement
        of each agent shared by every observer
    :param u_o: objective controls (..., N, n) [m/s²], each ‖u^o_i‖ <= μ̄_i (map a policy's
        action with :func:`shields.law.saturate` or :func:`shields.law.action_to_objective`)
    :param design: a :class:`shields.Design` of N agents, solved for the caller's dynamics
        and step (``docs/other_envs.md``)
    :param shielded: (N,) bools, which agents run the law (default all); an unshielded
        agent gets u = u^o − k q̇ and ``certified`` = 0 (Remark 4.2)
    :param R: detection radii (N,) [m] (default the design's R_i)
    :param damping: True: u includes −k_i q̇_i (the paper's model q̈ = u). False: return
        ``u + k_i q̇_i``, the part to command in a simulator whose damping is physical
        (MPE2, VMAS: their drag is the −k q̇ of eq. 2)
    :param reserve: D ∈ [0, ρ_i/3): a share of μ̄_i held back for a disturbance the
        simulator adds to the command (its float32 rounding, a contact force) of norm at
        most D μ̄_i: the law's output is scaled by (1 − D), so command plus disturbance
        stay within μ̄_i, and the certificate allows the other neighbours a push of
        (ρ_i − 3D) μ̄_i (``docs/other_envs.md``)
    :param crosstalk: ρ_i per agent for the certificate (default the design's
        :meth:`~shields.Design.crosstalk_tolerance`, which is the hold's; an integrator with
        substeps has its own, :func:`shields.peers.peer_crosstalk`)
    :return: ``(u, info)``: u (..., N, n) of the inputs' type, device and dtype; info a dict
        of :data:`FILTER_INFO` arrays (..., N) of that type
    :raises ValueError: wrong shapes, values that are not finite, ‖u^o_i‖ > μ̄_i, a design
        for another number of agents
    :raises TypeError: mixed NumPy and torch inputs, or tensors on different devices
    """
    if not isinstance(design, Design):
        raise TypeError(f"design must be a shields.Design, got {type(design).__name__}")
    xp, a = _backend({"q": q, "v": v, "q_meas": q_meas, "u_o": u_o})
    q, v, q_meas, u_o = a["q"], a["v"], a["q_meas"], a["u_o"]
    if q.ndim < 2:
        raise ValueError(f"q must be (..., N, n), got shape {tuple(q.shape)}")
    N, n = q.shape[-2], q.shape[-1]
    batch = tuple(q.shape[:-2])
    if N != design.n_agents:
        raise ValueError(f"the design is for {design.n_agents} agents, q has N = {N}")
    for name, arr in (("v", v), ("u_o", u_o)):
        if tuple(arr.shape) != tuple(q.shape):
            raise ValueError(f"{name} must have q's shape {tuple(q.shape)}, got "
                             f"{tuple(arr.shape)}")  # fmt: skip
    shared = tuple(q_meas.shape) == tuple(q.shape)
    if not shared and tuple(q_meas.shape) != (*batch, N, N, n):
        raise ValueError(
            f"q_meas must be (..., N, N, n) = {(*batch, N, N, n)} or q's shape "
            f"{tuple(q.shape)}, got {tuple(q_meas.shape)}"
        )
    for name, arr in a.items():
        if not xp.all_finite(arr):
            raise ValueError(f"shields.filter: {name} has values that are not finite")
    mu_bar = np.asarray(design.mu_bar, dtype=float)
    h = np.asarray(design.h, dtype=float)
    Rd = np.asarray(design.R, dtype=float) if R is None else _per_agent("R", R, N)
    check_law_parameters(mu_bar=mu_bar, r=design.r, h=h, R=Rd)
    flags = np.ones(N) if shielded is None else _per_agent("shielded", shielded, N)
    rho = _tolerance(design) if crosstalk is None else _per_agent("crosstalk", crosstalk, N)
    if not (reserve == 0.0 or (reserve > 0.0 and np.all(3.0 * reserve < rho))):
        raise ValueError(
            f"reserve must be 0 or in (0, rho_i/3) with the design's crosstalk tolerance "
            f"rho = {rho.tolist()}, got {reserve!r}"
        )
    rho = rho - 3.0 * reserve
    ka = np.asarray(k_a(mu_bar, design.r, h, Rd), dtype=float)
    kg = np.asarray(design.k, dtype=float)
    delta = np.asarray(design.delta, dtype=float)

    uo_norm = xp.sqrt(xp.sum(u_o * u_o, -1))
    over = uo_norm > xp.const(mu_bar * (1.0 + 1e-12))
    if bool(xp.any(over.reshape(-1), 0)):
        ratio = float((uo_norm / xp.const(mu_bar)).max())
        raise ValueError(
            f"shields.filter needs ||u_o_i|| <= mu_bar_i = {mu_bar.tolist()}; the largest "
            f"||u_o_i||/mu_bar_i is {ratio!r} (saturate the objective first: "
            f"shields.law.saturate(u_o, mu_bar))"
        )

    # pairs (i, j), j ≠ i in ascending order: the neighbour slots of colav's table
    others = np.array([[j for j in range(N) if j != i] for i in range(N)], dtype=np.int64)
    M = N - 1
    qi = q[..., :, None, :]  # (..., N, 1, n)
    if shared:
        qm = q_meas[..., others.reshape(-1), :].reshape(*batch, N, M, n)
    else:
        rows = np.repeat(np.arange(N), M)
        qm = q_meas[..., rows, others.reshape(-1), :].reshape(*batch, N, M, n)
    qt = q[..., others.reshape(-1), :].reshape(*batch, N, M, n)
    x = qi - qm  # measured relative positions q_i − q̂_j (..., N, M, n)
    true_rel = qi - qt
    det = xp.sqrt(xp.sum(true_rel * true_rel, -1)) <= xp.const(Rd)[:, None]
    err = qm - qt
    exceeded = xp.any(
        det & (xp.sqrt(xp.sum(err * err, -1)) > xp.const(delta * (1.0 + _BOUND_RTOL))[:, None]),
        -1,
    )

    if isinstance(xp, _Numpy):  # the compiled law itself
        par = params_table(PARAM_NAMES, {"shielded": flags, "mu_bar": mu_bar, "r": design.r,
                                         "h": h, "R": Rd, "k_a": ka, "k": kg, "rho": rho},
                           N)  # fmt: skip
        u, info = _law_compiled(x, det, u_o, par, n)
    else:
        u, info = _law_torch(xp, x, det, u_o, mu_bar, h, Rd, ka, design.r, rho, flags, n)
    if reserve:
        u = u * (1.0 - reserve)
    if damping:
        u = u - xp.const(kg)[:, None] * v
    info["sensing_bound_exceeded"] = xp.where(exceeded, 1.0, 0.0)
    return u, info
