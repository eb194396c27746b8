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

__all__ = ["SOURCE_DIGEST", "KERNEL_FLAGS", "jit", "inline", "part", "renamed", "file_digest"]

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
#: a compiled helper inlined into its callers at numba's IR level (the substep loop's pieces:
#: inlined, they run ~2.5x faster than called)
inline = _cached(dict(_BASE, inline="always"))

# The state is finite by construction (actions are validated, every division is guarded), so
# the step kernels may assume no NaN/inf operands; with NumPy's error model (no Python
# exception checks on divisions) that lets LLVM keep the substep loop branch-light: ~3x
# faster. Neither flag reorders arithmetic, so results stay those of the Python-sensing path
# (tested).
KERNEL_FLAGS = dict(cache=True, nogil=True, error_model="numpy", fastmath={"nnan", "ninf"})
#: a piece of the step that runs once per policy step (observations, infos, rewards), with
#: the kernels' flags: called, not inlined, so it is compiled and cached once and shared by
#: every controller's serial and parallel kernel and by the reset path, instead of being
#: compiled again inside each (a third of a step kernel's compile time; no measurable cost
#: per step, ``docs/architecture.md``)
part = _cached(KERNEL_FLAGS)
