"""End-to-end: the paper's Sec. V example (train/reproduce_paper.py)."""

from __future__ import annotations

import json
from types import SimpleNamespace

import matplotlib.pyplot as plt
import numpy as np
import pytest
from matplotlib.colors import to_hex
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


def fig5_series(ax) -> list[tuple[str, str, str]]:
    """(label, colour as hex, line style) of every labelled line of a Fig. 5 panel."""
    return [
        (ln.get_label(), to_hex(ln.get_color()), str(ln.get_linestyle()))
        for ln in ax.lines
        if not ln.get_label().startswith("_")
    ]


def test_fig5_marks_the_conflict_radii_and_is_in_metres():
    fig = rp.fig5_figure(synthetic_episode(), FIG_DESIGN)
    try:
        ax, zoom = fig.axes  # the full run, and the zoom on the closest approach
        texts = legend_texts(ax)
        assert "Ω: distance ≤ r = 2.330 m" in texts and "r* = 1.000 m (antitarget)" in texts
        assert "$\\bar{r}_1$ = 3.810 m ($W_1$)" in texts
        assert "$\\bar{r}_2$ = 3.880 m ($W_2$)" in texts
        assert "closest approach (over substeps): 3.000 m at t ≈ 10.00 s" in texts
        for a in (ax, zoom):
            levels = {round(float(ln.get_ydata()[0]), 6) for ln in a.lines
                      if len(ln.get_ydata()) == 2}  # fmt: skip
            assert {1.0, 3.81, 3.88} <= levels  # r*, r̄_1, r̄_2 drawn as horizontal lines
            assert a.get_ylabel().endswith("[m]") and a.get_xlabel() == "t [s]"
    finally:
        plt.close(fig)


def test_fig5_every_series_has_its_own_colour_and_line_style_and_its_value():
    fig = rp.fig5_figure(synthetic_episode(), FIG_DESIGN)
    try:
        for a in fig.axes:
            series = fig5_series(a)
            assert len(series) == 5  # r*, r̄_1, r̄_2, the distance, the closest approach
            pairs = [(c, ls) for _, c, ls in series]
            assert len(set(pairs)) == len(pairs), series  # no two drawn alike
            by_value = {label: (c, ls) for label, c, ls in series}
            w1 = by_value["$\\bar{r}_1$ = 3.810 m ($W_1$)"]
            w2 = by_value["$\\bar{r}_2$ = 3.880 m ($W_2$)"]
            # they overlap at the full scale: style and colour both tell them apart
            assert w1[0] != w2[0] and w1[1] != w2[1]
            assert {w1[1], w2[1]} <= {"--", ":", "-."} and "-" not in {w1[1], w2[1]}
            labels = [label for label, _, _ in series]
            assert "r* = 1.000 m (antitarget)" in labels
            assert "‖q₁ − q₂‖, every 0.05 s" in labels
            assert any("3.000 m at t ≈ 10.00 s" in label for label in labels)
            # Ω is the only patch with a label, and it carries r
            (omega,) = [p.get_label() for p in a.patches if p.get_label()[:1] not in ("", "_")]
            assert omega == "Ω: distance ≤ r = 2.330 m"
    finally:
        plt.close(fig)


def test_fig5_conflict_radii_have_readable_direct_labels_and_a_zoom_that_separates_them():
    ep = synthetic_episode()
    fig = rp.fig5_figure(ep, FIG_DESIGN)
    try:
        fig.canvas.draw()
        renderer = fig.canvas.get_renderer()
        ax, zoom = fig.axes
        px = {}
        for a in (ax, zoom):
            lab = {t.get_text(): t for t in a.texts if "$W_" in t.get_text()}
            assert sorted(lab) == ["$\\bar{r}_1$ = 3.810 m ($W_1$)",
                                   "$\\bar{r}_2$ = 3.880 m ($W_2$)"]  # fmt: skip
            b1, b2 = (lab[k].get_window_extent(renderer) for k in sorted(lab))
            assert not b1.overlaps(b2)  # both readable
            assert b2.y0 >= b1.y1 - 0.5  # r̄_2 > r̄_1: its label is the upper one
            box = a.get_window_extent(renderer)
            for b, level in ((b1, 3.81), (b2, 3.88)):
                assert box.x0 <= b.x0 and b.x1 <= box.x1 and box.y0 <= b.y0 and b.y1 <= box.y1
                y = a.transData.transform((0.0, level))[1]
                assert min(abs(b.y0 - y), abs(b.y1 - y)) < 6  # next to its own line
            px[a] = np.diff(a.transData.transform([(0, 3.81), (0, 3.88)])[:, 1])[0]
        assert px[ax] < 3  # at the full scale the two lines are (nearly) one ...
        assert px[zoom] > 8  # ... the zoom draws them apart (here the minimum, 3 m, widens it)
        lo, hi = zoom.get_ylim()
        assert lo < 3.0 < 3.81 < 3.88 < hi  # the zoom holds the minimum and both radii
        assert zoom.get_xlim()[0] <= 10.0 <= zoom.get_xlim()[1]  # around its time
    finally:
        plt.close(fig)


def test_the_two_designs_write_to_different_default_directories():
    from train import reproduce_paper as rp

    assert rp.Args().out == "results/paper"
    assert rp.Args(design="optimal").out == "results/paper_optimal"
    assert rp.Args(design="optimal", out="x").out == "x"
