"""train.tb.Scalars: the TensorBoard scalars of the torchrl and rllib trainers."""

from __future__ import annotations

import math
from pathlib import Path

import pytest


def scalars(directory: Path) -> dict[str, list[tuple[int, float]]]:
    """Every scalar tag in the event files under ``directory``: [(step, value), ...]."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(directory))
    acc.Reload()
    return {t: [(e.step, e.value) for e in acc.Scalars(t)] for t in acc.Tags()["scalars"]}


def test_finite_numbers_become_scalars_and_the_rest_is_left_out(tmp_path):
    pytest.importorskip("tensorboard")
    from train.tb import Scalars

    with Scalars(tmp_path / "tb") as tb:
        tb.write({"reward": 0.5, "episodes": 3, "collision_rate": math.nan, "done": True,
                  "name": "x", "frames": 120}, 120, skip=("frames",))  # fmt: skip
        tb.write({"reward": 0.25}, 240)
    got = scalars(tmp_path / "tb")
    assert set(got) == {"colav/reward", "colav/episodes"}
    assert got["colav/reward"] == [(120, 0.5), (240, 0.25)]
