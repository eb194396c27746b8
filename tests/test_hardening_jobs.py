"""Hardening, round two (issue 23), long jobs: the render trail is bounded; the run-writing
CLIs (train.compare_shields, train.n_agents, train.demo) keep their finished work on a
signal, mark it partial, refuse a used --out unless told, lock their output against a second
process, and check their input paths up front; a Ray start that times out is one line."""

from __future__ import annotations

import numpy as np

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
