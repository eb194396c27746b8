"""numba decorators of colav's compiled kernels, and their on-disk cache names.

numba keys a cached kernel by its file and qualified name, and checks only that file's time
stamp: an edit to a function it calls in *another* file would leave the cached machine code
stale. The kernels are split over several files by job (:mod:`colav_env.rng`,
:mod:`colav_env.sensing_terms`, :mod:`colav_env.hold`, :mod:`colav_env.random_scene`,
:mod:`colav_env.step`), so every cached kernel's name carries a digest of all of them
(:data:`SOURCE_DIGEST`): editing any one recompiles them all, and nothing stale is served.

A kernel bound to a controller (:func:`colav_env.step.kernels_for`) adds the controller's own
digest the same way, so editing a controller's file recompiles its kernels too.
"""

from __future__ import annotations

import hashlib
import types
from pathlib import Path

import numba as nb

__all__ = ["SOURCE_DIGEST", "jit", "inline", "renamed", "file_digest"]

_HERE = Path(__file__).resolve().parent
#: the files whose compiled code the kernels inline into each other
KERNEL_SOURCES = ("_jit.py", "numerics.py", "rng.py", "sensing_terms.py", "hold.py",
                  "random_scene.py", "step.py")  # fmt: skip


def file_digest(*paths: str | Path) -> str:
    """12 hex digits of the SHA-1 of the files' bytes, in order."""
    h = hashlib.sha1()
    for p in paths:
        h.update(Path(p).read_bytes())
    return h.hexdigest()[:12]


SOURCE_DIGEST = file_digest(*(_HERE / f for f in KERNEL_SOURCES))


def renamed(func, name: str, globals_: dict | None = None):
    """A copy of the Python function ``func`` named ``name`` (its qualified name too, which
    is what numba's cache is keyed by), optionally with other module globals."""
    g = func.__globals__ if globals_ is None else globals_
    copy = types.FunctionType(func.__code__, g, name, func.__defaults__)
    copy.__qualname__ = name
    copy.__doc__ = func.__doc__
    copy.__module__ = func.__module__
    return copy


def _cached(flags: dict):
    def decorate(func):
        return nb.njit(**flags)(renamed(func, f"{func.__name__}_{SOURCE_DIGEST}"))

    return decorate


_BASE = dict(cache=True, fastmath=False, nogil=True)
#: a cached compiled function (called from Python or other kernels)
jit = _cached(_BASE)
#: a compiled helper inlined into its callers at numba's IR level
inline = _cached(dict(_BASE, inline="always"))
