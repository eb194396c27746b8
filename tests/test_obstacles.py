"""Static obstacles (``docs/obstacles.md``): the neighbour table, the entities in the kernel
(measurement, detection, the exact monitor, infos, observations, episode end), the scenario
API, and the law keeping every agent off every obstacle on the compiled path under the
adversaries at full Δ_i."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from colav_env import colav_v0
from colav_env.config import make_config
from colav_env.core import BatchedCore
from colav_env.scenarios import Pillars, Scenario
from colav_env.sensing import TangentAdversary, UniformNoise
from colav_env.topology import AGENT, OBSTACLE, Obstacle, topology
from shields import AvoidanceShield, design_for, install
from shields.conditions.sampled import bound_hold, certified_slack

PILLAR = [((0.0, 0.0), 1.5)]


# ---------------------------------------------------------------------- the table
def test_topology_lists_other_agents_then_obstacles():
    t = topology(3, [Obstacle((0.0, 0.0), 1.0), Obstacle((5.0, 0.0), 2.0)], 2)
    assert t.others.tolist() == [[1, 2, 3, 4], [0, 2, 3, 4], [0, 1, 3, 4]]
    assert (t.kind[:, :2] == AGENT).all() and (t.kind[:, 2:] == OBSTACLE).all()
    assert t.radius[:, 2:].tolist() == [[1.0, 2.0]] * 3 and (t.radius[:, :2] == 0).all()
    for i in range(3):  # slot is the inverse of others on the agents
        for j in range(3):
            assert t.slot[i, j] == (-1 if i == j else t.others[i].tolist().index(j))
    core = BatchedCore(make_config(n_agents=3, obstacles=[((0.0, 0.0), 1.0)], arena=20.0))
    assert core.neighbours().tolist() == [[1, 2, 3], [0, 2, 3], [0, 1, 3]]
    assert core.q_meas.shape == (1, 3, 3, 2)


@pytest.mark.parametrize(
    "bad, words",
    [
        ([((0.0, 0.0), 0.0)], "radius"),
        ([((0.0, 0.0), float("nan"))], "radius"),
        ([((0.0, float("inf")), 1.0)], "finite"),
        ([((0.0, 0.0, 0.0), 1.0)], "n_dof = 2"),
        ([(0.0, 1.0, 2.0)], "obstacle 0"),
        ("0,0,1", "sequence"),
    ],
)
def test_bad_obstacles_are_refused_with_the_values(bad, words):
    with pytest.raises(ValueError, match=words):
        make_config(obstacles=bad)


def test_a_start_inside_an_obstacles_conflict_region_is_refused_with_the_values():
    env = AvoidanceShield(colav_v0.parallel_env(obstacles=PILLAR), strict=False)
    r_bar = max(env.design.r_bar)
    q = np.array([[-(1.5 + r_bar - 0.1), 0.0], [9.0, 9.0]])  # surface at r̄ − 0.1
    with pytest.raises(ValueError, match=rf"obstacle 0's surface .* must be > {r_bar:.3g} m"):
        env.reset(seed=0, options={"q": q})
    q[0, 0] = -(1.5 + r_bar + 0.1)
    env.reset(seed=0, options={"q": q})  # just outside: accepted
    plain = colav_v0.parallel_env(obstacles=PILLAR)
    with pytest.raises(ValueError, match="goal"):
        plain.reset(seed=0, options={"q": q, "goal": np.array([[0.5, 0.0], [8.0, 8.0]])})


# ---------------------------------------------------------------------- the kernel
def _drive_past(core: BatchedCore, steps: int, action) -> tuple[list, list]:
    """Per policy step (one hold each): the state before it and the infos after it."""
    states, infos = [], []
    for _ in range(steps):
        states.append((core.q.copy(), core.v.copy()))
        infos.append(core.step(action).info)
    return states, infos


def test_obstacle_min_distance_is_the_exact_minimum_within_holds():
    # one hold per policy step and a long one (dt = 0.16 s): an agent flies past a pillar,
    # closest between samples; the env's episode minimum is the parabola's exact minimum
    cfg = make_config(obstacles=PILLAR, dt=0.16, substeps=1, k=(6.0, 6.0), max_cycles=40,
                      sensing=TangentAdversary(0.0))  # fmt: skip
    core = BatchedCore(cfg)
    core.reset_scenes([0], {"q": np.array([[-8.0, 2.2], [9.0, -9.0]])})
    act = np.zeros((1, 2, 2))
    act[0, 0] = (1.0, 0.0)
    states, infos = _drive_past(core, 12, act)
    brute = np.inf
    tau = np.linspace(0.0, cfg.hold, 4001)
    for q, v in states:
        u = core.mu_bar[0] * act[0, 0] - core.k[0] * v[0, 0]  # the damped objective
        path = q[0, 0] + tau[:, None] * v[0, 0] + 0.5 * tau[:, None] ** 2 * u
        brute = min(brute, float((np.linalg.norm(path, axis=1) - 1.5).min()))
    got = infos[-1]["obstacle_min_distance"][0, 0]
    sampled = min(float(np.linalg.norm(q[0, 0]) - 1.5) for q, _ in states)
    assert got == pytest.approx(brute, abs=1e-6)
    assert got < sampled - 1e-3  # the minimum lies between samples: the monitor sees it


def test_driving_into_an_obstacle_is_a_collision_that_ends_the_episode():
    env = colav_v0.parallel_env(obstacles=PILLAR, max_cycles=200)
    env.reset(seed=0, options={"q": np.array([[-8.0, 0.0], [9.0, 9.0]])})
    for _ in range(200):
        obs, rew, term, trunc, info = env.step(
            {"agent_0": np.array([1.0, 0.0], np.float32), "agent_1": np.zeros(2, np.float32)}
        )
        if term["agent_0"]:
            break
    assert info["agent_0"]["collision"] == 1.0 and term["agent_0"]
    assert info["agent_0"]["obstacle_min_distance"] <= env.core.r_star
    assert info["agent_0"]["min_distance"] > env.core.r_star  # not the agents' distance
    assert rew["agent_0"] < rew["agent_1"]  # the collision penalty


def test_obstacle_slots_measure_centres_within_the_bound():
    for sensing in (TangentAdversary(1.5), TangentAdversary(1.5, mode="far"),
                    TangentAdversary(1.5, mode="greedy"), UniformNoise(1.0)):  # fmt: skip
        core = BatchedCore(make_config(obstacles=PILLAR, sensing=sensing), n_scenes=4)
        core.seed([1, 2, 3, 4])
        core.reset_scenes(range(4))
        for _ in range(3):
            core.step(np.zeros((4, 2, 2)))
            err = np.linalg.norm(core.q_meas[:, :, 1] - np.zeros(2), axis=-1)  # centre 0
            assert (err <= core.delta[None] * (1 + 1e-9)).all(), sensing
            assert (err > 0).any() or isinstance(sensing, UniformNoise)


def test_python_sensing_path_equals_the_compiled_one_with_obstacles():
    cfg = make_config(obstacles=PILLAR + [((6.0, 3.0), 1.0)], n_agents=3, R=7.0, arena=20.0)
    d = design_for(cfg, crosstalk=0.1)
    a, b = BatchedCore(cfg, n_scenes=3), BatchedCore(cfg, n_scenes=3)
    b.use_kernels = False
    for core in (a, b):
        install(core, d)
        core.seed([5, 6, 7])
        core.reset_scenes(range(3))
    rng = np.random.default_rng(0)
    for _ in range(20):
        act = rng.uniform(-1, 1, (3, 3, 2))
        oa, ob = a.step(act), b.step(act)
        np.testing.assert_allclose(oa.obs, ob.obs, rtol=1e-6, atol=1e-6)
        for k in oa.info:
            np.testing.assert_allclose(oa.info[k], ob.info[k], rtol=1e-9, atol=1e-9)


def test_observations_show_the_nearest_obstacles_with_their_radii():
    cfg = make_config(obstacles=[((0.0, 0.0), 1.5), ((4.0, 0.0), 0.5), ((40.0, 0.0), 1.0)],
                      arena=50.0, sensing=TangentAdversary(0.0))  # fmt: skip
    core = BatchedCore(cfg)
    core.reset_scenes([0], {"q": np.array([[2.0, 3.0], [45.0, 45.0]])})
    obs = core.observations()[0, 0]
    n, Ko = 2, cfg.obs_obstacles
    assert Ko == 3 and core.obs_dim == obs.size
    base = obs.size - Ko * (n + 2)
    rel, radii, flags = (
        obs[base : base + Ko * n],
        obs[base + Ko * n : base + Ko * (n + 1)],
        obs[-Ko:],
    )
    # surfaces: (0,0) at √13 − 1.5 ≈ 2.11, (4,0) at √13 − 0.5 ≈ 3.11; (40,0) is undetected
    np.testing.assert_allclose(rel[:4], [-2.0, -3.0, 2.0, -3.0], atol=1e-6)
    np.testing.assert_allclose(radii, [1.5, 0.5, 0.0])
    assert flags.tolist() == [1.0, 1.0, 0.0]
    low, high = core.obs_bounds()
    assert ((obs >= low) & (obs <= high)).all()


# ---------------------------------------------------------------------- the scenario API
class _Swap(Scenario):
    name = "swap"

    def obstacles(self, config):
        return [((0.0, 0.0), 1.0)]

    def reset(self, ctx, rng):
        y = rng.uniform(-1.0, 1.0)
        starts = np.array([[-8.0, y], [8.0, -y]])
        return starts, -starts


def test_a_user_scenario_is_drawn_from_the_scenes_own_stream():
    env = colav_v0.parallel_env(scenario=_Swap())
    assert len(env.core.obstacles) == 1 and "obstacle_min_distance" in env.core.info_keys
    env.reset(seed=3)
    first = env.core.q.copy()
    env.reset(seed=3)
    np.testing.assert_array_equal(env.core.q, first)
    env.reset(seed=4)
    assert not np.array_equal(env.core.q, first)


class _Broken(Scenario):
    name = "broken"

    def reset(self, ctx, rng):
        return np.zeros((3, 2)), np.zeros((3, 2))


def test_a_wrong_scenario_gets_a_clear_error():
    with pytest.raises(ValueError, match="scenario must be one of"):
        make_config(scenario="corridors")
    with pytest.raises(ValueError, match="Scenario"):
        make_config(scenario=object())
    env = colav_v0.parallel_env(scenario=_Broken())
    with pytest.raises(ValueError, match=r"'broken': reset's starts must be .* shape \(2, 2\)"):
        env.reset(seed=0)


def test_pillars_scenario_blocks_every_straight_path():
    cfg = make_config(scenario="pillars", n_agents=6)
    assert len(cfg.all_obstacles) == 1 and cfg.obstacles == ()
    ring = make_config(scenario=Pillars(ring=4), n_agents=6, arena=30.0)
    centres = np.array([o.centre for o in ring.all_obstacles])
    assert len(centres) == 5 and np.allclose(np.linalg.norm(centres[1:], axis=1), 15.0)
    core = BatchedCore(cfg)
    core.reset_scenes([0])
    for i in range(6):  # the straight segment start -> goal passes through the centre pillar
        a, g = core.q[0, i], core.goal[0, i]
        t = np.clip(-a @ (g - a) / ((g - a) @ (g - a)), 0, 1)
        assert np.linalg.norm(a + t * (g - a)) < 1.0


# ---------------------------------------------------------------------- the guarantee
@pytest.mark.parametrize("rho", [0.1, 1.0, 5.0, 100.0])
@pytest.mark.parametrize("N", [2, 8])
def test_obstacle_bound_dominates_the_pair_bound(rho, N):
    cfg = make_config(n_agents=N, R=7.0) if N > 2 else make_config()
    d = design_for(cfg) if N == 2 else design_for(cfg, crosstalk=0.1)
    h = cfg.hold
    for i in range(N):
        k, eta, delta = d.k[i], d.eta[i], d.delta[i]
        c_pair = d.eta_sum[i] / d.r_eps
        phi_pair = math.asin(delta / d.r_eps)
        c_obs, phi_obs = eta / (d.r_eps + rho), math.asin(delta / (d.r_eps + rho))
        m = np.arange(0, 200)[:, None]
        s = np.linspace(0.0, h, 33)[None]
        f_pair = bound_hold(m, s, k=k, c=c_pair, phi=phi_pair, hold=h)
        f_obs = bound_hold(m, s, k=k, c=c_obs, phi=phi_obs, hold=h)
        assert (f_obs >= f_pair - 1e-15).all()
        window = d.delta_time[i]
        assert (
            certified_slack(window, k=k, c=c_obs, phi=phi_obs, hold=h)
            >= certified_slack(window, k=k, c=c_pair, phi=phi_pair, hold=h)
            >= 0.0
        )


def _chase_obstacles(core: BatchedCore) -> np.ndarray:
    """Every agent drives at full authority at the nearest measured obstacle centre (the
    observation's first obstacle slot), or its goal when none is detected."""
    obs = core.observations()
    n, Ko = core.n, core.k_obst
    base = core.obs_dim - Ko * (n + 2)
    target = obs[..., base : base + n]
    seen = obs[..., -Ko][..., None] > 0
    goal = obs[..., :n]
    a = np.where(seen, target, goal)
    return a / np.maximum(np.linalg.norm(a, axis=-1, keepdims=True), 1e-12)


SENSING = {
    "paper": None,
    "tangent": TangentAdversary(1.5),
    "far": TangentAdversary(1.5, mode="far"),
    "greedy": TangentAdversary(1.5, mode="greedy"),
}


def _run(sensing, shielded: bool, *, N=2, scenes=128, steps=80, seed=0, scenario="pillars"):
    kw = {} if sensing is None else {"sensing": sensing}
    if N > 2:
        kw["R"] = 7.0
    cfg = make_config(n_agents=N, scenario=scenario, **kw)
    core = BatchedCore(cfg, n_scenes=scenes)
    d = None
    if shielded:
        d = design_for(cfg) if N == 2 else design_for(cfg, crosstalk=0.1)
        install(core, d)
    core.seed(list(range(seed, seed + scenes)))
    core.reset_scenes(range(scenes))
    certified = np.ones(scenes, dtype=bool)
    for _ in range(steps):
        out = core.step(_chase_obstacles(core))
        if shielded:
            certified &= out.info["certified"].min(axis=1) == 1.0
        certified &= out.info["sensing_bound_exceeded"].max(axis=1) == 0.0
    return d, core.min_obs.min(axis=1), certified


@pytest.mark.parametrize("sensing", list(SENSING))
def test_the_law_keeps_every_agent_off_every_obstacle_on_the_compiled_path(sensing):
    # a wide pillar (2.5 m): a law that saw the obstacle as a point at its centre, not at its
    # surface, would let the agents 2.5 m closer, into Ω (the far adversary's runs come
    # within about 1.4 m of r)
    wide = Pillars(radius=2.5)
    d, min_obs, cert = _run(SENSING[sensing], True, scenario=wide)
    assert cert.mean() > 0.5, "mostly uncertified: the assertion below would say little"
    assert (min_obs[cert] > d.r).all(), (sensing, min_obs[cert].min(), d.r)
    _, twin, _ = _run(SENSING[sensing], False, scenario=wide)
    assert (twin <= 1.0).mean() > 0.5  # the unshielded twin hits the pillars


def test_eight_agents_chasing_pillars_under_the_greedy_adversary():
    # a ring of four pillars besides the central one (arena 20 m at N = 8): each agent
    # chases its nearest, so they do not all crowd one pillar (where the law's certificate,
    # a crosstalk share of 10 %, cannot hold and the assertion would be vacuous)
    ring = Pillars(radius=1.0, ring=4, ring_fraction=0.5)
    d, min_obs, cert = _run(TangentAdversary(1.5, mode="greedy"), True, N=8, scenes=64,
                            scenario=ring)  # fmt: skip
    assert cert.any()
    assert (min_obs[cert] > d.r).all(), (min_obs[cert].min(), d.r)


def test_the_readme_scene_example_runs():
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    section = readme.split("## Scenes: static obstacles and your own scenarios", 1)[1]
    code = section.split("```python\n", 1)[1].split("```", 1)[0]
    scope: dict = {}
    exec(compile(code, "README.md", "exec"), scope)  # noqa: S102 - the repo's own README
    env = scope["env"]
    assert len(env.core.obstacles) == 2 and set(env.agents) == {"agent_0", "agent_1"}


def test_trajectory_figures_draw_the_obstacles(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle

    from train.figures import plot_trajectories

    fig, ax = plt.subplots()
    traj = np.linspace([[-5.0, 3.0], [5.0, -3.0]], [[5.0, 3.0], [-5.0, -3.0]], 20)
    handles = plot_trajectories(ax, traj, goals=None, r=1.0, obstacles=[((0.0, 0.0), 1.5)])
    discs = [p for p in ax.patches if isinstance(p, Circle) and p.get_fill()]
    assert len(discs) == 1 and discs[0].radius == 1.5 and tuple(discs[0].center) == (0.0, 0.0)
    assert "obstacle" in [h.get_label() for h in handles]
    plt.close(fig)


def test_evaluation_counts_a_contact_with_an_obstacle_as_a_collision():
    from train.policies import ObsLayout, goal_policy
    from train.runner import run_episodes

    cfg = make_config(scenario="pillars", max_cycles=200)
    mu, layout = [a.mu_bar for a in cfg.agents], ObsLayout.of(cfg)
    policy = lambda obs: goal_policy(obs, mu_bar=mu, layout=layout)  # noqa: E731
    plain, _ = run_episodes(cfg, policy, episodes=8, seed=0, shield=False, n_scenes=8)
    assert plain.collision.all() and plain.violation.all()  # straight through the pillar
    assert (plain.min_distance > cfg.r_star).all()  # the agents never met each other
    shielded, _ = run_episodes(cfg, policy, episodes=8, seed=0, shield=True, n_scenes=8)
    assert not shielded.collision.any() and not shielded.violation.any()
