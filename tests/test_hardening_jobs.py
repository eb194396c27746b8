"""Hardening, round two (issue 23), long jobs: the render trail is bounded; the run-writing
CLIs (train.compare_shields, train.n_agents, train.demo) keep their finished work on a
signal, mark it partial, refuse a used --out unless told, lock their output against a second
process, and check their input paths up front; a Ray start that times out is one line."""

from __future__ import annotations

import numpy as np
import pytest

from colav_env import colav_v0
from colav_env.env import TRAIL_STEPS


# ------------------------------------------------------------------ 8. the render trail
def _run_steps(env, steps: int) -> None:
    env.reset(seed=0)
    zero = {a: np.zeros(2, dtype=np.float32) for a in env.agents}
    for _ in range(steps):
        env.step(zero)


def test_the_render_trail_is_not_kept_without_a_render_mode():
    env = colav_v0.parallel_env(max_cycles=10 * TRAIL_STEPS)
    _run_steps(env, TRAIL_STEPS + 50)
    assert len(env.unwrapped._trail) == 0


def test_the_render_trail_is_bounded_and_still_drawn():
    env = colav_v0.parallel_env(render_mode="rgb_array", max_cycles=10 * TRAIL_STEPS)
    _run_steps(env, TRAIL_STEPS + 50)
    trail = env.unwrapped._trail
    assert len(trail) == TRAIL_STEPS  # the newest TRAIL_STEPS positions, oldest dropped
    np.testing.assert_array_equal(trail[-1], env.unwrapped.core.q[0])
    frame = env.render()
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8
    env.reset(seed=1)  # a new episode starts a new trail
    assert len(env.unwrapped._trail) == 1


# ------------------------------------------------------------------ 13. a Ray start timeout
#: what Ray 2.60 raises when its node does not come up in time (ray/_private/node.py,
#: services.py): a bare Exception, a TimeoutError, a RuntimeError
RAY_TIMEOUTS = (
    Exception("The current node timed out during startup. This could happen because some of "
              "the raylet failed to startup or the GCS has become overloaded."),
    TimeoutError("Timed out after 30 seconds while waiting for node to startup. Did not find "
                 "socket name /tmp/ray/session/sockets/plasma_store in the list of object "
                 "store socket names."),
    RuntimeError("Timed out waiting for node info for node_id=abc."),
)  # fmt: skip


@pytest.mark.parametrize("error", RAY_TIMEOUTS, ids=["Exception", "TimeoutError", "RuntimeError"])
@pytest.mark.parametrize("cli", ["certify", "evaluate"])
def test_a_ray_start_that_times_out_is_one_line_with_the_advice(cli, error, monkeypatch, capsys):
    ray = pytest.importorskip("ray")
    import importlib

    def late(*args, **kwargs):
        raise error

    monkeypatch.setattr(ray, "init", late)
    main = importlib.import_module(f"train.{cli}").main
    code = main(["--ray", "--policy", "goal", "--episodes", "4", "--max-cycles", "20",
                 "--no-progress"])  # fmt: skip
    err = capsys.readouterr().err
    assert code == 2
    (line,) = err.strip().splitlines()
    assert line.startswith(f"train.{cli}: the local Ray cluster did not start in time")
    assert "retry" in line and "without --ray" in line and "Traceback" not in err
    assert not ray.is_initialized()


def test_other_ray_start_failures_are_not_taken_for_a_timeout(monkeypatch):
    ray = pytest.importorskip("ray")
    from train import ray_cluster as rc

    def broken(*args, **kwargs):
        raise RuntimeError("Failed to start the GCS server")

    monkeypatch.setattr(ray, "init", broken)
    with pytest.raises(RuntimeError, match="Failed to start the GCS"):
        rc.init_ray(None)
    monkeypatch.setattr(ray, "init", lambda *a, **k: (_ for _ in ()).throw(RAY_TIMEOUTS[0]))
    with pytest.raises(rc.RayStartTimeout, match="127.0.0.1:6379 timed out.*ray status"):
        rc.init_ray("127.0.0.1:6379")


def test_rllib_ppo_reports_a_ray_start_timeout_in_one_line(monkeypatch, capsys, tmp_path):
    ray = pytest.importorskip("ray")
    pytest.importorskip("ray.rllib")
    from train import rllib_ppo

    monkeypatch.setenv("PYTHONHASHSEED", "0")  # else a note on reproducibility comes first
    monkeypatch.setattr(ray, "init", lambda *a, **k: (_ for _ in ()).throw(RAY_TIMEOUTS[0]))
    assert rllib_ppo.main(["--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    (line,) = err.strip().splitlines()
    assert line.startswith("train.rllib_ppo: the local Ray cluster did not start in time")
