"""The real Crazyflie firmware with this project's app and core in the loop (make sitl; docs/sitl.md).

These tests need a crazyflie-firmware checkout in CRAZYFLIE_BASE (they build `make sitl` first) and skip,
saying so, without one: CI has none. Most run the firmware in simulated time with the host in this process
(sim/sitl_host.py), so what they assert does not depend on how loaded the machine is; two talk to it as a
user does, over UDP paced to the wall clock (stock cflib; `hmodquad bridge --firmware` + `hmodquad fly`).
Each numbered fix is issue 12's: the app's glue, shown in the loop.
"""

from __future__ import annotations

import json
import math
import os
import signal
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

import hmodquad.protocol as P
from hmodquad.commander import Commander
from hmodquad.fly import takeoff_segment
from hmodquad.presets import preset_structure, preset_trajectory
from hmodquad.sim.board import BOARD_PARAMS, board_param_type
from hmodquad.sim.bridge_session import free_port_base, run_session
from hmodquad.sim.module_vars import LOGS, PARAMS
from hmodquad.sim.sitl import FirmwareBridge
from hmodquad.sim.sitl_host import LOGGING, CrtpHost, SimTimeLink, SimTimeTransport, header
from hmodquad.sim.world import Imperfections
from hmodquad.trajectory import Trajectory

ROOT = Path(__file__).resolve().parents[1]
MOTORS_STOPPED = -54  # HMQ_ERR_MOTORS_STOPPED
INFO_CAN_ARM, INFO_ARMED, INFO_TUMBLED, INFO_LOCKED = 0x1, 0x2, 0x20, 0x40
BOOT_S = 2.5  # the firmware's start-up and gyro calibration, simulated


@pytest.fixture(scope="module")
def firmware() -> Path:
    base = os.environ.get("CRAZYFLIE_BASE")
    if not base:
        pytest.skip("CRAZYFLIE_BASE is not set: the firmware-in-the-loop tests need a crazyflie-firmware checkout "
                    "(git clone --recursive; then make sitl CRAZYFLIE_BASE=DIR)")  # fmt: skip
    proc = subprocess.run(["make", "-s", "sitl", f"CRAZYFLIE_BASE={base}"], cwd=ROOT, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    exe = ROOT / "build" / "sitl" / "hmodquad-sitl"
    assert exe.is_file()
    return exe


@pytest.fixture(scope="module")
def firmware_auto_arm(firmware: Path) -> Path:
    """The same firmware built as a board that arms itself (make sitl SITL_ARMING=auto): a CF2's supervisor."""
    base = os.environ["CRAZYFLIE_BASE"]
    proc = subprocess.run(["make", "-s", "sitl", "SITL_ARMING=auto", f"CRAZYFLIE_BASE={base}"], cwd=ROOT,
                          capture_output=True, text=True)  # fmt: skip
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    exe = ROOT / "build" / "sitl-auto-arm" / "hmodquad-sitl"
    assert exe.is_file()
    return exe



def test_make_sitl_refuses_a_base_that_is_no_firmware_checkout(tmp_path: Path) -> None:
    """CRAZYFLIE_BASE unset: skipped (CI). Set to a folder that is no checkout (a typo): one line naming it and
    exit 2, not "skipped" with exit 0, after which the tests above would fly whatever build/sitl held before."""
    unset = subprocess.run(["make", "-s", "sitl"], cwd=ROOT, capture_output=True, text=True,
                           env={k: v for k, v in os.environ.items() if k != "CRAZYFLIE_BASE"})  # fmt: skip
    assert unset.returncode == 0 and "sitl: skipped" in unset.stdout
    wrong = subprocess.run(["make", "-s", "sitl", f"CRAZYFLIE_BASE={tmp_path}"], cwd=ROOT, capture_output=True, text=True)
    assert wrong.returncode != 0, wrong.stdout
    assert str(tmp_path) in wrong.stderr and "not a crazyflie-firmware checkout" in wrong.stderr, wrong.stderr

@dataclass
class Loop:
    bridge: FirmwareBridge
    link: SimTimeLink
    transport: SimTimeTransport
    hosts: list[CrtpHost]

    def commander(self) -> Commander:
        return Commander(self.transport, self.bridge.spec, mocap=self.bridge.world.mocap)

    def info(self, i: int) -> int:
        return self.bridge.supervisor_info(i)


@contextmanager
def loop(firmware: Path, preset: str, imperfections: Imperfections | None = None, tilt_deg: float = 0.0) -> Iterator[Loop]:
    spec = preset_structure(preset)
    bridge = FirmwareBridge(spec, firmware, port=free_port_base(len(spec.modules)),
                            imperfections=imperfections or Imperfections.ideal())  # fmt: skip
    try:
        if tilt_deg:  # a structure lying tilted on the floor (about x): what its accelerometers read
            h = math.radians(tilt_deg) / 2
            for k, v in enumerate((math.cos(h), math.sin(h), 0.0, 0.0)):
                bridge.world._w.quat[k] = v
        link = SimTimeLink(bridge)
        link.advance(BOOT_S)
        yield Loop(bridge, link, SimTimeTransport(link), [CrtpHost(link, i) for i in range(link.n)])
    finally:
        bridge.close()


def take_off(lp: Loop, trajectory: Trajectory, seconds: float, takeoff_s: float = 2.0) -> tuple[Commander, int]:
    """configure, program, sync, arm the platforms and the modules, start: what hmodquad fly does."""
    c = lp.commander()
    c.configure()
    c.upload_program([(takeoff_s, takeoff_segment(np.zeros(3), trajectory, takeoff_s)), (seconds, trajectory)])
    c.sync(4.0)
    assert all(h.arm(True) for h in lp.hosts)
    c.pump(0.3)  # the supervisor steps to a state where the motors may run
    c.arm()
    return c, c.start(0.5)


def position_errors(lp: Loop, c: Commander, trajectory: Trajectory, start_us: int, takeoff_s: float, until_s: float) -> np.ndarray:
    errors = []
    while (lp.transport.now_us() - start_us) / 1e6 < until_s:
        c.pump(0.05)
        tau = (lp.transport.now_us() - start_us) / 1e6 - takeoff_s
        if tau >= 1.0:
            pos = np.array(lp.bridge.world.pose_at(lp.transport.now_us())[0])
            errors.append(np.linalg.norm(pos - trajectory.evaluate(tau).pos))
    return np.array(errors)


# ---- what the firmware serves ----


def test_the_firmware_serves_its_own_groups_and_the_apps(firmware: Path) -> None:
    with loop(firmware, "helix4") as lp:
        h = lp.hosts[0]
        params, logs = h.params(), h.logs()
        assert h.get("stabilizer.controller") == 6  # ControllerTypeOot: the app flies
        assert h.get("supervisor.tmblChckEn") == 1
        for p in PARAMS:  # every parameter the app declares, with its type (sim/module_vars.py is the bridge's table)
            assert p.full_name in params, p.full_name
        for v in LOGS:
            assert v.full_name in logs, v.full_name
        decks = {n: e for n, e in params.items() if n.startswith("deck.")}
        assert {f"deck.{p.name}": board_param_type(p) for p in BOARD_PARAMS} == {n: e.type for n, e in decks.items()}
        assert all(h.get(n) == 0 for n in decks)  # no deck attached
        for name in ("pm.vbat", "pm.state", "stabilizer.thrust", "motor.m1", "sys.canfly", "supervisor.info"):
            assert name in logs, name
        print(f"firmware TOC: {len(params)} parameters, {len(logs)} log variables")


def test_the_emulated_board_says_what_the_firmware_says(firmware: Path) -> None:
    """supervisor.info and sys.canfly, disarmed and armed, and pm.vbat: the bridge's emulation (sim/board.py)
    against the firmware's own supervisor and power management."""
    from hmodquad.sim.board import EmulatedBoard
    from hmodquad.sim.module_vars import Power
    from hmodquad.runtime import ModuleRuntime

    board = EmulatedBoard(False, lambda: Power(8.4, 0))
    status = ModuleRuntime().status()
    with loop(firmware, "helix4") as lp:
        h = lp.hosts[0]
        h.log_block(1, ["supervisor.info", "sys.canfly", "pm.vbat", "pm.state", "motor.m1"], 20)
        lp.link.advance(0.3)
        fw = h.log_values(1)
        emulated = board.update(0.0, False, (0, 0, 0, 0), status)
        assert fw["supervisor.info"] == emulated.info == 0x0201
        assert fw["sys.canfly"] == int(emulated.can_fly) == 0
        assert fw["pm.vbat"] == pytest.approx(8.4, abs=1e-5) and fw["pm.state"] == 0 and fw["motor.m1"] == 0
        assert h.arm(True)
        lp.link.advance(0.3)
        fw = h.log_values(1)
        emulated = board.update(300.0, True, (0, 0, 0, 0), status)
        assert fw["supervisor.info"] == emulated.info == 0x020A
        assert fw["sys.canfly"] == int(emulated.can_fly) == 1
        assert fw["motor.m1"] == 7000  # a Bolt's armed motors idle at powerDist.idleThrust (the emulation has none yet)


# ---- flights ----


def test_rect6_flies_its_rectangle_through_the_firmware(firmware: Path) -> None:
    trajectory = preset_trajectory("rect6")
    with loop(firmware, "rect6", Imperfections()) as lp:
        c, start = take_off(lp, trajectory, 12.0)
        err = position_errors(lp, c, trajectory, start, 2.0, 13.5)
        assert c.modes() == ["flying"] * 4
        c.land(wait_s=10)
        assert c.modes() == ["synced"] * 4
    rmse = float(np.sqrt(np.mean(err**2)))
    print(f"rect6 through the firmware (default imperfections): {rmse * 1e3:.2f} mm RMSE over {len(err)} samples")
    assert rmse < 0.05 and len(err) > 150


def test_fix1_the_runtime_learns_the_supervisor_stopped_the_motors(firmware: Path) -> None:
    """A platform disarmed in flight: the module goes to EMERGENCY (motors stopped), and re-arming the platform
    brings no force back; the other module keeps flying. With half its rotors stopped rect5 turns over within
    about 0.3 s of the disarm (then the supervisors see it tumble and crash), so the checks come before that."""
    trajectory = Trajectory(kind="hover", z=1.0)
    with loop(firmware, "rect5") as lp:
        c, start = take_off(lp, trajectory, 20.0)
        c.pump(4.0)
        assert c.modes() == ["flying", "flying"]
        lp.hosts[0].arm(False)  # the supervisor: PreFlChecksNotPassed, motors not allowed
        c.pump(0.1)
        c.refresh_status()
        s = c.statuses[0]
        assert P.MODES[s.mode] == "emergency" and s.safety_reason == MOTORS_STOPPED and not s.flags & 0x20
        assert lp.bridge.motor_ratios(0) == (0, 0, 0, 0)
        assert lp.hosts[0].arm(True)  # allowed again: forces must not come back by themselves
        c.pump(0.1)
        c.refresh_status()
        assert lp.info(0) & INFO_ARMED and not lp.info(0) & INFO_TUMBLED
        assert P.MODES[c.statuses[0].mode] == "emergency" and c.statuses[0].flags & 0x20
        assert lp.bridge.motor_ratios(0) == (7000,) * 4  # only the supervisor's idle
        assert P.MODES[c.statuses[1].mode] == "flying"


def test_fix1_the_preflight_timeout_disarms_an_armed_module(firmware: Path) -> None:
    with loop(firmware, "helix4") as lp:
        h = lp.hosts[0]
        assert h.set("supervisor.prefltTimeout", 500) == 500
        c = lp.commander()
        c.configure()
        c.upload_program([(5.0, Trajectory(kind="hover", z=1.0))])
        c.sync(3.0)
        assert h.arm(True)
        c.pump(0.05)
        c.arm()
        c.refresh_status()
        assert c.modes() == ["armed"]
        c.pump(1.0)  # never started: the supervisor's preflight timeout (0.5 s) disarms the platform
        c.refresh_status()
        assert c.modes() == ["synced"] and not c.statuses[0].flags & 0x20
        assert not lp.info(0) & INFO_ARMED


def _armed_through_re_arms(lp: Loop, seconds: float = 2.0) -> tuple[Commander, list[int]]:
    """helix4's module armed on a board that arms itself, its preflight timeout at 0.3 s (a re-arm every 0.44 s
    instead of every 30 s), then watched for `seconds`: the times (us) the supervisor's armed bit dropped."""
    assert lp.hosts[0].set("supervisor.prefltTimeout", 300) == 300
    c = lp.commander()
    c.configure()
    c.upload_program([(5.0, Trajectory(kind="hover", z=1.0))])
    c.sync(3.0)
    c.arm()
    armed, drops = True, []
    for _ in range(int(seconds * 1000)):  # the armed bit every 1 ms: it drops for one 40 ms tick
        c.pump(0.001)
        now = bool(lp.info(0) & INFO_ARMED)
        if armed and not now:
            drops.append(lp.transport.now_us())
        armed = now
    return c, drops


def _next_re_arm_us(lp: Loop, drops: list[int], at_least_us: int = 100_000) -> int:
    """The first re-arm at least at_least_us from now, from the period of those seen."""
    period = (drops[-1] - drops[0]) / (len(drops) - 1)
    withdrawal = drops[-1] + period
    while withdrawal - lp.transport.now_us() < at_least_us:
        withdrawal += period
    return int(withdrawal)


def test_a_board_that_arms_itself_re_arms_on_its_preflight_timeout_and_the_module_stays_armed(firmware_auto_arm: Path) -> None:
    """On a board that arms itself (a CF2) the supervisor's preflight timeout does not leave it disarmed: it
    goes PreFlChecksNotPassed, PreFlChecksPassed (arming itself), Arming, ReadyToFly, two of its 40 ms ticks
    with the motors not allowed, every prefltTimeout on the ground. A module waiting in ARMED for its start
    (fly's start delay) took that for a disarm and went to rest: fly stopped before the take-off. Now it
    waits out a withdrawal shorter than its re-arm grace; a start that comes inside one begins when the
    supervisor lets the motors run again (measured: 61 ms after the start, 20 ms into an 80 ms withdrawal)."""
    with loop(firmware_auto_arm, "helix4") as lp:
        assert lp.info(0) & 0x4 and lp.info(0) & INFO_ARMED  # auto-arm, armed by itself
        c, drops = _armed_through_re_arms(lp)
        assert len(drops) >= 5, drops  # the supervisor did disarm and re-arm itself
        assert c.modes() == ["armed"]
        start = _next_re_arm_us(lp, drops) + 20_000  # 20 ms into the next re-arm: the module waits for the motors
        c._command_all(P.Start(start), "start")
        seen = []
        while lp.transport.now_us() < start + 200_000:
            c.pump(0.001)
            seen.append((lp.transport.now_us() - start, lp.bridge.module_modes()[0], lp.info(0) & 0x1F))
        began = next(t for t, mode, _ in seen if mode == "flying")
        held = [info for t, mode, info in seen if t < began - 1000]
        assert 0x4 in held or 0x7 in held, held  # PreFlChecksNotPassed / Passed at the start: motors not allowed
        assert 20_000 <= began <= 200_000, began  # started when the supervisor let the motors run, late by < the grace
        c.pump(1.0)
        c.refresh_status()
        assert c.modes() == ["flying"] and lp.bridge.world._w.pos[2] > 0.05, c.modes()


def test_a_re_arm_at_the_supervisors_first_tick_of_the_flight_still_stops_the_module(firmware_auto_arm: Path) -> None:
    """What the grace leaves (docs/flying.md, Known problems): the supervisor sees the module fly only at its
    first 25 Hz tick after the motors start, and a preflight timeout at that tick wins over "flying"
    (transitionsReadyToFly lists it first). A start 10 ms before a re-arm: the module is in FLYING when the
    motors are withdrawn, which is never given grace, and goes to EMERGENCY. 40 ms in every 30 s on a CF2."""
    with loop(firmware_auto_arm, "helix4") as lp:
        c, drops = _armed_through_re_arms(lp, seconds=1.5)
        assert len(drops) >= 3, drops
        withdrawal = _next_re_arm_us(lp, drops)
        c._command_all(P.Start(int(withdrawal - 10_000)), "start")
        c.pump((withdrawal - lp.transport.now_us()) / 1e6 + 0.05)
        c.refresh_status()
        assert c.modes() == ["emergency"] and c.statuses[0].safety_reason == MOTORS_STOPPED


def _log(lp: Loop, block: int, seconds: float = 0.05) -> dict[str, float]:
    lp.link.advance(seconds)
    values = lp.hosts[0].log_values(block)
    assert values is not None
    return values


def test_fix2_the_keep_alive_runs_only_while_the_host_link_is_healthy(firmware: Path) -> None:
    """Without a host there is no keep-alive and the firmware's commander takes CRTP setpoints; while the host
    talks to the module the app posts one every 100 ms at EXTRX priority, which locks CRTP setpoints out;
    once the host has been silent for the runtime's host timeout (1 s) the posts stop, so the supervisor's
    commander watchdog protects the board again."""
    with loop(firmware, "helix4") as lp:
        h = lp.hosts[0]
        assert h.arm(True)  # a Bolt: setpoints only count once it can fly
        h.log_block(2, ["ctrltarget.roll", "hmqCnt.keep_alive"], 20)
        h.send_setpoint(10.0, 0.0, 0.0, 0)
        v = _log(lp, 2)
        assert v["ctrltarget.roll"] == pytest.approx(10.0) and v["hmqCnt.keep_alive"] == 0  # no host
        c = lp.commander()
        c.configure()
        c.pump(1.0)  # the host link is healthy: about ten posts
        posted = _log(lp, 2)["hmqCnt.keep_alive"]
        assert 8 <= posted <= 13
        h.send_setpoint(20.0, 0.0, 0.0, 0)
        assert _log(lp, 2)["ctrltarget.roll"] == pytest.approx(0.0)  # locked out: the keep-alive's setpoint stands
        silent = _log(lp, 2, 1.2)["hmqCnt.keep_alive"]  # the host falls silent: posts for 1 s more, then none
        assert silent <= posted + 12
        assert _log(lp, 2, 2.0)["hmqCnt.keep_alive"] == silent


def test_fix2_packets_the_runtime_refuses_are_no_healthy_host(firmware: Path) -> None:
    """The keep-alive follows the runtime's own view of the host (a well-formed packet within host_timeout_us):
    a stream of app-channel garbage the core drops (rx_err) is no host, so it posts nothing and CRTP setpoints
    still reach the commander. The app counted any non-empty packet as the host talking."""
    from hmodquad.sim.sitl_host import PLATFORM

    with loop(firmware, "helix4") as lp:
        h = lp.hosts[0]
        assert h.arm(True)
        h.log_block(2, ["hmqCnt.keep_alive", "hmqCnt.rx_err", "ctrltarget.roll"], 20)
        for _ in range(20):  # 1 s of packets the core refuses
            lp.link.send(0, bytes([header(PLATFORM, 2)]) + b"\xee" * 12)
            lp.link.advance(0.05)
        h.send_setpoint(10.0, 0.0, 0.0, 0)
        v = _log(lp, 2)
        print(f"20 refused app-channel packets: {v}")
        assert v["hmqCnt.rx_err"] >= 20
        assert v["hmqCnt.keep_alive"] == 0 and v["ctrltarget.roll"] == pytest.approx(10.0)


def test_fix2_a_host_that_dies_in_flight_leaves_the_runtime_flying_down_unlocked(firmware: Path) -> None:
    """The runtime owns the motors in flight: its keep-alive goes on while it fails safe (hold, blind descent)
    and until the supervisor has seen it land, so the supervisor's watchdog never locks the board; then the
    posts stop. The structure ends on the floor, motors at the supervisor's idle."""
    with loop(firmware, "rect5") as lp:
        c, _ = take_off(lp, Trajectory(kind="hover", z=0.8), 20.0)
        c.pump(4.0)
        assert c.modes() == ["flying", "flying"]
        last_us = int(lp.bridge.world._w.now_us)  # the host's last packet (the log block's set-up is no host's)
        lp.hosts[0].log_block(5, ["hmqCnt.keep_alive", "hmq.mode"], 50)
        posts = []
        for _ in range(80):  # 8 s with no packet from the host: no beacon, no pose, no request
            lp.link.advance(0.1)
            assert not any(lp.info(i) & INFO_LOCKED for i in range(2))
            posts.append(lp.hosts[0].log_values(5)["hmqCnt.keep_alive"])
        assert posts[45] - posts[5] >= 35  # the runtime fails safe on its own (hold 1 s, descent 3 s): posts go on
        # down, motors off (about 4.1 s), and 2 s later landed for the supervisor too: the posts stopped
        assert posts[-1] == posts[-10]
        assert lp.bridge.world._w.on_ground
        assert all(lp.bridge.motor_ratios(i) == (7000,) * 4 for i in range(2))  # the runtime stopped: idle only
        assert all(lp.info(i) & INFO_ARMED for i in range(2))
        # the supervisor's landed timeout (3 s after it saw it land) disarms the platform: the idle stops too
        while any(lp.info(i) & INFO_ARMED for i in range(2)) and lp.bridge.world._w.now_us - last_us < 13e6:
            lp.link.advance(0.05)
        armed_s = (int(lp.bridge.world._w.now_us) - last_us) / 1e6
        print(f"host dead in flight: platforms disarmed {armed_s:.2f} s after the host's last packet")
        assert 8.5 < armed_s < 10.0, armed_s  # measured 9.05-9.1: off at ~4.05 s, 2 s to landed, its 3 s
        assert all(lp.bridge.motor_ratios(i) == (0,) * 4 for i in range(2))


class _Boards:
    """hmodquad fly's view of the boards (fly.BoardParams) over the CRTP host: written, then read back."""

    def __init__(self, hosts: list[CrtpHost]) -> None:
        self.hosts = hosts

    def has_param(self, module: int, name: str) -> bool:
        return name in self.hosts[module].params()

    def get_param(self, module: int, name: str) -> float:
        return float(self.hosts[module].get(name))

    def set_param(self, module: int, name: str, value: float) -> float:
        from hmodquad.cflib_transport import ParamError

        self.hosts[module].set(name, value)
        kept = self.hosts[module].get(name)
        if kept != value:
            raise ParamError(f"module {module + 1}: {name} = {value:g} was refused; the module keeps {kept:g}")
        return kept


def test_fix3_fly_sets_the_tumble_check_the_program_needs(firmware: Path) -> None:
    from hmodquad.fly import _set_tumble_check

    with loop(firmware, "rect6") as lp:
        boards = _Boards(lp.hosts)
        steep = [(4.0, Trajectory(kind="hover", z=1.0, roll=math.radians(60)))]
        said = _set_tumble_check(lp.bridge.spec, steep, boards, print)
        assert said.startswith("tumble check off") and all(h.get("supervisor.tmblChckEn") == 0 for h in lp.hosts)
        level = [(4.0, preset_trajectory("rect6"))]
        assert _set_tumble_check(lp.bridge.spec, level, boards, print).startswith("tumble check on")
        assert all(h.get("supervisor.tmblChckEn") == 1 for h in lp.hosts)


@pytest.mark.parametrize("check", [1, 0])
def test_fix3_the_supervisors_tumble_check_acts_beyond_60_degrees(firmware: Path, check: int) -> None:
    """A structure held at 70 deg (its accelerometers read 0.34 g along z): with the check on the supervisor
    calls it tumbled and refuses to arm; off, it arms. What fly's decision turns on or off."""
    with loop(firmware, "helix4", tilt_deg=70.0) as lp:
        h = lp.hosts[0]
        h.set("supervisor.tmblChckEn", check)
        lp.link.advance(1.5)
        assert bool(lp.info(0) & INFO_TUMBLED) is bool(check)
        assert h.arm(True) is (not check)


def test_fix4_a_refused_write_echoes_the_value_written_and_reads_back_the_kept_one(firmware: Path) -> None:
    with loop(firmware, "helix4") as lp:
        h = lp.hosts[0]
        kept = h.get("hmqGain.kp_x")
        assert h.set("hmqGain.kp_x", -1.0) == -1.0  # param_logic.c: the echo, before the app's callback refuses
        assert h.get("hmqGain.kp_x") == kept
        from hmodquad.cflib_transport import ParamError

        with pytest.raises(ParamError, match="was refused; the module keeps"):
            _Boards(lp.hosts).set_param(0, "hmqGain.kp_x", -1.0)


def test_fix5_packets_are_stamped_where_they_arrive_and_the_delay_is_logged(firmware: Path) -> None:
    """The platform service task (priority 0) hands app-channel packets to the app task: the app measures the
    delay from the CRTP rx task's stamp, and the clock is fed the arrival stamps."""
    with loop(firmware, "rect5", Imperfections()) as lp:
        h = lp.hosts[0]
        h.log_block(3, ["hmqCnt.rx_delay_us", "hmqCnt.rx_dly_max_us", "hmqCnt.notes_lost", "hmqCnt.rx_overflow"], 50)
        c = lp.commander()
        c.configure()
        report = c.sync(4.0)
        lp.link.advance(0.1)
        v = h.log_values(3)
        print(f"arrival -> app task: last {v['hmqCnt.rx_delay_us']} us, max {v['hmqCnt.rx_dly_max_us']} us; "
              f"clock skew {report.skew_us:.0f} us")  # fmt: skip
        # the loop's CPU takes no simulated time, so the platform task hands each packet on at once: what the
        # board adds (its priority-0 wait behind the stabilizer and estimator) reads 0 here; the notes matched
        assert 0 <= v["hmqCnt.rx_dly_max_us"] <= 1000
        assert v["hmqCnt.notes_lost"] == 0 and v["hmqCnt.rx_overflow"] == 0
        assert all(report.synced) and report.skew_us < 500


def test_fix5_every_packet_takes_its_arrival_stamp(firmware: Path) -> None:
    """In the loop the delay reads 0 whether a packet is stamped at arrival or at dequeue, and notes_lost and
    rx_overflow read 0 whether notes are matched or never taken: what shows the stamping is the count of
    packets that took their arrival note (hmqCnt.rx_stamped), one per app-channel packet the host sent."""
    from hmodquad.sim.sitl_host import PLATFORM

    with loop(firmware, "helix4") as lp:
        h = lp.hosts[0]
        sent = [0]
        send = lp.link.send

        def counting(module: int, crtp: bytes) -> None:
            if module == 0 and crtp[0] == header(PLATFORM, 2) and len(crtp) > 1:
                sent[0] += 1
            send(module, crtp)

        lp.link.send = counting  # type: ignore[method-assign]
        h.log_block(3, ["hmqCnt.rx_stamped", "hmqCnt.notes_lost", "hmqCnt.rx_overflow"], 50)
        c = lp.commander()
        c.configure()
        c.sync(2.0)
        lp.link.advance(0.2)
        v = h.log_values(3)
        print(f"{sent[0]} app-channel packets sent: {v}")
        assert sent[0] > 20 and v["hmqCnt.rx_stamped"] == sent[0]
        assert v["hmqCnt.notes_lost"] == 0 and v["hmqCnt.rx_overflow"] == 0


def test_fix6_failed_sends_are_counted_one_per_packet(firmware: Path) -> None:
    """The radio takes nothing for a while: every reply the app could not queue is counted, and the replies
    that arrive plus those counted are the requests sent."""
    with loop(firmware, "helix4") as lp:
        h = lp.hosts[0]
        assert h.set("hmqLimit.status_us", 0) == 0  # no unsolicited status: one reply per request
        h.log_block(4, ["hmqCnt.tx_fail", "hmqCnt.rx_ok", "hmqCnt.rx_overflow"], 50)
        lp.link.advance(0.2)
        before = h.log_values(4)
        lp.bridge.set_downlink(0, False)
        requests = 300
        for _ in range(requests):
            lp.transport.send(0, P.StatusRequest().encode())
            lp.link.advance(0.002)
        lp.bridge.set_downlink(0, True)
        replies = 0
        for _ in range(20):
            replies += sum(1 for _, pkt in lp.transport.receive(0.05) if P.decode(pkt).__class__ is P.Status)
        v = h.log_values(4)
        failed = v["hmqCnt.tx_fail"] - before["hmqCnt.tx_fail"]
        print(f"{requests} status requests with the downlink closed: {replies} replies, {failed} sends failed")
        assert failed > 0 and replies + failed == requests
        assert v["hmqCnt.rx_ok"] - before["hmqCnt.rx_ok"] == requests and v["hmqCnt.rx_overflow"] == 0



def test_fix6_an_empty_app_channel_packet_is_not_an_overflow(firmware: Path) -> None:
    """A header-only app-channel packet (a forged or empty appchannel send) reaches the app task as a 0-byte
    dequeue, which the app took for "nothing arrived": its arrival note stayed, and the next packet's match
    counted it as a packet lost in the app channel's queue (rx_overflow) although nothing overflowed."""
    from hmodquad.sim.sitl_host import PLATFORM

    with loop(firmware, "helix4") as lp:
        h = lp.hosts[0]
        h.log_block(3, ["hmqCnt.rx_overflow", "hmqCnt.rx_ok", "hmqCnt.notes_lost"], 50)
        lp.link.advance(0.2)
        for _ in range(3):
            lp.link.send(0, bytes([header(PLATFORM, 2)]))  # the app channel, no payload
            lp.link.advance(0.05)
        c = lp.commander()
        c.configure()
        lp.link.advance(0.2)
        v = h.log_values(3)
        print(f"3 empty app-channel packets, then configure: {v}")
        assert v["hmqCnt.rx_ok"] > 0 and v["hmqCnt.notes_lost"] == 0
        assert v["hmqCnt.rx_overflow"] == 0

# ---- as a user runs it: stock cflib and hmodquad fly over UDP, paced to the wall clock ----


def test_stock_cflib_sees_the_firmwares_parameters_and_logs_over_udp(firmware: Path, tmp_path: Path) -> None:
    from cflib.crazyflie import Crazyflie
    from cflib.crazyflie.syncCrazyflie import SyncCrazyflie

    from hmodquad.cflib_transport import CflibTransport, ParamError, _init_drivers

    _init_drivers()
    b = FirmwareBridge(preset_structure("helix4"), firmware, port=free_port_base(1), imperfections=Imperfections.ideal())
    stop = threading.Event()
    thread = threading.Thread(target=b.serve, kwargs={"stop": stop}, daemon=True)
    thread.start()
    try:
        time.sleep(BOOT_S)
        with SyncCrazyflie(b.uris[0], cf=Crazyflie(rw_cache=str(tmp_path))) as scf:
            deadline = time.monotonic() + 60
            while not scf.is_params_updated() and time.monotonic() < deadline:
                time.sleep(0.05)
            cf = scf.cf
            assert int(cf.param.get_value("stabilizer.controller")) == 6
            assert int(cf.param.get_value("supervisor.tmblChckEn")) == 1
            assert set(cf.param.values["deck"]) == {p.name for p in BOARD_PARAMS}
            for name in ("pm.vbat", "supervisor.info", "hmq.mode", "hmqEst.z", "hmqCnt.rx_delay_us"):
                assert cf.log.toc.get_element_by_complete_name(name) is not None, name
        transport = CflibTransport(b.uris, cache_dir=tmp_path)
        try:
            with pytest.raises(ParamError, match="hmqGain.kp_x = -1 was refused; the module keeps 6"):
                transport.set_param(0, "hmqGain.kp_x", -1.0)
        finally:
            transport.close()
    finally:
        stop.set()
        thread.join(10)
        b.close()


def test_log_blocks_survive_the_link_dropping_and_coming_back(firmware: Path) -> None:
    """A host that goes silent for more than the firmware's 1 s link timeout (cflib disconnecting) and comes back,
    again and again, with several 10 ms blocks running: log.c resets its blocks each time while runs of them are
    still queued on the worker; on Linux such a stale run read address 0 and killed the module (SIGSEGV), on the
    board it reads the flash alias (firmware/sitl/sitl_log_guard.c drops it, as the board's outcome)."""
    names = [["stabilizer.roll", "stabilizer.pitch", "stabilizer.yaw"], ["pm.vbat", "motor.m1"],
             ["stateEstimate.x", "stateEstimate.z"], ["supervisor.info", "sys.canfly"]]  # fmt: skip
    cycles = 8
    with loop(firmware, "rect5") as lp:
        h = lp.hosts[0]
        for cycle in range(cycles):
            for k, block in enumerate(names):
                h.log_block(k + 1, block, 10)
            for k in range(len(names)):  # restarted in one go, their timers fire in the same tick (as cflib's do)
                lp.link.send(0, bytes([header(LOGGING, 1), 3, k + 1, 1]))
            lp.link.advance(0.3)
            h._log_data.clear()
            lp.link.advance(0.1)
            assert all(h.log_values(k + 1) is not None for k in range(len(names))), f"cycle {cycle}"
            lp.link.ping = False  # silence: the firmware calls the link down after 1 s and resets its logging
            lp.link.advance(1.5)
            lp.link.ping = True
            lp.link.advance(0.1)
        assert all(p.poll() is None for p in lp.bridge._procs)
    print(f"{cycles} link drops with {len(names)} blocks at 10 ms: every module alive, logging restarted each time")


def test_firmware_processes_die_with_the_bridge(firmware: Path) -> None:
    """Ctrl-C (a clean stop), SIGTERM and SIGKILL: no firmware process outlives its bridge."""
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
        cmd = [sys.executable, "-m", "hmodquad.cli", "bridge", "rect5", "--firmware", str(firmware),
               "--port", str(free_port_base(2)), "--json"]  # fmt: skip
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))  # fmt: skip
        try:
            assert proc.stdout is not None and proc.stdout.readline().startswith("hmodquad bridge:")
            time.sleep(1.0)
            children = [int(p) for p in Path(f"/proc/{proc.pid}/task/{proc.pid}/children").read_text().split()]
            assert len(children) == 2
            proc.send_signal(sig)
            proc.wait(timeout=30)
        finally:
            if proc.poll() is None:
                proc.kill()
        deadline = time.monotonic() + 5
        while any(Path(f"/proc/{c}").exists() and "zombie" not in _state(c) for c in children) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not any(Path(f"/proc/{c}").exists() and "zombie" not in _state(c) for c in children), sig


def _state(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/status").read_text().split("State:")[1].split("\n")[0]
    except (OSError, IndexError):
        return "gone"


def test_hmodquad_fly_lands_rect6_through_the_firmware_over_udp(firmware: Path, tmp_path: Path) -> None:
    """The issue's done-when: `hmodquad bridge rect6 --firmware` and `hmodquad fly rect6`, two processes, stock
    cflib between them. Paced to the wall clock: four firmware processes and the bridge need about 0.65 of a
    core (measured on the ground); a machine too loaded to give it makes the bridge fall behind and the modules
    fail safe (docs/sitl.md, Load)."""
    env = {**os.environ, "HOME": str(tmp_path)}
    session = run_session("rect6", 4, 22.0, out=tmp_path, env=env, firmware=str(firmware))
    print(json.dumps({k: session.bridge.get(k) for k in ("late_p99_us", "late_max_us", "headroom")}))
    assert session.fly_returncode == 0, session.fly_stderr[-2000:]
    assert session.flight["outcome"] == "landed"
    assert session.flight["pos_rmse_m"] < 0.05, session.flight
    assert session.bridge_returncode == 0, session.bridge_stderr[-2000:]
    # the bridge's URIs carry its radio's broadcast endpoint: beacons and poses went there, once per radio
    assert session.bridge["broadcasts_in"] > 0 and session.bridge["broadcasts_dropped"] == 0, session.bridge
    assert session.flight["clock_skew_method"] == "broadcast probes"


# ---- the propeller test (hmodquad prop-test, fly --prop-test): the firmware's own health.c ----


@contextmanager
def bridged_firmware(firmware: Path, preset: str, *extra: str) -> Iterator[tuple[list[str], int]]:
    """`hmodquad bridge PRESET --firmware` as a process: its URIs and its motion capture's port; stopped after."""
    spec = preset_structure(preset)
    port, mav = free_port_base(2 * len(spec.modules)), free_port_base(1)
    cmd = [sys.executable, "-m", "hmodquad.cli", "bridge", preset, "--firmware", str(firmware), "--port", str(port),
           "--mocap-out", f"udpout:127.0.0.1:{mav}", "--duration", "120", *extra]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        assert line.startswith("hmodquad bridge:"), line + proc.stderr.read()
        yield [u.split(";")[0].strip() for u in line.split(": ", 2)[2].split(", ")], mav
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.communicate()


def _prop_test(uris: list[str], tmp_path: Path, *extra: str) -> tuple[int, dict]:
    cmd = [sys.executable, "-m", "hmodquad.cli", "prop-test", "helix4", "--uris", ",".join(uris),
           "--cache", str(tmp_path / "cache"), "--json", *extra]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    return proc.returncode, (json.loads(proc.stdout) if proc.stdout.strip() else {"stderr": proc.stderr})


def test_the_propeller_test_finds_a_motor_dead_on_the_floor(firmware: Path, tmp_path: Path) -> None:
    """The rotor the in-flight watch cannot find (dead before take-off: tests/test_rotor_failure.py's strict
    xfails) fails the firmware's propeller test: M3 gives no thrust, so it does not shake the board; stock cflib
    over UDP, the firmware's health.c, the ratio written for the test and put back."""
    with bridged_firmware(firmware, "helix4", "--fail-rotor", "1:3@0") as (uris, _mav):
        code, out = _prop_test(uris, tmp_path, "--ratio", "30000")
        again, refused = _prop_test(uris, tmp_path)  # the board's ratio is 0 again: a Bolt spins nothing
    assert code == 1, out
    (module,) = out["modules"]
    assert module["failed"] == [3] and module["ratio"] == 30000 and module["motor_pass"] == 0x80, module
    xy = {m["motor"]: m["var_x"] + m["var_y"] for m in module["motors"]}
    assert module["low"] == pytest.approx(0.01) and module["high"] == 0.0, module  # the firmware's defaults
    assert xy[3] < module["low"] and min(xy[1], xy[2], xy[4]) > 100 * module["low"], xy
    assert again == 2 and "health.propTestPWMRatio is 0" in refused["stderr"], refused
    print(f"propeller test, helix4 with M3 dead: X+Y {', '.join(f'M{k} {v:.4g}' for k, v in xy.items())}")


def test_fly_with_the_propeller_test_does_not_take_off_on_a_dead_motor(firmware: Path, tmp_path: Path) -> None:
    with bridged_firmware(firmware, "helix4", "--fail-rotor", "1:2@0") as (uris, mav):
        cmd = [sys.executable, "-m", "hmodquad.cli", "fly", "helix4", "--uris", ",".join(uris),
               "--mocap", f"mavlink:udpin:127.0.0.1:{mav}", "--prop-test", "--prop-test-ratio", "30000",
               "--cache", str(tmp_path / "cache")]  # fmt: skip
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1, proc.stderr
    assert "hmodquad: propeller test failed: module 1 (m1) M2: not flown" in proc.stderr, proc.stderr
    assert "configuring" not in proc.stderr and "Traceback" not in proc.stderr, proc.stderr


def test_fly_with_the_propeller_test_passed_then_flies_and_lands(firmware: Path, tmp_path: Path) -> None:
    """The test takes the stabilizer loop from the app for 12 s (health.c runs instead of the controller):
    after it the app flies as ever."""
    with bridged_firmware(firmware, "helix4") as (uris, mav):
        cmd = [sys.executable, "-m", "hmodquad.cli", "fly", "helix4", "--uris", ",".join(uris), "--duration", "6",
               "--mocap", f"mavlink:udpin:127.0.0.1:{mav}", "--prop-test", "--prop-test-ratio", "30000",
               "--cache", str(tmp_path / "cache"), "--json"]  # fmt: skip
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=180)
        code, after = _prop_test(uris, tmp_path)  # the ratio was put back: 0, refused again
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert json.loads(proc.stdout)["outcome"] == "landed"
    line = next(ln for ln in proc.stderr.splitlines() if ln.startswith("  module 1 (m1):"))
    assert line.endswith("pass") and "ratio 30000" in line, line
    assert code == 2 and "health.propTestPWMRatio is 0" in after["stderr"], after


def test_sigterm_during_the_propeller_test_puts_the_ratio_back_and_says_to_wait(firmware: Path, tmp_path: Path) -> None:
    """A process manager's SIGTERM (as Ctrl-C) part way: exit 143, the board's ratio put back (a second run is
    refused for a ratio of 0), and a line saying the firmware's test may run on."""
    with bridged_firmware(firmware, "helix4") as (uris, _mav):
        cmd = [sys.executable, "-m", "hmodquad.cli", "prop-test", "helix4", "--uris", ",".join(uris), "--ratio", "30000",
               "--cache", str(tmp_path / "cache")]  # fmt: skip
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        assert proc.stderr is not None
        seen = []
        for line in proc.stderr:
            seen.append(line)
            if "each motor alone" in line:
                break
        time.sleep(3.0)
        proc.send_signal(signal.SIGTERM)
        _out, err = proc.communicate(timeout=60)
        err = "".join(seen) + err
        time.sleep(12.5)  # the firmware's test runs to its end
        code, after = _prop_test(uris, tmp_path)
    assert proc.returncode == 143, err
    assert "its propeller test may run on to its end" in err and "Traceback" not in err, err
    assert code == 2 and "health.propTestPWMRatio is 0" in after["stderr"], after
