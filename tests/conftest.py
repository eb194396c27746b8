"""Session set-up shared by every test module."""

from __future__ import annotations

import os

# The one-line compile notice (colav_env/compile_notice.py) goes to stderr whenever a kernel
# is not in numba's cache yet, which on a clean clone depends on which test ran first. The
# CLI tests check that a refusal or a signal gives exactly one line on stderr, in this
# process and in the subprocesses they start (which inherit this), so the notice is off for
# the suite; tests/test_compile_notice.py turns it back on for itself.
os.environ.setdefault("COLAV_QUIET_COMPILE", "1")
