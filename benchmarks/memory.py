"""Process memory per scene: resident-set growth of a VecEnv of B scenes, measured.

    python benchmarks/memory.py [--scenes 1024 4096 16384 65536] [--steps 50] [--json OUT]

``core_throughput.py`` counts the bytes of the core's own arrays; a process holds more
(the info views, the observation and reward buffers SB3 sees, numba's and numpy's
temporaries, allocator slack). Here each B runs in a fresh interpreter that

1. imports ``colav_env``, builds and steps a 16-scene shielded VecEnv (numba compiled,
   libraries loaded) and reads its resident set size (``VmRSS`` of ``/proc/self/status``):
   the baseline;
2. builds ``shields.make_vec_env(B)`` (the paper's sensing), resets it and steps it
   ``--steps`` times with random actions (auto-resets included), and reads ``VmRSS`` and the
   peak ``VmHWM`` again.

Printed per B: the growth over the baseline in MiB and per scene, and the per-scene slope
between consecutive sizes (the part that scales with B, without fixed costs). Linux only
(``/proc``).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

CHILD = r"""
import json, sys
import numpy as np
sys.path.insert(0, {repo!r})
from shields import make_vec_env

def status(key):
    for line in open("/proc/self/status"):
        if line.startswith(key + ":"):
            return int(line.split()[1]) * 1024  # kB -> bytes
    raise RuntimeError(f"no {{key}} in /proc/self/status")

rng = np.random.default_rng(0)
warm = make_vec_env(16, seed=0)
warm.reset()
for _ in range(5):
    warm.step(rng.uniform(-1, 1, (warm.num_envs, 2)).astype(np.float32))
warm.close()
del warm
base = status("VmRSS")
env = make_vec_env({scenes}, seed=0)
env.reset()
for _ in range({steps}):
    env.step(rng.uniform(-1, 1, (env.num_envs, 2)).astype(np.float32))
print(json.dumps({{"base": base, "rss": status("VmRSS"), "hwm": status("VmHWM")}}))
"""


def measure(scenes: int, steps: int) -> dict[str, int]:
    """Baseline RSS, RSS after ``steps`` steps of B scenes, peak RSS [bytes], in a child."""
    code = CHILD.format(repo=str(REPO), scenes=scenes, steps=steps)
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    if res.returncode != 0:
        raise RuntimeError(f"measuring B = {scenes} failed:\n{res.stderr[-2000:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--scenes", type=int, nargs="+", default=[1024, 4096, 16384, 65536])
    p.add_argument("--steps", type=int, default=50, help="policy steps after the reset")
    p.add_argument("--json", type=Path, help="write the numbers here")
    a = p.parse_args(argv)
    if not Path("/proc/self/status").is_file():
        print("memory.py: needs Linux /proc/self/status", file=sys.stderr)
        return 2
    sizes = sorted(set(a.scenes))
    if min(sizes) < 1 or a.steps < 1:
        print("memory.py: --scenes and --steps must be >= 1", file=sys.stderr)
        return 2
    rows = []
    print(f"shields.make_vec_env(B), paper sensing, {a.steps} steps; RSS growth over a warmed-up "
          "16-scene process")  # fmt: skip
    print(f"{'B':>8} {'base MiB':>9} {'grown MiB':>10} {'B/scene':>9} {'peak B/scene':>13} "
          f"{'slope B/scene':>14}")  # fmt: skip
    prev = None
    for B in sizes:
        m = measure(B, a.steps)
        grown = m["rss"] - m["base"]
        peak = m["hwm"] - m["base"]
        slope = None if prev is None else (m["rss"] - prev[1]) / (B - prev[0])
        rows.append({"scenes": B, **m, "grown_bytes_per_scene": grown / B,
                     "peak_bytes_per_scene": peak / B, "slope_bytes_per_scene": slope})  # fmt: skip
        print(f"{B:8d} {m['base'] / 2**20:9.1f} {grown / 2**20:10.1f} {grown / B:9.0f} "
              f"{peak / B:13.0f} {'-' if slope is None else f'{slope:.0f}':>14}")  # fmt: skip
        prev = (B, m["rss"])
    if a.json:
        a.json.write_text(json.dumps({"steps": a.steps, "rows": rows}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
