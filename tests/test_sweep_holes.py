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


# ---- the per-run time limit ----

THREE = {"flights": ["helix4"], "duration": 1.5, "runs": 3, "vary": {"mass_error": {"uniform": [0, 0.1]}}}


def _pid_alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False


def test_a_run_that_never_returns_is_a_timeout_row_and_the_campaign_goes_on(tmp_path: Path) -> None:
    """On the local cluster the CLI uses: run 1 sleeps in C (it never returns to Python); at its limit it is a
    timeout row, its worker process is gone (restarted), the other runs are flown and cached, and the
    timed-out run is not cached: the next invocation flies it, and only it."""
    from hmodquad.sim.sweep import run_campaign

    marks = tmp_path / "marks"
    marks.mkdir()

    def fly(run):  # pickled by value to the worker: a local function
        import os as _os
        import time as _time

        from hmodquad.sim.campaign_run import code_version as _code

        (marks / f"{run.index}.{_os.getpid()}").touch()
        if run.index == 1 and not (marks / "let-it-finish").exists():
            _time.sleep(3600)  # stuck outside Python: no check inside the run could stop it
        return {"code": _code(), "worker": f"w:{_os.getpid()}", "status": "ok", "error": "", "modes": [],
                "metrics": {"pos_rmse_m": 0.01 * (run.index + 1)}, "run_wall_s": 0.0}  # fmt: skip

    c = parse_campaign(THREE, "c.yaml", Path("."))
    cache = tmp_path / "cache"
    t0 = time.monotonic()
    r = run_campaign(c, cache, workers=1, run_timeout_s=2.0, fly=fly)
    wall = time.monotonic() - t0
    table = r.table
    assert list(table["status"]) == ["ok", "timeout", "ok"], table[["status", "error"]]
    error = table["error"][1]
    assert error.startswith("timeout: no result within the run's limit of 2 s of wall clock") and "restarted" in error, error
    assert (r.timed_out, r.executed, r.failed, r.lost) == (1, 2, 1, 0)
    assert len(list(cache.glob("*/*.json"))) == 2  # the timed-out run is not cached
    hung = [int(p.name.split(".")[1]) for p in marks.glob("1.*")]
    assert len(hung) == 1 and not _pid_alive(hung[0]), "the stuck worker process is still running"
    assert wall < 60, wall
    print(f"campaign with one stuck run: {wall:.1f} s")

    (marks / "let-it-finish").touch()
    again = run_campaign(c, cache, workers=1, run_timeout_s=2.0, fly=fly)
    assert (again.executed, again.cached, again.timed_out) == (1, 2, 0)
    assert list(again.table["status"]) == ["ok"] * 3 and list(again.table["from_cache"]) == [True, False, True]
