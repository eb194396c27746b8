"""train.figures.plot_trajectories: what it draws, its legend and axes, and its checks."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from matplotlib.patches import Circle  # noqa: E402

from train.figures import agent_color, closest_approach, plot_trajectories  # noqa: E402

R, R_BAR = 2.3, (3.8, 3.9)


def crossing(n_dof: int = 2, n_agents: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Agents passing on parallel lines 3 m apart, level (3 m apart) at sample 5 of 11."""
    s = np.linspace(-6.0, 6.0, 11)
    traj = np.zeros((11, n_agents, n_dof))
    for i in range(n_agents):
        sign = 1.0 if i % 2 == 0 else -1.0
        traj[:, i, 0] = sign * s - 1.2  # both at x = -1.2 at s = 0 (k = 5)
        if n_dof > 1:
            traj[:, i, 1] = 3.0 * i
    goals = traj[-1] + 1.0
    return traj, goals


@pytest.fixture
def ax():
    fig, ax = plt.subplots()
    yield ax
    plt.close(fig)


def labels(ax) -> list[str]:
    return [t.get_text() for t in ax.get_legend().get_texts()]


def test_legend_names_starts_goals_omega_and_w_with_their_values(ax):
    traj, goals = crossing()
    plot_trajectories(ax, traj, goals=goals, r=R, r_bar=R_BAR, dt=0.05)
    k, _, _, d = closest_approach(traj)
    assert labels(ax) == [
        "agent_0",
        "agent_1",
        "start",
        "goal",
        f"closest approach: {d:.2f} m at t = {k * 0.05:.2f} s",
        "Ω at closest approach (r = 2.30 m)",
        "$W_i$ at closest approach ($\\bar r_i$ = 3.80, 3.90 m)",
    ]
    assert ax.get_xlabel() == "x [m]" and ax.get_ylabel() == "y [m]"


def test_omega_and_w_are_drawn_around_both_agents_at_the_closest_approach(ax):
    traj, goals = crossing()
    plot_trajectories(ax, traj, goals=goals, r=R, r_bar=R_BAR)
    k, i, j, d = closest_approach(traj)
    assert (k, i, j, d) == (5, 0, 1, pytest.approx(3.0))
    circles = sorted(
        (
            round(c.radius, 6),
            tuple(np.round(c.center, 6)),
            tuple(np.round(c.get_edgecolor()[:3], 6)),
        )
        for c in ax.patches
        if isinstance(c, Circle)
    )
    want = sorted(
        (round(rad, 6), tuple(np.round(traj[5, a], 6)), tuple(np.round(agent_color(a), 6)))
        for a in (0, 1)
        for rad in (R, R_BAR[a])
    )
    assert circles == want


def test_starts_goals_and_paths_are_at_their_positions(ax):
    traj, goals = crossing()
    plot_trajectories(ax, traj, goals=goals, r=R, r_bar=R_BAR)
    points = {
        (line.get_marker(), tuple(np.round(np.ravel(line.get_xydata())[:2], 6)))
        for line in ax.lines
        if len(line.get_xdata()) == 1
    }
    for a in (0, 1):
        assert ("o", tuple(traj[0, a])) in points  # start
        assert ("x", tuple(goals[a])) in points  # goal
    paths = [line for line in ax.lines if line.get_label() in ("agent_0", "agent_1")]
    np.testing.assert_array_equal(paths[1].get_xydata(), traj[:, 1])


def test_without_goals_or_r_bar_the_legend_leaves_them_out(ax):
    traj, _ = crossing()
    plot_trajectories(ax, traj, goals=None, r=R)
    got = labels(ax)
    assert "goal" not in got and not any("W_i" in s for s in got)
    assert not [p for p in ax.patches if isinstance(p, Circle) and p.radius != R]


def test_shared_legend_handles_carry_no_episode_numbers(ax):
    traj, goals = crossing()
    handles = plot_trajectories(ax, traj, goals=goals, r=R, r_bar=R_BAR, dt=0.05, legend=False)
    assert ax.get_legend() is None
    assert "closest approach" in [h.get_label() for h in handles]
    other, _ = crossing()
    other[:, 1, 1] += 1.0  # another episode, another closest distance
    fig2, ax2 = plt.subplots()
    h2 = plot_trajectories(ax2, other, goals=goals, r=R, r_bar=R_BAR, dt=0.05, legend=False)
    plt.close(fig2)
    assert [h.get_label() for h in handles] == [h.get_label() for h in h2]


def test_n_agents_marks_the_closest_pair(ax):
    traj, goals = crossing(n_agents=3)
    traj[:, 2] += np.array([0.0, 10.0])  # agent 2 far away
    plot_trajectories(ax, traj, goals=goals, r=R, r_bar=(3.8, 3.9, 4.0))
    assert closest_approach(traj)[1:3] == (0, 1)
    omega = [p for p in ax.patches if isinstance(p, Circle) and p.radius == R]
    assert len(omega) == 2


@pytest.mark.parametrize(
    ("n_dof", "xlabel"), [(1, "x [m]"), (3, "$q_1$ [m] (first two of n axes)")]
)
def test_other_dof_are_labelled_in_metres(ax, n_dof, xlabel):
    traj, goals = crossing(n_dof=n_dof)
    plot_trajectories(ax, traj, goals=goals, r=R)
    assert ax.get_xlabel() == xlabel and "[m]" in ax.get_ylabel()


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"traj": np.zeros((5, 1, 2))}, r"N >= 2 agents, got shape \(5, 1, 2\)"),
        ({"traj": np.zeros((5, 2))}, r"shape \(T, N, n\)"),
        (
            {"traj": np.full((3, 2, 2), np.nan)},
            r"finite, got nan at \(t, agent, axis\) = \(0, 0, 0\)",
        ),
        ({"goals": np.zeros((3, 2))}, r"goals must be a finite \(N, n\) = \(2, 2\) .* \(3, 2\)"),
        ({"r": 0.0}, "r must be a finite radius > 0 .* got 0.0"),
        ({"r_bar": (3.8,)}, r"r_bar must be \(N,\) = \(2,\) .* got \[3.8\]"),
        ({"r_bar": (3.8, -1.0)}, "r_bar must be"),
        ({"dt": 0.0}, "dt must be finite and > 0"),
    ],
)
def test_bad_input_raises_naming_the_value(ax, kwargs, message):
    traj, goals = crossing()
    args = {"traj": traj, "goals": goals, "r": R, "r_bar": R_BAR, "dt": 0.05, **kwargs}
    with pytest.raises(ValueError, match=message):
        plot_trajectories(ax, args.pop("traj"), **args)
