"""The single-agent Gymnasium front: Gymnasium's checker, registration, determinism, equality
with the shielded PettingZoo env, the scripted partner, the shield's guarantee against an
aggressive learner, bad actions, rendering and an SB3 smoke run."""

from __future__ import annotations

import importlib
import subprocess
import sys
import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import colav_env
import shields
from colav_env import BASE_INFO_KEYS, colav_v0
from colav_env.config import make_config
from colav_env.sensing import Exact
from shields import SHIELD_INFO_KEYS, AvoidanceShield, InfeasibleDesignError, design_for
from shields.single import GYMNASIUM_ID, ColavSingleEnv, register_gymnasium
from train.policies import aggressive_policy, goal_policy

register_gymnasium()  # idempotent; shields/__init__.py calls it on import as well


def snapshot(env: ColavSingleEnv) -> tuple:
    c = env.core
    return (
        c.q.tobytes(),
        c.v.tobytes(),
        c.goal.tobytes(),
        c.hist.tobytes(),
        c.ptr,
        c.q_meas.tobytes(),
        c.t.tobytes(),
        c.min_dist.tobytes(),
    )


# ---------------------------------------------------------------------- API conformance
@pytest.mark.parametrize("kwargs", [{}, {"learner": 1}, {"scenario": "paper", "n_dof": 3}])
def test_check_env_passes_without_warnings(kwargs):
    env = gymnasium.make(GYMNASIUM_ID, **kwargs)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # any avoidable checker warning fails the test
        check_env(env.unwrapped)
    env.close()


def test_make_after_import_shields_alone():
    code = (
        "import gymnasium, shields\n"
        f"env = gymnasium.make({GYMNASIUM_ID!r})\n"
        "obs, info = env.reset(seed=0)\n"
        "print(type(env.unwrapped).__module__, type(env.unwrapped).__name__, obs.shape)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["shields.single", "ColavSingleEnv", "(9,)"]
    assert gymnasium.spec(GYMNASIUM_ID).entry_point == "shields.single:ColavSingleEnv"
    assert shields.ColavSingleEnv is ColavSingleEnv


def test_the_old_colav_env_single_names_raise_naming_the_new_ones():
    """The single-agent env moved to shields.single (colav_env never imports shields)."""
    code = (
        "import sys\n"
        "try:\n"
        "    import colav_env.single\n"
        "except ImportError as exc:\n"
        "    print(exc)\n"
        "print('shields' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "shields.single" in out.stdout
    assert out.stdout.split()[-1] == "False"  # importing colav_env did not import shields
    with pytest.raises(ImportError, match=r"shields\.single"):
        importlib.import_module("colav_env.single")
    with pytest.raises(AttributeError, match=r"shields\.ColavSingleEnv"):
        colav_env.ColavSingleEnv  # noqa: B018
    with pytest.raises(AttributeError, match=r"shields\.register_gymnasium"):
        colav_env.register_gymnasium  # noqa: B018
    with pytest.raises(AttributeError, match=r"shields\.SHIELD_INFO_KEYS"):
        colav_env.SHIELD_INFO_KEYS  # noqa: B018


def test_make_passes_options_and_the_env_truncates_itself():
    env = gymnasium.make(GYMNASIUM_ID, max_cycles=7, sensing=(Exact(), Exact()))
    assert env.spec.max_episode_steps is None  # no TimeLimit: max_cycles is the limit
    assert env.unwrapped.config.max_cycles == 7
    env.reset(seed=3)
    for t in range(7):
        _, _, terminated, truncated, _ = env.step(np.zeros(2, np.float32))
        assert not terminated
        assert truncated == (t == 6)
    with pytest.raises(RuntimeError, match="reset"):
        env.unwrapped.step(np.zeros(2, np.float32))
    with pytest.raises(TypeError, match="unknown colav option"):
        gymnasium.make(GYMNASIUM_ID, max_cycle=7)


def test_spaces_and_info_keys_are_the_parallel_envs():
    env = ColavSingleEnv(learner=1)
    pz = colav_v0.parallel_env()
    for name in ("low", "high", "shape", "dtype"):
        assert np.array_equal(
            getattr(env.observation_space, name), getattr(pz.observation_space("agent_1"), name)
        )
    assert env.action_space == pz.action_space("agent_1")
    obs, info = env.reset(seed=0)
    assert obs[-2:].tolist() == [0.0, 1.0]  # the one-hot names the learner
    assert tuple(info) == BASE_INFO_KEYS + SHIELD_INFO_KEYS
    _, _, _, _, info = env.step(env.action_space.sample())
    assert tuple(info) == BASE_INFO_KEYS + SHIELD_INFO_KEYS


def test_constructor_checks():
    with pytest.raises(ValueError, match="learner must be 0 or 1"):
        ColavSingleEnv(learner=2)
    with pytest.raises(ValueError, match="learner must be 0 or 1"):
        ColavSingleEnv(learner=True)
    with pytest.raises(ValueError, match="render_mode"):
        ColavSingleEnv(render_mode="human")
    with pytest.raises(ValueError, match="partner_kp"):
        ColavSingleEnv(partner_policy=goal_policy, partner_kp=4.0)
    with pytest.raises(ValueError, match="partner_kp"):
        ColavSingleEnv(partner_kp=-1.0)
    with pytest.raises(ValueError, match="agent_1 always runs the avoidance law"):
        ColavSingleEnv(shielded=("agent_0",))  # the partner left out
    with pytest.raises(ValueError, match="shielded must be a sequence of names"):
        ColavSingleEnv(shielded=("agent_2", "agent_1"))
    with pytest.raises(ValueError, match="shielded must be a sequence of names"):
        ColavSingleEnv(shielded="agent_1")


def test_shield_learner_is_now_shielded():
    with pytest.raises(TypeError, match=r"shielded=\('agent_1',\)"):
        ColavSingleEnv(shield_learner=False)
    assert ColavSingleEnv().shield_learner is True
    assert ColavSingleEnv(shielded=("agent_0", "agent_1")).shield_learner is True
    with pytest.warns(UserWarning, match="Remark 4.2"):
        env = ColavSingleEnv(learner=1, shielded=("agent_0",))
    assert env.shield_learner is False


# ---------------------------------------------------------------------- determinism
def run(env: ColavSingleEnv, seed: int, steps: int) -> list:
    """``steps`` random learner actions (from their own seeded stream), across episodes."""
    rng = np.random.default_rng(1000 + seed)
    obs, info = env.reset(seed=seed)
    log = [(obs.tobytes(), info)]
    for _ in range(steps):
        action = rng.uniform(-1, 1, 2).astype(np.float32)
        obs, reward, terminated, truncated, info = env.step(action)
        log.append((obs.tobytes(), reward, terminated, truncated, info))
        if terminated or truncated:
            obs, info = env.reset()  # unseeded: the stream continues
            log.append((obs.tobytes(), info))
    return log


def test_same_seed_same_trajectory_bit_for_bit():
    kw = {"max_cycles": 120}  # >= 300 steps span several episodes and unseeded resets
    a = run(ColavSingleEnv(**kw), seed=7, steps=320)
    b = run(ColavSingleEnv(**kw), seed=7, steps=320)
    assert len(a) > 322  # at least two resets happened
    assert a == b  # bytes of every observation, exact floats of rewards and infos
    assert run(ColavSingleEnv(**kw), seed=8, steps=5) != a[:6]


@pytest.mark.parametrize("learner", [0, 1])
def test_replays_the_shielded_parallel_env_with_goal_policy_partner(learner):
    """A thin front: the shielded PettingZoo env, seeded alike, with train.policies'
    goal_policy for the partner, gives the same trajectory bit for bit."""
    env = ColavSingleEnv(learner=learner)
    pz = AvoidanceShield(colav_v0.parallel_env())
    me, other = f"agent_{learner}", f"agent_{1 - learner}"
    rng = np.random.default_rng(0)
    obs, info = env.reset(seed=11)
    pz_obs, pz_infos = pz.reset(seed=11)
    for _ in range(300):
        assert obs.tobytes() == pz_obs[me].tobytes()
        assert info == pz_infos[me]
        action = rng.uniform(-1, 1, 2).astype(np.float32)
        partner_action = goal_policy(pz_obs[other])
        assert partner_action.tobytes() == env.partner_policy(pz_obs[other]).tobytes()
        obs, reward, terminated, truncated, info = env.step(action)
        pz_obs, rew, terms, truncs, pz_infos = pz.step({me: action, other: partner_action})
        assert (reward, terminated, truncated) == (rew[me], terms[me], truncs[me])
        if terminated or truncated:
            obs, info = env.reset()
            pz_obs, pz_infos = pz.reset()


# ---------------------------------------------------------------------- the partner
@pytest.mark.parametrize("learner", [0, 1])
def test_scripted_partner_reaches_its_goal(learner):
    """The learner stays put at its own goal, far from the partner's path; the episode
    ends in success only when the partner is at its goal too."""
    env = ColavSingleEnv(learner=learner, sensing=(Exact(), Exact()))
    q = np.zeros((2, 2))
    goal = np.zeros((2, 2))
    q[learner] = goal[learner] = (0.0, 20.0)  # never within R = 5.5 m of the partner
    q[1 - learner], goal[1 - learner] = (-8.0, 0.0), (8.0, 0.0)
    env.reset(seed=0, options={"q": q, "goal": goal})
    for _ in range(200):
        _, _, terminated, truncated, info = env.step(np.zeros(2, np.float32))
        assert info["detected"] == 0.0
        if terminated or truncated:
            break
    assert terminated and info["success"] == 1.0
    assert np.linalg.norm(env.core.q[0, 1 - learner] - goal[1 - learner]) <= 0.5
    assert np.array_equal(env.core.q[0, learner], q[learner])  # the learner did not move


def test_partner_policy_and_kp_are_used():
    still = ColavSingleEnv(partner_policy=lambda obs: np.zeros(2))
    still.reset(seed=0)
    q0 = still.core.q[0, 1].copy()
    still.step(np.zeros(2, np.float32))
    assert np.array_equal(still.core.q[0, 1], q0)
    slow, fast = ColavSingleEnv(partner_kp=0.5), ColavSingleEnv()
    fast.reset(seed=0)
    obs = fast.core.observations()[0, 1]
    assert np.linalg.norm(slow.partner_policy(obs)) < np.linalg.norm(fast.partner_policy(obs))


# ---------------------------------------------------------------------- the guarantee
def aggressive_episode(env: ColavSingleEnv, seed: int) -> tuple[float, float, float]:
    """Learner straight at the measured partner at full authority once detected."""
    obs, _ = env.reset(seed=seed)
    conflict = collision = 0.0
    while True:
        obs, _, terminated, truncated, info = env.step(aggressive_policy(obs))
        conflict = max(conflict, info["in_conflict"])
        collision = max(collision, info["collision"])
        if terminated or truncated:
            return info["min_distance"], collision, conflict


@pytest.mark.parametrize("learner", [0, 1])
def test_aggressive_learner_cannot_collide_when_both_are_shielded(learner):
    env = ColavSingleEnv(learner=learner)
    for seed in range(4):
        min_dist, collision, conflict = aggressive_episode(env, seed)
        assert collision == 0.0
        assert min_dist > env.design.r  # Theorem 4.1: ||q_1 - q_2|| > r for all t
        assert conflict == 1.0  # the learner did get inside its conflict region


def test_unshielded_learner_warns_and_can_violate_the_region():
    """Remark 4.2: the shielded partner alone does not keep out a faster pursuer — the
    guarantee above comes from shielding both."""
    with pytest.warns(UserWarning, match="Remark 4.2"):
        env = ColavSingleEnv(learner=1, shielded=("agent_0",))  # agent_1 is the faster
    min_dists = [aggressive_episode(env, seed)[0] for seed in range(3)]
    assert min(min_dists) <= env.design.r


def test_strict_still_raises_other_hypotheses_with_an_unshielded_learner():
    exact = design_for(make_config(sensing=(Exact(), Exact())))  # designed for Delta = 0
    with pytest.raises(InfeasibleDesignError, match="Delta_0"):
        ColavSingleEnv(shielded=("agent_1",), design=exact)


# ---------------------------------------------------------------------- bad actions
@pytest.mark.parametrize(
    "action, shown",
    [
        (np.array([np.nan, 0.0]), "nan"),
        ([0.0, np.inf], "inf"),
        (np.zeros(3), "(3,)"),
        ("ab", "'ab'"),
        (None, "must be real numbers (int or float), got None"),
    ],
)
def test_bad_action_raises_naming_the_value_and_leaves_the_state(action, shown):
    env, ref = ColavSingleEnv(), ColavSingleEnv()
    for e in (env, ref):
        e.reset(seed=0)
        e.step(np.ones(2, np.float32))
    before = snapshot(env)
    with pytest.raises(ValueError, match="agent_0") as err:
        env.step(action)
    assert shown in str(err.value)
    assert snapshot(env) == before
    for _ in range(3):  # nothing drawn either: the run goes on as if the call never happened
        a = env.step(np.zeros(2, np.float32))
        b = ref.step(np.zeros(2, np.float32))
        assert a[0].tobytes() == b[0].tobytes() and a[1:] == b[1:]


def test_bad_partner_action_raises_and_leaves_the_state():
    env = ColavSingleEnv(partner_policy=lambda obs: np.array([0.0, np.nan]))
    env.reset(seed=0)
    before = snapshot(env)
    with pytest.raises(ValueError, match="partner_policy.*agent_1.*nan"):
        env.step(np.zeros(2, np.float32))
    assert snapshot(env) == before


def test_step_before_reset_raises():
    with pytest.raises(RuntimeError, match="reset"):
        ColavSingleEnv().step(np.zeros(2, np.float32))


# ---------------------------------------------------------------------- rendering
def test_render_rgb_array_and_none():
    env = ColavSingleEnv(render_mode="rgb_array", scenario="paper")
    env.reset(seed=0)
    env.step(np.zeros(2, np.float32))
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    assert frame.std() > 0
    plain = ColavSingleEnv()
    plain.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert plain.render() is None


# ---------------------------------------------------------------------- end to end
def test_sb3_ppo_smoke():
    sb3 = pytest.importorskip("stable_baselines3")
    env = gymnasium.make(GYMNASIUM_ID, max_cycles=50)
    model = sb3.PPO("MlpPolicy", env, n_steps=128, batch_size=64, n_epochs=2, seed=0, device="cpu")
    model.learn(256)
    action, _ = model.predict(env.reset(seed=0)[0], deterministic=True)
    assert env.action_space.contains(action)


def test_render_fps_is_one_over_dt_per_instance():
    """Videos (RecordVideo reads metadata["render_fps"]) play in real time at any dt."""
    slow = ColavSingleEnv(render_mode="rgb_array", dt=0.1)
    assert slow.metadata["render_fps"] == pytest.approx(10.0)
    assert ColavSingleEnv().metadata["render_fps"] == pytest.approx(20.0)  # dt = 0.05 s
    assert ColavSingleEnv.metadata["render_fps"] == 20  # the class default is not mutated
    wrapped = gymnasium.make(GYMNASIUM_ID, render_mode="rgb_array", dt=0.1)
    assert wrapped.metadata["render_fps"] == pytest.approx(10.0)
