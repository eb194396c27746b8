"""Where the time of a colav env step goes: cProfile, top functions by cumulative time.

Drives the same loop as ``benchmarks/env_step.py`` (seeded random actions, reset when the
episode ends) under ``cProfile`` and prints the top ``--top`` functions by cumulative and
by own (tottime) time. cProfile's per-call overhead inflates small Python functions, so
read the shares, not the absolute times; ``env_step.py`` gives the real rate.

Run::

    .venv/bin/python benchmarks/profile_step.py                # shielded env
    .venv/bin/python benchmarks/profile_step.py --plain        # without the shield
    .venv/bin/python benchmarks/profile_step.py --pstats out.prof   # keep the raw stats
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from env_step import draw_actions, run_steps  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--steps", type=int, default=2000, help="profiled env steps (2000)")
    p.add_argument("--seed", type=int, default=0, help="seed of env resets and actions (0)")
    p.add_argument("--top", type=int, default=15, help="rows per table (15)")
    p.add_argument("--plain", action="store_true", help="profile the env without the shield")
    p.add_argument("--pstats", metavar="OUT", help="also dump the raw stats to OUT")
    args = p.parse_args(argv)

    from colav_env import colav_v0
    from shields import AvoidanceShield

    env = colav_v0.parallel_env() if args.plain else AvoidanceShield(colav_v0.parallel_env())
    run_steps(env, draw_actions(env, 300, args.seed + 1), args.seed + 1)  # warm-up
    actions = draw_actions(env, args.steps, args.seed)

    prof = cProfile.Profile()
    prof.enable()
    elapsed, episodes = run_steps(env, actions, args.seed)
    prof.disable()
    name = "colav (plain)" if args.plain else "colav+shield"
    print(
        f"{name}: {args.steps} steps, {episodes} episodes, {elapsed:.2f} s under cProfile "
        f"({args.steps / elapsed:,.0f} env-steps/s with profiling overhead)\n"
    )
    stats = pstats.Stats(prof).strip_dirs()
    print(f"--- top {args.top} by cumulative time")
    stats.sort_stats("cumulative").print_stats(args.top)
    print(f"--- top {args.top} by own time (tottime)")
    stats.sort_stats("tottime").print_stats(args.top)
    if args.pstats:
        stats.dump_stats(args.pstats)
        print(f"wrote {args.pstats}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
