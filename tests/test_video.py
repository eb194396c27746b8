"""MP4 video: colav_env.render.save_mp4 / record_episode, and gymnasium's RecordVideo on the
single-agent front (which needs moviepy, in the dev extra). Every video written here is read
back with imageio-ffmpeg's reader."""

from __future__ import annotations

import sys

import gymnasium
import imageio_ffmpeg as iio  # the train extra
import numpy as np
import pytest

from colav_env import colav_v0
from colav_env.render import EpisodeVideo, record_episode, render_rgb, save_mp4, scene_of
from shields import AvoidanceShield
from shields.single import GYMNASIUM_ID, register_gymnasium
from train.policies import EpisodeRandomPolicy, goal_policy

register_gymnasium()

# distinct, saturated colours: decoding a yuv420p video keeps them within a few levels
PALETTE = np.array(
    [(230, 30, 30), (30, 200, 30), (30, 30, 230), (240, 240, 20), (20, 220, 220), (200, 20, 200)],
    dtype=np.uint8,
)


def read_video(path) -> tuple[dict, list[np.ndarray]]:
    """(metadata, decoded RGB frames (H, W, 3) uint8) of an MP4 file."""
    gen = iio.read_frames(str(path))
    meta = next(gen)
    w, h = meta["size"]
    frames = [np.frombuffer(f, dtype=np.uint8).reshape(h, w, 3).copy() for f in gen]
    return meta, frames


def solid(k: int, h: int = 48, w: int = 64) -> np.ndarray:
    return np.broadcast_to(PALETTE[k % len(PALETTE)], (h, w, 3)).copy()


def leftovers(directory) -> list[str]:
    return sorted(p.name for p in directory.iterdir() if p.name.endswith(".tmp"))


# ---------------------------------------------------------------------- save_mp4
def test_save_mp4_writes_a_video_with_every_frame_in_order(tmp_path):
    path = save_mp4((solid(k) for k in range(12)), tmp_path / "v.mp4", fps=10)  # a generator
    assert path == tmp_path / "v.mp4"
    meta, frames = read_video(path)
    assert meta["codec"] == "h264" and meta["fps"] == 10.0 and meta["size"] == (64, 48)
    assert len(frames) == 12
    for k, f in enumerate(frames):
        err = np.abs(f.astype(int) - PALETTE[k % len(PALETTE)].astype(int))
        assert err.mean() < 12, (k, err.mean())  # frame k is colour k: order and content kept
    assert leftovers(tmp_path) == []


def test_save_mp4_of_rendered_frames_keeps_the_drawing(tmp_path):
    env = AvoidanceShield(colav_v0.parallel_env(render_mode="rgb_array", scenario="paper"))
    env.reset(seed=0)
    frame = env.render()
    _, (back,) = read_video(save_mp4([frame], tmp_path / "one.mp4"))
    assert back.shape == frame.shape == (600, 600, 3)
    assert np.abs(back.astype(int) - frame.astype(int)).mean() < 3


def test_save_mp4_failure_mid_stream_leaves_old_file_and_no_temp(tmp_path):
    dest = tmp_path / "v.mp4"
    save_mp4([solid(0), solid(1)], dest)
    before = dest.read_bytes()

    def broken():
        yield solid(2)
        yield solid(3)
        raise RuntimeError("policy crashed")

    with pytest.raises(RuntimeError, match="policy crashed"):
        save_mp4(broken(), dest)
    with pytest.raises(ValueError, match=r"frames\[2\] has shape \(48, 66, 3\)"):
        save_mp4([solid(0), solid(1), solid(2, w=66)], dest)
    assert dest.read_bytes() == before
    assert leftovers(tmp_path) == []


@pytest.mark.parametrize(
    ("frames", "kwargs", "message"),
    [
        ([], {}, "at least one frame"),
        ([solid(0, h=47)], {}, r"even width and height .* \(H, W\) = \(47, 64\)"),
        ([solid(0).astype(np.float32)], {}, r"uint8 .* got dtype float32"),
        ([solid(0)[..., :2]], {}, r"shape \(H, W, 3\)"),
        ([solid(0)], {"fps": 0}, "fps must be finite and > 0, got 0"),
        ([solid(0)], {"fps": float("nan")}, "fps must be finite"),
        ([solid(0)], {"quality": 11}, r"quality must be in \[1, 10\] .* got 11"),
        ([solid(0)], {"quality": True}, "quality must be a number"),
    ],
)
def test_save_mp4_bad_input_raises_naming_it(tmp_path, frames, kwargs, message):
    with pytest.raises(ValueError, match=message):
        save_mp4(frames, tmp_path / "v.mp4", **kwargs)
    assert list(tmp_path.iterdir()) == []


def test_save_mp4_path_must_be_mp4(tmp_path):
    with pytest.raises(ValueError, match=r"must end in \.mp4, got .*v\.gif"):
        save_mp4([solid(0)], tmp_path / "v.gif")


def test_save_mp4_without_imageio_ffmpeg_says_how_to_install(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)
    with pytest.raises(ImportError, match=r"pip install -e '\.\[train\]'"):
        save_mp4([solid(0)], tmp_path / "v.mp4")


# ---------------------------------------------------------------------- record_episode
def paper_env(**options):
    base = colav_v0.parallel_env(render_mode="rgb_array", scenario="paper", **options)
    return AvoidanceShield(base)


def test_recorded_frames_carry_the_key_and_scale_bar(tmp_path):
    """The env's frames (and so the MP4 and the GIF made of them) have the renderer's key:
    the decoded video matches the frame with the key, not the one without, in its box."""
    from colav_env.render import _key_layout

    env = paper_env(max_cycles=4)
    video = record_episode(env, goal_policy, tmp_path / "ep.mp4", seed=0)
    _, frames = read_video(video.path)
    scene = scene_of(
        env.unwrapped.core, trail=env.unwrapped._trail, regions=(env.design.r, env.design.r_bar)
    )
    layout = _key_layout(scene, 600, 600)
    assert layout is not None and layout.rows and layout.scale_label == "2 m"
    x0, y0, x1, y1 = layout.box
    last = frames[-1][y0:y1, x0:x1].astype(int)
    keyed = render_rgb(scene)[y0:y1, x0:x1].astype(int)
    bare = render_rgb(scene, legend=False)[y0:y1, x0:x1].astype(int)
    assert np.abs(last - keyed).mean() < 3 < np.abs(last - bare).mean()


def test_record_episode_writes_the_episode_frame_by_frame(tmp_path):
    env = paper_env(max_cycles=30)
    video = record_episode(env, goal_policy, tmp_path / "ep.mp4", seed=3)
    assert video == EpisodeVideo(
        path=tmp_path / "ep.mp4", frames=31, steps=30, fps=20.0, terminated=False
    )
    meta, frames = read_video(video.path)
    assert len(frames) == 31 and meta["fps"] == 20.0 and meta["size"] == (600, 600)
    # the last frame is the env's final state (t = 1.50 s, after 30 steps of 0.05 s)
    final = render_rgb(
        scene_of(
            env.unwrapped.core,
            trail=env.unwrapped._trail,
            regions=(env.design.r, env.design.r_bar),
        )
    )
    assert np.abs(frames[-1].astype(int) - final.astype(int)).mean() < 3
    # the first frame is the state at reset with that seed, not the final one
    twin = paper_env(max_cycles=30)
    twin.reset(seed=3)
    start = twin.render()
    assert np.abs(frames[0].astype(int) - start.astype(int)).mean() < 3
    assert np.abs(frames[0].astype(int) - final.astype(int)).mean() > 3


def test_record_episode_every_k_steps_keeps_the_final_frame_and_real_time(tmp_path):
    video = record_episode(paper_env(max_cycles=30), goal_policy, tmp_path / "ep.mp4", every=4)
    # reset, steps 4, 8, ..., 28, and the final step 30
    assert (video.frames, video.steps, video.fps) == (1 + 7 + 1, 30, 5.0)
    meta, frames = read_video(video.path)
    assert len(frames) == 9 and meta["fps"] == 5.0


def test_record_episode_reports_a_terminated_episode(tmp_path):
    # unshielded, straight at each other: the collision ends the episode early
    env = colav_v0.parallel_env(render_mode="rgb_array", scenario="paper", max_cycles=400)
    video = record_episode(env, goal_policy, tmp_path / "ep.mp4", seed=0)
    assert video.terminated and video.steps < 400
    assert len(read_video(video.path)[1]) == video.steps + 1


def test_record_episode_calls_a_per_episode_policy_as_the_evaluation_does(tmp_path):
    calls = []

    class Spy(EpisodeRandomPolicy):
        def __call__(self, obs, *, episode, t):
            calls.append((obs.shape, episode.tolist(), t.tolist()))
            return super().__call__(obs, episode=episode, t=t)

    env = paper_env(max_cycles=5)
    record_episode(env, Spy(7), tmp_path / "ep.mp4", seed=0, episode=4)
    assert calls == [((1, 2, 9), [4], [k]) for k in range(5)]


def test_record_episode_checks_its_inputs(tmp_path):
    plain = colav_v0.parallel_env(scenario="paper")
    with pytest.raises(ValueError, match=r"render_mode='rgb_array', got render_mode=None"):
        record_episode(plain, goal_policy, tmp_path / "ep.mp4")
    env = paper_env(max_cycles=5)
    with pytest.raises(ValueError, match=r"shape \(N, n\) = \(2, n\) .* got shape \(2,\)"):
        record_episode(env, lambda obs: np.zeros(2), tmp_path / "ep.mp4")
    with pytest.raises(ValueError, match="every must be an int >= 1"):
        record_episode(env, goal_policy, tmp_path / "ep.mp4", every=0)
    with pytest.raises(ValueError, match="callable"):
        record_episode(env, "goal", tmp_path / "ep.mp4")
    assert list(tmp_path.iterdir()) == []


# ---------------------------------------------------------------------- RecordVideo
def test_gymnasium_record_video_writes_a_real_mp4(tmp_path):
    env = gymnasium.make(GYMNASIUM_ID, render_mode="rgb_array", scenario="paper", max_cycles=25)
    env = gymnasium.wrappers.RecordVideo(
        env, str(tmp_path / "videos"), episode_trigger=lambda e: e == 0, name_prefix="colav"
    )
    env.reset(seed=0)
    done = False
    while not done:
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        done = terminated or truncated
    env.close()
    path = tmp_path / "videos" / "colav-episode-0.mp4"
    meta, frames = read_video(path)
    # reset and every step: 26 frames. moviepy resamples the frames at float times k / fps,
    # which can repeat or drop one (save_mp4 / record_episode are frame-exact)
    assert abs(len(frames) - (25 + 1)) <= 1
    assert meta["fps"] == 20.0 and meta["size"] == (600, 600)
    assert frames[0].std() > 10  # a drawn scene, not a blank canvas


def test_gymnasium_record_video_plays_in_real_time_at_any_dt(tmp_path):
    env = gymnasium.make(
        GYMNASIUM_ID, render_mode="rgb_array", scenario="paper", max_cycles=8, dt=0.1
    )
    env = gymnasium.wrappers.RecordVideo(env, str(tmp_path / "v"), episode_trigger=lambda e: True)
    env.reset(seed=0)
    for _ in range(8):
        env.step(np.zeros(2, np.float32))
    env.close()
    (path,) = (tmp_path / "v").glob("*.mp4")
    meta, frames = read_video(path)
    assert meta["fps"] == 10.0  # 1 / dt, not the class default 20
    assert abs(len(frames) - 9) <= 1  # as above: moviepy may repeat or drop one frame


def test_evaluate_records_its_first_episode_as_video(tmp_path):
    """train.evaluate --video: the evaluation's episode 0, same seed, same length."""
    from train.evaluate import evaluate, main, record_video

    summary, res = evaluate(policy="goal", episodes=1, n_scenes=1, max_cycles=30, seed=7)
    video = record_video(tmp_path / "ep.mp4", policy="goal", seed=7, max_cycles=30)
    assert video.path.exists() and video.steps == int(res.length[0])
    # with the same shielded agents too: the faster agent_1 unshielded collides early here
    kw = {"policy": "aggressive", "seed": 8, "max_cycles": 200, "scenario": "paper"}
    _, one = evaluate(episodes=1, n_scenes=1, shielded=("agent_0",), **kw)
    _, both = evaluate(episodes=1, n_scenes=1, **kw)
    assert one.collision[0] and one.length[0] < both.length[0] == 200
    video = record_video(tmp_path / "one.mp4", shielded=("agent_0",), **kw)
    assert video.terminated and video.steps == int(one.length[0])
    out = tmp_path / "cli.mp4"
    assert main(["--policy", "goal", "--episodes", "2", "--max-cycles", "20", "--no-progress",
                 "--video", str(out), "--figures", str(tmp_path / "fig")]) == 0  # fmt: skip
    assert out.stat().st_size > 0 and (tmp_path / "fig" / "trajectories.png").exists()
