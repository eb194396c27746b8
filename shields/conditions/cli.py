"""The command line ``python -m shields.conditions``: argparse flags for the specification
(per-agent lists broadcast to N), their range checks, and a design printed as a per-agent
table or as ``Design.to_dict()`` JSON (or, with ``--largest-crosstalk``, the largest
tolerated share); every refusal is one line on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence

from shields.conditions._inputs import Agents, InfeasibleDesignError
from shields.conditions.crosstalk import largest_crosstalk
from shields.conditions.record import Design
from shields.conditions.solver import design


def _format_table(d: Design) -> str:
    """A readable per-agent table of ``d`` (one row per agent)."""
    tmax, dt, slack = d.theta_max, d.delta_time, d.slack_10
    cols: list[tuple[str, str, Agents]] = [
        ("mu[m/s^2]", "{:.4g}", d.mu),
        ("mu_bar", "{:.4g}", d.mu_bar),
        ("eta[m/s]", "{:.4g}", d.eta),
        ("k[1/s]", "{:.4g}", d.k),
        ("Delta[m]", "{:.4g}", d.delta),
        ("R[m]", "{:.4g}", d.R),
        ("omega[rad/s]", "{:.6f}", tuple(-s / d.r_eps for s in d.eta_sum)),
        ("theta[rad]", "{:.6f}", d.theta),
        ("theta_max[rad]", "{:.6f}", tmax),
        ("delta_i[s]", "{:.6f}", dt),
        ("r_bar[m]", "{:.6f}", d.r_bar),
        ("h[m]", "{:.6f}", d.h),
        ("R-Delta[m]", "{:.4f}", tuple(R - x for R, x in zip(d.R, d.delta, strict=True))),
        ("slack(10)[1/s]", "{:.3e}", slack),
        ("sep_speed[m/s]", "{:.4f}", d.separation_speed()),
        ("crosstalk_rho", "{:.3e}", d.crosstalk),
    ]
    n = d.n_agents
    table = [["agent", *(str(i + 1) for i in range(n))]]
    table += [[name, *(fmt.format(x) for x in v)] for name, fmt, v in cols]
    widths = [max(len(c[row]) for row in range(n + 1)) for c in table]
    rows = [
        "  ".join(f"{c[row]:>{w}}" for c, w in zip(table, widths, strict=True))
        for row in range(n + 1)
    ]
    head = [
        "Collision-avoidance design, Theorem 4.1 (conditions (9)-(10))",
        f"  r = {d.r:.6f} m   r_eps = r + eps = {d.r_eps:.6f} m   r_star = {d.r_star:g} m   "
        f"eps = {d.eps:g} m   hold = {d.hold:g} s   speed margin = {d.speed_margin:g} m/s",
        f"  objective: {d.objective}",
        "  crosstalk_rho: the share of mu_bar_i the other neighbours may push with while one is "
        "in conflict (docs/n_agents.md)",
        "",
    ]
    return "\n".join(head + rows)


class _UsageError(Exception):
    """A command-line value the design CLI refuses (one line, exit status 2)."""


class _Parser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors are one line (raised to :func:`main`, which
    prints it and returns 2) instead of the usage block and ``SystemExit``."""

    def error(self, message: str):  # type: ignore[override]
        raise _UsageError(message)


#: the design CLI's numeric flags: (argparse dest, flag, range): "positive" (finite, > 0),
#: "non-negative" (finite, >= 0) or "share" ([0, 1))
_FLAG_RANGES = (
    ("mu", "--mu", "positive"),
    ("eta", "--eta", "positive"),
    ("delta", "--delta", "non-negative"),
    ("R", "--R", "positive"),
    ("r_star", "--r-star", "positive"),
    ("eps", "--eps", "positive"),
    ("r", "--r", "positive"),
    ("theta_step", "--theta-step", "positive"),
    ("hold", "--hold", "non-negative"),
    ("speed_margin", "--speed-margin", "non-negative"),
    ("crosstalk", "--crosstalk", "share"),
)


def _check_flags(args: argparse.Namespace) -> None:
    """ValueError naming the first numeric flag whose value is NaN, infinite or out of its
    range (:data:`_FLAG_RANGES`), with the value; argparse's ``float`` takes "nan" and "inf"."""
    for dest, flag, kind in _FLAG_RANGES:
        value = getattr(args, dest)
        if value is None:  # an optional flag not given
            continue
        for x in value if isinstance(value, list) else [value]:
            if kind == "positive" and not (math.isfinite(x) and x > 0):
                raise ValueError(f"{flag} must be positive and finite, got {x:g}")
            if kind == "non-negative" and not (math.isfinite(x) and x >= 0):
                raise ValueError(f"{flag} must be finite and >= 0, got {x:g}")
            if kind == "share" and not (math.isfinite(x) and 0 <= x < 1):
                raise ValueError(f"{flag} must lie in [0, 1) (a share of mu_bar_i), got {x:g}")


def _parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="python -m shields.conditions",
        description="Solve Theorem 4.1's conditions (9)-(10) for the avoidance radius r, theta_i "
        "and the conflict radii r_bar_i. Defaults are the paper's Sec. V example. Per-agent "
        "options take one value per agent (N = the longest list; one value = every agent). "
        "Every number must be finite and in its range (given in its help).",
    )
    per_agent = [
        ("--mu", [50.0, 60.0], "MU", "control bounds mu_i > 0 [m/s^2] (default: 50 60)"),
        ("--eta", [4.0, 5.0], "ETA", "velocity bounds eta_i > 0 [m/s] (default: 4 5)"),
        ("--delta", [1.5, 1.5], "D", "sensing-error bounds Delta_i >= 0 [m] (default: 1.5 1.5)"),
        ("--R", [5.5, 5.5], "R", "detection radii R_i > 0 [m] (default: 5.5 5.5)"),
    ]
    for flag, default, metavar, help_ in per_agent:
        p.add_argument(
            flag,
            type=float,
            nargs="+",
            default=default,
            metavar=metavar,
            help=help_,
        )
    p.add_argument(
        "--r-star", type=float, default=1.0, help="antitarget radius r* > 0 [m] (default: 1)"
    )
    p.add_argument(
        "--eps",
        type=float,
        default=0.01,
        help="epsilon > 0 [m] (default: 0.01)",
    )
    p.add_argument(
        "--r",
        type=float,
        default=None,
        help="fix the avoidance radius r > 0 [m] instead of optimising it",
    )
    p.add_argument(
        "--theta-step",
        type=float,
        default=None,
        help="round theta_i up to a multiple of this > 0 [rad] (the paper uses 0.01)",
    )
    p.add_argument(
        "--hold",
        type=float,
        default=0.0,
        help="zero-order hold h >= 0 [s] the law runs at (the env's dt/substeps); 0 = "
        "continuous time, the paper's (10) (default: 0)",
    )
    p.add_argument(
        "--speed-margin",
        type=float,
        default=0.0,
        help="worst-case separating speed >= 0 to keep at r_eps [m/s] (default: 0)",
    )
    p.add_argument(
        "--crosstalk",
        type=float,
        nargs="+",
        default=[0.0],
        metavar="RHO",
        help="crosstalk share rho_i in [0, 1) each agent must tolerate, one value or one per "
        "agent (default: 0, the two-agent condition)",
    )
    p.add_argument(
        "--largest-crosstalk",
        action="store_true",
        help="print the largest crosstalk share any design for this specification tolerates "
        "(and the r where it is reached) instead of a design",
    )
    p.add_argument("--json", action="store_true", help="print Design.to_dict() as one JSON object")
    return p


def _broadcast_lists(args: argparse.Namespace) -> dict[str, list[float]]:
    """The per-agent lists with N = the longest; a one-value list applies to every agent."""
    lists = {name: list(getattr(args, name)) for name in ("mu", "eta", "delta", "R")}
    n = max(len(v) for v in lists.values())
    for name, v in lists.items():
        if len(v) == 1:
            lists[name] = v * n
        elif len(v) != n:
            raise ValueError(
                f"--{name} has {len(v)} values but another per-agent option has {n}: give one "
                f"value per agent, or one for all"
            )
    return lists


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point: print the design, or one error line on stderr and return 2.

    :param argv: arguments (default ``sys.argv[1:]``).
    :return: process exit status (0 success, 2 infeasible or invalid specification).
    """
    try:
        args = _parser().parse_args(argv)
    except _UsageError as exc:
        print(f"python -m shields.conditions: error: {exc} (see --help)", file=sys.stderr)
        return 2
    try:
        _check_flags(args)
        lists = _broadcast_lists(args)
        if args.largest_crosstalk:
            rho, r = largest_crosstalk(
                **lists,
                r_star=args.r_star,
                eps=args.eps,
                hold=args.hold,
                speed_margin=args.speed_margin,
            )
            if math.isnan(r):
                raise InfeasibleDesignError(
                    "no r admits a design for this specification at all (r >= max(r_star, "
                    "Delta_i), r + eps < R_i - Delta_i and the condition solvable), so no "
                    "crosstalk share is tolerated; run without --largest-crosstalk for the "
                    "reason"
                )
            out = {"largest_crosstalk": rho, "r": r}
            print(
                json.dumps(out)
                if args.json
                else f"largest crosstalk share rho = {rho:.6g} (a supremum), at r = {r:.6g} m"
            )
            return 0
        crosstalk = args.crosstalk[0] if len(args.crosstalk) == 1 else args.crosstalk
        d = design(
            **lists,
            r_star=args.r_star,
            eps=args.eps,
            r=args.r,
            theta_step=args.theta_step,
            hold=args.hold,
            speed_margin=args.speed_margin,
            crosstalk=crosstalk,
        )
    except InfeasibleDesignError as exc:
        print(f"infeasible design: {exc}", file=sys.stderr)
        return 2
    except ValueError as exc:
        print(f"invalid specification: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(d.to_dict()) if args.json else _format_table(d))
    return 0
