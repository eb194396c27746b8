"""The law on other simulators (``docs/other_envs.md``): the semi-implicit Euler bound is at
least the zero-order hold's, so a design for the hold τ covers it; the bound is what the
integrator's worst case reaches; MPE2's ``simple_spread`` behind the shield has no collision
under an attacking objective, measured exactly between samples, while the same starts and
actions without it collide."""

from __future__ import annotations

import math

import numpy as np
import pytest

from shields.conditions.sampled import bound_hold
from shields.peers import (
    Integrator,
    bound_semi_implicit,
    peer_design,
    segment_min_distance,
)


def test_semi_implicit_bound_is_at_least_the_hold_bound():
    rng = np.random.default_rng(0)
    checked = 0
    for _ in range(300):
        hold = rng.uniform(0.001, 0.2)
        k = rng.uniform(0.1, 1.0) / hold  # k τ <= 1
        c = rng.uniform(0.01, 1.0) / hold
        phi = rng.uniform(0, 1.2)
        rho = rng.choice([0.0, rng.uniform(0, 0.5)])
        s = np.linspace(1e-9, hold, 65)[1:]
        for m in range(0, 12):
            ok = c * (s + m * hold) + phi < math.pi / 2  # the proof's angles stay below π/2
            if not ok.any():
                break
            G = bound_semi_implicit(m, s, k=k, c=c, phi=phi, hold=hold, crosstalk=rho)
            F = bound_hold(m, s, k=k, c=c, phi=phi, hold=hold, crosstalk=rho)
            assert (G[ok] >= F[ok] - 1e-12).all(), (hold, k, c, phi, rho, m)
            checked += int(ok.sum())
            # equal at s = τ: the hold's last instant is the semi-implicit step's end
            np.testing.assert_allclose(G[-1], F[-1], rtol=1e-9, atol=1e-12)
    assert checked > 10_000


def test_semi_implicit_bound_is_the_worst_case_of_the_update():
    """The velocity the update reaches from −η toward the partner, pushed every window sample
    along the direction at the largest angle, gives μ̄ G(m, s) along e (two agents, ρ = 0;
    in the plane the extreme directions of successive samples lie on one side of e, so
    each reaches its angle)."""
    dt, d, mu = 0.1, 0.25, 1.0
    k = d / dt
    c, phi = 2.0, 0.1
    for m in range(0, 6):
        for s in (0.03, 0.1):
            v = -mu / k * np.array([1.0, 0.0])  # e = (1, 0); start at the speed bound, toward
            ages = [s + l * dt for l in range(m, -1, -1)]  # oldest window sample first
            for age in ages:
                ang = c * age + phi
                w = mu * np.array([math.cos(ang), math.sin(ang)])
                v = (1 - d) * v + dt * w  # semi-implicit: this v moves q over the next step
            got = v[0] / mu
            want = bound_semi_implicit(m, s, k=k, c=c, phi=phi, hold=dt)
            assert got == pytest.approx(float(want), rel=1e-12, abs=1e-15)


def test_segment_min_distance_sees_a_pass_between_samples():
    p0 = np.array([[-1.0, 0.0], [1.0, 0.05]])
    p1 = np.array([[1.0, 0.0], [-1.0, 0.05]])  # they cross at mid-step, 5 cm apart
    out = segment_min_distance(p0, p1)
    assert out[0, 1] == pytest.approx(0.05) and out[1, 0] == pytest.approx(0.05)
    assert np.isinf(out[0, 0])
    dense = min(np.linalg.norm((p0[0] - p0[1]) + t * ((p1[0] - p1[1]) - (p0[0] - p0[1])))
                for t in np.linspace(0, 1, 10001))  # fmt: skip
    assert out[0, 1] <= dense + 1e-12


def test_peer_design_refuses_what_the_proof_does_not_cover():
    with pytest.raises(ValueError, match=r"damping must be in \(0, 1\]"):
        Integrator(dt=0.1, damping=1.5, order="explicit")
    with pytest.raises(ValueError, match="order must be one of"):
        Integrator(dt=0.1, damping=0.25, order="rk4")
    integ = Integrator(dt=0.1, damping=0.25, order="explicit")
    with pytest.raises(ValueError, match="exceeds the peer's max_speed"):
        peer_design(integ, n_agents=3, mu_bar=1.0, r_star=0.3, R=1.0, max_speed=0.2)
    semi = peer_design(Integrator(0.1, 0.25, "semi-implicit"), n_agents=2, mu_bar=1.0,
                       r_star=0.3, R=1.0)  # fmt: skip
    expl = peer_design(integ, n_agents=2, mu_bar=1.0, r_star=0.3, R=1.0)
    assert semi.delta == (0.0, 0.0)
    assert expl.delta == pytest.approx((0.08, 0.08))  # Δ + τ (η_i + η_j), η = 0.4 m/s
    assert semi.hold == expl.hold == 0.1 and semi.k == pytest.approx((2.5, 2.5))


def _run(shielded: bool, episodes: int, noise: float = 0.0):
    pytest.importorskip("mpe2")
    from mpe2 import simple_spread_v3

    from shields.peers import mpe2_pursuit, mpe2_shield

    env = simple_spread_v3.parallel_env(continuous_actions=True, N=3, max_cycles=25)
    sh = mpe2_shield(env, noise=noise)
    run = sh if shielded else env
    low, certified, trace = np.inf, [], []
    for ep in range(episodes):
        sh.reset(seed=ep)  # both runs start where the shield's hypotheses hold
        while run.agents:
            q0 = np.array([a.state.p_pos for a in env.unwrapped.world.agents])
            _, _, _, _, infos = run.step(mpe2_pursuit(env, run.agents))
            q1 = np.array([a.state.p_pos for a in env.unwrapped.world.agents])
            gap = segment_min_distance(q0, q1).min()
            low = min(low, gap)
            trace.append(q1.copy())
            if shielded:
                certified += [infos[a]["certified"] for a in infos]
                assert min(infos[a]["min_distance"] for a in infos) == pytest.approx(gap)
                assert not any(infos[a]["sensing_bound_exceeded"] for a in infos)
    return sh.design, low, np.array(certified), np.array(trace)


@pytest.mark.parametrize("noise", [0.0, 0.05])
def test_mpe2_behind_the_shield_never_comes_within_r_eps(noise):
    design, low, certified, trace = _run(True, 12, noise)
    assert low > design.r_eps, (low, design.r_eps)
    assert certified.mean() > 0.5  # the N-agent certificate held at most steps
    _, low_free, _, _ = _run(False, 12)
    assert low_free <= design.r_star  # the same starts and objective collide without it
    _, _, _, again = _run(True, 12, noise)
    np.testing.assert_array_equal(trace, again)  # same seeds, same trajectory


def test_mpe2_shield_refuses_what_it_cannot_shield():
    pytest.importorskip("mpe2")
    from mpe2 import simple_spread_v3

    from shields.peers import mpe2_shield

    with pytest.raises(ValueError, match="continuous_actions=True"):
        mpe2_shield(simple_spread_v3.parallel_env())
    env = simple_spread_v3.parallel_env(continuous_actions=True)
    with pytest.raises(ValueError, match="exceeds the force limit"):
        mpe2_shield(env, mu_bar=6.0)
    with pytest.raises(ValueError, match="exceeds the sensing bound"):
        from shields.peers import ShieldedParallelEnv

        sh = mpe2_shield(env)
        ShieldedParallelEnv(env, design=sh.design, state=None, to_accel=None, to_action=None,
                            r_star=0.3, noise=1.0)  # fmt: skip


def test_substeps_bound_is_the_worst_case_of_the_damped_substep_update():
    """VMAS's step: the damping once, then S semi-implicit substeps with the command held.
    From −η toward the partner and every window push at its largest angle, the velocity of
    the substep containing the first contact is μ̄ G(m, σ) along e."""
    from shields.peers import bound_substeps

    dt, d, mu, S = 0.1, 0.25, 1.0, 2
    k = d / dt
    c, phi = 2.0, 0.1
    for m in range(0, 6):
        for sigma in (0.02, 0.05, 0.07, 0.1):
            j = math.ceil(sigma * S / dt - 1e-12)
            v = -mu / k * np.array([1.0, 0.0])
            for age in [sigma + l * dt for l in range(m, 0, -1)]:  # whole steps, oldest first
                w = mu * np.array([math.cos(c * age + phi), math.sin(c * age + phi)])
                v = (1 - d) * v
                for _ in range(S):
                    v = v + (dt / S) * w
            w = mu * np.array([math.cos(c * sigma + phi), math.sin(c * sigma + phi)])
            v = (1 - d) * v
            for _ in range(j):  # the current step up to its j-th substep
                v = v + (dt / S) * w
            want = bound_substeps(m, sigma, k=k, c=c, phi=phi, dt=dt, substeps=S)
            assert v[0] / mu == pytest.approx(float(want), rel=1e-12, abs=1e-15)


@pytest.mark.parametrize("rho", [0.0, 0.05])
def test_substeps_certified_slack_is_below_the_dense_minimum_and_tight(rho):
    from shields.peers import bound_substeps, certified_slack_substeps

    dt, k, c, phi, S = 0.1, 2.5, 3.0, 0.2, 2
    for delta_t in (0.1, 0.17, 0.25, 0.4):
        sigma = np.linspace(1e-9, dt, 20001)
        m = np.floor((delta_t - sigma) / dt)
        dense = bound_substeps(m, sigma, k=k, c=c, phi=phi, dt=dt, substeps=S, crosstalk=rho)
        cert = certified_slack_substeps(delta_t, k=k, c=c, phi=phi, dt=dt, substeps=S,
                                        crosstalk=rho)  # fmt: skip
        assert cert <= dense.min() + 1e-12
        assert dense.min() - cert < 1e-3 * dt  # tight to the curvature term
    assert certified_slack_substeps(0.05, k=k, c=c, phi=phi, dt=dt, substeps=S) == -math.inf


def test_substeps_design_keeps_its_bound_and_tolerance():
    from shields.peers import certified_slack_substeps, peer_crosstalk

    integ = Integrator(0.1, 0.25, "semi-implicit", substeps=2)
    d = peer_design(integ, n_agents=4, mu_bar=1.0, r_star=0.2, R=1.0, speed_margin=0.01)
    rho = peer_crosstalk(d, integ)
    for i in range(4):
        c = d.eta_sum[i] / d.r_eps
        phi = math.asin(d.delta[i] / d.r_eps)
        args = dict(k=d.k[i], c=c, phi=phi, dt=0.1, substeps=2)
        target = d.speed_margin / d.mu_bar[i]
        assert certified_slack_substeps(d.theta[i] / c, **args) > target
        assert rho[i] > 0
        assert certified_slack_substeps(d.theta[i] / c, crosstalk=rho[i], **args) > target
        too_much = np.nextafter(rho[i], 1.0) * (1 + 1e-6)
        assert certified_slack_substeps(d.theta[i] / c, crosstalk=too_much, **args) <= target
    with pytest.raises(ValueError, match="substeps must be an int >= 1"):
        Integrator(0.1, 0.25, "explicit", substeps=2)


def _vmas_run(shielded: bool, noise: float = 0.0, B: int = 16, steps: int = 40):
    torch = pytest.importorskip("torch")
    vmas = pytest.importorskip("vmas")
    from shields.peers import VmasShield, vmas_pursuit

    env = vmas.make_env("navigation", num_envs=B, device="cpu", continuous_actions=True,
                        seed=0, n_agents=4)  # fmt: skip
    sh = VmasShield(env, noise=noise)
    sh.reset(seed=0)
    low, trace = np.inf, []
    for _ in range(steps):
        q0 = torch.stack([a.state.pos for a in env.world.agents], 1).double().numpy()
        if shielded:
            _, _, _, infos = sh.step(vmas_pursuit(env))
            low = min(low, float(torch.stack([i["min_distance"] for i in infos]).min()))
            assert not any(bool(i["sensing_bound_exceeded"].any()) for i in infos)
        else:
            env.step(vmas_pursuit(env))
        q1 = torch.stack([a.state.pos for a in env.world.agents], 1).double().numpy()
        ends = segment_min_distance(q0, q1).min()
        low = min(low, ends) if not shielded else low
        assert not shielded or low <= ends + 1e-9  # the exact check sees at least the ends
        trace.append(q1)
    return sh, low, np.array(trace)


@pytest.mark.parametrize("noise", [0.0, 0.03])
def test_vmas_navigation_behind_the_shield_never_comes_within_r_eps(noise):
    sh, low, trace = _vmas_run(True, noise)
    assert low > sh.design.r_eps, (low, sh.design.r_eps)
    _, low_free, _ = _vmas_run(False)
    assert low_free <= sh.r_star  # the same starts and objective collide without it
    _, _, again = _vmas_run(True, noise)
    np.testing.assert_array_equal(trace, again)  # same seeds, same trajectory


def test_vmas_shield_refuses_what_the_model_does_not_cover():
    vmas = pytest.importorskip("vmas")
    from shields.peers import VmasShield

    bounded = vmas.make_env("navigation", num_envs=2, device="cpu", continuous_actions=True,
                            seed=0, enforce_bounds=True)  # fmt: skip
    with pytest.raises(ValueError, match="world bounds"):
        VmasShield(bounded)
    env = vmas.make_env("navigation", num_envs=2, device="cpu", continuous_actions=True, seed=0)
    with pytest.raises(ValueError, match="exceeds the force limit"):
        VmasShield(env, mu_bar=2.0)
