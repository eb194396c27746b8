"""Train PPO (stable-baselines3) on colav, behind the avoidance shield or not.

Read top to bottom: the arguments, the env, the model, the callbacks, the run.

    python -m train.ppo --shield --timesteps 300000 --out runs/shielded
    python -m train.ppo --no-shield --out runs/unshielded
    python -m train.ppo --resume runs/shielded --timesteps 400000
    python -m train.ppo --n-agents 4 --scenario circle --R 7 --shield --rule crowd \
        --obs-neighbours 3 --out runs/crowd

``--rule`` picks the shield: ``law`` (the default), the paper's eqs. (2)–(5) with the design
``design_for`` solves (``--crosstalk`` for its N-agent share), or ``crowd``, the crowd rule
of ``docs/crowds.md`` (``shields.make_vec_env(rule="crowd")``, its design
``shields.crowd_design``; ``--crosstalk`` is the law's and is refused with it). The rule and
its design (``Design.to_dict()`` or ``CrowdDesign.to_dict()``) go to ``config.json``; the
``cost`` and Ω columns count steps within the rule's guaranteed radius (r, or r_g for the
crowd rule). A crowd run reports no ``avoidance`` (NaN in ``progress.csv``) and adds the
fraction of agent-substeps spent braking (``braking``). Resuming a crowd run re-solves its
design and refuses to continue if it differs from the one ``config.json`` recorded.

``DIR/`` receives the policy as ``policy.safetensors`` and its observation statistics as
``vecnormalize.json`` (pickle-free: :mod:`train.artefacts`; what :mod:`train.evaluate`
loads), ``config.json`` (env, shield design, PPO, these arguments), ``progress.csv`` and
``learning_curves.png`` (one row per update), TensorBoard logs in ``tb/``, checkpoints
``checkpoints/step_N/`` (policy, optimizer, statistics and counters, each checkpoint its own;
``checkpoints/latest.json`` names the newest; one is always written at the end), and, for
stable-baselines3 users, ``model.zip`` with ``vecnormalize.pkl`` (pickles: they run code when
loaded, so load only your own).

A fresh run refuses a non-empty ``--out`` unless ``--overwrite`` (which first deletes what an
earlier run wrote there). ``--resume DIR`` continues the run in ``DIR`` from its newest
checkpoint (or ``--resume DIR/checkpoints/step_N`` from that one) with the settings of
``DIR/config.json``; only ``--timesteps`` (the new total), ``--checkpoint-every``,
``--threads``, ``--progress-bar`` and ``--sb3-zip`` may change, any other flag that differs
is refused.
Progress rows up to the checkpoint are kept and ``wall_s`` counts on from it. The resumed
segment's scenes and sampling are seeded ``(seed + N) mod 2^32`` (N = the checkpoint's
agent-steps; ``--seed`` is in [0, 2^32 − 1], numpy's seed range). The resumed run's
``config.json`` is input like the command line: each saved argument's type and range is
checked, naming the file and the key. A resume (or a fresh run) first removes the stale
temporaries a killed checkpoint write left (``checkpoints/.step_N.XXXXXXXX.tmp``; only
those names, :func:`train.artefacts.remove_stale_temporaries`). ``--overwrite`` refuses
to delete a ``checkpoints`` or ``tb`` that is a symbolic link (it never deletes through one).

On SIGTERM or SIGINT (Ctrl-C) the run stops with one line naming the last checkpoint it
kept and the ``--resume`` command that continues from it; exit 128 + the signal's number.

Each update prints one line: agent-steps, success and collision rates, Ω cost per episode,
shield activity and fps (episode statistics over the last 100 finished episodes).
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import pickle
import shutil
import sys
import time
import types
import typing
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from colav_env.atomic import atomic_savefig, atomic_write, atomic_write_json
from colav_env.config import make_config
from train import artefacts as art
from train.cli import check_rule, dataclass_parser, given_fields, parse_into
from train.env_args import EnvArgs

__all__ = ["Args", "train", "main", "parse_args", "atomic_write_json"]


@dataclass(frozen=True)
class Args(EnvArgs):
    """Command-line arguments of ``python -m train.ppo`` (each field is a ``--flag``; the env's
    from :class:`train.env_args.EnvArgs`)."""

    out: str = "runs/ppo"
    """output directory (must be empty or absent for a fresh run, see --overwrite)"""
    shield: bool = True
    """train behind the avoidance shield (``--no-shield`` for the plain env)"""
    timesteps: int = 1_000_000
    """total agent-steps of experience (slots × policy steps), rounded up to whole rollouts of
    n_steps × 2·n_scenes agent-steps; the progress bar counts the rounded total"""
    seed: int = 0
    """seed of the env scenes, the policy initialisation and PPO's sampling, in
    [0, 2^32 − 1]; a resumed segment is seeded (seed + agent-steps so far) mod 2^32"""
    n_scenes: int = 16
    """parallel scenes; all their agent slots (N each) share one policy"""
    crosstalk: float = 0.0
    """the crosstalk share rho the shield's design must tolerate (shields.design(crosstalk=),
    docs/n_agents.md); 0: the default minimax design. The law's only: refused with --rule
    crowd"""
    rule: str = "law"
    """the shield's rule (with --shield): law (the paper's eqs. 2-5) or crowd (the crowd rule
    for any N, docs/crowds.md; its design shields.crowd_design)"""
    time_limit: float | None = None
    """training wall-time budget [s] (None: none): after the first update, no rollout and
    update starts that would end past it, predicted to take as long as the previous one; a
    stop is recorded in config.json (run.stopped_early)"""
    n_steps: int = 256
    """rollout length per slot between updates"""
    batch_size: int = 1024
    """minibatch size"""
    n_epochs: int = 10
    """optimisation epochs per update"""
    learning_rate: float = 3e-4
    """Adam step size"""
    gamma: float = 0.99
    """discount"""
    gae_lambda: float = 0.95
    """GAE λ"""
    clip_range: float = 0.2
    """PPO clipping"""
    ent_coef: float = 0.0
    """entropy bonus"""
    net_arch: list[int] = field(default_factory=lambda: [128, 128])
    """hidden layer sizes of the policy and value networks"""
    checkpoint_every: int = 100_000
    """agent-steps between checkpoints (taken after the update that crosses the mark; one more
    at the end)"""
    resume: str | None = None
    """continue a run: its directory (newest checkpoint) or DIR/checkpoints/step_N; the run's
    config.json supplies the other settings"""
    overwrite: bool = False
    """let a fresh run delete an earlier run's files in --out"""
    sb3_zip: bool = True
    """also write model.zip + vecnormalize.pkl for stable-baselines3 users (pickles)"""
    progress_bar: bool = field(default=True, metadata={"aliases": ("progress",)})
    """show a progress bar (also --progress / --no-progress, the other CLIs' name)"""
    threads: int = 2
    """torch threads"""
    lagrangian: bool = False
    """PPO-Lagrangian (with --no-shield): train on r − λ·cost, λ raised by dual ascent on the
    measured episode cost after each rollout (train.lagrangian); λ goes to progress.csv and
    TensorBoard"""
    cost_limit: float = 0.5
    """PPO-Lagrangian's C: the episode cost (steps within r of a neighbour) allowed
    (train.lagrangian.DEFAULT_COST_LIMIT)"""
    lambda_lr: float = 0.05
    """PPO-Lagrangian's dual step size η_λ (train.lagrangian.DEFAULT_LAMBDA_LR)"""


#: what may differ from the run's config.json on --resume
RESUME_MAY_CHANGE = ("timesteps", "checkpoint_every", "threads", "progress_bar", "resume",
                     "sb3_zip", "time_limit")  # fmt: skip
#: what train.ppo writes into --out (deleted by --overwrite)
OUTPUTS = (
    art.POLICY_FILE, art.NORMALIZER_FILE, "model.zip", "vecnormalize.pkl", "config.json",
    "progress.csv", "learning_curves.png", "tb", "checkpoints",
)  # fmt: skip
#: the outputs written by atomic_write (their temporaries: ``.NAME.XXXXXXXX.tmp``)
ATOMIC_OUTPUTS = tuple(n for n in OUTPUTS if n not in ("tb", "checkpoints"))
#: outputs that are directories: --overwrite refuses them as symbolic links, even dangling
LINK_REFUSED = ("tb", "checkpoints")


def parse_args(argv: list[str] | None = None) -> Args:
    p = dataclass_parser(Args, prog="python -m train.ppo", description=__doc__)
    args = parse_into(Args, p, argv)
    if args.resume is not None:
        args = resume_args(args, given_fields(p, argv))
    validate(args)
    return args


def resolve_resume(spec: str) -> tuple[Path, Path]:
    """``(run directory, checkpoint directory)`` for a ``--resume`` value."""
    path = Path(spec)
    if path.suffix in (".zip", ".pkl"):
        raise ValueError(
            f"--resume {spec}: a stable-baselines3 pickle; --resume takes the run directory "
            "or DIR/checkpoints/step_N written by train.ppo"
        )
    if not path.exists():
        raise ValueError(f"--resume {spec}: no such run directory or checkpoint")
    if (path / "config.json").is_file():
        return path, art.latest_checkpoint(path / "checkpoints")
    if path.is_dir() and path.parent.name == "checkpoints":
        return path.parent.parent, path
    raise ValueError(
        f"--resume {spec}: neither a run directory (with config.json) nor DIR/checkpoints/step_N"
    )


def resume_args(given: Args, flags: set[str]) -> Args:
    """The run's own arguments from its ``config.json``, with the few that may change taken
    from the command line; a flag that contradicts the run is refused."""
    run_dir, ckpt = resolve_resume(str(given.resume))
    cfg_path = run_dir / "config.json"
    if not cfg_path.is_file():
        raise ValueError(f"--resume {given.resume}: the run has no {cfg_path}")
    try:
        record = json.loads(cfg_path.read_text())
        saved = record["args"]
    except (ValueError, RecursionError, KeyError, TypeError) as exc:  # ValueError: not JSON
        raise art.ArtefactError(cfg_path, f"unreadable ({type(exc).__name__}: {exc})") from None
    if not isinstance(saved, dict):
        raise art.ArtefactError(cfg_path, f"'args' must be an object, got {type(saved).__name__}")
    saved = _checked_saved_args(cfg_path, saved, ckpt)
    values: dict[str, Any] = {}
    for f in dataclasses.fields(Args):
        flag = "--" + f.name.replace("_", "-")
        mine = getattr(given, f.name)
        if f.name == "overwrite":  # never inherited: validate() refuses it with --resume
            values["overwrite"] = mine
            continue
        if f.name in RESUME_MAY_CHANGE:
            values[f.name] = mine if f.name in flags or f.name not in saved else saved[f.name]
            continue
        if f.name not in saved and f.name not in ADDED_FIELDS:
            raise art.ArtefactError(cfg_path, f"args lack {f.name!r}: written by another version")
        theirs = saved[f.name] if f.name in saved else _default(f)
        if f.name == "out":
            if "out" in flags and Path(mine).resolve() != run_dir.resolve():
                raise ValueError(f"--out {mine} conflicts with --resume: the run is in {run_dir}")
            values["out"] = str(run_dir)
            continue
        if f.name in flags and mine != theirs:
            if isinstance(mine, bool):
                shown = flag if mine else "--no-" + flag[2:]
            else:
                shown = f"{flag} {' '.join(map(str, mine)) if isinstance(mine, list) else mine}"
            raise ValueError(
                f"{shown} conflicts with the resumed run ({cfg_path}: {f.name} = {theirs!r}); "
                "--resume continues a run as configured: drop the flag or start a new run"
            )
        values[f.name] = theirs
    values["resume"] = str(ckpt)
    args = Args(**values)
    if args.shield and args.rule == "crowd":
        _check_saved_crowd_design(cfg_path, record.get("design"), args)
    return args


def _check_saved_crowd_design(cfg_path: Path, record: Any, args: Args) -> None:
    """Refuse to resume a crowd-rule run whose recorded design (``config.json``'s ``design``)
    is no :class:`shields.CrowdDesign` record, or differs from the one this code solves for
    the run's env (the resumed segment would train behind another rule)."""
    from shields import crowd_design
    from shields.crowd import CrowdDesign

    if not isinstance(record, dict):
        raise art.ArtefactError(
            cfg_path, f"'design' must be the crowd rule's design record, got {record!r:.60}"
        )
    try:
        saved = CrowdDesign.from_dict(record)
    except (TypeError, ValueError) as exc:
        raise art.ArtefactError(cfg_path, f"'design' is no crowd design: {exc}") from None
    fresh = crowd_design(make_config(**env_options(args)))
    if saved != fresh:
        mine, theirs = fresh.to_dict(), saved.to_dict()
        diff = [k for k in mine if mine[k] != theirs[k]]
        raise art.ArtefactError(
            cfg_path,
            f"the run trained behind a crowd design that differs from the one this code "
            f"solves for its env (in {', '.join(diff)}; e.g. {diff[0]} = {theirs[diff[0]]!r:.60} "
            f"recorded, {mine[diff[0]]!r:.60} now): resume with the code that started the run, "
            "or start a new run",
        )


def _kind_words(kind: Any) -> str:
    """A field type in the words of an error message."""
    if kind is type(None):
        return "null"
    if typing.get_origin(kind) in (typing.Union, types.UnionType):
        return " or ".join(_kind_words(k) for k in typing.get_args(kind))
    if typing.get_origin(kind) is list:
        return f"a list of {_kind_words(typing.get_args(kind)[0]).removeprefix('an ')}s"
    return {bool: "true or false", int: "an integer", float: "a number", str: "a string"}[kind]


def _as_kind(value: Any, kind: Any) -> tuple[bool, Any]:
    """``(True, value as kind)`` if the JSON ``value`` is of the field type ``kind`` (an int
    for a float field becomes a float; a bool is never a number), else ``(False, None)``."""
    if kind is type(None):
        return value is None, None
    if typing.get_origin(kind) in (typing.Union, types.UnionType):
        for k in typing.get_args(kind):
            ok, v = _as_kind(value, k)
            if ok:
                return True, v
        return False, None
    if typing.get_origin(kind) is list:
        if not isinstance(value, list):
            return False, None
        items = [_as_kind(v, typing.get_args(kind)[0]) for v in value]
        return all(ok for ok, _ in items), [v for _, v in items]
    if kind is bool or kind is str:
        return isinstance(value, kind), value
    if isinstance(value, bool):
        return False, None
    if kind is int:
        return isinstance(value, int), value
    if kind is float and isinstance(value, (int, float)):
        try:
            return True, float(value)
        except OverflowError:  # a 400-digit integer
            return True, math.inf
    return False, None


def _checked_saved_args(cfg_path: Path, saved: dict[str, Any], ckpt: Path) -> dict[str, Any]:
    """The run's saved arguments, each of its field's type (refused otherwise, naming the
    file and the key) and, as a whole, within :func:`validate`'s ranges."""
    hints = typing.get_type_hints(Args)
    out: dict[str, Any] = {}
    for f in dataclasses.fields(Args):
        if f.name not in saved:
            continue
        ok, value = _as_kind(saved[f.name], hints[f.name])
        if not ok:
            shown = repr(saved[f.name])
            shown = shown if len(shown) <= 60 else shown[:57] + "..."
            raise art.ArtefactError(
                cfg_path, f"args.{f.name} must be {_kind_words(hints[f.name])}, got {shown}"
            )
        out[f.name] = value
    whole = {f.name: out.get(f.name, _default(f)) for f in dataclasses.fields(Args)}
    whole.update(resume=str(ckpt), overwrite=False)  # validate() skips --out's checks
    try:
        validate(Args(**whole))
    except ValueError as exc:
        raise art.ArtefactError(cfg_path, f"the run's saved args fail a check: {exc}") from None
    return out


#: numpy's seed range (``PPO(seed=)`` seeds numpy's global generator)
SEED_LIMIT = 2**32


def segment_seed(seed: int, start: int) -> int:
    """The seed of a run's segment from agent-step ``start``: ``(seed + start) mod 2^32``
    (the plain sum wherever it is in range), so every resumed segment can be seeded."""
    return (seed + start) % SEED_LIMIT


def validate(args: Args) -> None:
    for name in (
        "timesteps",
        "n_scenes",
        "max_cycles",
        "n_steps",
        "batch_size",
        "n_epochs",
        "checkpoint_every",
        "threads",
    ):
        if getattr(args, name) < 1:
            raise ValueError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    for name in ("learning_rate", "gamma", "gae_lambda", "clip_range"):
        v = getattr(args, name)
        if not (np.isfinite(v) and v > 0):
            raise ValueError(f"--{name.replace('_', '-')} must be > 0, got {v}")
    if args.time_limit is not None and not (math.isfinite(args.time_limit) and args.time_limit > 0):
        raise ValueError(f"--time-limit must be > 0 seconds, got {args.time_limit}")
    if not (math.isfinite(args.crosstalk) and args.crosstalk >= 0):
        raise ValueError(f"--crosstalk must be finite and >= 0, got {args.crosstalk}")
    check_rule(args.rule)
    if args.rule == "crowd" and not args.shield:
        raise ValueError("--rule crowd picks the shield's rule: give --shield too")
    if args.rule == "crowd" and args.crosstalk:
        raise ValueError(f"--crosstalk {args.crosstalk:g} is the law's design option; the crowd "
                         "rule has none: drop it with --rule crowd")  # fmt: skip
    if args.lagrangian and args.shield:
        raise ValueError("--lagrangian is the baseline with no filter: give --no-shield too")
    if not (math.isfinite(args.cost_limit) and args.cost_limit >= 0):
        raise ValueError(f"--cost-limit must be finite and >= 0, got {args.cost_limit}")
    if not (math.isfinite(args.lambda_lr) and args.lambda_lr > 0):
        raise ValueError(f"--lambda-lr must be finite and > 0, got {args.lambda_lr}")
    for name in ("gamma", "gae_lambda"):
        if getattr(args, name) > 1:
            raise ValueError(f"--{name.replace('_', '-')} must be <= 1, got {getattr(args, name)}")
    if not 0 <= args.seed < SEED_LIMIT:
        raise ValueError(f"--seed must be in [0, {SEED_LIMIT - 1}] (numpy's seed range), "
                         f"got {args.seed}")  # fmt: skip
    config = make_config(**env_options(args))  # the env options: n_agents, scenario, R, rewards
    arch = list(args.net_arch)
    if not arch or any(isinstance(h, bool) or not isinstance(h, int) or h < 1 for h in arch):
        raise ValueError(f"--net-arch must be one or more layer sizes >= 1, got {arch}")
    from train.policies import ObsLayout

    too_big = art.policy_size_problem(ObsLayout.of(config).size, config.n_dof, arch)
    if too_big is not None:
        raise ValueError(f"--net-arch {' '.join(map(str, arch))}: {too_big} (the limits a "
                         "policy.safetensors is loaded under, train.artefacts)")  # fmt: skip
    out = Path(args.out)
    if args.resume is not None:
        if args.overwrite:
            raise ValueError("--resume and --overwrite exclude each other")
        return
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} is a file, not a directory")
    if args.overwrite:
        for name in OUTPUTS:  # --overwrite deletes these: never through a link
            p = out / name
            if p.is_symlink() and (name in LINK_REFUSED or p.is_dir()):
                raise ValueError(
                    f"--overwrite: {p} is a symbolic link (to {os.readlink(p)}); train.ppo "
                    "does not delete through links: remove the link (or empty its target) "
                    "yourself, or choose another --out"
                )
    from train.rundir import LOCK_NAME  # a lock is no output (train() takes or refuses it)

    held = sorted(p.name for p in out.iterdir() if p.name != LOCK_NAME) if out.is_dir() else []
    if held and not args.overwrite:
        shown = ", ".join(held[:5]) + (", ..." if len(held) > 5 else "")
        raise ValueError(
            f"--out {out} is not empty ({shown}): pass --resume {out} to continue that run, "
            "--overwrite to replace it, or another --out"
        )


#: the Args fields added after the first release; their defaults are what earlier runs
#: implied, so a resumed run whose config.json lacks one gets the default
ADDED_FIELDS = ("n_agents", "scenario", "R", "reward_progress", "reward_success",
                "reward_collision", "reward_effort", "reward_time", "time_limit", "crosstalk",
                "obs_neighbours", "lagrangian", "cost_limit", "lambda_lr", "rule",
                "obstacles", "sensing")  # fmt: skip


def _default(f: dataclasses.Field) -> Any:
    return f.default if f.default is not dataclasses.MISSING else f.default_factory()


def env_options(args: Args) -> dict[str, Any]:
    """The env options of ``args`` (``colav_v0.parallel_env(**env_options(args))`` is the
    training env's scene): :meth:`train.env_args.EnvArgs.env_options`."""
    return args.env_options()


def _json_default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if dataclasses.is_dataclass(o):
        return {"type": type(o).__name__, **dataclasses.asdict(o)}
    return repr(o)


def make_env(args: Args, seed: int):
    """The training VecEnv: the batched core, optionally shielded (no normalisation yet)."""
    from stable_baselines3.common.vec_env import VecMonitor

    if not args.shield:
        from colav_env import make_vec_env

        venv = make_vec_env(args.n_scenes, seed=seed, **env_options(args))
    elif args.rule == "crowd":
        from shields import make_vec_env

        config = make_config(**env_options(args))
        venv = make_vec_env(args.n_scenes, rule="crowd", seed=seed, config=config)
    else:
        from shields import design_for, make_vec_env

        config = make_config(**env_options(args))
        design = design_for(config, crosstalk=args.crosstalk) if args.crosstalk else None
        venv = make_vec_env(args.n_scenes, design, seed=seed, config=config)
    return VecMonitor(venv, info_keywords=("success", "collision"))


def design_record(core) -> dict[str, Any] | None:
    """The JSON record of the design a core's shield runs: the law's
    :class:`shields.Design` or the crowd rule's :class:`shields.CrowdDesign`
    (``to_dict()``); ``None`` unshielded."""
    from shields import CrowdDesign, design_of

    owner = core.controller.owner
    if isinstance(owner, CrowdDesign):
        return owner.to_dict()
    design = design_of(core)
    return None if design is None else design.to_dict()


#: per-episode statistics gathered from the step infos: name -> how a step contributes
EPISODE_STATS = ("return", "length", "success", "collision", "violation", "cost",
                 "shield_active", "avoidance")  # fmt: skip
#: progress.csv columns, in order
COLUMNS = ("timesteps", "wall_s", "updates", "episodes", "ep_return", "ep_length",
           "success_rate", "collision_rate", "violation_rate", "cost", "shield_active",
           "avoidance", "fps", "lambda", "episode_cost")  # fmt: skip
#: progress.csv columns after :data:`COLUMNS`, written only by the runs that report them
EXTRA_COLUMNS = ("braking",)
#: the step infos whose per-episode means :class:`EpisodeStats` gathers, per shield rule
#: (the crowd rule has no avoidance term; it reports the fraction of substeps braking)
INFO_MEANS = {"law": ("shield_active", "avoidance"), "crowd": ("shield_active", "braking")}
WINDOW = 100


class EpisodeStats:
    """Per-scene running sums over the step infos; the finished episodes' statistics.

    Slots ``n_agents·b … n_agents·b + n_agents − 1`` are the agents of scene b (the VecEnv's
    layout; they end together), and an episode is a scene's. Per episode: ``return`` (the
    mean of its agents'), ``length`` (policy steps), ``success`` (the final info: every agent
    at its goal), ``collision`` (the final info of any agent), ``violation`` (1 if Ω was
    entered: any step with cost), ``cost`` (steps with some agent inside Ω), and the means
    over the steps and agents of the ``info_means`` infos (``shield_active`` and
    ``avoidance`` by default; an info a step lacks counts 0). :meth:`means` gives NaN for a
    statistic of :data:`EPISODE_STATS` not gathered.

    :param n_slots: the VecEnv's slots
    :param window: finished episodes kept for :meth:`means`
    :param n_agents: agents per scene (1: each slot its own episode)
    :param info_means: the infos averaged per episode (:data:`INFO_MEANS`)
    """

    def __init__(
        self,
        n_slots: int,
        window: int = WINDOW,
        *,
        n_agents: int = 1,
        info_means: tuple[str, ...] = INFO_MEANS["law"],
    ) -> None:
        if n_agents < 1 or n_slots % n_agents:
            raise ValueError(f"{n_slots} slots are not scenes of {n_agents} agents")
        self.n_agents = n_agents
        self.info_means = tuple(info_means)
        B = n_slots // n_agents
        self.sums = {k: np.zeros(B) for k in ("return", "cost", *self.info_means, "length")}
        self.recent: deque[dict[str, float]] = deque(maxlen=window)
        self.finished = 0

    def step(self, rewards: np.ndarray, dones: np.ndarray, infos: list) -> None:
        s, N = self.sums, self.n_agents

        def per_scene(key: str) -> np.ndarray:  # (B, N)
            return np.fromiter((i.get(key, 0.0) for i in infos), float, len(infos)).reshape(-1, N)

        s["return"] += np.asarray(rewards, dtype=float).reshape(-1, N).mean(axis=1)
        s["length"] += 1
        s["cost"] += per_scene("cost").max(axis=1)
        for k in self.info_means:
            s[k] += per_scene(k).mean(axis=1)
        for b in np.flatnonzero(np.asarray(dones).reshape(-1, N).any(axis=1)):
            agents, n = infos[N * b : N * b + N], s["length"][b]
            self.recent.append({
                "return": s["return"][b], "length": n,
                "success": float(agents[0].get("success", 0.0)),
                "collision": float(max(i.get("collision", 0.0) for i in agents)),
                "violation": float(s["cost"][b] > 0), "cost": s["cost"][b],
                **{k: s[k][b] / n for k in self.info_means},
            })  # fmt: skip
            for v in s.values():
                v[b] = 0.0
            self.finished += 1

    def means(self) -> dict[str, float]:
        """Means over the last ``window`` finished episodes (NaN before the first, and for a
        statistic not gathered): :data:`EPISODE_STATS`, then the other ``info_means``."""
        keys = EPISODE_STATS + tuple(k for k in self.info_means if k not in EPISODE_STATS)
        if not self.recent:
            return {k: math.nan for k in keys}
        return {k: float(np.mean([e[k] for e in self.recent])) if k in self.recent[0]
                else math.nan for k in keys}  # fmt: skip


def _rollout_plan(args: Args, n_slots: int, done: int) -> tuple[int, int]:
    """(agent-steps per rollout, agent-steps this run will reach in total)."""
    per = args.n_steps * n_slots
    todo = max(0, args.timesteps - done)
    return per, done + math.ceil(todo / per) * per


def train(args: Args) -> Path:
    """Train, checkpoint and save into ``args.out``; returns the policy path.

    The run holds ``out/.colav.lock`` (:class:`train.rundir.RunLock`) throughout: a second
    process on the same run is refused, so removing the stale temporaries of an interrupted
    checkpoint write can never delete a live run's."""
    from train.rundir import RunLock

    with RunLock.for_dir(args.out, prog="train.ppo"):
        return _train(args)


def _train(args: Args) -> Path:
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import VecNormalize

    torch.set_num_threads(args.threads)
    out = Path(args.out)
    ckpt = art.read_checkpoint(args.resume) if args.resume else None
    if ckpt is None and args.overwrite:
        for name in OUTPUTS:  # only what an earlier train.ppo wrote
            p = out / name
            if p.is_symlink():  # a link to a file (validate() refused directory links)
                p.unlink()
            elif p.is_dir():
                shutil.rmtree(p)
            elif p.exists():
                p.unlink()
    (out / "checkpoints").mkdir(parents=True, exist_ok=True)
    # a killed checkpoint write leaves its temporaries: remove them (only those)
    art.remove_stale_temporaries(out / "checkpoints", run_files=ATOMIC_OUTPUTS, run_dir=out)
    start = 0 if ckpt is None else ckpt.state["num_timesteps"]
    wall0 = 0.0 if ckpt is None else float(ckpt.state["wall_s"])
    seed = segment_seed(args.seed, start)
    from train.lagrangian import DualAscent, LagrangianReward

    inner = make_env(args, seed)
    dual = None
    if args.lagrangian:  # resumed: λ goes on from the run's last logged value
        kept = _kept_rows(out / "progress.csv", start) if ckpt is not None else []
        lam0 = float(kept[-1].get("lambda", 0.0)) if kept else 0.0
        lam0 = lam0 if math.isfinite(lam0) else 0.0
        inner = LagrangianReward(inner, cost_limit=args.cost_limit, lambda_lr=args.lambda_lr,
                                 lam=lam0)  # fmt: skip
        dual = DualAscent(inner)
    venv = VecNormalize(inner, norm_obs=True, norm_reward=True, gamma=args.gamma)
    model = PPO(
        "MlpPolicy",
        venv,
        n_steps=args.n_steps,
        batch_size=args.batch_size,
        n_epochs=args.n_epochs,
        learning_rate=args.learning_rate,
        gamma=args.gamma,
        gae_lambda=args.gae_lambda,
        clip_range=args.clip_range,
        ent_coef=args.ent_coef,
        policy_kwargs={"net_arch": list(args.net_arch)},
        tensorboard_log=str(out / "tb"),
        seed=seed,
        device="cpu",
        verbose=0,
    )
    rows: list[dict[str, float]] = []
    if ckpt is not None:
        _restore(model, venv, ckpt)
        rows = _kept_rows(out / "progress.csv", start)
    atomic_write_json(
        out / "config.json",
        {
            "args": dataclasses.asdict(args),
            "env": venv.get_attr("config")[0],
            "rule": args.rule if args.shield else None,
            "design": design_record(venv.get_attr("core")[0]),
            "ppo": {
                k: _json_default(v) if not isinstance(v, (int, float, str, type(None))) else v
                for k, v in _ppo_params(model).items()
            },
            "argv": sys.argv,
        },
        default=_json_default,
    )
    per_rollout, total = _rollout_plan(args, venv.num_envs, start)
    title = f"PPO {'shielded' if args.shield else 'unshielded'}"
    title += " (crowd rule)" if args.shield and args.rule == "crowd" else ""
    info_means = INFO_MEANS[args.rule if args.shield else "law"]
    title += ", Lagrangian" if args.lagrangian else ""
    print(
        f"train.ppo: {total - start:,} agent-steps ({math.ceil((total - start) / per_rollout)} "
        f"updates of {per_rollout:,}){f' from step {start:,}' if start else ''} to {total:,}; "
        f"--timesteps {args.timesteps:,}",
        flush=True,
    )

    class Progress(BaseCallback):
        """Episode statistics, one printed line and one progress.csv row per update,
        TensorBoard scalars, the progress bar and the checkpoints."""

        def _on_training_start(self) -> None:
            self.stats = EpisodeStats(venv.num_envs, n_agents=args.n_agents,
                                      info_means=info_means)  # fmt: skip
            self.ep0 = rows[-1]["episodes"] if rows else 0.0  # resumed: count on
            self.t0 = time.perf_counter()
            self.t_rollout = self.t0
            self.steps_rollout = self.steps_start = self.num_timesteps
            self.next_ckpt = (start // args.checkpoint_every + 1) * args.checkpoint_every
            self.stop = False  # --time-limit: end before the next rollout
            self.iter_start = self.wall()
            self.bar = None
            if args.progress_bar:
                from tqdm import tqdm

                self.bar = tqdm(total=total, initial=start, unit="agent-step", file=sys.stderr,
                                dynamic_ncols=True)  # fmt: skip

        def wall(self) -> float:
            return wall0 + time.perf_counter() - self.t0

        def _on_step(self) -> bool:
            self.stats.step(self.locals["rewards"], self.locals["dones"], self.locals["infos"])
            if self.bar is not None:
                self.bar.update(venv.num_envs)
            return not self.stop

        def _on_rollout_start(self) -> None:  # the previous update is done: checkpoint here
            if self.num_timesteps >= self.next_ckpt:
                self.checkpoint()
                self.next_ckpt = (self.num_timesteps // args.checkpoint_every + 1) * (
                    args.checkpoint_every
                )
            now = self.wall()
            last, self.iter_start = now - self.iter_start, now  # the previous rollout + update
            # The first rollout of this learn() has no previous one to predict from (``last``
            # is only the set-up gap): it always runs, so a run trains at least one update.
            first = self.num_timesteps == self.steps_start
            if args.time_limit is not None and not first and now + last > args.time_limit:
                self.stop = True  # the rollout's first step returns False: learn() ends

        def _on_rollout_end(self) -> None:
            now = time.perf_counter()
            fps = (self.num_timesteps - self.steps_rollout) / max(now - self.t_rollout, 1e-9)
            self.t_rollout, self.steps_rollout = now, self.num_timesteps
            m = self.stats.means()
            row = {
                "timesteps": float(self.num_timesteps),
                "wall_s": self.wall(),
                "updates": float(self.model._n_updates // args.n_epochs + 1),
                "episodes": self.ep0 + self.stats.finished,
                "ep_return": m["return"],
                "ep_length": m["length"],
                "success_rate": m["success"],
                "collision_rate": m["collision"],
                "violation_rate": m["violation"],
                "cost": m["cost"],
                "shield_active": m["shield_active"],
                "avoidance": m["avoidance"],
                "fps": fps,
            }
            for k in EXTRA_COLUMNS:  # the rule's own statistics (the crowd rule: braking)
                if k in info_means:
                    row[k] = m[k]
            if dual is not None:  # updated by DualAscent just before this callback
                row["lambda"] = dual.wrapper.lam
                ec = dual.wrapper.last_episode_cost
                row["episode_cost"] = math.nan if ec is None else ec
            rows.append(row)
            for k in ("success_rate", "collision_rate", "violation_rate", "cost",
                      "shield_active", "avoidance", "ep_length", "ep_return",
                      *(c for c in EXTRA_COLUMNS if c in row)):  # fmt: skip
                if math.isfinite(row[k]):
                    self.logger.record(f"colav/{k}", row[k])
            self.logger.record("colav/fps", fps)
            line = (
                f"update {int(row['updates']):4d}  steps {self.num_timesteps:>10,}  "
                f"success {_fmt(m['success'])}  collision {_fmt(m['collision'])}  "
                f"cost {_fmt(m['cost'])}  shield_active {_fmt(m['shield_active'])}  "
                f"fps {fps:8.0f}"
            )
            if self.bar is not None:
                self.bar.write(line, file=sys.stderr)
            else:
                print(line, flush=True)

        def _on_training_end(self) -> None:
            if self.bar is not None:
                self.bar.close()
            self.checkpoint()  # always one at the end, short runs included

        def checkpoint(self) -> None:
            art.save_checkpoint(out / "checkpoints", f"step_{self.num_timesteps}", self.model,
                                net_arch=list(args.net_arch), wall_s=self.wall())  # fmt: skip
            write_curves(out, rows, title=title)

    progress = Progress()
    model.learn(
        total_timesteps=total - start,
        callback=[progress] if dual is None else [dual, progress],
        progress_bar=False,
        reset_num_timesteps=ckpt is None,
        tb_log_name="ppo",
    )
    path = art.save_policy(out / art.POLICY_FILE, model.policy, net_arch=list(args.net_arch))
    art.save_normalizer(out / art.NORMALIZER_FILE, venv)
    if args.sb3_zip:
        save_sb3_zip(model, out)
    write_curves(out, rows, title=title)
    config = json.loads((out / "config.json").read_text())
    config["run"] = {
        # agent-steps the updates learned from (whole rollouts; a --time-limit stop drops
        # the one step of the rollout it cut short)
        "timesteps_trained": int(rows[-1]["timesteps"]) if rows else start,
        "updates": int(rows[-1]["updates"]) if rows else 0,
        "wall_s": progress.wall(),
        "stopped_early": bool(progress.stop),
        "time_limit": args.time_limit,
    }
    atomic_write_json(out / "config.json", config, default=_json_default)
    if progress.stop:
        print(f"train.ppo: --time-limit {args.time_limit:g} s reached after "
              f"{config['run']['timesteps_trained']:,} agent-steps", flush=True)  # fmt: skip
    return path


def _fmt(v: float) -> str:
    return "  -  " if not math.isfinite(v) else f"{v:5.3f}"


def _restore(model, venv, ckpt: art.Checkpoint) -> None:
    """Load a checkpoint's policy, optimizer, statistics and counters into a fresh model."""
    try:
        model.policy.load_state_dict(ckpt.policy, strict=True)
    except RuntimeError as exc:
        msg = " ".join(str(exc).split())[:300]
        raise art.ArtefactError(
            ckpt.path / art.POLICY_FILE, f"does not fit this run ({msg})"
        ) from None
    try:
        model.policy.optimizer.load_state_dict(ckpt.optimizer)
    except (ValueError, KeyError, RuntimeError) as exc:
        raise art.ArtefactError(
            ckpt.path / art.OPTIMIZER_FILE, f"does not fit this run's optimizer ({exc})"
        ) from None
    art.apply_normalizer(venv, ckpt.normalizer, path=ckpt.path / art.NORMALIZER_FILE)
    model.num_timesteps = ckpt.state["num_timesteps"]
    model._n_updates = ckpt.state["n_updates"]


def _kept_rows(csv_path: Path, upto: int) -> list[dict[str, float]]:
    """The run's progress rows up to agent-step ``upto`` (later rows belong to the branch
    being abandoned when an older checkpoint is resumed; they are dropped, with a note)."""
    if not csv_path.is_file():
        return []
    try:
        with csv_path.open() as fh:
            old = [{k: float(v) for k, v in r.items()} for r in csv.DictReader(fh)]
    except (ValueError, TypeError) as exc:
        raise art.ArtefactError(csv_path, f"unreadable ({exc})") from None
    kept = [r for r in old if r.get("timesteps", math.inf) <= upto]
    if len(kept) < len(old):
        print(f"note: dropping {len(old) - len(kept)} progress rows after step {upto} "
              f"from {csv_path} (resuming an older checkpoint)", file=sys.stderr)  # fmt: skip
    return kept


def _ppo_params(model) -> dict[str, Any]:
    keys = (
        "n_steps",
        "batch_size",
        "n_epochs",
        "learning_rate",
        "gamma",
        "gae_lambda",
        "ent_coef",
        "vf_coef",
        "max_grad_norm",
        "seed",
    )
    out = {k: getattr(model, k) for k in keys}
    out["clip_range"] = model.clip_range(1.0)
    out["policy_kwargs"] = model.policy_kwargs
    return out


def save_sb3_zip(model, directory: Path) -> Path:
    """``model.zip`` and ``vecnormalize.pkl`` for stable-baselines3 users, atomically. Both
    are pickles; colav itself never loads them unless told to (``--trust-pickle``)."""
    directory.mkdir(parents=True, exist_ok=True)
    path = atomic_write(directory / "model.zip", model.save, mode="wb")
    vn = model.get_vec_normalize_env()
    atomic_write(directory / "vecnormalize.pkl", lambda fh: pickle.dump(vn, fh), mode="wb")
    return path


def write_curves(out: Path, rows: list[dict[str, float]], *, title: str) -> None:
    """``progress.csv`` and ``learning_curves.png`` from the rows (all of the run's, resumed
    segments included); NaN before the first episode ends."""
    if not rows:
        return

    fields = list(COLUMNS) + [k for k in EXTRA_COLUMNS if any(k in r for r in rows)]

    def write(fh) -> None:
        w = csv.DictWriter(fh, fieldnames=fields, restval="nan", extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)

    atomic_write(out / "progress.csv", write)

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.array([r["timesteps"] for r in rows])
    col = lambda k: np.array([r.get(k, math.nan) for r in rows])  # noqa: E731
    fig, axes = plt.subplots(1, 3, figsize=(14, 3.6))
    axes[0].plot(t, col("ep_return"), marker="." if len(t) < 20 else None)
    axes[0].set(xlabel="agent-steps", ylabel="mean episode return", title=title)
    rates = (("success_rate", "success"), ("collision_rate", "collision"),
             ("violation_rate", "Ω violation"), ("shield_active", "shield active"))  # fmt: skip
    rates += tuple((k, k) for k in EXTRA_COLUMNS if k in fields)  # the crowd rule: braking
    for k, label in rates:
        axes[1].plot(t, col(k), label=label, marker="." if len(t) < 20 else None)
    axes[1].set(xlabel="agent-steps", ylabel=f"rate (last {WINDOW} episodes)", ylim=(-0.02, 1.02))
    axes[1].legend(fontsize=8)
    axes[2].plot(t, col("cost"), marker="." if len(t) < 20 else None)
    axes[2].set(xlabel="agent-steps", ylabel="Ω cost per episode [steps]")
    fig.tight_layout()
    atomic_savefig(fig, out / "learning_curves.png")


def kept_line(out: Path, signame: str) -> str:
    """The one line ``train.ppo`` prints when a signal stops it: the last checkpoint kept
    (``checkpoints/latest.json``) and the command that resumes from it."""
    stopped = f"train.ppo: {signame or 'interrupted'}: stopped"
    try:
        ckpt = art.latest_checkpoint(out / "checkpoints")
        state = art.read_checkpoint(ckpt).state
    except art.ArtefactError:
        return (f"{stopped} before its first checkpoint: nothing to resume from; start again "
                f"with --out {out} --overwrite")  # fmt: skip
    steps = state["num_timesteps"]
    return (f"{stopped}; kept the last checkpoint {ckpt} (agent-step {steps:,}); continue "
            f"with: python -m train.ppo --resume {out}")  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    from train.cli import Interrupts

    args = None
    with Interrupts() as stop:  # SIGTERM raised as KeyboardInterrupt, like SIGINT
        try:
            args = parse_args(argv)
            t0 = time.perf_counter()
            path = train(args)
        except ValueError as exc:
            print(f"train.ppo: {exc}", file=sys.stderr)
            return 2
        except KeyboardInterrupt:
            if args is None:  # while parsing: nothing started
                print(f"train.ppo: {stop.name or 'interrupted'} before the run started",
                      file=sys.stderr)  # fmt: skip
            else:
                print(kept_line(Path(args.out), stop.name), file=sys.stderr)
            return stop.exit_code()
    print(f"saved {path} after {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
