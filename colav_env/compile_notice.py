"""Say on stderr, once, that a compile is running, so that a first step does not look hung.

colav's kernels are compiled by numba the first time a process needs them and then cached on
disk (``__pycache__`` beside the sources): a fresh checkout, virtualenv or controller pays the
compile once, later processes load the machine code in about a second. :func:`notice` wraps a
call that may compile: if it is still running after ``delay`` seconds, one line names what is
compiling and why; a call that loads from the cache or is already compiled prints nothing.
``COLAV_QUIET_COMPILE=1`` silences it.
"""

from __future__ import annotations

import contextlib
import os
import sys
import threading
from collections.abc import Iterator

__all__ = ["notice", "DELAY"]

#: seconds a call may take before the notice is printed (a cache load takes less)
DELAY = 2.0
_SAID: set[str] = set()


@contextlib.contextmanager
def notice(key: str, what: str, delay: float = DELAY) -> Iterator[None]:
    """Print ``what`` once per process and ``key`` if the block runs longer than ``delay``."""
    if key in _SAID or os.environ.get("COLAV_QUIET_COMPILE"):
        yield
        return

    def say() -> None:
        _SAID.add(key)
        print(
            f"colav: compiling {what} (once per environment layout; numba caches it on disk, "
            "so later processes start in seconds) ...",
            file=sys.stderr,
            flush=True,
        )

    timer = threading.Timer(delay, say)
    timer.daemon = True
    timer.start()
    try:
        yield
    finally:
        timer.cancel()
