"""fly's battery guard (host/battery_guard.py): no take-off on a low battery, a landing before a module's
pack gives out; through stock cflib and the bridge's simulated batteries."""

from __future__ import annotations

import math
import threading
import time
from pathlib import Path

import pytest
from bridge_thread import served

from hmodquad.battery_guard import LOW_READINGS, BatteryGuard, BatteryLow, PowerReading, low_voltages


class Readings:
    """What the transport's log block last gave, per module; each set() a new sample."""

    def __init__(self, n: int, vbat: float = 7.8) -> None:
        self.r: list[PowerReading | None] = [PowerReading(vbat, 0, 1) for _ in range(n)]

    def set(self, i: int, vbat: float, state: int | None = 0) -> None:
        old = self.r[i]
        self.r[i] = PowerReading(vbat, state, 1 if old is None else old.count + 1)

    def __call__(self) -> list[PowerReading | None]:
        return list(self.r)


def guard(r: Readings, low: float | None = 6.4) -> BatteryGuard:
    return BatteryGuard([f"m{i + 1}" for i in range(len(r.r))], [low] * len(r.r), r)


def test_a_module_low_before_arming_is_not_flown_and_named() -> None:
    r = Readings(4)
    guard(r).check_before_arming()  # all good
    r.set(2, 6.35)
    with pytest.raises(BatteryLow, match=r"^module 3 \(m3\) battery low \(6.35 V, at or below its low voltage 6.40 V\): not flown"):
        guard(r).check_before_arming()
    r.set(2, 7.0, state=3)  # the firmware says low power, whatever the voltage now (it judged 5 s of them)
    with pytest.raises(BatteryLow, match=r"module 3 \(m3\) battery low \(pm.state low power at 7.00 V\)"):
        guard(r).check_before_arming()


def test_in_flight_one_low_reading_is_a_dip_two_in_a_row_land() -> None:
    r = Readings(2)
    g = guard(r)
    r.set(1, 6.3)  # the rotors spinning up
    g.check_in_flight()
    g.check_in_flight()  # the same sample judged again (the check runs at 10 Hz, the log at 1): still one
    r.set(1, 6.6)
    g.check_in_flight()  # recovered: the count starts over
    for k in range(LOW_READINGS - 1):
        r.set(1, 6.2)
        g.check_in_flight()
    r.set(1, 6.1)
    with pytest.raises(BatteryLow, match=rf"module 2 \(m2\) battery low \(6.10 V, at or below its low voltage 6.40 V, "
                                         rf"{LOW_READINGS} readings in a row\): landing"):  # fmt: skip
        g.check_in_flight()
    assert g.lowest == [7.8, 6.1]


def test_in_flight_the_firmwares_low_power_state_lands_at_once() -> None:
    r = Readings(2)
    g = guard(r, low=None)  # no low voltage known: the firmware's state alone
    r.set(0, 5.0)
    g.check_in_flight()  # no voltage rule without a low voltage
    r.set(0, 6.9, state=3)
    with pytest.raises(BatteryLow, match=r"module 1 \(m1\) battery low \(pm.state low power at 6.90 V\): landing"):
        g.check_in_flight()


@pytest.mark.parametrize("vbat", [math.nan, math.inf, -1.0, 0.0])
def test_a_reading_that_is_not_a_voltage_is_no_reading(vbat: float) -> None:
    r = Readings(1)
    g = guard(r)
    for _ in range(3):
        r.set(0, vbat)
        g.check_in_flight()
    g.check_before_arming()
    assert g.lowest == [None]


def test_no_reading_yet_and_a_stalled_log_judge_nothing() -> None:
    r = Readings(2)
    r.r[0] = None  # a module whose firmware logs no pm.vbat
    g = guard(r)
    g.check_before_arming()
    r.set(1, 6.0)
    g.check_in_flight()
    for _ in range(5):  # the log block stalls on the low sample: one reading, not five
        g.check_in_flight()


def test_the_low_voltage_is_the_boards_parameter_else_the_structure_files_board() -> None:
    params = {0: 3.4, 1: None, 2: math.nan, 3: None}
    assert low_voltages(4, ["cf2", "bolt", "bolt", None], params.get) == [3.4, 6.4, 6.4, None]


def _fly_bolt_rect6(tmp_path: Path, *, battery=None, imperfections=None, duration_s: float = 4.0,  # type: ignore[no-untyped-def]
                    on_status=None, guarded: bool = True):  # fmt: skip
    """fly() over stock cflib to the bridge serving examples/rect6-bolt.yaml (Bolt boards: low voltage 6.4 V),
    with the guard as cmd_fly builds it; (report, bridge, lines said)."""
    from hmodquad.cflib_transport import CflibTransport
    from hmodquad.commander import Commander
    from hmodquad.fly import FlyOptions, fly
    from hmodquad.mocap import open_source
    from hmodquad.sim.bridge import Bridge
    from hmodquad.sim.bridge_session import free_port_base
    from hmodquad.structure_file import load_structure_file
    from hmodquad.trajectory_spec import parse_trajectory_spec

    spec = load_structure_file(Path(__file__).resolve().parents[1] / "examples" / "rect6-bolt.yaml")
    mav = free_port_base(1)
    b = Bridge(spec, port=free_port_base(len(spec.modules) + 1), mocap_out=f"udpout:127.0.0.1:{mav}",
               battery=battery, imperfections=imperfections)  # fmt: skip
    said: list[str] = []

    def status(text: str) -> None:
        said.append(text)
        if on_status is not None:
            on_status(text, b)

    with served(b, join_s=5):
        source = open_source(f"mavlink:udpin:127.0.0.1:{mav}", latency_us=10_000)
        transport = CflibTransport(b.uris, cache_dir=tmp_path / "cache")
        try:
            lows = low_voltages(len(spec.modules), [m.params.board for m in spec.modules], transport.low_voltage)
            g = BatteryGuard([m.name for m in spec.modules], lows, transport.power)
            commander = Commander(transport, spec, mocap=source.stream)
            report = fly(commander, source.stream, parse_trajectory_spec("hover:z=0.8"),
                         FlyOptions(duration_s=duration_s, takeoff_s=2), platform_arm=transport.platform_arm,
                         lost_links=transport.lost_links, status=status, battery_guard=g if guarded else None)  # fmt: skip
        finally:
            transport.close()
            source.close()
            time.sleep(0.2)
    return report, b, said


def test_fly_does_not_take_off_with_one_module_low(tmp_path: Path) -> None:
    """Module 3's pack reads 6.3 V on the floor (a Bolt's low voltage is 6.4 V): not flown, nothing armed, named."""
    report, b, said = _fly_bolt_rect6(tmp_path, battery=lambda i: 6.3 if i == 2 else 7.8)
    assert report.outcome.startswith("module 3 (m3) battery low (6.30 V, at or below its low voltage 6.40 V): not flown"), report.outcome
    assert not any(line.startswith("t ") for line in said), said  # never started
    assert not any(e.platform_armed for e in b.endpoints)
    assert all(m.status().mode in ("synced", "configured") for m in b.modules), [m.status().mode for m in b.modules]
    assert b.world._w.on_ground
    assert report.modules[2].vbat_min_v == pytest.approx(6.3, abs=1e-6)


def test_fly_lands_when_a_modules_pack_sags_below_its_low_voltage_in_flight(tmp_path: Path) -> None:
    """Module 2's pack drops to 6.2 V a second into the flight: two readings later (1-2 s) fly lands, long before the
    firmware's 5 s to low power (and the 5 s after that to the shutdown of a firmware built with auto
    shutdown); every module down and disarmed."""
    sagged = threading.Event()

    def on_status(text: str, b: object) -> None:
        if text.startswith("t ") and float(text.split()[1]) > 1.0:
            sagged.set()

    report, b, said = _fly_bolt_rect6(tmp_path, battery=lambda i: 6.2 if i == 1 and sagged.is_set() else 7.8,
                                      duration_s=12.0, on_status=on_status)  # fmt: skip
    assert report.outcome.startswith("module 2 (m2) battery low (6.20 V, at or below its low voltage 6.40 V, 2 readings "
                                     "in a row): landing"), report.outcome  # fmt: skip
    assert report.flown_s < 8.0, report.flown_s  # not the 14 s of the program
    assert not any(e.platform_armed for e in b.endpoints)
    assert b.world._w.on_ground
    assert [m.vbat_min_v for m in report.modules] == pytest.approx([7.8, 6.2, 7.8, 7.8], abs=1e-6)
