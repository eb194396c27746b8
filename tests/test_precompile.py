"""python -m shields.precompile: the targets, its refusals, and that a target leaves in
numba's cache the kernel an env of its kind then loads (the plain env's serial step)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from shields import precompile

REPO = Path(__file__).resolve().parents[1]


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


def test_a_target_writes_the_kernel_an_env_of_its_kind_loads(tmp_path):
    """In a fresh process with an empty numba cache, precompiling the plain env's serial
    kernel leaves that kernel (named by the controller it binds) in the cache, and an env
    started afterwards in another process finds it there: it compiles nothing new."""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"))
    done = subprocess.run([sys.executable, "-m", "shields.precompile", "--rules", "none",
                           "--kinds", "serial"], env=env, capture_output=True, text=True,
                          cwd=REPO, timeout=600)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "none             serial" in done.stdout and "done in" in done.stdout
    index = sorted(p.name for p in (tmp_path / "cache").rglob("*.nbi"))
    assert any("_step_serial_colav_env_controller_damped" in name for name in index), index
    code = (
        "import numpy as np; from colav_env import colav_v0\n"
        "e = colav_v0.parallel_env(); e.reset(seed=0)\n"
        "e.step({a: np.zeros(2) for a in e.agents})\n"
        "k = e.unwrapped.core._kernels.serial\n"
        "print(len(k.signatures), k.stats.cache_hits.most_common(1)[0][1], "
        "sum(k.stats.cache_misses.values()))"
    )
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                          text=True, cwd=REPO, timeout=600)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["1", "1", "0"]  # one signature, loaded from the cache
