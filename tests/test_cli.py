"""train.cli: every train CLI is a frozen ``Args`` dataclass parsed by ``dataclass_parser``,
each flag's default in ``--help``; what ``dataclass_parser`` makes of each field type."""

from __future__ import annotations

import dataclasses
import importlib
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import pytest

from colav_env.config import make_config
from train.cli import dataclass_parser, given_fields, parse_into, plain_text
from train.env_args import EnvArgs

#: each train CLI, and the package its module needs at import time (beyond the core's)
CLIS = {
    "ppo": None,
    "evaluate": None,
    "certify": None,
    "demo": None,
    "compare_shields": None,
    "n_agents": None,
    "reproduce_paper": None,
    "rllib_ppo": None,
    "torchrl_mappo": None,  # torch and TorchRL are imported where it trains
    "benchmarl_task": "benchmarl",
}


@pytest.mark.parametrize("name", list(CLIS))
def test_every_cli_is_a_frozen_args_dataclass_with_every_default_in_help(name):
    if CLIS[name]:
        pytest.importorskip(CLIS[name])
    args = importlib.import_module(f"train.{name}").Args
    assert dataclasses.is_dataclass(args) and args.__dataclass_params__.frozen
    parser = dataclass_parser(args, prog=f"python -m train.{name}", description="")
    flags = [a for a in parser._actions if a.option_strings != ["-h", "--help"]]
    assert len(flags) == len(dataclasses.fields(args))
    text = " ".join(parser.format_help().split())
    assert text.count("(default: ") == len(flags), text
    assert parse_into(args, parser, []) == args()  # the defaults parse to Args()


@dataclass(frozen=True)
class Base:
    """A base with a flag whose value may be left out."""

    extra: str | None = field(default=None, metadata={"const": "alone", "metavar": "X"})
    """an optional value"""


@dataclass(frozen=True)
class Sample(Base):
    """One field of each kind."""

    flag: bool = True
    """a switch"""
    count: int = 3
    """a number"""
    path: Path | None = None
    """a file"""
    pick: Literal["a", "b"] = "a"
    """a choice"""
    many: tuple[int, ...] = (1, 2)
    """a tuple"""
    sizes: list[float] = field(default_factory=lambda: [0.5])
    """a list"""

    def __post_init__(self) -> None:
        if self.count < 0:
            raise ValueError(f"--count must be >= 0, got {self.count}")


@dataclass(frozen=True)
class Undocumented:
    """A field without a docstring."""

    x: int = 0


def test_dataclass_parser_makes_a_flag_of_each_field_type(capsys):
    p = dataclass_parser(Sample, prog="sample", description="")
    assert parse_into(Sample, p, []) == Sample()
    argv = ["--no-flag", "--count", "5", "--path", "p", "--pick", "b", "--many", "3", "4",
            "--sizes", "1", "2.5", "--extra"]  # fmt: skip
    got = parse_into(Sample, p, argv)
    assert got == Sample(extra="alone", flag=False, count=5, path=Path("p"), pick="b",
                         many=(3, 4), sizes=[1.0, 2.5])  # fmt: skip
    assert type(got.many) is tuple and type(got.sizes) is list
    assert parse_into(Sample, p, ["--extra", "given"]).extra == "given"
    assert given_fields(p, ["--count", "5", "--no-flag"]) == {"count", "flag"}
    usage = " ".join(p.format_usage().split())
    assert usage.index("--pick {a,b}") < usage.index("--extra [X]")  # the base's flag last
    for argv, message in ((["--pick", "c"], "invalid choice"), (["--count", "-1"], "--count")):
        with pytest.raises(SystemExit) as exc:
            parse_into(Sample, p, argv)
        assert exc.value.code == 2 and message in capsys.readouterr().err


def test_a_field_without_a_docstring_is_refused():
    with pytest.raises(TypeError, match="Undocumented.x has no docstring"):
        dataclass_parser(Undocumented, prog="x", description="")


# ------------------------------------------------------------------ one set of env flags
#: the CLIs whose env flags are train.env_args.EnvArgs' (issue 20)
ENV_CLIS = ("ppo", "evaluate", "certify", "compare_shields", "n_agents", "rllib_ppo",
            "torchrl_mappo", "benchmarl_task")  # fmt: skip
#: the documented per-CLI defaults that differ from EnvArgs' (each CLI says why at the field):
#: certify's short episodes; the N-agent experiment's fixed N and scenario (refused if given)
#: and its own R, K and horizon
OVERRIDES = {
    "certify": {"max_cycles": 100},
    "n_agents": {"n_agents": None, "scenario": "circle", "R": 7.0, "obs_neighbours": 3,
                 "max_cycles": 400},
}  # fmt: skip


def _actions(cls) -> dict[str, object]:
    parser = dataclass_parser(cls, prog="x", description="")
    return {a.dest: a for a in parser._actions if a.dest != "help"}


@pytest.mark.parametrize("name", ENV_CLIS)
def test_every_env_cli_has_every_env_flag_with_the_shared_default_and_type(name):
    if CLIS[name]:
        pytest.importorskip(CLIS[name])
    args = importlib.import_module(f"train.{name}").Args
    assert issubclass(args, EnvArgs)
    shared, mine = _actions(EnvArgs), _actions(args)
    overrides = OVERRIDES.get(name, {})
    for dest, want in shared.items():
        got = mine[dest]
        assert got.option_strings == want.option_strings
        assert (got.type, got.nargs, got.choices, got.metavar) == (
            want.type, want.nargs, want.choices, want.metavar
        ), dest  # fmt: skip
        assert got.default == overrides.get(dest, want.default), f"{name} --{dest}"
    assert all(v != shared[d].default for d, v in overrides.items())  # each a real override
    assert args().env_options().keys() >= {"scenario", "max_cycles", "reward"}


ENV_ARGV = ["--n-agents", "8", "--scenario", "circle", "--R", "7", "--obs-neighbours", "3",
            "--max-cycles", "123", "--reward-collision", "50", "--reward-time", "0.01"]  # fmt: skip


@pytest.mark.parametrize("name", ["rllib_ppo", "torchrl_mappo"])
def test_the_env_flags_reach_the_env_config_of_rllib_and_torchrl(name):
    """The N > 2 settings (R = 7 m, K = 3, rewards) could not be given to these two: they
    took N, the scenario and the horizon alone."""
    module = importlib.import_module(f"train.{name}")
    args = module.parse_args(ENV_ARGV)  # checked against the env's config too
    config = make_config(**module.env_options(args))
    assert config.n_agents == 8 and config.scenario == "circle" and config.max_cycles == 123
    assert {a.R for a in config.agents} == {7.0} and config.obs_neighbours == 3
    assert (config.reward.collision, config.reward.time) == (50.0, 0.01)
    assert config.reward.progress == EnvArgs.reward_progress  # the rest at their defaults
    with pytest.raises(ValueError, match="paper"):
        module.parse_args(["--n-agents", "3", "--scenario", "paper"])  # the env's own check


def test_the_rllib_and_torchrl_clis_parse_without_ray_or_torch():
    """``--help`` and the env options of these CLIs need neither Ray nor torch / TorchRL."""
    code = (
        "import sys, train.rllib_ppo as r, train.torchrl_mappo as t; "
        "t.env_options(t.parse_args(['--R', '7'])); r.env_options(r.parse_args([])); "
        "print(sorted(m for m in ('ray', 'torch', 'torchrl') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd=Path(__file__).resolve().parents[1])  # fmt: skip
    assert out.stdout.strip() == "[]", out.stderr


@pytest.mark.parametrize("name", list(CLIS))
def test_help_says_a_whole_first_paragraph_in_plain_text(name, capsys):
    if CLIS[name]:
        pytest.importorskip(CLIS[name])
    module = importlib.import_module(f"train.{name}")
    with pytest.raises(SystemExit) as exc:
        module.main(["--help"])
    assert exc.value.code == 0
    text = capsys.readouterr().out
    description = " ".join(text.split("\n\n")[1].split())
    assert description == plain_text(module.__doc__)
    assert description.endswith(".") and len(description) > 40, description  # not cut
    assert "`" not in text and ":func:" not in text and ":class:" not in text


def test_plain_text_takes_the_first_paragraph_and_drops_rest_markup():
    doc = """First line of a sentence that
    goes on, with ``code`` and :func:`shields.design` and :class:`~a.B`.

    Second paragraph."""
    assert plain_text(doc) == (
        "First line of a sentence that goes on, with code and shields.design and a.B."
    )


def test_benchmarl_task_without_its_extra_names_the_extra():
    code = (
        "import sys, runpy; sys.modules['benchmarl'] = None; sys.argv = ['x', '--help']\n"
        "runpy.run_module('train.benchmarl_task', run_name='__main__')"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=300)  # fmt: skip
    assert done.returncode == 1 and "Traceback" not in done.stderr
    assert "needs the 'benchmarl' extra" in done.stderr and '".[benchmarl]"' in done.stderr


@pytest.mark.parametrize(
    "name, dest",
    [
        ("ppo", "progress_bar"),
        ("evaluate", "progress"),
        ("certify", "progress"),
        ("n_agents", "progress"),
    ],  # fmt: skip
)
def test_every_cli_takes_both_spellings_of_the_progress_flag(name, dest):
    args = importlib.import_module(f"train.{name}").Args
    parser = dataclass_parser(args, prog=f"python -m train.{name}", description="")
    for argv, want in ((["--progress"], True), (["--no-progress"], False),
                       (["--progress-bar"], True), (["--no-progress-bar"], False)):  # fmt: skip
        assert getattr(parse_into(args, parser, argv), dest) is want, (name, argv)


def test_an_alias_names_the_same_field():
    @dataclass(frozen=True)
    class A:
        colour: str = field(default="red", metadata={"aliases": ("color",)})
        """the colour"""

    p = dataclass_parser(A, prog="a", description="A.")
    assert parse_into(A, p, ["--color", "blue"]).colour == "blue"
    assert parse_into(A, p, ["--colour", "green"]).colour == "green"
