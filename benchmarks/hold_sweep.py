"""Distance lost to the zero-order hold: the exact minimum distance against the hold h.

For each hold h the env runs the law every h seconds (policy step dt = h·⌈0.05/h⌉), both
agents drive straight at each other at full authority (``aggressive``) and each one's
measurement is the worst case of Lemma 4.1 at full Δ = 1.5 m (``TangentAdversary``: ``far``
puts the other agent Δ farther away along the line, ``tangent`` turns the measured direction
by the largest angle). Two shields per hold, on the same scenes:

- ``continuous``: the paper's continuous-time design (hold 0, the solver's optimum, r = 2.290
  m), run with ``strict=False`` at this hold — what the code did before the sampled-data
  design;
- ``sampled``: ``design_for(env)``, solved for this hold (margin 0.01 m/s), if feasible.

Printed per row: the design's r, whether it certifies the hold, and the exact minimum
distance over every hold interval (``info["min_distance"]``); for h = dt (one substep per
step) also the minimum of the distances at the samples alone, which is what a monitor that
only samples substep ends would report.

    python benchmarks/hold_sweep.py [--scenes 256] [--steps 200]
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from colav_env import make_config  # noqa: E402
from colav_env.core import BatchedCore  # noqa: E402
from colav_env.sensing import TangentAdversary  # noqa: E402
from shields import InfeasibleDesignError, design, design_for, install  # noqa: E402
from train.policies import aggressive_policy  # noqa: E402

HOLDS_MS = (1, 5, 20, 50, 100, 150)
SENSING = {
    "far": (TangentAdversary(1.5, mode="far"), TangentAdversary(1.5, mode="far")),
    "tangent": (TangentAdversary(1.5), TangentAdversary(1.5, side=-1)),
}


def run(config, d, *, scenes: int, steps: int) -> tuple[float, float]:
    """(exact minimum distance, minimum over step-end samples) over all episodes."""
    core = BatchedCore(config, n_scenes=scenes)
    install(core, d, strict=False, stacklevel=1)
    core.seed(list(range(scenes)))
    core.reset_scenes(range(scenes))
    exact = sampled = math.inf
    for _ in range(steps):
        out = core.step(np.ascontiguousarray(aggressive_policy(core.observations()), float))
        exact = min(exact, float(out.info["min_distance"].min()))
        sampled = min(sampled, float(out.info["distance"].min()))
        done = np.flatnonzero(out.terminated | out.truncated)
        if done.size:
            core.reset_scenes(done)
    return exact, sampled


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenes", type=int, default=256, help="scenes per row (default: 256)")
    p.add_argument("--steps", type=int, default=200, help="policy steps per row (default: 200)")
    a = p.parse_args(argv)
    import warnings

    warnings.simplefilter("ignore")  # strict=False rows warn by design
    base = dict(mu=(50, 60), eta=(4, 5), delta=(1.5, 1.5), R=(5.5, 5.5), r_star=1.0)
    cont = design(**base)
    print(f"{a.scenes} scenes x {a.steps} steps per row, aggressive policy (both agents push)")
    print(
        f"{'hold':>7} {'sensing':>8} | {'continuous r':>12} {'covers':>6} {'exact min':>9} "
        f"{'sample min':>10} | {'sampled r':>9} {'exact min':>9} {'margin':>7}"
    )
    for hold_ms in HOLDS_MS:
        h = hold_ms / 1000
        substeps = math.ceil(0.05 / h - 1e-9)
        for name, sensing in SENSING.items():
            cfg = make_config(sensing=sensing, dt=h * substeps, substeps=substeps, max_cycles=80)
            ex_c, samp_c = run(cfg, cont, scenes=a.scenes, steps=a.steps)
            covers = "yes" if not cont.covers_hold(h) else "no"
            samp = f"{samp_c:10.3f}" if substeps == 1 else f"{'-':>10}"
            try:
                d = design_for(cfg)
            except InfeasibleDesignError:
                right = f"{'infeasible':>9} {'-':>9} {'-':>7}"
            else:
                ex_s, _ = run(cfg, d, scenes=a.scenes, steps=a.steps)
                right = f"{d.r:9.3f} {ex_s:9.3f} {ex_s - d.r:7.3f}"
            print(
                f"{hold_ms:5d}ms {name:>8} | {cont.r:12.3f} {covers:>6} {ex_c:9.3f} {samp} | "
                f"{right}"
            )
    print(
        "\ncontinuous: the hold-0 design run at this hold (strict=False); covers: whether its "
        "certificate holds at this hold; sample min: the minimum of the distances at the "
        "substep ends only (rows with one substep per step); sampled: design_for(env) at "
        "this hold; margin = exact min - r"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
