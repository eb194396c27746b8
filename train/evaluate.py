"""Evaluate a policy on colav, shielded or not: collision rate with exact intervals.

    python -m train.evaluate --policy aggressive --shield --episodes 1000 --json out.json
    python -m train.evaluate --policy runs/shielded --no-shield --episodes 1000
    python -m train.evaluate --policy goal --error-scale 2.0 --shield   # outside the theorem

Episode e runs the scene ``colav_v0.parallel_env(...).reset(seed=seed + e)`` would give, so
results do not depend on how many scenes run in parallel (``--n-scenes``).

    python -m train.evaluate --policy runs/n4 --n-agents 8 --scenario circle --max-cycles 600

Outputs (``--json``, ``--csv``, ``--md``): the summary (episodes, collisions = episodes in
which some pair entered the antitarget region ‖q_i − q_j‖ ≤ r*, violations = episodes in
which some pair entered Ω ‖q_i − q_j‖ ≤ r, success, each with an exact Clopper–Pearson 95%
interval; minimum-distance statistics; time to goal; shield intervention rate; mean return;
the configuration), the per-episode CSV and a markdown table.

Certified episodes: an episode is *fully certified* when the run meets Theorem 4.1's
hypotheses, every agent is shielded, the N-agent certificate held for every agent at every
substep (the shield's ``certified`` info = 1 at every step) and no measurement exceeded its
declared bound. The summary counts them (``certified_episodes``, ``certified_share`` with
its interval) and reports collisions, Ω violations and successes separately for them
(``certified``) and for the rest (``uncertified``); only the certified ones carry the
theorem's claim. For two agents the certificate always holds, so a shielded run inside the
hypotheses is certified wherever the bounds held.

The crowd rule (``--rule crowd``; ``docs/crowds.md``, :class:`shields.CrowdShield`) is the other
shield: its design is :func:`shields.crowd_design` for the env, its guaranteed radius r_g is
the radius "violations" count (shielded or not, so the rows compare), and an episode is fully
certified when the rule's hypotheses hold for the env and design (every agent runs it, the
design covers the env's hold, μ_i, k_i, R_i, Δ_i and r*), its own ``certified`` info was 1
at every step and no measurement exceeded its bound. ``--crosstalk`` is the law's only.

    python -m train.evaluate --policy goal --rule crowd --n-agents 16 --scenario circle \
        --R 7 --max-cycles 800
"""

from __future__ import annotations

import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from colav_env.atomic import atomic_write_json, atomic_write_text
from colav_env.config import EnvConfig, make_config
from train.env_args import EnvArgs
from train.policy_loading import (
    POLICY_FORMATS,
    SafePolicy,
    TrainedPolicy,
    check_policy_fits,
    load_policy,
    one_torch_thread,
    policy_files,
)
from train.ray_cluster import RayArgs
from train.reports import (
    SWEEP_PANELS,
    VIOLATIONS,
    certificate_table,
    figure_error_sweep,
    figure_min_distance,
    figure_trajectories,
    markdown_table,
    record_video,
    write_csv,
)
from train.runner import (
    PER_EPISODE,
    EpisodeResults,
    check_rule_options,
    crowd_hypothesis_problems,
    design_options,
    run_episodes,
    stress_config,
)
from train.stats import certificate_split, clopper_pearson, guarantee_status, summarize

__all__ = [
    "clopper_pearson",
    "load_policy",
    "run_episodes",
    "summarize",
    "evaluate",
    "stress_config",
    "markdown_table",
    "main",
    # re-exported from train.policy_loading, train.runner, train.stats, train.reports
    "POLICY_FORMATS",
    "SafePolicy",
    "TrainedPolicy",
    "check_policy_fits",
    "one_torch_thread",
    "policy_files",
    "PER_EPISODE",
    "EpisodeResults",
    "check_rule_options",
    "crowd_hypothesis_problems",
    "certificate_split",
    "guarantee_status",
    "SWEEP_PANELS",
    "VIOLATIONS",
    "certificate_table",
    "figure_error_sweep",
    "figure_min_distance",
    "figure_trajectories",
    "record_video",
    "write_csv",
]


def evaluate(
    *,
    policy: str = "goal",
    shield: bool = True,
    episodes: int = 1000,
    seed: int = 10_000,
    n_scenes: int = 256,
    error_scale: float = 1.0,
    shielded: Sequence[str] | None = None,
    record: int = 0,
    progress: bool = False,
    allow_partial: bool = False,
    trust_pickle: bool = False,
    crosstalk: float = 0.0,
    rule: str = "law",
    **env_kwargs: Any,
) -> tuple[dict[str, Any], EpisodeResults]:
    """Evaluate one configuration; returns ``(summary, per-episode results)``.

    The shield's design is always solved for the env at ``error_scale = 1``; other scales
    stress it with errors the design did not allow for (outside Theorem 4.1 when > 1).

    :param crosstalk: the share ρ of μ̄_i the design must tolerate from other neighbours
        while one is in conflict (``shields.design(crosstalk=)``, ``docs/n_agents.md``); an
        unshielded run counts Ω violations against that design's r too. The law's only
    :param rule: the shield: ``"law"`` (the paper's eqs. 2-5) or ``"crowd"`` (the crowd rule,
        ``docs/crowds.md``, designed by :func:`shields.crowd_design`); with ``"crowd"`` the
        radius violations count is its r_g, shielded or not
    :param env_kwargs: the env options (``n_agents``, ``scenario``, ``max_cycles``, ``R``, ...)
    """
    if "unshielded_agent" in env_kwargs:
        raise TypeError(
            "evaluate(unshielded_agent=...) is now shielded=: the names of the agents that "
            "apply the law, e.g. shielded=('agent_1',) leaves agent_0 unshielded"
        )
    if not (math.isfinite(error_scale) and error_scale >= 0):
        raise ValueError(f"error_scale must be finite and >= 0, got {error_scale}")
    check_rule_options(rule, crosstalk)
    base = make_config(**env_kwargs)
    design = None
    if shield and rule == "crowd":
        from shields.crowd import crowd_design

        design = crowd_design(base)
        r = design.r_g
    elif shield:
        from shields.shield import design_for

        design = design_for(base, **design_options(crosstalk))
        r = design.r
    else:
        r = _reference_r(base, crosstalk, rule=rule)
    config = stress_config(base, error_scale)
    pol = load_policy(policy, config, seed, trust_pickle=trust_pickle)
    res, used = run_episodes(
        config,
        pol,
        episodes=episodes,
        seed=seed,
        shield=shield,
        design=design,
        shielded=shielded,
        n_scenes=n_scenes,
        record=record,
        r=r,
        progress=progress,
        allow_partial=allow_partial,
        rule=rule,
    )
    summary = summarize(res, r=r, r_star=config.r_star)
    summary["guarantee"] = guarantee_status(config, used, shielded)
    summary["partial"] = res.partial
    summary["seeds"] = [int(res.seed[0]), int(res.seed[-1])]
    summary["config"] = {
        "policy": policy,
        "shield": shield,
        "seed": seed,
        "error_scale": error_scale,
        "crosstalk": crosstalk,
        "rule": rule,
        "shielded": None if shielded is None else list(shielded),
        "delta_designed": list(base.delta),
        "delta_actual": list(config.delta),
        "env_options": {k: repr(v) for k, v in env_kwargs.items()},
        "design": None if used is None else used.to_dict(),
    }
    return summary, res


def _reference_r(config: EnvConfig, crosstalk: float = 0.0, *, rule: str = "law") -> float:
    """Ω radius reported for unshielded runs: the r of the design the shield would use (the
    crowd rule's r_g with ``rule="crowd"``), so shielded and unshielded violations count the
    same region."""
    if rule == "crowd":
        from shields.crowd import crowd_design

        try:
            return crowd_design(config).r_g
        except ValueError:  # no feasible design for this env: report against config.r
            return config.r
    options = design_options(crosstalk)
    try:
        from shields.shield import design_for

        return design_for(config, **options).r
    except ValueError:  # no feasible design for this env: report against config.r
        return config.r


# ---------------------------------------------------------------------- CLI
def run_label(
    policy: str,
    *,
    shield: bool,
    error_scale: float = 1.0,
    shielded: Sequence[str] | None = None,
    scenario: str = "random",
    max_cycles: int = 300,
    seed: int = 10_000,
    default_seed: int = 10_000,
    n_agents: int = 2,
    R: float | None = None,
    crosstalk: float = 0.0,
    rule: str = "law",
    obstacles: str | None = None,
) -> str:
    """A run's name, carrying every option that changes the run (defaults left out)."""
    parts = [policy, "shielded" if shield else "unshielded"]
    if rule != "law":  # unshielded, the rule still sets the radius violations count
        parts.append(f"({rule} rule)" if shield else f"(r_g of the {rule} rule)")
    every = {f"agent_{i}" for i in range(n_agents)}
    if shield and shielded is not None and set(shielded) != every:
        parts.append(f"(shielded: {', '.join(shielded) or 'none'})")
    if n_agents != 2:
        parts.append(f"N = {n_agents}")
    if error_scale != 1.0:
        parts.append(f"errors {error_scale:g}×Δ")
    if scenario != "random":
        parts.append(f"scenario {scenario}")
    if max_cycles != 300:
        parts.append(f"max_cycles {max_cycles}")
    if seed != default_seed:
        parts.append(f"seed {seed}")
    if R is not None:
        parts.append(f"R {R:g} m")
    if shield and crosstalk:
        parts.append(f"crosstalk {crosstalk:g}")
    if obstacles is not None:
        parts.append(f"obstacles {obstacles}")
    return " ".join(parts)


@dataclass(frozen=True)
class Args(RayArgs, EnvArgs):
    """Command-line arguments of ``python -m train.evaluate`` (each field is a ``--flag``; the
    env's from :class:`train.env_args.EnvArgs`)."""

    policy: str = "goal"
    """random, goal, aggressive, a train.ppo run directory (policy.safetensors; its
    config.json supplies --R, --obs-neighbours and --crosstalk when they are not given), or a
    train.torchrl_mappo run directory (actor.safetensors + actor.json, which supplies --R and
    --obs-neighbours likewise);
    see --trust-pickle for SB3 .zip and RLlib checkpoints"""
    trust_pickle: bool = False
    """allow pickled policies (an SB3 .zip with vecnormalize.pkl, an RLlib checkpoint):
    loading them runs any code they hold, so only for files from a trusted source"""
    shield: bool = True
    """evaluate behind the avoidance shield"""
    episodes: int = 1000
    """number of episodes"""
    seed: int = 10_000
    """episode e uses seed + e"""
    n_scenes: int = 256
    """episodes run in parallel"""
    crosstalk: float = 0.0
    """the crosstalk share rho the shield's design must tolerate (shields.design(crosstalk=),
    docs/n_agents.md); 0: the default minimax design. The law's only: refused with --rule
    crowd"""
    rule: str = "law"
    """the shield's rule: law (the paper's eqs. 2-5) or crowd (the crowd rule for any N,
    docs/crowds.md); with crowd, violations count entries into its r_g (shield on or off) and
    the certified split uses its certificate"""
    error_scale: float = 1.0
    """multiply every sensing error (design kept for scale 1)"""
    shielded: tuple[str, ...] | None = None
    """the agents that apply the avoidance law (None: all of them); ``--shielded agent_1`` leaves
    agent_0 without it (Remark 4.2)"""
    json: Path | None = None
    """write the summary JSON here"""
    csv: Path | None = None
    """write per-episode results here"""
    md: Path | None = None
    """write a markdown table here"""
    figures: Path | None = None
    """directory for the figures"""
    video: Path | None = None
    """record the first episode as an mp4 here"""
    progress: bool = field(default=True, metadata={"aliases": ("progress_bar",)})
    """show a progress bar (also --progress-bar / --no-progress-bar, train.ppo's name)"""


#: the flags a run's record (train.ppo's config.json, train.torchrl_mappo's actor.json)
#: supplies when the command line leaves them out:
#: they decide whether its policy fits the env (obs_neighbours) and whether a design exists
#: for the env it was trained in (R, crosstalk)
RUN_FLAGS = ("R", "obs_neighbours", "crosstalk")


def run_record(policy: str) -> tuple[Path, str] | None:
    """The file of a run directory that records its flags, and the key holding them: a
    train.ppo run's ``config.json`` (``args``) or a train.torchrl_mappo run's ``actor.json``
    (``env_args``); ``None`` for anything else."""
    for name, key in (("config.json", "args"), ("actor.json", "env_args")):
        if (Path(policy) / name).is_file():
            return Path(policy) / name, key
    return None


def with_run_flags(a: Args, given: set[str]) -> tuple[Args, dict[str, Any]]:
    """``a`` with :data:`RUN_FLAGS` not in ``given`` taken from the run directory
    ``a.policy``'s record (:func:`run_record`: a train.ppo ``config.json`` or a
    train.torchrl_mappo ``actor.json``) where the run's value is not the default, and those
    taken. A policy that is not such a directory changes nothing; an unreadable record is
    refused (``ValueError`` naming the file)."""
    import dataclasses
    import json

    found = run_record(a.policy)
    if found is None:
        return a, {}
    record, key = found
    try:
        saved = json.loads(record.read_text())[key]
        if not isinstance(saved, dict):
            raise TypeError(f"{key!r} is a {type(saved).__name__}")
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ValueError(f"{record}: not a run record with {key!r} ({exc!r})") from exc
    defaults = Args()
    wanted = [k for k in RUN_FLAGS if k not in given and saved.get(k) is not None
              and saved[k] != getattr(defaults, k)]  # fmt: skip
    if a.rule != "law":  # the crosstalk share is the law's design option only
        wanted = [k for k in wanted if k != "crosstalk"]
    taken = {k: saved[k] for k in wanted}
    return dataclasses.replace(a, **taken), taken


def main(argv: list[str] | None = None) -> int:
    from train.cli import Interrupts, dataclass_parser, given_fields, parse_into
    from train.ray_cluster import Evaluation, maybe_ray

    p = dataclass_parser(Args, prog="python -m train.evaluate", description=__doc__)
    a = parse_into(Args, p, argv)
    try:
        a, taken = with_run_flags(a, given_fields(p, argv))
    except ValueError as exc:
        print(f"train.evaluate: {exc}", file=sys.stderr)
        return 2
    if taken:
        flags = " ".join(f"--{k.replace('_', '-')} {v}" for k, v in taken.items())
        print(f"train.evaluate: from {run_record(a.policy)[0]}: {flags}", flush=True)

    def work():
        if a.episodes < 1 or a.n_scenes < 1:
            raise ValueError("--episodes and --n-scenes must be >= 1")
        check_rule_options(a.rule, a.crosstalk)
        return maybe_ray(
            Evaluation.of(sys.modules[__name__]),  # this module's functions, run on Ray
            a.ray,  # None: the plain local evaluate(), no Ray at all
            chunks=a.ray_chunks,
            policy=a.policy,
            shield=a.shield,
            episodes=a.episodes,
            seed=a.seed,
            n_scenes=a.n_scenes,
            error_scale=a.error_scale,
            shielded=a.shielded,
            record=6 if a.figures else 0,
            progress=a.progress,
            allow_partial=True,  # SIGINT/SIGTERM: keep the finished episodes
            trust_pickle=a.trust_pickle,
            crosstalk=a.crosstalk,
            rule=a.rule,
            **a.env_options(),
        )

    with Interrupts() as stop:
        out, code = stop.run("train.evaluate", work)
        if code is not None:
            return code
        summary, res = out
        # a second signal while writing cannot leave a half-written file: each is atomic
        name = run_label(a.policy, shield=a.shield, error_scale=a.error_scale,
                         shielded=a.shielded, scenario=a.scenario,
                         max_cycles=a.max_cycles, seed=a.seed, n_agents=a.n_agents,
                         R=a.R, crosstalk=a.crosstalk, rule=a.rule,
                         obstacles=a.obstacles)  # fmt: skip
        if summary["partial"]:
            lo, hi = summary["seeds"]
            print(f"train.evaluate: {stop.name or 'interrupted'}: PARTIAL, {summary['episodes']} "
                  f"of {a.episodes} episodes (seeds {lo}…{hi})", file=sys.stderr)  # fmt: skip
            name += " (partial)"
        violations = VIOLATIONS[a.rule]
        table = markdown_table({name: summary}, violations=violations)
        if a.shield:  # which episodes the theorem's claim covers, and what the rest did
            table += "\n" + certificate_table({name: summary}, violations=violations)
        print(table, end="")
        if a.json:
            atomic_write_json(a.json, summary)
        if a.csv:
            write_csv(a.csv, res)
        if a.md:
            atomic_write_text(a.md, table)
        if a.figures:
            figure_min_distance(
                a.figures / "min_distance.png",
                {name: res.min_distance},
                r=summary["r"],
                r_star=summary["r_star"],
            )
            design = summary["config"]["design"]
            figure_trajectories(a.figures / "trajectories.png", res, r=summary["r"], title=name,
                                r_bar=None if design is None else design.get("r_bar"),
                                dt=make_config(max_cycles=a.max_cycles).dt,
                                obstacles=make_config(**a.env_options()).all_obstacles)  # fmt: skip
        if a.video:
            video = record_video(a.video, policy=a.policy, shield=a.shield, seed=a.seed,
                                 error_scale=a.error_scale, shielded=a.shielded,
                                 trust_pickle=a.trust_pickle, crosstalk=a.crosstalk,
                                 rule=a.rule, **a.env_options())  # fmt: skip
            print(f"wrote {video.path} ({video.frames} frames, {video.steps} steps)")
    return stop.exit_code() if summary["partial"] else 0


if __name__ == "__main__":
    raise SystemExit(main())
