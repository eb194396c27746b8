"""The one-line compile notice on stderr (colav_env/compile_notice.py): printed once when a
block that may compile outlasts the delay, never for a quick block, never twice."""

from __future__ import annotations

import time

from colav_env import compile_notice
from colav_env.compile_notice import notice


class _Timer:
    """threading.Timer without the thread: the test decides whether the delay has passed."""

    made: list[_Timer] = []

    def __init__(self, delay, function):
        self.delay, self.function, self.started, self.cancelled = delay, function, False, False
        _Timer.made.append(self)

    def start(self):
        self.started = True

    def cancel(self):
        self.cancelled = True


def test_a_slow_block_is_announced_once(capsys, monkeypatch):
    monkeypatch.setattr(compile_notice, "_SAID", set())
    monkeypatch.delenv("COLAV_QUIET_COMPILE", raising=False)
    # a real timer thread: the block lasts until the notice is out (at most 60 s, so a loaded
    # machine that starts the thread late still passes)
    with notice("k1", "the test kernel", delay=0.05):
        t0 = time.monotonic()
        while "k1" not in compile_notice._SAID and time.monotonic() - t0 < 60:
            time.sleep(0.01)
    err = capsys.readouterr().err
    assert err.count("colav: compiling the test kernel") == 1 and "once per" in err
    with notice("k1", "the test kernel", delay=0.0):  # said already: no second timer
        time.sleep(0.2)
    assert capsys.readouterr().err == ""


def test_a_quick_block_cancels_its_timer_and_a_quiet_env_makes_none(capsys, monkeypatch):
    monkeypatch.setattr(compile_notice, "_SAID", set())
    monkeypatch.delenv("COLAV_QUIET_COMPILE", raising=False)
    monkeypatch.setattr(compile_notice.threading, "Timer", _Timer)
    _Timer.made.clear()
    with notice("k2", "the test kernel", delay=2.0):
        pass
    (timer,) = _Timer.made
    assert timer.started and timer.cancelled and timer.delay == 2.0
    monkeypatch.setenv("COLAV_QUIET_COMPILE", "1")
    with notice("k3", "the test kernel", delay=0.0):
        pass
    assert len(_Timer.made) == 1 and capsys.readouterr().err == ""
    # the callback the timer would run is the notice itself
    timer.function()
    assert "colav: compiling the test kernel" in capsys.readouterr().err
