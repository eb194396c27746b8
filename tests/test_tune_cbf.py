"""benchmarks/tune_cbf.py: the selection rule of docs/baselines.md §8 on hand-made rows, and
the script end to end on a tiny grid (a few episodes per stage)."""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import pytest

_PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "tune_cbf.py"
_spec = importlib.util.spec_from_file_location("tune_cbf", _PATH)
tune = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(tune)


def _row(name, coll_paper, coll_exact, succ_paper, succ_exact, ttg_paper):
    def sensing(coll, succ, ttg):
        return {"collisions": coll, "success": succ, "time_to_goal": ttg}

    return {"name": name, "paper": sensing(coll_paper, succ_paper, ttg_paper),
            "exact": sensing(coll_exact, succ_exact, 4.0)}  # fmt: skip


def _order(rows):
    return [w["name"] for w in tune.rank(rows)]


def test_collisions_come_first_and_count_under_both_sensings():
    rows = [
        _row("fast, collides under the paper's sensing", 1, 0, 1.0, 1.0, 4.0),
        _row("collides under exact sensing only", 0, 2, 1.0, 1.0, 4.0),
        _row("no collision, lower success, slow", 0, 0, 0.9, 0.9, 9.0),
    ]
    assert _order(rows) == [
        "no collision, lower success, slow",
        "fast, collides under the paper's sensing",  # 1 + 0 < 0 + 2
        "collides under exact sensing only",
    ]


def test_then_paper_success_then_exact_success_then_paper_time_to_goal():
    rows = [
        _row("fastest, exact success 0.99", 0, 0, 1.0, 0.99, 4.0),
        _row("paper success 0.98", 0, 0, 0.98, 1.0, 3.0),
        _row("slow", 0, 0, 1.0, 1.0, 6.0),
        _row("never reaches the goal", 0, 0, 1.0, 1.0, None),
        _row("quick", 0, 0, 1.0, 1.0, 5.0),
    ]
    assert _order(rows) == [
        "quick",
        "slow",
        "never reaches the goal",  # no time to goal ranks last among equals
        "fastest, exact success 0.99",
        "paper success 0.98",
    ]


def test_ties_keep_the_grid_order():
    rows = [_row(str(i), 0, 0, 1.0, 1.0, 5.0) for i in range(4)]
    assert _order(rows) == ["0", "1", "2", "3"]
    assert tune.selection_key(rows[0]) == (0, -1.0, -1.0, 5.0)


def test_default_grid_is_the_documented_one():
    grids = {v: tune.default_grid(v) for v in tune.GRID}
    assert {v: len(g) for v, g in grids.items()} == {
        "cbf": 810, "cbf_privileged": 162, "cbf_robust": 222  # docs/baselines.md §8
    }  # fmt: skip
    edge = [s for s in grids["cbf_robust"] if s["gamma"] > 10]
    assert {(s["gamma"], s["margin"], s["alpha"]) for s in edge} == {(30, 0, 1), (100, 0, 1)}
    assert len(edge) == 6  # every τ
    a = tune.parser().parse_args([])
    assert (a.stage1_episodes, a.stage1_seed, a.stage2_episodes, a.stage2_seed,
            a.finalists) == (500, 1000, 2000, 10_000, 8)  # fmt: skip
    for v, grid in grids.items():  # the shipped defaults are grid points
        assert tune.shipped(v) in grid


def test_stage_two_seeds_must_be_fresh():
    with pytest.raises(SystemExit):
        tune.main(["--stage1-seed", "0", "--stage1-episodes", "10", "--stage2-seed", "9"])


def test_tiny_run_writes_a_row_per_grid_point_and_picks_one_of_them(tmp_path, capsys):
    out = tmp_path / "tune.json"
    gammas, margins = [0.03, 1.0], [0.0, 1.0]
    argv = ["--variants", "cbf_privileged", "--alphas", "1",
            "--cbf-privileged-gammas", *map(str, gammas),
            "--cbf-privileged-margins", *map(str, margins),
            "--stage1-episodes", "3", "--stage2-episodes", "2", "--stage2-seed", "500",
            "--finalists", "2", "--json", str(out)]  # fmt: skip
    assert tune.main(argv) == 0
    res = json.loads(out.read_text())["variants"]["cbf_privileged"]
    grid = tune.settings("cbf_privileged", gammas, margins, [1.0])
    assert [tune.setting_of(w) for w in res["stage1"]] == grid
    for w in res["stage1"] + res["stage2"]:
        for sensing in tune.SENSINGS:
            m = w[sensing]
            assert m["episodes"] in (2, 3)
            assert isinstance(m["collisions"], int) and 0 <= m["collisions"] <= m["episodes"]
            assert math.isfinite(m["success"]) and 0.0 <= m["success"] <= 1.0
    assert res["chosen"] in grid
    # stage 2 ran stage 1's best two; the choice is stage 2's best by the rule
    assert [tune.setting_of(w) for w in res["stage2"]] == [
        tune.setting_of(w) for w in tune.rank(res["stage1"])[:2]
    ]
    assert res["chosen"] == tune.setting_of(tune.rank(res["stage2"])[0])
    assert res["matches_defaults"] == (res["chosen"] == tune.shipped("cbf_privileged"))
    printed = capsys.readouterr().out
    assert "== cbf_privileged: stage 1, 4 settings × 3 episodes" in printed
    assert "cbf_privileged: " + tune.describe(res["chosen"]) in printed
