"""What each safety layer adds to the step, timed paired against the unfiltered env.

    python benchmarks/filter_cost.py                    # 3 sensings x 5 layers, ~1 min warm
    python benchmarks/filter_cost.py --repeats 15 --scenes 1024 --json out.json

For each sensing of ``train.compare_shields`` (exact, paper, adversary) the whole step is
timed behind every layer (none, the avoidance law, cbf, cbf_privileged, cbf_robust) with
:func:`train.compare_shields.step_costs`: in one process, every core compiled beforehand,
``--repeats`` rounds that each time every layer once in a rotated order, so a change of
machine load hits all of them alike. Printed per layer: the median µs per agent-substep and
what the layer adds to the unfiltered env's step, the median of the paired (same-round)
differences with their min and max. A cost counts as resolved only when every paired
difference is above 0 (a sign test: with no cost, all of them come out positive by chance
with probability 2^-repeats); otherwise it is printed as "not resolved", never as a negative
number. ``train.compare_shields`` fills its µs column the same way.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from colav_env import make_config  # noqa: E402
from train import compare_shields as cs  # noqa: E402

LAYERS = ("avoidance", "cbf", "cbf_privileged", "cbf_robust")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--sensings", nargs="+", default=list(cs.SENSINGS))
    p.add_argument("--repeats", type=int, default=cs.TIMING_REPEATS)
    p.add_argument("--scenes", type=int, default=256)
    p.add_argument("--steps", type=int, default=40, help="policy steps per timing")
    p.add_argument("--json", type=Path)
    a = p.parse_args()
    print(f"machine: {os.cpu_count()} CPUs, {platform.processor() or platform.machine()}, "
          f"load {os.getloadavg()[0]:.2f}; {a.scenes} scenes, {a.steps} steps per timing, "
          f"{a.repeats} paired rounds")  # fmt: skip
    print(f"{'sensing':10s} {'layer':16s} {'us/agent-substep':>17s}  filter cost [min, max]")
    out = {}
    for sensing in a.sensings:
        config = cs.sensing_config(make_config(), sensing)
        ctls = {"none": None} | {k: cs.controller_for(k, config)[0] for k in LAYERS}
        cost = cs.step_costs(config, ctls, scenes=a.scenes, steps=a.steps, repeats=a.repeats)
        out[sensing] = cost
        for k, c in cost.items():
            print(f"{sensing:10s} {k:16s} {c['us']:17.3f}  {cs._filter_cell(c)}", flush=True)
    if a.json:
        a.json.write_text(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
