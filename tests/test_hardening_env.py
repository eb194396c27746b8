"""Bad input to the env and the shield gets a clear error and never corrupts state
(issue: hardening)."""

from __future__ import annotations

import numpy as np
import pytest

from colav_env import colav_v0, make_config
from shields import AvoidanceShield
from tests.controllers import nan_controller
from tests.models import ConstantError


def _zero(env):
    return {a: np.zeros(2) for a in env.agents}


def test_huge_finite_actions_saturate_without_overflow():
    env = colav_v0.parallel_env()
    env.reset(seed=0)
    twin = colav_v0.parallel_env()
    twin.reset(seed=0)
    _, rew, _, _, infos = env.step({"agent_0": [1e307, 0.0], "agent_1": [0.0, -1e308]})
    _, rew2, _, _, _ = twin.step({"agent_0": [1.0, 0.0], "agent_1": [0.0, -1.0]})
    assert np.isfinite(env.core.q).all() and np.isfinite(list(rew.values())).all()
    np.testing.assert_array_equal(env.core.q, twin.core.q)  # same direction, full authority
    assert rew == rew2


def test_a_non_finite_state_raises_instead_of_running_blind():
    """A user controller that returns NaN: the step raises, it does not go on blind."""
    env = colav_v0.parallel_env()
    env.reset(seed=0)

    env.core.use_controller(nan_controller())
    with pytest.raises(FloatingPointError, match=r"scene\(s\) \[0\] is not finite"):
        env.step(_zero(env))


def test_a_nan_measurement_counts_as_exceeding_its_bound():
    env = colav_v0.parallel_env(sensing=(ConstantError(0.5, np.nan), ConstantError(0.5, np.nan)))
    _, infos = env.reset(seed=0)
    assert infos["agent_0"]["sensing_bound_exceeded"] == 1.0


def test_a_rejected_reset_does_not_reseed_the_stream():
    env, twin = colav_v0.parallel_env(), colav_v0.parallel_env()
    env.reset(seed=1)
    twin.reset(seed=1)
    with pytest.raises(ValueError, match="reset option 'q'"):
        env.reset(seed=5, options={"q": [[0.0, 0.0]]})
    a, _ = env.reset()
    b, _ = twin.reset()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])


@pytest.mark.parametrize(
    "bad, match",
    [
        (["0.3", "-0.2"], "must be real numbers"),
        (np.array([0.3 + 1j, 0.0]), "must be real numbers"),
        ([True, False], "must be real numbers"),
        (None, "must be real numbers"),
    ],
)
def test_string_complex_bool_and_none_actions_are_rejected(bad, match):
    env = colav_v0.parallel_env()
    env.reset(seed=0)
    q0 = env.core.q.copy()
    with pytest.raises(ValueError, match=match):
        env.step({"agent_0": bad, "agent_1": np.zeros(2)})
    np.testing.assert_array_equal(env.core.q, q0)


def test_numpy_integer_options_are_accepted_and_bools_refused():
    cfg = make_config(substeps=np.int64(10), max_cycles=np.int32(50))
    assert cfg.substeps == 10 and type(cfg.substeps) is int and type(cfg.max_cycles) is int
    with pytest.raises(ValueError, match="substeps must be an int >= 1, got True"):
        make_config(substeps=True)


def test_a_tiny_dt_is_a_clear_error_not_a_memory_error():
    with pytest.raises(ValueError, match="position history of .* substeps"):
        make_config(dt=1e-9)


@pytest.mark.parametrize("value", [1e300, -1e300])
def test_reset_option_coordinates_must_not_overflow(value):
    env = colav_v0.parallel_env()
    with pytest.raises(ValueError, match=r"coordinate beyond \+-1e\+09"):
        env.reset(options={"q": [[value, 0.0], [0.0, 0.0]]})


def test_the_shield_refuses_an_aec_env():
    with pytest.raises(TypeError, match=r"colav \*parallel\* env .*parallel_env\(\)"):
        AvoidanceShield(colav_v0.env())
