"""What a user sees in logs: no known-harmless Ray noise, no colour codes when the output is
not a terminal."""

from __future__ import annotations

import logging
import subprocess
import sys

from train.distributed import RAY_NOISE, quiet_ray_logs


def test_quiet_ray_logs_drops_only_the_listed_noise(capsys):
    logger = logging.getLogger("ray.colav_test_noise")
    logger.disabled, logger.propagate = False, True
    logger.setLevel(logging.WARNING)
    ray_logger = logging.getLogger("ray")
    ray_logger.disabled = False
    handler = logging.StreamHandler(sys.stderr)
    ray_logger.addHandler(handler)
    try:
        quiet_ray_logs()
        quiet_ray_logs()  # idempotent
        for key in RAY_NOISE:
            logger.warning("prefix %s suffix", key)
        logger.warning("a real problem")
    finally:
        ray_logger.removeHandler(handler)
    err = capsys.readouterr().err
    assert "a real problem" in err
    assert not any(key in err for key in RAY_NOISE), err


def test_cli_progress_writes_no_escape_codes_to_a_pipe():
    out = subprocess.run(
        [sys.executable, "-m", "train.evaluate", "--policy", "goal", "--episodes", "4",
         "--max-cycles", "20", "--progress"],
        capture_output=True, text=True, timeout=300, check=True,
    )  # fmt: skip
    for stream in (out.stdout, out.stderr):
        assert "\x1b" not in stream


def test_env_warnings_carry_no_colour_codes():
    code = (
        "from colav_env import colav_v0; e = colav_v0.parallel_env(); e.reset(seed=0); e.render()"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=300, check=True)  # fmt: skip
    assert "render() called without render_mode" in out.stderr
    assert "\x1b" not in out.stderr
