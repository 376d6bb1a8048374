"""Review of issues 15/16's follow-ups (branches canbusoff, sweepholes): the holes found, one test each."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from hmodquad.sim.campaign import parse_campaign
from hmodquad.sim.sweep import build_table

# ---- sweep: NaN / inf metrics ----

MIXED = {"flights": ["helix4"], "duration": 1.5, "runs": 8, "vary": {"mass_error": {"uniform": [0, 0.1]}},
         "metrics": ["pos_rmse_m", "pos_max_m", "att_rmse_deg"], "worst": 3}  # fmt: skip


def _mixed_table(bad: dict[tuple[int, str], float]):
    """MIXED's runs, all ok, run i's metrics (i + 1) / 100 except those in bad."""
    c = parse_campaign(MIXED, "c.yaml", Path("."))
    plan = c.plan()
    keys = [f"{i:064x}" for i in range(len(plan))]
    results = {k: {"status": "ok", "error": "", "metrics": {m: bad.get((i, m), (i + 1) / 100) for m in c.metrics}, "modes": []}
               for i, k in enumerate(keys)}  # fmt: skip
    return c, build_table(c, plan, keys, results)


def _strict(text: str):
    def refuse(word: str):
        raise ValueError(f"not JSON: {word}")

    return json.loads(text, parse_constant=refuse)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf], ids=["nan", "inf", "-inf"])
def test_summary_json_is_strict_json_when_a_worst_run_has_a_non_finite_metric(tmp_path: Path, bad: float) -> None:
    """A non-finite metric now heads the worst runs, so summary.json carries it: written as NaN/Infinity it
    is no JSON (jq, a browser, pandas.read_json refuse it); --json's summary already says null."""
    from hmodquad.sim.sweep_report import write_outputs

    c, table = _mixed_table({(2, "pos_rmse_m"): bad, (5, "pos_max_m"): bad, (6, "att_rmse_deg"): bad})
    summary = {"runs": 8, "executed": 8, "cached": 0, "failed": 0, "wall_s": 1.0, "workers": 1}
    files, a = write_outputs(table, c, summary, tmp_path)
    assert a["worst"][0]["run"] == 2
    data = _strict((tmp_path / "summary.json").read_text())
    assert data["worst"][0]["run"] == 2 and data["worst"][0]["pos_rmse_m"] is None
    for m in ("pos_max_m", "att_rmse_deg"):
        assert data["groups"][0]["metrics"][m]["nonfinite"] == 1
    assert {p.name for p in files} >= {"sensitivity.png", "report.md", "summary.json"}


# ---- CAN: a dead bus on a clock that stands still ----


class _FrozenClock:
    """A bus clock that does not move (a simulator stalled, a clock source that stopped)."""

    def now_us(self) -> int:
        return 5_000_000

    def wait(self, timeout_s: float) -> None:
        pass


def test_sends_that_fail_for_ever_on_a_clock_that_stands_still_end_the_bus() -> None:
    """The threshold is time between failures; on a clock that stands still, a dead bus was never lost:
    any number of failed sends, each one frame silently gone. Consecutive failures are bounded too."""
    import can

    from hmodquad import protocol as P
    from hmodquad.can_transport import CanBusError, CanTransport

    from can.interfaces.virtual import VirtualBus

    class DeadBus(VirtualBus):  # type: ignore[misc]
        def send(self, msg, timeout=None):
            raise can.CanOperationError("Transmit buffer full")

    t = CanTransport(DeadBus(channel="review1516-frozen"), 1, name="can://virtual/frozen", clock=_FrozenClock())
    try:
        with pytest.raises(CanBusError, match="can://virtual/frozen: cannot send: Transmit buffer full"):
            for _ in range(100_000):
                t.send(0, P.Arm().encode())
        assert t.errors["cannot send: Transmit buffer full"] < 100_000
    finally:
        t.close()


# ---- CAN: hmodquad fly's exit code and one line before anything is armed ----


def test_fly_over_a_bus_that_goes_off_while_synchronising_exits_2_with_one_line(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    """The docs' claim (exit 2, one line) was shown only at fly()'s level: here through hmodquad fly itself."""
    from types import SimpleNamespace

    from can_flight import CanFlight
    from test_can_link_lost import _bus_off

    from hmodquad.cli import main
    from hmodquad.commander import Commander

    f = CanFlight()
    sync = Commander.sync

    def sync_then_cut(self, *a, **k):
        _bus_off(f)
        return sync(self, *a, **k)

    monkeypatch.setattr(Commander, "sync", sync_then_cut)
    monkeypatch.setattr("hmodquad.cli._open_can", lambda uri, spec, args: f.transport)
    monkeypatch.setattr("hmodquad.mocap.open_source", lambda text, latency_us=0: SimpleNamespace(stream=f.poses, close=lambda: None))
    try:
        code = main(["fly", "rect5", "--uris", "can://virtual/sim", "--mocap", "simulated", "--duration", "4",
                     "--takeoff", "1.5", "--out", str(tmp_path)])  # fmt: skip
        modes = [m.status().mode for m in f.network.modules]
    finally:
        f.close()
    out, err = capsys.readouterr()
    assert code == 2, (code, err)
    lines = err.strip().splitlines()  # not a terminal: the status lines are lines, the error the one last
    assert lines[-1] == f"hmodquad: error: {f.transport.name}: bus-off" and "Traceback" not in err, err
    assert sum(line.startswith("hmodquad:") for line in lines) == 1, err
    assert all(m in ("configured", "synced") for m in modes), modes


@pytest.mark.parametrize("design", ["one-at-a-time", "random"])
def test_a_metric_nan_in_every_run_and_inf_in_another_still_gives_the_report(tmp_path: Path, design: str) -> None:
    """The plots and the report over a metric with no finite value at all (the fit got no point and
    raised: reshape of an empty array, the whole report lost), another with an inf among numbers."""
    from hmodquad.sim.sweep_report import write_outputs

    data = {**MIXED, "design": design, "runs": 9,
            "vary": {"mass_error": {"uniform": [0, 0.1]}, "rotor_thrust_error": {"uniform": [0, 0.05]}}}  # fmt: skip
    c = parse_campaign(data, "c.yaml", Path("."))
    plan = c.plan()
    keys = [f"{i:064x}" for i in range(len(plan))]
    results = {k: {"status": "ok", "error": "", "modes": [],
                   "metrics": {"pos_rmse_m": (i + 1) / 100, "pos_max_m": math.nan, "att_rmse_deg": math.inf if i == 3 else i}}
               for i, k in enumerate(keys)}  # fmt: skip
    table = build_table(c, plan, keys, results)
    summary = {"runs": 9, "executed": 9, "cached": 0, "failed": 0, "wall_s": 1.0, "workers": 1}
    files, a = write_outputs(table, c, summary, tmp_path)
    data = _strict((tmp_path / "summary.json").read_text())
    g = data["groups"][0]["metrics"]
    assert g["pos_max_m"]["nonfinite"] == 9 and g["pos_max_m"]["p50"] is None
    assert g["att_rmse_deg"]["nonfinite"] == 1 and g["att_rmse_deg"]["max"] == 8
    assert {p.name for p in files} >= {"distributions.png", "sensitivity.png", "report.md"}, files


@pytest.mark.parametrize("design", ["one-at-a-time", "random"])
def test_a_campaign_whose_every_run_timed_out_still_gives_the_report(tmp_path: Path, design: str) -> None:
    """--run-timeout too small for the machine: every run a timeout row. The report must say so, not raise."""
    from hmodquad.sim.sweep_report import write_outputs

    c = parse_campaign({**MIXED, "design": design}, "c.yaml", Path("."))
    plan = c.plan()
    keys = [f"{i:064x}" for i in range(len(plan))]
    results = {k: {"status": "timeout", "error": "timeout: no result within the run's limit of 0.01 s of wall clock",
                   "metrics": {}, "modes": []} for k in keys}  # fmt: skip
    table = build_table(c, plan, keys, results)
    summary = {"runs": len(plan), "executed": 0, "cached": 0, "failed": len(plan), "wall_s": 1.0, "workers": 1}
    files, a = write_outputs(table, c, summary, tmp_path)
    assert a["failed_count"] == len(plan) and a["worst"] == []
    assert "timeout: no result" in (tmp_path / "report.md").read_text()
    _strict((tmp_path / "summary.json").read_text())

