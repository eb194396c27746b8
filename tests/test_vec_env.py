"""The SB3 VecEnv over the batched core: equality with the PettingZoo env, auto-reset,
truncation flags, seeding, the shielded VecEnv of shields, and the SuperSuit path."""

from __future__ import annotations

import numpy as np
import pytest

import shields
from colav_env import BASE_INFO_KEYS, colav_v0, make_vec_env
from colav_env.sensing import Exact
from shields import SHIELD_INFO_KEYS, AvoidanceShield, InfeasibleDesignError, design_for


def pz_env(shield: bool, **kw):
    env = colav_v0.parallel_env(**kw)
    return AvoidanceShield(env) if shield else env


def vec_env(shield: bool, n_scenes: int, **kw):
    """The plain VecEnv of colav_env, or the shielded one of shields."""
    return shields.make_vec_env(n_scenes, **kw) if shield else make_vec_env(n_scenes, **kw)


@pytest.mark.parametrize("shield", [False, True])
def test_scene_b_replays_the_pettingzoo_env_seeded_seed_plus_b(shield):
    kw = {"max_cycles": 40}
    venv = vec_env(shield, 3, seed=100, **kw)
    obs = venv.reset()
    b = 2
    env = pz_env(shield, **kw)
    o, _ = env.reset(seed=100 + b)
    rng = np.random.default_rng(0)
    episodes_ended = 0
    for _ in range(100):  # spans two auto-resets (max_cycles = 40)
        for i, agent in enumerate(env.possible_agents):
            assert obs[2 * b + i].tobytes() == o[agent].tobytes()
        acts = rng.uniform(-1, 1, (venv.num_envs, 2)).astype(np.float32)
        obs, rew, dones, infos = venv.step(acts)
        o, r, te, tr, inf = env.step({a: acts[2 * b + i] for i, a in enumerate(env.agents)})
        for i, agent in enumerate(env.possible_agents):
            assert rew[2 * b + i] == np.float32(r[agent])
            assert infos[2 * b + i]["min_distance"] == inf[agent]["min_distance"]
        if te["agent_0"] or tr["agent_0"]:
            assert dones[2 * b] and dones[2 * b + 1]
            for i, agent in enumerate(env.possible_agents):
                term_obs = infos[2 * b + i]["terminal_observation"]
                assert term_obs.tobytes() == o[agent].tobytes()
                assert infos[2 * b + i]["TimeLimit.truncated"] == tr[agent]
            o, _ = env.reset()  # no new seed: the scene's stream continues, as in the VecEnv
            episodes_ended += 1
        else:
            assert not dones[2 * b]
    assert episodes_ended >= 2


def test_truncation_and_termination_flags():
    venv = make_vec_env(2, seed=0, max_cycles=5, sensing=(Exact(), Exact()))
    venv.reset()
    for _ in range(4):
        _, _, dones, _ = venv.step(np.zeros((4, 2), np.float32))
        assert not dones.any()
    _, _, dones, infos = venv.step(np.zeros((4, 2), np.float32))
    assert dones.all()
    assert all(info["TimeLimit.truncated"] is True for info in infos)
    assert all(info["episode_length"] == 5 for info in infos)
    # a head-on collision is a termination, not a truncation
    venv = make_vec_env(1, seed=0, max_cycles=300, sensing=(Exact(), Exact()))
    venv.reset()
    venv.core.reset_scenes([0], {"q": [[-5.0, 0.0], [5.0, 0.0]], "goal": [[5, 0], [-5, 0]]})
    push = np.array([[1.0, 0.0], [-1.0, 0.0]], np.float32)
    for _ in range(300):
        _, _, dones, infos = venv.step(push)
        if dones[0]:
            break
    assert infos[0]["collision"] == 1.0 and infos[0]["TimeLimit.truncated"] is False


@pytest.mark.parametrize("shield", [False, True])
def test_info_keys_identical_at_reset_and_step(shield):
    venv = vec_env(shield, 2, seed=0)
    assert venv.info_keys == BASE_INFO_KEYS + (SHIELD_INFO_KEYS if shield else ())
    venv.reset()
    keys = set(venv.reset_infos[0])
    assert keys == set(venv.info_keys)
    assert (set(SHIELD_INFO_KEYS) <= keys) is shield
    _, _, _, infos = venv.step(np.zeros((4, 2), np.float32))
    assert set(infos[0]) == keys


@pytest.mark.parametrize("moved", [{"shield": True}, {"shielded": None}, {"strict": False}])
def test_plain_make_vec_env_refuses_the_shield_options_naming_shields(moved):
    """colav_env never imports shields: the shielded VecEnv is shields.make_vec_env."""
    (name,) = moved
    with pytest.raises(TypeError, match=rf"{name}=.*shields\.make_vec_env"):
        make_vec_env(2, seed=0, **moved)


def test_design_of_the_shielded_vec_env():
    """shields.design_of replaces the VecEnv's old ``.design`` attribute."""
    plain = make_vec_env(2, seed=0)
    assert shields.design_of(plain) is None
    assert not hasattr(plain, "design")
    venv = shields.make_vec_env(2, seed=0)
    d = shields.design_of(venv)
    assert d == design_for(venv.config)
    assert venv.core.r == d.r and venv.core.start_clearance == max(d.r_bar)
    assert not hasattr(venv, "design")
    # a given design is the one that runs
    other = design_for(venv.config, speed_margin=0.05)
    assert other != d
    assert shields.design_of(shields.make_vec_env(2, other, seed=0)) is other
    assert shields.design_of(shields.make_vec_env(2, design=other, seed=0)) is other


def test_shielded_names_the_agents_that_apply_the_law():
    """shielded= names agents (None: all); only agent_1 shielded leaves agent_0's control
    its damped objective, while agent_1 avoids."""
    kw = {"seed": 0, "scenario": "paper", "max_cycles": 200, "sensing": (Exact(), Exact())}
    with pytest.raises(InfeasibleDesignError, match="Remark 4.2"):
        shields.make_vec_env(1, shielded=("agent_1",), **kw)  # strict: outside the theorem
    with pytest.raises(TypeError, match="agent names"):
        shields.make_vec_env(1, shielded=(False, True), strict=False, **kw)  # old bool tuples
    with pytest.raises(ValueError, match="unknown agents"):
        shields.make_vec_env(1, shielded=("agent_2",), strict=False, **kw)
    with pytest.warns(UserWarning, match="Remark 4.2"):
        one = shields.make_vec_env(1, shielded=("agent_1",), strict=False, **kw)
    both = shields.make_vec_env(1, **kw)
    push = np.full((2, 2), np.sqrt(0.5), np.float32) * [[1], [-1]]  # head-on, full authority
    active = {}
    for name, venv in (("one", one), ("both", both)):
        venv.reset()  # the paper's start: (-8, -8) and (8, 8), goals swapped
        active[name] = np.zeros(2)
        for _ in range(200):
            _, _, dones, infos = venv.step(push)
            active[name] += [infos[0]["shield_active"], infos[1]["shield_active"]]
            if dones[0]:
                break
    assert active["one"][0] == 0.0 and active["one"][1] > 0.0
    assert (active["both"] > 0.0).all()


def test_bad_actions_name_the_slot():
    venv = make_vec_env(2, seed=0)
    venv.reset()
    a = np.zeros((4, 2), np.float32)
    a[3, 1] = np.nan
    with pytest.raises(ValueError, match="slot 3 .scene 1, agent_1"):
        venv.step(a)
    with pytest.raises(ValueError, match="shape"):
        venv.step(np.zeros((3, 2), np.float32))


def test_seed_is_reproducible_and_reseeds_only_at_reset():
    v1, v2 = make_vec_env(2, seed=5), make_vec_env(2, seed=5)
    assert v1.reset().tobytes() == v2.reset().tobytes()
    v3 = make_vec_env(2, seed=6)
    assert v3.reset().tobytes() != v1.reset().tobytes()


def test_ppo_seed_is_reproducible():
    from stable_baselines3 import PPO

    params = []
    for _ in range(2):
        venv = shields.make_vec_env(2, max_cycles=30)
        model = PPO("MlpPolicy", venv, n_steps=64, batch_size=64, n_epochs=2, seed=3, device="cpu")
        model.learn(256)
        params.append(
            np.concatenate([p.detach().numpy().ravel() for p in model.policy.parameters()])
        )
    np.testing.assert_array_equal(params[0], params[1])


def test_supersuit_path_with_truncation_fix():
    import supersuit as ss
    from stable_baselines3 import PPO

    from colav_env.vec_env import MarkTruncations

    env = AvoidanceShield(colav_v0.parallel_env(max_cycles=8))
    venv = ss.concat_vec_envs_v1(
        ss.pettingzoo_env_to_vec_env_v1(env), 2, num_cpus=0, base_class="stable_baselines3"
    )
    venv = MarkTruncations(venv)
    venv.reset()
    for _ in range(8):
        _, _, dones, infos = venv.step(np.zeros((venv.num_envs, 2), np.float32))
    assert dones.all()
    assert all(info["TimeLimit.truncated"] for info in infos)
    assert all("terminal_observation" in info for info in infos)
    model = PPO("MlpPolicy", venv, n_steps=32, batch_size=64, n_epochs=1, device="cpu")
    model.learn(128)
    assert model.num_timesteps >= 128


def test_mark_truncations_wraps_only_supersuits_sb3_vec_env():
    """It reads the terminations and truncations under SuperSuit's SB3VecEnvWrapper; on any
    other VecEnv (here: one SB3 wrapper in between) it would have none to read: refused."""
    import supersuit as ss
    from stable_baselines3.common.vec_env import VecMonitor

    from colav_env.vec_env import MarkTruncations

    venv = ss.concat_vec_envs_v1(
        ss.pettingzoo_env_to_vec_env_v1(colav_v0.parallel_env()),
        1,
        num_cpus=0,
        base_class="stable_baselines3",
    )
    MarkTruncations(venv)
    with pytest.raises(TypeError, match="got VecMonitor: apply MarkTruncations first"):
        MarkTruncations(VecMonitor(venv))
    with pytest.raises(TypeError, match="got ColavVecEnv"):
        MarkTruncations(make_vec_env(1))


# ------------------------------------------------------------------ N agents
@pytest.mark.parametrize("shield", [False, True])
@pytest.mark.parametrize("scenario", ["circle", "random"])
def test_n_agent_scene_b_replays_the_pettingzoo_env(shield, scenario):
    """Slot N*b + i is agent_i of scene b, which replays parallel_env(n_agents=N) seeded
    seed + b, auto-resets included."""
    N, b, kw = 3, 1, {"max_cycles": 30, "n_agents": 3, "scenario": scenario}
    venv = vec_env(shield, 2, seed=50, **kw)
    assert venv.num_envs == 2 * N and venv.n_agents == N
    obs = venv.reset()
    env = pz_env(shield, **kw)
    o, _ = env.reset(seed=50 + b)
    rng = np.random.default_rng(1)
    ended = 0
    for _ in range(70):  # spans two auto-resets
        for i, agent in enumerate(env.possible_agents):
            assert obs[N * b + i].tobytes() == o[agent].tobytes()
        acts = rng.uniform(-1, 1, (venv.num_envs, 2)).astype(np.float32)
        obs, rew, dones, infos = venv.step(acts)
        o, r, te, tr, inf = env.step({a: acts[N * b + i] for i, a in enumerate(env.agents)})
        for i, agent in enumerate(env.possible_agents):
            assert rew[N * b + i] == np.float32(r[agent])
            for key in venv.info_keys:
                assert infos[N * b + i][key] == inf[agent][key], key
        done = te["agent_0"] or tr["agent_0"]
        assert (dones[N * b : N * (b + 1)] == done).all()
        if done:
            for i, agent in enumerate(env.possible_agents):
                assert infos[N * b + i]["terminal_observation"].tobytes() == o[agent].tobytes()
                assert infos[N * b + i]["TimeLimit.truncated"] == tr[agent]
            o, _ = env.reset()
            ended += 1
    assert ended >= 2


def test_n_agent_collision_ends_the_scene_for_every_slot():
    """A collision of one pair terminates all N agents of its scene (a termination, not a
    truncation, for every slot), and only that scene."""
    venv = make_vec_env(2, seed=0, max_cycles=300, n_agents=3, scenario="circle")
    venv.reset()
    q = [[-5.0, 0.0], [5.0, 0.0], [0.0, 30.0]]  # agents 0 and 1 head-on, agent 2 far away
    venv.core.reset_scenes([0], {"q": q, "goal": [[5, 0], [-5, 0], [0, 40]]})
    push = np.zeros((6, 2), np.float32)
    push[0], push[1] = [1.0, 0.0], [-1.0, 0.0]
    for _ in range(300):
        _, _, dones, infos = venv.step(push)
        if dones[:3].any():
            break
    assert dones[:3].all() and not dones[3:].any()
    assert [infos[i]["collision"] for i in range(3)] == [1.0, 1.0, 0.0]
    assert not any(infos[i]["TimeLimit.truncated"] for i in range(3))
