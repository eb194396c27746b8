"""Collisions on MPE2's ``simple_spread`` (3 agents, continuous actions, 25 steps) and VMAS's
``navigation`` (4 agents, 100 steps, one batch of all episodes) with and without the shield
(:func:`shields.peers.mpe2_shield`, :class:`shields.peers.VmasShield`), over the same starts
and the same objective, with the exact distance between samples (agents move on straight
segments in MPE2's step and in each of VMAS's substeps).

Three objectives: ``attack`` (every agent drives at full force toward the next one),
``random`` (uniform actions from a seeded Generator) and ``goal`` (agent i drives toward its
own goal, landmark i in MPE2, at up to 1 m/s², the shield's μ̄, in both runs); the shield's
measurements exact or with an error uniform in a ball (0.05 m MPE2, 0.03 m VMAS).
"arrived" is the share of agents within 0.1 m of their goal at the episode's end (the
liveness to read beside the collisions, meaningful for ``goal``). Starts are the shield's:
the simulator's own draws, redrawn while two agents are within the design's largest h_i
(the theorem's hypothesis); the unshielded run uses the very same starts. Prints one row
per setting.

    python benchmarks/peer_shield.py [--episodes 1000] [--envs mpe2 vmas]
        [--objectives attack random goal]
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


def _toward(q, target, limit):
    """Accelerations toward ``target``: min(limit, 2 · distance) along the direction."""
    d = target - q
    dist = np.linalg.norm(d, axis=-1, keepdims=True)
    return d / np.maximum(dist, 1e-12) * np.minimum(limit, 2.0 * dist)


def goal(env, agents, rng):
    """Agent i drives toward landmark i at up to 1 m/s² (the shield's μ̄, in both runs)."""
    world = env.unwrapped.world
    q = np.array([a.state.p_pos for a in world.agents])
    target = np.array([lm.state.p_pos for lm in world.landmarks[: len(q)]])
    acc = _toward(q, target, 1.0) / 5.0  # action units: accel / sensitivity
    out = {}
    for i, a in enumerate(agents):
        x, y = acc[i]
        out[a] = np.array([0, max(-x, 0), max(x, 0), max(-y, 0), max(y, 0)], dtype=np.float32)
    return out


def _arrived_mpe2(env) -> float:
    world = env.unwrapped.world
    q = np.array([a.state.p_pos for a in world.agents])
    target = np.array([lm.state.p_pos for lm in world.landmarks[: len(q)]])
    return float(np.mean(np.linalg.norm(q - target, axis=-1) < ARRIVED))


#: an agent counts as arrived within this distance of its goal at the episode's end [m]
ARRIVED = 0.1


def run(objective, shielded: bool, noise: float, episodes: int):
    from mpe2 import simple_spread_v3

    env = simple_spread_v3.parallel_env(continuous_actions=True, N=3, max_cycles=25)
    sh = mpe2_shield(env, noise=noise)
    front = sh if shielded else env
    hit_episodes, hit_steps, low, cert, steps, arrived = 0, 0, np.inf, 0.0, 0, 0.0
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
        arrived += _arrived_mpe2(env)
    return (hit_episodes, hit_steps, low, (cert / steps if shielded else float("nan")),
            sh.design, arrived / episodes)  # fmt: skip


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
        elif name == "goal":
            q = torch.stack([a.state.pos for a in env.world.agents], 1).double().numpy()
            target = torch.stack([a.goal.state.pos for a in env.world.agents], 1).double().numpy()
            acc = _toward(q, target, 1.0)
            actions = [torch.as_tensor(acc[:, i], dtype=torch.float32) for i in range(q.shape[1])]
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
    q = torch.stack([a.state.pos for a in env.world.agents], 1)
    target = torch.stack([a.goal.state.pos for a in env.world.agents], 1)
    arrived = float((torch.linalg.vector_norm(q - target, dim=-1) < ARRIVED).double().mean())
    return (int(hit.sum()), hit_steps, low, (np.mean(cert) if shielded else float("nan")),
            sh.design, arrived)  # fmt: skip


OBJECTIVES = {"attack": attack, "random": random, "goal": goal}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--episodes", type=int, default=1000)
    p.add_argument("--envs", nargs="+", choices=("mpe2", "vmas"), default=["mpe2", "vmas"])
    p.add_argument("--objectives", nargs="+", choices=tuple(OBJECTIVES),
                   default=list(OBJECTIVES))  # fmt: skip
    args = p.parse_args()
    print(f"{args.episodes} episodes per row; MPE2 simple_spread N = 3, 25 steps; VMAS "
          f"navigation N = 4, 100 steps")  # fmt: skip
    print("| env | objective | noise Δ [m] | shield | episodes with a collision | colliding "
          "steps | min distance [m] | r + ε [m] | certified share | arrived | time [s] |"
          )  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for env in args.envs:
        for name in args.objectives:
            objective = OBJECTIVES[name]
            for noise in (0.0, 0.05) if env == "mpe2" else (0.0, 0.03):
                for shielded in (False, True):
                    t0 = time.perf_counter()
                    if env == "mpe2":
                        out = run(objective, shielded, noise, args.episodes)
                    else:
                        out = run_vmas(name, shielded, noise, args.episodes)
                    eps_hit, steps_hit, low, cert, d, arrived = out
                    print(f"| {env} | {name} | {noise} | {'law' if shielded else 'none'} | "
                          f"{eps_hit} | {steps_hit} | {low:.4f} | {d.r_eps:.3f} | "
                          f"{'' if cert != cert else f'{cert:.4f}'} | {arrived:.3f} | "
                          f"{time.perf_counter() - t0:.1f} |", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
