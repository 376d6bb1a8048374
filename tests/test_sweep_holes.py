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


@pytest.mark.parametrize("workers", [1, 2])
def test_a_run_that_never_returns_is_a_timeout_row_and_the_campaign_goes_on(tmp_path: Path, workers: int) -> None:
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
    r = run_campaign(c, cache, workers=workers, run_timeout_s=2.0, fly=fly)
    wall = time.monotonic() - t0
    table = r.table
    assert list(table["status"]) == ["ok", "timeout", "ok"], table[["status", "error"]]
    error = table["error"][1]
    assert error.startswith("timeout: no result within the run's limit of 2 s of wall clock") and error.endswith("its worker process was restarted to stop it"), error
    assert (r.timed_out, r.executed, r.failed, r.lost, r.workers) == (1, 2, 1, 0, workers)
    assert len(list(cache.glob("*/*.json"))) == 2  # the timed-out run is not cached
    hung = [int(p.name.split(".")[1]) for p in marks.glob("1.*")]
    assert len(hung) == 1 and not _pid_alive(hung[0]), "the stuck worker process is still running"
    assert wall < 60, wall
    print(f"campaign with one stuck run on {workers} worker(s): {wall:.1f} s")

    (marks / "let-it-finish").touch()
    again = run_campaign(c, cache, workers=1, run_timeout_s=2.0, fly=fly)
    assert (again.executed, again.cached, again.timed_out) == (1, 2, 0)
    assert list(again.table["status"]) == ["ok"] * 3 and list(again.table["from_cache"]) == [True, False, True]


def test_the_cli_gives_up_a_real_run_at_its_limit(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """hmodquad sweep as a user runs it: a 600 s flight (about 10 s of wall clock on a quiet machine: helix4 flies at
    some 60 x real time) cannot be flown in 1 s: exit 0, a timeout row in the table, the report and the summary,
    and nothing cached. The file's run_timeout gives way to --run-timeout."""
    import json

    import pandas as pd

    from hmodquad.cli import main

    path = tmp_path / "c.yaml"
    # two rows with one key (seed and world fixed): one flight, given up once, fills both
    path.write_text("flights: [helix4]\nduration: 600\nruns: 2\nset: {seed: 4}\nimperfections: ideal\nrun_timeout: 6000\n")
    out = tmp_path / "out"
    code = main(["sweep", str(path), "--out", str(out), "--workers", "1", "--run-timeout", "1", "--json"])
    stdout, err = capsys.readouterr()
    assert code == 0, err
    summary = json.loads(stdout)
    assert (summary["timed_out"], summary["failed"], summary["executed"], summary["lost"]) == (1, 2, 0, 0), summary
    table = pd.read_parquet(out / "runs.parquet")
    assert list(table["status"]) == ["timeout"] * 2 and "limit of 1 s of wall clock" in table["error"][0]
    assert "timeout: timeout: no result within the run's limit of 1 s" in (out / "report.md").read_text()
    assert not list((out / "cache").glob("*/*.json"))


@pytest.mark.parametrize(("value", "in_yaml"), [("0", "0"), ("-1", "-1"), ("nan", ".nan"), ("inf", ".inf"), ("1e9", "1.0e+9")])
def test_a_bad_run_timeout_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str], value: str, in_yaml: str) -> None:
    from hmodquad.cli import main

    path = tmp_path / "c.yaml"
    path.write_text("flights: [helix4]\nruns: 1\n")
    assert main(["sweep", str(path), "--run-timeout", value]) == 2
    assert "--run-timeout must be in (0, 604800] s" in capsys.readouterr().err
    path.write_text(f"flights: [helix4]\nruns: 1\nrun_timeout: {in_yaml}\n")
    assert main(["sweep", str(path)]) == 2
    err = capsys.readouterr().err
    assert "run_timeout: must be" in err and err.count("\n") == 1, err


def test_the_default_run_timeout_follows_the_duration() -> None:
    c = parse_campaign({"flights": [{"experiment": "helix4", "duration": 10}, "rect5"], "runs": 2}, "c.yaml", Path("."))
    assert [c.timeout_for(r.duration_s) for r in c.plan()] == [60 + 10 * 10, 60 + 10 * 22]
    c = parse_campaign({"flights": ["helix4"], "runs": 1, "run_timeout": 30}, "c.yaml", Path("."))
    assert c.timeout_for(20) == 30
