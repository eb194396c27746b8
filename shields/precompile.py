"""Compile colav's kernels ahead of their first use, so that no first step waits for numba.

    python -m shields.precompile                    # every built-in rule, both kernels
    python -m shields.precompile --rules none law --jobs 2
    python -m shields.precompile --list

colav compiles a step kernel the first time a process needs it (one per controller, serial
for fewer than 64 scenes and parallel from 64, and the row kernels of the Python-sensing path)
and numba caches the machine code on disk beside the sources, so each is paid once per
checkout and CPU. This command pays them all up front: in a Docker image's build, after an
install on a cluster's shared file system, or before a long experiment, so that no first step
of a worker waits minutes. All 18 kernels took 6.5 min with ``--jobs 2`` on a 2-core AMD EPYC
(the parallel kernels 60-115 s each, the serial ones 20-45 s); a user who needs one env
compiles only its own (the default plain PettingZoo env about 35 s, its shielded twin
about 20 s more).

Each target builds a small core (:class:`colav_env.core.BatchedCore`) with the rule's
controller, resets it and steps it once, which compiles exactly what an env of that kind
compiles; ``--jobs`` spreads the targets over that many processes. Prints one line per target
with its wall time. A kernel already in the cache loads in well under a second.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context

import numpy as np

__all__ = ["RULES", "KINDS", "targets", "compile_target", "main"]

#: the controllers: ``none`` the env's own (the damped objective, no avoidance), ``law`` the
#: paper's eqs. (2)-(5), ``crowd`` the crowd rule, and the three CBF-QP baselines
RULES = ("none", "law", "crowd", "cbf", "cbf_robust", "cbf_privileged")
#: the kernels of one controller: ``serial`` (fewer than 64 scenes: the PettingZoo env, small
#: VecEnvs), ``parallel`` (64 scenes or more), ``rows`` (a user-defined sensing model's path)
KINDS = ("serial", "parallel", "rows")
#: targets in the order a user meets them, the costliest to compile first within each rule
_ORDER = {"serial": 0, "parallel": 1, "rows": 2}


class _Rounded:
    """A sensing model the kernels cannot compile (its error runs in Python): exact
    measurement, which makes the core take its Python-sensing path (``rows`` kernels)."""

    def bound(self, eta_other):
        return 0.0

    def history_substeps(self, h):
        return 0

    def n_uniform(self, n):
        return 0

    def error(self, ctx):
        return np.zeros_like(ctx.q_other)


def targets(rules=RULES, kinds=KINDS) -> list[tuple[str, str]]:
    """The (rule, kind) pairs to compile, checked against :data:`RULES` and :data:`KINDS`."""
    bad = [r for r in rules if r not in RULES] + [k for k in kinds if k not in KINDS]
    if bad:
        raise ValueError(f"unknown rule or kernel kind {bad}: rules are {RULES}, kinds {KINDS}")
    return [(r, k) for r in rules for k in sorted(kinds, key=_ORDER.__getitem__)]


def _controller(rule: str, config):
    if rule == "none":
        return None
    if rule == "law":
        from shields.shield import checked_controller

        return checked_controller(config, None, strict=True, shielded=None, stacklevel=2)[1]
    if rule == "crowd":
        from shields.crowd import crowd_controller

        return crowd_controller(config)
    from shields.cbf import cbf_controller

    return cbf_controller(config, variant=rule)


def compile_target(rule: str, kind: str) -> float:
    """Build, reset and step once a core of ``kind`` behind ``rule``; return the seconds."""
    from colav_env.config import make_config
    from colav_env.core import PARALLEL_FROM, BatchedCore

    t0 = time.perf_counter()
    options = {"sensing": _Rounded()} if kind == "rows" else {}
    config = make_config(None, **options)
    B = PARALLEL_FROM if kind == "parallel" else 1
    core = BatchedCore(config, n_scenes=B, controller=_controller(rule, config))
    core.seed(list(range(B)))
    core.reset_scenes(list(range(B)))
    core.step(np.zeros((B, config.n_agents, config.n_dof)))
    return time.perf_counter() - t0


def _run(target: tuple[str, str]) -> tuple[str, str, float]:
    os.environ.setdefault("COLAV_QUIET_COMPILE", "1")  # this command says it itself
    return (*target, compile_target(*target))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m shields.precompile",
        description="Compile colav's step kernels for the built-in rules ahead of first use "
        "(numba caches them on disk), so that no first step waits for a compile.",
    )
    p.add_argument(
        "--rules",
        nargs="+",
        default=list(RULES),
        metavar="RULE",
        help=f"the controllers to compile for (default all: {' '.join(RULES)})",
    )
    p.add_argument(
        "--kinds",
        nargs="+",
        default=list(KINDS),
        metavar="KIND",
        help=f"the kernels to compile (default all: {' '.join(KINDS)})",
    )
    p.add_argument(
        "--jobs", type=int, default=1, help="processes to spread the targets over (default 1)"
    )
    p.add_argument("--list", action="store_true", help="print the targets and exit")
    a = p.parse_args(argv)  # fmt: skip
    try:
        todo = targets(a.rules, a.kinds)
    except ValueError as exc:
        p.error(str(exc))
    if a.jobs < 1:
        p.error(f"--jobs must be >= 1, got {a.jobs}")
    if a.list:
        for rule, kind in todo:
            print(f"{rule:16s} {kind}")
        return 0
    t0 = time.perf_counter()
    print(f"shields.precompile: {len(todo)} kernels, {a.jobs} job(s); each compiles once per "
          "checkout and CPU, then loads from numba's cache", flush=True)  # fmt: skip
    if a.jobs == 1:
        done = map(_run, todo)
    else:
        pool = ProcessPoolExecutor(max_workers=a.jobs, mp_context=get_context("spawn"))
        done = pool.map(_run, todo)
    for rule, kind, seconds in done:
        print(f"  {rule:16s} {kind:9s} {seconds:6.1f} s", flush=True)
    if a.jobs != 1:
        pool.shutdown()
    print(f"shields.precompile: done in {time.perf_counter() - t0:.1f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
