"""The crowd rule (``shields/crowd.py``), step by step as ``docs/crowds.md`` proves it, and the
guarantee on the compiled step at N = 16 and 64 under adversaries at full Δ_i."""

from __future__ import annotations

import math

import numpy as np
import pytest

from colav_env import colav_v0
from colav_env.config import make_config
from colav_env.core import BatchedCore
from colav_env.sensing import Exact, TangentAdversary
from shields import InfeasibleDesignError
from shields.crowd import (
    CROWD_INFO,
    CrowdDesign,
    CrowdShield,
    _braking_length,
    brake_input,
    braking_length,
    crowd_control,
    crowd_controller,
    crowd_design,
    crowd_problems,
)
from train.policies import ObsLayout, aggressive_policy

MU_BAR, K, HOLD = 30.0, 6.0, 0.005  # the paper's agent 2: η = 5 m/s


def zoh(q, v, u, h):
    """The env's exact hold step (colav_env/step.py:_advance_scene)."""
    return q + v * h + (0.5 * h * h) * u, v + u * h


# ---------------------------------------------------------------------- Lemma 1
def test_lemma1_speed_bound_under_the_hold():
    rng = np.random.default_rng(0)
    eta = MU_BAR / K
    for _ in range(2000):
        v = rng.normal(size=2)
        v *= eta / np.linalg.norm(v) * rng.uniform(0.0, 1.0) ** 0.1
        w = rng.normal(size=2)
        w *= MU_BAR / np.linalg.norm(w)
        for tau in np.linspace(0.0, HOLD, 6):
            assert np.linalg.norm(v + tau * (w - K * v)) <= eta * (1 + 1e-12)


# ---------------------------------------------------------------------- Lemma 2
def braking_run(s: float, mu=MU_BAR, k=K, h=HOLD):
    """The exact ZOH braking from speed s along x: (distance, per-hold (s_k, s_k+1, step))."""
    q, v = np.zeros(2), np.array([s, 0.0])
    rows = []
    for _ in range(10_000):
        w = brake_input(v, mu, k, h)
        assert np.linalg.norm(w) <= mu * (1 + 1e-12)
        q1, v1 = zoh(q, v, w - k * v, h)
        assert v1[1] == 0.0 and v1[0] >= -1e-12  # one direction, no reversal
        rows.append((v[0], v1[0], q1[0] - q[0]))
        q, v = q1, v1
        if v[0] <= 1e-15:
            return q[0], rows
    raise AssertionError(f"braking from {s} m/s did not stop")


@pytest.mark.parametrize("s", [0.0, 1e-6, 0.01, 0.15, 0.5, 1.0, 2.5, 4.0, 5.0])
def test_lemma2_braking_stops_within_its_length(s):
    dist, rows = braking_run(s)
    L = float(braking_length(s, MU_BAR, K, HOLD))
    assert dist <= L + 1e-12, (s, dist, L)
    for sk, sk1, step in rows:  # consistency: the next tube lies in the current one
        assert step == pytest.approx(0.5 * HOLD * (sk + sk1), abs=1e-15)
        left = float(braking_length(sk, MU_BAR, K, HOLD))
        right = step + float(braking_length(max(sk1, 0.0), MU_BAR, K, HOLD))
        assert left >= right - 1e-15, (sk, sk1, left, right)
    if s > 0.5:  # the bound is not slack by orders of magnitude
        assert dist > 0.8 * L


def test_braking_length_compiled_matches_numpy():
    for s in [0.0, 1e-9, 1e-5, 3e-3, 0.1, 2.0, 5.0]:
        want = float(braking_length(s, MU_BAR, K, HOLD))
        got = _braking_length(s, MU_BAR, K, HOLD)
        assert got == pytest.approx(want, rel=1e-9, abs=1e-18)
        assert got >= 0.0


# ---------------------------------------------------------------------- Lemma 3
def test_lemma3_sweep_contains_every_commitment():
    d = crowd_design(make_config(n_agents=4, scenario="circle", R=7.0))
    rng = np.random.default_rng(1)
    mu, k, eta = d.mu_bar[1], d.k[1], d.eta[1]
    for _ in range(500):
        v = rng.normal(size=2)
        v *= eta / np.linalg.norm(v) * rng.uniform()
        w = rng.normal(size=2)
        w *= mu / np.linalg.norm(w) * rng.uniform()
        path = [zoh(np.zeros(2), v, w - k * v, tau)[0] for tau in np.linspace(0, d.hold, 5)]
        qh, vh = zoh(np.zeros(2), v, w - k * v, d.hold)
        sh = np.linalg.norm(vh)
        tube_end = qh + (braking_length(sh, mu, k, d.hold) * vh / sh if sh > 0 else 0.0)
        reach = max(np.linalg.norm(p) for p in [*path, tube_end])
        assert reach <= d.sweep[1] + 1e-12


# ---------------------------------------------------------------------- Lemmas 4 and 5
def one_agent_decision(x_rel, v, uo, design: CrowdDesign, i: int = 0):
    """Run the compiled rule for agent 0 of a 2-agent scene with one neighbour measured at
    q_i − q̂_j = x_rel; returns the applied u (n,) and the infos."""
    n = len(v)
    cfg = make_config(n_agents=2, sensing=Exact(), R=list(design.R), mu=list(design.mu),
                      k=list(design.k))  # fmt: skip
    ctrl = crowd_controller(cfg, design, strict=False)
    x = np.asarray(x_rel, float).reshape(1, 1, n)
    det = np.ones((1, 1))
    uo_a = np.zeros((1, 2, n))
    uo_a[0, i] = uo
    vel = np.zeros((1, 2, n))
    vel[0, i] = v
    u = np.zeros((1, 2, n))
    sv = np.zeros((1, 2, len(CROWD_INFO) + 2 * n))
    crowd_control(0, i, x, det, uo_a, vel, ctrl.params, u, sv)
    return u[0, i], sv[0, i, : len(CROWD_INFO)]


def lemma_design(r_g=1.0, delta=1.5):
    return CrowdDesign(
        r_g=r_g, mu=(60.0, 60.0), k=(K, K), delta=(delta, delta), R=(7.0, 7.0), hold=HOLD,
        r_star=1.0, bias=0.0,
    )  # fmt: skip


def random_situation(rng, d):
    eta = d.eta[0]
    x = rng.normal(size=2)
    far = d.clear_radius[0, 1] + d.sweep[0] + 0.5
    x *= rng.uniform(d.r_g - d.delta[0], far) / np.linalg.norm(x)
    v = rng.normal(size=2)
    v *= eta * rng.choice([0.0, rng.uniform(), 1.0]) / np.linalg.norm(v)
    uo = rng.normal(size=2)
    uo *= d.mu_bar[0] * rng.uniform(0.2, 1.0) / np.linalg.norm(uo)
    return x, v, uo


@pytest.mark.parametrize("r_g,delta", [(1.0, 1.5), (2.2, 1.5), (1.0, 0.0)])
def test_lemma4_5_accepted_candidates_clear_or_recede(r_g, delta):
    """Every non-braking input the compiled rule takes, against one neighbour, either keeps
    its hold path and the tube after it out of B(q̂_j, Δ + d_j + r_g) (Lemma 4) or is a
    straight ray more than r_g from every point of B(q̂_j, Δ + d_j) beyond r_g (Lemma 5),
    both checked by dense sampling."""
    d = lemma_design(r_g, delta)
    rng = np.random.default_rng(2)
    mu, k, h = d.mu_bar[0], d.k[0], d.hold
    rho_r = d.delta[0] + d.sweep[1]
    rho_a = rho_r + d.r_g
    taken = {"clear": 0, "recede": 0, "brake": 0}
    ball = rng.normal(size=(400, 2))
    ball *= rng.uniform(size=(400, 1)) ** 0.5 * rho_r / np.linalg.norm(ball, axis=1, keepdims=True)
    for _ in range(3000):
        x, v, uo = random_situation(rng, d)
        u, info = one_agent_decision(x, v, uo, d)
        if info[1] == 1.0:  # braked
            taken["brake"] += 1
            continue
        w = u + k * v
        assert np.linalg.norm(w) <= mu * (1 + 1e-12)
        taus = np.linspace(0.0, h, 41)
        path = np.array([x + t * v + 0.5 * t * t * (w - k * v) for t in taus])
        xh, vh = zoh(x, v, w - k * v, h)
        sh = np.linalg.norm(vh)
        L = float(braking_length(sh, mu, k, h))
        tube = xh + np.linspace(0, L, 81)[:, None] * (vh / sh if sh > 0 else 0.0)
        pts = np.vstack([path, tube])  # relative to q̂_j
        if np.linalg.norm(pts, axis=1).min() > rho_a:
            taken["clear"] += 1
            continue
        # otherwise it must recede: straight, and every ball point beyond r_g stays r_g away
        dirs = pts[1:] - pts[:-1]
        moving = np.linalg.norm(dirs, axis=1) > 1e-12
        e = dirs[moving][0] / np.linalg.norm(dirs[moving][0])
        cross = np.abs(dirs[moving] @ np.array([-e[1], e[0]]))
        assert (cross <= 1e-12).all(), "not straight"
        ys = ball - x  # ball points relative to q_i (q̂_j is at -x from q_i)
        far = np.linalg.norm(ys, axis=1) > d.r_g
        ray = pts - x  # relative to q_i
        gap = np.linalg.norm(ys[far][:, None, :] - ray[None, :, :], axis=2)
        assert gap.min() > d.r_g, (x, v, uo, gap.min())
        taken["recede"] += 1
    assert min(taken.values()) > 20, taken  # every branch was exercised


def test_lemma6_a_stopped_pair_can_always_recede():
    cfg = make_config(n_agents=4, scenario="circle", R=7.0)
    d = crowd_design(cfg)
    assert d.r_g == pytest.approx(1.05 * d.pair_live_radius.max())
    fast = int(np.argmax(d.sweep))
    for a in range(2):  # each agent type facing the neighbour of the largest sweep
        pair = {"mu": (d.mu[a], d.mu[fast]), "k": (d.k[a], d.k[fast]), "R": (7.0, 7.0),
                "delta": (d.delta[a], d.delta[fast])}  # fmt: skip
        one = CrowdDesign(**{**d.to_dict(), **pair, "bias": 0.0})
        delta_i = one.delta[0]
        for ang in np.linspace(0, 2 * np.pi, 13):
            x = (one.r_g - delta_i + 1e-6) * np.array([math.cos(ang), math.sin(ang)])
            goal_ward = -x / np.linalg.norm(x) * one.mu_bar[0]  # wants to go through it
            u, info = one_agent_decision(x, np.zeros(2), goal_ward, one)
            assert info[1] == 0.0, "braked: could not recede"
            assert u @ x > 0  # moved away
    below = CrowdDesign(**{**one.to_dict(), "r_g": 0.95 * one.pair_live_radius[0]})
    x = np.array([below.r_g - below.delta[0] + 1e-6, 0.0])
    _, info = one_agent_decision(x, np.zeros(2), np.array([-below.mu_bar[0], 0.0]), below, i=0)
    assert info[1] == 1.0  # below the pair-live radius the same pair can be held


# ---------------------------------------------------------------------- the theorem
SENSING = {
    "far": TangentAdversary(1.7, mode="far"),
    "tangent": TangentAdversary(1.7),
    "greedy": TangentAdversary(1.7, mode="greedy"),
    "greedy-": TangentAdversary(1.7, mode="greedy", side=-1),
    "paper": None,
}


def crowd_run(N, sensing, *, scenes, steps, seed, shield=True, policy="aggressive", arena=None):
    kw = {} if sensing is None else {"sensing": sensing}
    if arena is not None:
        kw["arena"] = arena
    cfg = make_config(n_agents=N, scenario="circle", R=7.0, max_cycles=10_000, **kw)
    d = crowd_design(cfg)
    ctrl = crowd_controller(cfg, d) if shield else None
    core = BatchedCore(cfg, n_scenes=scenes, controller=ctrl)
    if not shield:  # the twin starts where the shielded run does
        core.use_controller(crowd_controller(cfg, d))
        core.seed(list(range(seed, seed + scenes)))
        core.reset_scenes(range(scenes))
        q0 = core.q.copy()
        core.use_controller(None)
    core.seed(list(range(seed, seed + scenes)))
    core.reset_scenes(range(scenes))
    if not shield:
        assert np.array_equal(core.q, q0)
    layout = ObsLayout.of(cfg)
    rng = np.random.default_rng(seed)
    cert = np.ones(scenes, bool)
    for _ in range(steps):
        obs = core.observations()
        if policy == "aggressive":
            a = aggressive_policy(obs, layout=layout)
        else:
            a = rng.uniform(-1, 1, size=(scenes, N, 2))
        out = core.step(a)
        if shield:
            cert &= out.info["certified"].min(axis=1) == 1.0
            assert out.info["sensing_bound_exceeded"].max() == 0.0
    return d, core.scene_min_distance.copy(), cert


@pytest.mark.parametrize("sensing", list(SENSING))
@pytest.mark.parametrize("N,scenes,steps", [(16, 8, 120), (64, 2, 80)])
def test_crowd_rule_keeps_every_pair_apart(N, scenes, steps, sensing):
    """The exact inter-sample minimum over all pairs stays above r_g with every agent chasing
    its nearest measured neighbour, starting as tight as the rule allows; the certificate held
    at every step of every episode; the unshielded twin collides."""
    arena = 1.0  # the tightest circle the start clearance admits
    d, min_dist, cert = crowd_run(N, SENSING[sensing], scenes=scenes, steps=steps, seed=N,
                                  arena=arena)  # fmt: skip
    assert (min_dist > d.r_g).all(), (N, sensing, min_dist.min(), d.r_g)
    assert cert.all()
    print(f"N={N} {sensing}: min distance {min_dist.min():.3f} m > r_g = {d.r_g:.3f} m")
    if sensing in ("far", "paper"):
        _, twin, _ = crowd_run(N, SENSING[sensing], scenes=scenes, steps=steps, seed=N,
                               shield=False, arena=arena)  # fmt: skip
        assert (twin <= 1.0).any(), f"the unshielded twin never collided: {twin.min()}"


def test_crowd_rule_random_policies():
    d, min_dist, cert = crowd_run(16, SENSING["greedy"], scenes=8, steps=150, seed=3,
                                  policy="random", arena=1.0)  # fmt: skip
    assert (min_dist > d.r_g).all() and cert.all()


def test_certificate_holds_by_construction_and_catches_a_broken_hypothesis():
    cfg = make_config(n_agents=6, scenario="circle", R=7.0, arena=1.0)
    env = CrowdShield(colav_v0.parallel_env(n_agents=6, scenario="circle", R=7.0, arena=1.0))
    obs, info = env.reset(seed=0)
    assert all(info[a]["certified"] == 1.0 for a in env.agents)
    layout = ObsLayout.of(cfg)
    for _ in range(40):
        act = aggressive_policy(np.stack([obs[a] for a in env.agents]), layout=layout)
        obs, *_, info = env.step(dict(zip(env.agents, act, strict=True)))
        assert all(info[a]["certified"] == 1.0 for a in env.agents)
    # a neighbour that ignores the rule: the certificate may drop, and says so
    strict = pytest.raises(InfeasibleDesignError, match="not every agent runs the rule")
    with strict:
        crowd_controller(cfg, shielded=["agent_0"])
    with pytest.warns(UserWarning, match="not every agent"):
        ctrl = crowd_controller(cfg, strict=False, shielded=[f"agent_{i}" for i in range(5)])
    core = BatchedCore(cfg, n_scenes=4, controller=ctrl)
    core.seed([0, 1, 2, 3])
    core.reset_scenes(range(4))
    seen = []
    for _ in range(80):
        out = core.step(aggressive_policy(core.observations(), layout=layout))
        seen.append(out.info["certified"][:, 5])
    assert (np.array(seen) == 0.0).all()  # the unshielded agent is never certified


# ---------------------------------------------------------------------- design and fronts
def test_design_refuses_with_the_values():
    base = dict(mu=(50.0, 60.0), k=(6.25, 6.0), delta=(1.5, 1.5), R=(5.5, 5.5), hold=0.005,
                r_star=1.0)  # fmt: skip
    assert CrowdDesign(r_g=1.0, **base).problems() == []
    p = CrowdDesign(r_g=0.5, **base).problems()
    assert any("r_g = 0.5 m is below the collision radius r* = 1.0" in s for s in p)
    p = CrowdDesign(r_g=5.0, **base).problems()
    assert any("R_0 = 5.5 m must exceed d_0 + max_j d_j + r_g" in s for s in p)
    p = CrowdDesign(r_g=1.0, **{**base, "hold": 0.2}).problems()
    assert any("k_0 h = 6.25 x 0.2 = 1.25 > 1" in s for s in p)
    for bad in (float("nan"), float("inf"), -1.0, True, "1"):
        with pytest.raises(ValueError, match="r_g"):
            CrowdDesign(r_g=bad, **base)
    with pytest.raises(ValueError, match="unknown keys"):
        CrowdDesign.from_dict({**CrowdDesign(r_g=1.0, **base).to_dict(), "sweep": [9, 9]})
    assert CrowdDesign.from_dict(CrowdDesign(r_g=1.0, **base).to_dict()).problems() == []
    with pytest.raises(InfeasibleDesignError, match="R_0 = 3 m must exceed"):
        crowd_design(make_config(R=3.0), r_g=2.8)


def test_strict_shield_refuses_a_design_for_another_env():
    cfg = make_config(n_agents=4, scenario="circle", R=7.0)
    d = crowd_design(cfg)
    assert crowd_problems(cfg, d) == []
    other = make_config(n_agents=4, scenario="circle", R=7.0, substeps=5)
    msg = crowd_problems(other, d)
    assert any("hold 0.005 s, the env holds for h = dt/substeps = 0.01 s" in s for s in msg)
    weaker = CrowdDesign(**{**d.to_dict(), "delta": (0.1,) * 4})
    msg = crowd_problems(cfg, weaker)
    assert any("Delta_0 = 1.5 m exceeds the design's 0.1 m" in s for s in msg)
    env = colav_v0.parallel_env(n_agents=4, scenario="circle", R=7.0)
    with pytest.raises(InfeasibleDesignError, match="exceeds the design's 0.1 m"):
        CrowdShield(env, weaker)


def test_a_design_for_another_n_is_refused_strict_or_not():
    d = crowd_design(make_config(n_agents=4, scenario="circle", R=7.0))
    cfg = make_config(n_agents=8, scenario="circle", R=7.0)
    for strict in (True, False):
        with pytest.raises(InfeasibleDesignError, match="design is for 4 agents, the env has 8"):
            crowd_controller(cfg, d, strict=strict)


def test_starts_inside_the_clearance_are_refused():
    env = CrowdShield(colav_v0.parallel_env(n_agents=3, scenario="circle", R=7.0))
    q = np.array([[0.0, 0.0], [env.design.start_clearance * 0.9, 0.0], [0.0, 10.0]])
    with pytest.raises(ValueError, match="initial distance .* inside the conflict region"):
        env.reset(seed=0, options={"q": q})


def test_two_agents_keep_the_papers_law_by_default():
    from shields import AvoidanceShield

    env = AvoidanceShield(colav_v0.parallel_env())
    assert env.unwrapped.core.controller.name.startswith("avoidance law")
    crowd = CrowdShield(colav_v0.parallel_env(R=7.0))
    assert crowd.unwrapped.core.controller.name.startswith("crowd rule")


def test_greedy_adversary_compiled_matches_python_path():
    runs = []
    for kernels in (True, False):
        cfg = make_config(n_agents=4, scenario="circle", R=7.0,
                          sensing=TangentAdversary(1.2, mode="greedy"))  # fmt: skip
        core = BatchedCore(cfg, n_scenes=2, controller=crowd_controller(cfg))
        core.use_kernels = kernels
        core.seed([5, 6])
        core.reset_scenes(range(2))
        layout = ObsLayout.of(cfg)
        for _ in range(30):
            core.step(aggressive_policy(core.observations(), layout=layout))
        runs.append((core.q.copy(), core.err_norm.copy()))
    np.testing.assert_allclose(runs[0][0], runs[1][0], atol=1e-9)
    assert np.allclose(runs[0][1], 1.2, atol=1e-9)  # every error at the full bound


def test_vec_env_runs_the_crowd_rule():
    from shields import make_vec_env

    venv = make_vec_env(3, rule="crowd", n_agents=5, scenario="circle", R=7.0, seed=0)
    assert venv.core.controller.name.startswith("crowd rule")
    venv.reset()
    _, _, _, infos = venv.step(np.zeros((venv.num_envs, 2), np.float32))
    assert infos[0]["certified"] == 1.0
    with pytest.raises(ValueError, match="rule must be one of"):
        make_vec_env(2, rule="orca")
