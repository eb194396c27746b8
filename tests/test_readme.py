"""The README's Python examples run as written (a train.ppo run of one tiny update stands
in for runs/shielded)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

README = (Path(__file__).resolve().parents[1] / "README.md").read_text()


def _block(section: str, index: int = 0) -> str:
    body = README.split(f"## {section}\n", 1)[1].split("\n## ", 1)[0]
    return body.split("```python\n")[1 + index].split("```", 1)[0]


def test_the_quick_start_runs(capsys):
    scope: dict = {}
    exec(compile(_block("Quick start"), "README.md", "exec"), scope)  # noqa: S102
    assert not scope["env"].agents  # the episode ran to its end
    assert ">" in capsys.readouterr().out


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory) -> Path:
    pytest.importorskip("stable_baselines3")
    from train import ppo

    out = tmp_path_factory.mktemp("ppo") / "run"
    ppo.train(ppo.parse_args(["--shield", "--timesteps", "128", "--out", str(out),
                              "--n-scenes", "2", "--n-steps", "64", "--batch-size", "64",
                              "--n-epochs", "1", "--max-cycles", "40", "--threads", "1",
                              "--no-progress-bar", "--no-sb3-zip"]))  # fmt: skip
    return out


def test_the_trained_policy_example_runs_and_its_policy_records_a_video(tiny_run, tmp_path,
                                                                        capsys):  # fmt: skip
    code = _block("Quick start", 1)
    assert '"runs/shielded"' in code
    scope: dict = {}
    exec(compile(code.replace('"runs/shielded"', repr(str(tiny_run))), "README.md", "exec"), scope)  # noqa: S102 - fmt: skip
    assert "success:" in capsys.readouterr().out and not scope["env"].agents
    # the same array policy is what record_episode takes
    pytest.importorskip("imageio_ffmpeg")
    from colav_env import colav_v0
    from colav_env.render import record_episode
    from shields import AvoidanceShield

    env = AvoidanceShield(colav_v0.parallel_env(render_mode="rgb_array", max_cycles=10))
    video = record_episode(env, scope["policy"], tmp_path / "e.mp4", seed=0)
    assert video.steps == 10 and (tmp_path / "e.mp4").stat().st_size > 0
    env.close()
    assert np.asarray(scope["actions"]).shape == (2, 2)


def test_the_array_filter_example_runs(capsys):
    scope: dict = {}
    exec(compile(_block("Shielding other environments"), "README.md", "exec"), scope)  # noqa: S102
    assert scope["u"].shape == (1, 2, 2) and scope["info"]["shield_active"].all()
    assert not scope["info"]["sensing_bound_exceeded"].any()
    assert "(1, 2, 2)" in capsys.readouterr().out


def test_the_mpe2_example_runs(capsys):
    pytest.importorskip("mpe2")
    scope: dict = {}
    exec(compile(_block("Shielding other environments", 1), "README.md", "exec"), scope)  # noqa: S102
    assert not scope["env"].agents
    low = min(scope["infos"][a]["min_distance"] for a in scope["infos"])
    assert low > scope["env"].design.r_eps and ">" in capsys.readouterr().out


def test_the_vmas_example_runs(capsys):
    pytest.importorskip("vmas")
    scope: dict = {}
    exec(compile(_block("Shielding other environments", 2), "README.md", "exec"), scope)  # noqa: S102
    low = min(float(i["min_distance"].min()) for i in scope["infos"])
    assert low > scope["env"].design.r_eps and ">" in capsys.readouterr().out
