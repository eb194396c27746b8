"""train for N agents: the scripted policies on the N-agent observation, PPO and evaluate
with --n-agents/--scenario, evaluate's certified split (checked against the PettingZoo env
step by step), and the train.n_agents experiment end to end on tiny budgets."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from colav_env import colav_v0
from colav_env.config import make_config
from train import evaluate as ev
from train import n_agents as exp
from train import ppo
from train.policies import ObsLayout, aggressive_policy, goal_policy

REPO = Path(__file__).resolve().parents[1]
TINY = ["--n-scenes", "2", "--n-steps", "64", "--batch-size", "64", "--n-epochs", "1",
        "--max-cycles", "40", "--no-progress-bar", "--no-sb3-zip"]  # fmt: skip


def run(*args: str, timeout: int = 300) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, *args], cwd=REPO, capture_output=True, text=True, timeout=timeout
    )


# ------------------------------------------------------------------ scripted policies
def test_layouts_are_told_apart_and_match_the_env():
    for kw in ({}, {"n_agents": 4, "scenario": "circle"}, {"n_agents": 8, "n_dof": 3}):
        env = colav_v0.parallel_env(**kw)
        lay = ObsLayout.of(env.config)
        assert lay.size == env.observation_space("agent_0").shape[0]
        if env.config.obs_neighbours in (1, 4) and env.config.agent_id == (lay.k == 1):
            assert ObsLayout.infer(lay.size) == lay  # the two defaults need no layout
    with pytest.raises(ValueError, match="layout=ObsLayout.of"):
        ObsLayout.infer(13)  # K = 3 at N = 4 (2n + 3(n + 1)): ambiguous, must be given


def test_goal_policy_reads_the_goal_offset_and_each_agents_mu_bar():
    env = colav_v0.parallel_env(n_agents=4, scenario="circle", mu=(50, 60, 50, 60))
    obs, _ = env.reset(seed=0)
    o = np.stack([obs[a] for a in env.agents])[None]  # (1, N, obs_dim), as the core gives
    mu_bar = (25.0, 30.0, 25.0, 30.0)
    act = goal_policy(o, mu_bar=mu_bar, kp=1.0)
    want = (1.0 / np.array(mu_bar))[:, None] * o[0, :, :2]  # a = (K_p/mu_bar_i)(q^d - q)
    want /= np.maximum(1.0, np.linalg.norm(want, axis=-1, keepdims=True))
    np.testing.assert_allclose(act[0], want, rtol=1e-6)
    # one agent's observation without a one-hot: its own mu_bar, one number
    np.testing.assert_allclose(goal_policy(o[0, 1], mu_bar=30.0, kp=1.0), want[1], rtol=1e-6)
    with pytest.raises(ValueError, match="no agent one-hot"):
        goal_policy(o[0, 1], mu_bar=mu_bar)
    # N = 2: the paper's layout with its one-hot, as before
    two = colav_v0.parallel_env()
    obs2, _ = two.reset(seed=0)
    o2 = np.stack([obs2[a] for a in two.agents])
    np.testing.assert_allclose(goal_policy(o2)[1], goal_policy(o2[1:2], mu_bar=30.0)[0])


def test_aggressive_policy_drives_at_the_nearest_detected_neighbour():
    env = colav_v0.parallel_env(n_agents=5, scenario="circle", R=40.0, obs_neighbours=3)
    obs, _ = env.reset(seed=1)
    lay = ObsLayout.of(env.config)
    core = env.unwrapped.core
    for i, a in enumerate(env.agents):
        act = aggressive_policy(obs[a], layout=lay)
        rel = core.q_meas[0, i] - core.q[0, i]  # (M, n), every neighbour detected (R = 40)
        nearest = rel[np.argmin(np.linalg.norm(rel, axis=1))]
        np.testing.assert_allclose(act, nearest / np.linalg.norm(nearest), rtol=1e-5)
    far = colav_v0.parallel_env(n_agents=4, scenario="circle")  # 14 m apart: none detected
    obs, _ = far.reset(seed=1)
    g = obs["agent_0"][:2]
    np.testing.assert_allclose(aggressive_policy(obs["agent_0"]), g / np.linalg.norm(g), 1e-6)


# ------------------------------------------------------------------ the certified split
def _pettingzoo_certified(config, policy, seed):
    """Whether the shielded PettingZoo episode seeded ``seed`` had certified = 1 for every
    agent at every step and no bound exceeded, read off its infos."""
    from shields import AvoidanceShield

    env = AvoidanceShield(colav_v0.parallel_env(config=config))
    obs, _ = env.reset(seed=seed)
    ok = True
    while env.agents:
        o = np.stack([obs[a] for a in env.agents])[None]
        act = policy(o)[0]
        obs, _, _, _, infos = env.step({a: act[i] for i, a in enumerate(env.agents)})
        ok &= all(i["certified"] == 1.0 and i["sensing_bound_exceeded"] == 0.0
                  for i in infos.values())  # fmt: skip
    return ok


def test_certified_episodes_are_the_ones_whose_certificate_held_at_every_step():
    # three agents on a circle driving at each other: both neighbours inside h_i at once,
    # so the certificate fails there (crosstalk = the other conflict's full mu_bar_i)
    kw = dict(n_agents=3, scenario="circle", max_cycles=120)
    s, res = ev.evaluate(policy="aggressive", shield=True, episodes=6, seed=0, n_scenes=6, **kw)
    config = make_config(**kw)
    layout = ObsLayout.of(config)
    want = [
        _pettingzoo_certified(config, lambda o: aggressive_policy(o, layout=layout), 0 + e)
        for e in range(6)
    ]
    np.testing.assert_array_equal(res.certified, want)
    assert not res.certified.all()  # the two-conflict case happened
    assert s["certified_episodes"] == int(res.certified.sum())
    assert s["certified"]["episodes"] + s["uncertified"]["episodes"] == 6
    assert s["certified"]["violations"] == 0  # the theorem's claim, where it is made


def test_two_agents_inside_the_hypotheses_are_certified_and_unshielded_runs_never():
    s, res = ev.evaluate(policy="aggressive", shield=True, episodes=8, seed=0, max_cycles=80)
    assert res.certified.all() and s["certified_share"] == 1.0
    assert s["uncertified"]["episodes"] == 0 and s["uncertified"]["collision_rate"] is None
    off, res_off = ev.evaluate(policy="aggressive", shield=False, episodes=8, seed=0,
                               max_cycles=80)  # fmt: skip
    assert not res_off.certified.any() and off["certified_episodes"] == 0
    assert off["uncertified"]["collisions"] == off["collisions"] > 0
    one, res_one = ev.evaluate(policy="aggressive", shield=True, episodes=4, seed=0,
                               max_cycles=80, shielded=("agent_0",))  # fmt: skip
    assert not res_one.certified.any()  # Remark 4.2: not every agent shielded


def test_an_exceeded_sensing_bound_voids_the_certificate():
    from tests.models import ConstantError

    bad = ConstantError(bound=1.5, value=1.6)  # declares 1.5 m, errs by 1.6 m
    kw = dict(sensing=(bad, bad), max_cycles=40)
    s, res = ev.evaluate(policy="aggressive", shield=True, episodes=3, seed=0, **kw)
    assert res.bound_exceeded.all() and not res.certified.any()


def test_the_split_counts_each_episode_once_with_exact_intervals():
    s, res = ev.evaluate(policy="goal", shield=True, episodes=10, seed=0, max_cycles=30)
    res.certified = np.array([True] * 7 + [False] * 3)
    res.collision = np.array([False] * 6 + [True] + [True, False, False])
    res.violation = res.collision.copy()
    split = ev.summarize(res, r=s["r"], r_star=s["r_star"])
    c, u = split["certified"], split["uncertified"]
    assert (c["episodes"], c["collisions"], u["episodes"], u["collisions"]) == (7, 1, 3, 1)
    assert c["collision_rate_ci95"] == pytest.approx(ev.clopper_pearson(1, 7))
    assert u["violation_rate_ci95"] == pytest.approx(ev.clopper_pearson(1, 3))
    assert split["certified_share_ci95"] == pytest.approx(ev.clopper_pearson(7, 10))
    assert split["collisions"] == c["collisions"] + u["collisions"]
    assert "1/7 0.143 [" in ev.certificate_table({"x": split})


# ------------------------------------------------------------------ CLIs, N = 3
def test_ppo_and_evaluate_clis_take_n_agents_and_scenario(tmp_path, capsys):
    out = tmp_path / "run"
    res = run("-m", "train.ppo", "--n-agents", "3", "--scenario", "circle", "--shield",
              "--timesteps", "384", "--out", str(out), *TINY)  # fmt: skip
    assert res.returncode == 0, res.stderr[-2000:]
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["args"]["n_agents"] == 3 and cfg["args"]["scenario"] == "circle"
    assert len(cfg["env"]["agents"]) == 3 and len(cfg["design"]["r_bar"]) == 3
    assert cfg["run"]["timesteps_trained"] == 384  # 64 steps x 3 agents x 2 scenes
    assert not cfg["run"]["stopped_early"]
    j = tmp_path / "e.json"
    # the evaluation CLI in this process (its flags are what is tested; no second start-up)
    code = ev.main(["--policy", str(out), "--n-agents", "3", "--scenario", "circle",
                    "--episodes", "4", "--max-cycles", "40", "--json", str(j),
                    "--no-progress"])  # fmt: skip
    assert code == 0
    s = json.loads(j.read_text())
    for key in ("certified_episodes", "certified_share", "certified_share_ci95", "certified",
                "uncertified"):  # fmt: skip
        assert key in s, key
    for key in ("episodes", "collisions", "collision_rate_ci95", "violations",
                "violation_rate_ci95", "successes"):  # fmt: skip
        assert key in s["certified"] and key in s["uncertified"]
    assert len(s["config"]["design"]["r_bar"]) == 3
    printed = capsys.readouterr().out
    assert "N = 3" in printed and "certified [95% CI]" in printed
    # a policy trained at N = 3 has N-agent observations of a fixed size: it runs at N = 5
    code = ev.main(["--policy", str(out), "--n-agents", "5", "--scenario", "circle",
                    "--episodes", "2", "--max-cycles", "20", "--no-shield",
                    "--no-progress"])  # fmt: skip
    assert code == 0 and "N = 5" in capsys.readouterr().out


def test_time_limit_stops_training_after_a_whole_update(tmp_path, monkeypatch):
    # A slow clock (every reading 1 s later than the last) stands for a loaded machine,
    # where even the gap between training start and the first rollout exceeds the limit:
    # the first update must still run, and the second must not start.
    clock = iter(range(10**9))
    monkeypatch.setattr(ppo.time, "perf_counter", lambda: float(next(clock)))
    out = tmp_path / "run"
    args = ppo.parse_args(["--n-agents", "3", "--scenario", "circle", "--no-shield",
                           "--timesteps", "100000", "--time-limit", "0.001", "--out", str(out),
                           *TINY])  # fmt: skip
    ppo.train(args)
    run_info = json.loads((out / "config.json").read_text())["run"]
    assert run_info["stopped_early"] and run_info["timesteps_trained"] == 384  # one update
    # a run written before the N-agent (and Lagrangian) flags resumes with their defaults
    cfg = json.loads((out / "config.json").read_text())
    for name in ppo.ADDED_FIELDS:
        del cfg["args"][name]
    (out / "config.json").write_text(json.dumps(cfg))
    old = ppo.parse_args(["--resume", str(out), "--timesteps", "800"])  # (only parsed)
    assert (old.n_agents, old.scenario, old.time_limit, old.lagrangian) == (2, "random",
                                                                           None, False)  # fmt: skip
    with pytest.raises(ValueError, match="time-limit"):
        ppo.parse_args(["--time-limit", "0", "--out", str(tmp_path / "x")])
    with pytest.raises(ValueError, match="paper's two-agent"):
        ppo.parse_args(["--n-agents", "3", "--scenario", "paper", "--out", str(tmp_path / "y")])


def test_episode_statistics_are_per_scene():
    st = ppo.EpisodeStats(6, n_agents=3)  # two scenes of three agents
    infos = [{"cost": 0.0, "collision": 0.0, "success": 0.0} for _ in range(6)]
    infos[1] = {"cost": 1.0, "collision": 1.0, "success": 0.0}  # one agent of scene 0 hit
    st.step(np.arange(6.0), np.array([True] * 3 + [False] * 3), infos)
    (ep,) = st.recent
    assert st.finished == 1 and ep["collision"] == 1.0 and ep["violation"] == 1.0
    assert ep["return"] == pytest.approx(1.0) and ep["cost"] == 1.0  # mean of 0, 1, 2
    with pytest.raises(ValueError, match="scenes of 4"):
        ppo.EpisodeStats(6, n_agents=4)


# ------------------------------------------------------------------ the experiment
def test_n_agents_experiment_writes_its_results(tmp_path):
    out = tmp_path / "n"
    res = run("-m", "train.n_agents", "--out", str(out), "--train-n", "3", "--eval-n", "3",
              "4", "--eval-max-cycles", "30", "30", "--max-cycles", "30", "--timesteps",
              "384", "--n-scenes", "2", "--n-steps", "64", "--batch-size", "64", "--n-epochs",
              "1", "--episodes", "3", "--n-scenes-eval", "3", timeout=600)  # fmt: skip
    assert res.returncode == 0, res.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    for key in ("args", "training", "ppo_hyperparameters", "env", "designs", "rows",
                "target", "wall_s", "same_design_at_every_n"):  # fmt: skip
        assert key in summary, key
    assert set(summary["training"]) == {"shielded", "unshielded"}
    assert summary["training"]["unshielded"]["timesteps_trained"] == 384  # the same budget
    assert len(summary["rows"]) == 8  # 2 policies x shield on/off x N = 3, 4
    row = summary["rows"]["PPO trained shielded, shield on, N = 4"]
    assert row["n_agents"] == 4 and row["episodes"] == 3 and "certified" in row
    assert summary["target"]["met"] is False  # three episodes cannot meet a 1000-episode target
    assert summary["same_design_at_every_n"] is False  # N = 3: Delta_1 = 1.5 m, N = 4: 1.7 m
    md = (out / "summary.md").read_text()
    assert md.count("| PPO trained") == 8 and "NOT met" in md
    assert len(list((out / "episodes").glob("*.csv"))) == 8
    with pytest.raises(SystemExit):
        exp.main(["--eval-n", "4", "8", "--eval-max-cycles", "400"])


def test_designs_at_four_and_more_agents_are_the_same_design():
    from shields import design_for

    sig = {
        N: exp._design_signature(
            design_for(make_config(n_agents=N, scenario="circle", R=7.0), crosstalk=0.1).to_dict()
        )
        for N in (3, 4, 8)
    }
    assert sig[4] == sig[8] and sig[3] != sig[4]


def test_evaluate_takes_r_k_and_crosstalk_from_the_run_it_evaluates(tmp_path, capsys):
    """A run trained with --R 7 --obs-neighbours 3 --crosstalk 0.1 is evaluated at N = 8
    with those values without repeating them (at the default R = 5.5 m the N = 8 design is
    infeasible, and its observations would not fit); a flag given still wins, and a broken
    config.json is refused with one line naming it."""
    out = tmp_path / "run"
    ppo.train(ppo.parse_args(["--n-agents", "4", "--scenario", "circle", "--R", "7",
                              "--obs-neighbours", "3", "--crosstalk", "0.1",
                              "--timesteps", "128", "--out", str(out), *TINY]))  # fmt: skip
    capsys.readouterr()
    j = tmp_path / "e.json"
    base = ["--policy", str(out), "--n-agents", "8", "--scenario", "circle", "--episodes", "2",
            "--max-cycles", "20", "--no-progress", "--json", str(j)]  # fmt: skip
    assert ev.main(base) == 0
    assert f"from {out / 'config.json'}: --R 7.0 --obs-neighbours 3 --crosstalk 0.1" in (
        capsys.readouterr().out
    )
    summary = json.loads(j.read_text())["config"]
    assert summary["crosstalk"] == 0.1 and summary["env_options"]["R"] == "7.0"
    assert summary["env_options"]["obs_neighbours"] == "3"
    assert ev.main([*base, "--R", "8", "--crosstalk", "0.05"]) == 0
    summary = json.loads(j.read_text())["config"]
    assert summary["crosstalk"] == 0.05 and summary["env_options"]["R"] == "8.0"
    assert "--obs-neighbours 3" in capsys.readouterr().out
    (out / "config.json").write_text("{not json")
    assert ev.main(base) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"train.evaluate: {out / 'config.json'}: not a run record with 'args'")
    assert "\n" not in err


def test_a_torchrl_run_supplies_its_flags_from_actor_json(tmp_path):
    from train import evaluate as ev

    run = tmp_path / "mappo"
    run.mkdir()
    (run / "actor.json").write_text(json.dumps({"env_args": {"R": 7.0, "obs_neighbours": 3,
                                                             "n_agents": 4}}))  # fmt: skip
    a, taken = ev.with_run_flags(ev.Args(policy=str(run)), set())
    assert taken == {"R": 7.0, "obs_neighbours": 3} and a.R == 7.0 and a.obs_neighbours == 3
    a, taken = ev.with_run_flags(ev.Args(policy=str(run), R=8.0), {"R"})  # given wins
    assert taken == {"obs_neighbours": 3} and a.R == 8.0
    (run / "actor.json").write_text(json.dumps({"env_args": [1, 2]}))
    with pytest.raises(ValueError, match="not a run record with 'env_args'"):
        ev.with_run_flags(ev.Args(policy=str(run)), set())
