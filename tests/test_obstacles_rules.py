"""The crowd rule and the CBF-QP filter with static obstacles (``docs/crowds.md``, static
obstacles; ``docs/baselines.md`` §5b): both read the neighbour table, each step of the crowd
rule's proof for obstacles is checked on the compiled rule, and both run on the ``pillars``
scenario with every agent chasing the nearest measured obstacle centre under the adversaries
at full Δ_i and the paper's sensing, on the compiled step."""

from __future__ import annotations

import numpy as np
import pytest

from colav_env.config import make_config
from colav_env.core import BatchedCore
from colav_env.sensing import Exact, TangentAdversary
from colav_env.topology import Obstacle, topology
from shields import InfeasibleDesignError
from shields.cbf import (
    CBF_INFO,
    P_ALPHA,
    P_DS,
    P_GAMMA,
    P_K,
    P_MU_BAR,
    VARIANTS,
    barrier,
    cbf_controller,
    memory_size,
)
from shields.crowd import (
    CROWD_INFO,
    P_SWEEP,
    CrowdDesign,
    braking_length,
    crowd_control,
    crowd_controller,
    crowd_design,
)
from shields.qp import least_violating_batch, work_size
from tests.test_crowd import zoh
from tests.test_obstacles import _chase_obstacles

HOLD, K = 0.005, 6.0


def commitment(x, v, w, mu, k, h, samples=(41, 81)):
    """Points of what an agent at x with velocity v commits to under input w: its exact hold
    path (``samples[0]`` instants) and the braking tube after it (``samples[1]`` points)."""
    path = np.array([x + t * v + 0.5 * t * t * (w - k * v) for t in np.linspace(0, h, samples[0])])
    xh, vh = zoh(x, v, w - k * v, h)
    sh = np.linalg.norm(vh)
    L = float(braking_length(sh, mu, k, h))
    tube = xh + np.linspace(0, L, samples[1])[:, None] * (vh / sh if sh > 0 else 0.0)
    return np.vstack([path, tube])


# ---------------------------------------------------------------------- the table
def test_both_rules_run_with_obstacles_and_size_their_memory_by_the_table():
    cfg = make_config(scenario="pillars")
    K_o = len(cfg.all_obstacles)
    ctrl = crowd_controller(cfg)  # was NotImplementedError
    assert ctrl.memory == 2 * cfg.n_dof  # the receding direction and the objective, as before
    for variant in VARIANTS:
        c = cbf_controller(cfg, variant=variant)  # was NotImplementedError
        # a QP row per slot, a velocity filter only per other agent
        assert c.memory == memory_size(2, 2, K_o)
        assert c.memory - memory_size(2, 2) == work_size(1 + K_o, 2) - work_size(1, 2)
    core = BatchedCore(cfg, n_scenes=2, controller=crowd_controller(cfg))
    core.seed([0, 1])
    core.reset_scenes([0, 1])
    out = core.step(np.zeros((2, 2, 2)))
    assert np.isfinite(out.info["obstacle_min_distance"]).all()


# ---------------------------------------------------------------------- the crowd rule
def lemma_design(r_g=1.0, delta=1.5) -> CrowdDesign:
    return CrowdDesign(
        r_g=r_g, mu=(60.0, 60.0), k=(K, K), delta=(delta, delta), R=(7.0, 7.0), hold=HOLD,
        r_star=1.0, bias=0.0,
    )  # fmt: skip


def rule_params(d: CrowdDesign) -> np.ndarray:
    """The compiled rule's parameter rows for design ``d`` (two agents)."""
    cfg = make_config(n_agents=2, sensing=Exact(), R=list(d.R), mu=list(d.mu), k=list(d.k))
    return crowd_controller(cfg, d, strict=False).params


def crowd_decision(x_rel, v, uo, par: np.ndarray, rho: float | None):
    """The compiled rule (the 10-argument interface, with a neighbour table) for agent 0 of
    two agents and one obstacle of radius ``rho``, with only the obstacle detected at
    q_0 − ĉ = x_rel (``rho=None``: only the agent, at q_0 − q̂_1 = x_rel); returns the
    applied u (n,) and the infos."""
    n = len(v)
    topo = topology(2, [Obstacle((0.0,) * n, 1.0 if rho is None else rho)], n)
    x = np.zeros((1, 2, n))
    det = np.zeros((1, 2))
    slot = 0 if rho is None else 1
    x[0, slot] = x_rel
    det[0, slot] = 1.0
    uo_a = np.zeros((1, 2, n))
    uo_a[0, 0] = uo
    vel = np.zeros((1, 2, n))
    vel[0, 0] = v
    u = np.zeros((1, 2, n))
    sv = np.zeros((1, 2, len(CROWD_INFO) + 2 * n))
    crowd_control(0, 0, x, det, uo_a, vel, par, u, sv, topo)
    return u[0, 0], sv[0, 0, : len(CROWD_INFO)]


def random_situation(rng, d: CrowdDesign, rho: float):
    """A measured centre from 0.3 m closer than the invariant allows (surface r_g − Δ; the
    checks are geometry, sound anywhere, and with Δ = 0 only closer can a rule at rest need
    to recede) to beyond the sweep, half of them in the closest quarter; a velocity at rest,
    anywhere or at η; an objective."""
    x = rng.normal(size=2)
    near = max(d.r_g - d.delta[0] + rho - 0.3, 0.05)
    far = d.delta[0] + rho + d.r_g + d.sweep[0] + 0.5
    top = far if rng.uniform() < 0.5 else near + 0.25 * (far - near)
    x *= rng.uniform(near, top) / np.linalg.norm(x)
    v = rng.normal(size=2)
    v *= d.eta[0] * rng.choice([0.0, rng.uniform(), 1.0]) / np.linalg.norm(v)
    uo = rng.normal(size=2)
    uo *= d.mu_bar[0] * rng.uniform(0.2, 1.0) / np.linalg.norm(uo)
    return x, v, uo


@pytest.mark.parametrize("rho", [0.3, 1.0, 4.0])
def test_an_obstacle_is_a_neighbour_whose_radius_takes_the_sweeps_place(rho):
    """The compiled rule decides against an obstacle of radius ρ exactly as against an agent
    whose sweep d_j were ρ (one detected neighbour): the obstacle's sweep is 0, and its slot's
    kind and radius come from the table, not from an agent's parameter row."""
    d = lemma_design()
    par = rule_params(d)
    as_agent = par.copy()
    as_agent[1, P_SWEEP] = rho
    rng = np.random.default_rng(int(rho * 10))
    braked = 0
    for _ in range(400):
        x, v, uo = random_situation(rng, d, rho)
        u_obs, info_obs = crowd_decision(x, v, uo, par, rho)
        u_ag, info_ag = crowd_decision(x, v, uo, as_agent, None)
        # equal up to the rounding of the receding direction, which is weighted differently
        np.testing.assert_allclose(u_obs, u_ag, rtol=0, atol=1e-12 * d.mu_bar[0])
        assert info_obs[1] == info_ag[1]  # braked alike
        braked += info_obs[1]
        # the certificate reads the obstacle's surface, the agent's centre
        surface = np.linalg.norm(x) - rho
        assert info_obs[4] == float(surface > d.r_g - d.delta[0])
    assert 0 < braked < 400


@pytest.mark.parametrize("rho", [0.3, 4.0])
@pytest.mark.parametrize("r_g,delta", [(1.0, 1.5), (2.2, 1.5), (1.0, 0.0)])
def test_lemma4_5_obstacle_candidates_clear_or_recede(r_g, delta, rho):
    """Every non-braking input the compiled rule takes against one obstacle either keeps its
    hold path and the tube after it out of B(ĉ, Δ + ρ + r_g) (Lemma 4, case A) or is a
    straight ray more than r_g from every point of B(ĉ, Δ + ρ) beyond r_g of q_i (Lemma 5,
    case R), both checked by dense sampling."""
    d = lemma_design(r_g, delta)
    par = rule_params(d)
    rng = np.random.default_rng(7)
    mu, k, h = d.mu_bar[0], d.k[0], d.hold
    rho_r = d.delta[0] + rho
    rho_a = rho_r + d.r_g
    taken = {"clear": 0, "recede": 0, "brake": 0}
    ball = rng.normal(size=(400, 2))
    ball *= rng.uniform(size=(400, 1)) ** 0.5 * rho_r / np.linalg.norm(ball, axis=1, keepdims=True)
    for _ in range(1000):
        x, v, uo = random_situation(rng, d, rho)
        u, info = crowd_decision(x, v, uo, par, rho)
        if info[1] == 1.0:
            taken["brake"] += 1
            continue
        w = u + k * v
        assert np.linalg.norm(w) <= mu * (1 + 1e-12)
        pts = commitment(x, v, w, mu, k, h)  # relative to the measured centre ĉ
        if np.linalg.norm(pts, axis=1).min() > rho_a:
            taken["clear"] += 1
            continue
        dirs = pts[1:] - pts[:-1]
        moving = np.linalg.norm(dirs, axis=1) > 1e-12
        e = dirs[moving][0] / np.linalg.norm(dirs[moving][0])
        assert (np.abs(dirs[moving] @ np.array([-e[1], e[0]])) <= 1e-12).all(), "not straight"
        ys = ball - x  # the ball's points relative to q_i
        far = np.linalg.norm(ys, axis=1) > d.r_g
        gap = np.linalg.norm(ys[far][:, None, :] - (pts - x)[None, :, :], axis=2)
        assert gap.min() > d.r_g, (x, v, uo, gap.min())
        taken["recede"] += 1
    assert min(taken.values()) > 10, taken  # every branch was exercised


def test_an_undetected_obstacle_is_cleared_whatever_the_agent_does():
    """(H4o) R_i > d_i + r_g: from a state whose obstacle is just beyond R_i (so not
    detected), any input's hold path and the tube after it stay more than R_i − d_i > r_g
    from the obstacle's surface (Lemma 3's sweep); the env indeed does not detect it."""
    cfg = make_config(n_agents=4, scenario="pillars", R=7.0)
    d = crowd_design(cfg)
    rng = np.random.default_rng(3)
    for i in (0, 1):  # both agent types
        mu, k, h, R = d.mu_bar[i], d.k[i], d.hold, d.R[i]
        assert R - d.sweep[i] > d.r_g
        rho = 1.0
        for _ in range(300):
            c = rng.normal(size=2)
            c *= (R + rho + 1e-6) / np.linalg.norm(c)  # surface just beyond R
            v = rng.normal(size=2)
            v *= d.eta[i] * rng.uniform(0, 1) / np.linalg.norm(v)
            w = rng.normal(size=2)
            w *= mu * rng.uniform(0, 1) / np.linalg.norm(w)
            pts = commitment(np.zeros(2), v, w, mu, k, h, samples=(9, 33))
            surface = np.linalg.norm(pts - c, axis=1) - rho
            assert surface.min() > R - d.sweep[i] > d.r_g
    core = BatchedCore(make_config(obstacles=[((0.0, 0.0), 1.0)], arena=20.0))
    R0 = core.R[0]
    core.reset_scenes([0], {"q": np.array([[R0 + 1.0 + 1e-6, 0.0], [-15.0, 15.0]])})
    assert not core.detected()[0, 0, 1] and core.detected().shape == (1, 2, 2)


def test_lemma3o_every_obstacle_lies_in_its_measured_ball():
    """B(c, ρ) ⊆ B̄(ĉ, Δ_i + ρ): every compiled measurement of an obstacle slot is within Δ_i
    of the true centre, under the adversaries at full Δ_i and the paper's sensing."""
    for sensing in (None, *SENSING.values()):
        kw = {} if sensing is None else {"sensing": sensing}
        cfg = make_config(scenario="pillars", **kw)
        core = BatchedCore(cfg, n_scenes=8, controller=crowd_controller(cfg))
        core.seed(list(range(8)))
        core.reset_scenes(range(8))
        centres = np.array([o.centre for o in cfg.all_obstacles])
        for _ in range(10):
            core.step(_chase_obstacles(core))
            err = np.linalg.norm(core.q_meas[:, :, 1:] - centres[None, None], axis=-1)
            assert (err <= core.delta[None, :, None] * (1 + 1e-9)).all()


def test_starts_near_an_obstacle_are_refused_and_clear_enough():
    """I_0 for an obstacle needs a start's surface distance > r_g + max L_i(η_i)
    (``obstacle_start_clearance``); the core asks the pairs' larger start clearance of
    obstacles too, and a start just outside it has every tube more than r_g from the surface
    even at top speed straight at the obstacle."""
    cfg = make_config(obstacles=[((0.0, 0.0), 1.5)], arena=20.0)
    d = crowd_design(cfg)
    ctrl = crowd_controller(cfg, d)
    assert ctrl.start_clearance == d.start_clearance > d.obstacle_start_clearance
    core = BatchedCore(cfg, controller=ctrl)
    far = [-15.0, 15.0]
    inside = np.array([[-(1.5 + d.start_clearance - 0.01), 0.0], far])
    with pytest.raises(ValueError, match=rf"must be > {d.start_clearance:.4g} m"):
        core.reset_scenes([0], {"q": inside, "goal": np.array([[-12.0, -12.0], [12.0, 12.0]])})
    q = np.array([[-(1.5 + d.start_clearance + 0.01), 0.0], far])
    v = np.array([[d.eta[0], 0.0], [0.0, 0.0]])  # straight at the obstacle at top speed
    core.reset_scenes([0], {"q": q, "v": v, "goal": np.array([[-12.0, -12.0], [12.0, 12.0]])})
    tube_end = q[0, 0] + braking_length(d.eta[0], d.mu_bar[0], d.k[0], d.hold)
    assert -tube_end - 1.5 > d.r_g


def test_design_refuses_an_R_too_small_for_obstacles():
    """R_i must exceed d_i + r_g with obstacles; the refusal names the values. (For N ≥ 2
    the agents' R_i > d_i + max_j d_j + r_g is refused too: it implies the obstacles'.)"""
    with pytest.raises(InfeasibleDesignError) as err:
        crowd_design(make_config(scenario="pillars", R=2.0))
    cfg = make_config(R=2.0)
    d = CrowdDesign(r_g=1.86, mu=(50.0, 60.0), k=(6.25, 6.0), delta=(1.5, 1.5), R=(2.0, 2.0),
                    hold=cfg.hold, r_star=1.0)  # fmt: skip
    need = d.sweep[0] + d.r_g
    msg = str(err.value)
    assert "undetected static obstacle" in msg
    assert "R_0 = 2 m must exceed d_0 + r_g" in msg
    assert f"= {d.sweep[0]:.4g} + " in msg
    with pytest.raises(InfeasibleDesignError) as plain:
        crowd_design(cfg)
    assert "static obstacle" not in str(plain.value)  # an obstacle-free env: not asked
    assert d.obstacle_problems() and f"{need:.4g} m" in d.obstacle_problems()[0]
    # a design made without obstacles is checked against the env's obstacles
    pillars = make_config(scenario="pillars", R=2.0)
    with pytest.warns(UserWarning) as caught:  # the pairs' condition is warned of too
        crowd_controller(pillars, d, strict=False)
    assert any("undetected static obstacle" in str(w.message) for w in caught)
    with pytest.raises(InfeasibleDesignError, match="R_0 = 2 m must exceed"):
        crowd_controller(pillars, d)
    edge = d.sweep + d.r_g  # the condition is tight: just above passes, at it fails
    assert not CrowdDesign(**{**d.to_dict(), "R": tuple(edge + 1e-9)}).obstacle_problems()
    at = CrowdDesign(**{**d.to_dict(), "R": tuple(edge)}).obstacle_problems()
    assert len(at) == 2 and all("undetected static obstacle" in p for p in at)


def test_obstacle_live_radius():
    d = lemma_design(2.0, 1.5)
    for rho in (1e-6, 1.0, 3.0, 1e6):
        r = d.obstacle_live_radius(rho)[0]
        delta = d.delta[0]
        assert (r - delta + rho) ** 2 + r**2 == pytest.approx((delta + rho) ** 2, rel=1e-9)
    assert d.obstacle_live_radius(1e-9)[0] == pytest.approx(1.5)
    assert d.obstacle_live_radius(1e9)[0] == pytest.approx(3.0, rel=1e-6)
    assert d.obstacle_live_radius(1.0)[0] == pytest.approx(2.0)


# ---------------------------------------------------------------------- on the pillars
SENSING = {
    "tangent": TangentAdversary(1.5),
    "far": TangentAdversary(1.5, mode="far"),
    "greedy": TangentAdversary(1.5, mode="greedy"),
}
ALL_SENSING = {"paper": None, **SENSING}


def _pillars(sensing, N):
    kw = {} if sensing is None else {"sensing": sensing}
    if N > 2:
        kw["R"] = 7.0
    return make_config(n_agents=N, scenario="pillars", **kw)


def _tube_gap(core: BatchedCore, d: CrowdDesign) -> float:
    """The smallest distance from any agent's braking tube T_i (true state) to any
    obstacle's surface."""
    s = np.linalg.norm(core.v, axis=-1)  # (B, N)
    L = braking_length(s, d.mu_bar[None], np.asarray(d.k)[None], d.hold)
    e = core.v / np.where(s > 0, s, 1.0)[..., None]
    best = np.inf
    for ob in core.obstacles:
        rel = np.asarray(ob.centre) - core.q  # (B, N, n)
        t = np.clip(np.sum(rel * e, axis=-1), 0.0, L)
        gap = np.linalg.norm(rel - t[..., None] * e, axis=-1) - ob.radius
        best = min(best, float(gap.min()))
    return best


def _run(cfg, controller, *, scenes, steps, seed, check=None):
    """Every agent chasing the nearest measured obstacle; per scene the exact inter-sample
    minimum surface distance (core.min_obs) and whether it stayed certified (when the
    controller reports it) with every measurement within its bound."""
    core = BatchedCore(cfg, n_scenes=scenes, controller=controller)
    core.seed(list(range(seed, seed + scenes)))
    core.reset_scenes(range(scenes))
    cert = np.ones(scenes, dtype=bool)
    for _ in range(steps):
        out = core.step(_chase_obstacles(core))
        if "certified" in out.info:
            cert &= out.info["certified"].min(axis=1) == 1.0
        cert &= out.info["sensing_bound_exceeded"].max(axis=1) == 0.0
        if check is not None:
            check(core)
    return core.min_obs.min(axis=1), core.scene_min_distance.copy(), cert


def _unshielded_twin(cfg, controller, *, scenes, steps, seed) -> np.ndarray:
    """:func:`_run`'s starts (drawn with ``controller``'s start clearance), then no rule:
    per scene the exact minimum surface distance."""
    twin = BatchedCore(cfg, n_scenes=scenes, controller=controller)
    twin.seed(list(range(seed, seed + scenes)))
    twin.reset_scenes(range(scenes))
    twin.use_controller(None)
    for _ in range(steps):
        twin.step(_chase_obstacles(twin))
    return twin.min_obs.min(axis=1)


@pytest.mark.parametrize("sensing", list(ALL_SENSING))
@pytest.mark.parametrize("N,scenes", [(2, 48), (8, 12)])
def test_crowd_rule_keeps_every_agent_off_every_pillar(N, scenes, sensing):
    """The invariant I_k^o on the true state at every policy step (every agent's tube more
    than r_g from every pillar's surface), the exact inter-sample minimum surface distance
    > r_g, every episode certified, the pairs kept apart too; the unshielded twin, started
    alike, hits the pillars."""
    cfg = _pillars(ALL_SENSING[sensing], N)
    d = crowd_design(cfg)
    gaps = []
    min_obs, pair, cert = _run(cfg, crowd_controller(cfg, d), scenes=scenes, steps=80, seed=N,
                               check=lambda core: gaps.append(_tube_gap(core, d)))  # fmt: skip
    assert cert.all(), "every episode meets the hypotheses, so every one is certified"
    assert min(gaps) > d.r_g, (min(gaps), d.r_g)
    assert (min_obs > d.r_g).all(), (N, sensing, min_obs.min(), d.r_g)
    assert (pair > d.r_g).all()
    twin = _unshielded_twin(cfg, crowd_controller(cfg, d), scenes=scenes, steps=80, seed=N)
    hits = (twin <= cfg.r_star).mean()
    print(f"crowd N={N} {sensing}: min surface {min_obs.min():.3f} m, tube {min(gaps):.3f} m "
          f"> r_g = {d.r_g:.3f} m; unshielded twin hits {hits:.0%}")  # fmt: skip
    assert hits > 0.5


@pytest.mark.parametrize("variant", VARIANTS)
def test_cbf_obstacle_constraint_is_the_static_partners_barrier(variant):
    """Against an obstacle slot the compiled filter solves the QP of the barrier with a
    partner at rest that takes no share: α = α_i, D = D_s (+ Δ_i) + ρ from the measured
    centre, Δv = q̇_i exactly (no velocity estimate, no velocity margin), the whole c_io; two
    obstacles detected at once, the agent slot not."""
    cfg = make_config()  # the paper's Δ_i = 1.5 m (cbf_robust's), never simulated here
    margin = {"velocity_margin": 0.3} if variant == "cbf_robust" else {}
    ctrl = cbf_controller(cfg, variant=variant, gamma=1.0, D_s=1.0, **margin)
    par = ctrl.params
    rhos = (0.7, 2.0)
    topo = topology(2, [Obstacle((0.0, 0.0), r) for r in rhos], 2)
    robust = variant == "cbf_robust"
    delta = float(cfg.delta[0]) if robust else 0.0
    rng = np.random.default_rng(5)
    C = len(CBF_INFO)
    checked = 0
    for _ in range(300):
        x = np.zeros((1, 3, 2))
        det = np.array([[0.0, 1.0, 1.0]])
        for m, rho in ((1, rhos[0]), (2, rhos[1])):
            e = rng.normal(size=2)
            x[0, m] = e / np.linalg.norm(e) * (1.0 + delta + rho + rng.uniform(0.02, 1.5))
        v = np.zeros((1, 2, 2))  # mostly closing in on the first obstacle
        v[0, 0] = -x[0, 1] / np.linalg.norm(x[0, 1]) * rng.uniform(0, 4) + rng.normal(size=2)
        v[0, 0] *= min(1.0, 3.9 / np.linalg.norm(v[0, 0]))
        uo = np.zeros((1, 2, 2))
        uo[0, 0] = rng.normal(size=2) * 15.0
        uo[0, 0] *= min(1.0, 25.0 / np.linalg.norm(uo[0, 0]))
        u = np.zeros((1, 2, 2))
        sv = np.zeros((1, 2, C + memory_size(2, 2, 2)))
        ctrl.control(0, 0, x, det, uo, v, par, u, sv, topo)
        alpha = par[0, P_ALPHA]  # the agent's alone
        G, beta = [], []
        for m, rho in ((1, rhos[0]), (2, rhos[1])):
            D = par[0, P_DS] + delta + rho
            h, drift, dirn = barrier(x[0, m], v[0, 0], alpha=alpha, D=D, delta=delta,
                                     velocity_margin=0.0, robust=robust)  # fmt: skip
            c = -par[0, P_GAMMA] * h**3 - drift + dirn @ (par[0, P_K] * v[0, 0])
            G.append(dirn)
            beta.append(c)  # the whole of it: no share
        keep = [r for r in range(2) if beta[r] > -par[0, P_MU_BAR]]
        w_ref, status, _ = least_violating_batch(
            uo[0, :1], np.array([G])[:, keep], np.array([beta])[:, keep], par[:1, P_MU_BAR]
        )
        w = u[0, 0] + par[0, P_K] * v[0, 0]
        np.testing.assert_allclose(w, w_ref[0], rtol=0, atol=1e-7 * par[0, P_MU_BAR])
        assert sv[0, 0, 4] == 0.0  # no velocity estimate for an obstacle: no error
        checked += np.linalg.norm(w - uo[0, 0]) > 1e-9
    assert checked > 30  # the constraints were active often


def test_cbf_needs_no_velocity_estimate_for_an_obstacle():
    """``cbf`` estimates other agents' velocities (at first detection: closing at top
    speed), never an obstacle's: against obstacles alone it filters exactly as
    ``cbf_privileged``, from the first substep on, and keeps no filter memory for them."""
    cfg = make_config(sensing=Exact())
    est = cbf_controller(cfg, variant="cbf", gamma=1.0, D_s=1.0)
    priv = cbf_controller(cfg, variant="cbf_privileged", gamma=1.0, D_s=1.0)
    topo = topology(2, [Obstacle((0.0, 0.0), 1.0)], 2)
    v = np.array([[[-3.0, 0.5], [0.0, 0.0]]])
    uo = np.array([[[-25.0, 0.0], [0.0, 0.0]]])

    def first_call(ctrl, x, det):
        """Agent 0's control on its first substep, and its memory."""
        u = np.zeros((1, 2, 2))
        sv = np.zeros((1, 2, len(CBF_INFO) + memory_size(2, 2, 1)))
        ctrl.control(0, 0, x, det, uo, v, ctrl.params, u, sv, topo)
        return u[0, 0], sv[0, 0]

    x = np.array([[[0.0, 0.0], [2.3, 0.0]]])  # surface 1.3 m, D_s = 1 m: the barrier acts
    det = np.array([[0.0, 1.0]])
    (u_est, sv_est), (u_priv, _) = first_call(est, x, det), first_call(priv, x, det)
    np.testing.assert_array_equal(u_est, u_priv)
    assert not np.allclose(u_est, uo[0, 0] - 6.25 * v[0, 0])  # the filter acted
    assert sv_est[len(CBF_INFO) + 1 + 2] == 0.0  # the other agent's filter: never started
    assert sv_est[4] == 0.0  # no velocity error
    # the agent slot instead: the cautious prior makes cbf brake where cbf_privileged need not
    xa = np.array([[[1.3, 0.0], [0.0, 0.0]]])
    deta = np.array([[1.0, 0.0]])
    assert not np.array_equal(first_call(est, xa, deta)[0], first_call(priv, xa, deta)[0])


@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize("N,scenes", [(2, 48), (8, 12)])
def test_cbf_on_the_pillars_is_measured_not_guaranteed(N, scenes, variant):
    """The CBF has no guarantee under sensing error: its contacts with the pillars (surface
    distance ≤ r* at any instant) and entries inside D_s are measured and printed, not
    asserted zero (the far adversary defeats ``cbf`` and ``cbf_privileged`` in every scene:
    a centre measured Δ farther leaves D_s − Δ = 0.5 m of margin). The unfiltered twin,
    started alike, makes more contacts over the four sensing models, and goes deeper in
    each."""
    contacts = twin_contacts = 0
    for sensing in ALL_SENSING:
        cfg = _pillars(ALL_SENSING[sensing], N)
        ctrl = cbf_controller(cfg, variant=variant)
        min_obs, _, _ = _run(cfg, ctrl, scenes=scenes, steps=80, seed=100 + N)
        twin_min = _unshielded_twin(cfg, ctrl, scenes=scenes, steps=80, seed=100 + N)
        hits = int((min_obs <= cfg.r_star).sum())
        inside = int((min_obs <= ctrl.owner.D_s).sum())
        twin_hits = int((twin_min <= cfg.r_star).sum())
        print(f"{variant} N={N} {sensing}: contacts {hits}/{scenes}, inside D_s = "
              f"{ctrl.owner.D_s:.2f} m {inside}/{scenes}, min surface {min_obs.min():.3f} m; "
              f"unfiltered: contacts {twin_hits}/{scenes}, min surface "
              f"{twin_min.min():.3f} m")  # fmt: skip
        assert min_obs.min() > twin_min.min(), sensing
        contacts += hits
        twin_contacts += twin_hits
    assert contacts < twin_contacts, (contacts, twin_contacts)
