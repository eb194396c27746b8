"""train.compare_shields: the rows, their fields and the CLI on a tiny budget; and the
evaluation loop running an arbitrary controller (a CBF filter) with its infos averaged."""

from __future__ import annotations

import json

import numpy as np
import pytest

from colav_env import make_config
from colav_env.sensing import Exact
from shields.cbf import cbf_controller
from train import compare_shields as cs
from train import evaluate as ev


def test_run_episodes_runs_a_given_controller_and_averages_its_infos():
    cfg = make_config(max_cycles=120, sensing=Exact())
    pol = ev.load_policy("aggressive", cfg, 0)
    ctl = cbf_controller(cfg, variant="cbf_privileged")
    means = ("intervention", "infeasible", "nope")
    res, design = ev.run_episodes(cfg, pol, episodes=12, seed=3, shield=False, controller=ctl,
                                  r=2.3, info_means=means)  # fmt: skip
    assert design is None
    assert set(res.extra) == {"intervention", "infeasible"}  # only what the controller reports
    assert (res.extra["intervention"] > 0).all()  # the chasers are filtered
    assert not res.certified.any()  # no certificate comes with a CBF
    plain, _ = ev.run_episodes(cfg, pol, episodes=12, seed=3, shield=False, r=2.3)
    assert plain.collision.sum() > res.collision.sum()  # the filter does something
    with pytest.raises(ValueError, match="shield=False"):
        ev.run_episodes(cfg, pol, episodes=2, seed=0, controller=ctl)


def test_compare_rows_have_every_field_and_the_law_keeps_omega():
    rows = cs.compare(episodes=16, seed=5, shields=("none", "avoidance", "cbf"),
                      sensings=("adversary",), policies=("aggressive",),
                      max_cycles=150)  # fmt: skip
    assert [(w["shield"], w["policy"]) for w in rows] == [
        ("none", "aggressive"), ("avoidance", "aggressive"), ("cbf", "aggressive")
    ]  # fmt: skip
    for w in rows:
        for key in ("collisions", "collision_rate_ci95", "violations", "violation_rate_ci95",
                    "success_rate", "time_to_goal", "intervention", "infeasible",
                    "min_distance", "us_per_agent_substep", "filter_us",
                    "filter_us_range"):  # fmt: skip
            assert key in w, key
        assert w["episodes"] == 16
        assert w["us_per_agent_substep"] > 0  # timed after the sensing's rows, filled in
    law = rows[1]
    assert law["hypotheses_hold"] is True and law["violations"] == 0
    assert rows[0]["violations"] > 0 and rows[0]["intervention"] == 0.0
    # outside_barrier: a CBF's share of substeps outside its safe set, undefined for the rest
    assert rows[0]["outside_barrier"] is None and law["outside_barrier"] is None
    assert 0.0 <= rows[2]["outside_barrier"] <= 1.0
    table = cs.markdown(rows)
    assert "| avoidance ✓ | adversary | aggressive | 16 |" in table
    assert f"r = {law['r']:.3f} m (adversary)" in table


def test_cli_writes_json_and_markdown(tmp_path, monkeypatch):
    calls = {}
    full = cs.compare

    def tiny(**kw):
        calls.update(kw)
        return full(**kw | {"shields": ("none",), "sensings": ("exact",),
                                  "policies": ("goal",)})  # fmt: skip

    monkeypatch.setattr(cs, "compare", tiny)
    out, md = tmp_path / "c.json", tmp_path / "c.md"
    assert cs.main(["--episodes", "4", "--json", str(out), "--md", str(md),
                    "--max-cycles", "50"]) == 0  # fmt: skip
    data = json.loads(out.read_text())
    assert len(data["rows"]) == 1 and data["rows"][0]["episodes"] == 4
    assert md.read_text().startswith("| shield |")
    assert calls["episodes"] == 4 and calls["max_cycles"] == 50
    with pytest.raises(SystemExit):
        cs.main(["--model", "nopath"])


def test_unknown_names_raise():
    with pytest.raises(ValueError, match="unknown sensing"):
        cs.sensing_config(make_config(), "radar")
    with pytest.raises(ValueError, match="unknown shield"):
        cs.controller_for("wall", make_config())
    with pytest.raises(ValueError, match="needs the unfiltered env 'none'"):
        cs.step_costs(make_config(), {"cbf": None}, scenes=4, steps=2)


def test_step_costs_time_every_layer_paired_with_the_unfiltered_env():
    config = make_config()
    ctl, _ = cs.controller_for("avoidance", config)
    cost = cs.step_costs(config, {"none": None, "avoidance": ctl}, scenes=4, steps=2,
                         repeats=3)  # fmt: skip
    assert cost["none"]["filter_us"] is None and cost["none"]["filter_us_range"] is None
    lo, hi = cost["avoidance"]["filter_us_range"]
    assert np.isfinite(cost["avoidance"]["us"]) and cost["none"]["us"] > 0 and lo <= hi
    f = cost["avoidance"]["filter_us"]
    assert (f is None and lo <= 0) or (lo > 0 and lo <= f <= hi)


def test_a_filter_cost_is_paired_and_never_printed_negative():
    times = {
        "none": [1.0, 1.2, 0.9, 1.1, 1.0],
        "law": [1.1, 1.3, 1.0, 1.2, 1.1],  # +0.1 in every repeat: resolved
        "cbf": [0.9, 1.4, 1.0, 1.0, 1.2],  # -0.1 ... +0.2: not resolved
        "fast": [0.9, 1.1, 0.8, 1.0, 0.9],  # -0.1 in every repeat: not a cost
    }
    c = cs.paired_costs(times)
    assert c["none"] == {"us": 1.0, "filter_us": None, "filter_us_range": None}
    assert c["law"]["filter_us"] == pytest.approx(0.1)
    assert c["law"]["filter_us_range"] == pytest.approx([0.1, 0.1])
    assert c["cbf"]["filter_us"] is None
    assert c["cbf"]["filter_us_range"] == pytest.approx([-0.1, 0.2])
    assert c["fast"]["filter_us"] is None and c["fast"]["us"] == pytest.approx(0.9)
    # unpaired medians would have called cbf +0.1 µs and fast -0.1 µs
    cells = {k: cs._filter_cell(c[k]) for k in c}
    assert cells["none"] == "–" and cells["law"] == "+0.100 [+0.100, +0.100]"
    assert cells["cbf"] == "not resolved [-0.100, +0.200]"
    assert cells["fast"] == "not resolved [-0.100, -0.100]"
    pending = {"us_per_agent_substep": None, "filter_us": None, "filter_us_range": None}
    assert cs._cost_cell(pending) == "not timed yet"
    assert (
        cs._cost_cell(c["law"] | {"us_per_agent_substep": 1.1}) == "1.100 (+0.100 [+0.100, +0.100])"
    )


def test_a_shield_that_cannot_be_built_at_a_scale_is_marked_not_skipped_silently(tmp_path):
    sweep = cs.error_sweep(episodes=2, seed=0, scales=(3.0,), shields=("cbf_robust",),
                           max_cycles=20)  # fmt: skip
    ((scale, entry),) = sweep["cbf_robust"]
    assert scale == 3.0 and "detection radius" in entry["not_applicable"]
    ev.figure_error_sweep(tmp_path / "s.png", sweep, cs.SWEEP_PANELS)  # draws what it can
    assert (tmp_path / "s.png").stat().st_size > 0


def test_error_sweep_series_that_coincide_stay_visible(tmp_path, monkeypatch):
    """Two layers with the same rates at every scale (cbf under cbf_privileged in the old
    figure): each gets its own marker and line style and a small sideways offset."""
    from train import reports

    drawn = {}
    monkeypatch.setattr(reports, "atomic_savefig", lambda fig, path: drawn.setdefault("fig", fig))
    entry = {key + s: v for key, _ in cs.SWEEP_PANELS for s, v in (("", 0.0), ("_ci95", [0, 0.1]))}
    sweep = {name: [(1.0, entry), (2.0, entry)] for name in ("cbf", "cbf_privileged", "avoidance")}
    reports.figure_error_sweep(tmp_path / "s.png", sweep, cs.SWEEP_PANELS, title="goal policy")
    fig = drawn["fig"]
    bars = fig.axes[0].containers  # one errorbar container per series, its data line first
    assert [c.get_label() for c in bars] == list(sweep)
    lines = [c.lines[0] for c in bars]
    assert len({(ln.get_marker(), ln.get_linestyle()) for ln in lines}) == 3
    xs = [tuple(ln.get_xdata()) for ln in lines]
    assert len(set(xs)) == 3 and all(abs(x[0] - 1.0) < 0.1 for x in xs)  # offsets, small
    assert fig._suptitle.get_text() == "goal policy"
