"""train: Clopper–Pearson, evaluation determinism, PPO/evaluate/demo CLIs end to end, resume."""

from __future__ import annotations

import json
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from train import evaluate as ev

REPO = Path(__file__).resolve().parents[1]


def run(*args: str, timeout: int = 300) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, *args], cwd=REPO, capture_output=True, text=True, timeout=timeout
    )


# ------------------------------------------------------------------ Clopper–Pearson
@pytest.mark.parametrize(
    "k, n, lo, hi",
    [
        (0, 10, 0.0, 1 - 0.025 ** (1 / 10)),  # closed form at k = 0
        (10, 10, 0.025 ** (1 / 10), 1.0),  # and at k = n
        (5, 10, 0.18708603, 0.81291397),  # standard tables
        (1, 100, 0.00025317, 0.05445939),
        (0, 300_000, 0.0, 1.2295e-05),  # the certification scale: zero in 3e5 bounds < 1.3e-5
    ],
)
def test_clopper_pearson_known_values(k, n, lo, hi):
    got = ev.clopper_pearson(k, n)
    assert got[0] == pytest.approx(lo, rel=1e-4, abs=1e-12)
    assert got[1] == pytest.approx(hi, rel=1e-3)


@pytest.mark.parametrize("k, n", [(-1, 10), (11, 10), (0, 0)])
def test_clopper_pearson_rejects_bad_counts(k, n):
    with pytest.raises(ValueError, match="k"):
        ev.clopper_pearson(k, n)


# ------------------------------------------------------------------ evaluation
def test_evaluation_is_deterministic_and_independent_of_batch_size():
    a, ra = ev.evaluate(policy="goal", shield=True, episodes=24, seed=5, n_scenes=7)
    b, rb = ev.evaluate(policy="goal", shield=True, episodes=24, seed=5, n_scenes=24)
    for key in ("collision", "success", "min_distance", "length", "ep_return"):
        np.testing.assert_array_equal(getattr(ra, key), getattr(rb, key))
    assert a == b
    c, _ = ev.evaluate(policy="goal", shield=True, episodes=24, seed=6, n_scenes=7)
    assert c["min_distance"] != a["min_distance"]


def test_random_policy_is_keyed_by_episode_not_by_batch():
    a, ra = ev.evaluate(policy="random", shield=False, episodes=20, seed=3, n_scenes=6)
    b, rb = ev.evaluate(policy="random", shield=False, episodes=20, seed=3, n_scenes=20)
    np.testing.assert_array_equal(ra.ep_return, rb.ep_return)
    # a run split at episode 8 (seed + 8 onward) gives the same episodes
    _, rc = ev.evaluate(policy="random", shield=False, episodes=12, seed=11, n_scenes=5)
    np.testing.assert_array_equal(ra.ep_return[8:], rc.ep_return)


def test_episode_e_is_the_pettingzoo_episode_seeded_seed_plus_e():
    from colav_env import colav_v0
    from shields import AvoidanceShield
    from train.policies import goal_policy

    _, res = ev.evaluate(
        policy="goal", shield=True, episodes=3, seed=40, n_scenes=3, max_cycles=300
    )
    env = AvoidanceShield(colav_v0.parallel_env(max_cycles=300))
    obs, _ = env.reset(seed=42)
    steps, info = 0, None
    while env.agents:
        obs, _, _, _, info = env.step({a: goal_policy(obs[a]) for a in env.agents})
        steps += 1
    assert res.length[2] == steps
    assert res.min_distance[2] == info["agent_0"]["min_distance"]


def test_shield_makes_the_difference_for_the_aggressive_policy():
    on, _ = ev.evaluate(policy="aggressive", shield=True, episodes=40, seed=0)
    off, _ = ev.evaluate(policy="aggressive", shield=False, episodes=40, seed=0)
    assert on["collisions"] == 0 and on["violations"] == 0
    assert off["collisions"] >= 30  # unshielded the same episodes collide
    assert on["r"] == off["r"]  # violations counted against the same Ω
    assert on["shield_intervention_rate"] > 0 and off["shield_intervention_rate"] == 0


def test_shielded_names_the_agents_that_apply_the_law():
    """``shielded=`` (agent names, None: all) replaces ``unshielded_agent=``."""
    kw = dict(policy="aggressive", episodes=12, seed=0, max_cycles=200)
    both, rb = ev.evaluate(**kw)
    named, rn = ev.evaluate(shielded=("agent_0", "agent_1"), **kw)
    np.testing.assert_array_equal(rn.min_distance, rb.min_distance)
    assert both["guarantee"]["hypotheses_met"] and named["guarantee"]["hypotheses_met"]
    assert both["config"]["shielded"] is None
    assert named["config"]["shielded"] == ["agent_0", "agent_1"]
    one, _ = ev.evaluate(shielded=("agent_0",), **kw)  # the faster agent_1 pursues unshielded
    assert one["config"]["shielded"] == ["agent_0"]
    assert not one["guarantee"]["hypotheses_met"]
    assert any("Remark 4.2" in p for p in one["guarantee"]["problems"])
    assert both["collisions"] == 0 and one["collisions"] > 0
    with pytest.raises(ValueError, match="unknown agents"):
        ev.evaluate(policy="goal", episodes=2, shielded=("agent_2",))
    with pytest.raises(TypeError, match="agent names"):
        ev.evaluate(policy="goal", episodes=2, shielded=(False, True))  # the old bool tuples
    with pytest.raises(TypeError, match="unshielded_agent"):
        ev.evaluate(policy="goal", episodes=2, unshielded_agent=1)


def test_stress_outside_the_design_is_reported_not_hidden(capsys):
    s, _ = ev.evaluate(policy="goal", shield=True, episodes=10, seed=0, error_scale=2.0)
    assert s["config"]["delta_actual"] == pytest.approx([3.0, 3.0])
    assert s["config"]["delta_designed"] == pytest.approx([1.5, 1.5])
    assert "Theorem 4.1 does not apply" in capsys.readouterr().err


def test_evaluate_rejects_bad_arguments():
    with pytest.raises(ValueError, match="policy"):
        ev.evaluate(policy="teleport", episodes=2)
    with pytest.raises(ValueError, match="error_scale"):
        ev.evaluate(policy="goal", episodes=2, error_scale=float("nan"))
    res = run("-m", "train.evaluate", "--policy", "nope", "--episodes", "2", "--no-progress")
    assert res.returncode == 2 and "Traceback" not in res.stderr


# ------------------------------------------------------------------ PPO end to end
TINY = ["--n-scenes", "2", "--n-steps", "64", "--batch-size", "64", "--n-epochs", "1",
        "--max-cycles", "40", "--checkpoint-every", "512", "--no-progress-bar"]  # fmt: skip


def _num_timesteps(run: Path) -> int:
    latest = json.loads((run / "checkpoints" / "latest.json").read_text())
    return int(latest["num_timesteps"])


def test_ppo_cli_writes_everything_and_resume_continues(tmp_path):
    out = tmp_path / "run"
    res = run("-m", "train.ppo", "--shield", "--timesteps", "1024", "--out", str(out), *TINY)
    assert res.returncode == 0, res.stderr
    for name in ("policy.safetensors", "vecnormalize.json", "model.zip", "vecnormalize.pkl",
                 "config.json", "progress.csv", "learning_curves.png", "checkpoints/latest.json",
                 "checkpoints/step_1024/policy.safetensors"):  # fmt: skip
        assert (out / name).is_file(), name
    assert any((out / "tb").iterdir())
    cfg = json.loads((out / "config.json").read_text())
    assert 2.2 < cfg["design"]["r"] < 2.6  # the shield's design (its solver is tested apart)
    assert cfg["ppo"]["n_steps"] == 64
    assert not list(out.rglob("*.tmp*"))
    assert _num_timesteps(out) == 1024
    with zipfile.ZipFile(out / "model.zip") as z:  # the SB3 zip, for SB3 users
        assert int(json.loads(z.read("data"))["num_timesteps"]) == 1024

    res = run("-m", "train.ppo", "--timesteps", "2048", "--resume", str(out),
              "--no-progress-bar")  # fmt: skip
    assert res.returncode == 0, res.stderr
    assert _num_timesteps(out) == 2048  # continued from 1024, not restarted at 0
    rows = (out / "progress.csv").read_text().splitlines()[1:]
    steps = [float(r.split(",")[0]) for r in rows]
    assert steps == sorted(steps) and steps[-1] == 2048

    # the trained policy through the evaluation CLI: the run directory, no pickle
    res = run("-m", "train.evaluate", "--policy", str(out), "--episodes", "8",
              "--json", str(tmp_path / "e.json"), "--csv", str(tmp_path / "e.csv"),
              "--md", str(tmp_path / "e.md"), "--figures", str(tmp_path / "fig"),
              "--no-progress")  # fmt: skip
    assert res.returncode == 0, res.stderr
    summary = json.loads((tmp_path / "e.json").read_text())
    for key in ("episodes", "collisions", "collision_rate", "collision_rate_ci95",
                "violations", "violation_rate_ci95", "success_rate", "success_rate_ci95",
                "min_distance", "time_to_goal", "shield_intervention_rate", "mean_return",
                "config"):  # fmt: skip
        assert key in summary, key
    assert summary["episodes"] == 8
    assert len((tmp_path / "e.csv").read_text().splitlines()) == 9
    assert (tmp_path / "fig" / "min_distance.png").is_file()


def test_ppo_cli_rejects_bad_arguments(tmp_path):
    res = run("-m", "train.ppo", "--timesteps", "0", "--out", str(tmp_path))
    assert res.returncode == 2 and "timesteps" in res.stderr and "Traceback" not in res.stderr
    res = run("-m", "train.ppo", "--resume", str(tmp_path / "missing"))
    assert res.returncode == 2 and "resume" in res.stderr


@pytest.mark.slow
def test_demo_end_to_end_tiny(tmp_path):
    out = tmp_path / "results"
    res = run("-m", "train.demo", "--out", str(out), "--timesteps", "1024", "--episodes", "12",
              "--sweep-episodes", "6", "--sweep-scales", "1", "2", "--max-cycles", "60",
              timeout=600)  # fmt: skip
    assert res.returncode == 0, res.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert {"shielded", "unshielded", "runs", "error_sweep", "paper"} <= set(summary)
    assert summary["shielded"]["episodes"] == 12
    assert summary["runs"]["aggressive, shield on"]["collisions"] == 0
    for png in ("learning_curves.png", "min_distance.png", "error_sweep.png",
                "trajectories_shielded.png", "paper/fig4_trajectories.png"):  # fmt: skip
        assert (out / png).is_file(), png
    assert "| run |" in (out / "summary.md").read_text()


# ------------------------------------------------------------------ certification
def test_certify_cli_bounds_the_rate(tmp_path):
    res = run("-m", "train.certify", "--episodes", "600", "--n-scenes", "128", "--max-cycles",
              "60", "--no-progress", "--json", str(tmp_path / "c.json"))  # fmt: skip
    assert res.returncode == 0, res.stderr
    cert = json.loads((tmp_path / "c.json").read_text())
    assert cert["episodes"] == 600 and cert["partial"] is False
    assert cert["collisions"] == 0 and cert["violations"] == 0
    assert cert["collision_upper_bound"] == pytest.approx(1 - 0.05 ** (1 / 600), rel=1e-9)
    assert "P(collision) <=" in res.stdout


def test_interrupted_runs_keep_the_finished_episodes():
    from colav_env.config import make_config
    from train.policies import goal_policy

    calls = {"n": 0}

    def flaky(obs):
        calls["n"] += 1
        if calls["n"] > 120:
            raise KeyboardInterrupt
        return goal_policy(obs)

    res, _ = ev.run_episodes(make_config(max_cycles=50), flaky, episodes=500, seed=0,
                             n_scenes=16, allow_partial=True)  # fmt: skip
    assert res.partial and 0 < len(res.seed) < 500
    assert (res.length > 0).all()  # only finished episodes are reported
    s = ev.summarize(res, r=2.29, r_star=1.0)
    assert s["episodes"] == len(res.seed)
    with pytest.raises(KeyboardInterrupt):
        calls["n"] = 0
        ev.run_episodes(make_config(max_cycles=50), flaky, episodes=500, seed=0, n_scenes=16)
