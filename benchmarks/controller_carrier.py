"""How the step kernel gets its controller: bound as a global (what colav does) against a
first-class function argument, side by side in one run.

    python benchmarks/controller_carrier.py [--rows 200000] [--repeats 7]

Both loops call the paper's law (:func:`shields.law.avoidance_controller`) on the same
``--rows`` random measured relative positions, as the step kernel does per agent and
substep:

* ``global``: the loop is a copy of one Python function with the controller as a module
  global (:func:`colav_env.step.kernels_for`'s mechanism), so numba inlines it;
* ``argument``: the loop takes the controller as a ``numba.types.FunctionType`` argument
  (a first-class function: an indirect call per row).

Printed: ns per controller call for each, and whether a fresh process loads each compiled
loop from numba's on-disk cache (``cache hits``) or compiles it again. (A dispatcher passed
as a plain argument, without the explicit FunctionType signature, is typed by its identity
and misses the cache in every new process; it is reported too.)
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

# The three loops live in a generated module in a fresh temporary directory, so their cache
# entries are this run's own; the child processes import it twice (compile, then load).
LOOPS = """
import types
import numba as nb
from numba import types as nt
from shields.law import avoidance_controller

A2, A3 = nt.float64[:, ::1], nt.float64[:, :, ::1]
SIG = nt.void(nt.int64, nt.int64, A3, A2, A3, A3, A2, A3, A3)
FT = nt.FunctionType(SIG)


def _loop(x, det, uo, v, par, u, sv):
    for b in range(x.shape[0]):
        _control(b, 0, x, det, uo, v, par, u, sv)


def _bound():
    g = dict(globals())
    g["_control"] = avoidance_controller
    f = types.FunctionType(_loop.__code__, g, "loop_global")
    f.__qualname__ = "loop_global"
    return nb.njit(cache=True)(f)


loop_global = _bound()


@nb.njit((FT, A3, A2, A3, A3, A2, A3, A3), cache=True)
def loop_argument(ctl, x, det, uo, v, par, u, sv):
    for b in range(x.shape[0]):
        ctl(b, 0, x, det, uo, v, par, u, sv)


@nb.njit(cache=True)
def loop_dispatcher(ctl, x, det, uo, v, par, u, sv):
    for b in range(x.shape[0]):
        ctl(b, 0, x, det, uo, v, par, u, sv)
"""

CHILD = """
import json, sys, time
import numpy as np
sys.path.insert(0, sys.argv[1])
import loops
from shields.law import avoidance_controller as ctl
rows, repeats = int(sys.argv[2]), int(sys.argv[3])
rng = np.random.default_rng(0)
x = rng.uniform(-6, 6, (rows, 1, 2)); uo = rng.uniform(-25, 25, (rows, 1, 2))
v = rng.uniform(-4, 4, (rows, 1, 2)); u = np.empty((rows, 1, 2)); det = np.ones((rows, 1))
sv = np.zeros((rows, 1, 3))
from colav_env import make_config
from shields import design_for
from shields.shield import shield_controller
cfg = make_config()
par = shield_controller(cfg, design_for(cfg), (True, True)).params.copy()
out = {}
for name, f, args in (
    ("global", loops.loop_global, (x, det, uo, v, par, u, sv)),
    ("argument", loops.loop_argument, (ctl, x, det, uo, v, par, u, sv)),
    ("dispatcher argument", loops.loop_dispatcher, (ctl, x, det, uo, v, par, u, sv)),
):
    t0 = time.perf_counter(); f(*args); first = time.perf_counter() - t0
    ref = u.copy()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter(); f(*args); times.append(time.perf_counter() - t0)
    out[name] = {"ns_per_call": sorted(times)[len(times) // 2] / rows * 1e9,
                 "first_call_s": first, "cache_hits": sum(f.stats.cache_hits.values()),
                 "checksum": float(ref.sum())}
print(json.dumps(out))
"""


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--rows", type=int, default=200_000, help="controller calls per timing")
    p.add_argument("--repeats", type=int, default=7, help="timings; the median is reported")
    p.add_argument("--json", type=Path, help="also write the results here")
    a = p.parse_args()
    with tempfile.TemporaryDirectory(prefix="colav-carrier-") as tmp:
        Path(tmp, "loops.py").write_text(LOOPS)
        env = dict(os.environ, PYTHONPATH=str(REPO))
        runs = []
        for label in ("first process (compiles)", "second process (cache?)"):
            res = subprocess.run(
                [sys.executable, "-c", CHILD, tmp, str(a.rows), str(a.repeats)],
                env=env, capture_output=True, text=True, cwd=REPO,
            )  # fmt: skip
            if res.returncode:
                raise SystemExit(f"the timing process failed:\n{res.stderr}")
            runs.append((label, json.loads(res.stdout.strip().splitlines()[-1])))
    print(f"the law of eqs. (2)-(5) called {a.rows} times per timing, median of {a.repeats}")
    head = ("process", "carrier", "ns/call", "first call s", "cache hits")
    print(f"{head[0]:26s} {head[1]:20s} {head[2]:>8s} {head[3]:>13s} {head[4]:>11s}")
    for label, out in runs:
        for name, r in out.items():
            print(f"{label:26s} {name:20s} {r['ns_per_call']:8.1f} {r['first_call_s']:13.2f} "
                  f"{r['cache_hits']:11d}")  # fmt: skip
    sums = {r["checksum"] for _, out in runs for r in out.values()}
    print(f"same controls from every carrier: {len(sums) == 1}")
    if a.json:
        a.json.write_text(json.dumps(dict(runs), indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
