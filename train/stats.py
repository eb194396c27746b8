"""The statistics of an evaluation: exact Clopper–Pearson intervals (:func:`clopper_pearson`),
the summary of a run's per-episode results (:func:`summarize`: collisions, Ω violations and
successes with their 95% intervals, minimum-distance quantiles, time to goal, shield activity,
the mean return, the certified episodes), the certified/uncertified split of it
(:func:`certificate_split`) and whether Theorem 4.1, or the crowd rule's theorem, covers the
run at all (:func:`guarantee_status`). Pure functions of :class:`train.runner.EpisodeResults`
and the run's config and design; scipy is imported on the first interval only.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from colav_env.config import EnvConfig
from train.runner import EpisodeResults, crowd_hypothesis_problems

__all__ = ["certificate_split", "clopper_pearson", "guarantee_status", "summarize"]


def clopper_pearson(k: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Exact (Clopper–Pearson) two-sided interval for a binomial proportion k/n.

    :param k: successes (0 ≤ k ≤ n)
    :param n: trials (n ≥ 1)
    :param confidence: coverage, e.g. 0.95
    """
    from scipy.stats import beta

    if not (isinstance(n, (int, np.integer)) and n >= 1 and 0 <= k <= n):
        raise ValueError(f"need integers 0 <= k <= n, n >= 1; got k = {k}, n = {n}")
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    a = 1 - confidence
    lo = 0.0 if k == 0 else float(beta.ppf(a / 2, k, n - k + 1))
    hi = 1.0 if k == n else float(beta.ppf(1 - a / 2, k + 1, n - k))
    return lo, hi


def _rate(k: int, n: int) -> dict[str, Any]:
    lo, hi = clopper_pearson(k, n)
    return {"count": int(k), "rate": k / n, "ci95": [lo, hi]}


def certificate_split(res: EpisodeResults, which: np.ndarray) -> dict[str, Any]:
    """Collisions, Ω violations and successes of the episodes ``which`` (a mask), each with
    its exact Clopper–Pearson 95% interval; rates and intervals are ``None`` for no episode.
    """
    n = int(which.sum())
    out: dict[str, Any] = {"episodes": n}
    for name, flags in (("collision", res.collision), ("violation", res.violation),
                        ("success", res.success)):  # fmt: skip
        k = int((flags & which).sum())
        rate = _rate(k, n) if n else {"rate": None, "ci95": None}
        out[f"{name}s" if name != "success" else "successes"] = k
        out[f"{name}_rate"] = rate["rate"]
        out[f"{name}_rate_ci95"] = rate["ci95"]
    md = res.min_distance[which]
    out["min_distance_min"] = float(md.min()) if n else None
    return out


def summarize(res: EpisodeResults, *, r: float, r_star: float) -> dict[str, Any]:
    """The evaluation summary (see :mod:`train.evaluate`'s docstring)."""
    n = len(res.seed)
    md = res.min_distance
    ttg = res.time_to_goal[res.success]
    col, vio, suc, cert = (
        _rate(res.collision.sum(), n),
        _rate(res.violation.sum(), n),
        _rate(res.success.sum(), n),
        _rate(res.certified.sum(), n),
    )
    return {
        "episodes": n,
        "collisions": col["count"],
        "collision_rate": col["rate"],
        "collision_rate_ci95": col["ci95"],
        "violations": vio["count"],
        "violation_rate": vio["rate"],
        "violation_rate_ci95": vio["ci95"],
        "successes": suc["count"],
        "success_rate": suc["rate"],
        "success_rate_ci95": suc["ci95"],
        "truncations": int(res.truncated.sum()),
        "min_distance": {
            "mean": float(md.mean()),
            "min": float(md.min()),
            **{f"q{int(q * 100):02d}": float(np.quantile(md, q)) for q in (0.01, 0.05, 0.5, 0.95)},
        },
        "time_to_goal": {
            "n": int(ttg.size),
            "mean": float(ttg.mean()) if ttg.size else None,
            "median": float(np.median(ttg)) if ttg.size else None,
            "max": float(ttg.max()) if ttg.size else None,
        },
        "shield_intervention_rate": float(res.shield_intervention.mean()),
        # exactly rounded (math.fsum): independent of how the episodes were split or summed
        "mean_return": math.fsum(res.ep_return.tolist()) / n,
        # episodes in which a measurement exceeded its model's declared bound Δ_i: Theorem
        # 4.1's guarantee is void there, whatever "guarantee" says of the hypotheses
        "sensing_bound_exceeded_episodes": int(res.bound_exceeded.sum()),
        "violations_where_bounds_held": int((res.violation & ~res.bound_exceeded).sum()),
        # fully certified episodes (EpisodeResults.certified): the theorem's claim is made
        # for them alone; the rest are measured, never called guaranteed
        "certified_episodes": cert["count"],
        "certified_share": cert["rate"],
        "certified_share_ci95": cert["ci95"],
        "certified": certificate_split(res, res.certified),
        "uncertified": certificate_split(res, ~res.certified),
        "r": r,
        "r_star": r_star,
    }


def guarantee_status(config: EnvConfig, design, shielded) -> dict[str, Any]:
    """Whether Theorem 4.1 (in its sampled-data form) covers the run: its hypotheses for this
    env and design. The claim "distance > r + ε throughout" then holds for the episodes with
    no measurement beyond its declared bound (``sensing_bound_exceeded_episodes``). For a
    :class:`shields.CrowdDesign`, the crowd rule's theorem (``docs/crowds.md``) and its claim
    "every pair's distance > r_g throughout"."""
    from shields.crowd import CrowdDesign

    claim = "true distance > r + eps at all times, in every episode with "
    if design is None:
        problems = ["no shield"]
    elif isinstance(design, CrowdDesign):
        problems = crowd_hypothesis_problems(config, design, shielded)
        claim = "every pair's true distance > r_g at all times, in every episode with "
    else:
        from shields.shield import hypothesis_problems

        problems = hypothesis_problems(config, design, shielded)
    return {
        "hypotheses_met": not problems,
        "problems": problems,
        "claim": claim + "sensing_bound_exceeded = 0" if not problems
        else "none (outside the theorem)",
    }  # fmt: skip
