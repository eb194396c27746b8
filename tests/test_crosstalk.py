"""The N-agent certificate (docs/n_agents.md): the crosstalk a design tolerates, checked
against the worst case it claims to cover.

Equation-level tier, as tests/test_design.py checks (10) against (6): the pointwise lemma
against an exhaustive search over the crosstalk direction; the window bounds (6) and (S1)
with crosstalk against a dense integration (continuous) and the exact held recursion
(sampled) of Lemma 4.1's extreme case with the crosstalk in its worst direction at every
instant: β_ij(t_f) >= 0 at the tolerated share, < 0 a little above it. Then the solver:
``crosstalk=`` targets, N = 2..8 designs, the largest feasible share, bad inputs, the CLI.
"""

from __future__ import annotations

import functools
import json
import math

import numpy as np
import pytest
from scipy.integrate import quad

from shields.conditions import (
    Design,
    InfeasibleDesignError,
    crosstalk_tolerance,
    design,
    largest_crosstalk,
)
from shields.conditions.crosstalk import RHO_LIMIT, pointwise_bound, tolerance
from shields.conditions.sampled import (
    bound_continuous,
    bound_hold,
    certified_slack,
    push_continuous,
    push_curvature_bound,
    push_hold,
)

PAPER = dict(mu=(50.0, 60.0), eta=(4.0, 5.0), delta=(1.5, 1.5), R=(5.5, 5.5), r_star=1.0)
HOLD = 0.005  # the shield's default hold dt/substeps
MARGIN = 0.01  # shields.shield.DEFAULT_SPEED_MARGIN
RNG = np.random.default_rng(20261217)


@functools.cache
def _paper(items):
    return design(**PAPER, **dict(items))


def paper(**kwargs) -> Design:
    """``design(**PAPER, **kwargs)``, solved once per test session (designs are immutable)."""
    return _paper(tuple(sorted(kwargs.items())))


# ---------------------------------------------------------------------------------------------
# The N-agent law's input, written out independently of the solver
# ---------------------------------------------------------------------------------------------


def applied_input(e_hat, p, u_o, mu_bar):
    """(1 − ‖u^a‖/μ̄) u^o + u^a with u^a = S min(1, μ̄/‖S‖), S = μ̄ ê + p: agent i's input
    less the damping, while the pair term of neighbour j is saturated (μ̄ ê) and the other
    neighbours add p. Broadcasts over leading axes (last axis: the plane)."""
    s = mu_bar * e_hat + p
    norm = np.linalg.norm(s, axis=-1, keepdims=True)
    u_a = s * np.minimum(1.0, mu_bar / norm)
    return (1.0 - np.linalg.norm(u_a, axis=-1, keepdims=True) / mu_bar) * u_o + u_a


def worst_component(angle, rho, mu_bar=1.0, n_dir=256):
    """min over crosstalk ‖p‖ <= ρ μ̄ of e_f·(input) with e_f = x̂, ê at ``angle`` from e_f and
    the objective input −μ̄ e_f (its worst), for an array of angles; the direction of p is
    searched on the circle ‖p‖ = ρ μ̄ (where the minimum lies: the component decreases
    along every ray from ê) by a grid and a finer grid around its best point."""
    angle = np.atleast_1d(np.asarray(angle, dtype=float))
    e_hat = np.stack([np.cos(angle), np.sin(angle)], -1)[:, None, :]
    u_o = np.array([-mu_bar, 0.0])

    def comp(psi):
        p = rho * mu_bar * np.stack([np.cos(psi), np.sin(psi)], -1)
        return applied_input(e_hat, p, u_o, mu_bar)[..., 0]

    psi = np.linspace(0.0, 2 * np.pi, n_dir, endpoint=False)[None, :]
    best = psi[0, np.argmin(comp(psi), axis=1)][:, None]
    step = 2 * np.pi / n_dir
    fine = best + np.linspace(-step, step, n_dir)[None, :]
    fine2 = fine[np.arange(fine.shape[0]), np.argmin(comp(fine), axis=1)][:, None]
    finer = fine2 + np.linspace(-4 * step / n_dir, 4 * step / n_dir, 64)[None, :]
    return np.minimum(comp(fine).min(axis=1), comp(finer).min(axis=1))


def continuous_worst(*, k, c, phi, window, rho, mu_bar, n=401):
    """β_ij(t_f)/‖q_ij(t_f)‖ of Lemma 4.1's extreme case with crosstalk in its worst
    direction at every instant: start velocity −η e_f, measured direction off e_f by
    φ + c (t_f − τ), objective −μ̄ e_f; dense integration (Simpson) of
    e_f·q̇(t_f) = −η e^{−kδ} + ∫_0^δ e^{−kτ} e_f·w(τ) dτ."""
    tau = np.linspace(0.0, window, n)
    f = np.exp(-k * tau) * worst_component(phi + c * tau, rho, mu_bar)
    from scipy.integrate import simpson

    return -mu_bar / k * math.exp(-k * window) + simpson(f, x=tau)


def held_worst(*, k, c, phi, hold, m, s, rho, mu_bar):
    """The same under the zero-order hold: the exact held recursion of eq. (2) over m whole
    holds and the partial one s (docs/sampled_data.md Step 3), the crosstalk in its worst
    direction at every sample."""
    eta = mu_bar / k
    v = -eta
    a = 1.0 - k * hold
    angles = c * (s + hold * np.arange(m, 0, -1)) + phi  # samples t_f − s − l h, oldest first
    comps = worst_component(angles, rho, mu_bar) if m else np.zeros(0)
    for w in comps:  # the component along e_f is all β needs (the recursion is linear)
        v = a * v + hold * w
    w_last = float(worst_component(c * s + phi, rho, mu_bar)[0])
    return (1.0 - k * s) * v + s * w_last


def agent_params(d: Design, i: int):
    c = d.eta_sum[i] / d.r_eps
    return dict(k=d.k[i], c=c, phi=math.asin(d.delta[i] / d.r_eps)), d.theta[i] / c


# ---------------------------------------------------------------------------------------------
# The pointwise lemma
# ---------------------------------------------------------------------------------------------


def test_pointwise_bound_holds_for_every_crosstalk_and_objective_and_is_first_order_tight():
    """e_f·w >= μ̄ (cos φ − 2ρ cos(φ/2)) for random p (‖p‖ <= ρμ̄), u^o (‖u^o‖ <= μ̄) and ê,
    in 2-D and 3-D; the worst direction comes within O(ρ²) of it; and it is sharper than
    the crude cos φ − 2ρ, and sharp exactly at φ = 0 (p = −ρμ̄ e_f)."""
    for dim in (2, 3):
        n = 200_000
        mu_bar = RNG.uniform(1, 40, n)[:, None]
        rho = RNG.uniform(0, 0.99, n)[:, None]
        phi = RNG.uniform(0, math.pi / 2, n)
        e_f = np.zeros((n, dim))
        e_f[:, 0] = 1.0
        e_hat = np.zeros((n, dim))
        e_hat[:, 0], e_hat[:, 1] = np.cos(phi), np.sin(phi)
        p = RNG.normal(size=(n, dim))
        p *= (
            rho
            * mu_bar
            * RNG.uniform(0, 1, (n, 1)) ** (1 / dim)
            / np.linalg.norm(p, axis=1)[:, None]
        )
        u_o = RNG.normal(size=(n, dim))
        u_o *= mu_bar * RNG.uniform(0, 1, (n, 1)) / np.linalg.norm(u_o, axis=1)[:, None]
        u_o[: n // 2] = -mu_bar[: n // 2] * e_f[: n // 2]  # the worst objective, half the time
        w = applied_input(e_hat, p, u_o, mu_bar)
        comp = (w * e_f).sum(axis=1) / mu_bar[:, 0]
        lb = pointwise_bound(np.cos(phi), rho[:, 0])
        assert (comp >= lb - 1e-12).all()
        assert np.linalg.norm(w, axis=1).max() <= mu_bar.max() * (1 + 1e-12)  # Lemma 3.1's ‖w‖
    for phi in (0.0, 0.3, 0.7, 1.2, 1.5):
        for rho in (0.002, 0.01, 0.05, 0.2):
            exact = float(worst_component(phi, rho)[0])
            lb = float(pointwise_bound(math.cos(phi), rho))
            assert lb - 1e-12 <= exact <= lb + 2.0 * rho * rho  # tight to first order in ρ
            assert lb >= math.cos(phi) - 2 * rho - 1e-15  # sharper than the crude bound
            assert exact < math.cos(phi) - 1.0 * rho * math.cos(phi / 2)  # the 2 is needed
    assert float(worst_component(0.0, 0.1)[0]) == pytest.approx(1 - 0.2, abs=1e-9)


# ---------------------------------------------------------------------------------------------
# The window: (6) and (S1) with crosstalk
# ---------------------------------------------------------------------------------------------


def test_push_weights_are_the_integral_and_the_sum_they_stand_for():
    for _ in range(20):
        k, c, phi = RNG.uniform(1, 12), RNG.uniform(0.5, 8), RNG.uniform(0, 1.2)
        dt = RNG.uniform(0, (math.pi / 2 - phi) / c)
        q, _ = quad(lambda t, k=k, c=c, phi=phi: math.exp(-k * t) * math.cos((c * t + phi) / 2),
                    0, dt, epsabs=1e-14)  # fmt: skip
        assert float(push_continuous(dt, k=k, c=c, phi=phi)) == pytest.approx(q, rel=1e-11)
        h = RNG.uniform(1e-4, 1 / k)
        m, s = int(RNG.integers(0, 40)), RNG.uniform(0, h)
        a = 1 - k * h
        direct = (1 - k * s) * h * sum(
            a ** (l - 1) * math.cos((c * (s + l * h) + phi) / 2) for l in range(1, m + 1)
        ) + s * math.cos((c * s + phi) / 2)
        assert float(push_hold(m, s, k=k, c=c, phi=phi, hold=h)) == pytest.approx(direct, rel=1e-11)
        for rho in (0.0, 0.1):
            f = bound_hold(m, s, k=k, c=c, phi=phi, hold=h, crosstalk=rho)
            assert f == bound_hold(m, s, k=k, c=c, phi=phi, hold=h) - 2 * rho * push_hold(
                m, s, k=k, c=c, phi=phi, hold=h
            )


def test_push_weight_curvature_bound_and_the_certified_minimum_with_crosstalk():
    """|∂²G/∂s²| <= 2c + c²/(4k) + h c²/4 (finite differences), and the certified minimum
    over the hold with crosstalk is below the dense minimum of F − 2ρG and close to it."""
    for _ in range(60):
        k, c, phi = RNG.uniform(1, 12), RNG.uniform(0.5, 8), RNG.uniform(0, 1.2)
        h = RNG.uniform(1e-4, 1 / k)
        m = int(RNG.integers(0, 40))
        s = np.linspace(0, h, 2001)
        g = push_hold(m, s, k=k, c=c, phi=phi, hold=h)
        d2 = np.diff(g, 2) / (s[1] - s[0]) ** 2
        assert np.abs(d2).max() <= push_curvature_bound(k=k, c=c, hold=h) * (1 + 1e-6) + 1e-9
        rho = RNG.uniform(0, 0.3)
        dt = RNG.uniform(h, 40 * h)
        s = np.linspace(0, h, 20001)[:-1]
        x = dict(k=k, c=c, phi=phi, hold=h, crosstalk=rho)
        dense = bound_hold(np.floor((dt - s) / h).astype(int), s, **x)
        cert = float(certified_slack(dt, **x))
        assert cert <= dense.min() + 1e-15
        assert cert >= dense.min() - 2 * h / 64 - 1e-6


def test_bounds_with_crosstalk_are_non_decreasing_in_the_window():
    """What the exact search for θ_min relies on, for every ρ < 1/2."""
    for _ in range(200):
        k, c, phi = RNG.uniform(1, 12), RNG.uniform(0.5, 8), RNG.uniform(0, 1.2)
        rho = RNG.uniform(0, RHO_LIMIT)
        h = RNG.uniform(1e-4, 1 / k)
        d = np.linspace(0, (math.pi / 2 - phi) / c, 300)
        assert (np.diff(bound_continuous(d, k=k, c=c, phi=phi, crosstalk=rho)) >= -1e-15).all()
        s = RNG.uniform(0, h, size=6)
        m_max = max(int(((math.pi / 2 - phi) / c - h) / h), 1)
        m = np.arange(0, m_max)[:, None]
        f = bound_hold(m, s[None, :], k=k, c=c, phi=phi, hold=h, crosstalk=rho)
        assert (np.diff(f, axis=0) >= -1e-15).all()


def test_continuous_window_with_worst_crosstalk_is_above_the_bound_and_tight():
    """Dense integration of the extreme case, crosstalk in its worst direction at every
    instant, against μ̄ (F^c − 2ρ G^c): never below it, within O(ρ²) of it."""
    d = design(**PAPER, r=2.33)
    for i in (0, 1):
        par, window = agent_params(d, i)
        for rho in (0.0, 0.01, 0.05, 0.2):
            exact = continuous_worst(**par, window=window, rho=rho, mu_bar=d.mu_bar[i])
            bound = d.mu_bar[i] * float(bound_continuous(window, **par, crosstalk=rho))
            assert exact >= bound - 1e-9
            assert exact <= bound + d.mu_bar[i] * 2 * rho * rho * window + 1e-9


@pytest.mark.parametrize("target", [0.01, 0.02])
def test_tolerated_crosstalk_keeps_beta_nonnegative_and_more_breaks_it_continuous(target):
    """The design for a crosstalk target tolerates it; the extreme case with the crosstalk
    at the tolerated share still moves away (β >= 0), at 1.25 times the share it does not."""
    d = paper(crosstalk=target)
    rho = d.crosstalk
    for i in (0, 1):
        assert rho[i] >= target
        par, window = agent_params(d, i)
        mb = d.mu_bar[i]
        assert continuous_worst(**par, window=window, rho=rho[i], mu_bar=mb) >= 0.0
        assert continuous_worst(**par, window=window, rho=1.25 * rho[i], mu_bar=mb) < 0.0
    # The two-agent design tolerates none: the extreme case at a 1% share already fails.
    d0 = paper()
    for i in (0, 1):
        assert d0.crosstalk[i] < 1e-12
        par, window = agent_params(d0, i)
        assert continuous_worst(**par, window=window, rho=0.01, mu_bar=d0.mu_bar[i]) < 0.0


def test_held_window_with_worst_crosstalk_is_above_the_bound():
    """The exact held recursion with worst crosstalk at every sample against
    μ̄ (F − 2ρG)(m, s) of (S1): never below, within O(ρ²)."""
    for _ in range(40):
        k, c, phi = RNG.uniform(2, 10), RNG.uniform(1, 6), RNG.uniform(0.1, 0.9)
        h = RNG.uniform(1e-3, 0.5 / k)
        mu_bar = RNG.uniform(5, 40)
        s = RNG.uniform(0, h)
        # the window's angles stay below π/2 (θ_i < asin(S_i/r_ε) in Lemma 4.1)
        m = int(RNG.integers(0, max(int(((math.pi / 2 - phi) / c - s) / h), 0) + 1))
        rho = RNG.uniform(0, 0.3)
        exact = held_worst(k=k, c=c, phi=phi, hold=h, m=m, s=s, rho=rho, mu_bar=mu_bar)
        bound = mu_bar * float(bound_hold(m, s, k=k, c=c, phi=phi, hold=h, crosstalk=rho))
        assert exact >= bound - 1e-9
        assert exact <= bound + mu_bar * 2 * rho * rho * (m * h + s) + 1e-9


def test_tolerated_crosstalk_keeps_beta_positive_and_more_breaks_it_under_the_hold():
    """As the continuous test, at the shield's hold and speed margin, for every phase s of
    the hold: the certified ρ keeps β > margin·(1 − 1e-6); 1.25 ρ breaks β >= 0."""
    d = paper(hold=HOLD, speed_margin=MARGIN, crosstalk=0.01)
    rho = d.crosstalk
    for i in (0, 1):
        assert rho[i] >= 0.01
        par, window = agent_params(d, i)
        mb = d.mu_bar[i]
        jump = math.fmod(window, HOLD)  # just after it the window loses a whole hold: worst
        phases = np.append(np.linspace(0.0, HOLD, 33)[:-1], jump * (1 + 1e-9) + 1e-12)
        ok = [
            held_worst(
                **par, hold=HOLD, m=math.floor((window - s) / HOLD), s=s, rho=rho[i], mu_bar=mb
            )
            for s in phases
        ]
        assert min(ok) > MARGIN * (1 - 1e-6)
        bad = [
            held_worst(
                **par,
                hold=HOLD,
                m=math.floor((window - s) / HOLD),
                s=s,
                rho=1.25 * rho[i],
                mu_bar=mb,
            )
            for s in phases
        ]
        assert min(bad) < 0.0


def test_tolerance_is_the_largest_share_with_certified_slack():
    for hold in (0.0, 0.002, HOLD):
        for _ in range(15):
            k, c, phi = RNG.uniform(2, 10), RNG.uniform(1, 6), RNG.uniform(0.1, 0.9)
            if k * hold > 1:
                continue
            window = RNG.uniform(0.5, 0.98) * (math.pi / 2 - phi) / c
            target = RNG.uniform(0, 0.002)
            rho = float(tolerance(window, k=k, c=c, phi=phi, hold=hold, target=target))
            base = float(certified_slack(window, k=k, c=c, phi=phi, hold=hold))
            if not base > target:
                assert rho == 0.0
                continue
            assert 0 <= rho < RHO_LIMIT
            x = dict(k=k, c=c, phi=phi, hold=hold)
            assert float(certified_slack(window, **x, crosstalk=rho)) > target
            assert float(certified_slack(window, **x, crosstalk=rho * (1 + 1e-9) + 1e-15)) <= target


# ---------------------------------------------------------------------------------------------
# The solver
# ---------------------------------------------------------------------------------------------


def test_two_agent_designs_are_unchanged_and_tolerate_no_crosstalk():
    d = paper()
    assert d.crosstalk_target == (0.0, 0.0)
    assert d.r_bar == pytest.approx((3.795646, 3.881288), abs=2e-6)
    assert max(d.crosstalk) < 1e-12  # minimax: every θ_i is minimal, no slack to spare
    assert design(**PAPER, crosstalk=0.0) == d
    sh = paper(hold=HOLD, speed_margin=MARGIN)
    assert max(sh.crosstalk) < 1e-4
    assert crosstalk_tolerance(sh) == sh.crosstalk == sh.crosstalk_tolerance(HOLD)
    assert sh.crosstalk_tolerance(HOLD, speed_margin=0.0) > sh.crosstalk  # the margin's part
    assert sh.crosstalk_tolerance(1.0) == (0.0, 0.0)  # k h > 1: nothing is tolerated


@pytest.mark.parametrize(
    "kwargs",
    [dict(crosstalk=0.01), dict(crosstalk=(0.02, 0.005)), dict(hold=HOLD, speed_margin=MARGIN,
                                                                  crosstalk=0.015)],
)  # fmt: skip
def test_crosstalk_targets_are_met_at_the_smallest_radii(kwargs):
    d = paper(**kwargs)
    target = d.crosstalk_target
    assert all(r >= t for r, t in zip(d.crosstalk, target, strict=True))
    base = paper(**{k: v for k, v in kwargs.items() if k != "crosstalk"})
    assert max(d.r_bar) > max(base.r_bar)  # tolerance costs conflict radius
    # θ_i is the smallest for the target at that r: a hair less does not tolerate it
    for i in (0, 1):
        par, window = agent_params(d, i)
        smaller = float(certified_slack(window * (1 - 1e-6), **par, hold=d.hold,
                                        crosstalk=target[i]))  # fmt: skip
        assert not smaller > d.speed_margin / d.mu_bar[i]
    assert "crosstalk rho_i" in d.objective
    assert Design.from_dict(json.loads(json.dumps(d.to_dict()))) == d


def test_largest_crosstalk_is_the_feasibility_boundary():
    rho, r = largest_crosstalk(**PAPER)
    assert rho == pytest.approx(0.0271, abs=2e-4) and r == pytest.approx(2.349, abs=5e-3)
    d = design(**PAPER, crosstalk=0.995 * rho)
    assert max(d.r_bar) > 3.99  # at the edge of (9): r̄_i < R − Δ = 4 m
    with pytest.raises(InfeasibleDesignError, match=r"\(9\) fails for agent 2 .*crosstalk"):
        design(**PAPER, crosstalk=1.005 * rho)
    rho_h, _ = largest_crosstalk(**PAPER, hold=HOLD, speed_margin=MARGIN)
    assert rho_h == pytest.approx(0.0186, abs=2e-4)  # the hold and the margin cost some
    assert largest_crosstalk(**{**PAPER, "R": (7.0, 7.0)})[0] > 0.2  # a larger R buys a lot


def test_n_agents_design_against_the_fastest_neighbour():
    """N = 3: agent i's condition uses η_i + max_{j≠i} η_j, so each θ_i is the two-agent θ of
    the pair (i, fastest other) at the same r; identical agents give the two-agent design."""
    spec = dict(mu=(50.0, 60.0, 60.0), eta=(4.0, 5.0, 5.0), delta=(1.5, 1.5, 1.5),
                R=(6.0, 6.0, 6.0), r_star=1.0)  # fmt: skip
    d = design(**spec, r=2.4)
    assert d.n_agents == 3 and d.eta_sum == (9.0, 10.0, 10.0)
    pair_01 = design(**{**PAPER, "R": (6.0, 6.0)}, r=2.4)
    pair_12 = design(mu=(60.0, 60.0), eta=(5.0, 5.0), delta=(1.5, 1.5), R=(6.0, 6.0),
                     r_star=1.0, r=2.4)  # fmt: skip
    assert d.theta == (pair_01.theta[0], pair_12.theta[0], pair_12.theta[1])
    assert d.theta[1] > pair_01.theta[1]  # a faster neighbour needs a longer window
    same = dict(mu=(50.0,) * 3, eta=(4.0,) * 3, delta=(1.5,) * 3, R=(5.5,) * 3, r_star=1.0)
    two = design(**{k: (v[:2] if isinstance(v, tuple) else v) for k, v in same.items()})
    three = design(**same)
    assert three.r == two.r and three.theta == (two.theta[0],) * 3


def random_spec(n, seed):
    rng = np.random.default_rng(seed)
    spec = dict(mu=rng.uniform(45, 70, n), eta=rng.uniform(3.5, 5.0, n),
                delta=rng.uniform(0.5, 1.5, n), R=rng.uniform(6.5, 8.0, n), r_star=1.0)  # fmt: skip
    return spec, rng.uniform(0.0, 0.1, n)


def check_n_agent_design(d, n, target, margin):
    d.verify()
    assert d.n_agents == len(d.theta) == len(d.crosstalk) == n
    assert all(r >= t for r, t in zip(d.crosstalk, target, strict=True))
    assert all(b < R - x for b, R, x in zip(d.r_bar, d.R, d.delta, strict=True))
    assert min(d.separation_speed(crosstalk=target)) > margin
    # ρ_i is the largest share: 10% more leaves no certified separating speed above the margin
    more = np.minimum(1.1 * np.array(d.crosstalk), 0.49)
    assert all(v <= margin for v in d.separation_speed(crosstalk=more))
    assert d.covers_hold(d.hold) == []


@pytest.mark.parametrize("n", [3, 4, 5, 6, 7, 8])
def test_random_n_agent_designs_verify_and_meet_their_crosstalk_target(n):
    spec, target = random_spec(n, n)
    d = design(**spec, r=2.6, hold=HOLD, speed_margin=MARGIN, crosstalk=target)
    check_n_agent_design(d, n, target, MARGIN)


def test_optimised_n_agent_design():
    spec, target = random_spec(4, 44)
    d = design(**spec, crosstalk=target)
    check_n_agent_design(d, 4, target, 0.0)
    assert d.objective.startswith("minimise max_i r_bar_i")
    for dr in (-0.01, 0.01):  # a local minimum of the stated objective
        assert max(design(**spec, crosstalk=target, r=d.r + dr).r_bar) > max(d.r_bar)


@pytest.mark.parametrize(
    "kwargs, error, message",
    [
        (dict(crosstalk=-0.1), ValueError, r"crosstalk must lie in \[0, 1\)"),
        (dict(crosstalk=1.0), ValueError, r"crosstalk must lie in \[0, 1\)"),
        (dict(crosstalk=float("nan")), ValueError, r"crosstalk must lie in \[0, 1\)"),
        (dict(crosstalk="a"), ValueError, r"crosstalk must be a number or one number per agent"),
        (dict(crosstalk=(0.1, 0.1, 0.1)), ValueError, r"one number per agent \(2 agents\)"),
        (dict(crosstalk=0.5), InfeasibleDesignError, r"no design tolerates rho >= 0\.5"),
        (dict(crosstalk=0.05), InfeasibleDesignError,
         r"\(9\) fails for agent 2 at every r where \(10\) with crosstalk rho = 0\.05 is "
         r"solvable: best is r_bar_2 = 4\.1\d* m .* needs < R_2 - Delta_2 = 4 m "
         r".*largest_crosstalk"),
        (dict(crosstalk=0.05, r=2.4), InfeasibleDesignError,
         r"\(9\) fails for agent 1: r_bar_1 = 4\.0\d+ m >= R_1 - Delta_1 = 4 m at r = 2\.4 m "
         r"with crosstalk rho_1 = 0\.05"),
        (dict(crosstalk=0.45, r=2.4, R=(9.0, 9.0)), InfeasibleDesignError,
         r"no theta_1 in .* satisfies \(10\) with crosstalk rho = 0\.45 at r = 2\.4 m"),
        (dict(mu=(50.0, 60.0, 70.0)), ValueError, r"eta has 2 values but mu has 3"),
    ],
)  # fmt: skip
def test_bad_crosstalk_inputs_raise_clear_errors(kwargs, error, message):
    with pytest.raises(error, match=message) as info:
        design(**{**PAPER, **kwargs})
    if error is ValueError:
        assert not isinstance(info.value, InfeasibleDesignError)


def test_design_record_checks_its_crosstalk_target():
    d = paper(crosstalk=0.01)
    import dataclasses

    with pytest.raises(InfeasibleDesignError, match=r"with crosstalk rho = 0\.02 fails for agent"):
        dataclasses.replace(d, crosstalk_target=(0.02, 0.02)).verify()
    with pytest.raises(ValueError, match=r"crosstalk_target must be a number or one number per"):
        dataclasses.replace(d, crosstalk_target=(0.01, 0.01, 0.01))


# ---------------------------------------------------------------------------------------------
# CLI
# ---------------------------------------------------------------------------------------------


def run_cli(capsys, *args):
    """``python -m shields.conditions`` in process (tests/test_design.py runs the module)."""
    from shields.conditions import main

    code = main(list(args))
    out = capsys.readouterr()
    return code, out.out, out.err


def test_cli_crosstalk_column_target_and_largest(capsys):
    code, out, err = run_cli(capsys, "--r", "2.4", "--crosstalk", "0.01")
    assert code == 0, err
    lines = out.splitlines()
    header = next(ln for ln in lines if ln.split()[:1] == ["agent"]).split()
    rows = [ln.split() for ln in lines if ln.split()[:1] in (["1"], ["2"])]
    rho = [float(r[header.index("crosstalk_rho")]) for r in rows]
    assert len(rho) == 2 and min(rho) >= 0.01
    code, out, err = run_cli(capsys, "--json", "--largest-crosstalk")
    assert code == 0, err
    assert json.loads(out)["largest_crosstalk"] == pytest.approx(largest_crosstalk(**PAPER)[0])
    code, out, err = run_cli(capsys, "--crosstalk", "0.05")
    assert code == 2 and out == "" and "(9) fails for agent 2" in err


def test_cli_n_agents_from_the_lists(capsys):
    code, out, err = run_cli(capsys, "--json", "--mu", "50", "60", "60", "--eta", "4", "5", "5",
                             "--delta", "1.5", "--R", "6", "--r", "2.4")  # fmt: skip
    assert code == 0, err
    spec = dict(mu=(50.0, 60.0, 60.0), eta=(4.0, 5.0, 5.0), delta=(1.5,) * 3, R=(6.0,) * 3,
                r_star=1.0, r=2.4)  # fmt: skip
    assert json.loads(out) == design(**spec).to_dict()
    code, out, err = run_cli(capsys, "--mu", "50", "60", "60")  # eta's default has 2 values
    assert code == 2 and "--eta has 2 values but another per-agent option has 3" in err


@pytest.mark.parametrize(
    "n_agents, R, feasible, infeasible",
    [(2, 5.5, 0.0186, 0.019), (3, 7.0, 0.233, 0.234), (4, 7.0, 0.147, 0.148)],
)
def test_the_largest_crosstalk_shares_the_readme_names(n_agents, R, feasible, infeasible):
    from colav_env import colav_v0
    from shields import InfeasibleDesignError, design_for

    env = colav_v0.parallel_env(n_agents=n_agents, R=R)
    assert design_for(env, crosstalk=feasible).r > 0
    with pytest.raises(InfeasibleDesignError):
        design_for(env, crosstalk=infeasible)
