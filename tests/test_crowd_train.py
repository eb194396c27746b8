"""train.* behind the crowd rule (``--rule crowd``, ``docs/crowds.md``): train.ppo trains
behind it and records it, refuses ``--crosstalk`` with it and resumes with it; train.evaluate
counts entries into its r_g and splits the episodes by its certificate; train.n_agents runs
the N-agent experiment behind it. Tiny budgets throughout."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

from colav_env.config import make_config
from train import evaluate as ev
from train import n_agents as exp
from train import ppo

pytest.importorskip("stable_baselines3")

CROWD_ENV = ["--n-agents", "4", "--scenario", "circle", "--R", "7", "--obs-neighbours", "3"]
TINY = ["--n-scenes", "2", "--n-steps", "64", "--batch-size", "64", "--n-epochs", "1",
        "--max-cycles", "40", "--no-progress-bar", "--no-sb3-zip"]  # fmt: skip


def one_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def crowd_r_g(n_agents: int = 4) -> float:
    from shields import crowd_design

    return crowd_design(make_config(n_agents=n_agents, scenario="circle", R=7.0)).r_g


# ------------------------------------------------------------------ train.ppo
def test_ppo_trains_behind_the_crowd_rule_records_it_and_resumes_with_it(tmp_path, capsys):
    from shields import crowd_design

    out = tmp_path / "crowd"
    argv = [*CROWD_ENV, "--shield", "--rule", "crowd", "--timesteps", "512", "--out", str(out)]
    assert ppo.main([*argv, *TINY]) == 0
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["args"]["rule"] == "crowd" and cfg["rule"] == "crowd"
    # the design the training's core ran (its controller's owner) is the crowd rule's
    env_cfg = make_config(
        **ppo.env_options(
            ppo.Args(n_agents=4, scenario="circle", R=7.0, obs_neighbours=3, max_cycles=40)
        )
    )
    assert cfg["design"] == crowd_design(env_cfg).to_dict()
    assert cfg["run"]["timesteps_trained"] == 512
    with (out / "progress.csv").open() as fh:
        (row,) = list(csv.DictReader(fh))
    assert 0.0 <= float(row["shield_active"]) <= 1.0 and 0.0 <= float(row["braking"]) <= 1.0
    assert math.isnan(float(row["avoidance"]))  # the crowd rule has no avoidance term
    capsys.readouterr()

    # --resume reads the rule back: a contradicting --rule is refused, the run goes on crowd
    assert ppo.main(["--resume", str(out), "--rule", "law", "--timesteps", "1024"]) == 2
    line = one_line(capsys.readouterr().err)
    assert "--rule law conflicts with the resumed run" in line and "rule = 'crowd'" in line
    assert ppo.main(["--resume", str(out), "--timesteps", "1024"]) == 0
    cfg2 = json.loads((out / "config.json").read_text())
    assert cfg2["args"]["rule"] == "crowd" and cfg2["design"] == cfg["design"]
    assert cfg2["run"]["timesteps_trained"] == 1024
    capsys.readouterr()

    # the saved rule and design are input: checked like every saved argument
    good = (out / "config.json").read_text()
    for edit, words in (
        (lambda c: c["args"].update(rule="crowds"), "args fail a check: --rule must be one of"),
        (lambda c: c["args"].update(rule=3), "args.rule must be a string, got 3"),
        (
            lambda c: c["design"].update(r_g=2.5),
            "differs from the one this code solves for its env (in r_g;",
        ),
        (lambda c: c.update(design=None), "'design' must be the crowd rule's design record"),
    ):
        c = json.loads(good)
        edit(c)
        (out / "config.json").write_text(json.dumps(c))
        assert ppo.main(["--resume", str(out), "--timesteps", "2048"]) == 2
        line = one_line(capsys.readouterr().err)
        assert str(out / "config.json") in line and words in line, line
    # a run recorded before --rule was the law's: it resumes as one
    c = json.loads(good)
    del c["args"]["rule"]
    (out / "config.json").write_text(json.dumps(c))
    assert ppo.parse_args(["--resume", str(out), "--timesteps", "2048"]).rule == "law"


def test_crosstalk_and_unknown_rules_are_refused_in_one_line(tmp_path, capsys):
    out = str(tmp_path / "x")
    for argv, words in (
        (["--rule", "crowd", "--crosstalk", "0.1"], "--crosstalk 0.1 is the law's design option"),
        (["--rule", "crowds"], "--rule must be one of law, crowd, got 'crowds'"),
        (["--rule", "crowd", "--no-shield"], "--rule crowd picks the shield's rule"),
    ):
        assert ppo.main([*argv, "--out", out]) == 2
        assert words in one_line(capsys.readouterr().err)
    assert not Path(out).exists()  # refused before anything was written
    base = ["--policy", "goal", "--episodes", "1", "--max-cycles", "5", "--no-progress"]
    for argv, words in (
        (["--rule", "crowd", "--crosstalk", "0.1"], "--crosstalk 0.1 is the law's design option"),
        (["--rule", "Crowd"], "--rule must be one of law, crowd, got 'Crowd'"),
    ):
        assert ev.main([*base, *argv]) == 2
        line = one_line(capsys.readouterr().err)
        assert line.startswith("train.evaluate: ") and words in line
    for argv, words in ((["--crosstalk", "0.2"], "--crosstalk 0.2 is the law's design option"),
                        ([], None)):  # fmt: skip
        if words is None:  # the default crosstalk (the law's, unused) is no conflict
            assert exp.Args(rule="crowd").crosstalk == exp.CROSSTALK_DEFAULT
            continue
        with pytest.raises(SystemExit) as exc:
            exp.main(["--rule", "crowd", *argv, "--out", out])
        assert exc.value.code == 2 and words in capsys.readouterr().err
    with pytest.raises(SystemExit):
        exp.main(["--rule", "none", "--out", out])
    assert "--rule must be one of law, crowd, got 'none'" in capsys.readouterr().err


def test_episode_statistics_of_the_crowd_rule():
    st = ppo.EpisodeStats(4, n_agents=2, info_means=ppo.INFO_MEANS["crowd"])
    infos = [{"shield_active": 1.0, "braking": 0.5, "cost": 0.0} for _ in range(4)]
    st.step(np.zeros(4), np.array([True, True, False, False]), infos)
    m = st.means()
    assert m["shield_active"] == 1.0 and m["braking"] == 0.5 and math.isnan(m["avoidance"])
    law = ppo.EpisodeStats(4, n_agents=2)  # the default: the law's, unchanged
    law.step(np.zeros(4), np.array([True, True, False, False]), infos)
    assert law.means()["avoidance"] == 0.0 and "braking" not in law.means()


# ------------------------------------------------------------------ train.evaluate
def test_evaluate_goal_behind_the_crowd_rule_at_four_agents(tmp_path, capsys):
    j = tmp_path / "e.json"
    argv = ["--policy", "goal", "--rule", "crowd", *CROWD_ENV[:6], "--episodes", "8",
            "--n-scenes", "8", "--max-cycles", "400", "--no-progress"]  # fmt: skip
    assert ev.main([*argv, "--json", str(j)]) == 0
    s = json.loads(j.read_text())
    assert s["collisions"] == 0 and s["violations"] == 0
    assert s["r"] == crowd_r_g() and s["config"]["rule"] == "crowd"
    assert s["config"]["design"]["r_g"] == crowd_r_g()
    assert s["guarantee"]["hypotheses_met"] and "r_g" in s["guarantee"]["claim"]
    # the hypotheses hold, so the rule's certificate held throughout: every episode certified
    assert s["certified_episodes"] == 8 and s["certified"]["episodes"] == 8
    assert s["certified"]["collisions"] == 0 and s["uncertified"]["episodes"] == 0
    assert s["successes"] == 8 and s["time_to_goal"]["n"] == 8
    printed = capsys.readouterr().out
    assert "(crowd rule)" in printed and "r_g entries (≤ r_g)" in printed
    assert "| 8/8 1.000 [" in printed  # the certified split
    # an agent not running the rule breaks a hypothesis: nothing is certified
    part, _ = ev.evaluate(policy="goal", rule="crowd", episodes=4, n_scenes=4, max_cycles=100,
                          shielded=("agent_0", "agent_1", "agent_2"), n_agents=4,
                          scenario="circle", R=7.0)  # fmt: skip
    assert part["certified_episodes"] == 0 and not part["guarantee"]["hypotheses_met"]
    # unshielded, the crowd rule still sets the radius entries are counted against
    off, _ = ev.evaluate(policy="goal", shield=False, rule="crowd", episodes=2, max_cycles=20,
                         n_agents=4, scenario="circle", R=7.0)  # fmt: skip
    assert off["r"] == crowd_r_g() and off["certified_episodes"] == 0
    law, _ = ev.evaluate(policy="goal", shield=False, episodes=2, max_cycles=20, n_agents=4,
                         scenario="circle", R=7.0)  # fmt: skip
    assert law["r"] != crowd_r_g() and law["config"]["rule"] == "law"


# ------------------------------------------------------------------ train.n_agents
def test_n_agents_experiment_behind_the_crowd_rule_runs_and_resumes(tmp_path, capsys):
    out = tmp_path / "n"
    argv = ["--rule", "crowd", "--out", str(out), "--train-n", "4", "--eval-n", "4",
            "--eval-max-cycles", "20", "--max-cycles", "20", "--timesteps", "512",
            "--n-scenes", "2", "--n-steps", "64", "--batch-size", "64", "--n-epochs", "1",
            "--episodes", "2", "--n-scenes-eval", "2", "--no-unshielded"]  # fmt: skip
    assert exp.main([*argv, "--overwrite"]) == 0  # --overwrite: as make demo-n starts it
    s = json.loads((out / "summary.json").read_text())
    assert s["args"]["rule"] == "crowd" and s["partial"] is False
    trained = json.loads((out / "ppo_shielded" / "config.json").read_text())
    assert trained["args"]["rule"] == "crowd" and trained["args"]["crosstalk"] == 0.0
    assert "r_g" in trained["design"]
    assert set(s["rows"]) == {"PPO trained shielded, shield on, N = 4",
                              "PPO trained shielded, shield off, N = 4"}  # fmt: skip
    for row in s["rows"].values():
        assert row["config"]["rule"] == "crowd" and row["r"] == crowd_r_g()
    assert s["designs"]["4"]["r_g"] == crowd_r_g()
    assert s["crowd_target"]["met"] is False and s["crowd_target"]["success_rate"] is None
    md = (out / "summary.md").read_text()
    assert "| rule |" in md and "r_g entries (≤ r_g)" in md and md.count("| crowd | 4 |") == 2
    assert "Crowd target (issue 19" in md and "r_g = " in md
    capsys.readouterr()
    # a run begun with --overwrite resumes, keeping everything (its rule read back)
    assert exp.main(["--out", str(out), "--resume"]) == 0
    err = capsys.readouterr().err
    assert err.count("--resume: keeping") == 3, err
    assert exp.main(["--out", str(out), "--resume", "--rule", "law"]) == 2
    assert "--rule law conflicts with the resumed run" in one_line(capsys.readouterr().err)
