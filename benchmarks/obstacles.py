"""Static obstacles: the law against no shield on the ``"pillars"`` scenario
(``docs/obstacles.md``).

N agents swap antipodally across a circle whose every straight path crosses a central pillar
(radius 1.5 m by default; four more on the diagonals). Two objectives, each agent at full
authority: ``goal`` (the paper's, straight at the goal: through the pillar) and ``chase``
(the attack: straight at the nearest measured obstacle centre while one is detected).
Sensing: the paper's models, and the tangent, far and greedy adversaries at full
Δ = 1.5 m. Every row runs the same episodes (episode e seeded ``seed + e``) with the law
(``AvoidanceShield``'s, the design of ``design_for``; N > 2: R = 7 m and a crosstalk share of
10 %) and without a shield. Per row:

- obstacle contacts (an agent within r* of an obstacle's surface at any instant, between
  samples too: ``obstacle_min_distance``), entries into Ω of an obstacle (surface distance
  ≤ the design's r), agent–agent collisions;
- certified: episodes whose every agent reported ``certified`` at every step with no
  measurement beyond its bound;
- success (every agent at its goal), agents arrived at the episode's end, deadlocks (before
  success, no agent faster than 0.05 m/s for 5 s in a row);
- the smallest surface distance of the row [m].

``max_cycles`` is three times the slowest agent's straight-line time across the circle,
fixed before measuring.

    .venv/bin/python benchmarks/obstacles.py                       # 1000 episodes per row
    .venv/bin/python benchmarks/obstacles.py --episodes 100 --ns 2 --sensing paper
"""

from __future__ import annotations

import argparse
import math
import platform
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from colav_env.config import EnvConfig, make_config  # noqa: E402
from colav_env.core import BatchedCore  # noqa: E402
from colav_env.scenarios import Pillars  # noqa: E402
from colav_env.sensing import TangentAdversary  # noqa: E402
from shields import design_for  # noqa: E402
from shields.shield import checked_controller  # noqa: E402
from train.policies import ObsLayout, goal_policy  # noqa: E402

SENSING = {
    "paper": None,
    "tangent": TangentAdversary(1.5),
    "far": TangentAdversary(1.5, mode="far"),
    "greedy": TangentAdversary(1.5, mode="greedy"),
}
OBJECTIVES = ("goal", "chase")
DEADLOCK_SPEED, DEADLOCK_SECONDS = 0.05, 5.0


def config_for(N: int, sensing: str, radius: float) -> EnvConfig:
    kw: dict = {"n_agents": N, "scenario": Pillars(radius)}
    if SENSING[sensing] is not None:
        kw["sensing"] = SENSING[sensing]
    if N > 2:
        kw["R"] = 7.0
    cfg = make_config(**kw)
    d = _design(cfg)
    probe = BatchedCore(cfg, controller=checked_controller(cfg, d, strict=False)[1])
    eta = min(a.eta for a in cfg.agents)
    return make_config(cfg, max_cycles=int(math.ceil(3 * 2 * probe.circle_radius() / eta / cfg.dt)))


def _design(cfg: EnvConfig):
    return design_for(cfg) if cfg.n_agents == 2 else design_for(cfg, crosstalk=0.1)


def chase(core: BatchedCore) -> np.ndarray:
    """Every agent straight at the nearest measured obstacle centre (its observation's first
    obstacle slot) while one is detected, else at its goal; full authority."""
    obs = core.observations()
    n, Ko = core.n, core.k_obst
    base = core.obs_dim - Ko * (n + 2)
    seen = obs[..., core.obs_dim - Ko][..., None] > 0
    a = np.where(seen, obs[..., base : base + n], obs[..., :n])
    return a / np.maximum(np.linalg.norm(a, axis=-1, keepdims=True), 1e-12)


def run_row(cfg: EnvConfig, shielded: bool, objective: str, *, episodes: int, seed: int,
            batch: int) -> dict:  # fmt: skip
    d = _design(cfg)
    layout = ObsLayout.of(cfg)
    mu = [a.mu_bar for a in cfg.agents]
    stall = int(round(DEADLOCK_SECONDS / cfg.dt))
    tot = dict(contacts=0, omega=0, collisions=0, certified=0, success=0, deadlocks=0)
    arrived, min_surface = [], np.inf
    for start in range(0, episodes, batch):
        B = min(batch, episodes - start)
        ctl = None
        if shielded:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                ctl = checked_controller(cfg, d, strict=False)[1]
        core = BatchedCore(cfg, n_scenes=B, controller=ctl)
        core.seed(list(range(seed + start, seed + start + B)))
        core.reset_scenes(range(B))
        live = np.ones(B, bool)
        success, agents_hit = np.zeros(B, bool), np.zeros(B, bool)
        certified = np.ones(B, bool) if shielded else np.zeros(B, bool)
        still, deadlock = np.zeros(B, int), np.zeros(B, bool)
        got = np.zeros(B, int)
        for _ in range(cfg.max_cycles):
            act = chase(core) if objective == "chase" else goal_policy(
                core.observations(), mu_bar=mu, layout=layout)  # fmt: skip
            out = core.step(act)
            info = out.info
            success |= live & (info["success"].max(axis=1) > 0)
            agents_hit |= live & (info["min_distance"].min(axis=1) <= cfg.r_star)
            if shielded:
                ok = (info["certified"].min(axis=1) == 1.0) & (
                    info["sensing_bound_exceeded"].max(axis=1) == 0.0
                )
                certified &= ~live | ok
            moving = np.linalg.norm(core.v, axis=-1).max(axis=1) > DEADLOCK_SPEED
            still = np.where(live & ~moving, still + 1, 0)
            deadlock |= live & ~success & (still >= stall)
            ended = live & (out.terminated | out.truncated)
            got[ended] = info["at_goal"][ended].sum(axis=1).astype(int)
            live &= ~ended
            if not live.any():
                break
        surface = core.min_obs.min(axis=1)
        tot["contacts"] += int((surface <= cfg.r_star).sum())
        tot["omega"] += int((surface <= d.r).sum())
        tot["collisions"] += int(agents_hit.sum())
        tot["certified"] += int(certified.sum())
        tot["success"] += int(success.sum())
        tot["deadlocks"] += int(deadlock.sum())
        arrived += got.tolist()
        min_surface = min(min_surface, float(surface.min()))
    return dict(tot, episodes=episodes, arrived=float(np.mean(arrived)), min_surface=min_surface,
                r=d.r, max_cycles=cfg.max_cycles)  # fmt: skip


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--ns", type=int, nargs="+", default=[2, 8])
    p.add_argument("--sensing", nargs="+", choices=list(SENSING), default=list(SENSING))
    p.add_argument("--objectives", nargs="+", choices=OBJECTIVES, default=list(OBJECTIVES))
    p.add_argument("--episodes", type=int, default=1000)
    p.add_argument("--batch", type=int, default=250)
    p.add_argument("--radius", type=float, default=1.5, help="the pillars' radius [m]")
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    cpu = platform.processor() or platform.machine()
    print(f"Obstacles benchmark ({time.strftime('%Y-%m-%d')}, {cpu}, seed {a.seed}, pillars "
          f"of radius {a.radius} m)\n")  # fmt: skip
    print("| N | sensing | objective | layer | episodes | obstacle contacts | in Ω of an obstacle "
          "| agent collisions | certified | success | arrived / N | deadlocks | min surface "
          "distance [m] | r [m] |")  # fmt: skip
    print("|" + "---|" * 14)
    for N in a.ns:
        for sensing in a.sensing:
            cfg = config_for(N, sensing, a.radius)
            for objective in a.objectives:
                for shielded in (True, False):
                    r = run_row(cfg, shielded, objective, episodes=a.episodes, seed=a.seed,
                                batch=a.batch)  # fmt: skip
                    cert = str(r["certified"]) if shielded else "–"
                    print(
                        f"| {N} | {sensing} | {objective} | {'law' if shielded else 'none'} | "
                        f"{r['episodes']} | {r['contacts']} | {r['omega']} | {r['collisions']} | "
                        f"{cert} | {r['success']} | {r['arrived']:.2f} / {N} | {r['deadlocks']} | "
                        f"{r['min_surface']:.3f} | {r['r']:.3f} |",
                        flush=True,
                    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
