"""The N-agent experiment: one shared PPO policy trained at N = 4 on the circle, behind the
shield and without it, evaluated at N = 4, 8 and 16.

    python -m train.n_agents --out results/n_agents          # the full run (~8 min on 2 cores)
    python -m train.n_agents --out /tmp/quick --timesteps 50000 --episodes 50 --eval-n 4 8
    python -m train.n_agents --rule crowd --out results/n_agents_crowd   # the crowd rule

``--rule`` picks the shield of the shielded training and of every "shield on" row: ``law``
(the default: the paper's eqs. 2–5 with the ``--crosstalk`` design) or ``crowd`` (the crowd
rule of ``docs/crowds.md``, designed by ``shields.crowd_design`` at each N; ``--crosstalk``
is the law's and must stay at its default). With ``crowd`` every row, shield on or off,
counts entries into the rule's guaranteed radius r_g (where the law's rows count Ω, r), its
certified split uses the rule's certificate, and the record adds the issue-19 target
(``crowd_target``: behind the rule at N = 16, success ≥ 90 % with 0 collisions over 1000
episodes). The unshielded training is the same either way (no shield, no rule).

What it does, in order:

1. **Train behind the shield** (:mod:`train.ppo`) at N = ``--train-n`` on the ``circle``
   scenario: N agents evenly spaced on a circle of radius ``arena`` = 10·√(N/2) m (14.1 m at
   N = 4), each bound for the antipodal point, at rest. The run stops at ``--timesteps``
   agent-steps or after the update in which ``--time-limit`` seconds (15 min) of training
   wall time have passed, whichever comes first.
2. **Train without the shield** with the same hyperparameters and seed, for exactly the
   agent-steps the shielded run trained (the same budget; its own wall time is recorded).
3. **Evaluate** both policies with the shield on and off at every N of ``--eval-n`` (circle,
   ``--episodes`` episodes each on the held-out seeds ``--eval-seed`` + e, deterministic
   actions; the radius grows as √(N/2), so ``--eval-max-cycles`` gives each N its own
   horizon).

Writes ``DIR/summary.json`` (every row's :func:`train.evaluate.evaluate` summary, the
hyperparameters, the design at each N, the wall times, whether the target was met),
``DIR/summary.md`` (the table), ``DIR/episodes/*.csv`` (per episode) and the two training
runs (``DIR/ppo_shielded/``, ``DIR/ppo_unshielded/``, as :mod:`train.ppo` writes them).

Output directory (:mod:`train.rundir`, the rules of :mod:`train.ppo`): a fresh run refuses an
``--out`` holding an earlier run's outputs unless ``--overwrite`` (which deletes those, and only
those, first); ``--resume`` continues the run in ``--out`` with the settings its
``summary.json`` records (only ``--progress`` and ``--n-scenes-eval`` may change): a training
whose run directory is complete (its ``config.json`` has the run's result, its settings are
this run's, its policy loads) is kept, and so is each evaluation row recorded with its CSV
whose policy was kept; each is said on stderr, the rest is done. ``summary.json`` is written
as each training and each row finishes, with ``"partial": true`` and the ``"missing"`` parts
until the run is complete; ``summary.md`` at the end. SIGINT and SIGTERM stop the run with
one line and exit status 128 + the signal (the record says what is missing; ``--resume``
continues). While it runs, ``--out`` is locked (``.colav.lock``): a second process on the same
``--out`` is refused.

The target (issue 12): behind the shield at N = 4, success ≥ 90 % with 0 collisions over
1000 episodes, in ≤ 15 minutes of training on 2 cores. It is reported as measured
(``target`` in the JSON); nothing is re-run or tuned away when it is missed.

Choices, each recorded in the JSON:

- **R = 7 m** (``--R``): with the paper's sensing the agents with η = 5 m/s see another such
  agent for N ≥ 4, so their Δ grows to 1.7 m and no design fits the paper's R = 5.5 m (the
  smallest feasible R is about 6.5 m).
- **crosstalk ρ = 0.1** (``--crosstalk``): the design tolerates other neighbours' push of up
  to 10 % of μ̄_i while one is in conflict (``docs/n_agents.md``); the default minimax design
  tolerates none, so any second detected neighbour would void the certificate.
- **K = 3 neighbour slots** (``--obs-neighbours``): at N = 4 an agent has 3 neighbours, so a
  fourth slot would be empty throughout training; its running variance would go to zero
  and at N = 8 any neighbour shown there would be normalised to the clip (±10). With K = 3
  every slot the policy sees at N = 8 and 16 was filled in training.
- The same design at every N: for N ≥ 4 the Δ_i, μ_i, η_i are those of N = 4, so
  ``design_for`` gives the same r, r̄_i (checked and recorded: ``designs``).
- A fixed budget of 2M agent-steps with the 15-minute limit as a cap, so that the run is
  reproducible unless the machine is so loaded that the cap ends training first
  (``training.shielded.stopped_early``; the load averages are recorded).

Hyperparameters (the defaults below) were chosen on four short shielded runs at N = 4
(training seed 0), each policy evaluated deterministically on 64 episodes of the seeds
10000-10063, which is why the experiment evaluates on seeds from 20000 (:data:`TUNING`
records them). Success during training is near zero throughout even when the deterministic
policy succeeds almost always: the stochastic policy's action noise keeps agents faster than
the 0.5 m/s an arrival needs, and success needs all N at once. Torch runs on one thread:
on this shared 2-core machine a second thread made each update and each forward pass
several times slower whenever another process kept a core busy.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from colav_env.atomic import atomic_write_text
from colav_env.config import make_config
from train import evaluate as ev
from train import ppo
from train.cli import Interrupts, check_rule, dataclass_parser, given_fields, parse_into
from train.env_args import EnvArgs
from train.rundir import (
    PartialRecord,
    RunLock,
    check_out,
    read_record,
    remove_outputs,
    resumed_args,
)
from train.rundir import training_problem as run_training_problem

__all__ = ["Args", "TUNING", "run", "table", "main", "Experiment", "OUTPUTS", "plan"]

PROG = "train.n_agents"
#: what a run writes into --out (an earlier run's: refused, deleted by --overwrite)
OUTPUTS = ("summary.json", "summary.md", "episodes", "ppo_shielded", "ppo_unshielded")
#: what may differ from the recorded run on --resume (nothing that changes a result)
RESUME_MAY_CHANGE = ("out", "resume", "overwrite", "progress", "n_scenes_eval")

#: the trial runs behind the default hyperparameters (N = 4 circle, R = 7 m, crosstalk 0.1,
#: K = 3, shielded, seed 0): what differed from the defaults, the agent-steps, the wall time
#: and the deterministic result on 64 episodes (seeds 10000-10063), shield on
TUNING = (
    {"run": "a", "changes": "n_scenes 16, n_steps 256, batch 2048, 5 epochs, lr 3e-4, "
     "net 128x128, 2 torch threads", "timesteps": 229_376, "wall_s": 480,
     "success": "0/64", "collisions": 0, "note": "time limit on a loaded machine (~480 fps)"},
    {"run": "b", "changes": "batch 512, 5 epochs, lr 5e-4, net 128x128, max_cycles 300, 2 "
     "torch threads", "timesteps": 229_376, "wall_s": 600, "success": "0/64",
     "collisions": 0, "note": "time limit on a loaded machine"},
    {"run": "C", "changes": "batch 512, 5 epochs, lr 5e-4, net 128x128",
     "timesteps": 802_816, "wall_s": 326, "success": "57/64", "collisions": 0,
     "note": "shield off at evaluation: 44/64 collided"},
    {"run": "D", "changes": "none (the defaults, at 0.8M agent-steps)",
     "timesteps": 802_816, "wall_s": 251, "success": "63/64", "collisions": 0,
     "note": "time to goal 13.5 s; shield off at evaluation: 52/64 collided"},
)  # fmt: skip


@dataclass(frozen=True)
class Args(EnvArgs):
    """Command-line arguments of ``python -m train.n_agents`` (each field is a ``--flag``; the
    env's from :class:`train.env_args.EnvArgs`, five of them with this experiment's own
    defaults: N and the scenario are fixed by the experiment, R, K and the horizon are its
    choices)."""

    out: str = "results/n_agents"
    """output directory (its training runs are replaced)"""
    train_n: int = 4
    """agents N in training"""
    eval_n: tuple[int, ...] = (4, 8, 16)
    """the N the trained policies are evaluated at"""
    eval_max_cycles: tuple[int, ...] = (400, 600, 800)
    """policy steps per evaluation episode, one per --eval-n (the circle grows as sqrt(N/2):
    28 m, 40 m and 57 m to the antipodal goal at N = 4, 8, 16, about 7, 10 and 14 s at
    4 m/s before any avoidance)"""
    episodes: int = 1000
    """evaluation episodes per row"""
    eval_seed: int = 20_000
    """evaluation episode e uses eval_seed + e (the tuning looked at seeds 10000-10063)"""
    n_scenes_eval: int = 256
    """evaluation episodes run in parallel"""
    unshielded: bool = True
    """also train without the shield (same hyperparameters, seed and agent-steps)"""
    # EnvArgs' n_agents (2), scenario (random), R (None), obs_neighbours (None) and
    # max_cycles (300) overridden: the experiment's own N, scenario, R, K and horizon
    n_agents: int | None = None
    """not used: the experiment trains at --train-n and evaluates at every --eval-n (refused
    if given)"""
    scenario: str = "circle"
    """the circle, the only scenario of the experiment (another is refused)"""
    R: float = 7.0
    """detection radius R_i of every agent [m]"""
    crosstalk: float = 0.1
    """the crosstalk share rho the design tolerates (shields.design(crosstalk=)); the law's
    only: with --rule crowd it stays at its default (unused)"""
    rule: str = "law"
    """the shield of the shielded training and of the shield-on rows: law (the paper's eqs.
    2-5) or crowd (the crowd rule for any N, docs/crowds.md)"""
    obs_neighbours: int = 3
    """K, neighbour slots of the observation (the same at every N)"""
    max_cycles: int = 400
    """policy steps (0.05 s each) per training episode (20 s)"""
    timesteps: int = 2_000_000
    """training agent-steps of the shielded run (unless the time limit ends it first)"""
    time_limit: float = 900.0
    """training wall-time cap of the shielded run [s] (15 min); the unshielded run trains
    the agent-steps the shielded one reached, with no cap"""
    seed: int = 0
    """training seed (scenes, initialisation, sampling)"""
    n_scenes: int = 32
    """training scenes (N slots each share the policy)"""
    n_steps: int = 128
    """rollout length per slot between updates (128 x 32 scenes x 4 agents = 16384)"""
    batch_size: int = 1024
    """minibatch size"""
    n_epochs: int = 4
    """optimisation epochs per update"""
    learning_rate: float = 1e-3
    """Adam step size"""
    gamma: float = 0.99
    """discount"""
    gae_lambda: float = 0.95
    """GAE lambda"""
    clip_range: float = 0.2
    """PPO clipping"""
    ent_coef: float = 0.0
    """entropy bonus"""
    net_arch: list[int] = field(default_factory=lambda: [64, 64])
    """hidden layer sizes of the policy and value networks"""
    threads: int = 1
    """torch threads in training"""
    progress: bool = field(default=False, metadata={"aliases": ("progress_bar",)})
    """progress bars, training and evaluation (also --progress-bar / --no-progress-bar)"""
    resume: bool = False
    """continue the run in --out with its recorded settings: keep its complete trainings and
    evaluation rows, do the rest"""
    overwrite: bool = False
    """let a fresh run delete an earlier run's outputs in --out"""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.n_agents is not None:
            raise ValueError(f"--n-agents {self.n_agents}: the experiment trains at --train-n "
                             "and evaluates at every --eval-n; give those instead")  # fmt: skip
        if self.scenario != "circle":
            raise ValueError(f"--scenario {self.scenario}: the experiment runs the circle only "
                             "(train.ppo and train.evaluate take any scenario)")  # fmt: skip
        if len(self.eval_max_cycles) != len(self.eval_n):
            raise ValueError(
                f"--eval-max-cycles needs one value per --eval-n ({len(self.eval_n)}), got "
                f"{len(self.eval_max_cycles)}"
            )
        for name in ("episodes", "n_scenes_eval", "train_n", "timesteps"):
            if getattr(self, name) < 1:
                raise ValueError(f"--{name.replace('_', '-')} must be >= 1")
        if self.train_n < 3 or min(self.eval_n) < 3:
            raise ValueError("the experiment is about N >= 3 agents (N = 2: train.demo)")
        if not (math.isfinite(self.time_limit) and self.time_limit > 0):
            raise ValueError(f"--time-limit must be > 0 seconds, got {self.time_limit}")
        if min(self.eval_max_cycles) < 1 or self.max_cycles < 1:
            raise ValueError("--max-cycles and --eval-max-cycles must be >= 1")
        if self.resume and self.overwrite:
            raise ValueError("--resume and --overwrite exclude each other")
        for name in ("R", "learning_rate", "gamma", "gae_lambda", "clip_range"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise ValueError(f"--{name.replace('_', '-')} must be finite and > 0, got "
                                 f"{getattr(self, name)}")  # fmt: skip
        for name in ("crosstalk", "ent_coef"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                raise ValueError(f"--{name.replace('_', '-')} must be finite and >= 0, got "
                                 f"{getattr(self, name)}")  # fmt: skip
        check_rule(self.rule)
        if self.rule == "crowd" and self.crosstalk != CROSSTALK_DEFAULT:
            raise ValueError(f"--crosstalk {self.crosstalk:g} is the law's design option; the "
                             "crowd rule has none: drop it with --rule crowd")  # fmt: skip
        for name in ("reward_progress", "reward_success", "reward_collision", "reward_effort",
                     "reward_time"):  # fmt: skip
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"--{name.replace('_', '-')} must be finite, got "
                                 f"{getattr(self, name)}")  # fmt: skip


#: the law's crosstalk share by default (:attr:`Args.crosstalk`; unused by the crowd rule)
CROSSTALK_DEFAULT = Args.crosstalk
#: the Args fields added after the first recorded runs, with what those runs implied (a
#: resumed run whose summary.json lacks one gets this value)
ADDED_FIELDS = {"rule": "law", "n_agents": None, "scenario": "circle", "obstacles": None,
                "sensing": "paper"}  # fmt: skip


def with_added_fields(saved: Any) -> Any:
    """A run's recorded ``args`` with each of :data:`ADDED_FIELDS` it lacks at the value the
    run implied (anything but a JSON object is returned as it is, for
    :func:`train.rundir.resumed_args` to refuse)."""
    return {**ADDED_FIELDS, **saved} if isinstance(saved, dict) else saved


def ppo_args(a: Args, *, shield: bool, timesteps: int, time_limit: float | None) -> ppo.Args:
    """The :class:`train.ppo.Args` of one training run of the experiment."""
    own = {f.name: getattr(a, f.name) for f in dataclasses.fields(ppo.Args) if hasattr(a, f.name)}
    if not shield:  # no shield, no rule: the same unshielded training whatever --rule says
        own["rule"] = "law"
    elif a.rule == "crowd":  # the crosstalk share is the law's design option
        own["crosstalk"] = 0.0
    name = "ppo_shielded" if shield else "ppo_unshielded"
    return ppo.Args(**{
        **own, "out": str(Path(a.out) / name), "shield": shield, "n_agents": a.train_n,
        "scenario": "circle", "timesteps": timesteps, "time_limit": time_limit,
        "overwrite": True, "resume": None, "sb3_zip": False, "progress_bar": a.progress,
        "checkpoint_every": max(a.timesteps, 1),
    })  # fmt: skip


def env_options(a: Args, n_agents: int, max_cycles: int) -> dict[str, Any]:
    """The env at ``n_agents`` agents and ``max_cycles`` steps: the shared options
    (:meth:`train.env_args.EnvArgs.env_options`) with this N and horizon."""
    return {**a.env_options(), "n_agents": n_agents, "max_cycles": max_cycles}


def _train(args: ppo.Args) -> dict[str, Any]:
    t0 = time.perf_counter()
    ppo.validate(args)
    ppo.train(args)
    run_info = json.loads((Path(args.out) / "config.json").read_text())["run"]
    return {**run_info, "process_wall_s": time.perf_counter() - t0, "out": args.out}


def row_name(label: str, shield: bool, n_agents: int) -> str:
    """An evaluation row's name: ``PPO trained shielded, shield on, N = 4``."""
    return f"{label}, shield {'on' if shield else 'off'}, N = {n_agents}"


def _trainings(a: Args) -> tuple[str, ...]:
    return ("shielded", "unshielded") if a.unshielded else ("shielded",)


def plan(a: Args) -> list[str]:
    """The parts of a run, in order: the trainings, then every evaluation row."""
    rows = [row_name(f"PPO trained {k}", shield, n) for n in a.eval_n
            for k in _trainings(a) for shield in (True, False)]  # fmt: skip
    return [f"training {k}" for k in _trainings(a)] + rows


def _csv_path(out: Path, name: str) -> Path:
    slug = name.replace(" ", "_").replace(",", "").replace("=", "")
    return out / "episodes" / f"{slug.lower()}.csv"


def _note(msg: str) -> None:
    print(f"{PROG}: {msg}", file=sys.stderr, flush=True)


def training_problem(a: Args, args: ppo.Args) -> str | None:
    """Why the training run in ``args.out`` is not a complete training with these settings
    (``None``: it is, and may be kept; :func:`train.rundir.training_problem`)."""
    return run_training_problem(args, make_config(**env_options(a, a.train_n, a.max_cycles)))


class Experiment:
    """One run of the CLI: :meth:`run` takes the lock on ``--out``, applies the ``--out``
    rules (:func:`train.rundir.check_out`), trains, evaluates and writes ``summary.json`` as
    each part finishes. A signal (``KeyboardInterrupt`` under :class:`train.cli.Interrupts`)
    propagates out of :meth:`run` with the finished parts written; :meth:`status` says how
    far it got.

    :param a: the parsed arguments (with ``--resume``: completed from the record)
    :param flags: the fields the command line spells out (:func:`train.cli.given_fields`)
    """

    def __init__(self, a: Args, flags: set[str] | None = None) -> None:
        self.a = a
        self.flags = set(flags or ())
        self.record: PartialRecord | None = None

    def status(self) -> str:
        rec = self.record
        if rec is None:
            return "nothing written"
        return (f"{rec.status()}, marked partial (its 'missing' names the rest); "
                "continue with --resume")  # fmt: skip

    def run(self) -> dict[str, Any]:
        out = Path(self.a.out)
        with RunLock.for_dir(out, prog=PROG):
            check_out(out, outputs=OUTPUTS, resume=self.a.resume, overwrite=self.a.overwrite)
            old: dict[str, Any] = {}
            if self.a.resume:
                source = out / "summary.json"
                old = read_record(source)
                saved = with_added_fields(old.get("args"))
                self.a = resumed_args(Args, self.a, self.flags, saved,
                                      may_change=RESUME_MAY_CHANGE, source=source)  # fmt: skip
                (out / "summary.md").unlink(missing_ok=True)  # written again at the end
            elif self.a.overwrite:
                gone = remove_outputs(out, OUTPUTS)
                if gone:
                    _note(f"--overwrite: removed {', '.join(gone)} from {out}")
            return self._run(old)

    def _run(self, old: dict[str, Any]) -> dict[str, Any]:
        a = self.a
        t_start = time.perf_counter()
        out = Path(a.out)
        (out / "episodes").mkdir(parents=True, exist_ok=True)
        load = {"start": os.getloadavg()}  # (1, 5, 15 min): the machine is shared
        code = _code_version()  # now: other work may commit to this checkout during the run
        training: dict[str, Any] = {}
        rows: dict[str, dict[str, Any]] = {}
        designs: dict[str, Any] = {}
        rec = self.record = PartialRecord(
            out / "summary.json", plan(a), args=dataclasses.asdict(a), argv=sys.argv,
            training=training, rows=rows, designs=designs, load_average=load, code=code,
        )  # fmt: skip
        if a.resume:
            rec.fields["resumed_from"] = {"code": old.get("code"), "kept": []}
        rec.write()
        old_training = old.get("training") if isinstance(old.get("training"), dict) else {}
        retrained: set[str] = set()

        def train_or_keep(key: str, args: ppo.Args, intro: str) -> None:
            problem = training_problem(a, args) if a.resume else "not resumed"
            if problem is None:
                run_info = json.loads((Path(args.out) / "config.json").read_text())["run"]
                before = old_training.get(key) if isinstance(old_training.get(key), dict) else {}
                training[key] = {**run_info, "process_wall_s": before.get("process_wall_s"),
                                 "out": args.out}  # fmt: skip
                rec.fields["resumed_from"]["kept"].append(f"training {key}")
                _note(f"--resume: keeping {args.out} (complete: "
                      f"{int(run_info['timesteps_trained']):,} agent-steps)")  # fmt: skip
            else:
                if a.resume:
                    _note(f"--resume: training {args.out} again: {problem}")
                retrained.add(key)
                print(intro, flush=True)
                training[key] = _train(args)
            load[f"after {key} training"] = os.getloadavg()
            rec.done(f"training {key}")

        behind = "the crowd rule" if a.rule == "crowd" else "the shield"
        train_or_keep(
            "shielded", ppo_args(a, shield=True, timesteps=a.timesteps, time_limit=a.time_limit),
            f"{PROG}: training behind {behind} at N = {a.train_n} (at most "
            f"{a.timesteps:,} agent-steps or {a.time_limit:g} s)",
        )  # fmt: skip
        budget = int(training["shielded"]["timesteps_trained"])
        if a.unshielded:
            train_or_keep(
                "unshielded", ppo_args(a, shield=False, timesteps=budget, time_limit=None),
                f"{PROG}: training without the shield, {budget:,} agent-steps",
            )  # fmt: skip
        policies = {f"PPO trained {k}": (k, v["out"]) for k, v in training.items()}

        old_rows = old.get("rows") if isinstance(old.get("rows"), dict) else {}
        old_designs = old.get("designs") if isinstance(old.get("designs"), dict) else {}
        for n_agents, max_cycles in zip(a.eval_n, a.eval_max_cycles, strict=True):
            for label, (key, path) in policies.items():
                for shield in (True, False):
                    name = row_name(label, shield, n_agents)
                    csv_path = _csv_path(out, name)
                    if (key not in retrained and isinstance(old_rows.get(name), dict)
                            and csv_path.is_file()
                            and (not shield or str(n_agents) in old_designs)):  # fmt: skip
                        rows[name] = old_rows[name]
                        if shield:
                            designs[str(n_agents)] = old_designs[str(n_agents)]
                        rec.fields["resumed_from"]["kept"].append(name)
                        _note(f"--resume: keeping the row {name!r} and {csv_path}")
                        rec.done(name)
                        continue
                    t0 = time.perf_counter()
                    summary, res = ev.evaluate(
                        policy=path, shield=shield, episodes=a.episodes, seed=a.eval_seed,
                        n_scenes=a.n_scenes_eval, crosstalk=_crosstalk(a), rule=a.rule,
                        progress=a.progress, **env_options(a, n_agents, max_cycles),
                    )  # fmt: skip
                    summary["wall_s"] = time.perf_counter() - t0
                    summary["n_agents"] = n_agents
                    summary["max_cycles"] = max_cycles
                    ev.write_csv(csv_path, res)  # first: a recorded row has its CSV
                    rows[name] = summary
                    if shield:
                        designs[str(n_agents)] = summary["config"]["design"]
                    rec.done(name)
                    print(f"  {name}: success {summary['success_rate']:.3f}, collisions "
                          f"{summary['collisions']}, {_violations(a)} {summary['violations']}, "
                          f"certified {summary['certified_share']:.3f} "
                          f"({summary['wall_s']:.0f} s)", flush=True)  # fmt: skip
        order = plan(a)
        ordered = {k: rows[k] for k in order if k in rows}
        rows.clear()
        rows.update(ordered)

        key = f"PPO trained shielded, shield on, N = {a.train_n}"
        s = rows.get(key)
        shielded_wall = float(training["shielded"]["wall_s"])
        target = {
            "row": key,
            "success_rate_at_least": 0.9,
            "collisions": 0,
            "training_wall_s_at_most": 900.0,
            "success_rate": None if s is None else s["success_rate"],
            "measured_collisions": None if s is None else s["collisions"],
            "training_wall_s": shielded_wall,
            "met": bool(
                s is not None
                and s["success_rate"] >= 0.9
                and s["collisions"] == 0
                and shielded_wall <= 900.0
                and s["episodes"] >= 1000
            ),  # fmt: skip
        }
        crowd_target = _crowd_target(rows) if a.rule == "crowd" else None
        load["end"] = os.getloadavg()
        unique = {json.dumps(_design_signature(d)) for d in designs.values()}
        result = {
            "args": dataclasses.asdict(a),
            "argv": sys.argv,
            "training": training,
            "ppo_hyperparameters": {
                k: v
                for k, v in dataclasses.asdict(
                    ppo_args(a, shield=True, timesteps=budget, time_limit=a.time_limit)
                ).items()
                if k not in ("out", "overwrite", "sb3_zip", "progress_bar", "resume")
            },  # fmt: skip
            "env": {
                "train": _jsonable(env_options(a, a.train_n, a.max_cycles)),
                "eval": {
                    str(n): _jsonable(env_options(a, n, m))
                    for n, m in zip(a.eval_n, a.eval_max_cycles, strict=True)
                },
            },  # fmt: skip
            "designs": designs,
            "same_design_at_every_n": len(unique) <= 1,
            "rows": rows,
            "target": target,
            **({"crowd_target": crowd_target} if crowd_target is not None else {}),
            "tuning": list(TUNING),
            "load_average": load,
            "code": code,
            "cpu_count": os.cpu_count(),
            "wall_s": time.perf_counter() - t_start,
        }
        if a.resume:
            result["resumed_from"] = rec.fields["resumed_from"]
        rec.write(**result)
        result = {**rec.fields, "partial": rec.partial, "missing": rec.missing}
        atomic_write_text(out / "summary.md", table(result))
        return result


def _crosstalk(a: Args) -> float:
    """The crosstalk share the evaluations' design tolerates (the law's; 0 for the crowd)."""
    return a.crosstalk if a.rule == "law" else 0.0


def _violations(a: Args) -> str:
    """What a row's violations are: entries into Ω (the law's r) or into the crowd's r_g."""
    return "r_g entries" if a.rule == "crowd" else "violations"


#: the crowd rule's target (issue 19): PPO trained at N = 4 behind it, evaluated behind it at
#: this N, reaches the goal in at least this share of 1000 episodes with no collision
CROWD_TARGET_N, CROWD_TARGET_SUCCESS = 16, 0.9


def _crowd_target(rows: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """The crowd rule's target (:data:`CROWD_TARGET_N`), as measured (``met`` is false when
    its row was not evaluated)."""
    key = row_name("PPO trained shielded", True, CROWD_TARGET_N)
    s = rows.get(key)
    return {
        "row": key,
        "success_rate_at_least": CROWD_TARGET_SUCCESS,
        "collisions": 0,
        "success_rate": None if s is None else s["success_rate"],
        "measured_collisions": None if s is None else s["collisions"],
        "met": bool(
            s is not None
            and s["success_rate"] >= CROWD_TARGET_SUCCESS
            and s["collisions"] == 0
            and s["episodes"] >= 1000
        ),  # fmt: skip
    }


def run(a: Args, flags: set[str] | None = None) -> dict[str, Any]:
    """Train, evaluate and write the results (:class:`Experiment`); returns the summary
    written to JSON."""
    return Experiment(a, flags).run()


def _design_signature(d: dict[str, Any]) -> list:
    """What a design is, whatever N: its scalars (not the objective's text, which lists N
    shares) and the distinct per-agent rows (θ_i, r̄_i, h_i, μ_i, η_i, Δ_i, R_i, ...)."""
    rows = [k for k, v in d.items() if isinstance(v, list)]
    scalars = sorted((k, v) for k, v in d.items() if k not in rows and k != "objective")
    agents = sorted({tuple(d[k][i] for k in rows) for i in range(len(d[rows[0]]))})
    return [scalars, rows, agents]


def _code_version() -> dict[str, Any]:
    """The checkout's commit and the files that differ from it (``None`` outside git)."""
    import subprocess

    here = Path(__file__).resolve().parents[1]
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True,
                              text=True, timeout=30, check=True).stdout.strip()  # fmt: skip
        dirty = subprocess.run(["git", "status", "--porcelain"], cwd=here, capture_output=True,
                               text=True, timeout=30, check=True).stdout.splitlines()  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "changed_files": None}
    return {"commit": head, "changed_files": [line[3:] for line in dirty]}


def _jsonable(opts: dict[str, Any]) -> dict[str, Any]:
    return {k: dataclasses.asdict(v) if dataclasses.is_dataclass(v) else v
            for k, v in opts.items()}  # fmt: skip


def _ci(k: int, n: int, ci) -> str:
    if not n or ci is None:
        return f"{k}/{n}"
    return f"{k}/{n} [{ci[0]:.3f}, {ci[1]:.3f}]"


def table(result: dict[str, Any]) -> str:
    """The markdown table of a result (:func:`run`): one row per policy, shield and N, with
    the run's rule (the shield of the shielded training and of the shield-on rows; a record
    written before ``--rule`` is the law's) and its guaranteed radius's entries (Ω, r, for the
    law; r_g for the crowd rule)."""
    rule = result["args"].get("rule", "law")
    vio = ev.VIOLATIONS[rule]
    short = vio.split(" (")[0]
    head = (
        f"| policy | shield | rule | N | episodes | success [95% CI] | collisions (≤ r*) [95% CI] "
        f"| {vio} [95% CI] | certified episodes [95% CI] | certified: collisions, {short} | "
        f"uncertified: collisions, {short} | time to goal mean / median [s] | min distance [m] |"
    )
    lines = [head, "|" + "---|" * 13]
    for name, s in result["rows"].items():
        policy, shield, _ = (p.strip() for p in name.split(",", 2))
        n = s["episodes"]
        c, u = s["certified"], s["uncertified"]
        ttg = s["time_to_goal"]
        time_cell = "–" if not ttg["n"] else f"{ttg['mean']:.2f} / {ttg['median']:.2f}"
        cells = [
            policy, shield.replace("shield ", ""), rule, str(s["n_agents"]), str(n),
            _ci(s["successes"], n, s["success_rate_ci95"]),
            _ci(s["collisions"], n, s["collision_rate_ci95"]),
            _ci(s["violations"], n, s["violation_rate_ci95"]),
            _ci(s["certified_episodes"], n, s["certified_share_ci95"]),
            f"{c['collisions']}, {c['violations']} of {c['episodes']}",
            f"{u['collisions']}, {u['violations']} of {u['episodes']}",
            time_cell, f"{s['min_distance']['min']:.2f}",
        ]  # fmt: skip
        lines.append("| " + " | ".join(cells) + " |")
    t = result["target"]
    tr = result["training"]
    notes = [
        "",
        f"Target (PPO trained shielded, shield on, N = {result['args']['train_n']}): success "
        f"≥ 0.9 with 0 collisions over 1000 episodes in ≤ 900 s of training — "
        f"{'met' if t['met'] else 'NOT met'} (success {_num(t['success_rate'])}, collisions "
        f"{t['measured_collisions']}, training {t['training_wall_s']:.0f} s).",
        "",
        "Training: " + "; ".join(
            f"{k}: {v['timesteps_trained']:,} agent-steps, {v['updates']} updates, "
            f"{v['wall_s']:.0f} s{' (time limit)' if v['stopped_early'] else ''}"
            for k, v in tr.items()
        ) + f". Whole run: {result['wall_s']:.0f} s.",
        "",
        "PPO (stable-baselines3, one policy shared by all agents): " + ", ".join(
            f"{k} {v}" for k, v in result["ppo_hyperparameters"].items()
            if k not in ("shield", "timesteps", "time_limit", "checkpoint_every")
        ) + ".",
        "",
        _designs_note(rule, result["designs"]),
    ]  # fmt: skip
    ct = result.get("crowd_target")
    if ct is not None:
        notes[2:2] = [
            "",
            f"Crowd target (issue 19: PPO trained at N = {result['args']['train_n']} behind the "
            f"crowd rule, evaluated behind it at N = {CROWD_TARGET_N}): success ≥ "
            f"{ct['success_rate_at_least']:g} with 0 collisions over 1000 episodes — "
            f"{'met' if ct['met'] else 'NOT met'} (success {_num(ct['success_rate'])}, "
            f"collisions {_count(ct['measured_collisions'])}).",
        ]
    return "\n".join(lines) + "\n" + "\n".join(notes) + "\n"


def _designs_note(rule: str, designs: dict[str, Any]) -> str:
    """The designs per N in one line: the law's r and r̄_i, or the crowd rule's r_g."""
    if rule == "crowd":
        return "Crowd-rule designs (r_g per N): " + "; ".join(
            f"N = {n}: r_g = {d['r_g']:.3f} m" for n, d in designs.items()
        ) + "."  # fmt: skip
    return "Designs (r, r̄_i per N): " + "; ".join(
        f"N = {n}: r = {d['r']:.3f} m, r̄ = "
        f"{', '.join(f'{x:.3f}' for x in sorted(set(d['r_bar'])))} m"
        for n, d in designs.items()
    ) + "."  # fmt: skip


def _num(v: float | None) -> str:
    return "–" if v is None else f"{v:.3f}"


def _count(v: int | None) -> str:
    return "–" if v is None else str(v)


def main(argv: list[str] | None = None) -> int:
    p = dataclass_parser(Args, prog=f"python -m {PROG}",
                         description=__doc__)  # fmt: skip
    a = parse_into(Args, p, argv)
    job = Experiment(a, given_fields(p, argv))
    with Interrupts() as stop:
        result, code = stop.run_partial(PROG, job.run, job.status)
    if code is not None:
        return code
    print(table(result), end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
