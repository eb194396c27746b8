"""Certify a shielded policy: an exact upper bound on the collision and Ω-violation
probability from many episodes.

    python -m train.certify --policy aggressive --episodes 300000 --json cert.json
    python -m train.certify --policy runs/shielded --episodes 100000

With k events in n independent episodes the one-sided Clopper–Pearson bound p_hi satisfies
P(Binomial(n, p_hi) ≤ k) = 1 − confidence; for k = 0 it is 1 − (1 − confidence)^(1/n) ≈ 3/n
at 95%, so 3·10^5 clean episodes bound the rate below 1e-5. Episode e is seeded
``seed + e``: runs are reproducible and may be split (``--ray``) without changing totals.
SIGINT (Ctrl-C) and SIGTERM alike stop the run: the certificate of the episodes that
finished — seeds ``seed … seed + k − 1``, the longest finished run from the first, so which
episodes count never depends on how they ended — is written (atomically), marked
``"partial": true``, and the exit status is 128 + the signal (130, 143).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from colav_env.atomic import atomic_write_json
from train import evaluate as ev
from train.cli import Interrupts, dataclass_parser, parse_into
from train.env_args import EnvArgs
from train.ray_cluster import RayArgs

__all__ = ["clopper_pearson_upper", "certify", "Args", "main"]


def clopper_pearson_upper(k: int, n: int, confidence: float = 0.95) -> float:
    """One-sided exact upper confidence bound on a binomial proportion from k of n."""
    from scipy.stats import beta

    if not (n >= 1 and 0 <= k <= n):
        raise ValueError(f"need integers 0 <= k <= n, n >= 1; got k = {k}, n = {n}")
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    return 1.0 if k == n else float(beta.ppf(confidence, k + 1, n - k))


def certify(
    *,
    policy: str = "aggressive",
    episodes: int = 300_000,
    seed: int = 0,
    n_scenes: int = 4096,
    max_cycles: int = 100,
    confidence: float = 0.95,
    progress: bool = True,
    ray: str | None = None,
    ray_chunks: int | None = None,
    trust_pickle: bool = False,
    **env_kwargs: Any,
) -> dict[str, Any]:
    """Run the shielded episodes and return the certificate (a JSON-ready dict).

    :param ray: ``None`` runs locally; otherwise a Ray address, or
        :data:`train.distributed.LOCAL` for a private loopback cluster
    """
    if ray is None and ray_chunks is not None:
        raise ValueError("--ray-chunks needs --ray")  # as train.evaluate: never ignored
    t0 = time.perf_counter()
    kwargs = dict(policy=policy, shield=True, episodes=episodes, seed=seed, n_scenes=n_scenes,
                  max_cycles=max_cycles, trust_pickle=trust_pickle, **env_kwargs)  # fmt: skip
    if ray is not None:
        from train.distributed import maybe_ray

        summary, res = maybe_ray(
            ray, chunks=ray_chunks, progress=progress, allow_partial=True, **kwargs
        )
    else:
        summary, res = ev.evaluate(progress=progress, allow_partial=True, **kwargs)
    n = summary["episodes"]
    return {
        "policy": policy,
        "episodes_requested": episodes,
        "episodes": n,
        "partial": bool(getattr(res, "partial", False)),
        "confidence": confidence,
        "collisions": summary["collisions"],
        "collision_upper_bound": clopper_pearson_upper(summary["collisions"], n, confidence),
        "violations": summary["violations"],
        "violation_upper_bound": clopper_pearson_upper(summary["violations"], n, confidence),
        "min_distance": summary["min_distance"],
        "sensing_bound_exceeded_episodes": summary["sensing_bound_exceeded_episodes"],
        # fully certified episodes (train.evaluate): for N > 2 the N-agent certificate must
        # also have held at every substep; the theorem's claim is made for these alone
        "certified_episodes": summary["certified_episodes"],
        "certified_violations": summary["certified"]["violations"],
        # the theorem covers the run only if every episode is certified: its hypotheses
        # hold, no measurement ever exceeded its declared bound and (N > 2) the crosstalk
        # certificate held throughout; the empirical bounds above hold either way
        "theorem_applies": bool(
            summary["guarantee"]["hypotheses_met"]
            and summary["sensing_bound_exceeded_episodes"] == 0
            and summary["certified_episodes"] == n
        ),
        "guarantee": summary["guarantee"],
        "r": summary["r"],
        "r_star": summary["r_star"],
        "seeds": [int(res.seed[0]), int(res.seed[-1])],  # the episodes actually counted
        "seeds_requested": [seed, seed + episodes - 1],
        "max_cycles": max_cycles,
        "wall_s": time.perf_counter() - t0,
        "config": summary["config"],
    }


@dataclass(frozen=True)
class Args(RayArgs, EnvArgs):
    """Command-line arguments of ``python -m train.certify`` (each field is a ``--flag``; the
    env's from :class:`train.env_args.EnvArgs`)."""

    policy: str = "aggressive"
    """random, goal, aggressive or a train.ppo run directory (see train.evaluate)"""
    trust_pickle: bool = False
    """allow pickled policies (SB3 .zip, RLlib checkpoints): only from trusted sources"""
    episodes: int = 300_000
    """episodes behind the shield (with none of them a collision, the bound is ~3/episodes
    at 95%)"""
    seed: int = 0
    """episode e uses seed + e"""
    n_scenes: int = 4096
    """episodes run in parallel"""
    max_cycles: int = 100  # EnvArgs' 300 overridden: certify's own default
    """policy steps (0.05 s each) per episode (the encounter happens in the first ~3 s)"""
    confidence: float = 0.95
    """confidence of the one-sided Clopper-Pearson upper bounds"""
    json: Path | None = None
    """write the certificate here"""
    progress: bool = field(default=True, metadata={"aliases": ("progress_bar",)})
    """show a progress bar (also --progress-bar / --no-progress-bar, train.ppo's name)"""


def main(argv: list[str] | None = None) -> int:
    p = dataclass_parser(Args, prog="python -m train.certify", description=__doc__)
    a = parse_into(Args, p, argv)

    def work() -> dict[str, Any]:
        if a.episodes < 1 or a.n_scenes < 1 or a.max_cycles < 1:
            raise ValueError("--episodes, --n-scenes and --max-cycles must be >= 1")
        return certify(policy=a.policy, episodes=a.episodes, seed=a.seed,
                       n_scenes=a.n_scenes, confidence=a.confidence, progress=a.progress,
                       ray=a.ray, ray_chunks=a.ray_chunks, trust_pickle=a.trust_pickle,
                       **a.env_options())  # fmt: skip

    with Interrupts() as stop:
        cert, code = stop.run("train.certify", work)
        if code is not None:
            return code
        if a.json:  # first: a second signal must not cost the certificate
            atomic_write_json(a.json, cert)
        c = int(100 * a.confidence)
        lo, hi = cert["seeds"]
        why = f" PARTIAL ({stop.name or 'interrupted'})" if cert["partial"] else ""
        print(f"{cert['episodes']} episodes (seeds {lo}…{hi}){why} of "
              f"{a.policy} behind the shield in {cert['wall_s']:.1f} s")  # fmt: skip
        print(
            f"collisions (<= r* = {cert['r_star']:g} m): {cert['collisions']}, "
            f"P(collision) <= {cert['collision_upper_bound']:.3g} ({c}% Clopper-Pearson)"
        )
        print(
            f"Omega violations (<= r = {cert['r']:.3f} m): {cert['violations']}, "
            f"P(violation) <= {cert['violation_upper_bound']:.3g}; "
            f"min distance {cert['min_distance']['min']:.3f} m"
        )
        if not cert["theorem_applies"]:
            why = list(cert["guarantee"]["problems"])
            if cert["sensing_bound_exceeded_episodes"]:
                why.append(f"{cert['sensing_bound_exceeded_episodes']} episode(s) had a "
                           "measurement beyond its declared bound")  # fmt: skip
            uncertified = cert["episodes"] - cert["certified_episodes"]
            if uncertified and not why:  # the N-agent crosstalk certificate failed there
                why.append(f"{uncertified} episode(s) were not certified (the N-agent "
                           f"crosstalk certificate failed; {cert['certified_violations']} "
                           "Omega violations in the certified ones)")  # fmt: skip
            print(f"Theorem 4.1 does not cover this run: {'; '.join(why)}")
    return stop.exit_code() if cert["partial"] else 0


if __name__ == "__main__":
    raise SystemExit(main())
