"""Spread :func:`train.evaluate.evaluate`'s episodes over Ray workers — same totals as the
local run, any cluster.

    from train.distributed import evaluate_on_ray
    summary, res = evaluate_on_ray(None, policy="goal", episodes=10_000, seed=10_000)
    summary, res = evaluate_on_ray("127.0.0.1:6379", policy="goal", episodes=300_000)

The machinery, what it guarantees and the addresses it takes are :mod:`train.ray_cluster`'s,
which imports no evaluation code (so :mod:`train.evaluate`'s CLI uses it without an import
circle); this module hands it :mod:`train.evaluate`'s functions and re-exports its names.
"""

from __future__ import annotations

from typing import Any

from train import evaluate as ev
from train import ray_cluster as rc
from train.ray_cluster import (
    LOCAL,
    LOCAL_OBJECT_STORE,
    RAY_NOISE,
    Evaluation,
    RayArgs,
    RayStartTimeout,
    chunk_bounds,
    concat_results,
    init_ray,
    quiet_ray_logs,
    ray_session,
)

__all__ = [
    "LOCAL",
    "LOCAL_OBJECT_STORE",
    "RAY_NOISE",
    "Evaluation",
    "RayArgs",
    "RayStartTimeout",
    "chunk_bounds",
    "concat_results",
    "init_ray",
    "quiet_ray_logs",
    "ray_session",
    "evaluate_on_ray",
    "maybe_ray",
]


def evaluate_on_ray(
    address: str | None = None, *, chunks: int | None = None, **evaluate_kwargs: Any
) -> tuple[dict[str, Any], ev.EpisodeResults]:
    """:func:`train.evaluate.evaluate` with its episodes spread over Ray workers; the summary
    and per-episode results equal the local ``evaluate(**evaluate_kwargs)`` exactly.

    :param address: the Ray cluster (see :func:`train.ray_cluster.init_ray`); ignored if Ray
        is initialised
    :param chunks: number of contiguous episode chunks, one Ray task (1 CPU) each; default:
        the cluster's CPUs
    :param evaluate_kwargs: the arguments of :func:`train.evaluate.evaluate`
    """
    return rc.evaluate_on_ray(Evaluation.of(ev), address, chunks=chunks, **evaluate_kwargs)


def maybe_ray(
    ray_arg: str | None, *, chunks: int | None = None, **evaluate_kwargs: Any
) -> tuple[dict[str, Any], ev.EpisodeResults]:
    """:func:`train.evaluate.evaluate` locally if ``ray_arg`` is ``None``, else on Ray.

    :param ray_arg: the parsed ``--ray`` value (:attr:`RayArgs.ray`)
    :param chunks: the parsed ``--ray-chunks`` value (:attr:`RayArgs.ray_chunks`)
    """
    return rc.maybe_ray(Evaluation.of(ev), ray_arg, chunks=chunks, **evaluate_kwargs)
