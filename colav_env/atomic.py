"""Atomic file output: a crash or a bad input never leaves half a file or corrupts an old one.

Every results file of the project (figures, JSON, CSV, GIFs, checkpoints' side files) is
written through :func:`atomic_write`.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

__all__ = ["atomic_write", "atomic_write_json", "atomic_write_text", "atomic_savefig"]


def atomic_write(path: str | Path, write: Callable[[IO], Any], mode: str = "w") -> Path:
    """Call ``write(fh)`` on a temporary file beside ``path``, then ``os.replace`` it in.

    The file gets the usual permissions (0666 & ~umask), not mkstemp's 0600. On any error
    the temporary file is removed and an existing ``path`` is left untouched.

    :param path: destination; its directory is created if missing
    :param write: writes the content to the open file
    :param mode: ``"w"`` (text) or ``"wb"`` (binary)
    """
    dest = Path(path)
    dest.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{dest.name}.", suffix=".tmp", dir=dest.parent)
    try:
        with os.fdopen(fd, mode) as fh:
            write(fh)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, dest)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return dest


def atomic_write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` atomically."""
    return atomic_write(path, lambda fh: fh.write(text))


def atomic_write_json(path: str | Path, obj: Any, default: Callable | None = None) -> Path:
    """Write ``obj`` as indented JSON atomically (validated by serialising first)."""
    text = json.dumps(obj, indent=2, default=default) + "\n"
    return atomic_write_text(path, text)


def atomic_savefig(fig, path: str | Path, dpi: int = 110) -> Path:
    """Save a matplotlib figure as PNG atomically and close it."""
    import matplotlib.pyplot as plt

    try:
        return atomic_write(path, lambda fh: fig.savefig(fh, format="png", dpi=dpi), mode="wb")
    finally:
        plt.close(fig)
