"""train.env_args: the env flags every train CLI shares — ``--obstacles`` parsed with an error
naming the bad entry, the options passed to the env only when given, the CLIs that refuse an
option they cannot honour, and old run records that resume with the flags' defaults."""

from __future__ import annotations

import dataclasses

import pytest

from colav_env.config import EnvConfig, RewardConfig, make_config
from train.cli import dataclass_parser, parse_into
from train.env_args import EnvArgs, parse_obstacles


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
    if "obstacles" not in {f.name for f in dataclasses.fields(EnvConfig)}:
        pytest.skip("this colav_env's EnvConfig has no obstacles yet")
    config = make_config(**EnvArgs(obstacles="0,0,1.5;4,2,1").env_options())
    assert [(o.centre, o.radius) for o in config.obstacles] == [((0.0, 0.0), 1.5),
                                                                ((4.0, 2.0), 1.0)]  # fmt: skip
