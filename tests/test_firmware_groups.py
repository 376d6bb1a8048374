"""The firmware's own groups on the bridge's endpoints (deck, pm, motor, stabilizer, sys, supervisor), as clients read them.

The names, types and meanings are crazyflie-firmware 2a18fc29's (``sim/board.py`` cites the sources); the
values a firmware-in-the-loop session reports are compared with these in ``tests/test_sitl.py``.
"""

from __future__ import annotations

import struct
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from bridge_thread import served

from hmodquad.cli import resolve_structure
from hmodquad.presets import preset_structure
from hmodquad.runtime import ModuleRuntime
from hmodquad.sim.board import (
    BOARD_LOGS,
    BOARD_PARAMS,
    LIPO_CHARGE_CURVE_V,
    EmulatedBoard,
    battery_level_percent,
    motor_ratios,
)
from hmodquad.sim.bridge import Bridge
from hmodquad.sim.bridge_session import free_port_base
from hmodquad.sim.endpoint import PARAM, PARAM_NOT_FOUND, CrazyflieEndpoint, packet
from hmodquad.sim.module_vars import NAME_LIMIT, PARAMS, Power
from hmodquad.sim.world import Imperfections

# what cfclient reads on connect (its FlightTab, main window and pose logger), by name
CFCLIENT_DECKS = ("bcFlow", "bcFlow2", "bcLighthouse4", "bcLoco", "bcDWM1000", "bcZRanger", "bcZRanger2")
CFCLIENT_LOGS = ("pm.vbat", "pm.state", "stabilizer.thrust", "motor.m1", "motor.m2", "motor.m3", "motor.m4",
                 "sys.canfly", "supervisor.info")  # fmt: skip


@pytest.fixture
def bolt() -> Iterator[Bridge]:
    with served(Bridge(preset_structure("rect5"), port=free_port_base(2), imperfections=Imperfections.ideal(),
                       battery=lambda i: 7.9 - 0.1 * i), join_s=5) as b:  # fmt: skip
        yield b


def _connect(uri: str, cache: Path):  # type: ignore[no-untyped-def]
    from cflib.crazyflie import Crazyflie
    from cflib.crazyflie.syncCrazyflie import SyncCrazyflie

    from hmodquad.cflib_transport import _init_drivers

    _init_drivers()
    scf = SyncCrazyflie(uri, cf=Crazyflie(rw_cache=str(cache)))
    scf.open_link()
    deadline = time.monotonic() + 5
    while not scf.is_params_updated() and time.monotonic() < deadline:
        time.sleep(0.01)
    assert scf.is_params_updated()
    return scf


def _log_once(scf, names: tuple[str, ...]) -> dict[str, float]:  # type: ignore[no-untyped-def]
    from cflib.crazyflie.log import LogConfig
    from cflib.crazyflie.syncLogger import SyncLogger

    conf = LogConfig(f"fw{time.monotonic_ns()}", 50)
    for n in names:
        conf.add_variable(n)
    with SyncLogger(scf, conf) as logger:
        for _, data, _ in logger:
            return dict(data)
    raise AssertionError("no log packet")


def test_stock_cflib_reads_the_firmware_groups_with_the_firmwares_types(bolt: Bridge, tmp_path: Path) -> None:
    scf = _connect(bolt.uris[1], tmp_path)
    try:
        cf = scf.cf
        decks = cf.param.values["deck"]
        assert set(CFCLIENT_DECKS) <= set(decks) and all(int(v) == 0 for v in decks.values())  # no deck attached
        assert len(decks) == len(BOARD_PARAMS) == 18
        for name in decks:
            element = cf.param.toc.get_element_by_complete_name(f"deck.{name}")
            assert element.ctype == "uint8_t" and element.access == element.RO_ACCESS
        toc = cf.log.toc
        types = {"pm.vbat": "float", "pm.state": "int8_t", "stabilizer.thrust": "float", "motor.m1": "uint16_t",
                 "sys.canfly": "uint8_t", "supervisor.info": "uint16_t"}  # fmt: skip
        for name, ctype in types.items():
            assert toc.get_element_by_complete_name(name).ctype == ctype, name
        disarmed = _log_once(scf, CFCLIENT_LOGS)
        assert disarmed["pm.vbat"] == pytest.approx(7.8, abs=1e-6)  # module 2's battery hook
        assert disarmed["pm.state"] == 0  # on battery, above the Bolt's 6.4 V
        assert disarmed["sys.canfly"] == 0 and disarmed["supervisor.info"] == 0x0201  # can arm; no HL trajectory
        assert all(disarmed[f"motor.m{j}"] == 0 for j in range(1, 5))
        cf.supervisor.send_arming_request(True)
        deadline = time.monotonic() + 2
        while not bolt.endpoints[1].platform_armed and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(0.05)  # the board's view refreshes at 100 Hz
        armed = _log_once(scf, CFCLIENT_LOGS)
        assert armed["sys.canfly"] == 1 and armed["supervisor.info"] == 0x020A  # armed, can fly
        assert all(armed[f"motor.m{j}"] == 0 for j in range(1, 5))  # nobody flies it: the module commands 0
    finally:
        scf.close_link()


def test_cf2_like_endpoints_arm_themselves_and_report_a_1s_pack(tmp_path: Path) -> None:
    with served(Bridge(preset_structure("rect5"), port=free_port_base(2), imperfections=Imperfections.ideal(),
                       requires_arming=False), join_s=5) as b:  # fmt: skip
        scf = _connect(b.uris[0], tmp_path)
        try:
            data = _log_once(scf, ("pm.vbat", "sys.canfly", "supervisor.info"))
        finally:
            scf.close_link()
        assert data["pm.vbat"] == pytest.approx(4.2, abs=1e-6)
        assert data["sys.canfly"] == 1 and data["supervisor.info"] == 0x020E  # armed, auto-arm, can fly


def test_a_refused_write_is_echoed_with_the_written_value_and_reads_back_the_kept_one(bolt: Bridge, tmp_path: Path) -> None:
    """param_logic.c: the write is echoed before the callback restores the old value; only a read shows it."""
    module = bolt.modules[0]
    kept = module.gains().kp[0]
    scf = _connect(bolt.uris[0], tmp_path)
    try:
        cf, seen = scf.cf, []
        cf.param.add_update_callback(group="hmqGain", name="kp_x", cb=lambda _n, v: seen.append(float(v)))
        cf.param.set_value("hmqGain.kp_x", -1.0)  # a negative gain: the core refuses it
        deadline = time.monotonic() + 2
        while not seen and time.monotonic() < deadline:
            time.sleep(0.01)
        assert seen[:1] == [-1.0]  # the echo: cflib now believes -1
        assert float(cf.param.get_value("hmqGain.kp_x")) == -1.0
        assert module.gains().kp[0] == kept
        cf.param.request_param_update("hmqGain.kp_x")
        deadline = time.monotonic() + 2
        while len(seen) < 2 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert seen[1] == pytest.approx(kept)  # reading it again shows the value in effect
    finally:
        scf.close_link()


def test_endpoint_parameter_answers_follow_param_logic() -> None:
    m = ModuleRuntime()
    e = CrazyflieEndpoint(m, lambda _d: None)
    kp_x = next(k for k, p in enumerate(PARAMS) if p.full_name == "hmqGain.kp_x")
    index = next(k for k, p in enumerate(PARAMS) if p.full_name == "hmq.index")
    deck = len(PARAMS)  # the board's parameters follow the app's
    written = struct.pack("<Hf", kp_x, -1.0)
    assert e.handle(packet(PARAM, 2, written), 0.0) == [packet(PARAM, 2, written)]  # the value written, echoed
    assert m.gains().kp[0] > 0
    read = e.handle(packet(PARAM, 1, struct.pack("<H", kp_x)), 0.0)[0]
    assert struct.unpack("<HBf", read[1:]) == (kp_x, 0, pytest.approx(m.gains().kp[0]))
    assert e.handle(packet(PARAM, 2, struct.pack("<HB", index, 3)), 0.0) == []  # read-only: no answer at all
    assert e.handle(packet(PARAM, 2, struct.pack("<HB", deck, 1)), 0.0) == []
    assert e.handle(packet(PARAM, 1, struct.pack("<H", deck)), 0.0) == [packet(PARAM, 1, struct.pack("<HBB", deck, 0, 0))]
    unknown = 5000
    assert e.handle(packet(PARAM, 2, struct.pack("<Hf", unknown, 1.0)), 0.0) == [
        packet(PARAM, 2, struct.pack("<HB", unknown, PARAM_NOT_FOUND))]  # fmt: skip
    assert e.handle(packet(PARAM, 1, struct.pack("<H", unknown)), 0.0) == [packet(PARAM, 1, struct.pack("<HB", unknown, 2))]
    assert e.counters.dropped == 0


def test_board_names_fit_the_firmware_limit() -> None:
    names = [v.full_name for v in (*BOARD_PARAMS, *BOARD_LOGS)]
    assert len(set(names)) == len(names)
    assert all(len(n) <= NAME_LIMIT for n in names)


def test_battery_level_follows_the_firmwares_lipo_table() -> None:
    """pmBatteryChargeFromVoltage: the index of the first table voltage at or above vbat, 9 above the top."""
    assert battery_level_percent(2.9) == 0 and battery_level_percent(3.0) == 0
    for k, v in enumerate(LIPO_CHARGE_CURVE_V):
        assert battery_level_percent(v) == 10 * k
        if k < 9:
            assert battery_level_percent(v + 1e-3) == 10 * (k + 1)
    assert battery_level_percent(8.4) == 90  # a 2S Bolt's pack reads 90 %: the firmware's table is per cell


def test_pm_is_the_power_hooks_at_each_look() -> None:
    """pm.vbat and pm.state are the simulated battery's (sim/actuators.py decides low power, tested in
    test_actuators.py): the board reads its hook at every look and keeps no state of its own."""
    p = [Power(8.0, 0)]
    board = EmulatedBoard(False, lambda: p[0])
    status = ModuleRuntime().status()
    assert (board.update(0.0, True, (0, 0, 0, 0), status).vbat, board.update(0.0, True, (0, 0, 0, 0), status).pm_state) == (8.0, 0)
    p[0] = Power(6.3, 3)
    s = board.update(10.0, True, (0, 0, 0, 0), status)
    assert (s.vbat, s.pm_state) == (6.3, 3)
    p[0] = Power(6.5, 0)
    assert board.update(20.0, True, (0, 0, 0, 0), status).pm_state == 0


def test_flying_is_thrust_within_the_last_two_seconds_and_ratios_are_the_firmwares() -> None:
    board = EmulatedBoard(False, lambda: Power(8.4, 0))
    status = ModuleRuntime().status()
    assert not board.update(0.0, True, (0, 0, 0, 0), status).is_flying
    assert board.update(10.0, True, (1, 0, 0, 0), status).info & 0x0010
    assert board.update(2009.0, True, (0, 0, 0, 0), status).is_flying
    assert not board.update(2010.0, True, (0, 0, 0, 0), status).is_flying
    assert motor_ratios([0.5, -0.1, 1.2, 1e-6], locked=False) == (32767, 0, 65535, 0)  # f * 65535, truncated
    assert motor_ratios([0.5, 0.5, 0.5, 0.5], locked=True) == (0, 0, 0, 0)  # motorsStop()


def test_the_supervisors_timeouts_disarm_a_board_that_requires_arming() -> None:
    """supervisor_state_machine.c (2a18fc29): armed 30 s without flying (the preflight timeout), or landed (no
    motor above the idle for 2 s after flying) for 3 s (the landed timeout), and the platform disarms. Flying
    is a motor above powerDist.idleThrust: a Bolt's armed motors at their idle 7000 are not."""
    status = ModuleRuntime().status()
    bolt = EmulatedBoard(False, lambda: Power(8.4, 0), idle=7000)
    assert not bolt.update(0.0, True, (7000, 7000, 0, 0), status).is_flying  # at the idle: not flying
    assert not bolt.update(30_000.0, True, (0,) * 4, status).timed_out
    assert bolt.update(30_001.0, True, (0,) * 4, status).timed_out  # the preflight timeout
    assert not bolt.update(30_002.0, False, (0,) * 4, status).timed_out  # disarmed: nothing runs
    assert not bolt.update(40_000.0, True, (0,) * 4, status).timed_out  # armed again: the timeout starts over
    assert bolt.update(40_010.0, True, (7001, 0, 0, 0), status).is_flying  # above the idle
    assert not bolt.update(69_000.0, True, (9000,) * 4, status).timed_out  # flying: no timeout however long
    # above the idle last at 69.0 s: flying 2 s more, then landed; 3 s after that, disarmed
    assert bolt.update(70_999.0, True, (7000,) * 4, status).is_flying
    assert not bolt.update(71_000.0, True, (7000,) * 4, status).is_flying
    assert not bolt.update(74_000.0, True, (0,) * 4, status).timed_out
    assert bolt.update(74_001.0, True, (0,) * 4, status).timed_out
    # landed, flying again before the timeout, landed again: the timeout runs from the second landing
    bolt.update(80_000.0, True, (0,) * 4, status)
    bolt.update(80_010.0, True, (9000,) * 4, status)
    assert not bolt.update(82_020.0, True, (0,) * 4, status).is_flying  # landed at 82.02 s
    assert bolt.update(84_000.0, True, (9000,) * 4, status).is_flying  # flying again
    assert not bolt.update(90_000.0, True, (9000,) * 4, status).timed_out
    assert not bolt.update(92_000.0, True, (0,) * 4, status).is_flying  # landed again at 92 s
    assert not bolt.update(95_000.0, True, (0,) * 4, status).timed_out  # 13 s after the first landing
    assert bolt.update(95_001.0, True, (0,) * 4, status).timed_out  # 3 s after the second



def test_a_board_that_arms_itself_withdraws_the_motors_at_each_timeout_and_arms_itself_again() -> None:
    """A CF2's supervisor (2a18fc29; through the firmware in the loop built to arm itself supervisor.info reads
    0xE, then 0x4, 0x7, 0x6 for 40 ms each, then 0xE): at the preflight timeout PreFlChecksNotPassed and
    PreFlChecksPassed (it arms itself), 80 ms with the motors not allowed, Arming, then ReadyToFly, its
    timeout from there; at the landed timeout Reset first, 120 ms."""
    status = ModuleRuntime().status()
    cf2 = EmulatedBoard(True, lambda: Power(4.0, 0))
    times = (0.0, 30_000.0, 30_001.0, 30_040.0, 30_041.0, 30_081.0, 30_121.0, 60_121.0, 60_122.0)
    looks = [cf2.update(t, True, (0,) * 4, status) for t in times]
    assert [s.info & 0xFF for s in looks] == [0xE, 0xE, 0x4, 0x4, 0x7, 0x6, 0xE, 0xE, 0x4]
    assert [s.rearming for s in looks] == [False, False, True, True, True, False, False, False, True]
    assert not any(s.timed_out for s in looks)  # never disarmed for good
    cf2.update(70_000.0, True, (9000,) * 4, status)  # flying: no timeout however long
    assert not cf2.update(71_000.0, True, (9000,) * 4, status).rearming
    assert not cf2.update(73_000.0, True, (0,) * 4, status).is_flying  # landed at 73 s
    assert not cf2.update(76_000.0, True, (0,) * 4, status).rearming
    landed = [cf2.update(t, True, (0,) * 4, status) for t in (76_001.0, 76_041.0, 76_081.0, 76_121.0, 76_161.0)]
    assert [s.rearm_state for s in landed] == ["Reset", "PreFlChecksNotPassed", "PreFlChecksPassed", "Arming", None]
    assert [s.rearming for s in landed] == [True, True, True, False, False]


@pytest.mark.parametrize("arms_itself", [True, False], ids=["cf2", "bolt"])
def test_an_armed_module_waits_out_its_boards_re_arm_and_is_disarmed_by_a_bolts_timeout(
        monkeypatch: pytest.MonkeyPatch, arms_itself: bool) -> None:  # fmt: skip
    """The emulated board and the runtime together, as the app glues them: a module waiting in ARMED on a board
    that arms itself stays armed across its re-arms (the grace the endpoint gives it, as the app does; without
    it the first re-arm sent it to rest); on a Bolt the same timeout disarms the platform, and the module rests."""
    import hmodquad.protocol as P
    import hmodquad.sim.board as board
    from module_driver import STEP_US, Driven

    monkeypatch.setattr(board, "PREFLIGHT_TIMEOUT_MS", 300)
    d = Driven()
    allowed = [True]  # the platform's word, told to the runtime before every step as the app and the world do
    e = CrazyflieEndpoint(d.rt, lambda data: None, requires_arming=not arms_itself,
                          on_arming=lambda a: allowed.__setitem__(0, a))  # fmt: skip
    e._arm(True)
    d.configure()
    d.sync()
    d.pose((0.0, 0.0, 0.02))
    d.step()
    assert d.ack(P.Arm()).code == 0
    withdrawn_steps = 0
    for k in range(1000):  # 2 s: a re-arm every 0.43 s
        if k % 4 == 0:
            d.pose((0.0, 0.0, 0.02))
        if k % 25 == 0:
            d.beacon()
        e.supervise(d.local_us / 1e3)
        if arms_itself and not allowed[0]:
            e._arm(True)  # a client's arming request during the re-arm: the board is not armed before it is
            assert not allowed[0]
        d.rt.set_motors_allowed(allowed[0])
        d.step()
        withdrawn_steps += not d.status().motors_allowed
    if arms_itself:
        assert e.counters.supervisor_rearms == 4 and e.counters.supervisor_disarms == 0, e.counters
        assert withdrawn_steps == e.counters.supervisor_rearms * 80_000 // STEP_US  # each 80 ms
        assert d.mode == "armed" and d.status().safety_reason == 0
    else:
        assert e.counters.supervisor_disarms == 1 and e.counters.supervisor_rearms == 0
        assert d.mode == "synced" and d.status().safety_reason == -54  # HMQ_ERR_MOTORS_STOPPED


def test_a_timeout_disarm_is_reported_at_once_and_a_new_arming_restarts_the_timeout() -> None:
    """The review's cases: after the timeout's disarm supervisor.info says disarmed at once (not 10 ms later),
    and a disarm and an arming within one 10 ms look start the preflight timeout over."""
    e = CrazyflieEndpoint(ModuleRuntime(), lambda data: None, requires_arming=True, idle=7000)
    e._arm(True)
    e.supervise(0.0)
    e.supervise(29_000.0)
    e._arm(False)
    e._arm(True)  # within the same look: before, the timer kept running from 0 s
    e.supervise(29_001.0)
    e.supervise(30_020.0)
    assert e.platform_armed and e.counters.supervisor_disarms == 0
    e.supervise(59_001.0)  # 30 s after the first look since the new arming: not yet
    assert e.platform_armed
    e.supervise(59_011.0)
    assert not e.platform_armed and e.counters.supervisor_disarms == 1
    assert e.board_state(59_012.0).info == 0x0201  # disarmed, can arm: said from the disarm on


def test_the_bridge_runs_the_supervisor_with_no_client_connected(monkeypatch: pytest.MonkeyPatch) -> None:
    """Its timeouts are the board's, whoever listens: Bolts armed and left alone disarm at the preflight timeout
    (30 s; 0.3 s here) with nobody asking for a log or the supervisor's info. Each endpoint's idle is its
    board's: a Bolt's 7000, none on boards that arm themselves."""
    import hmodquad.sim.board as board

    monkeypatch.setattr(board, "PREFLIGHT_TIMEOUT_MS", 300)
    root = Path(__file__).resolve().parents[1]
    b = Bridge(resolve_structure(str(root / "examples/rect5-bolt.yaml"))[0], port=free_port_base(2))
    try:
        assert [e.board.idle for e in b.endpoints] == [7000, 7000]
        for e in b.endpoints:
            e._arm(True)  # as the supervisor port's arming request does
        assert all(e.platform_armed for e in b.endpoints) and not any(b.peers)
        b.serve(duration_s=0.6)
        assert not any(e.platform_armed for e in b.endpoints)
        assert [e.counters.supervisor_disarms for e in b.endpoints] == [1, 1]
        assert all(b.world._w.motors_locked[i] for i in range(2))
    finally:
        b.close()
    cf2 = Bridge(preset_structure("rect5"), port=free_port_base(2))
    try:
        assert [e.board.idle for e in cf2.endpoints] == [0, 0]
    finally:
        cf2.close()


def test_the_transport_reads_back_what_it_writes(bolt: Bridge, tmp_path: Path) -> None:
    """Issue 12 fix 4: a refused write is caught by reading the parameter back, naming the value kept."""
    from hmodquad.cflib_transport import CflibTransport, ParamError

    transport = CflibTransport(bolt.uris, cache_dir=tmp_path / "cache")
    try:
        assert transport.set_param(0, "hmqGain.kp_z", 9.25) == pytest.approx(9.25)
        assert bolt.modules[0].gains().kp[2] == pytest.approx(9.25)
        kept = bolt.modules[1].gains().kp[0]
        with pytest.raises(ParamError, match=rf"hmqGain.kp_x = -1 was refused; the module keeps {kept:g}"):
            transport.set_param(1, "hmqGain.kp_x", -1.0)
        assert bolt.modules[1].gains().kp[0] == kept
        with pytest.raises(ParamError, match="no parameter supervisor.tmblChckEn"):  # an emulated board has none
            transport.set_param(0, "supervisor.tmblChckEn", 0)
        assert not transport.has_param(0, "supervisor.tmblChckEn") and transport.has_param(0, "deck.bcFlow2")
    finally:
        transport.close()


@pytest.mark.parametrize("requires_arming", [True, False])
def test_the_supervisor_ports_bitfield_is_supervisor_info(requires_arming: bool) -> None:
    """crtp_supervisor.c answers CMD_GET_STATE_BITFIELD (0x0C) with supervisorGetInfoBitfield(), the value logged
    as supervisor.info; cflib's Supervisor (is_armed, can_arm, is_auto_armed, is_flying, ...) reads only that."""
    from hmodquad.sim.endpoint import SUPERVISOR

    e = CrazyflieEndpoint(ModuleRuntime(), lambda _d: None, requires_arming=requires_arming)
    seen = []
    for now_ms, arm in ((0.0, None), (100.0, True), (200.0, False)):
        if arm is not None:
            e.handle(packet(SUPERVISOR, 1, bytes([0x01, int(arm)])), now_ms)
        (reply,) = e.handle(packet(SUPERVISOR, 0, b"\x0c"), now_ms)
        assert reply[:2] == bytes([packet(SUPERVISOR, 0, b"")[0], 0x8C])
        (bits,) = struct.unpack("<H", reply[2:])
        seen.append(bits)
        assert bits == e.board_state(now_ms).info, (now_ms, arm, hex(bits), hex(e.board_state(now_ms).info))
    print("bitfields:", [hex(b) for b in seen])
