"""SHA-256 digests of fixed-seed trajectories, to compare two checkouts bit for bit.

    python benchmarks/trajectory_digest.py            # in each checkout; compare the lines

Each line digests every observation, reward, done and info value of one run: PettingZoo
episodes (plain, shielded, the paper's scenario, the adversary, noise + delay; and eight
agents on the circle, plain, behind the law and behind the crowd rule; the pillars scenario
with static obstacles behind the law, at N = 2 and 4) and SB3 VecEnv runs
at 8 scenes (the serial kernel) and 128 (the parallel one), plain and shielded, under seeded
random actions. It runs on the checkout it is in and on older layouts of the package too
(it finds the shielded VecEnv either in shields or behind ``shield=True``; a checkout
without the crowd rule prints n/a for it). Infos added since (:data:`DIGESTED`) are left
out, so the digests compare what both have.
"""

from __future__ import annotations

import hashlib
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from colav_env import colav_v0  # noqa: E402
from colav_env.sensing import Delay, TangentAdversary, UniformNoise  # noqa: E402
from shields import AvoidanceShield  # noqa: E402

#: the infos digested: the env's and the shield's as of the two-agent release
DIGESTED = (
    "distance", "min_distance", "measured_distance", "collision", "cost", "detected",
    "at_goal", "success", "sensing_bound_exceeded", "shield_active", "avoidance",
    "in_conflict",
)  # fmt: skip


def vec_env(B: int, shield: bool, seed: int):
    import colav_env

    if not shield:
        return colav_env.make_vec_env(B, seed=seed)
    try:
        from shields import make_vec_env
    except ImportError:  # the layout before shields.make_vec_env
        return colav_env.make_vec_env(B, shield=True, seed=seed)
    return make_vec_env(B, seed=seed)


def pettingzoo(shield: bool | str, seed: int, steps: int = 150, **kw) -> str:
    env = colav_v0.parallel_env(**kw)
    if shield == "crowd":
        try:
            from shields import CrowdShield
        except ImportError:  # a checkout from before the crowd rule
            return "n/a (no crowd rule)"
        env = CrowdShield(env)
    elif shield:
        env = AvoidanceShield(env, strict=False)
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    h = hashlib.sha256()
    for _ in range(steps):
        if not env.agents:
            obs, _ = env.reset()
        act = {a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents}
        obs, rew, term, trunc, info = env.step(act)
        for a in sorted(obs):
            keys = sorted(k for k in info[a] if k in DIGESTED)
            vals = [rew[a], term[a], trunc[a]] + [info[a][k] for k in keys]
            h.update(np.asarray(obs[a], np.float64).tobytes())
            h.update(np.asarray(vals, np.float64).tobytes())
    return h.hexdigest()[:16]


def vecenv(B: int, shield: bool, steps: int = 120) -> str:
    env = vec_env(B, shield, seed=7)
    env.reset()
    rng = np.random.default_rng(B)
    h = hashlib.sha256()
    for _ in range(steps):
        a = rng.uniform(-1, 1, (env.num_envs, *env.action_space.shape)).astype(np.float32)
        obs, rew, done, infos = env.step(a)
        h.update(np.asarray(obs, np.float64).tobytes())
        h.update(np.asarray(rew, np.float64).tobytes() + np.asarray(done).tobytes())
        for i in infos:
            floats = [v for k, v in sorted(i.items()) if isinstance(v, float) and k in DIGESTED]
            h.update(np.asarray(floats).tobytes())
    return h.hexdigest()[:16]


RUNS = {
    "pettingzoo plain": lambda: pettingzoo(False, 1),
    "pettingzoo shielded": lambda: pettingzoo(True, 2),
    "pettingzoo paper scenario": lambda: pettingzoo(
        True, 3, scenario="paper", terminate_on_success=False
    ),
    "pettingzoo adversary": lambda: pettingzoo(
        True, 4, sensing=(TangentAdversary(1.5), TangentAdversary(1.5, mode="far"))
    ),
    "pettingzoo noise+delay": lambda: pettingzoo(False, 5, sensing=(UniformNoise(0.5), Delay(0.2))),
    "vecenv 8 plain": lambda: vecenv(8, False),
    "vecenv 8 shielded": lambda: vecenv(8, True),
    "vecenv 128 plain": lambda: vecenv(128, False),
    "vecenv 128 shielded": lambda: vecenv(128, True),
    "pettingzoo N=8 circle plain": lambda: pettingzoo(
        False, 6, n_agents=8, scenario="circle", R=7.0
    ),
    "pettingzoo N=8 circle shielded": lambda: pettingzoo(
        True, 7, n_agents=8, scenario="circle", R=7.0
    ),
    "pettingzoo N=8 circle crowd": lambda: pettingzoo(
        "crowd", 8, n_agents=8, scenario="circle", R=7.0
    ),
    "pettingzoo pillars shielded": lambda: obstacles(True, 9, scenario="pillars"),
    "pettingzoo N=4 pillars+wall": lambda: obstacles(
        True, 10, n_agents=4, scenario="pillars", R=7.0, obstacles=[((0.0, 6.0), 0.8)]
    ),
}


def obstacles(shield: bool, seed: int, **kw) -> str:
    """A scene with static obstacles (later checkouts; the digest covers the obstacle infos
    too), or n/a on a checkout from before them."""
    from colav_env import config

    if "pillars" not in config.SCENARIOS:
        return "n/a (no obstacles)"
    global DIGESTED
    saved = DIGESTED
    DIGESTED = saved + ("obstacle_distance", "obstacle_min_distance")
    try:
        return pettingzoo(shield, seed, **kw)
    finally:
        DIGESTED = saved


if __name__ == "__main__":
    for name, run in RUNS.items():
        print(f"{name:28s} {run()}")
