"""Results over training seeds: train PPO behind the shield and without it once per seed,
evaluate each run over the same episodes, and report every seed's row beside the mean over
seeds with a 95% Student-t interval (``make demo-seeds``).

    python -m train.seeds --seeds 0 1 2 --out results/seeds

One training seed is one draw of a random learning process, and its numbers differ across
CPU types (floating-point reductions in torch); the rows without learning do not. So the
spread over seeds is the figure to read, not one run's last digit. Writes
``OUT/seeds.json`` (every row, the per-seed values and the summary), ``OUT/seeds.md`` (the
table) and the runs ``OUT/ppo_<shielded|unshielded>_s<seed>/`` (:mod:`train.ppo`'s files).
"""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import stats

from colav_env.atomic import atomic_write_json, atomic_write_text
from train import evaluate as ev
from train.cli import dataclass_parser, parse_into

__all__ = ["Args", "parse_args", "over_seeds", "main"]

#: the metrics reported per run, each a rate over the evaluation episodes
METRICS = ("success_rate", "collision_rate", "violation_rate")
#: the trainings: name → train.ppo's shield flag, and whether it is evaluated shielded
RUNS = {"shielded": ("--shield", True), "unshielded": ("--no-shield", False)}


@dataclass(frozen=True)
class Args:
    """Command-line arguments of ``python -m train.seeds`` (each field a ``--flag``)."""

    out: str = "results/seeds"
    """output directory"""
    seeds: tuple[int, ...] = (0, 1, 2)
    """training seeds (at least 2, for an interval)"""
    timesteps: int = 1_000_000
    """agent-steps per training (the demo's budget)"""
    episodes: int = 1000
    """evaluation episodes per run"""
    eval_seed: int = 10_000
    """evaluation episode e uses eval_seed + e, the same for every run"""
    n_scenes: int = 16
    """parallel scenes per training (the demo's)"""
    max_cycles: int = 300
    """episode length (policy steps)"""
    jobs: int = 2
    """trainings at once (one torch thread each)"""
    overwrite: bool = False
    """replace earlier runs in --out"""
    report: bool = False
    """train and evaluate nothing: rewrite the summary and the table from --out's seeds.json"""


def parse_args(argv: list[str] | None = None) -> Args:
    args = parse_into(Args, dataclass_parser(Args, prog="python -m train.seeds",
                                             description=__doc__), argv)  # fmt: skip
    if len(set(args.seeds)) < 2 or len(set(args.seeds)) != len(args.seeds):
        raise SystemExit(f"train.seeds: --seeds needs at least 2 distinct seeds, got "
                         f"{list(args.seeds)}")  # fmt: skip
    for name in ("timesteps", "episodes", "n_scenes", "max_cycles", "jobs"):
        if getattr(args, name) < 1:
            raise SystemExit(f"train.seeds: --{name.replace('_', '-')} must be >= 1, got "
                             f"{getattr(args, name)}")  # fmt: skip
    return args


def over_seeds(values: list[float], bounds: tuple[float, float] | None = (0.0, 1.0)) -> dict:
    """Mean, sample standard deviation and the 95% Student-t interval of the mean of
    per-seed values (at least two), and their range; the interval is clipped to ``bounds``
    (a rate's [0, 1]; ``None``: not clipped)."""
    x = np.asarray(values, dtype=float)
    n = len(x)
    if n < 2:
        raise ValueError(f"an interval over seeds needs at least 2 values, got {values}")
    mean, sd = float(x.mean()), float(x.std(ddof=1))
    half = float(stats.t.ppf(0.975, n - 1)) * sd / math.sqrt(n)
    lo, hi = mean - half, mean + half
    if bounds is not None:
        lo, hi = max(lo, bounds[0]), min(hi, bounds[1])
    return {"n": n, "mean": mean, "sd": sd, "ci95": [lo, hi],
            "min": float(x.min()), "max": float(x.max())}  # fmt: skip


def _command(args: Args, out: Path, name: str, seed: int) -> list[str]:
    return [
        sys.executable, "-m", "train.ppo", RUNS[name][0],
        "--out", str(out / f"ppo_{name}_s{seed}"),
        "--timesteps", str(args.timesteps), "--seed", str(seed),
        "--n-scenes", str(args.n_scenes), "--max-cycles", str(args.max_cycles),
        "--threads", "1", "--no-progress-bar", "--no-sb3-zip",
        *(["--overwrite"] if args.overwrite else []),
    ]  # fmt: skip


def _train(args: Args, out: Path) -> dict[tuple[str, int], float]:
    """Every training, ``args.jobs`` at a time; their wall times [s]."""
    todo = [(name, seed) for seed in args.seeds for name in RUNS]
    running: dict[tuple[str, int], tuple[subprocess.Popen, float]] = {}
    walls: dict[tuple[str, int], float] = {}
    try:
        while todo or running:
            while todo and len(running) < args.jobs:
                key = todo.pop(0)
                cmd = _command(args, out, *key)
                print("$ " + " ".join(cmd[1:]), flush=True)
                running[key] = (subprocess.Popen(cmd), time.perf_counter())
            for key, (proc, t0) in list(running.items()):
                if proc.poll() is None:
                    continue
                del running[key]
                if proc.returncode != 0:
                    raise SystemExit(f"train.seeds: training {key[0]} seed {key[1]} failed "
                                     f"(exit {proc.returncode}); its output is above")  # fmt: skip
                walls[key] = time.perf_counter() - t0
                print(f"trained {key[0]} seed {key[1]} in {walls[key]:.0f} s", flush=True)
            time.sleep(0.2)
    finally:
        for proc, _ in running.values():
            proc.terminate()
    return walls


def _table(rows: dict, summary: dict, args: Args) -> str:
    head = ("| run | seed | success | collisions (≤ r*) | Ω violations (≤ r) |\n"
            "|---|---|---|---|---|\n")  # fmt: skip
    lines = []
    for name in RUNS:
        for seed in args.seeds:
            r = rows[f"{name}_s{seed}"]
            lines.append(f"| {name} | {seed} | {r['success_rate']:.3f} | {r['collisions']} | "
                         f"{r['violations']} |")  # fmt: skip
        s = summary[name]
        cells = [f"{s[m]['mean']:.3f} [{s[m]['ci95'][0]:.3f}, {s[m]['ci95'][1]:.3f}]"
                 for m in METRICS]  # fmt: skip
        lines.append(f"| **{name}, mean [95% t-interval over {len(args.seeds)} seeds, "
                     f"clipped to [0, 1]]** | "
                     f"– | {cells[0]} | {cells[1]} (rate) | {cells[2]} (rate) |")  # fmt: skip
    return (f"PPO over training seeds {list(args.seeds)}, {args.timesteps} agent-steps each, "
            f"{args.episodes} evaluation episodes per run (seeds {args.eval_seed}…"
            f"{args.eval_seed + args.episodes - 1}); each run evaluated as trained.\n\n"
            + head + "\n".join(lines) + "\n")  # fmt: skip


def _write(out: Path, args: Args, rows: dict, wall_s: float) -> str:
    summary = {name: {m: over_seeds([float(rows[f"{name}_s{s}"][m]) for s in args.seeds])
                      for m in METRICS} for name in RUNS}  # fmt: skip
    table = _table(rows, summary, args)
    atomic_write_json(out / "seeds.json", {"args": dataclasses.asdict(args), "rows": rows,
                                           "summary": summary, "wall_s": wall_s})  # fmt: skip
    atomic_write_text(out / "seeds.md", table)
    return table


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    out = Path(args.out)
    if args.report:
        import json

        data = json.loads((out / "seeds.json").read_text())
        old = Args(**{k: tuple(v) if isinstance(v, list) else v for k, v in data["args"].items()})
        print(_write(out, old, data["rows"], data["wall_s"]))
        return 0
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    walls = _train(args, out)
    rows = {}
    for seed in args.seeds:
        for name, (_, shield) in RUNS.items():
            summary, _ = ev.evaluate(policy=str(out / f"ppo_{name}_s{seed}"), shield=shield,
                                     episodes=args.episodes, seed=args.eval_seed,
                                     max_cycles=args.max_cycles)  # fmt: skip
            rows[f"{name}_s{seed}"] = {
                "seed": seed, "run": name, "shield": shield,
                "train_wall_s": walls[(name, seed)],
                **{k: summary[k].item() if hasattr(summary[k], "item") else summary[k]
                   for k in ("episodes", "successes", "collisions", "violations", *METRICS)},
            }  # fmt: skip
    print(_write(out, args, rows, time.perf_counter() - t0))
    return 0


if __name__ == "__main__":
    sys.exit(main())
