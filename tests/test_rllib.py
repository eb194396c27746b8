"""RLlib on Ray: ParallelPettingZooEnv over colav (constructor reset, spaces, episode end,
render), and train.rllib_ppo end to end on a local loopback cluster and on a running one
joined with --address; one shared policy, metrics JSON, a checkpoint that acts."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

ray = pytest.importorskip("ray")
pytest.importorskip("ray.rllib")

from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv  # noqa: E402

from colav_env import colav_v0  # noqa: E402
from colav_env.config import make_config  # noqa: E402
from shields import AvoidanceShield, design_of  # noqa: E402
from tests.test_distributed import HEAD_RESOURCE, ray_head_on_loopback  # noqa: E402
from train import evaluate as ev  # noqa: E402
from train import rllib_ppo  # noqa: E402

# Ray clusters share ~/.ray (auth token, sessions): run every Ray test on one xdist worker
pytestmark = pytest.mark.xdist_group("ray")

#: the smallest run that still finishes episodes: 2 iterations of 200 env steps, 40-step
#: episodes, one SGD pass
TINY = [
    "--iterations", "2", "--train-batch-size", "200", "--minibatch-size", "100",
    "--num-epochs", "1", "--max-cycles", "40", "--hidden", "16", "--num-cpus", "2",
]  # fmt: skip


def _env(shield: bool, **options):
    env = colav_v0.parallel_env(render_mode="rgb_array", **options)
    return AvoidanceShield(env) if shield else env


@pytest.mark.parametrize("shield", [True, False])
def test_parallel_pettingzoo_env_wraps_colav(shield):
    par = _env(shield, max_cycles=5)
    env = ParallelPettingZooEnv(par)  # resets par in its constructor
    agents = ["agent_0", "agent_1"]
    assert sorted(env.agents) == sorted(env.possible_agents) == agents
    for a in agents:
        assert env.observation_space[a] is par.observation_space(a)
        assert env.action_space[a] is par.action_space(a)
    obs, infos = env.reset(seed=3)
    want, _ = _env(shield, max_cycles=5).reset(seed=3)
    for a in agents:
        np.testing.assert_array_equal(obs[a], want[a])
        assert env.observation_space[a].contains(obs[a])
    assert ("shield_active" in infos["agent_0"]) is shield
    for _ in range(5):
        obs, rew, term, trunc, infos = env.step({a: env.action_space[a].sample() for a in agents})
        assert set(term) == set(trunc) == {*agents, "__all__"}
        assert set(rew) == set(obs) == set(infos) == set(agents)
    assert trunc["__all__"] and not term["__all__"]  # max_cycles = 5
    frame = env.render()  # RLlib calls par_env.render(self.render_mode)
    assert isinstance(frame, np.ndarray) and frame.ndim == 3 and frame.shape[2] == 3
    assert frame.dtype == np.uint8 and frame.std() > 0
    env.close()


def test_make_env_registers_the_shielded_env():
    env = rllib_ppo.make_env({"shield": True, "max_cycles": 7})
    assert isinstance(env, ParallelPettingZooEnv)
    base = env.par_env.unwrapped
    assert design_of(env.par_env) is not None and base.config.max_cycles == 7
    assert design_of(base) is design_of(env.par_env)  # the controller the core runs
    assert design_of(rllib_ppo.make_env({"shield": False}).par_env) is None


def test_args_are_validated():
    with pytest.raises(ValueError, match="--iterations"):
        rllib_ppo.parse_args(["--iterations", "0"])
    with pytest.raises(ValueError, match="--lr"):
        rllib_ppo.parse_args(["--lr", "-1"])
    a = rllib_ppo.parse_args(["--no-shield", "--address", "127.0.0.1:6379", "--hidden", "8", "8"])
    assert (a.shield, a.address, a.hidden) == (False, "127.0.0.1:6379", [8, 8])


def _check_run(out, iterations: int = 2, batch: int = 200) -> None:
    rows = json.loads((out / "metrics.json").read_text())
    assert [r["iteration"] for r in rows] == list(range(1, iterations + 1))
    assert [r["env_steps"] for r in rows] == [batch * (i + 1) for i in range(iterations)]
    from tests.test_tb import scalars

    tb = scalars(out / "tb")  # TensorBoard scalars of the same rows, stepped by env steps
    assert [s for s, _ in tb["colav/agent_steps"]] == [r["env_steps"] for r in rows]
    last = rows[-1]
    assert last["agent_steps"] == 2 * last["env_steps"]  # both agents act every step
    assert last["episodes"] >= 5  # 40-step episodes: every batch of 200 finishes some
    assert np.isfinite(last["episode_return_mean"])
    assert 0 < last["episode_len_mean"] <= 40  # max_cycles
    for key in ("collision_rate", "success_rate", "shield_active"):
        assert 0.0 <= last[key] <= 1.0, key
    assert last["cost_mean"] >= 0 and last["min_distance_mean"] > 0
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["design"] is not None  # trained behind the shield
    assert cfg["rllib"]["policies"] and list(cfg["rllib"]["policies"]) == [rllib_ppo.POLICY]
    # the checkpoint holds one shared RLModule; with its observation statistics it acts as a
    # batched policy that train.evaluate runs
    modules = out / "checkpoint" / "learner_group" / "learner" / "rl_module"
    assert sorted(p.name for p in modules.iterdir() if p.is_dir()) == [rllib_ppo.POLICY]
    policy = rllib_ppo.RLlibPolicy(out / "checkpoint")
    steps = last["agent_steps"] // 2  # per agent
    for f in policy.filters.values():  # the trained statistics: every step's obs and resets
        assert steps <= f.running_stats.n <= steps + last["episodes"] + 1
    obs, _ = colav_v0.parallel_env().reset(seed=0)
    o = np.stack([obs["agent_0"], obs["agent_1"]])
    act = policy(o)
    assert act.shape == (2, 2) and np.all(np.abs(act) <= 1)
    np.testing.assert_array_equal(policy(np.stack([o, o]))[1], act)
    res, _ = ev.run_episodes(make_config(max_cycles=20), policy, episodes=3, seed=0, n_scenes=2)
    assert len(res.seed) == 3 and np.isfinite(res.ep_return).all()


def test_too_many_env_runners_for_the_local_cluster_is_refused(tmp_path, capsys):
    argv = [*TINY, "--num-env-runners", "2", "--out", str(tmp_path)]  # 2 CPUs: driver + 1
    assert rllib_ppo.main(argv) == 2
    assert "lower --num-env-runners" in capsys.readouterr().err
    assert not ray.is_initialized()


def test_train_on_a_local_loopback_cluster(tmp_path, capsys):
    assert not ray.is_initialized()
    out = tmp_path / "run"
    # num_env_runners 0: sample in the driver (the cluster test below uses a remote runner)
    assert rllib_ppo.main([*TINY, "--num-env-runners", "0", "--out", str(out)]) == 0
    assert not ray.is_initialized()
    assert "iter    2" in capsys.readouterr().out
    _check_run(out)


def test_train_on_a_running_cluster_by_address(tmp_path, monkeypatch):
    assert not ray.is_initialized()
    out = tmp_path / "run"
    with ray_head_on_loopback() as (address, env, _):
        for k, v in env.items():
            monkeypatch.setenv(k, v)
        argv = [*TINY, "--num-env-runners", "1", "--address", address, "--out", str(out)]
        assert rllib_ppo.main(argv) == 0
    assert not ray.is_initialized()
    _check_run(out)
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["args"]["address"] == address
    assert cfg["cluster"].get(HEAD_RESOURCE) == 1  # trained on that cluster, not a local one
    assert os.path.isdir(out / "checkpoint" / "env_runner")


def test_fixed_hash_seed_is_what_the_cli_runs_with(monkeypatch):
    calls = []
    monkeypatch.setattr(os, "execve", lambda exe, argv, env: calls.append((argv, env)))
    for value in ("random", "", None):
        if value is None:
            monkeypatch.delenv("PYTHONHASHSEED", raising=False)
        else:
            monkeypatch.setenv("PYTHONHASHSEED", value)
        assert rllib_ppo.fixed_hash_seed() is None
        rllib_ppo._reexec_with_fixed_hash_seed()
        argv, env = calls.pop()
        assert argv[1:3] == ["-m", "train.rllib_ppo"] and env["PYTHONHASHSEED"] == "0"
    monkeypatch.setenv("PYTHONHASHSEED", "7")  # a fixed seed of the user's is kept
    rllib_ppo._reexec_with_fixed_hash_seed()
    assert not calls and rllib_ppo.fixed_hash_seed() == "7"


@pytest.mark.slow
def test_same_seed_same_run(tmp_path):
    """Item 10: RLlib's results depend on the interpreter's hash seed; the CLI fixes it for
    the driver and the workers, so the same --seed gives the same metrics."""
    import subprocess
    import sys
    from pathlib import Path

    repo = Path(__file__).resolve().parents[1]
    rows = []
    for i, hash_env in enumerate(({"PYTHONHASHSEED": "random"}, {})):
        env = {k: v for k, v in os.environ.items() if k != "PYTHONHASHSEED"} | hash_env
        out = tmp_path / f"run{i}"
        res = subprocess.run(
            [sys.executable, "-m", "train.rllib_ppo", *TINY, "--iterations", "3",
             "--num-env-runners", "1", "--out", str(out)],
            cwd=repo, env=env, capture_output=True, text=True, timeout=600,
        )  # fmt: skip
        assert res.returncode == 0, res.stderr[-3000:]
        assert json.loads((out / "config.json").read_text())["python_hash_seed"] == "0"
        metrics = json.loads((out / "metrics.json").read_text())
        rows.append([{k: v for k, v in r.items() if k != "time_s"} for r in metrics])
    assert rows[0] == rows[1]
