"""The serial against the parallel step kernel at each batch size, shielded, N = 2.

    python benchmarks/kernel_choice.py                  # B = 1, 4, 16, 64, 256
    python benchmarks/kernel_choice.py --scenes 16 64 --repeats 9

``BatchedCore.step`` runs the serial kernel below ``colav_env.core.PARALLEL_FROM`` (64)
scenes and the parallel one from there. This times, for each B in the same process, the
whole ``core.step`` (its Python part included) with the serial kernel, the parallel kernel
on all numba threads and the parallel kernel on one thread (the per-scene cost of the two
compiled bodies without threading), forcing the choice through ``PARALLEL_FROM``. Each is
the fastest of ``--repeats`` timings of ``max(20, 4000 / B)`` steps, in µs per step and per
scene-step. Both kernels compile on first use (cached afterwards).
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import numba as nb
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import colav_env.core as core_module  # noqa: E402
from colav_env.config import make_config  # noqa: E402
from colav_env.core import BatchedCore  # noqa: E402
from shields.shield import checked_controller  # noqa: E402


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scenes", type=int, nargs="+", default=[1, 4, 16, 64, 256])
    p.add_argument("--repeats", type=int, default=7)
    a = p.parse_args()
    threads = nb.get_num_threads()
    print(f"machine: {os.cpu_count()} CPUs, {platform.processor() or platform.machine()}, "
          f"numba threads {threads}, load {os.getloadavg()[0]:.2f}; shielded, N = 2, paper "
          f"sensing, 10 substeps; fastest of {a.repeats}")  # fmt: skip
    config = make_config(None)
    _, controller = checked_controller(config, None)
    kinds = {"serial": (10**9, threads), "parallel": (1, threads), "parallel, 1 thread": (1, 1)}
    saved = core_module.PARALLEL_FROM
    print(f"{'B':>5s} " + "".join(f"{k + ' us/step':>26s}" for k in kinds) + "   per scene-step")
    try:
        for B in a.scenes:
            res = {}
            for kind, (threshold, n_threads) in kinds.items():
                core_module.PARALLEL_FROM = threshold
                nb.set_num_threads(n_threads)
                core = BatchedCore(config, B, controller)
                core.seed(list(range(B)))
                core.reset_scenes(range(B))
                actions = np.random.default_rng(0).uniform(-1, 1, (B, 2, 2))
                core.step(actions)  # compile or load, and warm up
                steps = max(20, 4000 // B)
                best = np.inf
                for _ in range(a.repeats):
                    t0 = time.perf_counter()
                    for _ in range(steps):
                        core.step(actions)
                    best = min(best, (time.perf_counter() - t0) / steps * 1e6)
                res[kind] = best
            per = " / ".join(f"{v / B:.1f}" for v in res.values())
            print(f"{B:5d} " + "".join(f"{v:26.1f}" for v in res.values()) + f"   {per} us",
                  flush=True)  # fmt: skip
    finally:
        core_module.PARALLEL_FROM = saved
        nb.set_num_threads(threads)
    return 0


if __name__ == "__main__":
    sys.exit(main())
