"""Crowds: safety and liveness of the safety layers at N agents (``docs/crowds.md``).

For the circle and random scenarios at N = 4 … 64, under exact, the paper's and adversarial
sensing, every agent driving at its goal (the paper's objective, Sec. V), each layer — the
crowd rule (``CrowdShield``), the paper's law summed over neighbours (``AvoidanceShield`` with
a design for a crosstalk share of 10 %), the CBF-QP filter (``cbf``, ``cbf_robust``) and no
shield — runs the same episodes (episode e seeded ``seed + e``). Per row:

- collisions (an episode with a pair within r*), entries into r_g (a pair within the crowd
  rule's guaranteed separation, the same radius for every layer of the row);
- certified: episodes whose every agent reported ``certified`` at every step with no
  measurement beyond its bound (the crowd rule and the law; the crowd rule's is 100 % by
  construction where its hypotheses hold);
- success (every agent at its goal, the env's ``success``), agents arrived per episode (at
  their goals at the episode's end), time to goal of the successful episodes [s];
- deadlock: an episode in which, before success, no agent moved faster than 0.05 m/s for
  5 s in a row;
- the layer's cost per agent-substep: the step with the layer against the same step without
  it, timed in interleaved repeats in one process; the median difference with its spread
  (min–max), printed "unresolved" where the spread covers zero.

``max_cycles`` is documented, not tuned: three times the straight-line travel time of the
slowest agent across the scenario (circle: its diameter; random: the arena's diagonal).
R = 7 m (the paper's 5.5 m cannot hold its sensing bound beside a neighbour of η = 5 m/s).

    .venv/bin/python benchmarks/crowds.py                          # the full table (long)
    .venv/bin/python benchmarks/crowds.py --ns 4 8 --episodes 20 --layers crowd none
    .venv/bin/python benchmarks/crowds.py --json results/crowds.json --md results/crowds.md
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from colav_env.atomic import atomic_write_text  # noqa: E402
from colav_env.config import EnvConfig, make_config  # noqa: E402
from colav_env.controller import Controller  # noqa: E402
from colav_env.core import BatchedCore  # noqa: E402
from colav_env.sensing import Exact, TangentAdversary  # noqa: E402
from shields import crowd_controller, crowd_design, design_for  # noqa: E402
from shields.cbf import cbf_controller  # noqa: E402
from shields.shield import checked_controller  # noqa: E402
from train.policies import ObsLayout, goal_policy  # noqa: E402

LAYERS = ("crowd", "law", "cbf", "cbf_robust", "none")
SENSING = ("exact", "paper", "adversary")
SCENARIOS = ("circle", "random")
R = 7.0
#: the adversary: every measurement Δ off the observer's path ahead (the greedy attack)
ADVERSARY_DELTA = 1.5
DEADLOCK_SPEED, DEADLOCK_SECONDS = 0.05, 5.0


def config_for(scenario: str, N: int, sensing: str) -> EnvConfig:
    kw: dict = {"n_agents": N, "scenario": scenario, "R": R}
    if sensing == "exact":
        kw["sensing"] = Exact()
    elif sensing == "adversary":
        kw["sensing"] = TangentAdversary(ADVERSARY_DELTA, mode="greedy")
    cfg = make_config(**kw)
    # the documented horizon: 3x the slowest agent's straight-line time across the scene
    probe = BatchedCore(cfg, n_scenes=1, controller=crowd_controller(cfg))
    span = 2 * probe.circle_radius() if scenario == "circle" else 2 * math.sqrt(2) * cfg.arena
    eta = min(a.eta for a in cfg.agents)
    return make_config(cfg, max_cycles=int(math.ceil(3 * span / eta / cfg.dt)))


def controller_for(layer: str, cfg: EnvConfig) -> Controller | None:
    if layer == "crowd":
        return crowd_controller(cfg)
    if layer == "law":
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return checked_controller(cfg, design_for(cfg, crosstalk=0.1), strict=False)[1]
    if layer in ("cbf", "cbf_robust"):
        return cbf_controller(cfg, variant=layer)
    return None


def run_row(cfg: EnvConfig, layer: str, *, episodes: int, seed: int, batch: int) -> dict:
    """Every episode of one row, ``batch`` scenes at a time; the per-row statistics."""
    r_g = crowd_design(cfg).r_g
    mu = [a.mu_bar for a in cfg.agents]
    layout = ObsLayout.of(cfg)
    stall_steps = int(round(DEADLOCK_SECONDS / cfg.dt))
    rows = []
    for start in range(0, episodes, batch):
        B = min(batch, episodes - start)
        core = BatchedCore(cfg, n_scenes=B, controller=controller_for(layer, cfg))
        core.seed(list(range(seed + start, seed + start + B)))
        core.reset_scenes(range(B))
        live = np.ones(B, bool)
        success = np.zeros(B, bool)
        collided = np.zeros(B, bool)
        certified = np.ones(B, bool) if "certified" in core.info_keys else np.zeros(B, bool)
        steps = np.zeros(B, int)
        still = np.zeros(B, int)
        deadlock = np.zeros(B, bool)
        arrived = np.zeros(B, int)
        for _ in range(cfg.max_cycles):
            out = core.step(goal_policy(core.observations(), mu_bar=mu, layout=layout))
            info = out.info
            steps[live] += 1
            success |= live & (info["success"].max(axis=1) > 0)
            collided |= live & (info["collision"].max(axis=1) > 0)
            if "certified" in info:
                ok = (info["certified"].min(axis=1) == 1.0) & (
                    info["sensing_bound_exceeded"].max(axis=1) == 0.0
                )
                certified &= ~live | ok
            moving = np.linalg.norm(core.v, axis=-1).max(axis=1) > DEADLOCK_SPEED
            still = np.where(live & ~moving, still + 1, 0)
            deadlock |= live & ~success & (still >= stall_steps)
            ended = live & (out.terminated | out.truncated)
            arrived[ended] = info["at_goal"][ended].sum(axis=1).astype(int)
            live &= ~ended
            if not live.any():
                break
        min_dist = core.scene_min_distance
        for b in range(B):
            rows.append(
                dict(
                    collision=bool(collided[b]),
                    in_rg=bool(min_dist[b] <= r_g),
                    certified=bool(certified[b]),
                    success=bool(success[b]),
                    arrived=int(arrived[b]),
                    time=float(steps[b] * cfg.dt) if success[b] else None,
                    deadlock=bool(deadlock[b]),
                    min_distance=float(min_dist[b]),
                )
            )
    times = [r["time"] for r in rows if r["time"] is not None]
    return dict(
        episodes=len(rows),
        r_g=r_g,
        max_cycles=cfg.max_cycles,
        collisions=sum(r["collision"] for r in rows),
        in_rg=sum(r["in_rg"] for r in rows),
        certified=sum(r["certified"] for r in rows),
        success=sum(r["success"] for r in rows),
        arrived_mean=float(np.mean([r["arrived"] for r in rows])),
        time_to_goal=float(np.mean(times)) if times else None,
        deadlocks=sum(r["deadlock"] for r in rows),
        min_distance=float(min(r["min_distance"] for r in rows)),
    )


def filter_cost(cfg: EnvConfig, layers, *, scenes: int, steps: int, repeats: int) -> dict:
    """µs per agent-substep each layer adds to the unfiltered step: interleaved repeats
    of ``steps`` steps of ``scenes`` scenes from the same start; (median, min, max) of the
    paired differences."""
    cores = {}
    for layer in ("none", *[x for x in layers if x != "none"]):
        core = BatchedCore(cfg, n_scenes=scenes, controller=controller_for(layer, cfg))
        cores[layer] = core
    layout = ObsLayout.of(cfg)
    mu = [a.mu_bar for a in cfg.agents]
    times: dict = {k: [] for k in cores}
    for rep in range(repeats + 1):
        for layer, core in cores.items():
            core.seed(list(range(scenes)))
            core.reset_scenes(range(scenes))
            t = time.perf_counter()
            for _ in range(steps):
                core.step(goal_policy(core.observations(), mu_bar=mu, layout=layout))
            if rep:  # the first round warms up
                times[layer].append(time.perf_counter() - t)
    per = scenes * cfg.n_agents * cfg.substeps * steps / 1e6
    out = {}
    for layer in layers:
        if layer == "none":
            continue
        diff = np.array(times[layer]) - np.array(times["none"])
        out[layer] = tuple(float(x / per) for x in (np.median(diff), diff.min(), diff.max()))
    return out


def fmt_cost(c) -> str:
    if c is None:
        return "–"
    med, lo, hi = c
    if lo <= 0.0 <= hi:
        return f"unresolved ({lo:+.2f}…{hi:+.2f})"
    return f"{med:+.2f} ({lo:+.2f}…{hi:+.2f})"


def markdown(results: list[dict], meta: dict) -> str:
    head = (
        "| scenario | N | sensing | layer | episodes | collisions | in r_g | certified | "
        "success | arrived / N | time to goal [s] | deadlocks | min dist [m] | r_g [m] | "
        "µs / agent-substep |\n|" + "---|" * 15
    )
    lines = [f"Crowds benchmark ({meta['when']}, {meta['cpu']}, seed {meta['seed']})", "", head]
    for r in results:
        if "error" in r:
            lines.append(
                f"| {r['scenario']} | {r['N']} | {r['sensing']} | {r['layer']} | – | "
                f"{r['error']} |" + " |" * 9
            )
            continue
        cert = f"{r['certified']}" if r["layer"] in ("crowd", "law") else "–"
        ttg = f"{r['time_to_goal']:.1f}" if r["time_to_goal"] is not None else "–"
        lines.append(
            f"| {r['scenario']} | {r['N']} | {r['sensing']} | {r['layer']} | {r['episodes']} | "
            f"{r['collisions']} | {r['in_rg']} | {cert} | {r['success']} | "
            f"{r['arrived_mean']:.2f} / {r['N']} | {ttg} | {r['deadlocks']} | "
            f"{r['min_distance']:.2f} | {r['r_g']:.2f} | {fmt_cost(r.get('cost'))} |"
        )
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--ns", type=int, nargs="+", default=[4, 8, 16, 32, 64])
    p.add_argument("--scenarios", nargs="+", choices=SCENARIOS, default=list(SCENARIOS))
    p.add_argument("--sensing", nargs="+", choices=SENSING, default=list(SENSING))
    p.add_argument("--layers", nargs="+", choices=LAYERS, default=list(LAYERS))
    p.add_argument("--episodes", type=int, default=50, help="episodes per row")
    p.add_argument("--batch", type=int, default=50, help="scenes stepped together")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--cost-steps", type=int, default=20, help="steps per timing repeat (0: off)")
    p.add_argument("--cost-repeats", type=int, default=5)
    p.add_argument("--json", type=Path, help="write the rows here (after every row)")
    p.add_argument("--md", type=Path, help="write the markdown table here")
    args = p.parse_args(argv)
    if args.episodes < 1 or args.batch < 1:
        p.error(f"--episodes and --batch must be >= 1, got {args.episodes}, {args.batch}")
    meta = dict(
        when=time.strftime("%Y-%m-%d %H:%M"),
        cpu=platform.processor() or platform.machine(),
        seed=args.seed,
        cores=os.cpu_count(),
        args={k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
    )
    try:
        with open("/proc/cpuinfo") as f:
            meta["cpu"] = next(ln.split(":", 1)[1].strip() for ln in f if "model name" in ln)
    except (OSError, StopIteration):
        pass
    print(f"# {meta['cpu']}, {meta['cores']} cores; {vars(args)}", flush=True)
    results: list[dict] = []
    for scenario in args.scenarios:
        for N in args.ns:
            for sensing in args.sensing:
                try:
                    cfg = config_for(scenario, N, sensing)
                    BatchedCore(cfg, 1, controller=crowd_controller(cfg)).reset_scenes([0])
                except (ValueError, RuntimeError) as exc:
                    row = dict(scenario=scenario, N=N, sensing=sensing, layer="all",
                               error=f"not run: {str(exc).splitlines()[0][:120]}")  # fmt: skip
                    print(row, flush=True)
                    results.append(row)
                    continue
                costs = {}
                if args.cost_steps > 0:
                    costs = filter_cost(cfg, args.layers, scenes=64, steps=args.cost_steps,
                                        repeats=args.cost_repeats)  # fmt: skip
                for layer in args.layers:
                    t = time.perf_counter()
                    try:
                        row = run_row(cfg, layer, episodes=args.episodes, seed=args.seed,
                                      batch=args.batch)  # fmt: skip
                    except (ValueError, RuntimeError) as exc:
                        row = {"error": f"not run: {str(exc).splitlines()[0][:120]}"}
                    row.update(scenario=scenario, N=N, sensing=sensing, layer=layer,
                               cost=costs.get(layer), seconds=time.perf_counter() - t)  # fmt: skip
                    results.append(row)
                    print(json.dumps(row), flush=True)
                    if args.json:
                        payload = {"meta": meta, "rows": results}
                        atomic_write_text(args.json, json.dumps(payload, indent=1))
    table = markdown(results, meta)
    print(table)
    if args.md:
        atomic_write_text(args.md, table)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
