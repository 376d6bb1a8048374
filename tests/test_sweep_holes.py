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


@pytest.mark.xfail(strict=True, reason="a NaN metric sorts last: the worst run is hidden")
@pytest.mark.parametrize("bad", [math.nan, math.inf], ids=["nan", "inf"])
def test_a_run_with_a_non_finite_metric_heads_the_worst_runs(bad: float) -> None:
    c, table = _table({2: bad})
    a = analyse(table, c)
    assert [w["run"] for w in a["worst"]] == [2, 5, 4], a["worst"]
    g = a["groups"][0]["metrics"]["pos_rmse_m"]
    assert g["nonfinite"] == 1
