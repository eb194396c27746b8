"""python -m shields.precompile: the targets, its refusals, and that a target compiles the
kernels an env of its kind then finds (the serial step of the plain env, here)."""

from __future__ import annotations

import pytest

from colav_env import colav_v0
from shields import precompile


def test_targets_cover_every_rule_and_kind_and_refuse_unknown_ones():
    todo = precompile.targets()
    assert len(todo) == len(precompile.RULES) * len(precompile.KINDS)
    assert todo[:3] == [("none", "serial"), ("none", "parallel"), ("none", "rows")]
    assert precompile.targets(["law"], ["rows", "serial"]) == [("law", "serial"), ("law", "rows")]
    with pytest.raises(ValueError, match=r"unknown rule or kernel kind \['lqr', 'gpu'\]"):
        precompile.targets(["law", "lqr"], ["serial", "gpu"])


def test_cli_lists_and_refuses_with_the_value(capsys):
    assert precompile.main(["--list", "--rules", "crowd"]) == 0
    assert capsys.readouterr().out.split() == ["crowd", "serial", "crowd", "parallel",
                                               "crowd", "rows"]  # fmt: skip
    with pytest.raises(SystemExit) as exc:
        precompile.main(["--rules", "mpc"])
    assert exc.value.code == 2 and "'mpc'" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        precompile.main(["--jobs", "0"])
    assert exc.value.code == 2 and "--jobs must be >= 1, got 0" in capsys.readouterr().err


def test_a_target_compiles_what_the_env_then_uses(capsys):
    assert precompile.main(["--rules", "none", "--kinds", "serial"]) == 0
    out = capsys.readouterr().out
    assert "none             serial" in out and "done in" in out
    env = colav_v0.parallel_env()
    env.reset(seed=0)
    env.step({a: env.action_space(a).sample() for a in env.agents})
    # the same kernel object, compiled for the same argument types: nothing new to compile
    kernel = env.unwrapped.core._kernels.serial
    assert len(kernel.signatures) == 1
