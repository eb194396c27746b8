"""Collisions on MPE2's ``simple_spread`` (3 agents, continuous actions) with and without the
shield (:func:`shields.peers.mpe2_shield`), over the same starts and the same objective, with
the exact distance between samples (agents move on straight segments in MPE2's step).

Two objectives: ``attack`` (every agent drives at full force toward the next one) and
``random`` (uniform actions in [0, 1]⁵ from a seeded Generator); the shield's measurements
exact or with an error uniform in a ball of radius 0.05 m. Starts are the shield's: MPE2's
own draws, redrawn while two agents are within the design's largest h_i (the theorem's
hypothesis); the unshielded run uses the very same starts. Prints one row per setting.

    python benchmarks/peer_shield.py [--episodes 1000]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from shields.peers import mpe2_pursuit, mpe2_shield, segment_min_distance


def attack(env, agents, rng):
    return mpe2_pursuit(env, agents)


def random(env, agents, rng):
    return {a: rng.uniform(0, 1, 5).astype(np.float32) for a in agents}


def run(objective, shielded: bool, noise: float, episodes: int):
    from mpe2 import simple_spread_v3

    env = simple_spread_v3.parallel_env(continuous_actions=True, N=3, max_cycles=25)
    sh = mpe2_shield(env, noise=noise)
    front = sh if shielded else env
    hit_episodes, hit_steps, low, cert, steps = 0, 0, np.inf, 0.0, 0
    for ep in range(episodes):
        sh.reset(seed=ep)
        rng = np.random.default_rng(10_000 + ep)
        hit = False
        while front.agents:
            q0 = np.array([a.state.p_pos for a in env.unwrapped.world.agents])
            _, _, _, _, infos = front.step(objective(env, front.agents, rng))
            q1 = np.array([a.state.p_pos for a in env.unwrapped.world.agents])
            gap = segment_min_distance(q0, q1).min()
            low = min(low, gap)
            steps += 1
            if gap <= sh.r_star:
                hit, hit_steps = True, hit_steps + 1
            if shielded:
                cert += np.mean([infos[a]["certified"] for a in infos])
        hit_episodes += hit
    return hit_episodes, hit_steps, low, (cert / steps if shielded else float("nan")), sh.design


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--episodes", type=int, default=1000)
    args = p.parse_args()
    print(f"MPE2 simple_spread, N = 3, {args.episodes} episodes per row, 25 steps each")
    print(
        "| objective | noise Δ [m] | shield | episodes with a collision | colliding steps "
        "| min distance [m] | r + ε [m] | certified share | time [s] |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for name, objective in (("attack", attack), ("random", random)):
        for noise in (0.0, 0.05):
            for shielded in (False, True):
                t0 = time.perf_counter()
                eps_hit, steps_hit, low, cert, d = run(objective, shielded, noise, args.episodes)
                print(f"| {name} | {noise} | {'law' if shielded else 'none'} | {eps_hit} | "
                      f"{steps_hit} | {low:.4f} | {d.r_eps:.3f} | "
                      f"{'' if cert != cert else f'{cert:.4f}'} | "
                      f"{time.perf_counter() - t0:.1f} |", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
