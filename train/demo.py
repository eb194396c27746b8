"""The main job (``make demo``): train PPO behind the shield and without it, evaluate both
and the built-in policies, reproduce the paper's figures, and write the results.

    python -m train.demo --out results

Steps, top to bottom:

1. train PPO shielded, unshielded and PPO-Lagrangian (unshielded, on the cost signal) with
   the same budget, seed and network (three processes) — :mod:`train.ppo`,
   :mod:`train.lagrangian`;
2. evaluate each over ``--episodes`` episodes (the same seeds for every run), with the shield
   on and off, plus the built-in ``goal``, ``aggressive`` and ``random`` policies —
   :mod:`train.evaluate`;
3. sweep the sensing-error scale (0.5×–3× the designed Δ) with the shield on and off;
4. reproduce the paper's Figs. 4–5 — :mod:`train.reproduce_paper`;
5. compare the safety layers (no shield, the paper's law, the three CBF-QP filters, the
   PPO-Lagrangian policy) under exact, paper and adversarial sensing, ``--episodes`` per
   row — :mod:`train.compare_shields` (``OUT/compare_shields.json``, ``.md``, figures);
6. write ``OUT/summary.json`` (``{"shielded": …, "unshielded": …, "runs": …, …}``),
   ``OUT/summary.md`` and the figures, and print the table.

``OUT/summary.json`` is written from the start and again as each part finishes (each
training, evaluation row, sweep point, figure set, the paper's example, the comparison),
with ``"partial": true`` and the ``"missing"`` parts until the demo is complete. SIGINT and
SIGTERM stop it with one line and exit status 128 + the signal (the training processes are
stopped too). ``--out`` follows :mod:`train.rundir`'s rules: a fresh demo refuses an ``--out``
that holds an earlier demo's outputs unless ``--overwrite`` (which deletes those, and only
those: ``OUT/n_agents`` of ``make demo-n`` stays); ``--resume`` continues the demo in
``--out`` with its recorded settings, skipping every part whose outputs are complete and
valid (a training whose ``config.json`` records its end with this demo's settings and whose
policy loads; a row or sweep point recorded with its CSV whose policy was kept; the paper's
example and the comparison when their files are there and complete), each said on stderr.
While it runs, ``--out`` is locked (``.colav.lock``): a second demo there is refused.
"""

from __future__ import annotations

import dataclasses
import json
import math
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from colav_env import make_config
from colav_env.atomic import atomic_savefig, atomic_write_text
from train import evaluate as ev
from train.cli import Interrupts, dataclass_parser, deferred_signals, given_fields, parse_into
from train.env_args import EnvArgs
from train.rundir import (
    PartialRecord,
    RunLock,
    check_out,
    read_record,
    remove_outputs,
    resumed_args,
    training_problem,
)

#: the env's policy step [s] (the trajectory figures' time axis)
DT = make_config().dt

__all__ = ["Args", "main", "Demo", "OUTPUTS", "plan"]

PROG = "train.demo"
#: the three trainings, with their train.ppo flags
TRAININGS = {"shielded": ["--shield"], "unshielded": ["--no-shield"],
             "lagrangian": ["--no-shield", "--lagrangian"]}  # fmt: skip
#: what the demo writes into --out (an earlier demo's: refused, deleted by --overwrite)
OUTPUTS = (
    *(f"ppo_{k}" for k in TRAININGS), "learning_curves.png", "episodes", "min_distance.png",
    "trajectories_shielded.png", "trajectories_unshielded.png", "error_sweep.png", "paper",
    "compare_shields.json", "compare_shields.md", "compare_error_sweep.png",
    "compare_head_on.png", "summary.json", "summary.md",
)  # fmt: skip
#: what may differ from the recorded demo on --resume
RESUME_MAY_CHANGE = ("out", "resume", "overwrite")
#: the evaluation rows: name -> (training or built-in policy, shield)
PLAN_ROWS = {
    "PPO trained shielded, shield on": ("shielded", True),
    "PPO trained shielded, shield off": ("shielded", False),
    "PPO trained unshielded, shield off": ("unshielded", False),
    "PPO trained unshielded, shield on": ("unshielded", True),
    "goal, shield on": ("goal", True),
    "goal, shield off": ("goal", False),
    "aggressive, shield on": ("aggressive", True),
    "aggressive, shield off": ("aggressive", False),
    "random, shield on": ("random", True),
    "random, shield off": ("random", False),
}
#: the error-scale sweep: label -> (training or built-in policy, shield)
SWEEPS = {
    "PPO shielded, shield on": ("shielded", True),
    "goal, shield on": ("goal", True),
    "PPO unshielded, shield off": ("unshielded", False),
}
#: the rows whose episodes the figures draw
FIGURE_ROWS = ("PPO trained shielded, shield on", "PPO trained unshielded, shield off")


@dataclass(frozen=True)
class Args:
    """Command-line arguments of ``python -m train.demo`` (each field is a ``--flag``)."""

    out: str = "results"
    """output directory"""
    timesteps: int = 1_000_000
    """PPO budget per run (agent-steps), the same for shielded and unshielded"""
    seed: int = 0
    """training seed (both runs)"""
    n_scenes: int = 16
    """parallel training scenes"""
    episodes: int = 1000
    """evaluation episodes per configuration"""
    eval_seed: int = 10_000
    """evaluation episode e uses eval_seed + e (training never sees these seeds)"""
    sweep_episodes: int = 300
    """episodes per point of the error-scale sweep"""
    sweep_scales: tuple[float, ...] = (0.5, 1.0, 1.5, 2.0, 3.0)
    """sensing-error scales relative to the designed Δ"""
    max_cycles: int = 300
    """policy steps per episode (training and evaluation)"""
    resume: bool = False
    """continue the demo in --out with its recorded settings, skipping the parts whose
    outputs are complete and valid"""
    overwrite: bool = False
    """let a fresh demo delete an earlier demo's outputs in --out"""

    def __post_init__(self) -> None:
        for name in ("timesteps", "n_scenes", "episodes", "sweep_episodes", "max_cycles"):
            if getattr(self, name) < 1:
                raise ValueError(f"--{name.replace('_', '-')} must be >= 1")
        if not self.sweep_scales or not all(math.isfinite(x) and x >= 0
                                            for x in self.sweep_scales):  # fmt: skip
            raise ValueError(f"--sweep-scales must be finite and >= 0, got {self.sweep_scales}")
        if self.resume and self.overwrite:
            raise ValueError("--resume and --overwrite exclude each other")


def _parser():
    return dataclass_parser(Args, prog=f"python -m {PROG}", description=__doc__)


def parse_args(argv: list[str] | None) -> Args:
    return parse_into(Args, _parser(), argv)


def plan(args: Args) -> list[str]:
    """The parts of a demo, in order (the names in ``summary.json``'s ``missing``)."""
    return [
        *(f"training {k}" for k in TRAININGS), "learning curves", *PLAN_ROWS,
        "evaluation figures", *(sweep_key(label, x) for label in SWEEPS for x in args.sweep_scales),
        "error sweep figure", "paper", "compare_shields",
    ]  # fmt: skip


def sweep_key(label: str, scale: float) -> str:
    return f"sweep {label} x{scale:g}"


def _note(msg: str) -> None:
    print(f"{PROG}: {msg}", file=sys.stderr, flush=True)


class StageFailed(RuntimeError):
    """A part of the demo failed (a training process's non-zero exit): one line, exit 1."""


def ppo_command(args: Args, out: Path, name: str) -> list[str]:
    """The ``train.ppo`` command line of one of the demo's trainings (without the interpreter)."""
    return [
        "-m", "train.ppo", *TRAININGS[name],
        "--out", str(out / f"ppo_{name}"),
        "--timesteps", str(args.timesteps),
        "--seed", str(args.seed),
        "--n-scenes", str(args.n_scenes),
        "--max-cycles", str(args.max_cycles),
        "--threads", "1",
        "--no-progress-bar",
        "--overwrite",  # a training run again replaces its own earlier, incomplete one
    ]  # fmt: skip


def train_all(args: Args, out: Path, names: list[str], on_done) -> None:
    """Train ``names`` (of :data:`TRAININGS`) in parallel processes (one torch thread each);
    ``on_done(name, wall_s)`` as each ends well. On a signal (``KeyboardInterrupt``) the
    processes are stopped (SIGTERM, then SIGKILL after 30 s) before it propagates; a failed
    one raises :class:`StageFailed` once the others are done."""
    procs = {}
    try:
        for name in names:
            cmd = [sys.executable, *ppo_command(args, out, name)]
            print("$ " + " ".join(cmd[1:]), flush=True)
            with deferred_signals():  # a signal now would leave the process unrecorded
                procs[name] = (subprocess.Popen(cmd), time.perf_counter())
        failed = []
        pending = dict(procs)
        while pending:
            for name, (proc, t0) in list(pending.items()):
                if proc.poll() is None:
                    continue
                del pending[name]
                if proc.returncode != 0:
                    failed.append(f"{name} (exit {proc.returncode})")
                    continue
                wall = time.perf_counter() - t0
                print(f"trained {name} PPO in {wall:.0f} s", flush=True)
                on_done(name, wall)
            time.sleep(0.2)
        if failed:
            raise StageFailed(f"training the {', '.join(failed)} PPO failed; its output is "
                              "above, the finished trainings are kept (--resume)")  # fmt: skip
    except KeyboardInterrupt:
        _stop(p for p, _ in procs.values())
        raise


def _stop(procs) -> None:
    """SIGTERM to each running process, SIGKILL to those still there after 30 s."""
    procs = [p for p in procs if p.poll() is None]
    for p in procs:
        p.send_signal(signal.SIGTERM)
    deadline = time.monotonic() + 30
    for p in procs:
        try:
            p.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def learning_curves(out: Path, dirs: dict[str, str]) -> None:
    """Both runs' success and collision rates against agent-steps, in one figure."""
    import csv

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for name, d in dirs.items():
        with (Path(d) / "progress.csv").open() as fh:
            rows = list(csv.DictReader(fh))
        t = [float(r["timesteps"]) for r in rows]
        axes[0].plot(t, [float(r["success_rate"]) for r in rows], label=f"PPO {name}")
        axes[1].plot(t, [float(r["collision_rate"]) for r in rows], label=f"PPO {name}")
    axes[0].set(xlabel="agent-steps", ylabel="training success rate", ylim=(-0.02, 1.02))
    axes[1].set(xlabel="agent-steps", ylabel="training collision rate", ylim=(-0.02, 1.02))
    for ax in axes:
        ax.legend()
        ax.grid(alpha=0.3)
    fig.tight_layout()
    atomic_savefig(fig, out / "learning_curves.png")


class Demo:
    """One run of the demo: :meth:`run` takes the lock on ``--out``, applies the ``--out``
    rules, runs every part not yet done and writes ``summary.json`` as each finishes.
    A signal (``KeyboardInterrupt`` under :class:`train.cli.Interrupts`) propagates out of
    :meth:`run` with the finished parts written; :meth:`status` says how far it got.

    :param args: the parsed arguments (with ``--resume``: completed from the record)
    :param flags: the fields the command line spells out (:func:`train.cli.given_fields`)
    :param argv: the command line, for ``summary.md``
    """

    def __init__(self, args: Args, flags: set[str] | None = None,
                 argv: list[str] | None = None) -> None:  # fmt: skip
        self.args = args
        self.flags = set(flags or ())
        self.argv = list(sys.argv[1:] if argv is None else argv)
        self.record: PartialRecord | None = None

    def status(self) -> str:
        if self.record is None:
            return "nothing written"
        return (f"{self.record.status()}, marked partial (its 'missing' names the rest); "
                "continue with --resume")  # fmt: skip

    def run(self) -> str:
        """Run the demo; returns ``summary.md``'s text."""
        out = Path(self.args.out)
        with RunLock.for_dir(out, prog=PROG):
            check_out(out, outputs=OUTPUTS, resume=self.args.resume,
                      overwrite=self.args.overwrite)  # fmt: skip
            old: dict[str, Any] = {}
            if self.args.resume:
                source = out / "summary.json"
                old = read_record(source)
                self.args = resumed_args(Args, self.args, self.flags, old.get("args"),
                                         may_change=RESUME_MAY_CHANGE, source=source)  # fmt: skip
                (out / "summary.md").unlink(missing_ok=True)  # written again at the end
            elif self.args.overwrite:
                gone = remove_outputs(out, OUTPUTS)
                if gone:
                    _note(f"--overwrite: removed {', '.join(gone)} from {out}")
            return self._run(old)

    # ------------------------------------------------------------------ the parts
    def _run(self, old: dict[str, Any]) -> str:
        args = self.args
        t_start = time.perf_counter()
        out = Path(args.out)
        env_kw = {"max_cycles": args.max_cycles}
        training: dict[str, Any] = {}
        runs: dict[str, dict[str, Any]] = {}
        sweep_rec: dict[str, list[dict[str, Any]]] = {}
        kept: list[str] = []
        rec = self.record = PartialRecord(out / "summary.json", plan(args),
                                          args=dataclasses.asdict(args), training=training,
                                          runs=runs, error_sweep=sweep_rec)  # fmt: skip
        if args.resume:
            rec.fields["resumed_from"] = {"kept": kept}
        rec.write()

        def old_part(key: str) -> dict[str, Any]:
            v = old.get(key)
            return v if isinstance(v, dict) else {}

        def was_done(part: str) -> bool:  # by a demo that recorded what it missed
            return isinstance(old.get("missing"), list) and part not in old["missing"]

        def keep(part: str, what: str) -> None:
            kept.append(part)
            _note(f"--resume: keeping {what}")

        # 1. training: each training whose run directory is complete is kept
        model = {k: str(out / f"ppo_{k}") for k in TRAININGS}
        config = make_config(**env_kw)
        todo = []
        for name in TRAININGS:
            if args.resume:
                from train import ppo

                problem = training_problem(ppo.parse_args(ppo_command(args, out, name)[2:]),
                                           config)  # fmt: skip
                if problem is None:
                    before = old_part("training").get(name)
                    training[name] = before if isinstance(before, dict) else {"dir": model[name]}
                    keep(f"training {name}", f"{model[name]} (a complete training)")
                    rec.done(f"training {name}")
                    continue
                _note(f"--resume: training {model[name]} again: {problem}")
            todo.append(name)

        def trained(name: str, wall: float) -> None:
            training[name] = {"wall_s": wall, "dir": model[name]}
            rec.done(f"training {name}")

        if todo:
            train_all(args, out, todo, trained)
        retrained = set(todo)
        learning_curves(out, model)
        rec.done("learning curves")

        # 2. evaluation: the same episode seeds for every run
        def policy_of(key: str) -> str:
            return model[key] if key in TRAININGS else key

        per_episode: dict[str, ev.EpisodeResults] = {}
        old_runs = old_part("runs")

        def csv_of(name: str) -> Path:
            return out / "episodes" / f"{name.replace(', ', '_').replace(' ', '_')}.csv"

        def keepable(name: str) -> bool:  # recorded with its CSV, its policy not retrained
            return (PLAN_ROWS[name][0] not in retrained and isinstance(old_runs.get(name), dict)
                    and csv_of(name).is_file())  # fmt: skip

        figure_files = ("min_distance.png", "trajectories_shielded.png",
                        "trajectories_unshielded.png")  # fmt: skip
        figures_kept = (args.resume and was_done("evaluation figures")
                        and all((out / f).is_file() for f in figure_files)
                        and all(keepable(r) for r in FIGURE_ROWS))  # fmt: skip
        for name, (key, shield) in PLAN_ROWS.items():
            csv_path = csv_of(name)
            if keepable(name):
                if name not in FIGURE_ROWS or figures_kept:
                    runs[name] = old_runs[name]
                    keep(name, f"the row {name!r} and {csv_path}")
                    rec.done(name)
                    continue
                _note(f"--resume: evaluating {name!r} again: the figures need its episodes")
            t0 = time.perf_counter()
            summary, res = ev.evaluate(
                policy=policy_of(key), shield=shield, episodes=args.episodes,
                seed=args.eval_seed, record=6, **env_kw,
            )  # fmt: skip
            summary["wall_s"] = time.perf_counter() - t0
            ev.write_csv(csv_path, res)  # first: a recorded row has its CSV
            runs[name] = summary
            per_episode[name] = res
            rec.done(name)
            print(
                f"evaluated {name}: collisions {summary['collisions']}/{summary['episodes']}, "
                f"success {summary['success_rate']:.3f} ({summary['wall_s']:.0f} s)",
                flush=True,
            )
        ordered = {k: runs[k] for k in PLAN_ROWS}
        runs.clear()
        runs.update(ordered)

        r = runs["PPO trained shielded, shield on"]["r"]
        if figures_kept:
            keep("evaluation figures", "min_distance.png and trajectories_*.png")
        else:
            ev.figure_min_distance(
                out / "min_distance.png",
                {
                    "PPO shielded": per_episode["PPO trained shielded, shield on"].min_distance,
                    "PPO unshielded": per_episode["PPO trained unshielded, shield off"]
                    .min_distance,
                },
                r=r, r_star=runs["goal, shield on"]["r_star"],
            )  # fmt: skip
            r_bar = runs["PPO trained shielded, shield on"]["config"]["design"]["r_bar"]
            ev.figure_trajectories(
                out / "trajectories_shielded.png", per_episode["PPO trained shielded, shield on"],
                r=r, title="PPO trained and run behind the shield", r_bar=r_bar, dt=DT,
            )  # fmt: skip
            ev.figure_trajectories(
                out / "trajectories_unshielded.png",
                per_episode["PPO trained unshielded, shield off"],
                r=r, title="PPO trained and run without the shield", dt=DT,
            )  # fmt: skip
        rec.done("evaluation figures")

        # 3. sensing-error sweep (the design stays the one for scale 1)
        old_sweep = old_part("error_sweep")
        sweep: dict[str, list[tuple[float, dict[str, Any]]]] = {}
        for label, (key, shield) in SWEEPS.items():
            sweep[label] = []
            sweep_rec[label] = []
            done_before = {
                p["scale"]: p for p in old_sweep.get(label, []) if isinstance(p, dict)
            } if key not in retrained else {}  # fmt: skip
            for scale in args.sweep_scales:
                if scale in done_before:
                    s = {k: v for k, v in done_before[scale].items() if k != "scale"}
                    keep(sweep_key(label, scale), f"the sweep point {label!r} at {scale:g}×Δ")
                else:
                    s, _ = ev.evaluate(
                        policy=policy_of(key), shield=shield, episodes=args.sweep_episodes,
                        seed=args.eval_seed, error_scale=scale, **env_kw,
                    )  # fmt: skip
                sweep[label].append((scale, s))
                sweep_rec[label].append({"scale": scale, **s})
                rec.done(sweep_key(label, scale))
            print(f"swept {label}", flush=True)
        ev.figure_error_sweep(out / "error_sweep.png", sweep)
        rec.done("error sweep figure")

        # 4. the paper's example
        from train import reproduce_paper

        paper_files = ("summary.json", "fig4_trajectories.png", "fig5_distance.png")
        if (args.resume and was_done("paper") and isinstance(old.get("paper"), dict)
                and all((out / "paper" / f).is_file() for f in paper_files)):  # fmt: skip
            paper = old["paper"]
            keep("paper", f"{out / 'paper'} (the paper's example)")
        else:
            full = reproduce_paper.main(["--out", str(out / "paper")])
            paper = {k: full[k] for k in ("design", "runs", "noise_free") if k in full}
        rec.done("paper", paper=paper)

        # 5. the safety layers head to head
        from train import compare_shields as cs

        t0 = time.perf_counter()
        cmp_args = ["--episodes", str(args.episodes), "--seed", str(args.eval_seed),
                    "--json", str(out / "compare_shields.json"),
                    "--md", str(out / "compare_shields.md"),
                    "--figures", str(out), "--max-cycles", str(args.max_cycles),
                    "--sweep-episodes", str(args.sweep_episodes),
                    "--model", f"ppo_shielded={model['shielded']}",
                    "--lagrangian", model["lagrangian"]]  # fmt: skip
        cmp = parse_into(cs.Args, dataclass_parser(cs.Args, prog="", description=""), cmp_args)
        if (args.resume and {"shielded", "lagrangian"}.isdisjoint(retrained)
                and _comparison_complete(out, cmp)):  # fmt: skip
            compare_wall = old.get("compare_shields_wall_s")
            keep("compare_shields", f"{out / 'compare_shields.json'} (a complete comparison)")
        else:
            print("$ python -m train.compare_shields " + " ".join(cmp_args), flush=True)
            cs.Comparison(cmp).run()
            compare_wall = time.perf_counter() - t0
        rec.done("compare_shields", compare_shields_wall_s=compare_wall)

        # 6. outputs
        table = ev.markdown_table(dict(runs))
        sweep_table = _sweep_table(sweep)
        rec.write(
            shielded=runs["PPO trained shielded, shield on"],
            unshielded=runs["PPO trained unshielded, shield off"],
            wall_s=time.perf_counter() - t_start,
        )
        md = (
            f"# colav results\n\n`python -m train.demo {' '.join(self.argv)}`, "
            f"{rec.fields['wall_s'] / 60:.1f} min.\n\n"
            f"Avoidance radius r = {r:.3f} m, antitarget radius r* = "
            f"{runs['goal, shield on']['r_star']:g} m; {args.episodes} episodes per run "
            f"(seeds {args.eval_seed}…{args.eval_seed + args.episodes - 1}), 95% "
            f"Clopper–Pearson intervals.\n\n{table}\n## Sensing-error sweep (collision rate)"
            f"\n\n{sweep_table}\n## Safety layers head to head\n\n"
            f"{(out / 'compare_shields.md').read_text()}"
        )
        if kept:
            md += (f"\n{len(kept)} of {len(rec.plan)} parts were kept from an earlier run of "
                   "this demo (--resume; summary.json: resumed_from).\n")  # fmt: skip
        atomic_write_text(out / "summary.md", md)
        return md


def _comparison_complete(out: Path, cmp) -> bool:
    """Whether ``OUT/compare_shields.json`` is a complete comparison with the arguments
    ``cmp`` (a :class:`train.compare_shields.Args`), its table and figures beside it."""
    path = out / "compare_shields.json"
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return False
    want = json.loads(json.dumps(dataclasses.asdict(cmp)))
    got = data.get("args") if isinstance(data, dict) else None
    if isinstance(got, dict):  # recorded before compare_shields took the env flags: defaults
        got = {**json.loads(json.dumps(dataclasses.asdict(EnvArgs()))), **got}
    files = ("compare_shields.md", "compare_error_sweep.png", "compare_head_on.png")
    return (isinstance(data, dict) and data.get("partial") is False
            and got == want and all((out / f).is_file() for f in files))  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    p = _parser()
    args = parse_into(Args, p, argv)
    demo = Demo(args, given_fields(p, argv), argv)
    with Interrupts() as stop:
        md, code = stop.run_partial(PROG, demo.run, demo.status, fatal=(StageFailed,))
    if code is not None:
        return code
    print()
    print(md)
    return 0


def _sweep_table(sweep: dict[str, list[tuple[float, dict[str, Any]]]]) -> str:
    scales = [s for s, _ in next(iter(sweep.values()))]
    head = "| run | " + " | ".join(f"{s:g}×Δ" for s in scales) + " |"
    lines = [head, "|" + "---|" * (len(scales) + 1)]
    for name, pts in sweep.items():
        cells = [f"{v['collision_rate']:.3f} ({v['violations']} Ω)" for _, v in pts]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    np.set_printoptions(precision=4)
    raise SystemExit(main())
