"""The one-line compile notice on stderr (colav_env/compile_notice.py): printed once when a
block that may compile outlasts the delay, never for a quick block, never twice."""

from __future__ import annotations

import time

from colav_env import compile_notice
from colav_env.compile_notice import notice


def test_a_slow_block_is_announced_once(capsys, monkeypatch):
    monkeypatch.setattr(compile_notice, "_SAID", set())
    monkeypatch.delenv("COLAV_QUIET_COMPILE", raising=False)
    with notice("k1", "the test kernel", delay=0.05):
        time.sleep(0.4)
    err = capsys.readouterr().err
    assert err.count("colav: compiling the test kernel") == 1 and "once per" in err
    with notice("k1", "the test kernel", delay=0.05):
        time.sleep(0.2)
    assert capsys.readouterr().err == ""


def test_a_quick_block_and_a_quiet_env_print_nothing(capsys, monkeypatch):
    monkeypatch.setattr(compile_notice, "_SAID", set())
    with notice("k2", "the test kernel", delay=0.5):
        pass
    monkeypatch.setenv("COLAV_QUIET_COMPILE", "1")
    with notice("k3", "the test kernel", delay=0.01):
        time.sleep(0.1)
    time.sleep(0.6)  # past the first block's delay: its timer was cancelled
    assert capsys.readouterr().err == ""
