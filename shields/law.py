"""The paper's avoidance law, eqs. (2)-(5): its compiled form, run by the env at every
substep (:func:`avoidance_controller`), and array functions over any batch shape.

Agent *i* measures agent *j* at ``q̂_j = q_j + d_i`` and applies (eq. 2)::

    u_i = (1 - ‖u_i^a‖ / μ̄_i) u_i^o + u_i^a - k_i q̇_i,      u_i^a = -∂V_ij^a/∂q_i  (eq. 3)

with the avoidance function V_ij^a of eq. (4) evaluated at ``q̂_ij = q_i - q̂_j``. Its
gradient (eq. 5) has three regions in ``s = ‖q̂_ij‖``::

    s >= R          u^a = 0
    h <= s < R      u^a = K^a (R² - s²) / (s² - r²)³ · q̂_ij      (smooth roll-off)
    0 < s < h       u^a = μ̄ q̂_ij / s                              (saturated: full μ̄)

where ``h_i = r̄_i + Δ_i`` and ``K^a = 4 Γ (R² - r²) = μ̄ (h² - r²)³ / (h (R² - h²))``, which
makes ``‖u^a‖`` continuous (= μ̄) at ``s = h`` (``docs/paper.md``). At ``s = 0`` the paper leaves
u^a undefined; the convention here is ``u^a = μ̄ e_0`` (the first coordinate axis): the
avoidance saturates, stays finite and is deterministic, and V takes its limit value ``c``.

Conventions shared by every function:

- Units: positions and radii [m], velocities [m/s], controls [m/s²], gains k [1/s].
- Shapes: vectors carry a leading batch ``...`` and the coordinate axis last, ``(..., n)``
  (e.g. ``(B, N, n)`` for B scenes of N agents). Per-agent parameters (``mu_bar``, ``r``,
  ``h``, ``R``, ``k``, ``bound``) are floats or arrays broadcastable to the batch shape
  ``...`` (e.g. shape ``(N,)`` against ``(B, N)``); they are never indexed by the
  coordinate axis.
- The functions validate nothing per call (they run at every physics substep). Validate the
  parameters once with :func:`check_law_parameters`. Inputs are assumed finite.
- No numpy floating-point warnings for any finite input, including ``‖q̂‖ = 0`` and
  ``‖q̂‖ = r``: every branch is evaluated on sanitized values and selected by ``np.where``.
  Norms are computed as ``m ‖x/m‖`` (``m = max_k |x_k|``), so they neither overflow nor
  lose precision for tiny vectors. (Components more than ~1e150 apart in size can still
  *underflow* when squared, which numpy ignores by default and which costs no accuracy.)
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from colav_env._jit import jit
from colav_env.controller import (
    REDUCE_MAX,
    REDUCE_MEAN,
    REDUCE_MIN,
    control_function,
    param_columns,
)
from colav_env.dynamics import action_to_objective  # noqa: F401  (re-exported: one map)

__all__ = [
    "gamma",
    "k_a",
    "c",
    "check_law_parameters",
    "avoidance_potential",
    "avoidance_control",
    "combined_control",
    "saturate",
    "action_to_objective",
    "avoidance_controller",
    "law_rows",
    "law_scenes",
    "CONTROLLER_INFO",
    "CONTROLLER_REDUCE",
    "PARAM_NAMES",
    "P_SHIELDED",
    "P_MU_BAR",
    "P_R",
    "P_H",
    "P_RDET",
    "P_KA",
    "P_K",
    "P_RHO",
]

Array = NDArray[np.floating]


def _scaled_norm(x: NDArray) -> tuple[NDArray, NDArray, NDArray]:
    """Norm over the last axis computed as ``m ‖x/m‖`` with ``m = max_k |x_k|``.

    Summing raw squares loses all precision once they are subnormal (``‖x‖ < 1e-154``, where
    ``x/‖x‖`` is then visibly not a unit vector) and overflows for ``‖x‖ > 1e154``; the
    rescaled sum is in ``[1, n]``. Returns ``(norm, x/m, ‖x/m‖)`` with ``m`` replaced by 1
    where ``x = 0``, so the last two are finite everywhere and ``‖x/m‖ >= 1`` where
    ``x != 0``.
    """
    m = np.max(np.abs(x), axis=-1)
    m_safe = np.where(m > 0, m, 1.0)
    xs = x / m_safe[..., np.newaxis]
    t = np.linalg.norm(xs, axis=-1)
    return m * t, xs, t


def _col(p: ArrayLike) -> NDArray:
    """A per-agent parameter of batch shape ``...`` as ``(..., 1)`` to scale ``(..., n)``."""
    return np.asarray(p)[..., np.newaxis]


def gamma(mu_bar: ArrayLike, r: ArrayLike, h: ArrayLike, R: ArrayLike) -> Array:
    """Γ_i of eq. (4): ``μ̄ (h² - r²)³ / (4 h (R² - h²)(R² - r²))``.

    :param mu_bar: μ̄_i = μ_i / 2 [m/s²].
    :param r: avoidance radius r [m].
    :param h: h_i = r̄_i + Δ_i [m].
    :param R: detection radius R_i [m].
    :return: Γ_i [m³/s²], the broadcast shape of the parameters.
    """
    mu_bar, r, h, R = (np.asarray(x, dtype=float) for x in (mu_bar, r, h, R))
    h2, r2, R2 = h * h, r * r, R * R
    return mu_bar * (h2 - r2) ** 3 / (4.0 * h * (R2 - h2) * (R2 - r2))


def k_a(mu_bar: ArrayLike, r: ArrayLike, h: ArrayLike, R: ArrayLike) -> Array:
    """K_i^a of eq. (5): ``4 Γ_i (R² - r²) = μ̄ (h² - r²)³ / (h (R² - h²))``.

    Computed from the closed form on the right (no cancellation of ``R² - r²``); with it
    ``‖u^a‖ = μ̄`` at ``‖q̂‖ = h`` (``docs/paper.md``).

    :param mu_bar: μ̄_i [m/s²]; ``r``, ``h``, ``R`` [m] as in :func:`gamma`.
    :return: K_i^a [m⁵/s²], the broadcast shape of the parameters.
    """
    mu_bar, r, h, R = (np.asarray(x, dtype=float) for x in (mu_bar, r, h, R))
    h2, r2, R2 = h * h, r * r, R * R
    return mu_bar * (h2 - r2) ** 3 / (h * (R2 - h2))


def c(mu_bar: ArrayLike, r: ArrayLike, h: ArrayLike, R: ArrayLike) -> Array:
    """c_i of eq. (4): ``Γ_i (h² - R²)² / (h² - r²)² + μ̄_i h_i``.

    The constant that makes V_ij^a continuous at ``‖q̂‖ = h``; it is also ``sup V`` (the
    value at ``‖q̂‖ = 0``).

    :param mu_bar: μ̄_i [m/s²]; ``r``, ``h``, ``R`` [m] as in :func:`gamma`.
    :return: c_i [m²/s²], the broadcast shape of the parameters.
    """
    mu_bar, r, h, R = (np.asarray(x, dtype=float) for x in (mu_bar, r, h, R))
    h2, r2, R2 = h * h, r * r, R * R
    return gamma(mu_bar, r, h, R) * (h2 - R2) ** 2 / (h2 - r2) ** 2 + mu_bar * h


def check_law_parameters(*, mu_bar: ArrayLike, r: ArrayLike, h: ArrayLike, R: ArrayLike) -> None:
    """Validate the parameters of eqs. (4)-(5) once, off the hot path.

    Requires all values finite, ``mu_bar > 0`` and ``0 < r < h < R`` elementwise (Sec. II:
    R_i > r̄_i; Sec. III: h_i = r̄_i + Δ_i; Theorem 4.1 hypothesis R_i > r̄_i + Δ_i), the
    parameters mutually broadcastable, and ``h² - r²``, ``R² - h²`` positive in floating
    point (they are denominators of eq. 5).

    :param mu_bar: μ̄_i [m/s²], float or per-agent array.
    :param r: avoidance radius r [m].
    :param h: h_i = r̄_i + Δ_i [m].
    :param R: detection radius R_i [m].
    :raises ValueError: naming the violated condition and the offending values.
    """
    named = {"mu_bar": mu_bar, "r": r, "h": h, "R": R}
    arrays = {}
    for name, value in named.items():
        try:
            arr = np.asarray(value, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{name} must be a float or array of floats, got {value!r}") from exc
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name} must be finite, got {name}={arr.tolist()}")
        arrays[name] = arr
    try:
        np.broadcast_shapes(*(a.shape for a in arrays.values()))
    except ValueError as exc:
        shapes = {k: v.shape for k, v in arrays.items()}
        raise ValueError(f"law parameters must broadcast together, got shapes {shapes}") from exc
    m, r_, h_, R_ = arrays["mu_bar"], arrays["r"], arrays["h"], arrays["R"]
    if not np.all(m > 0):
        raise ValueError(f"need mu_bar > 0 (mu_bar = mu / 2), got mu_bar={m.tolist()}")
    if not np.all(r_ > 0):
        raise ValueError(f"need r > 0 (avoidance radius), got r={r_.tolist()}")
    if not np.all(h_ > r_):
        raise ValueError(
            f"need r < h (h = r_bar + Delta must exceed the avoidance radius r), "
            f"got r={r_.tolist()}, h={h_.tolist()}"
        )
    if not np.all(R_ > h_):
        raise ValueError(
            f"need h < R (detection radius R must exceed h = r_bar + Delta), "
            f"got h={h_.tolist()}, R={R_.tolist()}"
        )
    if not (np.all(h_ * h_ - r_ * r_ > 0) and np.all(R_ * R_ - h_ * h_ > 0)):
        raise ValueError(
            f"need h**2 - r**2 > 0 and R**2 - h**2 > 0 in floating point (denominators of "
            f"eq. 5); r, h, R are too close: r={r_.tolist()}, h={h_.tolist()}, R={R_.tolist()}"
        )


def avoidance_potential(
    q_hat_rel: ArrayLike, *, mu_bar: ArrayLike, r: ArrayLike, h: ArrayLike, R: ArrayLike
) -> Array:
    """Avoidance function V_ij^a of eq. (4).

    ``Γ (min{0, (s² - R²)/(s² - r²)})²`` for ``s = ‖q̂_ij‖ >= h`` (zero for ``s >= R``) and
    ``-μ̄ s + c`` for ``s < h``; continuous and C¹ except at ``s = 0``, where it takes its
    limit ``c`` (the maximum), consistent with the ``s = 0`` convention of
    :func:`avoidance_control`.

    :param q_hat_rel: ``q̂_ij = q_i - q̂_j`` [m], shape ``(..., n)``.
    :param mu_bar: μ̄_i [m/s²], broadcastable to ``...``.
    :param r: avoidance radius r [m], broadcastable to ``...``.
    :param h: h_i = r̄_i + Δ_i [m], broadcastable to ``...``.
    :param R: detection radius R_i [m], broadcastable to ``...``.
    :return: V_ij^a [m²/s²], shape ``...``.
    """
    q = np.asarray(q_hat_rel, dtype=float)
    mu_bar, r, h, R = (np.asarray(x, dtype=float) for x in (mu_bar, r, h, R))
    s = _scaled_norm(q)[0]
    # Clipping s to [h, R] leaves the outer branch unchanged where it is selected (s >= h),
    # realises min{0, .} (f = 0 for s >= R), and keeps every denominator >= h² - r² > 0.
    sc = np.clip(s, h, R)
    s2c = sc * sc
    f = (s2c - R * R) / (s2c - r * r)
    outer = gamma(mu_bar, r, h, R) * f * f
    inner = -mu_bar * s + c(mu_bar, r, h, R)
    return np.where(s >= h, outer, inner)


def avoidance_control(
    q_hat_rel: ArrayLike, *, mu_bar: ArrayLike, r: ArrayLike, h: ArrayLike, R: ArrayLike
) -> Array:
    """Avoidance control u_i^a = -∂V_ij^a/∂q_i, eqs. (3) and (5).

    With ``s = ‖q̂_ij‖``: ``0`` for ``s >= R``; ``K^a (R² - s²)/(s² - r²)³ q̂_ij`` for
    ``h <= s < R``; ``μ̄ q̂_ij / s`` for ``0 < s < h``; and, by convention where the paper
    leaves it undefined, ``μ̄ e_0`` (the first coordinate axis) at ``s = 0``. Hence
    ``‖u^a‖ <= μ̄`` everywhere, with equality for ``s <= h``, so the factor
    ``1 - ‖u^a‖/μ̄`` of eq. (2) switches the objective off inside h.

    :param q_hat_rel: ``q̂_ij = q_i - q̂_j`` [m], shape ``(..., n)``, n >= 1.
    :param mu_bar: μ̄_i [m/s²], broadcastable to ``...``.
    :param r: avoidance radius r [m], broadcastable to ``...``.
    :param h: h_i = r̄_i + Δ_i [m], broadcastable to ``...``.
    :param R: detection radius R_i [m], broadcastable to ``...``.
    :return: u_i^a [m/s²], shape ``(..., n)``.
    """
    q = np.asarray(q_hat_rel, dtype=float)
    batch, n = q.shape[:-1], q.shape[-1]
    params = [np.asarray(x, dtype=float) for x in (mu_bar, r, h, R)]
    shape = np.broadcast_shapes(batch, *(p.shape for p in params))
    if shape != batch:
        raise ValueError(f"parameters of shapes {[p.shape for p in params]} do not broadcast "
                         f"to the batch shape {batch} of q_hat_rel")  # fmt: skip
    flat = [np.ascontiguousarray(np.broadcast_to(p, batch)).reshape(-1) for p in params]
    ka = np.asarray(k_a(*flat), dtype=float)
    out = np.empty((int(np.prod(batch, dtype=int)), n))
    law_rows(np.ascontiguousarray(q).reshape(-1, n), *flat, ka, out)
    return out.reshape(q.shape)


def combined_control(
    u_o: ArrayLike, u_a: ArrayLike, v: ArrayLike, *, mu_bar: ArrayLike, k: ArrayLike
) -> Array:
    """Overall control of eq. (2): ``(1 - ‖u^a‖/μ̄) u^o + u^a - k q̇``.

    If ``‖u^o‖ <= μ̄``, ``‖u^a‖ <= μ̄`` and ``‖q̇‖ <= η = μ̄/k`` (Lemma 3.1) then
    ``‖u‖ <= 2 μ̄ = μ``. The factor ``1 - ‖u^a‖/μ̄`` is mathematically in [0, 1]; where
    ``‖u^a‖`` equals μ̄ (inside h) floating point can put the ratio a few ulps above 1, and
    only that rounding excess, up to ``sqrt(eps)`` ≈ 1.5e-8 (all inputs are cast to
    float64), is clamped to a factor of 0. A larger ratio is a logic error (u^a not produced by
    :func:`avoidance_control` with the same μ̄) and raises instead of being clipped.

    :param u_o: objective control u_i^o [m/s²], shape ``(..., n)``, ``‖u^o‖ <= μ̄``.
    :param u_a: avoidance control u_i^a [m/s²], shape ``(..., n)`` (eq. 5).
    :param v: velocity q̇_i [m/s], shape ``(..., n)``.
    :param mu_bar: μ̄_i [m/s²], broadcastable to ``...``.
    :param k: velocity gain k_i = μ̄_i/η_i [1/s], broadcastable to ``...``.
    :return: u_i [m/s²], shape ``(..., n)``.
    :raises ValueError: if ``‖u^a‖/μ̄ > 1 + sqrt(eps)`` anywhere.
    """
    u_o = np.asarray(u_o, dtype=float)
    u_a = np.asarray(u_a, dtype=float)
    v = np.asarray(v, dtype=float)
    mu_bar = np.asarray(mu_bar, dtype=float)
    ratio = np.linalg.norm(u_a, axis=-1) / mu_bar
    tol = np.sqrt(np.finfo(ratio.dtype).eps)
    if np.any(ratio > 1.0 + tol):
        raise ValueError(
            f"eq. (2) needs ||u_a|| <= mu_bar; got max ||u_a||/mu_bar = {np.max(ratio)!r} "
            f"(> 1 + {tol:.1e}, beyond rounding): pass u_a from avoidance_control with the "
            f"same mu_bar"
        )
    factor = np.maximum(1.0 - ratio, 0.0)  # only rounding (ratio <= 1 + tol) is clamped here
    return factor[..., np.newaxis] * u_o + u_a - _col(k) * v


def saturate(u: ArrayLike, bound: ArrayLike) -> Array:
    """Radial saturation ``u · min(1, bound/‖u‖)``; the identity for ``‖u‖ <= bound``.

    This is the objective-control saturation of Sec. V with its erratum fixed
    (``docs/paper.md``): ``ũ`` if ``‖ũ‖ <= μ̄``, else ``μ̄ ũ/‖ũ‖`` (the paper prints ``ũ/‖ũ‖``).
    Safe at ``u = 0`` (returns 0, no warning).

    :param u: vectors, e.g. ũ_i^o [m/s²], shape ``(..., n)``.
    :param bound: radial bound >= 0 in the units of u (e.g. μ̄_i), broadcastable to ``...``.
    :return: the saturated vectors, shape ``(..., n)``, norm <= bound (up to rounding).
    """
    u = np.asarray(u, dtype=float)
    bound = np.asarray(bound, dtype=float)
    norm = _scaled_norm(u)[0]
    over = norm > bound  # implies norm > 0
    scale = np.where(over, bound / np.where(over, norm, 1.0), 1.0)
    return scale[..., np.newaxis] * u


# ---------------------------------------------------------------------- the compiled law
@control_function
def _law(x, xb, xm, n, mu_bar, r, h, R, ka, out, ob, oi, add):
    """u^a of eq. (5) at x[xb, xm] (n,) into out[ob, oi] (n,), or added to it with ``add``;
    returns ‖u^a‖/μ̄ (the arithmetic of the functions above: scaled norm, the s = 0
    convention, the clip of s to [h, R]). Rows are addressed by index: the step kernel
    makes no views."""
    m = 0.0
    for k in range(n):
        m = max(m, abs(x[xb, xm, k]))
    msafe = m if m > 0 else 1.0
    t = 0.0
    for k in range(n):
        y = x[xb, xm, k] / msafe
        t += y * y
    t = math.sqrt(t)
    s = m * t
    if s < h:
        for k in range(n):
            term = mu_bar * ((x[xb, xm, k] / msafe) / t) if t > 0 else (mu_bar if k == 0 else 0.0)
            out[ob, oi, k] = out[ob, oi, k] + term if add else term
        return 1.0
    sc = min(max(s, h), R)
    s2c = sc * sc
    den = s2c - r * r
    gain = ka * (R * R - s2c) / den**3
    acc = 0.0
    for k in range(n):
        term = gain * x[xb, xm, k]
        out[ob, oi, k] = out[ob, oi, k] + term if add else term
        acc += term * term
    return min(math.sqrt(acc) / mu_bar, 1.0)


@jit
def law_rows(x, mu_bar, r, h, R, ka, out):
    """u^a of eq. (5) (the compiled law) for each row of x (M, n); parameters (M,)."""
    M, n = x.shape
    x3 = x.reshape((M, 1, n))
    out3 = out.reshape((M, 1, n))
    for m in range(M):
        _law(x3, m, 0, n, mu_bar[m], r[m], h[m], R[m], ka[m], out3, m, 0, False)


@control_function
def _crosstalk(x, b, m, n, mu_bar, u, i):
    """‖S − u^a_im‖: the push of agent i's other neighbours while it is in conflict with its
    m-th (‖x[b, m]‖ < h, so u^a_im = μ̄ x/‖x‖ as :func:`_law` computes it), with the sum S of
    every neighbour's term in u[b, i]."""
    mx = 0.0
    for k in range(n):
        mx = max(mx, abs(x[b, m, k]))
    msafe = mx if mx > 0 else 1.0
    t = 0.0
    for k in range(n):
        y = x[b, m, k] / msafe
        t += y * y
    t = math.sqrt(t)
    acc = 0.0
    for k in range(n):
        term = mu_bar * ((x[b, m, k] / msafe) / t) if t > 0 else (mu_bar if k == 0 else 0.0)
        e = u[b, i, k] - term
        acc += e * e
    return math.sqrt(acc)


#: the names of an agent's parameters, in the column order of :func:`avoidance_controller`'s
#: ``par``: shielded (1.0 or 0.0), μ̄_i, r, h_i, R_i, K^a_i, k_i and ρ_i, the crosstalk share
#: the design tolerates (``docs/n_agents.md``)
PARAM_NAMES = ("shielded", "mu_bar", "r", "h", "R", "k_a", "k", "rho")
_COLUMN = param_columns(PARAM_NAMES)
#: the columns the compiled law reads (numba compiles them in as constants)
P_SHIELDED = _COLUMN["shielded"]
P_MU_BAR = _COLUMN["mu_bar"]
P_R = _COLUMN["r"]
P_H = _COLUMN["h"]
P_RDET = _COLUMN["R"]
P_KA = _COLUMN["k_a"]
P_K = _COLUMN["k"]
P_RHO = _COLUMN["rho"]
#: the infos the law reports, and how each is reduced over a step's substeps: the fraction
#: of substeps with u^a ≠ 0, the largest ‖u^a‖/μ̄_i, whether a perceived distance was inside
#: h_i at any substep, whether the N-agent certificate held at every substep (the other
#: neighbours' push on an agent in conflict at most ρ_i μ̄_i; always for two agents, never
#: for an unshielded agent), and the mean ‖u − (u^o − k q̇)‖/μ̄_i (how far the law moved the
#: control from the env's own)
CONTROLLER_INFO = ("shield_active", "avoidance", "in_conflict", "certified", "intervention")
CONTROLLER_REDUCE = (REDUCE_MEAN, REDUCE_MAX, REDUCE_MAX, REDUCE_MIN, REDUCE_MEAN)
#: crosstalk within this share of μ̄_i counts as none (rounding of S − u^a_im)
CROSSTALK_RTOL = 1e-12


@control_function
def _to_surface(x, b, m, n, rho, h):
    """A static obstacle's slot as the law sees it (``docs/obstacles.md``): x[b, m] =
    q_i − ĉ (n,) shortened by the radius ρ to the measured surface distance ‖x‖ − ρ, its
    direction kept; a measured centre within ρ keeps its direction at a length inside h (the
    saturated push straight away from it)."""
    s2 = 0.0
    for k in range(n):
        s2 += x[b, m, k] * x[b, m, k]
    dist = math.sqrt(s2)
    if dist > rho:
        f = (dist - rho) / dist
    elif dist > 0.0:
        f = min(dist, 0.5 * h) / dist
    else:
        f = 1.0  # on the centre itself: the s = 0 convention of _law
    for k in range(n):
        x[b, m, k] = x[b, m, k] * f


@control_function
def avoidance_controller(b, i, x, det, uo, v, par, u, sv, topo):
    """Eq. (2) with u^a of eq. (5), for the env's controller interface
    (:mod:`colav_env.controller`): ``u = (1 − ‖u^a‖/μ̄) u^o + u^a − k q̇``, where u^a is the
    term of the one detected neighbour (the paper's two agents) or, for several, the sum of
    the detected neighbours' terms at their measured relative positions x[b, m] = q_i − q̂_j,
    scaled back to ‖u^a‖ ≤ μ̄ (``docs/n_agents.md``); u^a ≡ 0 for an agent with
    ``par[i, P_SHIELDED] = 0`` (a non-cooperative partner, Remark 4.2). A static obstacle's
    term is the same law at its measured surface distance (:func:`_to_surface`; x[b, m] is
    shortened in place). ``sv[b, i]`` gets :data:`CONTROLLER_INFO`."""
    n = uo.shape[2]
    mu = par[i, P_MU_BAR]
    frac = 0.0
    conflict = 0.0
    cert = 0.0
    calls = 0
    if par[i, P_SHIELDED] != 0.0:
        h = par[i, P_H]
        cert = 1.0
        kind, radius = topo[1], topo[2]
        for m in range(x.shape[1]):
            if kind[i, m] != 0 and det[b, m] > 0.0:
                _to_surface(x, b, m, n, radius[i, m], h)
        for m in range(x.shape[1]):
            if det[b, m] > 0.0:
                f = _law(
                    x, b, m, n, mu, par[i, P_R], h, par[i, P_RDET], par[i, P_KA], u, b, i, calls > 0
                )  # fmt: skip  (u[b, i] = Σ u^a_im for now)
                calls += 1
                frac = f
        if calls > 1:  # several terms: the certificate, then the sum scaled to μ̄
            limit = (par[i, P_RHO] + CROSSTALK_RTOL) * mu
            for m in range(x.shape[1]):
                if det[b, m] > 0.0:
                    s2 = 0.0
                    for k in range(n):
                        s2 += x[b, m, k] * x[b, m, k]
                    if math.sqrt(s2) < h and not _crosstalk(x, b, m, n, mu, u, i) <= limit:
                        cert = 0.0
            acc = 0.0
            for k in range(n):
                acc += u[b, i, k] * u[b, i, k]
            total = math.sqrt(acc)
            if total > mu:
                for k in range(n):
                    u[b, i, k] = u[b, i, k] * (mu / total)
            frac = min(total / mu, 1.0)
        for m in range(x.shape[1]):
            if det[b, m] > 0.0:
                s2 = 0.0
                for k in range(n):
                    s2 += x[b, m, k] * x[b, m, k]
                if math.sqrt(s2) < h:
                    conflict = 1.0
    if calls == 0:
        for k in range(n):
            u[b, i, k] = 0.0
    factor = max(1.0 - frac, 0.0)
    kg = par[i, P_K]
    moved = 0.0
    for k in range(n):
        dk = (factor - 1.0) * uo[b, i, k] + u[b, i, k]  # u − (u^o − k q̇)
        moved += dk * dk
        u[b, i, k] = factor * uo[b, i, k] + u[b, i, k] - kg * v[b, i, k]
    sv[b, i, 0] = 1.0 if frac > 0 else 0.0
    sv[b, i, 1] = min(frac, 1.0)
    sv[b, i, 2] = conflict
    sv[b, i, 3] = cert
    sv[b, i, 4] = math.sqrt(moved) / mu


@jit
def law_scenes(x, det, uo, par, u, sv, topo):
    """:func:`avoidance_controller` for every scene b and agent i: x (B, N, M, n) and det
    (B, N, M) are agent i's measured relative positions and detection flags, u^o (B, N, n);
    with no velocity, so u (B, N, n) is eq. (2) without −k q̇; ``sv`` (B, N, C) gets
    :data:`CONTROLLER_INFO`. The compiled law on arrays (:func:`shields.filter`)."""
    B, N = uo.shape[0], uo.shape[1]
    v = np.zeros_like(uo)
    for i in range(N):
        xi = x[:, i].copy()
        di = det[:, i].copy()
        for b in range(B):
            avoidance_controller(b, i, xi, di, uo, v, par, u, sv, topo)
