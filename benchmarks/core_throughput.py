"""Batched-core throughput: agent-substeps/s of ``make_vec_env`` against a bare kernel.

    python benchmarks/core_throughput.py [--scenes 4096] [--steps 30] [--json OUT]

Measured, each as the median of ``--repeats`` timings of ``--steps`` policy steps with the
shield on and the paper's sensing (delay + noise + bias):

* ``vecenv``: ``shields.make_vec_env(B).step`` (the shielded VecEnv) — the whole SB3 step:
  physics, law and sensing at every substep, observations, rewards, infos, auto-resets;
* ``core``: ``BatchedCore.step`` alone (what the VecEnv adds on top is the info views);
* ``core 1 thread``: the same with numba limited to one thread;
* ``baseline``: a hand-written single-thread numba kernel of the bare law + ZOH integrator +
  sensing for the same B scenes, n = 2, written here with everything hard-coded (no
  observations, rewards, infos, resets, generality). It is the "machine limit" reference.

* ``VMAS navigation`` (``--vmas``, needs ``vmas==1.5.2``): agent-steps/s of VMAS's batched
  ``navigation`` scenario with 2 agents on the CPU at the same number of envs, beside colav's
  agent-steps/s (= agent-substeps/s / substeps) — the other batched multi-agent simulator.

Also: memory per scene (bytes of the core's arrays at B scenes), and compile cost — the
time from a fresh interpreter's imports to the first step of the plain PettingZoo env, the
shielded one and the shielded VecEnv (:data:`FRONTS`), each in a subprocess with a numba
cache of its own, emptied (cold) and then filled (warm).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numba as nb
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


# ------------------------------------------------------------------ the baseline kernel
@nb.njit(cache=False, fastmath=False)
def _u01(state, b):
    s0, s1, s2, s3 = state[b, 0], state[b, 1], state[b, 2], state[b, 3]
    result = (s1 * np.uint64(5)) << np.uint64(7) | (s1 * np.uint64(5)) >> np.uint64(57)
    result = result * np.uint64(9)
    t = s1 << np.uint64(17)
    s2 ^= s0
    s3 ^= s1
    s1 ^= s2
    s0 ^= s3
    s2 ^= t
    s3 = (s3 << np.uint64(45)) | (s3 >> np.uint64(19))
    state[b, 0], state[b, 1], state[b, 2], state[b, 3] = s0, s1, s2, s3
    return float(result >> np.uint64(11)) * (1.0 / 9007199254740992.0)


@nb.njit(cache=False, fastmath=False)
def baseline_kernel(q, v, hist, ptr, qm, state, uo, S, h, mu_bar, k, R, r, hh, ka, kd, rho, xi):
    """Bare paper setting: B scenes, 2 agents, n = 2; agent 0 delayed kd[0] substeps,
    agent 1 delayed kd[1] plus noise in the rho-disc plus the bias xi; the law of eq. (5)."""
    B, H = q.shape[0], hist.shape[1]
    for b in range(B):
        for s in range(S):
            dx = q[b, 0, 0] - q[b, 1, 0]
            dy = q[b, 0, 1] - q[b, 1, 1]
            dist = math.sqrt(dx * dx + dy * dy)
            ux = np.empty(2)
            uy = np.empty(2)
            for i in range(2):
                ax = 0.0
                ay = 0.0
                if dist <= R[i]:
                    x = q[b, i, 0] - qm[b, i, 0]
                    y = q[b, i, 1] - qm[b, i, 1]
                    sn = math.sqrt(x * x + y * y)
                    if sn < hh[i]:
                        ax, ay = mu_bar[i] * x / sn, mu_bar[i] * y / sn
                    elif sn < R[i]:
                        den = sn * sn - r * r
                        g = ka[i] * (R[i] * R[i] - sn * sn) / (den * den * den)
                        ax, ay = g * x, g * y
                f = 1.0 - math.sqrt(ax * ax + ay * ay) / mu_bar[i]
                ux[i] = f * uo[b, i, 0] + ax - k[i] * v[b, i, 0]
                uy[i] = f * uo[b, i, 1] + ay - k[i] * v[b, i, 1]
            slot = (ptr + s + 1) % H
            for i in range(2):
                q[b, i, 0] += v[b, i, 0] * h + 0.5 * h * h * ux[i]
                q[b, i, 1] += v[b, i, 1] * h + 0.5 * h * h * uy[i]
                v[b, i, 0] += ux[i] * h
                v[b, i, 1] += uy[i] * h
                hist[b, slot, i, 0] = q[b, i, 0]
                hist[b, slot, i, 1] = q[b, i, 1]
            # agent 0 sees agent 1 delayed; agent 1 sees agent 0 delayed + noise - xi
            d0 = (slot - kd[0]) % H
            qm[b, 0, 0] = hist[b, d0, 1, 0]
            qm[b, 0, 1] = hist[b, d0, 1, 1]
            d1 = (slot - kd[1]) % H
            ang = 2 * math.pi * _u01(state, b)
            rad = rho * math.sqrt(_u01(state, b))
            qm[b, 1, 0] = hist[b, d1, 0, 0] + rad * math.cos(ang) + xi[0]
            qm[b, 1, 1] = hist[b, d1, 0, 1] + rad * math.sin(ang) + xi[1]


def median_time(fn, repeats: int) -> tuple[float, float, float]:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), float(min(times)), float(max(times))


def vmas_rate(num_envs: int, steps: int, repeats: int) -> float:
    """Median agent-steps/s of VMAS's ``navigation`` (2 agents, CPU, continuous actions)."""
    try:
        import torch
        import vmas
    except ImportError as exc:
        raise SystemExit(f"--vmas needs vmas==1.5.2 ({exc}); pip install vmas==1.5.2") from exc
    torch.set_num_threads(os.cpu_count() or 1)
    env = vmas.make_env("navigation", num_envs=num_envs, device="cpu", continuous_actions=True,
                        n_agents=2, seed=0)  # fmt: skip
    env.reset()
    acts = [torch.rand(num_envs, 2) * 2 - 1 for _ in env.agents]

    def run():
        for _ in range(steps):
            env.step(acts)

    run()
    med, _, _ = median_time(run, repeats)
    return num_envs * len(env.agents) * steps / med


#: the fronts whose import → first step :func:`compile_cost` times, each its own program
FRONTS = {
    "plain PettingZoo env": (
        "import colav_env; e = colav_env.colav_v0.parallel_env(); e.reset(seed=0); "
        "e.step({a: np.zeros(2) for a in e.agents})"
    ),
    "shielded PettingZoo env": (
        "import colav_env; from shields import AvoidanceShield; "
        "e = AvoidanceShield(colav_env.colav_v0.parallel_env()); e.reset(seed=0); "
        "e.step({a: np.zeros(2) for a in e.agents})"
    ),
    "shielded VecEnv (128 scenes)": (
        "import shields; v = shields.make_vec_env(128, seed=0); v.reset(); "
        "v.step(np.zeros((256, 2), np.float32))"
    ),
}


def compile_cost() -> dict[str, dict[str, float]]:
    """Per front of :data:`FRONTS`: seconds from a fresh interpreter's imports to its first
    step, ``cold`` (an empty numba cache of its own) and then ``warm`` (that cache filled)."""
    out = {}
    for front, body in FRONTS.items():
        code = (f"import time; t0 = time.perf_counter(); import numpy as np; {body}; "
                "print(time.perf_counter() - t0)")  # fmt: skip
        cache = tempfile.mkdtemp(prefix="colav-numba-cache-")
        env = dict(os.environ, NUMBA_CACHE_DIR=cache, COLAV_QUIET_COMPILE="1")
        out[front] = {}
        try:
            for label in ("cold", "warm"):
                res = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                                     text=True, cwd=REPO, check=True)  # fmt: skip
                out[front][label] = float(res.stdout.strip().splitlines()[-1])
        finally:
            shutil.rmtree(cache, ignore_errors=True)
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--scenes", type=int, default=4096)
    p.add_argument("--steps", type=int, default=30, help="policy steps per timing")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--json", type=Path)
    p.add_argument("--no-compile-cost", action="store_true", help="skip the subprocess timing")
    p.add_argument("--vmas", action="store_true", help="also time VMAS 1.5.2 (pip install vmas)")
    a = p.parse_args()

    from shields import design_of, make_vec_env
    from shields.law import k_a

    B = a.scenes
    print(f"machine: {os.cpu_count()} CPUs, {platform.processor() or platform.machine()}, "
          f"python {platform.python_version()}, numpy {np.__version__}, numba {nb.__version__}, "
          f"numba threads {nb.get_num_threads()}, load {os.getloadavg()[0]:.2f}")  # fmt: skip
    venv = make_vec_env(B, seed=0)
    venv.reset()
    core = venv.core
    S = core.substeps
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (a.steps, venv.num_envs, 2)).astype(np.float32)
    per_step = B * 2 * S

    def run_vec():
        for s in range(a.steps):
            venv.step(actions[s])

    def run_core():
        for s in range(a.steps):
            core.step(actions[s].reshape(B, 2, 2).astype(np.float64))

    run_vec()  # compile + warm up
    results = {}
    results["vecenv"] = median_time(run_vec, a.repeats)
    results["core"] = median_time(run_core, a.repeats)
    threads = nb.get_num_threads()
    nb.set_num_threads(1)
    results["core 1 thread"] = median_time(run_core, a.repeats)
    nb.set_num_threads(threads)

    # the baseline on the same kind of state
    d = design_of(venv)
    q, v = core.q.copy(), core.v.copy()
    hist, qm = core.hist.copy(), core.q_meas[:, :, 0].copy()  # the one neighbour of N = 2
    state = core.rng_state.copy()
    mu_bar, kk, R = core.mu_bar, core.k, core.R
    hh = np.array(d.h)
    ka = np.asarray(k_a(mu_bar, d.r, hh, R), float)
    kd = np.array([round(0.3 / core.hold), round(0.2 / core.hold)], dtype=np.int64)
    xi = np.array([-0.2, 0.0])
    uo = mu_bar[None, :, None] * actions[0].reshape(B, 2, 2).astype(np.float64) / np.sqrt(2)

    def run_base():
        for s in range(a.steps):
            baseline_kernel(q, v, hist, core.ptr + s * S, qm, state, uo, S, core.hold, mu_bar, kk,
                            R, d.r, hh, ka, kd, 0.5, xi)  # fmt: skip

    run_base()
    results["baseline (bare kernel, 1 thread)"] = median_time(run_base, a.repeats)

    base_rate = per_step * a.steps / results["baseline (bare kernel, 1 thread)"][0]
    print(f"\nB = {B} scenes, {S} substeps per step, shield on, paper sensing; "
          f"median of {a.repeats} x {a.steps} steps")  # fmt: skip
    print(f"{'what':36s} {'ms/step':>9s} {'agent-substeps/s':>18s} {'vs baseline':>12s}")
    table = {}
    for name, (med, lo, hi) in results.items():
        rate = per_step * a.steps / med
        table[name] = {"ms_per_step": med / a.steps * 1e3, "agent_substeps_per_s": rate,
                       "ratio_to_baseline": rate / base_rate,
                       "min_s": lo, "max_s": hi}  # fmt: skip
        print(f"{name:36s} {med / a.steps * 1e3:9.3f} {rate:18.3e} {rate / base_rate:12.2f}")

    if a.vmas:
        vm = vmas_rate(B, a.steps, a.repeats)
        ours = per_step * a.steps / results["vecenv"][0] / S
        print(
            f"\nagent-steps/s at {B} envs: colav VecEnv {ours:.3e} ({S} substeps each) vs "
            f"VMAS navigation (CPU, 2 agents) {vm:.3e}: ratio {ours / vm:.1f}x"
        )
        table["vmas_navigation_agent_steps_per_s"] = vm
        table["colav_vecenv_agent_steps_per_s"] = ours

    records = (core._state(), core._out, core._sc)  # the state, outputs and scratch
    nbytes = sum(x.nbytes for rec in records for x in rec)
    print(
        f"\nmemory: {nbytes / B:.0f} bytes per scene ({nbytes / 2**20:.1f} MiB at B = {B}; "
        f"delay history {core.hist.nbytes / B:.0f} B/scene, H = {core.H} substeps)"
    )
    out = {"scenes": B, "substeps": S, "results": table, "bytes_per_scene": nbytes / B,
           "history_bytes_per_scene": core.hist.nbytes / B}  # fmt: skip
    if not a.no_compile_cost:
        cc = compile_cost()
        for front, t in cc.items():
            print(f"import → first step, {front}: cold cache {t['cold']:.1f} s, "
                  f"warm cache {t['warm']:.1f} s")  # fmt: skip
        out["import_to_first_step_s"] = cc
    if a.json:
        a.json.write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
