"""Every front at N > 2: TorchRL (plain and shielded) and its MAPPO script, the BenchMARL
task, RLlib (ParallelPettingZooEnv, train.rllib_ppo, RLlibPolicy) and SuperSuit + SB3 (whose
episode-end flags are checked at N = 2 too).

Tiny budgets: these check that N agents reach each front with the right shapes, groups and
infos, and that one training iteration runs — not that anything learns. The RLlib tests
share the ``"ray"`` xdist group with tests/test_rllib.py (one Ray cluster at a time).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from pettingzoo.utils import BaseParallelWrapper
from torchrl.envs import check_env_specs

import shields
import shields.torchrl
from colav_env import BASE_INFO_KEYS, colav_v0
from colav_env.torchrl import GROUP, info_keys, make_env, rollout_metrics
from shields import SHIELD_INFO_KEYS, AvoidanceShield

N = 3
#: the circle is the N-agent scenario: every pair's straight paths cross at the centre
OPTIONS = {"n_agents": N, "scenario": "circle"}
SHIELD = pytest.mark.parametrize("shield", [False, True], ids=["plain", "shielded"])
OBS_DIM = colav_v0.parallel_env(**OPTIONS).observation_space("agent_0").shape[0]


def names(n: int = N) -> list[str]:
    return [f"agent_{i}" for i in range(n)]


def toward_goal(obs: np.ndarray) -> np.ndarray:
    """Full thrust at each agent's own goal (observation[..., :2] is g_i - q_i)."""
    g = obs[..., :2]
    return (g / np.maximum(np.linalg.norm(g, axis=-1, keepdims=True), 1e-9)).astype(np.float32)


# ------------------------------------------------------------------ TorchRL
@SHIELD
def test_torchrl_env_has_one_group_of_n_agents(shield):
    front = shields.torchrl.make_env if shield else make_env
    env = front(seed=0, max_cycles=15, **OPTIONS)
    check_env_specs(env, seed=0)
    assert env.group_map == {GROUP: names()}
    spec = env.observation_spec
    assert spec[GROUP, "observation"].shape == (N, OBS_DIM)
    assert spec["state"].shape == (6 * N,)
    assert env.full_action_spec[GROUP, "action"].shape == (N, 2)
    assert info_keys(env) == BASE_INFO_KEYS + (SHIELD_INFO_KEYS if shield else ())
    td = env.rollout(30, break_when_any_done=False)  # two truncations inside
    assert td["next", "done"].sum() == 2
    for key in info_keys(env):
        value = td["next", GROUP, "info", key]
        assert value.shape == (30, N) and value.dtype == torch.float32, key
    assert (td["next", GROUP, "info", "distance"] > 0).all()  # real values, not a zero fill
    assert (shields.design_of(env._env) is not None) is shield


def test_shielded_torchrl_rollout_matches_the_pettingzoo_env_at_n_agents():
    env = shields.torchrl.make_env(seed=3, max_cycles=12, **OPTIONS)
    td = env.rollout(12, auto_reset=False, tensordict=env.reset())
    pz = AvoidanceShield(colav_v0.parallel_env(max_cycles=12, **OPTIONS))
    pz.reset(seed=3)  # what the wrapper did at construction
    obs, _ = pz.reset()  # and env.reset() above
    np.testing.assert_allclose(td[GROUP, "observation"][0].numpy(), np.stack(list(obs.values())))
    for t in range(12):
        actions = {a: td[GROUP, "action"][t, i].numpy() for i, a in enumerate(pz.agents)}
        _, rewards, _, _, infos = pz.step(actions)
        got = td["next", GROUP, "info"]
        for i, agent in enumerate(pz.possible_agents):
            for key in ("min_distance", "shield_active", "certified", "cost"):
                assert got[key][t, i].item() == pytest.approx(infos[agent][key], abs=1e-5)
            assert td["next", GROUP, "reward"][t, i, 0].item() == pytest.approx(
                rewards[agent], rel=1e-5, abs=1e-5
            )
        np.testing.assert_allclose(td["next", "state"][t].numpy(), pz.state(), rtol=1e-6)
    assert not pz.agents and td["next", "truncated"][-1].item()


def test_rollout_metrics_count_a_collision_of_any_pair():
    # all N drive straight through the circle's centre: some pair collides, not every agent
    env = make_env(seed=0, max_cycles=200, **OPTIONS)

    def policy(td):
        td.set((GROUP, "action"), torch.as_tensor(toward_goal(td[GROUP, "observation"].numpy())))
        return td

    td = env.rollout(200, policy)
    assert td["next", "terminated"][-1].item()
    m = rollout_metrics(td)
    assert m["episodes"] == 1 and m["collision_rate"] == 1.0
    assert m["min_distance"] <= env._env.unwrapped.config.r_star


def test_torchrl_mappo_trains_at_n_agents(tmp_path):
    from train import torchrl_mappo as tm

    argv = ["--frames", "120", "--frames-per-batch", "60", "--n-envs", "2",
            "--minibatch-size", "60", "--epochs", "1", "--max-cycles", "20", "--hidden", "8",
            "--n-agents", str(N), "--scenario", "circle", "--out", str(tmp_path)]  # fmt: skip
    args = tm.parse_args(argv)
    assert (args.n_agents, args.scenario) == (N, "circle")
    metrics = tm.train(args)
    assert metrics["args"]["n_agents"] == N and metrics["design"]["r"] > 0
    assert [r["frames"] for r in metrics["iterations"]] == [60, 120]
    assert all(np.isfinite(r["loss_critic"]) for r in metrics["iterations"])
    env = shields.torchrl.make_env(seed=0, max_cycles=20, **OPTIONS)
    actor = tm.make_actor(env, hidden=8)
    actor.load_state_dict(torch.load(tmp_path / "policy.pt"))
    with torch.no_grad():
        td = actor(env.reset())
    assert td[GROUP, "action"].shape == (N, 2) and td[GROUP, "action"].abs().max() <= 1
    assert tm.make_critic(env, 8, ippo=False)(td)[GROUP, "state_value"].shape == (N, 1)
    with pytest.raises(ValueError, match="n_agents must be an int >= 2"):
        tm.parse_args(["--n-agents", "1"])
    with pytest.raises(ValueError, match="paper's two-agent example"):
        tm.parse_args(["--n-agents", str(N), "--scenario", "paper"])


# ------------------------------------------------------------------ BenchMARL
@pytest.mark.parametrize("member, shield", [("COLAV", False), ("COLAV_SHIELDED", True)])
def test_benchmarl_task_at_n_agents(member, shield):
    from train.benchmarl_task import ColavTask

    task = getattr(ColavTask, member).get_task({"max_cycles": 20, **OPTIONS})
    env = task.get_env_fun(num_envs=1, continuous_actions=True, seed=0, device="cpu")()
    assert task.group_map(env) == {GROUP: names()}
    assert task.max_steps(env) == 20
    assert task.observation_spec(env)[GROUP, "observation"].shape == (N, OBS_DIM)
    assert task.state_spec(env)["state"].shape == (6 * N,)
    assert task.action_spec(env)[GROUP, "action"].shape == (N, 2)
    assert set(task.info_spec(env)[GROUP, "info"].keys()) == set(info_keys(env))
    assert (shields.design_of(env._env) is not None) is shield
    logged = task.log_info(env.rollout(20, break_when_any_done=False))
    assert logged["collection/colav/episodes"] == 1.0


def test_benchmarl_experiment_runs_at_n_agents(tmp_path):
    from train.benchmarl_task import Args, parse_args, run

    args = parse_args(["--n-agents", str(N), "--scenario", "circle"])
    assert (args.n_agents, args.scenario) == (N, "circle")
    exp = run(
        Args(out=str(tmp_path), algorithm="mappo", shield=True, frames=40, frames_per_batch=40,
             n_envs=2, minibatch_size=20, minibatch_iters=1, max_cycles=20,
             evaluation_episodes=0, n_agents=N, scenario="circle")
    )  # fmt: skip
    assert exp.total_frames == 40 and exp.n_iters_performed == 1
    assert exp.task.config["n_agents"] == N and exp.group_map == {GROUP: names()}
    with pytest.raises(ValueError, match="paper's two-agent example"):
        run(Args(out=str(tmp_path), n_agents=N, scenario="paper"))


# ------------------------------------------------------------------ RLlib
@pytest.mark.xdist_group("ray")
@SHIELD
def test_rllib_env_at_n_agents(shield):
    pytest.importorskip("ray.rllib")
    from train import rllib_ppo

    env = rllib_ppo.make_env({"shield": shield, "max_cycles": 5, **OPTIONS})
    assert sorted(env.possible_agents) == names()
    assert (shields.design_of(env.par_env) is not None) is shield
    obs, infos = env.reset(seed=0)
    assert set(obs) == set(names()) and obs["agent_0"].shape == (OBS_DIM,)
    for _ in range(5):
        obs, rew, term, trunc, infos = env.step(
            {a: env.action_space[a].sample() for a in env.agents}
        )
        assert set(rew) == set(infos) == set(names())
    assert trunc["__all__"] and not term["__all__"]
    env.close()


@pytest.mark.xdist_group("ray")
def test_rllib_ppo_trains_and_acts_at_n_agents(tmp_path):
    ray = pytest.importorskip("ray")
    pytest.importorskip("ray.rllib")
    from train import rllib_ppo

    out = tmp_path / "run"
    argv = ["--iterations", "1", "--train-batch-size", "100", "--minibatch-size", "100",
            "--num-epochs", "1", "--max-cycles", "20", "--hidden", "8", "--num-cpus", "2",
            "--num-env-runners", "0", "--n-agents", str(N), "--scenario", "circle",
            "--out", str(out)]  # fmt: skip
    assert rllib_ppo.main(argv) == 0
    assert not ray.is_initialized()
    (row,) = json.loads((out / "metrics.json").read_text())
    assert row["agent_steps"] == N * row["env_steps"]  # every agent acts every step
    assert row["episodes"] >= 1 and 0.0 <= row["collision_rate"] <= 1.0
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["args"]["n_agents"] == N and cfg["design"] is not None
    policy = rllib_ppo.RLlibPolicy(out / "checkpoint")  # N read from config.json
    assert policy.n_agents == N and sorted(policy.filters) == names()
    obs, _ = colav_v0.parallel_env(**OPTIONS).reset(seed=0)
    o = np.stack([obs[a] for a in names()])
    act = policy(o)
    assert act.shape == (N, 2) and np.all(np.abs(act) <= 1)
    np.testing.assert_array_equal(policy(np.stack([o, o]))[0], act)
    with pytest.raises(ValueError, match=f"trained with {N} agents"):
        policy(o[:2])  # per-agent filters: another N is refused, not guessed
    with pytest.raises(ValueError, match="n_agents must be an int >= 2"):
        rllib_ppo.parse_args(["--n-agents", "1"])


# ------------------------------------------------------------------ SuperSuit + SB3
def _supersuit(env, copies: int):
    import supersuit as ss

    from colav_env.vec_env import MarkTruncations

    venv = ss.concat_vec_envs_v1(
        ss.pettingzoo_env_to_vec_env_v1(env), copies, num_cpus=0, base_class="stable_baselines3"
    )
    return MarkTruncations(venv)


def test_supersuit_sb3_trains_at_n_agents():
    from stable_baselines3 import PPO

    venv = _supersuit(AvoidanceShield(colav_v0.parallel_env(max_cycles=8, **OPTIONS)), 2)
    assert venv.num_envs == 2 * N  # slot c*N + i is agent_i of copy c
    assert venv.observation_space.shape == (OBS_DIM,)
    obs = venv.reset()
    assert obs.shape == (2 * N, OBS_DIM)
    for t in range(8):
        obs, _, dones, infos = venv.step(np.zeros((2 * N, 2), np.float32))
        assert dones.all() if t == 7 else not dones.any()  # max_cycles = 8
    assert all(info["TimeLimit.truncated"] and "terminal_observation" in info for info in infos)
    assert all("shield_active" in info for info in infos)
    model = PPO("MlpPolicy", venv, n_steps=16, batch_size=64, n_epochs=1, device="cpu")
    model.learn(128)
    assert model.num_timesteps >= 128


class _Recorder(BaseParallelWrapper):
    """The PettingZoo env under SuperSuit, reset to fixed ``options`` if given, keeping its
    last step's terminations, truncations and infos: the ground truth that SuperSuit's
    auto-reset overwrites in the infos it returns."""

    def __init__(self, env, options: dict | None = None) -> None:
        super().__init__(env)
        self.options = options
        self.last: tuple[dict, dict, dict] | None = None

    def reset(self, seed=None, options=None):
        return self.env.reset(seed=seed, options=self.options or options)

    def step(self, actions):
        out = self.env.step(actions)
        self.last = out[2:]
        return out


@pytest.mark.parametrize("n", [2, N], ids=["N=2", f"N={N}"])
@pytest.mark.parametrize("end", ["collision", "success", "time_limit"])
def test_supersuit_collision_and_success_are_terminations_max_cycles_a_truncation(n, end):
    """Through SuperSuit + MarkTruncations, SB3's ``TimeLimit.truncated`` at an episode end
    is the PettingZoo env's ``truncation and not termination`` of the terminal step, slot by
    slot: False at a collision or a success (not bootstrapped), True at max_cycles."""
    goal = [[10.0 * i, 0.0] for i in range(n)]
    options = {"q": goal, "goal": goal} if end == "success" else None  # start at rest on goal
    max_cycles = 8 if end == "time_limit" else 200
    env = colav_v0.parallel_env(max_cycles=max_cycles, n_agents=n, scenario="circle")
    venv = _supersuit(_Recorder(env, options), 2)  # slot c*n + i is agent_i of copy c
    obs = venv.reset()
    for t in range(max_cycles):  # noqa: B007 (t read after the loop)
        # toward the goals goes through the centre of the circle: a collision
        act = toward_goal(obs) if end == "collision" else np.zeros((2 * n, 2), np.float32)
        obs, _, dones, infos = venv.step(act)
        if dones.any():
            break
    # the setup, not the guarded behaviour: each copy ended as `end` says, on this step
    copies = [c.par_env for c in venv.venv.venv.vec_envs]
    agents = names(n)
    for c in copies:
        term, trunc, info = c.last
        ended = {
            "collision": all(term.values()) and any(info[a]["collision"] == 1 for a in agents),
            "success": all(term.values()) and all(info[a]["success"] == 1 for a in agents),
            "time_limit": all(trunc.values()) and t == max_cycles - 1,
        }
        if not (dones.all() and ended[end] and ended == {k: k == end for k in ended}):
            raise RuntimeError(f"expected a {end} end, got dones {dones} at {t}: {c.last}")
    expected = [c.last[1][a] and not c.last[0][a] for c in copies for a in agents]
    assert [info["TimeLimit.truncated"] for info in infos] == expected
    assert expected == [end == "time_limit"] * (2 * n)
    assert all("terminal_observation" in info for info in infos)  # what SB3 bootstraps from
    assert dones.dtype == bool  # as SB3's own VecEnvs return them
