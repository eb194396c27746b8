"""colav_env: API conformance, determinism, dynamics, Lemma 3.1, bad input, rendering."""

from __future__ import annotations

import numpy as np
import pytest
from pettingzoo.test import api_test, max_cycles_test, parallel_api_test, parallel_seed_test

from colav_env import BASE_INFO_KEYS, colav_v0
from colav_env.controller import REDUCE_MIN
from colav_env.sensing import Exact
from tests.controllers import StepMax, constant_controller


def random_rollout(env, seed: int, steps: int, action_seed: int = 123):
    """Observations, rewards and states of ``steps`` policy steps with seeded random actions,
    resetting (without a new seed) whenever an episode ends."""
    rng = np.random.default_rng(action_seed)
    obs, _ = env.reset(seed=seed)
    trace = [np.concatenate([obs[a] for a in env.possible_agents])]
    for _ in range(steps):
        if not env.agents:
            obs, _ = env.reset()
        acts = {a: rng.uniform(-1, 1, env.config.n_dof).astype(np.float32) for a in env.agents}
        obs, rew, _, _, _ = env.step(acts)
        trace.append(np.concatenate([obs[a] for a in env.possible_agents]))
        trace.append(np.array(list(rew.values())))
        trace.append(env.state())
    return trace


# ---------------------------------------------------------------- PettingZoo conformance
def test_parallel_api():
    parallel_api_test(colav_v0.parallel_env(), num_cycles=1000)


def test_parallel_api_paper_and_3dof():
    parallel_api_test(colav_v0.parallel_env(scenario="paper"), num_cycles=300)
    parallel_api_test(colav_v0.parallel_env(n_dof=3), num_cycles=300)


def test_parallel_seed():
    parallel_seed_test(lambda: colav_v0.parallel_env(), num_cycles=300)


def test_max_cycles():
    max_cycles_test(colav_v0)


def test_aec_api():
    api_test(colav_v0.env(), num_cycles=300)


def test_registered_in_pettingzoo():
    import pettingzoo

    env = pettingzoo.make("parallel", "colav/Colav-v0", max_cycles=7)
    assert env.config.max_cycles == 7
    assert env.metadata["name"] == "colav_v0"
    assert env.metadata["is_parallelizable"] is True


def test_spaces_are_built_once():
    env = colav_v0.parallel_env()
    assert env.observation_space("agent_0") is env.observation_space("agent_1")
    assert env.action_space("agent_0") is env.action_space("agent_1")


# ---------------------------------------------------------------- determinism
@pytest.mark.parametrize("scenario", ["random", "paper"])
def test_same_seed_same_trajectory_bit_for_bit(scenario):
    a = random_rollout(colav_v0.parallel_env(scenario=scenario), seed=7, steps=400)
    b = random_rollout(colav_v0.parallel_env(scenario=scenario), seed=7, steps=400)
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        assert x.tobytes() == y.tobytes()


def test_different_seeds_differ():
    a = random_rollout(colav_v0.parallel_env(), seed=1, steps=50)
    b = random_rollout(colav_v0.parallel_env(), seed=2, steps=50)
    assert any(x.tobytes() != y.tobytes() for x, y in zip(a, b, strict=True))


def test_noise_depends_on_seed_in_paper_scenario():
    # the paper scenario has fixed starts: only the sensing noise differs between seeds
    env1, env2 = colav_v0.parallel_env(scenario="paper"), colav_v0.parallel_env(scenario="paper")
    _, i1 = env1.reset(seed=1)
    _, i2 = env2.reset(seed=2)
    assert env1.state().tobytes() == env2.state().tobytes()
    assert i1["agent_0"]["measured_distance"] == i2["agent_0"]["measured_distance"]  # delay
    assert i1["agent_1"]["measured_distance"] != i2["agent_1"]["measured_distance"]  # noise


def test_reset_without_seed_continues_the_stream():
    env = colav_v0.parallel_env()
    env.reset(seed=3)
    s1 = env.state()
    env.reset()
    assert env.state().tobytes() != s1.tobytes()
    env.reset(seed=3)
    assert env.state().tobytes() == s1.tobytes()


# ---------------------------------------------------------------- observations and infos
def test_observations_in_space_and_info_keys_fixed():
    env = colav_v0.parallel_env(max_cycles=200)
    rng = np.random.default_rng(0)
    for seed in range(5):
        obs, infos = env.reset(seed=seed)
        for agent in env.agents:
            assert set(infos[agent]) == set(BASE_INFO_KEYS)
            assert env.observation_space(agent).contains(obs[agent])
        while env.agents:
            acts = {a: rng.uniform(-1, 1, 2) for a in env.agents}
            obs, _, _, _, infos = env.step(acts)
            for agent in obs:
                assert env.observation_space(agent).contains(obs[agent]), obs[agent]
                assert set(infos[agent]) == set(BASE_INFO_KEYS)
                assert all(isinstance(v, float) for v in infos[agent].values())
        assert env.state_space.contains(env.state())


def test_observation_layout():
    env = colav_v0.parallel_env(scenario="paper", sensing=(Exact(), Exact()))
    obs, _ = env.reset(seed=0)
    o0, o1 = obs["agent_0"], obs["agent_1"]
    np.testing.assert_allclose(o0[0:2], [16, 16])  # goal (8, 8) minus start (-8, -8)
    np.testing.assert_allclose(o0[2:4], [0, 0])  # at rest
    np.testing.assert_allclose(o0[4:7], [0, 0, 0])  # 22.6 m > R: not detected, zeros
    np.testing.assert_allclose(o0[7:], [1, 0])
    np.testing.assert_allclose(o1[7:], [0, 1])
    # bring them within R: the exact measurement is the true relative position
    env.reset(options={"q": [[0.0, 0.0], [3.0, 4.0]], "goal": [[5, 5], [-5, -5]]})
    o0 = env.step({a: np.zeros(2) for a in env.agents})[0]["agent_0"]
    np.testing.assert_allclose(o0[4:6], [3, 4])
    assert o0[6] == 1.0


def test_min_distance_and_cost_track_substeps():
    # head-on at full speed without a shield: they collide, and the episode ends
    env = colav_v0.parallel_env(sensing=(Exact(), Exact()))
    env.reset(options={"q": [[-5.0, 0.0], [5.0, 0.0]], "goal": [[5, 0], [-5, 0]]})
    infos = None
    while env.agents:
        _, rew, terms, _, infos = env.step({"agent_0": [1, 0], "agent_1": [-1, 0]})
    assert terms["agent_0"] and infos["agent_0"]["collision"] == 1.0
    assert infos["agent_0"]["cost"] == 1.0
    assert infos["agent_0"]["min_distance"] <= env.config.r_star
    assert rew["agent_0"] < -env.config.reward.collision / 2


def test_success_terminates_both():
    env = colav_v0.parallel_env(sensing=(Exact(), Exact()))
    env.reset(options={"q": [[-9.0, 0.0], [9.0, 0.0]], "goal": [[-9.0, 0.2], [9.0, -0.2]]})
    _, rew, terms, _, infos = env.step({a: np.zeros(2) for a in env.agents})
    assert all(terms.values()) and not env.agents
    assert infos["agent_0"]["at_goal"] == 1.0
    assert rew["agent_0"] == pytest.approx(env.config.reward.success, abs=1e-9)


# ---------------------------------------------------------------- dynamics
def test_zoh_integration_is_exact_for_constant_control():
    env = colav_v0.parallel_env(sensing=(Exact(), Exact()))
    q0 = np.array([[-9.0, 1.0], [9.0, -2.0]])
    v0 = np.array([[1.0, 0.5], [-2.0, 0.0]])
    env.reset(options={"q": q0, "v": v0})
    u = np.array([[0.3, -0.2], [0.1, 0.4]])
    env.core.use_controller(constant_controller(u))
    steps = 20
    for _ in range(steps):
        env.step({a: np.zeros(2) for a in env.agents})
    t = steps * env.dt
    np.testing.assert_allclose(env.core.q[0], q0 + v0 * t + 0.5 * u * t**2, rtol=0, atol=1e-12)
    np.testing.assert_allclose(env.core.v[0], v0 + u * t, rtol=0, atol=1e-12)


def test_default_controller_matches_discrete_closed_form():
    # u = u^o - k v at every substep: v_m = u^o/k + (v_0 - u^o/k) (1 - k h)^m
    env = colav_v0.parallel_env(sensing=(Exact(), Exact()), substeps=10)
    env.reset(options={"q": [[-9.0, 0.0], [9.0, 0.0]], "goal": [[9, 0], [-9, 0]]})
    a = np.array([[0.6, 0.0], [0.0, -0.8]])
    cfg = env.config
    mu_bar = np.array([ag.mu_bar for ag in cfg.agents])[:, None]
    k = np.array([ag.k for ag in cfg.agents])[:, None]
    u_o = mu_bar * a
    steps = 8
    for _ in range(steps):
        env.step({"agent_0": a[0], "agent_1": a[1]})
    m = steps * cfg.substeps
    h = cfg.hold
    v_expected = u_o / k * (1 - (1 - k * h) ** m)
    np.testing.assert_allclose(env.core.v[0], v_expected, rtol=1e-12, atol=1e-12)
    # and close to the continuous-time solution u^o/k (1 - e^{-kt}) for small h
    np.testing.assert_allclose(env.core.v[0], u_o / k * (1 - np.exp(-k * m * h)), atol=0.05)


@pytest.mark.parametrize("policy", ["random", "bang"])
def test_lemma_3_1_speed_bound_under_any_admissible_objective(policy):
    env = colav_v0.parallel_env(max_cycles=150)
    rec = StepMax(env.core)  # the kernel's own per-substep maxima
    rng = np.random.default_rng(5)
    for seed in range(6):
        env.reset(seed=seed)
        while env.agents:
            if policy == "random":
                acts = {a: rng.uniform(-1, 1, 2) for a in env.agents}
            else:  # saturated, switching direction: the hardest case for the bound
                sign = 1.0 if (env.core.t[0] // 10) % 2 == 0 else -1.0
                acts = {a: sign * np.array([3.0, 3.0]) for a in env.agents}
            env.step(acts)
            rec.after_step()
    eta = env.core.eta
    assert (rec.max_speed <= eta * (1 + 1e-12)).all(), (rec.max_speed, eta)
    if policy == "bang":
        assert (rec.max_speed > 0.9 * eta).all()  # the bound was approached, not vacuous


# ---------------------------------------------------------------- bad input
def _twin_envs():
    a, b = colav_v0.parallel_env(), colav_v0.parallel_env()
    a.reset(seed=11)
    b.reset(seed=11)
    return a, b


@pytest.mark.parametrize(
    "bad, needle",
    [
        ({"agent_0": [np.nan, 0.0], "agent_1": [0.0, 0.0]}, "agent_0"),
        ({"agent_0": [0.0, 0.0], "agent_1": [np.inf, 0.0]}, "agent_1"),
        ({"agent_0": [0.0, 0.0, 0.0], "agent_1": [0.0, 0.0]}, "shape"),
        ({"agent_0": [0.0, 0.0]}, "missing ['agent_1']"),
        ({"agent_0": [0, 0], "agent_1": [0, 0], "agent_9": [0, 0]}, "agent_9"),
        ({"agent_0": "fast", "agent_1": [0.0, 0.0]}, "agent_0"),
        # arrays of the right shape take the fast path: still checked, still named
        (
            {"agent_0": np.zeros(2), "agent_1": np.array([np.nan, 0], np.float32)},
            "action of agent_1 must be finite, got [nan, 0.0]",
        ),
        ({"agent_0": np.zeros(2, bool), "agent_1": np.zeros(2)}, "real numbers"),
        ({"agent_0": np.zeros(3), "agent_1": np.zeros(2)}, "shape (2,), got (3,)"),
    ],
)
def test_bad_actions_raise_and_leave_state_untouched(bad, needle):
    env, twin = _twin_envs()
    good = {"agent_0": np.array([0.5, -0.2]), "agent_1": np.array([-0.3, 0.9])}
    env.step(good)
    twin.step(good)
    with pytest.raises(ValueError, match=None) as exc:
        env.step(bad)
    assert needle in str(exc.value)
    for _ in range(30):
        o1 = env.step(good)[0]
        o2 = twin.step(good)[0]
        assert all(o1[a].tobytes() == o2[a].tobytes() for a in o1)
    assert env.state().tobytes() == twin.state().tobytes()


def test_step_after_episode_end_raises():
    env = colav_v0.parallel_env(max_cycles=1)
    env.reset(seed=0)
    env.step({a: np.zeros(2) for a in env.agents})
    with pytest.raises(RuntimeError, match="reset"):
        env.step({})


@pytest.mark.parametrize(
    "kwargs, needle",
    [
        ({"scenario": "maze"}, "scenario"),
        ({"dt": 0.3, "substeps": 1}, "k*h"),
        ({"dt": 0.03, "substeps": 7}, "whole number"),
        ({"mu": (50.0, -1.0)}, "mu"),
        ({"R": (5.5,)}, "one value per agent"),
        ({"r": 0.5}, "r_star"),
        ({"bogus": 1}, "bogus"),
    ],
)
def test_bad_config_raises(kwargs, needle):
    with pytest.raises((ValueError, TypeError)) as exc:
        colav_v0.parallel_env(**kwargs)
    assert needle in str(exc.value)


@pytest.mark.parametrize(
    "options, needle",
    [
        ({"q": [[0.0, 0.0], [0.5, 0.0]]}, "r_star"),
        ({"q": [[0.0, 0.0], [9.0, 0.0]], "v": [[10.0, 0.0], [0.0, 0.0]]}, "eta_0"),
        ({"q": [[0.0, np.nan], [9.0, 0.0]]}, "finite"),
        ({"q": [[0.0, 0.0, 0.0], [9.0, 0.0, 0.0]]}, "shape"),
    ],
)
def test_bad_reset_options_raise(options, needle):
    env = colav_v0.parallel_env()
    with pytest.raises(ValueError) as exc:
        env.reset(seed=0, options=options)
    assert needle in str(exc.value)


def test_unknown_reset_option_warns_and_is_ignored():
    env = colav_v0.parallel_env()
    with pytest.warns(UserWarning, match="position"):
        env.reset(seed=0, options={"position": 1})
    s = env.state()
    env.reset(seed=0)
    assert env.state().tobytes() == s.tobytes()


def test_config_overrides_per_agent_pairs():
    env = colav_v0.parallel_env(mu=(40.0, 80.0), eta=(4.0, 8.0), R=(6.0, 7.0))
    assert env.core.k.tolist() == [5.0, 5.0]
    assert env.core.R.tolist() == [6.0, 7.0]
    env2 = colav_v0.parallel_env(mu=(40.0, 80.0))  # k kept from the defaults
    assert env2.core.k.tolist() == [6.25, 6.0]
    assert env2.core.eta.tolist() == [3.2, 80.0 / 2 / 6.0]


# ---------------------------------------------------------------- 3 DOF, rendering
def test_three_dof_runs_and_delta_is_paper_like():
    env = colav_v0.parallel_env(n_dof=3)
    obs, _ = env.reset(seed=0)
    assert obs["agent_0"].shape == (3 * 3 + 3,)
    assert env.state().shape == (18,)
    assert env.delta == pytest.approx((1.5, 1.5))
    for _ in range(20):
        obs, *_ = env.step({a: np.ones(3) for a in env.agents})
    assert env.observation_space("agent_0").contains(obs["agent_0"])


def test_render_rgb_array():
    env = colav_v0.parallel_env(render_mode="rgb_array", scenario="paper")
    env.reset(seed=0)
    first = env.render()
    for _ in range(10):
        env.step({a: np.ones(2) * (1 if a == "agent_0" else -1) for a in env.agents})
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    assert not np.array_equal(first, frame)  # the agents moved


def test_render_without_mode_returns_none():
    env = colav_v0.parallel_env()
    env.reset(seed=0)
    assert env.render() is None


def test_bad_reset_leaves_state_and_stream_untouched():
    env, twin = colav_v0.parallel_env(), colav_v0.parallel_env()
    env.reset(seed=21)
    twin.reset(seed=21)
    with pytest.raises(ValueError, match="r_star"):
        env.reset(options={"q": [[0.0, 0.0], [0.5, 0.0]]})
    assert env.state().tobytes() == twin.state().tobytes()
    env.reset()
    twin.reset()  # the failed reset drew nothing from the stream
    assert env.state().tobytes() == twin.state().tobytes()


def test_reset_infos_are_the_step_writer_s_values_of_the_start():
    """The reset infos come from the step's own writer (colav_env.step.reset_info_rows):
    checked here against their definitions on the start state, with a shield too."""
    from shields import AvoidanceShield

    for env in (colav_v0.parallel_env(), AvoidanceShield(colav_v0.parallel_env())):
        base = env.unwrapped
        for seed in range(3):
            _, infos = env.reset(seed=seed)
            core = base.core
            q, q_meas = core.q[0], core.q_meas[0, :, 0]
            dist = float(np.linalg.norm(q[0] - q[1]))
            for i, a in enumerate(base.possible_agents):
                info = infos[a]
                assert set(info) == set(base.info_keys)
                assert info["distance"] == pytest.approx(dist, rel=1e-15)
                assert info["min_distance"] == pytest.approx(dist, rel=1e-15)
                assert info["measured_distance"] == pytest.approx(
                    float(np.linalg.norm(q[i] - q_meas[i])), rel=1e-15
                )
                assert info["detected"] == float(dist <= core.R[i])
                assert info["collision"] == info["cost"] == info["success"] == 0.0
                assert info["at_goal"] == 0.0 and info["sensing_bound_exceeded"] == 0.0
                ctl = base.core.controller
                for k, red in zip(ctl.info_keys, ctl.reduce, strict=True):
                    assert info[k] == (1.0 if red == REDUCE_MIN else 0.0)  # a min: a flag held


def test_step_infos_are_the_core_s_values_and_a_wrong_shape_reaches_no_kernel():
    """The PettingZoo env reads its per-agent floats from the core's info array in one call
    (colav_env.env.step); they are the info dict's values, keys in the same order, for the
    plain env and behind a controller installed after the env was built."""
    from shields import AvoidanceShield

    for make in (colav_v0.parallel_env, lambda: AvoidanceShield(colav_v0.parallel_env())):
        env, twin = make(), make()
        env.reset(seed=3)
        twin.reset(seed=3)
        core = twin.unwrapped.core
        for t in range(5):
            a = {"agent_0": np.array([0.5, -0.2 * t]), "agent_1": np.array([-0.3, 0.9])}
            infos = env.step(a)[4]
            out = core.step(np.stack([a["agent_0"], a["agent_1"]])[None])
            for i, agent in enumerate(env.possible_agents):
                assert list(infos[agent]) == list(core.info_keys) == list(out.info)
                assert infos[agent] == {k: float(out.info[k][0, i]) for k in out.info}
    with pytest.raises(ValueError, match=r"shape \(B, N, n\) = \(1, 2, 2\), got \(2, 2\)"):
        core.step(np.zeros((2, 2)))
