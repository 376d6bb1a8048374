"""A CAN bus that fails while the structure flies: fly ends the flight as a lost link.

fly() runs over the simulated CAN bus in simulated time (tests/can_flight.py): the host's real
CanTransport on python-can's virtual interface, the modules and physics on the other end. Two seconds
into the flight the bus fails one of the ways python-can reports it: a bus-off error frame (as
SocketCAN sends it), the interface closed under the transport, a transmit queue that stays full. The
modules, whom the host can no longer reach, must come down on their own (failsafe: hold, blind descent,
motors off) and fly must say so, keep its report and exit with its own code.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from types import SimpleNamespace

import can
import pytest

from can_flight import CanFlight
from hmodquad.can_transport import CAN_ERR_BUSOFF, CanBusError
from hmodquad.cli import main
from hmodquad.commander import Commander
from hmodquad.fly import FlightReport, FlyOptions, fly

OPTIONS = FlyOptions(duration_s=4.0, takeoff_s=1.5)
CUT_AT_S = 2.0  # s after the start: flying the trajectory


def _bus_off(f: CanFlight) -> None:
    f.network._far_end.send(can.Message(is_error_frame=True, arbitration_id=CAN_ERR_BUSOFF, data=bytes(8)))


def _closed(f: CanFlight) -> None:
    f.transport.bus.shutdown()


def _queue_full(f: CanFlight) -> None:
    def full(msg: can.Message, timeout: float | None = None) -> None:
        raise can.CanOperationError("Transmit buffer full")

    f.transport.bus.send = full  # type: ignore[method-assign]


CUTS: dict[str, tuple[Callable[[CanFlight], None], str]] = {
    "bus-off": (_bus_off, "bus-off"),
    "closed": (_closed, "Cannot operate on a closed bus"),
    "queue full": (_queue_full, "cannot send: Transmit buffer full"),
}


def in_flight(at_s: float) -> Callable[[str, CanFlight], bool]:
    return lambda text, f: text.startswith("t ") and float(text.split()[1]) >= at_s


def fly_cut(cut: Callable[[CanFlight], None] | None, when: Callable[[str, CanFlight], bool] = in_flight(CUT_AT_S),
            ) -> tuple[FlightReport, CanFlight, list[str]]:  # fmt: skip
    """fly() with cut(flight) called at the first status line `when` accepts."""
    f = CanFlight()
    lines: list[str] = []
    done: list[bool] = []

    def status(text: str) -> None:
        lines.append(text)
        if cut is not None and not done and when(text, f):
            done.append(True)
            cut(f)

    try:
        commander = Commander(f.transport, f.spec, mocap=f.poses)
        commander.plan_streams(probes=True)
        report = fly(commander, f.poses, f.trajectory, OPTIONS, status=status)
    except BaseException:
        f.close()
        raise
    return report, f, lines


@pytest.mark.parametrize("how", list(CUTS))
def test_a_bus_that_fails_in_flight_ends_the_flight_as_a_lost_link_and_the_modules_come_down_alone(how: str) -> None:
    cut, words = CUTS[how]
    report, f, lines = fly_cut(cut)
    try:
        # a transmit queue that stays full is given up after 108 ms of retries, by when a module without poses
        # has failed safe (100 ms) and said so at once: then the failsafe comes first, the lost link after it
        lost = f"link lost: {f.transport.name}: "
        first = report.outcome.startswith(lost) or (how == "queue full" and f"; then {lost.replace(':', ' while stopping:', 1)}"
                                                    in report.outcome)  # fmt: skip
        assert first and words in report.outcome, report.outcome
        assert "fail safe" in report.link_lost and "100 ms" in report.link_lost, report.link_lost
        assert report.flown_s > 0 and len(report.track) >= 50  # the trajectory's first 0.5 s at 120 Hz, kept
        assert all(m.mode in ("flying", "failsafe") for m in report.modules), report.modules  # as last heard
        f.run_for(6.0)  # hold 1 s, blind descent at most 3 s, then motors off
        statuses = [m.status() for m in f.network.modules]
        assert all(st.mode == "failsafe" and st.failsafe_phase == 2 for st in statuses), statuses
        assert not f.motors_running() and f.world._w.pos[2] < 0.05, f.world._w.pos[2]
    finally:
        f.close()


def test_a_bus_that_fails_as_the_structure_lands_at_the_end_is_a_lost_link_too() -> None:
    report, f, lines = fly_cut(_queue_full, lambda text, f: text == "landing")
    try:
        assert report.outcome.startswith("link lost: ") and "Transmit buffer full" in report.outcome, report.outcome
        assert report.poses > 300 and report.pos_rmse_m < 0.05  # the trajectory was flown: its metrics are kept
        f.run_for(6.0)
        assert all(m.status().failsafe_phase == 2 for m in f.network.modules) and not f.motors_running()
        assert f.world._w.pos[2] < 0.05
    finally:
        f.close()


def test_a_bus_that_fails_once_the_structure_has_landed_is_reported_after_the_landing(monkeypatch: pytest.MonkeyPatch) -> None:
    """Landed, then the bus goes before fly's DISARM: the landing stands, the lost link is said after it."""
    flights: list[CanFlight] = []
    land = Commander.land

    def land_then_cut(self: Commander, wait_s: float = 10.0, **watching: object) -> None:
        land(self, wait_s, **watching)  # type: ignore[arg-type]
        _bus_off(flights[-1])

    monkeypatch.setattr(Commander, "land", land_then_cut)
    report, f, lines = fly_cut(lambda f: flights.append(f), lambda text, f: text.startswith("t "))
    try:
        assert report.outcome == f"landed; then link lost while disarming: {f.transport.name}: bus-off", report.outcome
        assert "fail safe" in report.link_lost and report.poses > 300
        f.run_for(2.0)  # on the ground, armed: the host timeout (1 s) disarms them
        assert [m.status().mode for m in f.network.modules] == ["synced", "synced"]
    finally:
        f.close()


def test_a_bus_that_fails_while_fly_stops_for_another_reason_says_both() -> None:
    """The motion capture stalls 2 s in (fly aborts and lands), then the bus fails as the landing begins."""

    stalled: list[bool] = []

    def when(text: str, f: CanFlight) -> bool:  # the stall at 2 s, the cut once fly starts its landing
        if not stalled and in_flight(CUT_AT_S)(text, f):
            stalled.append(True)
            f.world.mocap_on = False
        return text == "stopping: landing"

    report, f, lines = fly_cut(_bus_off, when)
    try:
        assert report.outcome.startswith("motion capture stalled"), report.outcome
        assert report.outcome.endswith(f"; then link lost while stopping: {f.transport.name}: bus-off"), report.outcome
        assert "fail safe" in report.link_lost
        f.run_for(6.0)
        assert not f.motors_running() and f.world._w.pos[2] < 0.05
    finally:
        f.close()


def test_one_send_that_fails_in_flight_loses_that_frame_and_the_flight_goes_on() -> None:
    """A transmit queue full for one frame (a burst the controller had not sent yet) is not a lost link."""
    failed: list[can.Message] = []

    def once(f: CanFlight) -> None:
        send = f.transport.bus.send

        def full_once(msg: can.Message, timeout: float | None = None) -> None:
            if not failed:
                failed.append(msg)
                raise can.CanOperationError("Transmit buffer full")
            send(msg, timeout)

        f.transport.bus.send = full_once  # type: ignore[method-assign]

    report, f, _ = fly_cut(once)
    try:
        assert len(failed) == 1 and report.outcome == "landed", report.outcome
        assert f.transport.errors["cannot send: Transmit buffer full"] == 1, f.transport.errors
        assert report.link_lost == ""
    finally:
        f.close()


def test_fly_over_a_bus_that_fails_in_flight_exits_3_with_one_line_and_writes_the_flight(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    """hmodquad fly itself: its CAN transport and motion capture are the simulated bus's."""
    f = CanFlight()
    done: list[bool] = []

    def cut_in_flight(now_us: int) -> None:
        since = f.flying_since_us()
        if not done and since is not None and now_us - since >= int(CUT_AT_S * 1e6):
            done.append(True)
            _queue_full(f)

    f.poses.during = cut_in_flight
    monkeypatch.setattr("hmodquad.cli._open_can", lambda uri, spec, args: f.transport)
    monkeypatch.setattr("hmodquad.mocap.open_source", lambda text, latency_us=0: SimpleNamespace(stream=f.poses, close=lambda: None))
    try:
        code = main(["fly", "rect5", "--uris", "can://virtual/sim", "--mocap", "simulated", "--duration", "4",
                     "--takeoff", "1.5", "--out", str(tmp_path), "--json"])  # fmt: skip
    finally:
        f.close()
    out, err = capsys.readouterr()
    assert done and code == 3, (code, err)
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    # the failsafe the full queue causes may be heard before the queue is given up (test above)
    lost = f"link lost: {f.transport.name}: cannot send: Transmit buffer full"
    assert err.startswith(f"hmodquad: {lost}") or (err.startswith("hmodquad: module ") and
                                                   lost.replace(":", " while stopping:", 1) in err), err  # fmt: skip
    assert "fail safe" in err
    saved = json.loads((tmp_path / "flight.json").read_text())
    printed = json.loads(out)
    assert saved["outcome"] == printed["outcome"] and "link lost" in saved["outcome"], saved
    assert "fail safe" in saved["link_lost"] and printed["can_errors"]
    assert (tmp_path / "flight.csv").exists()


def test_a_bus_that_fails_before_anything_is_armed_is_the_callers_error() -> None:
    """Synchronising clocks, nothing armed: fly lets the CanBusError out (hmodquad fly: exit 2, one line)."""
    f = CanFlight()
    lines: list[str] = []

    def status(text: str) -> None:
        lines.append(text)
        if text.startswith("synchronising clocks"):
            _bus_off(f)

    try:
        commander = Commander(f.transport, f.spec, mocap=f.poses)
        with pytest.raises(CanBusError, match=f"{f.transport.name}: bus-off"):
            fly(commander, f.poses, f.trajectory, OPTIONS, status=status)
        assert all(m.status().mode in ("configured", "synced") for m in f.network.modules)
    finally:
        f.close()
