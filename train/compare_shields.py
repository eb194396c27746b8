"""Safety layers head to head under the same bounded sensing errors: no shield, the paper's
avoidance law, the three CBF-QP filters and a PPO-Lagrangian policy with no filter.

    python -m train.compare_shields --episodes 1000 --seed 10000 --json OUT/compare.json \\
        --md OUT/compare.md --figures OUT/figures [--model ppo=PATH ...] [--lagrangian PATH]

Rows: shield ∈ {none, avoidance, cbf, cbf_privileged, cbf_robust} × sensing ∈ {exact,
paper (Sec. V: delay + noise + bias), adversary (``TangentAdversary`` at the paper's full
Δ = 1.5 m)} × policy ∈ {goal, aggressive, every ``--model``}, plus the ``--lagrangian``
policy unshielded. Every row runs the same episodes (episode e seeded ``seed + e``) on the
batched core (:func:`train.evaluate.run_episodes`) and reports:

- collisions (≤ r*) and Ω violations (≤ r, the avoidance design's r for that sensing, the
  same Ω for every shield) with exact Clopper–Pearson 95% intervals, the success rate and the
  time to goal, the minimum-distance statistics;
- ``intervention``: the mean over substeps of ‖u − (u^o − k q̇)‖/μ̄_i, how far the layer moved
  the control from the env's own (0 for no shield);
- ``infeasible``: the share of substeps a CBF's fallback ran (its constraints and the input
  bound had no common point); ``outside_barrier`` (JSON only): the share of substeps a CBF
  started outside its safe set (some h_ij < 0 on its measurement);
- ``hypotheses_hold``: for the avoidance law, whether Theorem 4.1's hypotheses hold for the
  row (its design covers the row's sensing and hold, every agent shielded);
- ``us_per_agent_substep``: the whole step's cost per agent-substep with the layer (the
  median of :data:`TIMING_REPEATS` timings), and ``filter_us``, what the layer adds to the
  unfiltered env's step: the median of paired differences, every layer and the unfiltered
  env timed in turn within each repeat in one process (:func:`step_costs`), so a change of
  machine load hits all alike. ``filter_us_range`` holds the paired differences' min and
  max; a cost is *resolved* only when every paired difference is above 0 (a sign test: by
  chance, with no cost, 1 in 2^repeats). Otherwise ``filter_us`` is ``None`` and the table
  says "not resolved" with the range: never a negative cost.

Figures: Ω violations and success against the sensing-error scale (0.5–3 × Δ, paper
sensing, goal policy) per shield, and one trajectory panel per shield on the paper's
head-on swap (its Sec. V sensing, goal policy).

Every input is checked before the first episode: each ``--model``/``--lagrangian`` path
exists, loads (format, metadata, tensors) and acts on this env's observations, the output
paths are usable and the env (the :class:`train.env_args.EnvArgs` flags: ``--n-agents``,
``--scenario``, ``--R``, ...) has an avoidance design under every sensing; a bad one exits 2
with one line. The JSON is written at the start and again as each row (and sweep point, and
figure) finishes, atomically, with ``"partial": true`` and the ``"missing"`` parts until the
run is complete (``--md`` alike, with a PARTIAL line). SIGINT (Ctrl-C) and SIGTERM stop the
run like ``train.evaluate``: the finished rows stay written, one line on stderr, exit status
128 + the signal (130, 143). While it runs the JSON is locked (``JSON.lock``,
:mod:`train.rundir`): a second comparison into the same file is refused.
"""

from __future__ import annotations

import dataclasses
import math
import os
import sys
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from colav_env import make_config
from colav_env.atomic import atomic_savefig, atomic_write_text
from colav_env.config import EnvConfig
from colav_env.controller import Controller
from colav_env.core import BatchedCore
from colav_env.sensing import Exact, TangentAdversary
from shields.cbf import VARIANTS, cbf_controller
from shields.shield import checked_controller, design_for, hypothesis_problems
from train import evaluate as ev
from train.cli import Interrupts, dataclass_parser, parse_into
from train.env_args import EnvArgs
from train.rundir import PartialRecord, RunLock

__all__ = ["SHIELDS", "SENSINGS", "Args", "compare", "main", "controller_for", "sensing_config",
           "row_plan", "Comparison"]  # fmt: skip

PROG = "train.compare_shields"
#: the built-in policies of every row set (``--model`` names must differ from these)
POLICIES = ("goal", "aggressive")
#: the policy name of the ``--lagrangian`` rows
LAGRANGIAN = "ppo_lagrangian"

SHIELDS = ("none", "avoidance", *VARIANTS)
SENSINGS = ("exact", "paper", "adversary")
#: the controller infos averaged per episode (when the layer reports them); a layer without
#: one gets 0 for the first two (no shield moves nothing, the law has no fallback) and
#: ``None`` for ``outside_barrier`` (a CBF's share of substeps with some h_ij < 0)
MEANS = ("intervention", "infeasible", "outside_barrier")
_ZERO_IF_ABSENT = ("intervention", "infeasible")


def sensing_config(base: EnvConfig, sensing: str) -> EnvConfig:
    """``base`` with the named sensing: ``exact``, ``paper`` (the default Sec. V models) or
    ``adversary`` (a tangent adversary at Δ = 1.5 m, the paper's Δ, for every agent)."""
    if sensing == "paper":
        return base
    if sensing == "exact":
        return make_config(base, sensing=Exact())
    if sensing == "adversary":
        return make_config(base, sensing=TangentAdversary(1.5))
    raise ValueError(f"unknown sensing {sensing!r}; choose one of {SENSINGS}")


def controller_for(shield: str, config: EnvConfig, design_config: EnvConfig | None = None):
    """(controller or ``None``, whether Theorem 4.1's hypotheses hold or ``None``) of a
    shield for ``config``; the avoidance law's design is solved for ``design_config``
    (default ``config``: a stress run keeps the design of the unstressed sensing)."""
    if shield == "none":
        return None, None
    if shield == "avoidance":
        d = design_for(design_config or config)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # recorded as hypotheses_hold instead
            _, ctl = checked_controller(config, d, strict=False)
        return ctl, not hypothesis_problems(config, d)
    if shield in VARIANTS:
        return cbf_controller(config, variant=shield), None
    raise ValueError(f"unknown shield {shield!r}; choose one of {SHIELDS}")


#: timings per layer in :func:`step_costs` (7: a resolved cost has p = 2^-7 by chance)
TIMING_REPEATS = 7


def _step_timer(config: EnvConfig, controller: Controller | None, scenes: int, steps: int):
    """A function that times ``steps`` steps of a core behind ``controller`` (goal policy),
    in microseconds per agent-substep; the core is compiled and warmed before it returns."""
    core = BatchedCore(config, scenes, controller)
    core.seed(list(range(scenes)))
    core.reset_scenes(range(scenes))
    pol = ev.load_policy("goal", config, 0)
    core.step(pol(core.observations()))  # compile / load outside the timing
    per = steps * scenes * config.n_agents * config.substeps

    def timed() -> float:
        t0 = time.perf_counter()
        for _ in range(steps):
            core.step(pol(core.observations()))
        return (time.perf_counter() - t0) * 1e6 / per

    return timed


def paired_costs(times: dict[str, Sequence[float]], base: str = "none") -> dict[str, dict]:
    """Per layer: ``us`` the median timing, ``filter_us`` the median of its paired
    differences to ``base`` (repeat by repeat), or ``None`` unless every difference is above
    0, and ``filter_us_range`` their min and max. ``base`` itself gets no filter cost."""
    ref = np.asarray(times[base], float)
    out = {}
    for name, ts in times.items():
        ts = np.asarray(ts, float)
        row = {"us": float(np.median(ts)), "filter_us": None, "filter_us_range": None}
        if name != base:
            diff = ts - ref
            row["filter_us_range"] = [float(diff.min()), float(diff.max())]
            row["filter_us"] = float(np.median(diff)) if diff.min() > 0 else None
        out[name] = row
    return out


def step_costs(config: EnvConfig, controllers: dict[str, Controller | None], *,
               scenes: int = 256, steps: int = 40,
               repeats: int = TIMING_REPEATS) -> dict[str, dict]:  # fmt: skip
    """Time the whole step behind each of ``controllers`` (``"none"``: None, the unfiltered
    env, must be one): ``repeats`` rounds, each timing every layer once in a rotated order,
    then :func:`paired_costs`. All in this process, every core compiled beforehand."""
    if "none" not in controllers:
        raise ValueError(f"step_costs needs the unfiltered env 'none', got {list(controllers)}")
    timers = {k: _step_timer(config, c, scenes, steps) for k, c in controllers.items()}
    names = list(timers)
    times: dict[str, list[float]] = {k: [] for k in names}
    for r in range(repeats):
        for k in names[r % len(names) :] + names[: r % len(names)]:
            times[k].append(timers[k]())
    return paired_costs(times)


def _row(res: ev.EpisodeResults, *, r: float, r_star: float) -> dict[str, Any]:
    out = ev.summarize(res, r=r, r_star=r_star)
    for key in MEANS:
        vals = res.extra.get(key)
        if vals is not None:
            out[key] = float(np.mean(vals))
        else:
            out[key] = 0.0 if key in _ZERO_IF_ABSENT else None
    return out


def compare(
    *,
    episodes: int,
    seed: int,
    models: dict[str, str] | None = None,
    lagrangian: str | None = None,
    shields: Sequence[str] = SHIELDS,
    sensings: Sequence[str] = SENSINGS,
    policies: Sequence[str] = POLICIES,
    trust_pickle: bool = False,
    n_scenes: int = 256,
    on_row: Callable[[dict[str, Any]], None] | None = None,
    **env_kwargs: Any,
) -> list[dict[str, Any]]:
    """Every row of the comparison (module docstring), in the order of :func:`row_plan`.

    :param on_row: called with each row as soon as it is finished (to save it); its timing
        fields are ``None`` until every row of its sensing is done, then
        :func:`step_costs` fills them in place (its kernels compiled by the rows by then)
    """
    base = make_config(**env_kwargs)
    pols = dict.fromkeys(policies) | dict(models or {})
    rows = []
    for sensing in sensings:
        config = sensing_config(base, sensing)
        r = design_for(config).r  # Ω of this sensing: the same for every shield
        built = {shield: controller_for(shield, config) for shield in shields}
        first = len(rows)
        for shield in shields:
            ctl, hyp = built[shield]
            for pname, spec in pols.items():
                pol = ev.load_policy(spec or pname, config, seed, trust_pickle=trust_pickle)
                res, _ = ev.run_episodes(config, pol, episodes=episodes, seed=seed,
                                         shield=False, controller=ctl, r=r,
                                         info_means=MEANS, n_scenes=n_scenes)  # fmt: skip
                rows.append(_labelled(res, shield, sensing, pname, hyp, r, config))
                if on_row is not None:
                    on_row(rows[-1])
        if lagrangian:
            pol = ev.load_policy(lagrangian, config, seed, trust_pickle=trust_pickle)
            res, _ = ev.run_episodes(config, pol, episodes=episodes, seed=seed, shield=False,
                                     r=r, info_means=MEANS, n_scenes=n_scenes)  # fmt: skip
            rows.append(_labelled(res, "none", sensing, LAGRANGIAN, None, r, config))
            if on_row is not None:
                on_row(rows[-1])
        cost = step_costs(config, {"none": None} | {k: c for k, (c, _) in built.items()})
        for row in rows[first:]:
            c = cost[row["shield"]]
            row.update(us_per_agent_substep=c["us"], filter_us=c["filter_us"],
                       filter_us_range=c["filter_us_range"])  # fmt: skip
    return rows


def row_key(shield: str, sensing: str, policy: str) -> str:
    """A row's name in the plan and in the JSON's ``missing``: ``shield/sensing/policy``."""
    return f"{shield}/{sensing}/{policy}"


def row_plan(
    *,
    shields: Sequence[str] = SHIELDS,
    sensings: Sequence[str] = SENSINGS,
    policies: Sequence[str] = POLICIES,
    lagrangian: bool = False,
) -> list[str]:
    """The rows :func:`compare` makes, in its order (``policies``: the built-ins, then the
    ``--model`` names)."""
    keys = []
    for sensing in sensings:
        keys += [row_key(sh, sensing, p) for sh in shields for p in policies]
        if lagrangian:
            keys.append(row_key("none", sensing, LAGRANGIAN))
    return keys


def _labelled(res, shield, sensing, policy, hyp, r, config) -> dict[str, Any]:
    row = {"shield": shield, "sensing": sensing, "policy": policy, "hypotheses_hold": hyp}
    row |= _row(res, r=r, r_star=config.r_star)
    # timed once every row of the sensing is done (compare)
    row |= {"us_per_agent_substep": None, "filter_us": None, "filter_us_range": None}
    return row


def _cost_cell(w: dict[str, Any]) -> str:
    """The step cost and the filter's as the table prints them ("not timed yet" while the
    sensing's rows are still running)."""
    if w["us_per_agent_substep"] is None:
        return "not timed yet"
    return f"{w['us_per_agent_substep']:.3f} ({_filter_cell(w)})"


def _filter_cell(w: dict[str, Any]) -> str:
    """The filter cost as the table prints it: resolved, not resolved, or none (no layer)."""
    lo_hi = w.get("filter_us_range")
    if lo_hi is None:
        return "–"
    if w["filter_us"] is None:
        return f"not resolved [{lo_hi[0]:+.3f}, {lo_hi[1]:+.3f}]"
    return f"+{w['filter_us']:.3f} [{lo_hi[0]:+.3f}, {lo_hi[1]:+.3f}]"


# ---------------------------------------------------------------------- tables, figures
def _ci(k: int, ci: Sequence[float]) -> str:
    return f"{k} [{100 * ci[0]:.2f}, {100 * ci[1]:.2f}]%"


def markdown(rows: list[dict[str, Any]]) -> str:
    """The comparison as a markdown table (counts with their 95% intervals)."""
    head = ("| shield | sensing | policy | episodes | collisions [95% CI] | Ω violations [95% CI] "
            "| success | time to goal [s] | intervention | infeasible | min distance [m] "
            "| µs/agent-substep (filter) |")  # fmt: skip
    lines = [head, "|" + "---|" * 12]
    for w in rows:
        ttg = w["time_to_goal"]["mean"]
        hyp = "" if w["hypotheses_hold"] is None else (" ✓" if w["hypotheses_hold"] else " ✗")
        lines.append(
            f"| {w['shield']}{hyp} | {w['sensing']} | {w['policy']} | {w['episodes']} "
            f"| {_ci(w['collisions'], w['collision_rate_ci95'])} "
            f"| {_ci(w['violations'], w['violation_rate_ci95'])} "
            f"| {100 * w['success_rate']:.1f}% | {'–' if ttg is None else f'{ttg:.2f}'} "
            f"| {w['intervention']:.3f} | {100 * w['infeasible']:.2f}% "
            f"| {w['min_distance']['min']:.2f} (q05 {w['min_distance']['q05']:.2f}) "
            f"| {_cost_cell(w)} |"
        )
    lines.append("")
    lines.append("✓/✗: Theorem 4.1's hypotheses hold / fail for the avoidance row.")
    lines.append(
        f"µs/agent-substep: the median of {TIMING_REPEATS} timings of the whole step in this "
        "run; in brackets what the layer adds to the unfiltered env's step, the median of "
        "paired differences (every layer timed in turn within each repeat) [their min, max], "
        "'not resolved' unless every paired difference is above 0."
    )
    radii = {w["sensing"]: w["r"] for w in rows}
    lines.append(
        "Ω is the avoidance design's for each sensing, the same for every shield: "
        + ", ".join(f"r = {r:.3f} m ({s})" for s, r in radii.items())
        + f"; collisions are within r* = {rows[0]['r_star']:g} m."
        if rows
        else ""
    )
    return "\n".join(lines) + "\n"


def error_sweep(*, episodes: int, seed: int, scales: Sequence[float], shields: Sequence[str],
                on_point: Callable[[str, float, dict[str, Any]], None] | None = None,
                **env_kwargs: Any) -> dict[str, list[tuple[float, dict[str, Any]]]]:  # fmt: skip
    """Each shield at every sensing-error scale (paper sensing, goal policy), with Ω and the
    avoidance design of the unscaled sensing. A shield that cannot be built at a scale
    (``cbf_robust``'s D_s + Δ_i reaching R_i) gets ``{"not_applicable": why}`` there.

    :param on_point: called as ``on_point(shield, scale, entry)`` as each point finishes
    """
    base = make_config(**env_kwargs)
    r = design_for(base).r
    out: dict[str, list[tuple[float, dict[str, Any]]]] = {s: [] for s in shields}
    for scale in scales:
        config = ev.stress_config(base, scale)
        for shield in shields:
            try:
                ctl, _ = controller_for(shield, config, design_config=base)
            except ValueError as exc:
                out[shield].append((scale, {"not_applicable": str(exc)}))
            else:
                pol = ev.load_policy("goal", config, seed)
                res, _ = ev.run_episodes(config, pol, episodes=episodes, seed=seed,
                                         shield=False, controller=ctl, r=r,
                                         info_means=MEANS)  # fmt: skip
                out[shield].append((scale, _row(res, r=r, r_star=config.r_star)))
            if on_point is not None:
                on_point(shield, scale, out[shield][-1][1])
    return out


def sweep_key(shield: str, scale: float) -> str:
    """A sweep point's name in the JSON's ``missing``."""
    return f"sweep {shield} x{scale:g}"


#: the panels of the error-scale figure: Ω violations and success
SWEEP_PANELS = (("violation_rate", "Ω violation (≤ r)"), ("success_rate", "success"))


def figure_head_on(path: Path, shields: Sequence[str], *, seed: int, **env_kwargs: Any) -> None:
    """One panel per shield: the paper's head-on swap (Sec. V starts and sensing: delay,
    noise and bias), goal policy, with Ω of the avoidance design for that sensing."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from train.figures import plot_trajectories

    env_kwargs = {"scenario": "paper", "terminate_on_success": False} | env_kwargs
    config = make_config(**env_kwargs)
    d = design_for(config)
    fig, axes = plt.subplots(1, len(shields), figsize=(3.6 * len(shields), 4.2), squeeze=False)
    handles = []
    for ax, shield in zip(axes[0], shields, strict=True):
        ctl, _ = controller_for(shield, config)
        pol = ev.load_policy("goal", config, seed)
        res, _ = ev.run_episodes(config, pol, episodes=1, seed=seed, shield=False,
                                 controller=ctl, r=d.r, record=1, n_scenes=1)  # fmt: skip
        handles = plot_trajectories(ax, res.trajectories[0], goals=res.goals[0], r=d.r,
                                    dt=config.dt, legend=False)  # fmt: skip
        entered = " (enters Ω)" if res.min_distance[0] <= d.r else ""
        ax.set_title(f"{shield}: min {res.min_distance[0]:.2f} m{entered}", fontsize=9)
    fig.legend(handles=handles, loc="lower center", ncol=4, fontsize=8)
    fig.suptitle("the paper's head-on swap, its sensing (delay + noise + bias), goal policy")
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    atomic_savefig(fig, path)


# ---------------------------------------------------------------------- CLI
@dataclass(frozen=True)
class Args(EnvArgs):
    """Command-line arguments of ``python -m train.compare_shields`` (the env's from
    :class:`train.env_args.EnvArgs`: every row, the sweep and, but for N and the scenario,
    the head-on panels run that env)."""

    episodes: int = 1000
    """episodes per row"""
    seed: int = 10_000
    """episode e of every row is seeded seed + e"""
    json: str = "results/compare_shields.json"
    """where the rows go (JSON)"""
    md: str | None = None
    """also write the markdown table here"""
    figures: str | None = None
    """also draw the error-scale sweep and the head-on panels (the paper's two-agent swap:
    N = 2 only) into this directory"""
    model: tuple[str, ...] = ()
    """trained policies as NAME=PATH (a train.ppo run directory or its policy.safetensors; an
    SB3 .zip needs --trust-pickle)"""
    lagrangian: str | None = None
    """a PPO-Lagrangian policy (train.ppo --lagrangian) run unshielded under every sensing"""
    sweep_episodes: int = 200
    """episodes per point of the error-scale sweep (with --figures)"""
    sweep_scales: tuple[float, ...] = (0.5, 1.0, 1.5, 2.0, 3.0)
    """sensing-error scales of the sweep, relative to the designed Δ"""
    trust_pickle: bool = False
    """allow loading pickled (SB3 .zip) models, which can run code"""

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("episodes", "sweep_episodes", "max_cycles"):
            if getattr(self, name) < 1:
                raise ValueError(
                    f"--{name.replace('_', '-')} must be >= 1, got {getattr(self, name)}"
                )
        if not self.sweep_scales or not all(math.isfinite(x) and x >= 0
                                            for x in self.sweep_scales):  # fmt: skip
            raise ValueError(f"--sweep-scales must be finite and >= 0, got {self.sweep_scales}")
        if self.figures is not None and self.n_agents != 2:
            raise ValueError(f"--figures draws the paper's head-on swap of two agents beside the "
                             f"sweep; with --n-agents {self.n_agents} drop --figures")  # fmt: skip
        names: list[str] = []
        for spec in self.model:
            if "=" not in spec or not spec.split("=", 1)[0] or not spec.split("=", 1)[1]:
                raise ValueError(f"--model takes NAME=PATH, got {spec!r}")
            names.append(spec.split("=", 1)[0])
        taken = (*POLICIES, *((LAGRANGIAN,) if self.lagrangian else ()))
        for name in names:
            if name in taken or names.count(name) > 1:
                raise ValueError(
                    f"--model {name}=...: the name {name!r} is taken ("
                    f"{'by a built-in row' if name in taken else 'by another --model'}); "
                    f"names must be unique and differ from {', '.join(taken)}"
                )


def _check_policy(flag: str, spec: str, config: EnvConfig, seed: int, trust_pickle: bool):
    """Load a ``--model``/``--lagrangian`` policy and act once on this env's observations,
    before any episode runs: a ``ValueError`` naming ``flag`` (e.g. ``--model ppo=PATH``)."""
    if spec not in ("random", "goal", "aggressive") and not os.path.lexists(spec):
        raise ValueError(f"{flag}: no such file or directory")
    try:
        pol = ev.load_policy(spec, config, seed, trust_pickle=trust_pickle)
    except ValueError as exc:  # the loader's own messages name the file and the problem
        said = str(exc)
        for prefix in (f"--policy {spec}: ", f"--policy {spec!r}: "):
            said = said.removeprefix(prefix)
        raise ValueError(f"{flag}: {said}") from None
    core = BatchedCore(config, 1)
    core.seed([seed])
    core.reset_scenes([0])
    obs = core.observations()
    try:
        act = np.asarray(pol(obs), dtype=float)
    except (ValueError, RuntimeError) as exc:  # numpy / torch: another observation size
        said = " ".join(str(exc).split())[:200]
        raise ValueError(
            f"{flag}: does not act on this env's observations ({obs.shape[-1]} entries per "
            f"agent at N = {config.n_agents}): {said}"
        ) from None
    want = (1, config.n_agents, config.n_dof)
    if act.shape != want or not np.isfinite(act).all():
        raise ValueError(f"{flag}: gave actions of shape {act.shape} (finite: "
                         f"{bool(np.isfinite(act).all())}) for observations of "
                         f"{config.n_agents} agents; want {want}, finite")  # fmt: skip


def check_inputs(args: Args) -> dict[str, str]:
    """Every input path and its format, and the output paths, before anything runs; the
    models as ``{name: path}``. A ``ValueError`` names the flag and the path."""
    for flag, value, want_dir in (("--json", args.json, False), ("--md", args.md, False),
                                  ("--figures", args.figures, True)):  # fmt: skip
        if value is None:
            continue
        path = Path(value)
        if want_dir and path.exists() and not path.is_dir():
            raise ValueError(f"{flag} {value}: a file, not a directory")
        if not want_dir and path.is_dir():
            raise ValueError(f"{flag} {value}: a directory, not a file")
        if not want_dir and path.parent.exists() and not path.parent.is_dir():
            raise ValueError(f"{flag} {value}: {path.parent} is a file, not a directory")
    config = make_config(**args.env_options())
    models = dict(spec.split("=", 1) for spec in args.model)
    for name, path in models.items():
        _check_policy(f"--model {name}={path}", path, config, args.seed, args.trust_pickle)
    if args.lagrangian is not None:
        _check_policy(f"--lagrangian {args.lagrangian}", args.lagrangian, config, args.seed,
                      args.trust_pickle)  # fmt: skip
    return models


class Comparison:
    """One run of the CLI: the inputs checked on construction (``ValueError``), then
    :meth:`run` writes the record as its parts finish (``shields``, ``sensings``: a subset of
    the rows, for tests). A signal (``KeyboardInterrupt``
    under :class:`train.cli.Interrupts`) propagates out of :meth:`run` with the finished parts
    written and the record marked partial; :meth:`status` says how far it got.
    """

    def __init__(self, args: Args, *, shields: Sequence[str] = SHIELDS,
                 sensings: Sequence[str] = SENSINGS) -> None:  # fmt: skip
        self.args = args
        self.shields, self.sensings = tuple(shields), tuple(sensings)
        self.models = check_inputs(args)
        base = make_config(**args.env_options())
        for sensing in self.sensings:  # each sensing's rows count Ω of its avoidance design
            try:
                design_for(sensing_config(base, sensing))
            except ValueError as exc:  # shields.InfeasibleDesignError
                raise ValueError(f"no avoidance design for this env under the {sensing} "
                                 f"sensing (its rows' Ω): {exc}") from None  # fmt: skip
        plan = row_plan(shields=shields, sensings=sensings, policies=(*POLICIES, *self.models),
                        lagrangian=bool(args.lagrangian))  # fmt: skip
        if args.figures:
            plan += [sweep_key(sh, x) for x in args.sweep_scales for sh in shields]
            plan += [f"figure {name}" for name in FIGURES]
        self.record = PartialRecord(Path(args.json), plan, rows=[], episodes=args.episodes,
                                    seed=args.seed, args=dataclasses.asdict(args))  # fmt: skip
        self.started = False

    def status(self) -> str:
        """How far the run got, for the line a signal prints."""
        if not self.started:
            return "nothing written"
        rows = len(self.record.fields["rows"])
        total = sum(1 for p in self.record.plan if "/" in p)
        return (f"{rows} of {total} rows written to {self.record.path}, marked partial "
                f"(its 'missing' lists the {len(self.record.missing)} parts not done)")  # fmt: skip

    def _write_md(self) -> None:
        if self.args.md:
            table = markdown(self.record.fields["rows"])
            if self.record.partial:
                table += (f"\nPARTIAL: {len(self.record.missing)} parts missing "
                          f"({', '.join(self.record.missing[:6])}"
                          f"{', ...' if len(self.record.missing) > 6 else ''}).\n")  # fmt: skip
            atomic_write_text(Path(self.args.md), table)

    def run(self) -> dict[str, Any]:
        """Run every part, writing the record (and ``--md``) as each finishes; returns it."""
        args, rec = self.args, self.record
        t0 = time.perf_counter()
        with RunLock.for_file(args.json, prog=PROG, flag="--json"):
            rec.write()  # from now on the file says this run is under way
            self.started = True
            self._write_md()
            rows: list[dict[str, Any]] = rec.fields["rows"]

            def on_row(row: dict[str, Any]) -> None:
                rows.append(row)
                rec.done(row_key(row["shield"], row["sensing"], row["policy"]),
                         wall_s=time.perf_counter() - t0)  # fmt: skip
                self._write_md()

            compare(episodes=args.episodes, seed=args.seed, models=self.models,
                    lagrangian=args.lagrangian, trust_pickle=args.trust_pickle,
                    on_row=on_row, shields=self.shields, sensings=self.sensings,
                    **args.env_options())  # fmt: skip
            if args.figures:
                fig_dir = Path(args.figures)
                fig_dir.mkdir(parents=True, exist_ok=True)
                sweep: dict[str, list[list[Any]]] = {}

                def on_point(shield: str, scale: float, entry: dict[str, Any]) -> None:
                    sweep.setdefault(shield, []).append([scale, entry])
                    rec.done(sweep_key(shield, scale), sweep=sweep)

                points = error_sweep(episodes=args.sweep_episodes, seed=args.seed,
                                     scales=args.sweep_scales, shields=self.shields,
                                     on_point=on_point, **args.env_options())  # fmt: skip
                ev.figure_error_sweep(fig_dir / FIGURES[0], points, SWEEP_PANELS,
                                      title="goal policy, the paper's sensing with every "
                                      "error scaled")  # fmt: skip
                rec.done(f"figure {FIGURES[0]}")
                figure_head_on(
                    fig_dir / FIGURES[1], self.shields, seed=args.seed, **head_on_options(args)
                )
                rec.done(f"figure {FIGURES[1]}")
            rec.write(wall_s=time.perf_counter() - t0)
            self._write_md()
        return {**rec.fields, "partial": rec.partial, "missing": rec.missing}


def head_on_options(args: Args) -> dict[str, Any]:
    """The env options of the head-on panels: the run's, but for N and the scenario (the
    panels are the paper's two-agent swap, :func:`figure_head_on`)."""
    return {k: v for k, v in args.env_options().items() if k not in ("n_agents", "scenario")}


#: the figures of ``--figures``, in the order they are drawn
FIGURES = ("compare_error_sweep.png", "compare_head_on.png")


def main(argv: list[str] | None = None) -> int:
    p = dataclass_parser(Args, prog=f"python -m {PROG}", description=__doc__)
    args = parse_into(Args, p, argv)
    job = None
    with Interrupts() as stop:
        try:
            job = Comparison(args)
            out = job.run()
        except ValueError as exc:
            print(f"{PROG}: {exc}", file=sys.stderr)
            return 2
        except KeyboardInterrupt:
            done = job.status() if job is not None else "nothing written"
            print(f"{PROG}: {stop.name or 'interrupted'}: PARTIAL, {done}", file=sys.stderr)
            return stop.exit_code()
    print(markdown(out["rows"]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
