"""The guarantee's inputs (issue 23, items 1-3 and part of 13): a strict shield verifies every
design it is given, the design CLI refuses non-finite and out-of-range numbers by flag, the
docs' hold numbers are the code's, and the env config scales and takes numpy arrays."""

from __future__ import annotations

import dataclasses
import json
import math
import re
import warnings
from pathlib import Path

import numpy as np
import pytest

from colav_env import colav_v0, make_config
from colav_env.config import MAX_AGENTS, AgentConfig
from colav_env.paper import goal_seeking_action
from shields import AvoidanceShield, CBFShield, Design, InfeasibleDesignError, design_for
from shields.conditions import design, largest_crosstalk, main

DOCS = Path(__file__).resolve().parents[1] / "docs"
PAPER = dict(mu=(50.0, 60.0), eta=(4.0, 5.0), delta=(1.5, 1.5), R=(5.5, 5.5), r_star=1.0)


def _paper_env():
    return colav_v0.parallel_env(scenario="paper", terminate_on_success=False)


def _honest() -> Design:
    return design_for(_paper_env())


def _shift(values, i=0, by=0.01):
    return tuple(v + by if j == i else v for j, v in enumerate(values))


# ------------------------------------------------------------------ item 1: forged designs
def _forgeries():
    d = _honest()
    r_eps = d.r_eps
    low = (d.theta[0] - 0.05, d.theta[1])  # a smaller θ_1, every derived field consistent
    low_rbar = tuple((t + 1.0) * r_eps for t in low)
    return {
        "h": (dataclasses.replace(d, h=(2.5, 2.5)), r"stored h_1 = 2\.5 m != r_bar_1 \+ Delta_1"),
        "r_bar": (dataclasses.replace(d, r_bar=_shift(d.r_bar, 1)), r"stored r_bar_2 = "),
        "theta": (
            dataclasses.replace(d, theta=_shift(d.theta, 0)),
            r"stored r_bar_1 = .* != \(theta_1 \+ 1\)\(r \+ eps\)",
        ),
        "theta_consistent": (
            dataclasses.replace(
                d,
                theta=low,
                r_bar=low_rbar,
                h=tuple(rb + x for rb, x in zip(low_rbar, d.delta, strict=True)),
            ),
            r"fails for agent 1: theta_1 = .* certified separating speed of -?[0-9.e-]+ m/s",
        ),
        "k": (dataclasses.replace(d, k=_shift(d.k, 1, 0.5)), r"k_2 = .* must equal mu_bar_2/eta_2"),
    }


@pytest.mark.filterwarnings("ignore:Theorem 4.1 does not apply:UserWarning")
@pytest.mark.parametrize("field", ["h", "r_bar", "theta", "theta_consistent", "k"])
def test_a_strict_shield_refuses_a_design_whose_stored_numbers_were_forged(field):
    forged, message = _forgeries()[field]
    with pytest.raises(InfeasibleDesignError, match="does not verify.*" + message):
        AvoidanceShield(_paper_env(), design=forged)
    with pytest.warns(UserWarning, match="does not verify.*" + message):
        AvoidanceShield(_paper_env(), design=forged, strict=False)


def test_the_forged_h_is_what_lets_the_agents_collide():
    """Why item 1 matters: run non-strict, the h forged to 2.5 m brings the paper scenario
    inside r* (measured 0.95 m here); the honest design keeps it above r̄."""

    def closest(d):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            env = AvoidanceShield(_paper_env(), design=d, strict=False)
        obs, _ = env.reset(seed=0)
        mu_bar = {"agent_0": 25.0, "agent_1": 30.0}
        out = math.inf
        for _ in range(400):
            act = {a: goal_seeking_action(obs[a], mu_bar=mu_bar[a]) for a in env.agents}
            obs, _, term, trunc, info = env.step(act)
            out = min(out, info["agent_0"]["min_distance"])
            if any(term.values()) or any(trunc.values()):
                break
        return out

    honest = _honest()
    assert closest(honest) > honest.r
    assert closest(dataclasses.replace(honest, h=(2.5, 2.5))) < 1.0  # r* = 1 m


def _record(d: Design) -> dict:
    return json.loads(json.dumps(d.to_dict()))


def test_an_honest_round_tripped_design_is_accepted():
    d = _honest()
    again = Design.from_dict(_record(d))
    assert again == d
    shield = AvoidanceShield(_paper_env(), design=again)  # strict
    assert shield.design == d


@pytest.mark.parametrize(
    ("edit", "error", "message"),
    [
        (lambda r: r.update(h=[2.5, 2.5]), InfeasibleDesignError, r"stored h_1 = 2\.5 m"),
        (
            lambda r: r.update(r_bar=[r["r_bar"][0], r["r_bar"][1] + 0.01]),
            InfeasibleDesignError,
            r"stored r_bar_2",
        ),
        (
            lambda r: r.update(theta=[r["theta"][0] - 0.01, r["theta"][1]]),
            InfeasibleDesignError,
            r"stored r_bar_1 .* \(theta_1 \+ 1\)",
        ),
        (lambda r: r.update(crosstalk=[0.3, 0.3]), InfeasibleDesignError, r"stored crosstalk_1"),
        (lambda r: r.update(r="2.3"), ValueError, r"r must be a number, got '2\.3'"),
        (lambda r: r.update(hold=True), ValueError, r"hold must be a number, got True"),
        (
            lambda r: r.update(mu=["50", 60]),
            ValueError,
            r"mu must be a sequence of numbers .* \('50' is a str\)",
        ),
        (lambda r: r.update(h_forged=[2.5, 2.5]), ValueError, r"unknown key\(s\) \['h_forged'\]"),
        (lambda r: r.pop("theta"), ValueError, r"lacks the key\(s\) \['theta'\]"),
    ],
    ids=["h", "r_bar", "theta", "crosstalk", "str", "bool", "str_list", "unknown", "missing"],
)
def test_a_design_read_from_a_file_is_checked(edit, error, message):
    rec = _record(_honest())
    edit(rec)
    with pytest.raises(error, match=message):
        Design.from_dict(rec)


def test_a_record_loaded_unverified_is_still_refused_by_a_strict_shield():
    rec = _record(_honest())
    rec["h"] = [2.5, 2.5]
    forged = Design.from_dict(rec, verify=False)
    with pytest.raises(InfeasibleDesignError, match=r"stored h_1 = 2\.5 m"):
        AvoidanceShield(_paper_env(), design=forged)
    with pytest.raises(ValueError, match="a design record must be a dict"):
        Design.from_dict([rec])


def test_a_shield_refuses_what_is_not_a_design_or_not_for_this_many_agents():
    with pytest.raises(TypeError, match="design must be a shields.Design"):
        AvoidanceShield(_paper_env(), design=_record(_honest()))
    three = colav_v0.parallel_env(n_agents=3, R=7.0)
    with pytest.raises(InfeasibleDesignError, match="design is for 2 agents but the env has 3"):
        AvoidanceShield(three, design=_honest())


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (dict(gamma=True), r"gamma must be a number, got True \(a bool\)"),
        (dict(gamma="1"), r"gamma must be a number, got '1' \(a str\)"),
        (dict(gamma=np.bool_(True)), r"gamma must be a number"),
        (dict(gamma=math.inf), r"gamma must be finite and > 0, got inf"),
        (dict(alpha=True), r"alpha must be a number, got True"),
        (dict(alpha=("25", 30.0)), r"alpha must be a number, got '25'"),
        (dict(D_s="2"), r"D_s must be a number, got '2'"),
        (dict(D_s=math.nan), r"D_s must be finite and > 0, got nan"),
        (dict(velocity_tau=False), r"velocity_tau must be a number, got False"),
        (dict(velocity_tau=-0.1), r"velocity_tau must be finite and >= 0"),
        (
            dict(variant="cbf_robust", velocity_margin="0.1"),
            r"velocity_margin must be a number, got '0\.1'",
        ),
        (dict(variant=["cbf"]), r"unknown CBF variant \['cbf'\]"),
    ],
)
def test_cbf_shield_refuses_every_bad_parameter(kwargs, message):
    with pytest.raises(ValueError, match=message):
        CBFShield(colav_v0.parallel_env(), **kwargs)


def test_cbf_shield_takes_numpy_numbers():
    shield = CBFShield(colav_v0.parallel_env(), gamma=np.float64(0.5), alpha=np.array([20, 25]))
    assert shield.params.gamma == 0.5 and shield.params.alpha == (20.0, 25.0)


# ------------------------------------------------------------------ item 2: the design CLI
BAD = {
    "--mu": ["nan", "inf", "-50", "0"],
    "--eta": ["nan", "-inf", "-4", "0"],
    "--delta": ["nan", "inf", "-1"],
    "--R": ["nan", "inf", "-5.5", "0"],
    "--r-star": ["nan", "inf", "-1", "0"],
    "--eps": ["nan", "inf", "-0.01", "0"],
    "--r": ["nan", "inf", "-2", "0"],
    "--theta-step": ["nan", "inf", "-0.01", "0"],
    "--hold": ["nan", "inf", "-0.005", "x"],
    "--speed-margin": ["nan", "inf", "-0.01"],
    "--crosstalk": ["nan", "inf", "-0.1", "1"],
}
CASES = [(flag, v) for flag, values in BAD.items() for v in values]


@pytest.mark.parametrize("largest", [False, True], ids=["design", "largest_crosstalk"])
@pytest.mark.parametrize(("flag", "value"), CASES, ids=[f"{f}={v}" for f, v in CASES])
def test_design_cli_refuses_non_finite_and_out_of_range_numbers_by_flag(
    capsys, flag, value, largest
):
    # argparse reads "-inf" after a flag as an option, so that one goes as --flag=-inf
    argv = [f"{flag}={value}"] if value.startswith("-inf") else [flag, value]
    argv += ["--largest-crosstalk"] if largest else []
    assert main(argv) == 2
    out, err = capsys.readouterr()
    assert out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    line = lines[0]
    if value == "x":
        assert f"argument {flag}: invalid float value: 'x'" in line
    else:
        assert line.startswith(f"invalid specification: {flag} must ") and line.endswith(value)


def test_design_cli_unparsable_and_unknown_arguments_are_one_line(capsys):
    for argv in (["--bogus"], ["--mu"], ["--hold", "0.005", "0.01"]):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1 and "error:" in err, err


def test_largest_crosstalk_without_any_design_says_so_and_fails(capsys):
    """Was "rho = 0 at r = nan m" and exit 0."""
    assert main(["--largest-crosstalk", "--R", "2"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("infeasible design: no r admits a design") and "nan" not in err


def test_largest_crosstalk_checks_its_arguments():
    for kw, message in [
        (dict(hold=math.nan), "hold must be finite"),
        (dict(delta=(-1.0, 1.5)), r"delta .* must be >= 0, got \[-1\.0, 1\.5\]"),
        (dict(eps=math.inf), "eps must be finite"),
        (dict(r_star=-1.0), "r_star must be positive"),
        (dict(mu=(True, 60.0)), r"\(True is a bool\)"),
        (dict(hold=0.3), r"k_1 \* hold = 6\.25 \* 0\.3"),
    ]:
        with pytest.raises(ValueError, match=message):
            largest_crosstalk(**{**PAPER, **kw})


def test_design_cli_still_accepts_its_defaults_and_edge_values(capsys):
    assert main(["--delta", "0", "--hold", "0", "--speed-margin", "0", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["delta"] == [0.0, 0.0]


# ------------------------------------------------------------------ item 3: the docs' holds
def _accepted(substeps: int) -> bool:
    try:
        AvoidanceShield(colav_v0.parallel_env(substeps=substeps))  # strict, design_for(env)
    except InfeasibleDesignError:
        return False
    return True


def test_the_coarsest_hold_the_docs_name_is_the_coarsest_a_strict_shield_accepts():
    text = (DOCS / "sampled_data.md").read_text()
    m = re.search(r"coarsest hold a strict shield accepts.*?is ([0-9.]+) ms\s+\(substeps = (\d+)\)",
                  text, re.S)  # fmt: skip
    assert m, "docs/sampled_data.md must state the coarsest accepted hold"
    ms, substeps = float(m.group(1)), int(m.group(2))
    assert _accepted(substeps) and not _accepted(substeps - 1)
    assert ms == round(1000 * make_config(substeps=substeps).hold, 1)


def test_the_largest_free_hold_the_docs_name_is_the_solvers():
    text = (DOCS / "sampled_data.md").read_text()
    m = re.search(r"with a free dt[^0-9]*([0-9.]+) ms", text, re.I)
    assert m, "docs/sampled_data.md must state the largest hold with a free dt"
    h = float(m.group(1)) / 1000  # rounded to 0.1 ms
    design(**PAPER, hold=h - 5e-5, speed_margin=0.01)  # feasible just below
    with pytest.raises(InfeasibleDesignError):
        design(**PAPER, hold=h + 5e-5, speed_margin=0.01)


def test_n_agents_doc_states_the_conflict_test_the_kernel_runs():
    """The kernel counts a conflict for ‖q̂_ij‖ < h_i, not ≤ (the doc said ≤); at
    ‖q̂_ij‖ = h_i the term is already the full μ̄_i (eq. 5 is continuous there)."""
    from colav_env.topology import topology
    from shields.law import (
        P_H,
        P_K,
        P_KA,
        P_MU_BAR,
        P_R,
        P_RDET,
        P_SHIELDED,
        avoidance_controller,
        k_a,
    )

    text = (DOCS / "n_agents.md").read_text()
    assert "in conflict with agent i (‖q̂_ij‖ < h_i" in text
    assert "for every neighbour j with ‖q̂_ij‖ < h_i," in text
    h = 5.0  # sqrt(h * h) == h exactly
    par = np.zeros((2, 8))
    par[:, P_SHIELDED], par[:, P_MU_BAR], par[:, P_R], par[:, P_H] = 1.0, 25.0, 2.3, h
    par[:, P_RDET], par[:, P_K] = 5.5, 6.25
    par[:, P_KA] = k_a(np.full(2, 25.0), 2.3, np.full(2, h), np.full(2, 5.5))
    infos = {}
    for s in (h, np.nextafter(h, 0.0)):
        u, sv = np.zeros((1, 2, 2)), np.zeros((1, 2, 5))
        zeros = np.zeros((1, 2, 2))
        avoidance_controller(0, 0, np.array([[[s, 0.0]]]), np.ones((1, 1)), zeros, zeros, par,
                             u, sv, topology(2))  # fmt: skip
        infos[s] = sv[0, 0]
        assert u[0, 0] == pytest.approx([25.0, 0.0], rel=1e-12)  # saturated at μ̄ either way
    assert infos[h][2] == 0.0 and infos[np.nextafter(h, 0.0)][2] == 1.0  # in_conflict


# ------------------------------------------------------------------ item 13: the config
def test_per_agent_numpy_arrays_are_accepted_like_tuples():
    arr = make_config(mu=np.array([50.0, 60.0]), R=np.array([5.5, 6.0]), eta=np.array([4, 5]))
    tup = make_config(mu=(50.0, 60.0), R=(5.5, 6.0), eta=(4, 5))
    assert arr == tup
    env = colav_v0.parallel_env(mu=np.array([50.0, 60.0]))
    assert [a.mu for a in env.config.agents] == [50.0, 60.0]
    assert make_config(mu=np.float64(40.0)).agents[1].mu == 40.0


def test_numpy_arrays_of_the_wrong_shape_get_an_accurate_message():
    with pytest.raises(ValueError, match=r"mu must be a scalar or one value per agent \(2\), "
                       r"got an array of shape \(1, 2\)"):  # fmt: skip
        make_config(mu=np.array([[50.0, 60.0]]))
    with pytest.raises(ValueError, match=r"mu must be a scalar or one value per agent \(2\)"):
        make_config(mu=np.array([50.0, 60.0, 70.0]))
    with pytest.raises(ValueError, match=r"mu must be a single finite number > 0, got a "
                       r"sequence of shape \(2,\).*one value per agent"):  # fmt: skip
        AgentConfig(mu=np.array([50.0, 60.0]), eta=4.0)
    with pytest.raises(ValueError, match="mu must be a finite number > 0, got True"):
        AgentConfig(mu=True, eta=4.0)
    with pytest.raises(ValueError, match="eta must be a finite number > 0, got 0"):
        AgentConfig(mu=50.0, k=6.25, eta=0)  # was a ZeroDivisionError


def test_the_number_of_agents_is_limited_with_a_clear_error():
    make_config(n_agents=MAX_AGENTS)
    with pytest.raises(ValueError, match=rf"n_agents = {MAX_AGENTS + 1} exceeds MAX_AGENTS"):
        make_config(n_agents=MAX_AGENTS + 1)
    with pytest.raises(ValueError, match=r"n_agents = 100000 exceeds MAX_AGENTS = "):
        colav_v0.parallel_env(n_agents=100000)
    agents = (AgentConfig(eta=4.0),) * (MAX_AGENTS + 1)
    with pytest.raises(ValueError, match="the number of agents = .* exceeds MAX_AGENTS"):
        make_config(agents=agents)


class _Counted(float):
    """A float that counts its comparisons (how many max() makes)."""

    calls = 0

    def __lt__(self, other):
        _Counted.calls += 1
        return float(self) < float(other)

    def __gt__(self, other):
        _Counted.calls += 1
        return float(self) > float(other)


def test_delta_and_eta_other_are_linear_in_the_number_of_agents():
    """config.delta took 35 min at N = 10⁵: max over the others for every agent (N²)."""
    N = 300
    rng = np.random.default_rng(0)
    etas = rng.choice([3.0, 4.0, 5.0, 5.5], size=N)  # ties at the top too
    etas[[7, 100]] = 6.0
    cfg = make_config(agents=tuple(AgentConfig(mu=50.0, eta=e) for e in etas))
    for a in cfg.agents:  # the config recomputes η from k: count on the stored values
        object.__setattr__(a, "eta", _Counted(a.eta))
    _Counted.calls = 0
    other = cfg.eta_other
    assert 0 < _Counted.calls < 4 * N  # the O(N²) definition makes N (N - 2) comparisons

    def brute(cfg):
        eta = [a.eta for a in cfg.agents]
        return tuple(max(e for j, e in enumerate(eta) if j != i) for i in range(len(eta)))

    assert other == brute(cfg)
    single = etas.copy()
    single[100] = 5.0  # one fastest agent: it sees the second fastest
    cfg = make_config(agents=tuple(AgentConfig(mu=50.0, eta=e) for e in single))
    assert cfg.eta_other == brute(cfg)
    assert cfg.eta_other[7] == pytest.approx(5.5) and cfg.eta_other[0] == pytest.approx(6.0)
    assert len(cfg.delta) == N
