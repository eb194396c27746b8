"""Env-steps per second of the colav PettingZoo parallel env, plain and shielded.

Measures the PettingZoo ``ParallelEnv`` front (B = 1) with random actions, as a user's
MARL loop drives it: build the action dict, ``step``, and ``reset`` whenever the episode
ends (reset cost is included). Configurations, all measured in the same run:

* ``colav``          ``colav_v0.parallel_env()`` (default 10 physics substeps per step)
* ``colav+shield``   ``AvoidanceShield(colav_v0.parallel_env())`` (same substeps)
* ``mpe2 baseline``  ``mpe2.simple_spread_v3.parallel_env(N=2, continuous_actions=True,
  max_cycles=<colav's max_cycles>)``, two agents with continuous actions

Method: every configuration is warmed up first (steps plus a reset). Each repeat starts with
``reset(seed=SEED)`` and runs ``--steps`` env steps over an action block drawn beforehand
from ``numpy.random.default_rng(SEED)`` uniformly in each agent's action Box, so every
repeat does the same work; only the loop (dict building, step, resets) is timed, with
``time.perf_counter``. Repeats are interleaved round-robin across configurations, so a
change in machine load hits all of them alike. Reported per configuration: median env-steps/s
over repeats (with min/max), agent-substeps/s (agents x physics substeps per env step x
env-steps/s; MPE integrates once per env step) and the ratio of the median to the baseline's.

Run::

    .venv/bin/python benchmarks/env_step.py                 # default, well under a minute
    .venv/bin/python benchmarks/env_step.py --steps 5000 --repeats 7 --json out.json

Needs ``mpe2`` (``pip install mpe2==1.1.1``) for the baseline; exits with an error without it.
Numbers depend on the machine: benchmarks print them, tests never assert times.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib import metadata

import numpy as np

BASELINE = "mpe2 simple_spread_v3"
MPE2_PIN = "mpe2==1.1.1"


def import_baseline():
    """Return ``mpe2.simple_spread_v3``, or exit naming the missing package."""
    try:
        from mpe2 import simple_spread_v3
    except ImportError as exc:
        sys.exit(
            f"error: the baseline needs the package 'mpe2' ({MPE2_PIN}), which could not be "
            f"imported: {exc}\n"
            f"install it with: .venv/bin/pip install {MPE2_PIN}"
        )
    return simple_spread_v3


def _version(dist: str) -> str:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return "not installed"


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def machine_facts() -> dict[str, object]:
    """CPU count, CPU model, platform and the versions that matter for these numbers."""
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:
        usable = os.cpu_count()
    return {
        "cpu_count": os.cpu_count(),
        "cpu_usable": usable,
        "cpu_model": _cpu_model(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "python_implementation": platform.python_implementation(),
        "numpy": np.__version__,
        "pettingzoo": _version("pettingzoo"),
        "gymnasium": _version("gymnasium"),
        "mpe2": _version("mpe2"),
        # other processes competing for the CPUs skew every rate (not the ratios as much)
        "loadavg_1min": round(os.getloadavg()[0], 2) if hasattr(os, "getloadavg") else None,
    }


@dataclass
class Config:
    """One benchmarked environment."""

    name: str
    make: Callable[[], object]
    #: physics integration steps per env step (colav: the controller runs at each)
    substeps: int
    is_baseline: bool = False
    env: object = None
    actions: np.ndarray | None = None  # (steps, n_agents, act_dim) float32
    rates: list[float] = field(default_factory=list)
    episodes: list[int] = field(default_factory=list)


def draw_actions(env, steps: int, seed: int) -> np.ndarray:
    """(steps, n_agents, dim) float32 uniform in each agent's action Box, from a seeded
    Generator."""
    rng = np.random.default_rng(seed)
    spaces = [env.action_space(a) for a in env.possible_agents]
    low = np.stack([s.low for s in spaces]).astype(np.float64)
    high = np.stack([s.high for s in spaces]).astype(np.float64)
    return rng.uniform(low, high, size=(steps, *low.shape)).astype(np.float32)


def run_steps(env, actions: np.ndarray, seed: int | None) -> tuple[float, int]:
    """Reset (seeded), then step through ``actions``, resetting when the episode ends.

    Returns (elapsed seconds of the loop, episodes ended). The initial reset is not timed;
    every reset after an episode ends is.
    """
    env.reset(seed=seed)
    index = {agent: i for i, agent in enumerate(env.possible_agents)}
    episodes = 0
    t0 = time.perf_counter()
    for a in actions:
        env.step({agent: a[index[agent]] for agent in env.agents})
        if not env.agents:
            env.reset()
            episodes += 1
    return time.perf_counter() - t0, episodes


def build_configs(max_cycles: int) -> list[Config]:
    simple_spread_v3 = import_baseline()  # first: fail before any timing
    from colav_env import colav_v0
    from shields import AvoidanceShield

    substeps = colav_v0.parallel_env().substeps
    return [
        Config("colav", lambda: colav_v0.parallel_env(), substeps),
        Config(
            "colav+shield",
            lambda: AvoidanceShield(colav_v0.parallel_env()),
            substeps,
        ),
        Config(
            BASELINE,
            lambda: simple_spread_v3.parallel_env(
                N=2, continuous_actions=True, max_cycles=max_cycles
            ),
            1,
            is_baseline=True,
        ),
    ]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--steps", type=int, default=2000, help="env steps per repeat (2000)")
    p.add_argument("--repeats", type=int, default=7, help="timed repeats per config (7)")
    p.add_argument("--seed", type=int, default=0, help="seed of env resets and actions (0)")
    p.add_argument("--warmup", type=int, default=300, help="untimed warm-up steps (300)")
    p.add_argument("--json", metavar="OUT", help="also write the results as JSON to OUT")
    args = p.parse_args(argv)
    if args.steps < 1 or args.repeats < 1 or args.warmup < 0:
        p.error("--steps and --repeats must be >= 1, --warmup >= 0")

    from colav_env import colav_v0

    max_cycles = colav_v0.parallel_env().config.max_cycles
    configs = build_configs(max_cycles)
    facts = machine_facts()
    print("machine: " + ", ".join(f"{k}={v}" for k, v in facts.items()))
    print(
        f"run: steps={args.steps} repeats={args.repeats} seed={args.seed} "
        f"warmup={args.warmup} max_cycles={max_cycles} (baseline uses the same)"
    )

    for c in configs:
        c.env = c.make()
        n_agents = len(c.env.possible_agents)
        if n_agents != 2:
            raise RuntimeError(f"{c.name}: expected 2 agents, got {c.env.possible_agents}")
        c.actions = draw_actions(c.env, args.steps, args.seed)
        # warm-up, untimed: seeded reset, steps, and a plain reset
        warm = draw_actions(c.env, max(args.warmup, 1), args.seed + 1)
        run_steps(c.env, warm, args.seed + 1)
        c.env.reset()

    for _ in range(args.repeats):
        for c in configs:  # round-robin
            gc.collect()
            elapsed, episodes = run_steps(c.env, c.actions, args.seed)
            c.rates.append(args.steps / elapsed)
            c.episodes.append(episodes)

    base = next(c for c in configs if c.is_baseline)
    base_med = statistics.median(base.rates)
    results = []
    for c in configs:
        med = statistics.median(c.rates)
        n_agents = len(c.env.possible_agents)
        results.append(
            {
                "name": c.name,
                "substeps": c.substeps,
                "agents": n_agents,
                "env_steps_per_s": {"median": med, "min": min(c.rates), "max": max(c.rates)},
                "agent_substeps_per_s": n_agents * c.substeps * med,
                "us_per_env_step": 1e6 / med,
                "ratio_to_baseline": med / base_med,
                "episodes_per_repeat": c.episodes,
                "rates": c.rates,
            }
        )
        c.env.close()

    print()
    head = (
        f"{'config':<22} {'substeps':>8} {'env-steps/s':>12} {'min':>9} {'max':>9} "
        f"{'us/step':>8} {'agent-substeps/s':>17} {'vs baseline':>11} {'episodes':>8}"
    )
    print(head)
    print("-" * len(head))
    for r in results:
        s = r["env_steps_per_s"]
        print(
            f"{r['name']:<22} {r['substeps']:>8} {s['median']:>12,.0f} {s['min']:>9,.0f} "
            f"{s['max']:>9,.0f} {r['us_per_env_step']:>8,.0f} "
            f"{r['agent_substeps_per_s']:>17,.0f} {r['ratio_to_baseline']:>10.3f}x "
            f"{r['episodes_per_repeat'][0]:>8}"
        )
    print(
        f"\nenv-steps/s: median over {args.repeats} repeats of {args.steps} steps (min/max "
        f"beside it), resets included; agent-substeps/s = agents x substeps x median; "
        f"'vs baseline' = median / {BASELINE} median; episodes = episodes ended per repeat."
    )

    if args.json:
        out = {
            "benchmark": "env_step",
            "machine": facts,
            "args": vars(args) | {"max_cycles": max_cycles},
            "baseline": BASELINE,
            "results": results,
        }
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump(out, f, indent=2)
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
