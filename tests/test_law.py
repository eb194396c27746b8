"""Equation-level tests of shields/law.py: eqs. (2)-(5), Lemma 3.1 and the Sec. V saturation.

Parameters are the paper's Sec. V example: μ̄ = (25, 30) m/s², r = 2.33 m,
h = r̄ + Δ = (3.81 + 1.5, 3.88 + 1.5) m, R = 5.5 m, k = (6.25, 6.0) 1/s.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from shields import law

MU_BAR = np.array([25.0, 30.0])
R_AV = 2.33
H = np.array([3.81 + 1.5, 3.88 + 1.5])
R_DET = 5.5
K = np.array([6.25, 6.0])
ETA = MU_BAR / K  # (4, 5) m/s, Lemma 3.1
PARAMS = {"mu_bar": MU_BAR, "r": R_AV, "h": H, "R": R_DET}
B = 64

pytestmark = pytest.mark.filterwarnings("error")


def _points(rng, radius, n):
    """Random points of shape (B, 2, n) with norms ``radius`` (broadcast to (B, 2))."""
    d = rng.normal(size=(B, 2, n))
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    return np.broadcast_to(radius, (B, 2))[..., None] * d


def _radii(rng, lo, hi):
    """Radii of shape (B, 2), uniform in [lo, hi) per agent (lo, hi broadcast to (2,))."""
    lo, hi = np.broadcast_to(lo, (2,)), np.broadcast_to(hi, (2,))
    return lo + (hi - lo) * rng.uniform(size=(B, 2))


REGIONS = {
    "inside_h": (0.05, H - 0.01),
    "between_h_and_R": (H + 0.005, R_DET - 0.005),
    "beyond_R": (R_DET + 0.005, 12.0),
}


def test_paper_constants():
    """Γ, K^a = 4Γ(R² - r²) and c match their closed forms (eqs. 4-5) for the paper's numbers."""
    g = law.gamma(MU_BAR, R_AV, H, R_DET)
    h2, r2, R2 = H**2, R_AV**2, R_DET**2
    np.testing.assert_allclose(g, MU_BAR * (h2 - r2) ** 3 / (4 * H * (R2 - h2) * (R2 - r2)))
    np.testing.assert_allclose(law.k_a(MU_BAR, R_AV, H, R_DET), 4 * g * (R2 - r2), rtol=1e-13)
    np.testing.assert_allclose(
        law.c(MU_BAR, R_AV, H, R_DET), g * (h2 - R2) ** 2 / (h2 - r2) ** 2 + MU_BAR * H
    )
    # V at 0 is its maximum c; V at R is 0.
    np.testing.assert_allclose(
        law.avoidance_potential(np.zeros((2, 2)), **PARAMS), law.c(MU_BAR, R_AV, H, R_DET)
    )


@pytest.mark.parametrize("n", [2, 3])
@pytest.mark.parametrize("region", list(REGIONS))
def test_control_is_minus_gradient_of_potential(region, n):
    """u^a = -∂V/∂q_i (eq. 3) by central differences, batched (B, N, n), per-agent params."""
    rng = np.random.default_rng([n, len(region)])
    lo, hi = REGIONS[region]
    q = _points(rng, _radii(rng, lo, hi), n)
    step = 1e-6
    grad = np.empty_like(q)
    for axis in range(n):
        e = np.zeros(n)
        e[axis] = step
        grad[..., axis] = (
            law.avoidance_potential(q + e, **PARAMS) - law.avoidance_potential(q - e, **PARAMS)
        ) / (2 * step)
    u = law.avoidance_control(q, **PARAMS)
    assert u.shape == q.shape
    np.testing.assert_allclose(u, -grad, atol=1e-5, rtol=1e-6)
    if region == "beyond_R":
        assert np.all(u == 0.0)
        assert np.all(law.avoidance_potential(q, **PARAMS) == 0.0)
    else:
        assert np.all(np.linalg.norm(u, axis=-1) > 0)


@pytest.mark.parametrize("n", [2, 3])
@pytest.mark.parametrize("boundary", ["h", "R"])
def test_continuity_at_boundaries(boundary, n):
    """V and u^a are continuous at ‖q̂‖ = h and at ‖q̂‖ = R; ‖u^a‖ = μ̄ at h (K^a erratum)."""
    rng = np.random.default_rng(n)
    radius = H if boundary == "h" else np.full(2, R_DET)
    q_lo = _points(rng, radius - 1e-9, n)
    q_hi = q_lo * ((radius + 1e-9) / (radius - 1e-9))[:, None]
    np.testing.assert_allclose(
        law.avoidance_potential(q_lo, **PARAMS), law.avoidance_potential(q_hi, **PARAMS), atol=1e-6
    )
    np.testing.assert_allclose(
        law.avoidance_control(q_lo, **PARAMS), law.avoidance_control(q_hi, **PARAMS), atol=1e-6
    )
    if boundary == "h":
        q_h = q_lo * (H / (H - 1e-9))[:, None]
        norm = np.linalg.norm(law.avoidance_control(q_h, **PARAMS), axis=-1)
        np.testing.assert_allclose(norm, np.broadcast_to(MU_BAR, norm.shape), rtol=1e-12)


def test_magnitude_bounded_and_factor_switches_objective_off_inside_h():
    """‖u^a‖ <= μ̄ everywhere, = μ̄ inside h; there eq. (2) reduces to u^a - k q̇ whatever u^o."""
    rng = np.random.default_rng(7)
    for n in (2, 3):
        q = _points(rng, _radii(rng, 0.0, 8.0), n)
        u_a = law.avoidance_control(q, **PARAMS)
        norm = np.linalg.norm(u_a, axis=-1)
        assert np.all(norm <= MU_BAR * (1 + 1e-12))
        inside = np.linalg.norm(q, axis=-1) < H
        assert inside.any() and (~inside).any()
        np.testing.assert_allclose(norm[inside], np.broadcast_to(MU_BAR, norm.shape)[inside])

        u_o = law.saturate(rng.normal(scale=30.0, size=q.shape), MU_BAR)
        v = law.saturate(rng.normal(scale=5.0, size=q.shape), ETA)
        u = law.combined_control(u_o, u_a, v, mu_bar=MU_BAR, k=K)
        np.testing.assert_allclose(u[inside], (u_a - K[:, None] * v)[inside], atol=1e-12)
        # Outside R, u^a = 0 and the objective passes through untouched.
        beyond = np.linalg.norm(q, axis=-1) >= R_DET
        assert beyond.any()
        np.testing.assert_array_equal(u[beyond], (u_o - K[:, None] * v)[beyond])


def test_combined_control_rejects_avoidance_beyond_rounding():
    """The factor is clamped only for rounding; an u^a longer than μ̄ is a logic error."""
    u_o = np.array([[0.0, 1.0], [1.0, 0.0]])  # orthogonal to u^a, so any leak shows
    v = np.zeros((2, 2))
    # A few ulps over μ̄: clamped to factor 0, so u^o is dropped.
    over = np.nextafter(np.nextafter(np.nextafter(MU_BAR, np.inf), np.inf), np.inf)
    u_a = np.array([[over[0], 0.0], [0.0, over[1]]])
    assert np.all(np.linalg.norm(u_a, axis=-1) / MU_BAR > 1.0)
    u = law.combined_control(u_o, u_a, v, mu_bar=MU_BAR, k=K)
    np.testing.assert_array_equal(u, u_a)
    with pytest.raises(ValueError, match="mu_bar"):
        law.combined_control(u_o, 1.01 * u_a, v, mu_bar=MU_BAR, k=K)


def _ball(vec, frac, radius):
    """``vec`` rescaled to norm ``frac * radius`` (the zero vector stays zero)."""
    vec = np.asarray(vec, dtype=float)
    norm = np.linalg.norm(vec)
    return vec * (frac * radius / norm) if norm > 0 else vec


_vec = st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3)
_frac = st.floats(0.0, 1.0)


@settings(max_examples=300, deadline=None)
@given(
    agent=st.sampled_from([0, 1]),
    n=st.sampled_from([2, 3]),
    q_dir=_vec,
    dist=st.floats(0.0, 7.0),
    uo_dir=_vec,
    uo_frac=_frac,
    v_dir=_vec,
    v_frac=_frac,
)
# Tight case: q̂, u^o aligned, q̇ opposite at full speed, at ‖q̂‖ = h (‖u^a‖ = μ̄).
@example(0, 2, [1, 0, 0], 0.5 * (H[0] + R_DET), [1, 0, 0], 1.0, [-1, 0, 0], 1.0)
@example(1, 3, [0, 1, 0], 5.4, [0, 1, 0], 1.0, [0, -1, 0], 1.0)
@example(0, 2, [0, 1, 0], 2.2e-160, [0, 0, 0], 0.0, [0, 0, 0], 0.0)  # subnormal squares
def test_overall_control_bounded_by_mu(agent, n, q_dir, dist, uo_dir, uo_frac, v_dir, v_frac):
    """‖u‖ <= μ = 2μ̄ when ‖u^o‖ <= μ̄ and ‖q̇‖ <= η = μ̄/k (Sec. III, Lemma 3.1)."""
    mu_bar, k = MU_BAR[agent], K[agent]
    q = _ball(q_dir[:n], 1.0, dist)
    u_o = _ball(uo_dir[:n], uo_frac, mu_bar)
    v = _ball(v_dir[:n], v_frac, mu_bar / k)
    u_a = law.avoidance_control(q, mu_bar=mu_bar, r=R_AV, h=H[agent], R=R_DET)
    u = law.combined_control(u_o, u_a, v, mu_bar=mu_bar, k=k)
    assert np.linalg.norm(u) <= 2 * mu_bar * (1 + 1e-12)


@pytest.mark.parametrize("n", [1, 2, 3])
def test_zero_distance_convention(n):
    """At ‖q̂‖ = 0 (undefined in eq. 5): u^a = μ̄ e_0, V = c, finite, no fp warnings."""
    q = np.zeros((B, 2, n))
    e0 = np.eye(n)[0]
    with np.errstate(all="raise"):
        u = law.avoidance_control(q, **PARAMS)
        V = law.avoidance_potential(q, **PARAMS)
        u_tot = law.combined_control(np.ones_like(q), u, np.zeros_like(q), mu_bar=MU_BAR, k=K)
    np.testing.assert_array_equal(u, np.broadcast_to(MU_BAR[:, None] * e0, u.shape))
    np.testing.assert_allclose(V, np.broadcast_to(law.c(MU_BAR, R_AV, H, R_DET), V.shape))
    np.testing.assert_allclose(u_tot, u, atol=1e-12)


def test_no_warnings_at_special_radii():
    """Exactly r, h, R, 0 and far away: finite results with all fp errors raising."""
    radii = np.stack(
        [np.zeros(2), np.full(2, R_AV), H, np.full(2, R_DET), np.full(2, 1e3), np.full(2, 0.1)]
    )  # (6, 2)
    q = np.zeros((6, 2, 3))
    q[..., 0] = radii
    with np.errstate(all="raise"):
        u = law.avoidance_control(q, **PARAMS)
        V = law.avoidance_potential(q, **PARAMS)
    assert np.all(np.isfinite(u)) and np.all(np.isfinite(V))
    # At exactly r (inside h) the avoidance is saturated, pointing away.
    np.testing.assert_allclose(u[1], np.outer(MU_BAR, np.eye(3)[0]))


def test_extreme_magnitudes():
    """Tiny and huge vectors: unit directions stay accurate, no overflow (scaled norms)."""
    d = np.array([[0.6, 0.8], [-0.6, 0.8]])  # unit vectors
    with np.errstate(all="raise"):
        for scale in (1e-200, 1e-160, 1e200):
            q = scale * d
            u = law.avoidance_control(q, **PARAMS)
            V = law.avoidance_potential(q, **PARAMS)
            u_o = law.saturate(q, MU_BAR)
            a = law.action_to_objective(q, MU_BAR)
            if scale < 1:
                np.testing.assert_allclose(u, MU_BAR[:, None] * d, rtol=1e-14)
                np.testing.assert_allclose(V, law.c(MU_BAR, R_AV, H, R_DET), rtol=1e-14)
                np.testing.assert_array_equal(u_o, q)
                np.testing.assert_allclose(a, MU_BAR[:, None] * q, rtol=1e-14)
                law.combined_control(q, u, q, mu_bar=MU_BAR, k=K)  # ratio within rounding
            else:
                assert np.all(u == 0.0) and np.all(V == 0.0)
                np.testing.assert_allclose(u_o, MU_BAR[:, None] * d, rtol=1e-14)
                np.testing.assert_allclose(a, MU_BAR[:, None] * d, rtol=1e-14)


def test_saturate_and_action_to_objective():
    """Radial bounds, identity for short inputs, direction kept, safe at zero (Sec. V erratum)."""
    rng = np.random.default_rng(3)
    u = rng.normal(scale=40.0, size=(B, 2, 2))
    with np.errstate(all="raise"):
        s = law.saturate(u, MU_BAR)
        s0 = law.saturate(np.zeros((3, 2, 2)), MU_BAR)
        a0 = law.action_to_objective(np.zeros((3, 2, 2)), MU_BAR)
    norm_u, norm_s = np.linalg.norm(u, axis=-1), np.linalg.norm(s, axis=-1)
    long = norm_u > MU_BAR
    assert long.any() and (~long).any()
    # Long inputs land on the sphere of radius μ̄ (not the unit sphere: the erratum).
    np.testing.assert_allclose(norm_s[long], np.broadcast_to(MU_BAR, long.shape)[long])
    np.testing.assert_array_equal(s[~long], u[~long])
    np.testing.assert_allclose(s / norm_s[..., None], u / norm_u[..., None])
    assert s0.shape == (3, 2, 2) and np.all(s0 == 0.0)
    assert a0.shape == (3, 2, 2) and np.all(a0 == 0.0)

    a = rng.uniform(-1.0, 1.0, size=(B, 2, 3))
    uo = law.action_to_objective(a, MU_BAR)
    norm_a, norm_uo = np.linalg.norm(a, axis=-1), np.linalg.norm(uo, axis=-1)
    assert np.all(norm_uo <= MU_BAR * (1 + 1e-12))
    unit = norm_a <= 1.0
    assert unit.any() and (~unit).any()
    np.testing.assert_allclose(uo[unit], (MU_BAR[:, None] * a)[unit])
    np.testing.assert_allclose(norm_uo[~unit], np.broadcast_to(MU_BAR, unit.shape)[~unit])
    # The cube's corner maps to μ̄ times the unit diagonal.
    corner = law.action_to_objective(np.ones((2, 2)), MU_BAR)
    np.testing.assert_allclose(corner, np.sqrt(0.5) * np.stack([MU_BAR, MU_BAR], axis=-1))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"mu_bar": 0.0}, "mu_bar > 0"),
        ({"mu_bar": np.array([25.0, np.nan])}, "finite"),
        ({"r": 0.0}, "r > 0"),
        ({"h": np.array([5.31, 2.0])}, "r < h"),
        ({"R": 5.35}, "h < R"),
        ({"h": np.array([1.0, 2.0, 3.0])}, "broadcast"),
    ],
)
def test_check_law_parameters(kwargs, match):
    """Each violated condition is named, with the values."""
    law.check_law_parameters(**PARAMS)
    with pytest.raises(ValueError, match=match):
        law.check_law_parameters(**{**PARAMS, **kwargs})
