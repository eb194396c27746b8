"""Collisions on MPE2's ``simple_spread`` (3 agents, continuous actions, 25 steps) and VMAS's
``navigation`` (4 agents, 100 steps, one batch of all episodes) with and without the shield
(:func:`shields.peers.mpe2_shield`, :class:`shields.peers.VmasShield`), over the same starts
and the same objective, with the exact distance between samples (agents move on straight
segments in MPE2's step and in each of VMAS's substeps).

Two objectives: ``attack`` (every agent drives at full force toward the next one) and
``random`` (uniform actions in [0, 1]⁵ from a seeded Generator); the shield's measurements
exact or with an error uniform in a ball of radius 0.05 m. Starts are the shield's: MPE2's
own draws, redrawn while two agents are within the design's largest h_i (the theorem's
hypothesis); the unshielded run uses the very same starts. Prints one row per setting.

    python benchmarks/peer_shield.py [--episodes 1000] [--envs mpe2 vmas]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from shields.peers import (
    VmasShield,
    mpe2_pursuit,
    mpe2_shield,
    segment_min_distance,
    vmas_pursuit,
)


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


def run_vmas(name: str, shielded: bool, noise: float, episodes: int, steps: int = 100):
    """One batch of ``episodes`` VMAS navigation scenes of ``steps`` steps."""
    import torch
    import vmas

    env = vmas.make_env("navigation", num_envs=episodes, device="cpu", continuous_actions=True,
                        seed=0, n_agents=4)  # fmt: skip
    sh = VmasShield(env, noise=noise)
    sh.reset(seed=0)  # both runs start where the shield's hypotheses hold
    gen = torch.Generator().manual_seed(1)
    hit = torch.zeros(episodes, dtype=torch.bool)
    hit_steps, low, cert = 0, np.inf, []
    for _ in range(steps):
        if name == "attack":
            actions = vmas_pursuit(env)
        else:
            actions = [torch.rand((episodes, 2), generator=gen) * 2 - 1 for _ in env.agents]
        q0 = torch.stack([a.state.pos for a in env.world.agents], 1).double()
        if shielded:
            _, _, _, infos = sh.step(actions)
            gap = torch.stack([i["min_distance"] for i in infos], 1).amin(1).numpy()
            cert.append(float(torch.stack([i["certified"] for i in infos]).mean()))
        else:
            env.step(actions)
            q1 = torch.stack([a.state.pos for a in env.world.agents], 1).double()
            v1 = torch.stack([a.state.vel for a in env.world.agents], 1).double()
            mid = q1 - 0.5 * sh.integrator.dt * v1  # VMAS's 2 substeps
            gap = np.minimum(segment_min_distance(q0.numpy(), mid.numpy()),
                             segment_min_distance(mid.numpy(), q1.numpy())).min((1, 2))  # fmt: skip
        low = min(low, float(gap.min()))
        hit |= torch.as_tensor(gap <= sh.r_star)
        hit_steps += int((gap <= sh.r_star).sum())
    return int(hit.sum()), hit_steps, low, (np.mean(cert) if shielded else float("nan")), sh.design


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--episodes", type=int, default=1000)
    p.add_argument("--envs", nargs="+", choices=("mpe2", "vmas"), default=["mpe2", "vmas"])
    args = p.parse_args()
    print(f"{args.episodes} episodes per row; MPE2 simple_spread N = 3, 25 steps; VMAS "
          f"navigation N = 4, 100 steps")  # fmt: skip
    print("| env | objective | noise Δ [m] | shield | episodes with a collision | colliding "
          "steps | min distance [m] | r + ε [m] | certified share | time [s] |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|---|")
    for env in args.envs:
        for name, objective in (("attack", attack), ("random", random)):
            for noise in (0.0, 0.05) if env == "mpe2" else (0.0, 0.03):
                for shielded in (False, True):
                    t0 = time.perf_counter()
                    if env == "mpe2":
                        out = run(objective, shielded, noise, args.episodes)
                    else:
                        out = run_vmas(name, shielded, noise, args.episodes)
                    eps_hit, steps_hit, low, cert, d = out
                    print(f"| {env} | {name} | {noise} | {'law' if shielded else 'none'} | "
                          f"{eps_hit} | {steps_hit} | {low:.4f} | {d.r_eps:.3f} | "
                          f"{'' if cert != cert else f'{cert:.4f}'} | "
                          f"{time.perf_counter() - t0:.1f} |", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
