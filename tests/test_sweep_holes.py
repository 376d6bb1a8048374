"""`hmodquad sweep`'s review holes: a run that never finishes (the per-run wall-clock limit) and an
"ok" run whose metric is NaN or inf (it must head the worst runs, not vanish from them)."""

from __future__ import annotations

import math
import time
from pathlib import Path

import pytest

from hmodquad.sim.campaign import parse_campaign
from hmodquad.sim.sweep import build_table
from hmodquad.sim.sweep_report import analyse

SIX = {"flights": ["helix4"], "duration": 1.5, "runs": 6, "vary": {"mass_error": {"uniform": [0, 0.1]}}, "worst": 3}


def _table(values: dict[int, float]):
    """A table of SIX's runs, all ok, run i's pos_rmse_m = values.get(i, i / 100)."""
    c = parse_campaign(SIX, "c.yaml", Path("."))
    plan = c.plan()
    keys = [f"{i:064x}" for i in range(len(plan))]
    results = {k: {"status": "ok", "error": "", "metrics": {m: values.get(i, i / 100) for m in c.metrics}, "modes": []}
               for i, k in enumerate(keys)}  # fmt: skip
    return c, build_table(c, plan, keys, results)


@pytest.mark.parametrize("bad", [math.nan, math.inf], ids=["nan", "inf"])
def test_a_run_with_a_non_finite_metric_heads_the_worst_runs(bad: float) -> None:
    c, table = _table({2: bad})
    a = analyse(table, c)
    assert [w["run"] for w in a["worst"]] == [2, 5, 4], a["worst"]
    g = a["groups"][0]["metrics"]["pos_rmse_m"]
    assert g["nonfinite"] == 1
    assert g["max"] == 0.05 and g["p50"] == pytest.approx(0.03)  # the quantiles of the finite runs


def test_the_report_names_the_run_whose_metric_is_nan(tmp_path: Path) -> None:
    from hmodquad.sim.sweep_report import write_outputs

    c, table = _table({2: math.nan, 4: -math.inf})
    summary = {"runs": 6, "executed": 6, "cached": 0, "failed": 0, "wall_s": 1.0, "workers": 1}
    _, a = write_outputs(table, c, summary, tmp_path)
    assert [w["run"] for w in a["worst"]] == [2, 4, 5]  # non-finite first (in run order), then the largest
    report = (tmp_path / "report.md").read_text()
    assert "- run 2 (helix4): pos_rmse_m nan (not finite)" in report, report
    assert "- run 4 (helix4): pos_rmse_m -inf (not finite)" in report
    assert "(and 2 not finite)" in report
