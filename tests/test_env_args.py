"""train.env_args: the env flags every train CLI shares — ``--obstacles`` parsed with an error
naming the bad entry, the options passed to the env only when given, the CLIs that refuse an
option they cannot honour, and old run records that resume with the flags' defaults."""

from __future__ import annotations

import dataclasses
import json

import pytest

from colav_env.config import RewardConfig, make_config
from colav_env.sensing import Delay, Exact, TangentAdversary, UniformNoise
from train import compare_shields as cs
from train import demo, rundir
from train import n_agents as exp
from train.cli import dataclass_parser, parse_into
from train.env_args import EnvArgs, parse_obstacles, parse_sensing


def test_obstacles_parse_into_centres_and_radii():
    assert parse_obstacles("0,0,1.5;4,2,1") == [((0.0, 0.0), 1.5), ((4.0, 2.0), 1.0)]
    assert parse_obstacles(" -1 , 2.5 , 0.25 ") == [((-1.0, 2.5), 0.25)]


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", "obstacle 0 is empty"),
        ("0,0,1;", "obstacle 1 is empty"),
        ("0,0,1;4,x,1", r"obstacle 1 \('4,x,1'\): 'x' is not a number"),
        ("4,2", r"obstacle 0 \('4,2'\) has 2 value\(s\)"),
        ("0,0,1;1,1,0", r"obstacle 1 \('1,1,0'\): the radius must be finite and > 0"),
        ("0,0,-1", "the radius must be finite and > 0, got -1"),
        ("nan,0,1", "the centre's coordinates must be finite"),
        ("0,0,inf", "the radius must be finite and > 0, got inf"),
    ],
)
def test_a_bad_obstacle_is_refused_naming_it(text, message):
    with pytest.raises(ValueError, match=message) as exc:
        parse_obstacles(text)
    assert str(exc.value).startswith("--obstacles")


def test_a_bad_obstacles_flag_exits_2_with_the_entry(capsys):
    p = dataclass_parser(EnvArgs, prog="x", description="")
    with pytest.raises(SystemExit) as exc:
        parse_into(EnvArgs, p, ["--obstacles", "0,0,1;4,2"])
    assert exc.value.code == 2 and "obstacle 1 ('4,2')" in capsys.readouterr().err


def test_env_options_pass_the_optional_env_options_only_when_given():
    plain = EnvArgs().env_options()
    assert plain == {"n_agents": 2, "scenario": "random", "max_cycles": 300,
                     "reward": RewardConfig()}  # fmt: skip
    assert make_config(**plain) == make_config(max_cycles=300)  # else the env's own defaults
    given = EnvArgs(R=7.0, obs_neighbours=1, obstacles="0,0,1.5;4,2,1", reward_time=0.5)
    opts = given.env_options()
    assert opts["R"] == 7.0 and opts["obs_neighbours"] == 1
    assert opts["obstacles"] == [((0.0, 0.0), 1.5), ((4.0, 2.0), 1.0)]
    assert opts["reward"] == RewardConfig(time=0.5)


def test_the_obstacles_reach_the_env_config():
    config = make_config(**EnvArgs(obstacles="0,0,1.5;4,2,1").env_options())
    assert [(o.centre, o.radius) for o in config.obstacles] == [((0.0, 0.0), 1.5),
                                                                ((4.0, 2.0), 1.0)]  # fmt: skip


# ------------------------------ what a CLI cannot honour, and records written before
def _parse(module, argv):
    return parse_into(module.Args, dataclass_parser(module.Args, prog="x", description=""), argv)


# ------------------------------ train.compare_shields (and train.demo's record of it)
def test_compare_shields_refuses_the_head_on_panels_beyond_two_agents(capsys):
    with pytest.raises(SystemExit) as exc:
        _parse(cs, ["--n-agents", "4", "--figures", "figs"])
    assert exc.value.code == 2 and "drop --figures" in capsys.readouterr().err
    a = _parse(cs, ["--n-agents", "4", "--R", "7", "--max-cycles", "50"])
    assert make_config(**a.env_options()).n_agents == 4
    # the head-on panels are the paper's two-agent swap: the run's options but N and scenario
    head_on = cs.head_on_options(_parse(cs, ["--R", "7", "--scenario", "circle"]))
    assert head_on["R"] == 7.0 and not {"n_agents", "scenario"} & set(head_on)


def test_compare_shields_refuses_an_env_without_a_design_before_any_row(tmp_path):
    a = _parse(cs, ["--n-agents", "4", "--scenario", "circle", "--json",
                    str(tmp_path / "c.json")])  # fmt: skip
    with pytest.raises(ValueError, match="no avoidance design for this env under the paper"):
        cs.Comparison(a, shields=("none",), sensings=("paper",))
    assert not (tmp_path / "c.json").exists()


def test_a_demo_comparison_recorded_before_the_env_flags_is_kept(tmp_path):
    cmp = _parse(cs, ["--json", str(tmp_path / "compare_shields.json"), "--max-cycles", "50"])
    args = json.loads(json.dumps(dataclasses.asdict(cmp)))
    for f in dataclasses.fields(EnvArgs):
        if f.name != "max_cycles":  # compare_shields had --max-cycles before
            del args[f.name]
    for name in ("compare_shields.md", "compare_error_sweep.png", "compare_head_on.png"):
        (tmp_path / name).write_text("x")
    record = tmp_path / "compare_shields.json"
    record.write_text(json.dumps({"partial": False, "args": args}))
    assert demo._comparison_complete(tmp_path, cmp)
    record.write_text(json.dumps({"partial": False, "args": {**args, "R": 7.0}}))
    assert not demo._comparison_complete(tmp_path, cmp)  # a recorded env flag still counts


# ------------------------------------------------------------------ train.n_agents
@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--n-agents", "8"], "trains at --train-n and evaluates at every --eval-n"),
        (["--scenario", "random"], "runs the circle only"),
    ],
)
def test_the_n_agent_experiment_refuses_n_and_the_scenario(argv, message, capsys):
    with pytest.raises(SystemExit) as exc:
        _parse(exp, argv)
    assert exc.value.code == 2 and message in capsys.readouterr().err


def test_the_n_agent_experiment_takes_the_other_env_flags_at_every_n():
    a = _parse(exp, ["--R", "8", "--reward-time", "0.1", "--obs-neighbours", "2"])
    opts = exp.env_options(a, 16, 800)
    assert (opts["n_agents"], opts["max_cycles"], opts["scenario"]) == (16, 800, "circle")
    assert (opts["R"], opts["obs_neighbours"], opts["reward"].time) == (8.0, 2, 0.1)
    trained = exp.ppo_args(a, shield=True, timesteps=10, time_limit=None)
    assert trained.env_options() == exp.env_options(a, a.train_n, a.max_cycles)


def test_an_n_agent_run_recorded_before_the_env_flags_resumes(tmp_path):
    saved = json.loads(json.dumps(dataclasses.asdict(exp.Args())))  # as summary.json holds it
    for name in exp.ADDED_FIELDS:
        del saved[name]
    got = rundir.resumed_args(exp.Args, exp.Args(resume=True), {"resume"},
                              exp.with_added_fields(saved), may_change=exp.RESUME_MAY_CHANGE,
                              source=tmp_path / "summary.json")  # fmt: skip
    assert got == exp.Args(resume=True)
    with pytest.raises(ValueError, match="args lack 'n_agents'"):  # the record as it is
        rundir.resumed_args(exp.Args, exp.Args(resume=True), {"resume"}, saved,
                            may_change=exp.RESUME_MAY_CHANGE, source=tmp_path)  # fmt: skip


@pytest.mark.parametrize(
    "text, expected",
    [
        ("paper", None),
        ("exact", Exact()),
        ("noise:0.5", UniformNoise(0.5)),
        ("delay:0.2", Delay(0.2)),
        ("tangent:1.5", TangentAdversary(1.5)),
        ("far:1.5", TangentAdversary(1.5, mode="far")),
        (" greedy : 1.5 ", TangentAdversary(1.5, mode="greedy")),
    ],
)
def test_sensing_parses_into_the_models(text, expected):
    got = parse_sensing(text)
    assert got == expected if expected is not None else got is None


@pytest.mark.parametrize(
    "text, words",
    [("gps", "must be one of"), ("far", "needs a number"), ("far:x", "needs a number"),
     ("exact:1", "takes no value"), ("noise:-1", ">= 0"), ("tangent:nan", "finite")],
)  # fmt: skip
def test_a_bad_sensing_is_refused_with_the_text(text, words):
    with pytest.raises(ValueError, match=words) as exc:
        parse_sensing(text)
    assert str(exc.value).startswith("--sensing")


def test_the_sensing_reaches_every_agent_of_the_env_config():
    config = make_config(**EnvArgs(n_agents=3, R=7.0, sensing="greedy:1.5").env_options())
    assert all(a.sensing == TangentAdversary(1.5, mode="greedy") for a in config.agents)
    assert config.delta == (1.5, 1.5, 1.5)
    assert "sensing" not in EnvArgs().env_options()  # paper: the env's own models
