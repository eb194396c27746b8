"""N sweep: agent-substeps/s of the shielded VecEnv at N agents, beside VMAS ``navigation``.

    python benchmarks/n_sweep.py [--ns 2 4 8 16 32 64] [--agents 16384] [--scenario circle]
                                 [--R 7.0] [--seconds 1.0] [--repeats 5] [--split] [--json OUT]
                                 [--figure PNG]
    python benchmarks/n_sweep.py --replot OUT.json --figure PNG   # an earlier run's figure

For each N: B = ``--agents`` // N scenes (B·N ≈ 16384 agents), and in the same run, one
timing after the other in each repeat (round-robin, so a change in load hits both alike):

* ``colav``: ``shields.make_vec_env(B, n_agents=N, scenario=...)``'s ``step`` — the whole SB3
  step with the shield's exact law and the paper's sensing at every one of its 10 physics
  substeps, the all-pairs exact hold monitor, observations, rewards, infos and auto-resets.
  Counted: **agent-substeps** = B·N·substeps per step (each is one agent's sensing of all
  its N − 1 neighbours, its control law and its ZOH step); agent-steps = B·N per step.
* ``VMAS``: ``vmas.make_env("navigation", num_envs=B, n_agents=N, device="cpu")``'s
  ``step`` (VMAS 1.5.2, continuous actions, collisions and its 12-ray lidar on, no
  auto-reset since it has no ``max_steps``). Counted: **agent-steps** = B·N per step; each
  VMAS step integrates ``world._substeps`` physics substeps (2 in ``navigation``: it fixes
  ``World(substeps=2)``, not a scenario argument) with pairwise collision forces, and casts
  the lidar. Its spawn area grows as √(N/4) (``world_spawning_x/y``, 1 at its default
  N = 4) so 2N entities fit at its minimum spacing; the spawn is not timed.

The ratio is colav agent-steps/s over VMAS agent-steps/s (colav's include 10 substeps).
Actions are uniform in [-1, 1] per agent, drawn beforehand; each timing runs as many steps
as take about ``--seconds`` (from an untimed probe). The numba cache is warmed first: the
first row's shielded (and with ``--split`` plain) kernel is compiled and stepped untimed,
and the seconds that took are printed (a cold compile is ~60-90 s).

``--split`` also times, per N, ``BatchedCore.step`` alone (shielded), the same with the
env's damped controller instead of the law (``colav_env.make_vec_env``), and that with
exact sensing (``sensing=Exact()``), on the default threads: the differences are the
front's Python overhead, the law's share and the error models' share (exact sensing still
runs the per-neighbour measurement loop).

``--phases`` times the fused step kernel itself on one thread: whole, and rebuilt here
without one piece at a time (the law — the env's damped u^o instead —, the per-neighbour
measurement loop, the all-pairs hold monitor with its error check, the observations and
infos), each run from the same state; a piece's share is (whole − without) / whole. The
variants are compiled in the run, uncached (~1 min each).

``--scenario``: ``circle`` (default; N agents evenly on a circle whose radius grows with N,
bound for the antipodes) or ``random`` (whose whole-scene rejection draw fails from N = 16 on
at the default arena: ``RuntimeError`` naming ``arena``).

``--crowd`` also times, in the same round-robin, the VecEnv behind the crowd rule
(``shields.make_vec_env(B, rule="crowd", ...)``, ``docs/crowds.md``), and prints its
agent-steps/s and its ratio to VMAS beside the law's.

``--R`` sets every agent's detection radius R_i (default: the env's, the paper's 5.3 / 5.6 m
by agent parity); the shield's design must be feasible for it (``shields.design_for``).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
from pathlib import Path

import numba as nb
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))


def machine_line() -> str:
    return (
        f"machine: {os.cpu_count()} CPUs, {platform.processor() or platform.machine()}, "
        f"python {platform.python_version()}, numpy {np.__version__}, numba {nb.__version__} "
        f"({nb.get_num_threads()} threads), load average {load()}"
    )


def load() -> str:
    return "{:.2f} {:.2f} {:.2f}".format(*os.getloadavg())


# ------------------------------------------------------------------ the timed things
class Timed:
    """A thing to time: ``step(s)`` runs policy step s; ``per_step`` counts its unit."""

    def __init__(self, name: str, step, per_step: int, unit: str, before=None) -> None:
        self.name, self.step, self.per_step, self.unit = name, step, per_step, unit
        self.before = before or (lambda: None)  # run before every timing, untimed
        self.steps = 0
        self.times: list[float] = []

    def calibrate(self, seconds: float, cap: int) -> None:
        self.before()
        t0 = time.perf_counter()
        self.step(0)
        self.step(1)
        probe = (time.perf_counter() - t0) / 2
        self.steps = int(min(cap, max(3, math.ceil(seconds / max(probe, 1e-9)))))

    def time_once(self) -> None:
        self.before()
        t0 = time.perf_counter()
        for s in range(self.steps):
            self.step(s)
        self.times.append(time.perf_counter() - t0)

    def rate(self) -> float:
        """Median units per second."""
        return self.per_step * self.steps / float(np.median(self.times))

    def ms_per_step(self) -> float:
        return float(np.median(self.times)) / self.steps * 1e3

    def spread(self) -> float:
        """(max − min) / median of the timings."""
        t = np.asarray(self.times)
        return float((t.max() - t.min()) / np.median(t))


def colav_options(N: int, a) -> dict:
    options = {"n_agents": N, "scenario": a.scenario}
    if a.R is not None:
        options["R"] = a.R
    return options


def colav_things(N: int, B: int, a, actions: np.ndarray, split: bool) -> tuple[list, int]:
    """The colav VecEnv (and with ``split`` its core, the plain core, plain + exact sensing)."""
    import shields
    from colav_env import make_vec_env
    from colav_env.sensing import Exact

    options = colav_options(N, a)
    venv = shields.make_vec_env(B, seed=0, **options)
    venv.reset()
    S = venv.core.substeps
    cycle = actions.shape[0]
    things = [
        Timed("colav VecEnv", lambda s: venv.step(actions[s % cycle]), B * N * S, "agent-substeps")
    ]
    if a.crowd:
        crowd = shields.make_vec_env(B, seed=0, rule="crowd", **options)
        crowd.reset()
        things.append(Timed("colav VecEnv (crowd rule)", lambda s: crowd.step(actions[s % cycle]),
                            B * N * S, "agent-substeps"))  # fmt: skip
    if split:
        core = venv.core
        acts = actions.reshape(cycle, B, N, -1).astype(np.float64)
        things.append(Timed("  core.step (shielded)", lambda s: core.step(acts[s % cycle]),
                            B * N * S, "agent-substeps"))  # fmt: skip
        plain = make_vec_env(B, seed=0, **options).core
        plain.reset_scenes(range(B))
        things.append(Timed("  core.step (no law)", lambda s: plain.step(acts[s % cycle]),
                            B * N * S, "agent-substeps"))  # fmt: skip
        exact = make_vec_env(B, seed=0, sensing=Exact(), **options).core
        exact.reset_scenes(range(B))
        things.append(Timed("  core.step (no law, exact sensing)",
                            lambda s: exact.step(acts[s % cycle]), B * N * S,
                            "agent-substeps"))  # fmt: skip
    return things, S


def vmas_things(N: int, B: int, cycle: int, threads: list[int]) -> tuple[list[Timed], int]:
    """VMAS navigation's step, timed once per torch thread count in ``threads``."""
    try:
        import torch
        import vmas
    except ImportError as exc:
        raise SystemExit(f"needs vmas==1.5.2 ({exc}); pip install vmas==1.5.2") from exc
    spawn = max(1.0, math.sqrt(N / 4))
    env = vmas.make_env("navigation", num_envs=B, device="cpu", continuous_actions=True,
                        n_agents=N, seed=0, world_spawning_x=spawn,
                        world_spawning_y=spawn)  # fmt: skip
    env.reset()
    gen = torch.Generator().manual_seed(0)
    acts = [[torch.rand(B, 2, generator=gen) * 2 - 1 for _ in range(N)] for _ in range(cycle)]
    things = [
        Timed(f"VMAS navigation, {th} torch thread{'s' if th > 1 else ''}",
              lambda s: env.step(acts[s % cycle]), B * N, "agent-steps",
              before=lambda th=th: torch.set_num_threads(th))
        for th in threads
    ]  # fmt: skip
    return things, env.world._substeps


# ------------------------------------------------------------------ where the time goes
#: the fused step kernel with one piece removed at a time: (label, stubbed names)
VARIANTS = (
    ("full step", ()),
    ("without the law (damped u^o)", ("_control",)),
    ("without sensing (q_meas kept)", ("measure_scene",)),
    ("without the monitor", ("_monitor_scene",)),
    ("without obs and infos", ("_obs_scene", "_info_scene")),
)


def _stubs():
    """No-op stand-ins (same signatures) for the pieces :data:`VARIANTS` remove."""
    inline = dict(inline="always")

    @nb.njit(**inline)
    def damped(b, i, x, det, uo, v, par, u, sv, topo):  # the env's default: u = u^o - k q'
        for k in range(uo.shape[2]):
            u[b, i, k] = uo[b, i, k] - par[i, 0] * v[b, i, k]
        for c in range(sv.shape[2]):
            sv[b, i, c] = 0.0

    @nb.njit(**inline)
    def no_measure(b, q, v, hist, ptr, H, n, types, coef, kdel, fpar, state, q_meas, others,
                   centres, d, tmp):  # fmt: skip
        pass

    @nb.njit(**inline)
    def no_monitor(b, q, v, q_meas, u, bound, hsub, amin, exceeded, diag, prev, pd, omin, topo,
                   rel, p0, w0, a0):  # fmt: skip
        pass  # pd keeps the step's start: detection as at the step's start

    @nb.njit(**inline)
    def no_obs(b, q, v, goal, q_meas, Rdet, n, K, ids, obs, topo, k_obst, rel):
        pass

    @nb.njit(**inline)
    def no_info(b, q, q_meas, min_dist, Rdet, amin, r_star, both, at_goal, exceeded, r_cost, S,
                reduce, stats, info, topo, min_obs, omin, rel):  # fmt: skip
        pass

    return {"_control": damped, "measure_scene": no_measure, "_monitor_scene": no_monitor,
            "_obs_scene": no_obs, "_info_scene": no_info}  # fmt: skip


def variant_kernel(control, stubbed: tuple[str, ...], tag: str):
    """A serial copy of the fused step kernel (``colav_env.step._step_impl``, its flags)
    with ``control`` bound as :func:`colav_env.step.kernels_for` binds it and the names in
    ``stubbed`` replaced by no-ops. Not cached (``cache=False``): a cached copy of the same
    function would share numba's cache entry, keyed by the function's name and file; compiled
    here, in the run."""
    from colav_env import step
    from colav_env._jit import renamed

    stubs = _stubs()
    g = dict(vars(step))
    g["_control"] = stubs["_control"] if "_control" in stubbed else control
    for name in stubbed:
        g[name.split(":")[0]] = stubs[name]
    g["_control_scene"] = nb.njit(inline="always")(
        renamed(step._control_scene, f"_control_scene_sweep_{tag}", g)
    )
    flags = dict(step._KERNEL_FLAGS, cache=False)
    return nb.njit(**flags)(renamed(step._step_impl, f"_step_sweep_{tag}", g))


def phase_profile(core, acts: np.ndarray, steps: int, repeats: int, kernels: dict):
    """ms per policy step (median of ``repeats``, round-robin) of the fused serial kernel,
    whole and as each variant of :data:`VARIANTS`, on one numba thread, every timing
    ``steps`` steps from the same state; ``acts`` is (cycle, B, N, n). ``kernels`` caches
    the compiled variants (filled on the first call)."""
    from shields.law import avoidance_controller

    if not kernels:
        for k, (label, stubbed) in enumerate(VARIANTS):
            kernels[label] = variant_kernel(avoidance_controller, stubbed, str(k))
    cycle = acts.shape[0]
    st, sens, par, ctl, out, sc = (core._state(), core._sens, core._par, core._ctl, core._out,
                                   core._sc)  # fmt: skip
    saved = [x.copy() for x in st]

    def run(kernel) -> float:
        for x, y in zip(st, saved, strict=True):
            x[...] = y
        ptr = core.ptr
        t0 = time.perf_counter()
        for s in range(steps):
            kernel(st, ptr, acts[s % cycle], sens, par, ctl, out, sc, core.topology)
            ptr = (ptr + core.substeps) % core.H
        return (time.perf_counter() - t0) / steps * 1e3

    threads = nb.get_num_threads()
    nb.set_num_threads(1)
    try:
        for kernel in kernels.values():
            run(kernel)  # compile (first row) and warm
        times: dict[str, list[float]] = {label: [] for label in kernels}
        for _ in range(repeats):
            for label, kernel in kernels.items():
                times[label].append(run(kernel))
    finally:
        nb.set_num_threads(threads)
        for x, y in zip(st, saved, strict=True):
            x[...] = y
    return {label: float(np.median(t)) for label, t in times.items()}


# ------------------------------------------------------------------ the run
def warm_numba_cache(a) -> float:
    """Compile (or load) and run the kernels the sweep uses, untimed; returns the seconds."""
    t0 = time.perf_counter()
    N = a.ns[0]
    B = max(64, a.agents // N)  # >= 64 scenes: the parallel kernel, which every row runs
    things, _ = colav_things(N, B, a, np.zeros((1, B * N, 2), np.float32), a.split)
    for t in things:
        t.step(0)
    return time.perf_counter() - t0


def scaling_figure(rows: list[dict], path: Path, machine: str) -> None:
    """The run's scaling curve into ``path``: agent-steps/s of colav's shielded VecEnv and
    of VMAS navigation against N (log-log, B·N fixed), and their ratio."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ns = [r["N"] for r in rows]
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(10, 3.8))
    ax.loglog(ns, [r["colav_agent_steps_per_s"] for r in rows], "o-",
              label="colav VecEnv (shield, paper sensing, 10 substeps)")  # fmt: skip
    vm = [r for r in rows if "vmas_agent_steps_per_s" in r]
    if vm:
        ax.loglog([r["N"] for r in vm], [r["vmas_agent_steps_per_s"] for r in vm], "s-",
                  label="VMAS navigation (CPU)")  # fmt: skip
        ax2.semilogx([r["N"] for r in vm], [r["ratio"] for r in vm], "o-", color="C2")
        ax2.axhline(1.0, color="0.5", lw=0.8, ls=":")
    for a_ in (ax, ax2):
        a_.set_xscale("log", base=2)
        a_.set_xticks(ns, [str(n) for n in ns])
        a_.set_xlabel("agents per scene N (B·N fixed)")
        a_.grid(alpha=0.3)
    ax.set_ylabel("agent-steps/s")
    ax.legend(fontsize=8)
    ax2.set_ylabel("colav / VMAS agent-steps/s")
    ax2.set_ylim(bottom=0)
    fig.suptitle(machine, fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--ns", type=int, nargs="+", default=[2, 4, 8, 16, 32, 64])
    p.add_argument("--agents", type=int, default=16384, help="B·N, agents per row (16384)")
    p.add_argument("--scenario", default="circle", choices=["circle", "random"])
    p.add_argument("--R", type=float, default=None, help="every agent's detection radius [m]")
    p.add_argument("--seconds", type=float, default=1.0, help="target seconds per timing")
    p.add_argument("--max-steps", type=int, default=200, help="cap on steps per timing")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--split", action="store_true", help="also time colav's core variants")
    p.add_argument("--crowd", action="store_true",
                   help="also time the VecEnv behind the crowd rule (shields.crowd)")  # fmt: skip
    p.add_argument(
        "--phases",
        action="store_true",
        help="also time the fused step kernel without each piece (6 kernels, uncached)",
    )
    p.add_argument("--vmas-threads", type=int, nargs="*", default=None,
                   help="torch thread counts VMAS is timed at (default: 1 and the CPU count; "
                        "none: no VMAS)")  # fmt: skip
    p.add_argument("--json", type=Path)
    p.add_argument("--figure", type=Path, help="the scaling curve of this run (PNG)")
    p.add_argument("--replot", type=Path, metavar="JSON",
                   help="no timing: draw --figure from an earlier run's --json")  # fmt: skip
    a = p.parse_args(argv)
    if a.replot is not None:
        if a.figure is None:
            p.error("--replot draws a figure: give --figure too")
        earlier = json.loads(a.replot.read_text())
        scaling_figure(earlier["rows"], a.figure, earlier["machine"])
        print(f"wrote {a.figure} from {a.replot}")
        return 0
    if min(a.ns) < 2 or a.agents < max(a.ns) or a.repeats < 1:
        p.error("need every N >= 2, --agents >= max N and --repeats >= 1")
    if a.vmas_threads is None:
        a.vmas_threads = sorted({1, os.cpu_count() or 1})

    print(machine_line())
    print(f"warming the numba cache (untimed): {warm_numba_cache(a):.1f} s")
    cycle = 16  # distinct action sets, cycled
    rng = np.random.default_rng(0)
    rows = []
    variants: dict = {}  # the --phases kernels, compiled once for every N
    for N in a.ns:
        B = a.agents // N
        actions = rng.uniform(-1, 1, (cycle, B * N, 2)).astype(np.float32)
        things, S = colav_things(N, B, a, actions, a.split)
        vm_things, vm_substeps = vmas_things(N, B, cycle, a.vmas_threads) if a.vmas_threads \
            else ([], None)  # fmt: skip
        things[1 + bool(a.crowd) : 1 + bool(a.crowd)] = vm_things
        for t in things:
            t.calibrate(a.seconds, a.max_steps)
        load_before = load()
        for _ in range(a.repeats):  # round-robin: a change of load hits every config alike
            for t in things:
                t.time_once()
        colav = things[0]
        if a.phases:
            import shields

            core = shields.make_vec_env(B, seed=0, **colav_options(N, a)).core
            core.reset_scenes(range(B))
            t0 = time.perf_counter()
            steps = max(2, colav.steps // 4)  # one thread, each of 6 kernels: keep it short
            prof = phase_profile(core, actions.reshape(cycle, B, N, -1).astype(np.float64),
                                 steps, a.repeats, variants)  # fmt: skip
            print(f"  phase profile: {time.perf_counter() - t0:.0f} s", flush=True)
        row = {"N": N, "B": B, "substeps": S, "vmas_substeps": vm_substeps,
               "load_before": load_before, "load_after": load(),
               "colav_agent_substeps_per_s": colav.rate(),
               "colav_agent_steps_per_s": colav.rate() / S,
               "timings": {t.name.strip(): {"unit": t.unit, "steps": t.steps, "times_s": t.times,
                                            "rate": t.rate(), "ms_per_step": t.ms_per_step()}
                           for t in things}}  # fmt: skip
        if a.phases:
            row["phases_ms_per_step"] = prof
        # ns of colav's step per pair of agents and substep: flat if the pairs dominate
        row["ns_per_pair_substep"] = colav.ms_per_step() * 1e6 / (B * S * N * (N - 1) / 2)
        msg = (f"N = {N:3d}, B = {B:5d}: colav {colav.rate():.3e} agent-substeps/s "
               f"({colav.ms_per_step():.1f} ms/step, spread {colav.spread():.0%})")  # fmt: skip
        if vm_things:
            best = max(vm_things, key=Timed.rate)
            row["vmas_agent_steps_per_s"] = best.rate()
            row["vmas_best"] = best.name
            row["ratio"] = row["colav_agent_steps_per_s"] / best.rate()
            if a.crowd:
                crowd_rate = things[1].rate() / S
                row["crowd_agent_steps_per_s"] = crowd_rate
                row["crowd_ratio"] = crowd_rate / best.rate()
            msg += "; " + ", ".join(
                f"{t.name.split(', ')[1]}: VMAS {t.rate():.3e} agent-steps/s "
                f"({t.ms_per_step():.1f} ms/step, spread {t.spread():.0%})"
                for t in vm_things
            )
        rows.append(row)
        print(msg + f"  [load {load_before} -> {row['load_after']}]", flush=True)

    print(f"\nB·N = {a.agents} agents, scenario {a.scenario}, R = "
          f"{'env default' if a.R is None else a.R}, median of {a.repeats} timings each; "
          f"VMAS at its faster torch thread count of {a.vmas_threads}")  # fmt: skip
    head = f"{'N':>4s} {'B':>6s} {'colav agent-substeps/s':>23s} {'colav agent-steps/s':>20s}"
    if a.vmas_threads:
        head += f" {'VMAS agent-steps/s':>19s} {'ratio':>7s}"
        if a.crowd:
            head += f" {'crowd agent-steps/s':>20s} {'crowd ratio':>12s}"
    print(head + f" {'ns/pair-substep':>16s}")
    for row in rows:
        line = (f"{row['N']:4d} {row['B']:6d} {row['colav_agent_substeps_per_s']:23.3e} "
                f"{row['colav_agent_steps_per_s']:20.3e}")  # fmt: skip
        if a.vmas_threads:
            line += f" {row['vmas_agent_steps_per_s']:19.3e} {row['ratio']:7.2f}"
            if a.crowd:
                line += f" {row['crowd_agent_steps_per_s']:20.3e} {row['crowd_ratio']:12.2f}"
        print(line + f" {row['ns_per_pair_substep']:16.2f}")
    if a.split:
        print("\ncolav ms per policy step (all B scenes):")
        names = [n for n in rows[0]["timings"] if not n.startswith("VMAS")]
        print(f"{'N':>4s} " + " ".join(f"{n:>34s}" for n in names))
        for row in rows:
            print(f"{row['N']:4d} " + " ".join(f"{row['timings'][n]['ms_per_step']:34.2f}"
                                               for n in names))  # fmt: skip
    if a.phases:
        print("\ncolav's fused step on one thread, whole and without each piece (ms per step; "
              "the piece's share = (whole - without) / whole):")  # fmt: skip
        labels = [label for label, _ in VARIANTS]
        print(f"{'N':>4s} " + " ".join(f"{label:>30s}" for label in labels))
        for row in rows:
            prof = row["phases_ms_per_step"]
            whole = prof[labels[0]]
            cells = [f"{whole:.1f}"] + [
                f"{prof[x]:.1f} ({(whole - prof[x]) / whole:+.0%})" for x in labels[1:]
            ]
            print(f"{row['N']:4d} " + " ".join(f"{c:>30s}" for c in cells))
    if a.figure:
        scaling_figure(rows, a.figure, machine_line())
        print(f"wrote {a.figure}")
    if a.json:
        out = {
            "machine": machine_line(),
            "args": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(a).items()},
            "rows": rows,
        }
        a.json.write_text(json.dumps(out, indent=2) + "\n")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
