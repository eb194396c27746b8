"""End-to-end: the paper's Sec. V example (train/reproduce_paper.py)."""

from __future__ import annotations

import json
from types import SimpleNamespace

import matplotlib.pyplot as plt
import numpy as np
import pytest
from PIL import Image

import shields
from colav_env import colav_v0
from shields.conditions import OBJECTIVE_MINIMAX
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
    assert d.objective.startswith(OBJECTIVE_MINIMAX.split(" satisfying")[0])
    assert d.hold == 0.005  # solved for the env's own hold (docs/sampled_data.md)
    # what AvoidanceShield solves with design=None on the Sec. V env
    ref = shields.AvoidanceShield(colav_v0.parallel_env(scenario="paper")).design
    assert d.to_dict() == ref.to_dict()
    # in continuous time the solver's optimum is no worse than the paper's design
    cont = shields.design_for(colav_v0.parallel_env(scenario="paper"), hold=0.0, speed_margin=0)
    assert max(cont.r_bar) <= max(paper_design.r_bar)
    assert not paper_design.covers_hold(0.0) and paper_design.covers_hold(0.005)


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


# ---- figure legibility (synthetic episode: no simulation, no design solve) ---------------


def synthetic_episode() -> rp.Episode:
    """A swap along the diagonal that bows apart: closest (3 m) at t = 10 s, k = 200."""
    t = np.round(np.arange(401) * 0.05, 9)
    s = t / 20.0
    bow = 1.5 * np.sin(np.pi * s)[:, None] * np.array([-1.0, 1.0]) / np.sqrt(2.0)
    q0 = (-8 + 16 * s)[:, None] * np.ones(2) + bow  # off the diagonal, perpendicular to it
    q = np.stack([q0, -q0], axis=1)
    distance = np.linalg.norm(q[:, 0] - q[:, 1], axis=-1)
    return rp.Episode(
        seed=0,
        substeps=10,
        dt=0.05,
        t=t,
        q=q,
        v=np.gradient(q, 0.05, axis=0),
        goal=q[0, ::-1].copy(),
        R=np.array([5.5, 5.5]),
        distance=distance,
        min_distance=np.minimum.accumulate(distance),
        frames=[],
    )


FIG_DESIGN = SimpleNamespace(r=2.33, r_bar=(3.81, 3.88), r_star=1.0)


def legend_texts(ax) -> list[str]:
    return [t.get_text() for t in ax.get_legend().get_texts()]


def test_fig4_legend_names_every_mark_and_the_closest_approach():
    ep = synthetic_episode()
    fig = rp.fig4_figure(ep, FIG_DESIGN)
    try:
        left, right = fig.axes
        texts = legend_texts(left)
        for want in (
            "start of interval",
            "end of interval (regions drawn there)",
            "goal",
            "closest approach: 3.00 m at t ≈ 10.00 s",
            "Ω (r = 2.33 m)",
            "$W_i$ ($\\bar r_i$ = 3.81, 3.88 m)",
            "$D_i$ ($R_i$ = 5.5 m)",
        ):
            assert want in texts, (want, texts)
        for ax in (left, right):
            assert (ax.get_xlabel(), ax.get_ylabel()) == ("x [m]", "y [m]")
        # the closest approach is marked in the panel whose interval holds t = 10 s
        marks = [ln for ln in right.lines if ln.get_marker() == "D"]
        assert len(marks) == 1 and not [ln for ln in left.lines if ln.get_marker() == "D"]
        np.testing.assert_allclose(marks[0].get_xydata(), ep.q[200])
    finally:
        plt.close(fig)


def test_fig5_marks_the_conflict_radii_and_is_in_metres():
    fig = rp.fig5_figure(synthetic_episode(), FIG_DESIGN)
    try:
        (ax,) = fig.axes
        texts = legend_texts(ax)
        assert "Ω: ≤ r = 2.33 m" in texts and "r* = 1 m" in texts
        assert "$W_1$: ≤ $\\bar r_1$ = 3.81 m" in texts
        assert "$W_2$: ≤ $\\bar r_2$ = 3.88 m" in texts
        levels = {round(float(ln.get_ydata()[0]), 6) for ln in ax.lines if len(ln.get_ydata()) == 2}
        assert {1.0, 3.81, 3.88} <= levels  # r*, r̄_1, r̄_2 drawn as horizontal lines
        assert ax.get_ylabel().endswith("[m]") and ax.get_xlabel() == "t [s]"
    finally:
        plt.close(fig)


def test_the_two_designs_write_to_different_default_directories():
    from train import reproduce_paper as rp

    assert rp.Args().out == "results/paper"
    assert rp.Args(design="optimal").out == "results/paper_optimal"
    assert rp.Args(design="optimal", out="x").out == "x"
