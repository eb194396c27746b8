"""benchmarks/n_sweep.py's scaling figure: drawn from a run's --json rows (--replot), with
and without VMAS rows; --replot without --figure is an error. No timing is asserted."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import pytest

_DIR = Path(__file__).resolve().parents[1] / "benchmarks"
_spec = importlib.util.spec_from_file_location("n_sweep", _DIR / "n_sweep.py")
n_sweep = importlib.util.module_from_spec(_spec)
sys.path.insert(0, str(_DIR))
_spec.loader.exec_module(n_sweep)


def _rows(vmas: bool):
    rows = []
    for n, rate in ((2, 8e5), (4, 5e5), (8, 3e5)):
        row = {"N": n, "B": 16384 // n, "colav_agent_steps_per_s": rate}
        if vmas:
            row |= {"vmas_agent_steps_per_s": rate / n, "ratio": float(n)}
        rows.append(row)
    return rows


@pytest.mark.parametrize("vmas", [True, False])
def test_replot_draws_the_runs_rows(tmp_path, vmas):
    run = tmp_path / "run.json"
    run.write_text(json.dumps({"machine": "test machine", "rows": _rows(vmas)}))
    png = tmp_path / "fig" / "n_sweep.png"
    assert n_sweep.main(["--replot", str(run), "--figure", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_replot_needs_a_figure(tmp_path, capsys):
    run = tmp_path / "run.json"
    run.write_text(json.dumps({"machine": "m", "rows": _rows(True)}))
    with pytest.raises(SystemExit):
        n_sweep.main(["--replot", str(run)])
    assert "--figure" in capsys.readouterr().err
