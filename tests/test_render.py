"""Tests for colav_env.render: frames, scene validation, GIF writing, the human viewer."""

from __future__ import annotations

import dataclasses
import re
import sys
import warnings

import numpy as np
import pytest
from PIL import Image

from colav_env.render import (
    AGENT_COLORS,
    HumanViewer,
    RenderScene,
    _key_layout,
    render_rgb,
    save_gif,
)

# extent (-10, 10, -10, 10) on 600 x 600 px: 30 px per metre, no letterbox.
SCALE = 30.0


def to_px(x: float, y: float) -> tuple[int, int]:
    """World metres -> (row, col) for the square test extent."""
    return int((10.0 - y) * SCALE), int((x + 10.0) * SCALE)


def make_scene(**overrides) -> RenderScene:
    """Two agents at (-5, 1) and (5, 1) (off the 2 m grid lines), full shield drawing."""
    pos = np.array([[-5.0, 1.0], [5.0, 1.0]])
    t = np.linspace(0.0, 1.0, 10)[:, None, None]
    fields = dict(
        positions=pos,
        goals=np.array([[7.0, -7.0], [-7.0, -7.0]]),
        trails=pos[None] + t * np.array([0.0, 3.0]),
        measured=pos[::-1] + 0.2,
        r_star=0.5,
        r=1.0,
        r_bar=np.array([2.0, 2.5]),
        R=np.array([3.5, 4.0]),
        extent=(-10.0, 10.0, -10.0, 10.0),
        time=1.5,
        collided=False,
    )
    fields.update(overrides)
    return RenderScene(**fields)


def plain(scene: RenderScene, **kwargs) -> np.ndarray:
    """The frame without the key: for tests that diff two scenes whose keys differ (the key
    lists what is drawn) or that look at pixels under the key's corner."""
    return render_rgb(scene, legend=False, **kwargs)


def changed(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(H, W) bool mask of pixels that differ."""
    return np.any(a != b, axis=-1)


def dist_from(mask: np.ndarray, x: float, y: float) -> np.ndarray:
    """Pixel distances [px] of the True pixels of ``mask`` from world point (x, y)."""
    rows, cols = np.nonzero(mask)
    r0, c0 = (10.0 - y) * SCALE, (x + 10.0) * SCALE
    return np.hypot(rows + 0.5 - r0, cols + 0.5 - c0)


# ---------------------------------------------------------------------------------------
# render_rgb
# ---------------------------------------------------------------------------------------


def test_shape_and_dtype():
    img = render_rgb(make_scene(), width=320, height=200)
    assert img.shape == (200, 320, 3)
    assert img.dtype == np.uint8


def test_deterministic():
    a = render_rgb(make_scene())
    b = render_rgb(make_scene())
    assert a.tobytes() == b.tobytes()


def test_agents_drawn_at_their_positions_with_their_colours():
    img = render_rgb(make_scene())
    for i, (x, y) in enumerate([(-5.0, 1.0), (5.0, 1.0)]):
        assert tuple(img[to_px(x, y)]) == AGENT_COLORS[i]


def test_letterbox_keeps_equal_aspect():
    # 20 m x 10 m on 600 x 600: 30 px/m, plot is 600 x 300 centred vertically.
    scene = make_scene(extent=(-10.0, 10.0, -5.0, 5.0), positions=[[-5.0, 1.0], [4.0, -3.0]])
    img = render_rgb(scene)
    assert tuple(img[10, 300]) == tuple(img[590, 300]) != (255, 255, 255)  # bars
    assert tuple(img[150 + int(4 * SCALE), int(5 * SCALE)]) == AGENT_COLORS[0]
    assert tuple(img[150 + int(8 * SCALE), int(14 * SCALE)]) == AGENT_COLORS[1]


@pytest.mark.parametrize(
    ("field", "off", "radius"),
    [("r", None, lambda s, i: s.r), ("r_bar", None, lambda s, i: s.r_bar[i])],
)
def test_shield_circles_drawn_at_their_radius(field, off, radius):
    scene = make_scene()
    diff = changed(plain(scene), plain(dataclasses.replace(scene, **{field: off})))
    assert diff.sum() > 100
    # every changed pixel lies on one of the two circles around the agents
    d0 = dist_from(diff, -5.0, 1.0) - radius(scene, 0) * SCALE
    d1 = dist_from(diff, 5.0, 1.0) - radius(scene, 1) * SCALE
    assert np.all(np.minimum(np.abs(d0), np.abs(d1)) < 3.0)
    # and both circles contribute
    assert np.sum(np.abs(d0) < 3.0) > 50 and np.sum(np.abs(d1) < 3.0) > 50


def test_detection_circles_are_dashed_at_radius_R():
    scene = make_scene(r=None, r_bar=None, trails=np.zeros((0, 2, 2)), measured=None)
    diff = changed(plain(scene), plain(dataclasses.replace(scene, R=[np.inf, np.inf])))
    d0 = dist_from(diff, -5.0, 1.0) - 3.5 * SCALE
    assert np.all(np.abs(d0[np.abs(d0) < 20]) < 2.0)
    # dashed: walking around the circle finds both drawn and undrawn stretches
    ang = np.linspace(0.0, 2 * np.pi, 720, endpoint=False)
    rows = np.round((10.0 - 1.0 - 3.5 * np.sin(ang)) * SCALE - 0.5).astype(int)
    cols = np.round((-5.0 + 10.0 + 3.5 * np.cos(ang)) * SCALE - 0.5).astype(int)
    on = np.array(
        [diff[r - 1 : r + 2, c - 1 : c + 2].any() for r, c in zip(rows, cols, strict=True)]
    )
    assert 0.3 < on.mean() < 0.9


def test_antitarget_disc_is_light_fill():
    img = render_rgb(make_scene(r=None, r_bar=None, R=[np.inf, np.inf], measured=None))
    inside = img[to_px(-5.0 + 0.7 * 0.5, 1.0)].astype(int)
    outside = img[to_px(-5.0 + 1.3 * 0.5, 1.0)]
    assert tuple(outside) == (255, 255, 255)
    assert np.all(inside < 255)  # tinted...
    assert np.all(inside > np.array(AGENT_COLORS[0]))  # ...lighter than the agent colour


def test_trails_goals_and_measurements_drawn():
    base = make_scene()
    img = plain(base)  # the goal (7, -7) lies under the key's corner
    no_trail = plain(dataclasses.replace(base, trails=np.zeros((0, 2, 2))))
    r, c = to_px(-5.0, 3.4)  # along agent_0's trail, clear of its circles
    assert changed(img, no_trail)[r - 1 : r + 2, c - 1 : c + 2].any()
    moved_goals = plain(dataclasses.replace(base, goals=[[7.0, 7.0], [-7.0, 7.0]]))
    assert tuple(img[to_px(7.0, -7.0)]) != (255, 255, 255)
    assert tuple(moved_goals[to_px(7.0, -7.0)]) == (255, 255, 255)
    no_meas = plain(dataclasses.replace(base, measured=None))
    diff = changed(img, no_meas)
    assert diff.any()
    near0, near1 = dist_from(diff, 5.2, 1.2) < 8, dist_from(diff, -4.8, 1.2) < 8
    assert np.all(near0 | near1) and near0.any() and near1.any()  # two small markers
    hollow = to_px(5.2, 1.2)
    assert tuple(img[hollow]) == tuple(no_meas[hollow])  # hollow: centre not painted


def test_all_nan_measurement_row_means_not_drawn():
    base = make_scene()
    nan = render_rgb(dataclasses.replace(base, measured=np.full((2, 2), np.nan)))
    assert nan.tobytes() == render_rgb(dataclasses.replace(base, measured=None)).tobytes()


def test_collided_is_red():
    base = make_scene()
    img = render_rgb(dataclasses.replace(base, collided=True))
    ok = render_rgb(base)
    r, g, b = (int(v) for v in img[0, 0])
    assert r > 150 and g < 100 and b < 100  # red outline
    r, g, b = (int(v) for v in img[to_px(-9.0, 9.0)])
    assert r > g and r > b  # red tint over the background
    assert tuple(ok[to_px(-9.0, 9.0)]) == (255, 255, 255)


def test_time_label_drawn():
    a = render_rgb(make_scene(time=0.0))
    b = render_rgb(make_scene(time=12.75))
    diff = changed(a, b)
    assert diff.any()
    rows, cols = np.nonzero(diff)
    assert rows.max() < 40 and cols.max() < 150  # top-left corner only


def test_grid_every_two_metres():
    img = render_rgb(make_scene(r=None, r_bar=None, R=[np.inf, np.inf], measured=None))
    on_line, off_line = img[to_px(3.0, 6.0)], img[to_px(3.0, 5.0)]
    assert tuple(off_line) == (255, 255, 255)
    assert tuple(on_line) != (255, 255, 255)


def test_n3_renders_projection_on_first_two_axes():
    s2 = make_scene()
    lift = dict(positions=s2.positions, goals=s2.goals, measured=s2.measured)
    lifted = {
        k: np.concatenate([v, np.full((*v.shape[:-1], 1), 7.0)], axis=-1) for k, v in lift.items()
    }
    trails3 = np.concatenate([s2.trails, np.full((*s2.trails.shape[:2], 1), -3.0)], axis=-1)
    s3 = dataclasses.replace(s2, trails=trails3, **lifted)
    assert s3.n_dof == 3
    assert render_rgb(s3).tobytes() == render_rgb(s2).tobytes()


def test_n1_draws_on_the_x_axis():
    s1 = make_scene(
        positions=[[-5.0], [5.0]],
        goals=[[7.0], [-7.0]],
        trails=np.zeros((0, 2, 1)),
        measured=None,
    )
    img = render_rgb(s1)
    assert tuple(img[to_px(-5.0, 0.0)]) == AGENT_COLORS[0]


def test_offscreen_agent_circle_drawn_where_it_crosses_the_canvas():
    # agent 1000 m away (up-left); its Omega of radius 1000 m passes through the origin
    scene = make_scene(
        positions=[[-600.0, 800.0], [1e9, 1e9]],
        trails=np.array([[[-600.0, 800.0], [1e9, 1e9]], [[-599.0, 800.0], [-1e9, 0.0]]]),
        r=1000.0,
        r_bar=None,
        R=[np.inf, np.inf],
        measured=None,
    )
    img = render_rgb(scene)
    assert np.any(np.all(img[295:306, 296:305] == AGENT_COLORS[0], axis=-1))
    no_r = render_rgb(dataclasses.replace(scene, r=None))
    assert not np.any(np.all(no_r[295:306, 296:305] == AGENT_COLORS[0], axis=-1))


# ---------------------------------------------------------------------------------------
# the key (legend) and scale bar
# ---------------------------------------------------------------------------------------


def box_mask(box: tuple[int, int, int, int], shape=(600, 600)) -> np.ndarray:
    x0, y0, x1, y1 = box
    mask = np.zeros(shape, dtype=bool)
    mask[y0:y1, x0:x1] = True
    return mask


def test_key_is_on_by_default_and_changes_only_its_corner_box():
    scene = make_scene()
    with_key, without = render_rgb(scene), render_rgb(scene, legend=False)
    assert with_key.shape == without.shape == (600, 600, 3)  # the frame keeps its size
    diff = changed(with_key, without)
    layout = _key_layout(scene, 600, 600)
    x0, y0, x1, y1 = layout.box
    assert 300 <= x0 < x1 <= 600 and 300 <= y0 < y1 <= 600  # bottom-right, < 1/4 of the frame
    assert diff.sum() > 2000  # drawn: a box of text, symbols and the bar
    assert not np.any(diff & ~box_mask(layout.box))  # nothing outside the box changes
    # inside, every row is drawn: each band of rows has ink
    ink = diff[y0:y1, x0:x1].any(axis=1)
    assert ink.mean() > 0.5


def test_key_is_deterministic_and_independent_of_time():
    scene = make_scene()
    assert render_rgb(scene).tobytes() == render_rgb(make_scene()).tobytes()
    late = dataclasses.replace(scene, time=99.25, positions=[[-4.0, 2.0], [4.0, 0.0]])
    box = box_mask(_key_layout(scene, 600, 600).box)
    assert _key_layout(late, 600, 600).box == _key_layout(scene, 600, 600).box
    # the key's own pixels (where it covers the scene opaquely enough) are the same:
    # the box's content depends on what is drawn and the radii, not on where agents are
    a = changed(render_rgb(scene), plain(scene)) & box
    b = changed(render_rgb(late), plain(late)) & box
    assert np.array_equal(a, b)


def test_key_lists_what_is_drawn_with_the_radii():
    def texts(scene):
        return [(r.symbol, "".join(t for t, _ in r.label)) for r in _key_layout(
            scene, 600, 600).rows]  # fmt: skip

    full = texts(make_scene())
    assert [s for s, _ in full] == [
        "agent", "agent", "goal", "trail", "measured", "antitarget", "omega", "w", "d",
    ]  # fmt: skip
    labels = dict(full[2:])
    assert [t for s, t in full[:2]] == ["agent_0", "agent_1"]
    assert labels["antitarget"] == "r* = 0.50 m (antitarget)"
    assert labels["omega"] == "Omega: r = 1.00 m"
    assert labels["w"] == "Wi: ri = 2.00, 2.50 m"  # W_i: r̄_i (subscript, overbar)
    assert labels["d"] == "Di: Ri = 3.5, 4 m"
    bare = make_scene(r=None, r_bar=None, R=[np.inf, np.inf], measured=None,
                      trails=np.zeros((0, 2, 2)))  # fmt: skip
    assert [s for s, _ in texts(bare)] == ["agent", "agent", "goal", "antitarget"]
    obst = make_scene(obstacles=[[0.0, -5.0, 1.0]])
    assert texts(obst)[-1] == ("obstacle", "static obstacle")
    # what the key lists shows in its pixels: fewer rows, a smaller box
    assert _key_layout(bare, 600, 600).box[1] > _key_layout(make_scene(), 600, 600).box[1]


def longest_run(mask: np.ndarray) -> int:
    """Longest horizontal run of True pixels in any row of ``mask``."""
    best = 0
    for row in mask:
        padded = np.concatenate([[0], row.astype(np.int8), [0]])
        edges = np.flatnonzero(np.diff(padded))
        if len(edges):
            best = max(best, int(np.max(edges[1::2] - edges[::2])))
    return best


@pytest.mark.parametrize(
    ("half", "size", "metres"),
    [
        (10.0, (600, 600), 2),  # 30 px/m: at most 4 m -> 2 m = 60 px
        (12.0, (600, 600), 2),  # 25 px/m: 2 m = 50 px (the env's paper scene)
        (7.0, (600, 600), 2),  # 42.86 px/m: 85.7 px
        (15.0, (600, 600), 5),  # 20 px/m: at most 6 m -> 5 m = 100 px
        (25.0, (600, 600), 10),  # 12 px/m: at most 10 m -> 10 m = 120 px
        (60.0, (600, 600), 20),  # 5 px/m: 100 px
        (1.0, (600, 600), 0.2),  # 300 px/m: 60 px
        (10.0, (800, 400), 2),  # 20 x 10 m on 800 x 400: 40 px/m, at most 4 m -> 80 px
    ],
)
def test_scale_bar_is_a_round_length_at_the_frames_scale(half, size, metres):
    width, height = size
    ext = (-half, half, -half / 2, half / 2) if width != height else (-half, half, -half, half)
    scene = make_scene(extent=ext, positions=[[0.0, 0.0], [0.1 * half, 0.1 * half]],
                       trails=np.zeros((0, 2, 2)))  # fmt: skip
    px_per_m = min(width / (ext[1] - ext[0]), height / (ext[3] - ext[2]))
    layout = _key_layout(scene, width, height)
    assert layout.scale_m == pytest.approx(metres)
    assert layout.scale_label == f"{metres:g} m"
    img = render_rgb(scene, width=width, height=height)
    # the bar is the only pure black in the frame (text is dark grey, anti-aliased)
    black = np.all(img == 0, axis=-1)
    assert not np.any(np.all(plain(scene, width=width, height=height) == 0, axis=-1))
    assert not np.any(black & ~box_mask(layout.box, (height, width)))
    assert abs(longest_run(black) - metres * px_per_m) <= 1.0


def test_small_frames_leave_out_what_does_not_fit():
    scene = make_scene()
    # 120 x 90: the legend would cover more than half the frame; the scale bar alone fits
    small = _key_layout(scene, 120, 90)
    assert small.rows == () and small.scale_m is not None
    img = render_rgb(scene, width=120, height=90)
    assert img.shape == (90, 120, 3)
    diff = changed(img, plain(scene, width=120, height=90))
    assert diff.any() and not np.any(diff & ~box_mask(small.box, (90, 120)))
    # 16 x 16: nothing fits, nothing is drawn
    assert _key_layout(scene, 16, 16) is None
    assert render_rgb(scene, width=16, height=16).tobytes() == plain(
        scene, width=16, height=16).tobytes()  # fmt: skip


def test_collided_frame_keeps_its_red_outline_over_the_key():
    img = render_rgb(make_scene(collided=True))
    r, g, b = (int(v) for v in img[599, 599])  # the key's corner is inside the outline
    assert r > 150 and g < 100 and b < 100


@pytest.mark.parametrize(
    ("field", "value", "shape"),
    [
        ("positions", np.zeros(3), "(3,)"),
        ("goals", np.zeros((3, 2)), "(3, 2)"),
        ("trails", np.zeros((4, 2)), "(4, 2)"),
        ("trails", np.zeros((4, 2, 3)), "(4, 2, 3)"),
        ("measured", np.zeros((2, 3)), "(2, 3)"),
        ("r_bar", np.ones(3), "(3,)"),
        ("R", np.ones((2, 1)), "(2, 1)"),
        ("extent", (0.0, 1.0, 0.0), "(3,)"),
    ],
)
def test_bad_shapes_raise(field, value, shape):
    with pytest.raises(ValueError, match=rf"RenderScene\.{field}.*{re.escape(shape)}"):
        make_scene(**{field: value})


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("r", 0.0),
        ("r_star", -1.0),
        ("r_bar", [1.0, np.nan]),
        ("R", [1.0, -2.0]),
        ("extent", (1.0, 0.0, 0.0, 1.0)),
        ("positions", [[np.nan, 0.0], [1.0, 1.0]]),
        ("measured", [[np.nan, 0.0], [1.0, 1.0]]),
        ("time", np.inf),
    ],
)
def test_bad_values_raise(field, value):
    with pytest.raises(ValueError, match=rf"RenderScene\.{field}"):
        make_scene(**{field: value})


def test_scene_arrays_are_read_only_copies():
    pos = np.array([[-5.0, 1.0], [5.0, 1.0]])
    scene = make_scene(positions=pos)
    pos[0, 0] = 99.0
    assert scene.positions[0, 0] == -5.0
    with pytest.raises(ValueError):
        scene.positions[0, 0] = 1.0


def test_bad_size_raises():
    with pytest.raises(ValueError, match="width"):
        render_rgb(make_scene(), width=0)


# ---------------------------------------------------------------------------------------
# save_gif
# ---------------------------------------------------------------------------------------


def solid_frames(k: int, shape=(24, 32, 3)) -> list[np.ndarray]:
    return [np.full(shape, (40 * i, 255 - 40 * i, 100), dtype=np.uint8) for i in range(k)]


def test_save_gif_writes_readable_looping_gif(tmp_path):
    frames = solid_frames(4)
    out = save_gif(frames, tmp_path / "ep.gif", fps=20)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ep.gif"]  # no temp files left
    with Image.open(out) as gif:
        assert gif.format == "GIF"
        assert gif.n_frames == 4
        assert gif.size == (32, 24)
        assert gif.info["loop"] == 0
        assert gif.info["duration"] == 50
        for k in range(4):
            gif.seek(k)
            assert gif.convert("RGB").getpixel((0, 0)) == tuple(int(v) for v in frames[k][0, 0])


def test_save_gif_of_rendered_frames(tmp_path):
    frames = [render_rgb(make_scene(time=0.1 * k), width=120, height=90) for k in range(3)]
    with Image.open(save_gif(frames, tmp_path / "r.gif")) as gif:
        assert gif.n_frames == 3


def test_save_gif_failure_leaves_old_file_and_no_temp(tmp_path, monkeypatch):
    dest = tmp_path / "ep.gif"
    dest.write_bytes(b"old")

    def broken_save(self, fp, *args, **kwargs):
        fp.write(b"GIF89a-partial")
        raise OSError("disk full")

    monkeypatch.setattr(Image.Image, "save", broken_save)
    with pytest.raises(OSError, match="disk full"):
        save_gif(solid_frames(2), dest)
    assert dest.read_bytes() == b"old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ep.gif"]


def test_save_gif_empty_raises(tmp_path):
    with pytest.raises(ValueError, match="empty"):
        save_gif([], tmp_path / "x.gif")
    assert not any(tmp_path.iterdir())


def test_save_gif_shape_mismatch_names_index_and_shapes(tmp_path):
    frames = solid_frames(3)
    frames[2] = np.zeros((10, 32, 3), dtype=np.uint8)
    with pytest.raises(ValueError, match=r"frames\[2\].*\(10, 32, 3\).*\(24, 32, 3\)"):
        save_gif(frames, tmp_path / "x.gif")
    assert not any(tmp_path.iterdir())


def test_save_gif_rejects_non_uint8_rgb(tmp_path):
    with pytest.raises(ValueError, match=r"frames\[0\].*float64"):
        save_gif([np.zeros((4, 4, 3))], tmp_path / "x.gif")
    with pytest.raises(ValueError, match=r"frames\[0\].*\(4, 4\)"):
        save_gif([np.zeros((4, 4), dtype=np.uint8)], tmp_path / "x.gif")


# ---------------------------------------------------------------------------------------
# HumanViewer
# ---------------------------------------------------------------------------------------


@pytest.mark.filterwarnings("ignore::UserWarning")
def test_human_viewer_shows_and_updates_frames(monkeypatch):
    plt = pytest.importorskip("matplotlib.pyplot")
    plt.switch_backend("Agg")
    # pretend Agg can show a window, to exercise the drawing path headless
    monkeypatch.setattr(HumanViewer, "_non_interactive_backend", staticmethod(lambda fig: None))
    viewer = HumanViewer(fps=1000)
    a, b = solid_frames(2)
    viewer.show(a)
    fig = viewer._fig
    assert plt.fignum_exists(fig.number)
    np.testing.assert_array_equal(viewer._image.get_array(), a)
    viewer.show(b)
    assert viewer._fig is fig  # same window, updated
    np.testing.assert_array_equal(viewer._image.get_array(), b)
    viewer.close()
    assert not plt.fignum_exists(fig.number)
    viewer.close()  # idempotent


def test_human_viewer_without_matplotlib_says_how_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "matplotlib.pyplot", None)
    with pytest.raises(ImportError, match=r"pip install -e '\.\[train\]'"):
        HumanViewer().show(solid_frames(1)[0])


def test_human_viewer_headless_warns_once_and_draws_nothing(monkeypatch):
    plt = pytest.importorskip("matplotlib.pyplot")
    plt.switch_backend("Agg")
    plt.close("all")
    pauses = []
    monkeypatch.setattr(plt, "pause", lambda interval: pauses.append(interval))
    viewer = HumanViewer(fps=1000)
    a, b = solid_frames(2)
    with pytest.warns(UserWarning, match=r"(?i)backend 'agg' is non-interactive.*rgb_array"):
        viewer.show(a)
    assert viewer.headless_backend.lower() == "agg"
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the second frame: no second warning
        viewer.show(b)
    assert plt.get_fignums() == [] and viewer._fig is None  # no window drawn to Agg
    assert pauses == []  # and no time spent pausing for it
    with pytest.raises(ValueError, match="uint8"):
        viewer.show(a.astype(np.float32))  # frames are still checked
    viewer.close()


def test_human_render_mode_of_the_env_warns_headless():
    plt = pytest.importorskip("matplotlib.pyplot")
    plt.switch_backend("Agg")
    from colav_env import colav_v0

    env = colav_v0.parallel_env(render_mode="human", scenario="paper", max_cycles=3)
    env.reset(seed=0)
    actions = {a: np.zeros(2, np.float32) for a in env.agents}
    with pytest.warns(UserWarning, match="render_mode='human' cannot show anything"):
        env.step(actions)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env.step(actions)
    env.close()
