"""TensorBoard scalars for the trainers that are not SB3 (``train.torchrl_mappo``,
``train.rllib_ppo``): each iteration's metrics row under ``colav/<name>`` in ``OUT/tb/``,
like ``train.ppo``'s (``tensorboard --logdir OUT/tb``)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

__all__ = ["Scalars"]


class Scalars:
    """Write the finite numbers of metrics rows as scalars, one event file per run.

    :param directory: the log directory (created)
    """

    def __init__(self, directory: str | Path) -> None:
        from torch.utils.tensorboard import SummaryWriter

        self.directory = Path(directory)
        self._writer = SummaryWriter(log_dir=str(self.directory))

    def write(self, row: dict[str, Any], step: int, *, skip: tuple[str, ...] = ()) -> None:
        """Log every finite int or float of ``row`` (not bools, not ``skip``) at ``step``."""
        for key, value in row.items():
            if key in skip or isinstance(value, bool) or not isinstance(value, (int, float)):
                continue
            if math.isfinite(value):
                self._writer.add_scalar(f"colav/{key}", value, step)
        self._writer.flush()

    def close(self) -> None:
        self._writer.close()

    def __enter__(self) -> Scalars:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
