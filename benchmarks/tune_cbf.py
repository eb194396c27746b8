"""Tune the CBF-QP baseline (``shields.cbf``) by the protocol of docs/baselines.md §8.

Where: the default env's random scenario (the paper's μ, k, R, hold 5 ms), every agent on the
goal-seeking policy (``train.evaluate.load_policy("goal")``), episodes on the batched core
(``train.evaluate.run_episodes``, episode e seeded seed + e), each setting under the paper's
sensing and under exact sensing (``train.compare_shields.sensing_config``).

- **Stage 1.** Every setting of a variant's grid — γ × (D_s − r*) × α/μ̄_i × velocity τ
  (no τ for ``cbf_privileged``), and the "edge" γ values at the smallest D_s − r* and
  α = μ̄_i (``cbf_robust``: 30, 100) — on ``--stage1-episodes`` episodes from
  ``--stage1-seed``.
- **Rule** (:func:`selection_key`): fewest collisions (true distance ≤ r* at any instant)
  under the paper's and exact sensing together, then the highest success rate under the
  paper's sensing, then under exact sensing, then the shortest mean time to goal under the
  paper's sensing. Ties keep the grid's order.
- **Stage 2.** The ``--finalists`` best of stage 1 again on ``--stage2-episodes`` fresh
  episodes from ``--stage2-seed`` (disjoint from stage 1's), both sensings; the same rule
  picks the variant's value.

The defaults are the documented grid and budgets (1194 settings × 2 × 500 episodes, then
3 × 8 × 2 × 2000: hours on one core); a run prints, per variant, the best stage-1 rows, the
stage-2 rows and the chosen setting beside ``shields.cbf``'s shipped defaults. Ω violations
(distance ≤ r of the paper sensing's avoidance design, ``shields.design_for``) and the
fallback's share of substeps are reported, not ranked on.

    python benchmarks/tune_cbf.py [--variants cbf cbf_privileged cbf_robust] [--json OUT]
    python benchmarks/tune_cbf.py --variants cbf_privileged --cbf-privileged-gammas 0.03 1 \\
        --cbf-privileged-margins 1 --alphas 1 --stage1-episodes 20 --stage2-episodes 20
"""

from __future__ import annotations

import argparse
import itertools
import math
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from colav_env import make_config  # noqa: E402
from colav_env.atomic import atomic_write_json  # noqa: E402
from colav_env.config import EnvConfig  # noqa: E402
from shields import design_for  # noqa: E402
from shields.cbf import (  # noqa: E402
    DEFAULT_D_MARGIN,
    DEFAULT_GAMMA,
    DEFAULT_VELOCITY_TAU,
    VARIANTS,
    cbf_controller,
)
from train import evaluate as ev  # noqa: E402
from train.compare_shields import sensing_config  # noqa: E402

#: the sensings every setting runs under; the rule counts collisions under both
SENSINGS = ("paper", "exact")
_GAMMAS = (0.001, 0.003, 0.01, 0.03, 0.1, 0.3, 1.0, 3.0, 10.0)
_MARGINS = (0.0, 0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 2.0, 2.5)
#: docs/baselines.md §8's grid per variant: γ [s/m²], D_s − r* [m] and velocity τ [s]
GRID: dict[str, dict[str, tuple[float, ...]]] = {
    "cbf": {"gammas": _GAMMAS, "margins": _MARGINS, "taus": (0.0, 0.02, 0.05, 0.1, 0.2)},
    "cbf_privileged": {"gammas": _GAMMAS, "margins": _MARGINS},
    "cbf_robust": {
        "gammas": _GAMMAS,
        "margins": (0.0, 0.25, 0.5, 1.0),
        "taus": (0.0, 0.05, 0.2),
        # the first sweep's best sat at the edge (γ = 10, D_s = r*, α = μ̄_i): extended there
        "edge_gammas": (30.0, 100.0),
    },
}
_WHAT = {
    "gammas": "γ [s/m²]",
    "margins": "D_s − r* [m]",
    "taus": "velocity τ [s]",
    "edge_gammas": "γ [s/m²] run only at the smallest D_s − r* and α = μ̄_i (every τ)",
}
#: α_i as multiples of μ̄_i (each agent's authority on w)
ALPHAS = (0.5, 1.0)
#: the controller infos averaged per episode (shares of agent-substeps), reported only
MEANS = ("infeasible", "outside_barrier")


# ---------------------------------------------------------------------- grid and runs
def settings(variant: str, gammas: Sequence[float], margins: Sequence[float],
             alphas: Sequence[float], taus: Sequence[float] | None = None,
             edge_gammas: Sequence[float] = ()) -> list[dict]:  # fmt: skip
    """The grid's settings in order: the product γ × margin × τ × α (γ outermost), then each
    of ``edge_gammas`` at the smallest margin and α = 1 (every τ). ``tau`` is ``None`` for
    ``cbf_privileged``, which reads the true velocities."""
    tau_values: Sequence[float | None] = (None,) if variant == "cbf_privileged" else taus or ()
    cells = itertools.chain(
        itertools.product(gammas, margins, tau_values, alphas),
        itertools.product(edge_gammas, [min(margins)], tau_values, [1.0]),
    )
    return [
        {"variant": variant, "gamma": float(g), "margin": float(m), "tau": t, "alpha": float(a)}
        for g, m, t, a in cells
    ]


def default_grid(variant: str) -> list[dict]:
    """``variant``'s documented grid (:data:`GRID`, :data:`ALPHAS`): the script's default."""
    g = GRID[variant]
    return settings(variant, g["gammas"], g["margins"], ALPHAS, g.get("taus"),
                    g.get("edge_gammas", ()))  # fmt: skip


def controller(config: EnvConfig, s: dict):
    """The CBF filter of setting ``s`` for ``config`` (``shields.cbf.cbf_controller``)."""
    mu_bar = np.array([a.mu_bar for a in config.agents])
    return cbf_controller(config, variant=s["variant"], gamma=s["gamma"],
                          D_s=config.r_star + s["margin"], alpha=tuple(s["alpha"] * mu_bar),
                          velocity_tau=s["tau"])  # fmt: skip


def measure(config: EnvConfig, s: dict, *, episodes: int, seed: int, r: float) -> dict:
    """What the rule and the tables read of setting ``s`` under ``config``'s sensing."""
    policy = ev.load_policy("goal", config, seed)
    res, _ = ev.run_episodes(config, policy, episodes=episodes, seed=seed, shield=False,
                             controller=controller(config, s), r=r, info_means=MEANS)  # fmt: skip
    w = ev.summarize(res, r=r, r_star=config.r_star)
    out = {
        "episodes": w["episodes"],
        "collisions": w["collisions"],
        "violations": w["violations"],
        "success": w["success_rate"],
        "time_to_goal": w["time_to_goal"]["mean"],
        "min_distance_q05": w["min_distance"]["q05"],
    }
    for key in MEANS:
        out[key] = float(np.mean(res.extra[key])) if key in res.extra else None
    return out


def run_stage(grid: Sequence[dict], configs: dict[str, EnvConfig], *, episodes: int, seed: int,
              r: float, label: str, log: Callable[[str], None]) -> list[dict]:  # fmt: skip
    """Every setting of ``grid`` under every sensing of ``configs``: one row per setting."""
    rows = []
    for j, s in enumerate(grid):
        t0 = time.perf_counter()
        row = dict(s)
        for name, config in configs.items():
            row[name] = measure(config, s, episodes=episodes, seed=seed, r=r)
        rows.append(row)
        log(f"[{label} {j + 1}/{len(grid)}] {describe(s)}: collisions "
            + " / ".join(str(row[n]["collisions"]) for n in configs)
            + f", {time.perf_counter() - t0:.1f} s")  # fmt: skip
    return rows


# ---------------------------------------------------------------------- the rule
def selection_key(row: dict) -> tuple:
    """The rule's order (smaller is better): collisions under the paper's and exact sensing
    together, then success under the paper's sensing, then under exact sensing, then the
    paper's mean time to goal (no success: last)."""
    ttg = row["paper"]["time_to_goal"]
    return (
        sum(row[name]["collisions"] for name in SENSINGS),
        -row["paper"]["success"],
        -row["exact"]["success"],
        math.inf if ttg is None else ttg,
    )


def rank(rows: Sequence[dict]) -> list[dict]:
    """``rows`` best first by :func:`selection_key` (a stable sort: ties keep their order)."""
    return sorted(rows, key=selection_key)


def setting_of(row: dict) -> dict:
    """The setting (variant, γ, margin, τ, α) a row was measured with."""
    return {k: row[k] for k in ("variant", "gamma", "margin", "tau", "alpha")}


def shipped(variant: str) -> dict:
    """``shields.cbf``'s default setting of ``variant``, in a row's terms."""
    return {"variant": variant, "gamma": DEFAULT_GAMMA[variant],
            "margin": DEFAULT_D_MARGIN[variant], "tau": DEFAULT_VELOCITY_TAU.get(variant),
            "alpha": 1.0}  # fmt: skip


# ---------------------------------------------------------------------- printing
def describe(s: dict) -> str:
    tau = "" if s["tau"] is None else f", τ = {s['tau']:g} s"
    return (f"γ = {s['gamma']:g} s/m², D_s = r* + {s['margin']:g} m, "
            f"α = {s['alpha']:g}·μ̄_i{tau}")  # fmt: skip


def _num(x: float | None, fmt: str) -> str:
    return "–" if x is None else format(x, fmt)


def table(rows: Sequence[dict]) -> str:
    """``rows`` as a text table (paper / exact sensing side by side)."""
    head = (f"{'γ [s/m²]':>9} {'D_s−r*':>6} {'α/μ̄':>5} {'τ [s]':>6} | {'collisions':>11} "
            f"| {'success':>13} | {'time to goal [s]':>16} | {'Ω viol.':>11} "
            f"| {'fallback':>8} | {'q05 dist':>8}")  # fmt: skip
    lines = [head, f"{'':9} {'[m]':>6} {'':5} {'':6} | {'paper/exact':>11} | "
             f"{'paper/exact':>13} | {'paper/exact':>16} | {'paper/exact':>11} | "
             f"{'paper':>8} | {'paper [m]':>8}", "-" * len(head)]  # fmt: skip
    for w in rows:
        p, e = w["paper"], w["exact"]
        lines.append(
            f"{w['gamma']:>9g} {w['margin']:>6g} {w['alpha']:>5g} {_num(w['tau'], 'g'):>6} "
            f"| {p['collisions']:>5}/{e['collisions']:<5} "
            f"| {p['success']:>6.3f}/{e['success']:<6.3f} "
            f"| {_num(p['time_to_goal'], '.3f'):>8}/{_num(e['time_to_goal'], '.3f'):<7} "
            f"| {p['violations']:>5}/{e['violations']:<5} "
            f"| {_num(None if p['infeasible'] is None else 100 * p['infeasible'], '.3f'):>7}% "
            f"| {p['min_distance_q05']:>8.2f}"
        )
    return "\n".join(lines)


# ---------------------------------------------------------------------- CLI
def _flag(variant: str, key: str) -> str:
    return f"--{variant}-{key}".replace("_", "-")


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="benchmarks/tune_cbf.py",
        description=__doc__.split("\n")[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("--variants", nargs="+", choices=VARIANTS, default=list(VARIANTS),
                   help="the variants to tune")  # fmt: skip
    for variant, grid in GRID.items():
        for key in ("gammas", "margins", "taus", "edge_gammas"):
            if key == "taus" and variant == "cbf_privileged":
                continue
            p.add_argument(_flag(variant, key), nargs="*" if key == "edge_gammas" else "+",
                           type=float, default=list(grid.get(key, ())), metavar="X",
                           help=f"{variant}'s {_WHAT[key]}")  # fmt: skip
    p.add_argument("--alphas", nargs="+", type=float, default=list(ALPHAS), metavar="X",
                   help="α_i as multiples of μ̄_i (every variant)")  # fmt: skip
    p.add_argument("--stage1-episodes", type=int, default=500, help="episodes per setting")
    p.add_argument("--stage1-seed", type=int, default=1000, help="stage 1's first episode seed")
    p.add_argument("--stage2-episodes", type=int, default=2000, help="episodes per finalist")
    fresh = "stage 2's first seed (its seeds must be fresh: none of stage 1's)"
    p.add_argument("--stage2-seed", type=int, default=10_000, help=fresh)
    p.add_argument("--finalists", type=int, default=8, help="stage 1's best, run again")
    p.add_argument("--show", type=int, default=10, help="stage-1 rows printed (0: all)")
    p.add_argument("--json", metavar="OUT", help="write the protocol, every row and the choices")
    return p


def main(argv: list[str] | None = None) -> int:
    p = parser()
    a = p.parse_args(argv)
    for name in ("stage1_episodes", "stage2_episodes", "finalists"):
        if getattr(a, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(a, name)}")
    s1 = range(a.stage1_seed, a.stage1_seed + a.stage1_episodes)
    s2 = range(a.stage2_seed, a.stage2_seed + a.stage2_episodes)
    if s1.start < s2.stop and s2.start < s1.stop:
        p.error(f"stage 2's seeds {s2.start}–{s2.stop - 1} overlap stage 1's "
                f"{s1.start}–{s1.stop - 1}: stage 2 must run fresh episodes")  # fmt: skip
    base = make_config(scenario="random")
    configs = {name: sensing_config(base, name) for name in SENSINGS}
    r = design_for(base).r  # Ω of the paper's sensing, for every row (reported only)
    grids = {}
    for v in a.variants:
        vals = {key: getattr(a, _flag(v, key)[2:].replace("-", "_"), None) for key in _WHAT}
        grids[v] = settings(v, vals["gammas"], vals["margins"], a.alphas, vals["taus"],
                            vals["edge_gammas"])  # fmt: skip
        for s in grids[v]:  # a bad value fails here, not hours into the run
            try:
                controller(base, s)
            except ValueError as exc:
                p.error(f"{v}, {describe(s)}: {exc}")
    where = {"sensings": SENSINGS, "scenario": base.scenario, "policy": "goal", "r": r,
             "r_star": base.r_star}  # fmt: skip
    out: dict[str, Any] = {"protocol": vars(a) | where, "variants": {}}

    def save() -> None:
        if a.json:
            Path(a.json).parent.mkdir(parents=True, exist_ok=True)
            atomic_write_json(Path(a.json), out)

    def log(msg: str) -> None:
        print(msg, file=sys.stderr, flush=True)

    chosen = {}
    for v in a.variants:
        res: dict[str, Any] = {"settings": len(grids[v])}
        out["variants"][v] = res
        res["stage1"] = run_stage(grids[v], configs, episodes=a.stage1_episodes,
                                  seed=a.stage1_seed, r=r, label=f"{v} stage 1",
                                  log=log)  # fmt: skip
        save()  # stage 1 is kept if stage 2 fails
        best = rank(res["stage1"])
        finalists = [setting_of(w) for w in best[: a.finalists]]
        res["stage2"] = run_stage(finalists, configs, episodes=a.stage2_episodes,
                                  seed=a.stage2_seed, r=r, label=f"{v} stage 2",
                                  log=log)  # fmt: skip
        pick = rank(res["stage2"])[0]
        res["chosen"] = setting_of(pick)
        res["shipped_defaults"] = shipped(v)
        res["matches_defaults"] = res["chosen"] == res["shipped_defaults"]
        chosen[v] = res
        save()
        shown = best if a.show == 0 else best[: a.show]
        n = len(grids[v])
        print(f"\n== {v}: stage 1, {n} setting{'s' * (n != 1)} × {a.stage1_episodes} episodes "
              f"(seeds {s1.start}–{s1.stop - 1}), best {len(shown)} by the rule")  # fmt: skip
        print(table(shown))
        print(f"\n== {v}: stage 2, best {len(finalists)} × {a.stage2_episodes} fresh episodes "
              f"(seeds {s2.start}–{s2.stop - 1}), by the rule")  # fmt: skip
        print(table(rank(res["stage2"])))
    print("\nchosen (stage 2's best by the rule):")
    for v, res in chosen.items():
        same = "same" if res["matches_defaults"] else describe(res["shipped_defaults"])
        print(f"  {v}: {describe(res['chosen'])}   (shields.cbf defaults: {same})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
