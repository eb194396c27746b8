"""The environment's share of PPO training wall time.

    python benchmarks/ppo_share.py [--timesteps 100000] [--shield/--no-shield]

Trains SB3 PPO with ``train.ppo``'s default hyperparameters on the shielded VecEnv and
times, inside the same run, every ``step_wait``/``reset`` of the colav VecEnv (the core,
observations, rewards, infos, auto-resets) against the whole ``learn()`` call. Printed: both
times and the share; the rest is PPO (policy forward passes, GAE, SGD epochs).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--timesteps", type=int, default=100_000)
    p.add_argument("--shield", action=argparse.BooleanOptionalAction, default=True)
    p.add_argument("--threads", type=int, default=1)
    a = p.parse_args()

    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    from colav_env.vec_env import ColavVecEnv
    from colav_env.vec_env import make_vec_env as plain_vec_env
    from shields import make_vec_env as shielded_vec_env
    from train.ppo import Args

    args = Args()
    torch.set_num_threads(a.threads)
    spent = {"env": 0.0}
    orig_step, orig_reset = ColavVecEnv.step_wait, ColavVecEnv.reset

    def step_wait(self):
        t0 = time.perf_counter()
        out = orig_step(self)
        spent["env"] += time.perf_counter() - t0
        return out

    def reset(self):
        t0 = time.perf_counter()
        out = orig_reset(self)
        spent["env"] += time.perf_counter() - t0
        return out

    ColavVecEnv.step_wait, ColavVecEnv.reset = step_wait, reset
    make_vec_env = shielded_vec_env if a.shield else plain_vec_env
    venv = make_vec_env(args.n_scenes, seed=0, max_cycles=args.max_cycles)
    venv = VecNormalize(VecMonitor(venv), gamma=args.gamma)
    model = PPO("MlpPolicy", venv, n_steps=args.n_steps, batch_size=args.batch_size,
                n_epochs=args.n_epochs, learning_rate=args.learning_rate,
                policy_kwargs={"net_arch": list(args.net_arch)}, seed=0, device="cpu")  # fmt: skip
    model.learn(2 * args.n_steps * venv.num_envs)  # warm up (kernel load, torch init)
    spent["env"] = 0.0
    t0 = time.perf_counter()
    model.learn(a.timesteps, reset_num_timesteps=False)
    total = time.perf_counter() - t0
    print(f"PPO {a.timesteps} agent-steps, {args.n_scenes} scenes x 2 agents, "
          f"shield {'on' if a.shield else 'off'}, torch threads {a.threads}")  # fmt: skip
    print(
        f"learn(): {total:.2f} s; colav VecEnv step/reset: {spent['env']:.2f} s "
        f"= {100 * spent['env'] / total:.1f}% of training wall time "
        f"({a.timesteps / total:.0f} agent-steps/s overall)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
