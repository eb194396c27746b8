"""End-to-end: the paper's Sec. V example (train/reproduce_paper.py)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

import shields
from colav_env import colav_v0
from shields.design import OBJECTIVE_MINIMAX
from train import reproduce_paper as rp
from train.policies import goal_policy


@pytest.fixture(scope="module")
def paper_design() -> shields.Design:
    return rp.make_design("paper")


def test_paper_design_is_the_papers(paper_design):
    d = paper_design
    assert d.r == 2.33 and d.eps == 0.01
    assert d.theta == pytest.approx((0.63, 0.66), abs=1e-12)
    assert [round(x, 2) for x in d.r_bar] == [3.81, 3.88]


def test_optimal_design_is_the_solvers_default(paper_design):
    d = rp.make_design("optimal")
    assert d.objective == OBJECTIVE_MINIMAX
    # what AvoidanceShield solves with design=None on the Sec. V env
    ref = shields.AvoidanceShield(colav_v0.parallel_env(scenario="paper")).design
    assert d.to_dict() == ref.to_dict()
    assert max(d.r_bar) <= max(paper_design.r_bar)


@pytest.mark.parametrize("seed", [0, 3])
def test_example_stays_outside_omega_and_reaches_goals(seed, paper_design):
    ep = rp.simulate(seed, paper_design, substeps=10)
    assert ep.t[-1] == pytest.approx(20.0)
    # info["min_distance"] is the minimum over every physics substep
    assert ep.min_distance[-1] > paper_design.r
    assert ep.min_distance[-1] <= ep.distance.min() + 1e-12
    assert ep.goal_time is not None and ep.goal_time <= 20.0
    assert ep.goal_error[-1].max() < 0.01
    # the noise breaks the symmetry: the agents slide past each other off the diagonal
    assert np.max(np.abs(ep.q[..., 0] - ep.q[..., 1])) > 1.0


def test_without_the_shield_the_example_collides():
    """The safety test above is not vacuous: the same objective, unshielded, collides."""
    env = colav_v0.parallel_env(scenario="paper", max_cycles=400)
    obs, _ = env.reset(seed=0)
    collided = False
    while env.agents:
        actions = {a: goal_policy(obs[a], kp=rp.KP, mu_bar=rp.MU_BAR) for a in env.agents}
        obs, _, _, _, infos = env.step(actions)
        collided |= bool(infos["agent_0"]["collision"])
    assert collided
    assert infos["agent_0"]["min_distance"] <= env.unwrapped.config.r_star


def test_noise_free_symmetric_swap_is_safe_but_stalls(paper_design):
    ep = rp.simulate(0, paper_design, substeps=10, exact=True)
    assert ep.t[-1] == pytest.approx(20.0)
    assert ep.min_distance[-1] > paper_design.r
    assert ep.goal_time is None  # neither reaches the goal in 20 s ...
    assert np.linalg.norm(ep.v[-1], axis=-1).max() < rp.STALL_SPEED  # ... because they came to rest
    assert ep.goal_error[-1].min() > 1.0
    # nothing breaks the symmetry: the motion stays exactly on the line x = y
    assert np.array_equal(ep.q[..., 0], ep.q[..., 1])


def test_cli_end_to_end(tmp_path):
    out = tmp_path / "paper"
    summary = rp.main(["--out", str(out), "--seeds", "0", "--gif-every", "10"])
    names = {"fig4_trajectories.png", "fig5_distance.png", "summary.json", "paper.gif"}
    assert {p.name for p in out.iterdir()} == names  # and no temporary files left over
    for name in ("fig4_trajectories.png", "fig5_distance.png"):
        with Image.open(out / name) as im:
            assert im.format == "PNG"
            arr = np.asarray(im.convert("RGB"))
        assert arr.shape[0] > 300 and arr.shape[1] > 500
        assert arr.std() > 10  # not a blank canvas
    with Image.open(out / "paper.gif") as im:
        assert im.n_frames > 10
    data = json.loads((out / "summary.json").read_text())
    assert data == json.loads(json.dumps(summary))
    assert {"paper", "setup", "design", "runs", "noise_free", "all_outside_omega"} <= set(data)
    assert data["design"]["r"] == 2.33
    assert [(r["seed"], r["substeps"]) for r in data["runs"]] == [(0, 10), (0, 50)]
    keys = {
        "min_distance",
        "min_distance_time",
        "final_goal_error",
        "goal_time",
        "entered_omega",
    }
    for row in data["runs"]:
        assert keys <= set(row)
        assert not row["entered_omega"] and row["min_distance"] > 2.33
        assert row["goal_time"] is not None
    assert data["noise_free"]["stalled"] is True
    assert data["noise_free"]["min_distance"] > 2.33


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--seeds", "-1"], "--seeds must be >= 0"),
        (["--seeds", "1", "1"], "duplicates"),
        (["--substeps", "0"], "--substeps must be >= 1"),
        (["--gif-every", "0"], "--gif-every must be >= 1"),
        (["--design", "best"], "invalid choice"),
    ],
)
def test_bad_arguments_exit_with_a_message(argv, message, capsys):
    with pytest.raises(SystemExit) as exc:
        rp.parse_args(argv)
    assert exc.value.code == 2
    assert message in capsys.readouterr().err


def test_out_must_not_be_a_file(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(SystemExit):
        rp.parse_args(["--out", str(f)])
    assert "is not a directory" in capsys.readouterr().err
