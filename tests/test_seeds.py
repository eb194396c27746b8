"""train.seeds: results over training seeds (each seed's row and a t-interval over seeds)."""

from __future__ import annotations

import json
import math

import pytest

from train import seeds


def test_over_seeds_is_the_student_t_interval_of_the_mean():
    out = seeds.over_seeds([0.9, 1.0, 0.95], bounds=None)
    assert out["mean"] == pytest.approx(0.95) and out["sd"] == pytest.approx(0.05)
    half = 4.302652729911275 * 0.05 / math.sqrt(3)  # t_{0.975, 2}
    assert out["ci95"] == pytest.approx([0.95 - half, 0.95 + half])
    assert (out["min"], out["max"]) == (0.9, 1.0)
    with pytest.raises(ValueError, match="at least 2 values"):
        seeds.over_seeds([1.0])
    clipped = seeds.over_seeds([0.9, 1.0, 1.0])  # a rate's interval stays within [0, 1]
    raw = seeds.over_seeds([0.9, 1.0, 1.0], bounds=None)
    assert raw["ci95"][1] > 1.0 and clipped["ci95"] == [raw["ci95"][0], 1.0]


def test_bad_arguments_are_refused_with_the_values():
    with pytest.raises(SystemExit, match=r"at least 2 distinct seeds, got \[3\]"):
        seeds.parse_args(["--seeds", "3"])
    with pytest.raises(SystemExit, match=r"at least 2 distinct seeds, got \[1, 1\]"):
        seeds.parse_args(["--seeds", "1", "1"])
    with pytest.raises(SystemExit, match="--episodes must be >= 1, got 0"):
        seeds.parse_args(["--episodes", "0"])


def test_a_tiny_run_writes_every_seed_and_the_summary(tmp_path, capsys):
    pytest.importorskip("stable_baselines3")
    out = tmp_path / "seeds"
    argv = ["--seeds", "0", "1", "--timesteps", "256", "--episodes", "4",
            "--n-scenes", "2", "--max-cycles", "30", "--out", str(out)]  # fmt: skip
    assert seeds.main(argv) == 0
    data = json.loads((out / "seeds.json").read_text())
    assert set(data["rows"]) == {"shielded_s0", "unshielded_s0", "shielded_s1", "unshielded_s1"}
    assert all(r["episodes"] == 4 for r in data["rows"].values())
    for name in ("shielded", "unshielded"):
        s = data["summary"][name]["success_rate"]
        values = [data["rows"][f"{name}_s{k}"]["success_rate"] for k in (0, 1)]
        assert s["n"] == 2 and s["mean"] == pytest.approx(sum(values) / 2)
    assert (out / "ppo_shielded_s1" / "policy.safetensors").is_file()
    table = (out / "seeds.md").read_text()
    assert "95% t-interval over 2 seeds" in table
    (out / "seeds.md").unlink()
    assert seeds.main(["--out", str(out), "--report"]) == 0  # rewritten from seeds.json alone
    assert (out / "seeds.md").read_text() == table
