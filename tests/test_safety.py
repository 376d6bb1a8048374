"""The module runtime's safety rules, each hole of issue 9 by name (docs/runtime.md, "Limits and failsafes").

Most tests drive one compiled module by hand (tests/module_driver.py): the board's
clock, the host's beacons and the poses are the test's own, so a beacon from the
past, a clock that runs backwards or a structure resting on the floor are exact.
The commander-level ones go through the loopback, the flight-level one through
the simulator.
"""

from __future__ import annotations

import ctypes as C
import math
import struct
from dataclasses import replace

import numpy as np
import pytest

import hmodquad._native as N
import hmodquad.protocol as P
from hmodquad.commander import Commander, CommanderError, Pose
from hmodquad.control import Gains
from hmodquad.loopback import Link, LoopbackTransport
from hmodquad.presets import preset_structure
from hmodquad.runtime import Limits, ModuleRuntime
from hmodquad.sim.endpoint import PARAM, CrazyflieEndpoint, packet
from hmodquad.sim.module_vars import PARAMS
from hmodquad.trajectory import Trajectory

from module_driver import STEP_US, Driven

LEVEL = (1.0, 0.0, 0.0, 0.0)
HMQ_ERR_GAIN, HMQ_ERR_NONFINITE, HMQ_ERR_LIMIT = -17, -2, -59
HMQ_ERR_NOT_SYNCED, HMQ_ERR_NO_MOCAP, HMQ_ERR_START_LATE, HMQ_ERR_MOTORS_STOPPED = -49, -51, -53, -54
HMQ_ERR_LOST_CONTROL, HMQ_ERR_LANDING_TIMEOUT, HMQ_ERR_SENSOR = -55, -58, -61
HMQ_ERR_BUSY = -48


def hover_at(pos=(0.0, 0.0, 1.0), quat=LEVEL):  # type: ignore[no-untyped-def]
    return lambda t: (pos, quat)


def test_error_codes_are_the_cores() -> None:
    for code, words in ((HMQ_ERR_START_LATE, "start"), (HMQ_ERR_MOTORS_STOPPED, "motors"),
                        (HMQ_ERR_LOST_CONTROL, "lost control"), (HMQ_ERR_LANDING_TIMEOUT, "landing"),
                        (HMQ_ERR_LIMIT, "limit"), (HMQ_ERR_GAIN, "gain"), (HMQ_ERR_SENSOR, "imu")):  # fmt: skip
        assert words in N.strerror(code).lower(), (code, N.strerror(code))


# ---- 1. a stale or spoofed beacon in flight ----


def test_a_stale_beacon_in_flight_is_refused_and_the_module_keeps_flying() -> None:
    d = Driven()
    d.take_off()
    before = d.status()
    assert d.beacon(host_us=d.host_us() - 2_000_000) == 0  # well formed: the packet is fine, the sample is not
    s = d.status()
    assert s.synced and s.mode == "flying" and s.clock_outliers == before.clock_outliers + 1 and s.clock_resets == 0
    d.run(1.0, hover_at())
    s = d.status()
    assert s.mode == "flying" and s.failsafes == 0
    # structure time went on with the host's: no jump back to the program's start
    assert abs(s.structure_time_us - d.host_us() - 1000) < 200  # 1 ms: the latency the round trips gave


def test_on_the_ground_a_host_that_restarted_is_followed() -> None:
    d = Driven()
    d.configure()
    d.sync()
    d.beacon(host_us=d.host_us() - 2_000_000)
    assert d.status().clock_resets == 1 and not d.status().synced  # it starts over, as it should at rest


def test_a_spoofed_beacon_from_the_future_is_refused_in_flight() -> None:
    d = Driven()
    d.take_off()
    for ahead in (5_000_000, 50_000, 2_000):  # seconds, tens of ms, just beyond the 1 ms outlier bound
        d.beacon(host_us=d.host_us() + ahead)
    s = d.status()
    assert s.clock_outliers == 3 and s.mode == "flying"
    assert abs(s.structure_time_us - d.host_us() - 1000) < 200


def test_beacons_held_in_a_queue_do_not_drag_the_clock() -> None:
    d = Driven()
    d.take_off()
    for _ in range(200):  # a whole window of beacons 300 ms late: the min filter would rise with them
        d.beacon(host_us=d.host_us() - 300_000)
        d.step(5)
    s = d.status()
    # refused as outliers (or, the first few, as older than the newest beacon): the clock is where it was
    assert s.clock_outliers >= 150 and s.synced and abs(s.structure_time_us - d.host_us() - 1000) < 500


def test_a_latency_change_in_flight_is_slewed_not_stepped() -> None:
    d = Driven()
    d.take_off()
    d.send(P.SyncRtt(1, 100))  # the least round trip falls from 2 ms to 0.1 ms: the line steps back 0.95 ms
    times = []
    for _ in range(40):
        d.step()
        times.append(d.status().structure_time_us)
    steps = np.diff(times)
    assert steps.min() >= STEP_US * 0.95 - 1 and steps.max() <= STEP_US * 1.05 + 1, steps  # within 5 % of the local rate
    assert steps.min() < STEP_US  # and it did slew


def test_a_correction_too_large_to_slew_is_a_clock_fault_and_a_failsafe() -> None:
    d = Driven()
    d.take_off()
    for k in range(16):  # the whole round-trip window reports 200 ms: the latency estimate rises by 99 ms
        d.send(P.SyncRtt(k, 200_000))
    d.run(0.02, hover_at())
    s = d.status()
    assert s.mode == "failsafe" and s.safety_reason == HMQ_ERR_NOT_SYNCED


# ---- 2. huge gains, NaN ----


def _raw_gains(**changes: float) -> N.Gains:
    g = Gains.default()
    c = N.Gains(kp=N.Vec(*g.kp), kv=N.Vec(*g.kv), kR=N.Vec(*g.kR), kw=N.Vec(*g.kw), ki=N.Vec(*g.ki), kiR=N.Vec(*g.kiR),
                max_tilt=g.max_tilt)  # fmt: skip
    for name, value in changes.items():
        if name[-2:] in ("_x", "_y", "_z"):
            setattr(getattr(c, name[:-2]), name[-1], value)
        else:
            setattr(c, name, value)
    return c


@pytest.mark.parametrize(
    ("change", "code"),
    [({"kp_x": 3e38}, HMQ_ERR_GAIN), ({"kp_x": 401.0}, HMQ_ERR_GAIN), ({"kv_z": -1.0}, HMQ_ERR_GAIN),
     ({"kR_y": 4001.0}, HMQ_ERR_GAIN), ({"kw_x": 0.0}, HMQ_ERR_GAIN), ({"ki_z": 101.0}, HMQ_ERR_GAIN),
     ({"kiR_x": 2001.0}, HMQ_ERR_GAIN), ({"kiR_y": -1e-3}, HMQ_ERR_GAIN), ({"kiR_z": float("nan")}, HMQ_ERR_NONFINITE),
     ({"max_tilt": math.radians(85)}, HMQ_ERR_GAIN), ({"max_tilt": math.radians(4)}, HMQ_ERR_GAIN),
     ({"kp_x": float("nan")}, HMQ_ERR_NONFINITE), ({"max_tilt": float("inf")}, HMQ_ERR_NONFINITE)],
)  # fmt: skip
def test_gains_beyond_their_range_are_refused_and_the_old_ones_stay(change: dict[str, float], code: int) -> None:
    m = ModuleRuntime()
    before = m.gains()
    assert N.lib().hmq_module_set_gains(m._ptr, C.byref(_raw_gains(**change))) == code
    assert m.gains() == before


def test_at_the_largest_gains_and_the_farthest_pose_the_outputs_stay_finite_and_bounded() -> None:
    d = Driven()
    top = Gains((400.0,) * 3, (100.0,) * 3, (4000.0,) * 3, (250.0,) * 3, (100.0,) * 3, math.radians(80), (2000.0,) * 3)
    d.rt.set_gains(top)
    d.take_off()
    far = (32.0, -32.0, 32.0)  # the farthest a pose packet carries, 55 m from the reference
    outs = np.array(d.run(0.4, lambda t: (far, (0.0, 1.0, 0.0, 0.0))))  # and upside down
    assert np.isfinite(outs).all() and (outs >= 0).all() and (outs <= 1).all()
    assert d.mode in ("failsafe", "landing", "emergency", "flying")


# ---- 3. the first pose after a gap, a glitch, a jump ----


def test_a_single_glitch_while_hovering_is_gated() -> None:
    d = Driven()
    d.take_off()
    d.run(0.2, hover_at())
    d.pose((0.1, 0.0, 1.0))  # one frame 10 cm off
    d.step()
    s = d.status()
    assert s.mocap_gated == 1 and abs(s.pos[0]) < 1e-3 and np.linalg.norm(s.vel) < 0.01
    d.run(0.5, hover_at())
    assert d.status().mode == "flying" and np.linalg.norm(d.status().vel) < 0.01


def test_a_jump_that_persists_is_reacquired_without_a_velocity_kick() -> None:
    d = Driven()
    d.take_off()
    d.run(0.3, hover_at((0.1, 0.0, 1.0)))  # the rigid body moved 10 cm for good (re-defined, say)
    s = d.status()
    assert s.mocap_reacquired == 1 and s.mocap_gated == 5 and s.mode == "flying"  # the fifth agreeing one restarts it
    assert abs(s.pos[0] - 0.1) < 2e-3 and np.linalg.norm(s.vel) < 0.05


def test_the_first_pose_after_a_gap_corrects_position_not_velocity() -> None:
    d = Driven()
    d.take_off()
    d.run(0.08, None)  # 80 ms without poses: not yet a failsafe
    vmax = 0.0
    for _ in range(100):  # then 4 cm away, inside the gate: the prediction's drift, not a motion
        d.run(0.008, hover_at((0.04, 0.0, 1.0)))
        vmax = max(vmax, float(np.linalg.norm(d.status().vel)))
    assert d.status().mode == "flying" and d.status().mocap_gated == 0
    assert vmax < 0.15, vmax  # before: 2.4 m/s for 10 cm after a failsafe gap


def test_poses_back_after_a_failsafe_do_not_kick_the_estimate() -> None:
    d = Driven()
    d.take_off()
    d.run(0.3, None)
    assert d.mode == "failsafe"
    vmax = 0.0
    for _ in range(60):
        d.run(0.008, hover_at((0.1, 0.0, 1.0)))
        vmax = max(vmax, float(np.linalg.norm(d.status().vel)))
    assert d.mode == "landing" and vmax < 0.15, (d.mode, vmax)


# ---- 4. time stepping back ----


def test_the_board_clock_stepping_back_in_failsafe_does_not_skip_the_hold() -> None:
    d = Driven()
    d.take_off()
    d.run(0.12, None)
    assert d.mode == "failsafe"
    d.local_us -= 500_000  # the board's clock runs back half a second
    held = [d.step() for _ in range(450)]  # 0.9 s more
    assert d.mode == "failsafe" and d.status().failsafe_phase == 0
    assert all(f.min() > 0.2 for f in held), "the hold is not skipped: motors keep hovering"


def test_the_board_clock_stepping_back_in_flight_fails_safe() -> None:
    d = Driven()
    d.take_off()
    d.local_us -= 10_000
    d.run(0.01, hover_at())
    s = d.status()
    assert s.mode == "failsafe" and s.safety_reason == HMQ_ERR_NOT_SYNCED


def test_structure_time_never_runs_backwards_in_flight() -> None:
    d = Driven()
    d.take_off()
    times = []
    for k in range(200):
        if k == 50:
            d.local_us -= 3000
        if k == 120:
            d.send(P.SyncRtt(9, 100))
        d.step()
        times.append(d.status().structure_time_us)
    assert (np.diff(times) >= 0).all()


# ---- 5. blind descent and landing ----


def test_mocap_dropout_holds_then_descends_on_the_imu_then_stops_at_touch_down() -> None:
    d = Driven()
    d.take_off()
    hover = d.forces.copy()
    d.run(0.12, None)
    assert d.mode == "failsafe"
    np.testing.assert_allclose(d.forces, hover, atol=2e-3)  # the hold: velocity 0, hover thrust
    d.run(1.0, None)
    s = d.status()
    assert s.failsafe_phase == 1  # the blind descent, commanded from the IMU's velocity (0 here: at rest)
    kv = Gains.default().kv[2]
    np.testing.assert_allclose(d.forces, hover * (1 - kv * Limits.default().land_speed / 9.81), atol=3e-3)
    d.run(0.6, None)  # not descending although asking for less than hover: on the floor
    assert d.status().failsafe_phase == 2 and np.all(d.forces == 0)
    assert d.ack(P.Disarm()).code == 0 and d.mode == "synced"


def test_a_blind_descent_limits_its_speed_from_the_imu() -> None:
    d = Driven()
    d.take_off()
    d.run(1.15, None)
    assert d.status().failsafe_phase == 1
    hover = d.forces.copy()
    d.accel = np.array([0.0, 0.0, 9.81 - 2.0])  # the IMU feels it accelerating down at 2 m/s^2
    for _ in range(100):
        d.step()
    assert d.status().vel[2] < -0.3  # faster than the descent it wants
    assert d.forces.mean() > hover.mean() * 1.05  # so it brakes, within (2 - blind_thrust) of hover
    assert d.forces.mean() <= hover.mean() / (1 - 4.5 * 0.3 / 9.81) * (2 - Limits.default().blind_thrust) + 1e-3


def _landing(d: Driven, floor_z: float, speed: float) -> tuple[int, list[str]]:
    """LAND, with poses that follow the landing down at `speed` to the floor at floor_z; steps until down."""
    assert d.ack(P.Land()).code == 0
    z, modes = 1.0, []
    for k in range(int(15 / 0.008)):
        z = max(floor_z, z - speed * 0.008)
        d.run(0.008, hover_at((0.0, 0.0, z)), beacons=k % 6 == 0)
        modes.append(d.mode)
        if d.mode == "synced":
            return k, modes
    return -1, modes


def test_a_structure_resting_above_land_z_is_seen_to_touch_down() -> None:
    d = Driven()
    d.take_off()
    k, modes = _landing(d, floor_z=0.3, speed=0.3)  # S rests 30 cm up: land_z (5 cm) is never reached
    assert k > 0, "the landing never ended"
    t_down = k * 0.008 - 0.7 / 0.3  # seconds after it reached the floor
    assert 0.45 < t_down < 1.2, t_down
    assert np.all(d.forces == 0) and d.status().safety_reason == 0


def test_a_landing_that_does_not_end_times_out() -> None:
    d = Driven()
    d.rt.set_limits(replace(Limits.default(), max_pos_error=5.0))  # else falling behind is lost control first
    d.take_off()
    k, _ = _landing(d, floor_z=-10.0, speed=0.11)  # it keeps descending, slower than asked, never down
    assert k > 0 and d.status().safety_reason == HMQ_ERR_LANDING_TIMEOUT
    assert 8.0 < k * 0.008 < 8.6  # (1 - land_z) / land_speed + 5 s


# ---- 6. loss of control ----


def test_drifting_away_from_the_reference_is_lost_control_and_a_landing() -> None:
    d = Driven()
    d.take_off()
    modes = []
    for k in range(250):  # it flies off at 1 m/s whatever it commands
        d.run(0.008, hover_at((k * 0.008, 0.0, 1.0)))
        modes.append(d.mode)
    landing = modes.index("landing") * 0.008
    assert 1.4 < landing < 1.6, landing  # 1 m off after 1 s, for 0.5 s
    assert d.status().safety_reason == HMQ_ERR_LOST_CONTROL


def test_an_attitude_far_from_the_reference_is_lost_control_then_an_emergency() -> None:
    d = Driven()
    d.take_off()
    tilted = (math.cos(math.radians(22.5)), math.sin(math.radians(22.5)), 0.0, 0.0)  # 45 deg roll
    d.run(0.6, lambda t: ((0.0, 0.0, 1.0), tilted))
    assert d.mode == "landing" and d.status().safety_reason == HMQ_ERR_LOST_CONTROL
    d.run(0.6, lambda t: ((0.0, 0.0, 1.0), tilted))  # even a level landing does not bring it back
    assert d.mode == "emergency" and np.all(d.forces == 0)


def test_the_commanded_lean_is_bounded_by_max_tilt() -> None:
    d = Driven(spec=preset_structure("helix4"))
    d.take_off()
    d.run(0.05, hover_at((-2.0, 0.0, 1.0)))  # 2 m off: the PD law alone would lean 51 deg
    q = d.status().att_ref  # ^W q_F desired: its z axis is a_r's direction (4 DOF)
    z_F = np.array([2 * (q[1] * q[3] + q[0] * q[2]), 2 * (q[2] * q[3] - q[0] * q[1]), 1 - 2 * (q[1] ** 2 + q[2] ** 2)])
    assert math.degrees(math.acos(z_F[2])) == pytest.approx(35.0, abs=0.05)


# ---- 7. limits ----


@pytest.mark.parametrize(
    "change",
    [{"land_z": -0.01}, {"failsafe_hold_us": 0}, {"blind_descent_us": 0}, {"mocap_timeout_us": 2**32 - 1},
     {"mocap_timeout_us": 0}, {"host_timeout_us": 50_000}, {"blind_thrust": 1.0}, {"land_speed": 0.0},
     {"status_period_us": 5}, {"max_att_error": 0.0}, {"max_pos_error": 100.0}, {"lost_control_us": 10},
     {"land_z": float("nan")}],
)  # fmt: skip
def test_limits_beyond_their_range_are_refused(change: dict[str, float]) -> None:
    m = ModuleRuntime()
    with pytest.raises(N.CoreError):
        m.set_limits(replace(Limits.default(), **change))
    assert m.limits() == Limits.default()


@pytest.mark.parametrize(("name", "bad"), [("hmqLimit.land_z", -0.5), ("hmqLimit.fs_hold_us", 0),
                                           ("hmqLimit.blind_us", 0), ("hmqLimit.mocap_to_us", 2**32 - 1),
                                           ("hmqGain.kp_x", 3e38), ("hmqGain.max_tilt", 3.0),
                                           ("hmqGain.kiR_z", 400.0), ("hmqGain.ki_x", 24.0)])  # at the loops' bounds; fmt: skip
def test_bad_limits_over_the_cflib_parameters_are_refused(name: str, bad: float) -> None:
    m = ModuleRuntime()
    e = CrazyflieEndpoint(m, lambda _d: None)
    ident = next(k for k, p in enumerate(PARAMS) if p.full_name == name)
    code = "f" if PARAMS[ident].ctype == "float" else "I"
    kept = PARAMS[ident].read(m)
    e.handle(packet(PARAM, 2, struct.pack("<H" + code, ident, bad)), 0.0)
    assert PARAMS[ident].read(m) == pytest.approx(kept)  # the core refused it
    reply = e.handle(packet(PARAM, 1, struct.pack("<H", ident)), 0.0)  # and a read says so
    assert struct.unpack_from("<" + code, reply[0], 4)[0] == pytest.approx(kept)


# ---- 8. START late, EMERGENCY left only by DISARM ----


def test_a_start_already_past_is_refused() -> None:
    d = Driven()
    d.configure()
    d.sync()
    d.pose((0.0, 0.0, 1.0))
    d.step()
    assert d.ack(P.Arm()).code == 0
    assert d.ack(P.Start(d.host_us() - 1000)).code == HMQ_ERR_START_LATE
    assert d.ack(P.Start(d.host_us() + 120_000_000)).code == -43  # a minute ahead and more: corrupted
    d.run(0.2, hover_at())
    assert d.mode == "armed"


class _LateStart:
    """A transport whose START to module 2 arrives 0.4 s late (as a retry after lost packets would)."""

    def __init__(self, inner: LoopbackTransport) -> None:
        self.inner, self.held = inner, []  # type: ignore[var-annotated]

    n_modules = property(lambda self: self.inner.n_modules)
    supports_broadcast = property(lambda self: self.inner.supports_broadcast)

    def now_us(self) -> int:
        return self.inner.now_us()

    def send(self, module: int, packet: bytes) -> None:
        if module == 1 and packet[1] == P.Start.TYPE:
            self.held.append((self.now_us() + 400_000, packet))
        else:
            self.inner.send(module, packet)

    def broadcast(self, packet: bytes) -> None:
        self.inner.broadcast(packet)

    def receive(self, timeout_s: float) -> list[tuple[int, bytes]]:
        for due, pkt in [h for h in self.held if h[0] <= self.now_us()]:
            self.held.remove((due, pkt))
            self.inner.send(1, pkt)
        return self.inner.receive(min(timeout_s, 0.01))

    def close(self) -> None:
        self.inner.close()


def test_a_module_whose_start_arrives_late_refuses_and_the_commander_lands_all() -> None:
    transport = LoopbackTransport([Link(latency_us=1000), Link(latency_us=1000)], seed=1)
    pose = lambda now: Pose(now - 10_000, np.array([0.0, 0.0, 1.0]), np.array(LEVEL))  # noqa: E731
    c = Commander(_LateStart(transport), preset_structure("rect5"), mocap=pose)  # type: ignore[arg-type]
    c.configure()
    c.upload_program([(0.0, Trajectory(kind="hover", z=1.0))])
    c.sync(2.0)
    c.arm()
    with pytest.raises(CommanderError, match="start"):
        c.start(delay_s=0.2)  # module 1 starts; module 2's START comes after the start time
    assert transport.modules[1].status().last_error == HMQ_ERR_START_LATE
    c.pump(2.0)  # module 1 lands (the poses hold still: it touches down), module 2 never took off
    assert [m.status().mode for m in transport.modules] == ["synced", "synced"]


def test_a_configuration_commit_does_not_clear_an_emergency() -> None:
    d = Driven()
    d.take_off()
    assert d.ack(P.Emergency()).code == 0 and d.mode == "emergency"
    assert d.upload(P.UPLOAD_CONFIG, P.encode_config(d.spec, 0)).code == 0
    assert d.mode == "emergency" and np.all(d.step() == 0)
    for msg in (P.Arm(), P.Land()):
        d.send(msg)
        assert d.mode == "emergency"
    assert d.ack(P.Disarm()).code == 0 and d.mode == "synced"


# ---- the platform's word (contract with the Crazyflie glue) ----


def test_arming_needs_the_platform_to_allow_the_motors() -> None:
    d = Driven()
    d.configure()
    d.sync()
    d.pose((0.0, 0.0, 1.0))
    d.rt.set_motors_allowed(False)
    d.step()
    assert d.ack(P.Arm()).code == HMQ_ERR_MOTORS_STOPPED


def test_the_platform_stopping_the_motors_disarms_an_armed_module() -> None:
    d = Driven()
    d.configure()
    d.sync()
    d.pose((0.0, 0.0, 1.0))
    d.step()
    assert d.ack(P.Arm()).code == 0
    d.rt.set_motors_allowed(False)  # e.g. the supervisor's 30 s preflight timeout
    d.step()
    assert d.mode == "synced" and d.status().safety_reason == HMQ_ERR_MOTORS_STOPPED


def test_the_platform_stopping_the_motors_in_flight_is_an_emergency_forces_never_return_alone() -> None:
    d = Driven()
    d.rt.set_gains(replace(Gains.default(), ki=(3.0, 3.0, 3.0)))
    d.take_off()
    d.run(0.5, hover_at((0.0, 0.0, 0.9)))  # 10 cm low: the integral winds
    d.rt.set_motors_allowed(False)  # the supervisor cut the motors (tumble, a Bolt disarm, ...)
    outs = d.run(0.5, hover_at((0.0, 0.0, 0.9)))
    s = d.status()
    assert s.mode == "emergency" and s.safety_reason == HMQ_ERR_MOTORS_STOPPED and not s.motors_allowed
    assert all(np.all(f == 0) for f in outs)
    d.rt.set_motors_allowed(True)  # re-armed: still nothing until DISARM
    assert all(np.all(f == 0) for f in d.run(0.2, hover_at()))
    assert d.ack(P.Disarm()).code == 0 and d.mode == "synced"


# ---- a platform that re-arms itself (a CF2's supervisor: its preflight timeout every 30 s on the ground) ----

GRACE_US = 200_000  # HMQ_REARM_GRACE_CRAZYFLIE_US
REARM_US = 80_000  # two of the supervisor's 40 ms ticks with the motors not allowed


def _synced_on_the_floor(grace_us: int = GRACE_US) -> Driven:
    """A module on a platform that re-arms itself within grace_us: configured, synced, a pose on the floor."""
    d = Driven()
    d.rt.set_rearm_grace(grace_us)
    d.configure()
    d.sync()
    d.pose((0.0, 0.0, 0.02))
    d.step()
    return d


def _armed(grace_us: int = GRACE_US, start_in_us: int | None = None) -> Driven:
    d = _synced_on_the_floor(grace_us)
    assert d.ack(P.Arm()).code == 0
    if start_in_us is not None:
        assert d.ack(P.Start(d.host_us() + start_in_us)).code == 0
    return d


def _on_the_floor(t: float):  # type: ignore[no-untyped-def]
    return ((0.0, 0.0, 0.02), LEVEL)


def _withdrawn(d: Driven, seconds: float) -> None:
    """The platform says no before every step, as the app tells the runtime each step, on the floor's poses."""
    for k in range(int(round(seconds * 1e6 / STEP_US))):
        if k % 4 == 0:
            d.pose((0.0, 0.0, 0.02))
        d.rt.set_motors_allowed(False)
        d.step()


def test_a_re_arm_shorter_than_the_grace_keeps_an_armed_module_armed() -> None:
    d = _armed()
    for _ in range(3):  # three re-arms, a second apart
        d.rt.set_motors_allowed(False)
        outs = d.run(REARM_US / 1e6, _on_the_floor)
        assert d.mode == "armed" and all(np.all(f == 0) for f in outs)
        d.rt.set_motors_allowed(True)
        d.run(1.0, _on_the_floor)
        assert d.mode == "armed" and d.status().safety_reason == 0


def test_a_withdrawal_longer_than_the_grace_is_a_disarm_and_no_grace_is_the_default() -> None:
    d = _armed()
    steps = 0
    while d.mode == "armed" and steps < 1000:
        _withdrawn(d, STEP_US / 1e6)
        steps += 1
    assert d.mode == "synced" and d.status().safety_reason == HMQ_ERR_MOTORS_STOPPED
    # the grace counts from the last step before the withdrawal: it errs short by at most one step
    assert GRACE_US - STEP_US <= steps * STEP_US <= GRACE_US, steps
    d = _armed(grace_us=0)  # what init gives: every withdrawal is a disarm at the next step
    d.rt.set_motors_allowed(False)
    d.step()
    assert d.mode == "synced" and d.status().safety_reason == HMQ_ERR_MOTORS_STOPPED


def test_a_start_inside_a_re_arm_waits_for_the_motors_and_begins_late_by_the_re_arm() -> None:
    d = _armed(start_in_us=100_000)
    d.run(0.06, _on_the_floor)
    d.rt.set_motors_allowed(False)  # 40 ms before the start, for 80 ms: the start comes inside it
    outs = d.run(REARM_US / 1e6, _on_the_floor)
    assert d.mode == "armed" and all(np.all(f == 0) for f in outs)  # past the start, not flying without the motors
    d.rt.set_motors_allowed(True)
    f = d.step()
    assert d.mode == "flying" and f.sum() > 0  # at the first step the motors are allowed again


@pytest.mark.parametrize("mode", ["flying", "landing", "failsafe"])
def test_the_grace_never_reaches_a_module_in_the_air(mode: str) -> None:
    """A withdrawal in the air stopped the motors: EMERGENCY at the next step, and nothing comes back when
    the platform re-arms (on a CF2 a client's disarm in flight goes Reset and arms itself 120 ms later)."""
    d = Driven()
    d.rt.set_rearm_grace(GRACE_US)
    d.take_off()
    if mode == "landing":
        assert d.ack(P.Land()).code == 0
    if mode == "failsafe":
        d.run(0.15, None)  # no poses: the mocap timeout
    d.run(0.02, hover_at() if mode != "failsafe" else None)
    assert d.mode == mode
    d.rt.set_motors_allowed(False)
    d.step()
    s = d.status()
    assert s.mode == "emergency" and s.safety_reason == HMQ_ERR_MOTORS_STOPPED
    d.rt.set_motors_allowed(True)
    assert all(np.all(f == 0) for f in d.run(0.2, hover_at()))


def test_arm_is_taken_inside_a_re_arm_and_refused_after_the_grace() -> None:
    d = _synced_on_the_floor()
    _withdrawn(d, 0.05)
    assert d.ack(P.Arm()).code == 0 and d.mode == "armed"  # 50 ms into it: a re-arm, ARM taken
    _withdrawn(d, 0.148)
    assert d.mode == "armed"  # 198 ms: still within the grace
    _withdrawn(d, 0.004)
    assert d.mode == "synced"  # 200 ms counted from the withdrawal, not from the ARM
    _withdrawn(d, 0.05)  # 250 ms: the platform is not coming back by itself
    assert d.ack(P.Arm()).code == HMQ_ERR_MOTORS_STOPPED


def test_the_grace_is_set_only_at_rest_and_within_its_bound() -> None:
    d = Driven()
    with pytest.raises(N.CoreError) as e:
        d.rt.set_rearm_grace(500_001)  # HMQ_REARM_GRACE_MAX_US + 1
    assert e.value.code == HMQ_ERR_LIMIT
    d.rt.set_rearm_grace(500_000)
    d = _armed()
    with pytest.raises(N.CoreError) as e:
        d.rt.set_rearm_grace(0)
    assert e.value.code == HMQ_ERR_BUSY
    d.rt.set_motors_allowed(False)  # the old grace kept: still a re-arm
    d.run(0.1, _on_the_floor)
    assert d.mode == "armed"


# ---- a beacon flood (a host sending faster than the clock's window can span: two hosts, a bug) ----


class _Clock:
    """One struct hmq_clock, fed by hand."""

    def __init__(self) -> None:
        self._lib = N.lib()
        self._mem = C.create_string_buffer(N.clock_size())
        self._lib.hmq_clock_init(self._mem)

    def add(self, local_us: int, host_us: int) -> bool:
        return bool(self._lib.hmq_clock_add_sample(self._mem, local_us, host_us))

    def rtt(self, rtt_us: int, local_us: int) -> None:
        self._lib.hmq_clock_add_rtt(self._mem, rtt_us, local_us)

    @property
    def synced(self) -> bool:
        return bool(self._lib.hmq_clock_synced(self._mem))

    def host_time(self, local_us: int) -> int:
        return int(self._lib.hmq_clock_host_time(self._mem, local_us))


OFFSET_US = 7_000_000  # local = host + OFFSET + delay


def _link(rng: np.random.Generator, host_times: list[int], drift_ppm: float = 0.0) -> list[tuple[int, int]]:
    """(local, host) arrivals through a link that keeps order: 1 ms + 0..3 ms of delay, never overtaking."""
    out, last = [], 0
    for h in host_times:
        local = max(last + 1, int(h * (1 + drift_ppm * 1e-6)) + OFFSET_US + 1000 + int(rng.integers(0, 3000)))
        out.append((local, h))
        last = local
    return out


def test_a_clock_fed_at_the_hosts_rates_keeps_every_sample() -> None:
    """sync()'s 100 Hz beacons with a request now and then, then 120 Hz of poses (each carries a beacon) with
    10 Hz probes: the window spans about 1 s, so the rule for a crowded window never refuses one."""
    rng = np.random.default_rng(0)
    host, times = 1_000_000, []
    for k in range(1200):  # 2 s of sync(), then 8 s of flight
        host += 10_000 if k < 200 else 8_333
        times.append(host)
        if k % (4 if k < 200 else 12) == 0:
            times.append(host + 3000)  # a request 3 ms after
            host += 3000
    c = _Clock()
    c.rtt(2000, OFFSET_US)
    assert all(c.add(local, h) for local, h in _link(rng, times)) and c.synced


@pytest.mark.parametrize("rate_hz", [300, 1000, 5000])
def test_a_beacon_flood_leaves_the_clock_synced_and_right(rate_hz: int) -> None:
    """Faster than 254 Hz the window used to shrink below the span `synced` needs: a clock synced at 100 Hz
    and then flooded at 1 kHz was lost about 0.09 s later. Now a full window keeps its span: the better of
    two crowding samples is kept, the other refused (in order, nothing else refuses one here). Synced, and
    the host's time read within 200 us of what the last 0.5 s's least delay says: the window (0.5 s at
    least) may hold an older, better sample (-83..+64 us over 20 seeds a rate, a reviewer's run); a sample's
    jitter (up to 3 ms) read as the offset would fail. From empty, synced after 0.5 s of the flood alone
    (local times: up to the 3 ms jitter and a sample's interval either way)."""
    rng = np.random.default_rng(rate_hz)
    step = 1_000_000 // rate_hz
    for before in (True, False):  # synced at 100 Hz first, or from nothing
        c = _Clock()
        c.rtt(2000, OFFSET_US)
        host = 1_000_000
        times = [host + 10_000 * k for k in range(200 if before else 0)]
        host = times[-1] if times else host
        flood = [host + step * (k + 1) for k in range(rate_hz * 3)]
        arrivals = _link(rng, times + flood)
        refused, synced_at = 0, None
        for i, (local, h) in enumerate(arrivals):
            refused += not c.add(local, h)
            if synced_at is None and c.synced:
                synced_at = h - arrivals[0][1]
            if synced_at is not None:
                assert c.synced, i
        assert refused > 0  # the rule ran: a flood of 3 s fills the window 5-30 times over
        if not before:
            assert synced_at is not None and 500_000 - 3000 - step <= synced_at <= 500_000 + 3000 + 2 * step, synced_at
        # what a min filter reads: the least delay of the window's last 0.5 s above the 1 ms latency the RTT
        # gave (at 5 kHz a link that keeps order queues every sample: its least delay is 1.5 ms, not 1)
        least = min(local - h - OFFSET_US for local, h in arrivals[-rate_hz // 2:])
        probe = arrivals[-1][0] + 500
        error = c.host_time(probe) - (probe - OFFSET_US - (least - 1000))
        assert abs(error) <= 200, (before, error)


def test_a_crowded_window_keeps_the_better_of_two_samples_and_refuses_the_worse() -> None:
    c = _Clock()
    c.rtt(2000, OFFSET_US)
    host = 1_000_000
    for _ in range(128):  # a full window of 1 ms apart, 2 ms of delay each: spans 127 ms
        host += 1000
        assert c.add(host + OFFSET_US + 2000, host)
    probe = host + OFFSET_US + 2500
    read = c.host_time(probe)
    assert not c.add(host + 1000 + OFFSET_US + 2500, host + 1000)  # worse: refused, nothing changes
    assert c.host_time(probe) == read
    assert c.add(host + 2000 + OFFSET_US + 1500, host + 2000)  # better: kept in the newest's place
    assert c.host_time(probe) == read + 500  # 0.5 ms less delay: the host's time read 0.5 ms later


@pytest.mark.parametrize("seed", range(20))
def test_a_beacon_flood_keeps_the_drift_within_the_estimators_own_noise(seed: int) -> None:
    """A host whose crystal runs 100 ppm off, flooding at 1 kHz for 4 s: the drift, read as how the host's
    time moves over 2 s with no more samples, within 40 ppm (80 us). That is the estimator's own noise over
    4 s of 0-3 ms jitter, with the rule or without it (a reviewer's 20 seeds: up to 28 ppm either way), not
    a claim that the rule improves it: it shows the buckets still see the kept samples."""
    rng = np.random.default_rng(seed)
    c = _Clock()
    c.rtt(2000, OFFSET_US)
    arrivals = _link(rng, [1_000_000 + 1000 * k for k in range(4000)], drift_ppm=100.0)
    for local, h in arrivals:
        c.add(local, h)
    a = arrivals[-1][0]
    moved = c.host_time(a + 2_000_000) - c.host_time(a)
    assert abs(moved - 2_000_000 / (1 + 100e-6)) <= 80, moved - 2_000_000 / (1 + 100e-6)


@pytest.mark.parametrize("rate_hz, crowded", [(253, False), (255, True)])
def test_the_rule_begins_where_128_samples_no_longer_span_half_a_second(rate_hz: int, crowded: bool) -> None:
    """127 gaps of 1 / 254 Hz are 0.5 s: at 253 Hz (no jitter: 0.502 s) every sample is kept; at 255 Hz (0.498 s)
    some are not."""
    c = _Clock()
    c.rtt(2000, OFFSET_US)
    kept = [c.add(1_000_000 + k * 1_000_000 // rate_hz + OFFSET_US + 1000, 1_000_000 + k * 1_000_000 // rate_hz)
            for k in range(rate_hz * 3)]  # fmt: skip
    assert (not all(kept)) == crowded and c.synced


def test_the_better_of_two_crowding_samples_is_judged_on_its_drift_corrected_delay() -> None:
    """A host 150 ppm off, learnt over 3 s at 1 kHz (no jitter); 0.6 s later 127 samples 1 ms apart, which
    leave the window crowded (the oldest but one of them is the newest's second oldest: 126 ms); then one 100
    ms on whose raw delay is 10 us worse than the newest's but 5 us better once 100 ms of drift (15 us) is
    taken off: kept. Raw delays, or the correction's sign flipped, refuse it."""
    c = _Clock()
    c.rtt(2000, OFFSET_US)

    def local(h: int) -> int:
        return h + OFFSET_US + 1000 + (h - 1_000_000) * 150 // 1_000_000

    for k in range(3000):  # past 254 Hz, so some are refused: the drift is what matters here
        h = 1_000_000 + 1000 * k
        c.add(local(h), h)
    h0 = 1_000_000 + 3000 * 1000 + 600_000
    for k in range(127):  # each evicts one of the old, whose second oldest is 0.6 s older or more
        assert c.add(local(h0 + 1000 * k), h0 + 1000 * k)
    newest = h0 + 126 * 1000
    delay_newest = local(newest) - newest
    # a sample 100 ms later, its local time chosen for a raw delay 10 us above the newest's
    h = newest + 100_000
    assert c.add(h + delay_newest + 10, h)  # drift-corrected: 15 us of drift off, 5 us better: kept


def test_poses_faster_than_the_clocks_window_no_longer_keep_a_module_from_arming() -> None:
    """Every pose carries a beacon (MOCAP_BEACON): fly --pose-hz 300 fed a module 300 samples a second, and
    a module synced at 100 Hz lost its clock 0.39 s later and refused ARM (HMQ_ERR_NOT_SYNCED). Now it arms,
    starts and flies on them, its clock synced; the window's refusals are counted."""
    d = Driven()
    d.configure()
    d.sync()
    seq = 0
    for k in range(3000):  # 6 s at 500 Hz steps, a pose every 3.3 ms
        while seq * 3333 < k * STEP_US:
            seq += 1
            pose = P.Mocap.from_pose(d.host_us() - 10_000, (0.0, 0.0, 1.0 if k > 1500 else 0.02), LEVEL)
            d.send(P.MocapBeacon.of(seq & 0xFFFF, d.host_us(), P.BEACON_BROADCAST, pose))
        if k == 500:
            assert d.ack(P.Arm()).code == 0
            assert d.ack(P.Start(d.host_us() + 100_000)).code == 0
        d.step()
    s = d.status()
    assert s.mode == "flying" and s.synced and s.failsafes == 0 and s.clock_crowded > 0, s


def test_a_beacon_flood_in_flight_does_not_unsync_the_module() -> None:
    """1 kHz of beacons in flight (two a step), then 500 Hz with 0-1.5 ms of delay (the window's newest sample
    replaced while the clock is held): before, the module lost its clock after 0.25 s and failed safe
    (HMQ_ERR_NOT_SYNCED); now it flies on, its structure time on the host's."""
    rng = np.random.default_rng(2)
    d = Driven()
    d.take_off()
    for k in range(3000):  # 6 s
        if k < 1500:
            d.beacon()
            d.beacon()
        else:
            d.beacon(host_us=d.host_us() - int(rng.integers(0, 1500)))
        if k % 4 == 0:
            d.pose((0.0, 0.0, 1.0))
        d.step()
    s = d.status()
    assert s.mode == "flying" and s.synced and s.failsafes == 0 and s.clock_crowded > 0, s
    assert abs(s.structure_time_us - d.host_us() - 1000) < 2000  # the 1 ms latency the round trips gave


# ---- 6, in the simulator: the fly-away trajectory ----


def test_a_trajectory_beyond_the_structure_is_noticed_and_landed_in_place() -> None:
    """rect6 on a rectangle it cannot follow: before, it flipped and flew 331 m with no module noticing."""
    from hmodquad.sim.runner import run
    from hmodquad.trajectory_spec import parse_trajectory_spec

    r = run(preset_structure("rect6"), parse_trajectory_spec("rectangle:length=1.2,width=0.8,period=4,z=1,corner=0.3"),
            12.0, seed=0)  # fmt: skip
    assert all(m.safety_reason == HMQ_ERR_LOST_CONTROL for m in r.modules), [m.safety_reason for m in r.modules]
    c = r.columns
    u = np.column_stack([v for k, v in c.items() if k.startswith("u")])
    on = u.sum(axis=1) > 0  # while any rotor runs (the simulator has no floor: afterwards it falls)
    tilt = np.degrees(np.arccos(np.clip(1 - 2 * (c["qx"] ** 2 + c["qy"] ** 2), -1, 1)))
    assert np.hypot(c["x"], c["y"])[on].max() < 1.5 and tilt[on].max() < 30 and c["z"][on].max() < 2.0
    assert not on[-1], "it landed: motors off at the end"


# ---- found in review: each a behaviour the rules above promise (docs/runtime.md) ----


def test_a_nan_imu_sample_in_flight_is_refused_and_the_module_keeps_flying() -> None:
    """One bad sample (a NaN, or beyond what any board's IMU can read) must not poison the estimate:
    before, a single NaN gyro sample made the estimate NaN for good and the module an EMERGENCY in the air."""
    for gyro, accel in (((math.nan, 0.0, 0.0), None), (None, (0.0, 0.0, math.inf)), ((1e30, 0.0, 0.0), None),
                        (None, (0.0, 0.0, 3e38))):  # fmt: skip
        d = Driven()
        d.take_off()
        d.gyro = None if gyro is None else np.array(gyro)
        d.accel = None if accel is None else np.array(accel)
        d.step()
        d.gyro = d.accel = None
        d.run(0.3, hover_at())
        s = d.status()
        assert s.mode == "flying" and s.emergencies == 0 and s.mocap_reacquired == 0, (gyro, accel, s.mode, s.safety_reason)
        assert np.isfinite(s.pos).all() and np.isfinite(s.vel).all() and np.isfinite(s.quat).all()
        assert abs(s.pos[2] - 1.0) < 0.01 and np.linalg.norm(s.vel) < 0.05, (gyro, accel, s.pos, s.vel)


def test_the_board_clock_standing_still_in_flight_fails_safe_and_the_failsafe_still_ends() -> None:
    """The step keeps being called but the board's clock does not move (a stuck timer, a glue that
    passes a stale time): before, no timer ran, the last pose stayed fresh, and it flew on forever."""
    d = Driven()
    d.take_off()
    for _ in range(500):  # 1 s of steps at one local time, no poses
        d.forces = d.rt.step(d.local_us)
    s = d.status()
    assert s.mode == "failsafe" and s.safety_reason == HMQ_ERR_NOT_SYNCED, (s.mode, s.safety_reason)
    limits = Limits.default()
    steps = 0
    while steps < 10 * (limits.failsafe_hold_us + limits.blind_descent_us) // STEP_US and d.status().failsafe_phase != 2:
        d.forces = d.rt.step(d.local_us)
        steps += 1
    assert d.status().failsafe_phase == 2 and np.all(d.forces == 0), "the failsafe never ended: motors still on"


def test_a_burst_of_poses_reacquires_no_faster_than_any_trajectory_moves() -> None:
    """Five gated poses microseconds apart, 5 cm from each other: before, the estimate restarted at 49 km/s."""
    d = Driven()
    d.take_off()
    d.run(0.1, hover_at())
    for i in range(5):
        d.send(P.Mocap.from_pose(d.host_us() - 10_000 + i, (0.1 + 0.049 * i, 0.0, 1.0), LEVEL))
    s = d.status()
    assert s.mocap_reacquired == 1
    assert np.linalg.norm(s.vel) <= 10.0 + 1e-3, s.vel  # HMQ_TRAJ_MAX_SPEED: no reference moves faster


def test_a_second_start_at_another_time_is_refused() -> None:
    """One structure, one start: a START for another time (delayed from an earlier attempt, or forged)
    must not move this module's start. Before, it replaced it: this module took off 0.3 s before the rest."""
    d = Driven()
    d.configure()
    d.sync()
    d.pose((0.0, 0.0, 1.0))
    d.step()
    assert d.ack(P.Arm()).code == 0
    start = d.host_us() + 500_000
    assert d.ack(P.Start(start)).code == 0
    assert d.ack(P.Start(start)).code == 0  # a retry of the same START is fine
    assert d.ack(P.Start(start - 300_000)).code != 0
    d.run(0.3, hover_at())
    assert d.mode == "armed"
    d.run(0.25, hover_at())
    assert d.mode == "flying"


def test_after_the_board_clock_jumps_back_an_hour_the_failsafe_still_integrates_the_imu() -> None:
    """Structure time is held never to run backwards; read from the clock's line at a local time an hour
    back it stood still for the whole failsafe: the blind descent flew on a frozen estimate and its
    touch-down detector, seeing no motion, stopped the motors in the air 0.5 s into the descent."""
    d = Driven(local_us=10 * 3_600_000_000)  # the board has been up for 10 h
    d.take_off()
    d.local_us -= 3_600_000_000
    d.host_offset_us -= 3_600_000_000  # the host's clock goes on as it was
    d.run(1.05, None)
    s = d.status()
    assert s.mode == "failsafe" and s.safety_reason == HMQ_ERR_NOT_SYNCED and s.failsafe_phase == 1
    d.accel = np.array([0.0, 0.0, 9.81 - 1.0])  # the IMU feels it sinking at 1 m/s^2 for 0.3 s ...
    d.run(0.3, None)
    d.accel = None  # ... then descending steadily
    assert d.status().vel[2] < -0.25, d.status().vel  # the estimate follows the IMU
    d.run(0.4, None)
    assert d.status().failsafe_phase == 1 and d.forces.min() > 0.2, "descending, motors on: not a touch-down"


def test_an_imu_that_keeps_failing_is_a_fault_with_its_reason_and_arming_needs_a_good_sample() -> None:
    """Bad samples are ridden through for 20 ms on the last good one; beyond that there is nothing to fly on."""
    d = Driven()
    d.take_off()
    d.gyro = np.array([math.nan, 0.0, 0.0])
    d.step(10)
    assert d.mode == "flying" and d.status().imu_rejected == 10  # 20 ms on the last good sample
    d.step()
    s = d.status()
    assert s.mode == "emergency" and s.safety_reason == HMQ_ERR_SENSOR and np.all(d.forces == 0)
    assert d.ack(P.Disarm()).code == 0
    d.pose((0.0, 0.0, 1.0))
    d.step()
    assert d.ack(P.Arm()).code == HMQ_ERR_SENSOR  # the IMU still gives NaN: no arming
    d.gyro = None
    d.pose((0.0, 0.0, 1.0))
    d.step()
    assert d.ack(P.Arm()).code == 0


# ---- rules the tests above never exercised (each found by a mutation of the core that they let pass) ----


def test_one_pose_changes_the_velocity_by_at_most_0_1_m_s() -> None:
    d = Driven()
    d.take_off()
    d.run(0.2, hover_at())
    v0 = d.status().vel.copy()
    d.pose((0.049, 0.0, 1.0))  # inside the 5 cm gate, 8 ms after the last: unbounded it would add 0.19 m/s
    dv = np.linalg.norm(d.status().vel - v0)
    assert 0.09 < dv <= 0.1 + 1e-4, dv


def test_a_reacquisition_takes_the_velocity_the_run_of_poses_shows() -> None:
    d = Driven()
    d.rt.set_limits(replace(Limits.default(), max_pos_error=5.0))  # it moves off; not lost control here
    d.take_off()
    d.run(1.0, lambda t: ((0.5 * t, 0.0, 1.0), LEVEL))  # moving at 0.5 m/s: the estimate follows
    x0 = 0.5
    d.run(0.04, lambda t: ((x0 + 0.1 + 0.5 * t, 0.0, 1.0), LEVEL))  # 10 cm further, still at 0.5 m/s
    s = d.status()
    assert s.mocap_reacquired == 1, s
    assert abs(s.vel[0] - 0.5) < 0.05, s.vel


def test_a_blind_descent_that_never_touches_down_stops_the_motors_at_hold_plus_descent() -> None:
    d = Driven()
    d.take_off()
    d.run(0.1, None)
    assert d.mode == "failsafe"
    limits, k = Limits.default(), 0
    d.run(limits.failsafe_hold_us / 1e6 + 0.05, None)
    d.accel = np.array([0.0, 0.0, 9.81 - 1.0])  # the IMU: sinking ...
    d.run(0.3, None)
    d.accel = None  # ... then descending at 0.3 m/s for good: never still, never down
    while d.status().failsafe_phase == 1 and k < 5000:
        d.step()
        k += 1
    t = 0.1 + limits.failsafe_hold_us / 1e6 + 0.05 + 0.3 + k * STEP_US / 1e6  # s since the last pose
    # the last pose was 10 ms old when it arrived (module_driver): its age passes the timeout 10 ms sooner
    total = (limits.mocap_timeout_us + limits.failsafe_hold_us + limits.blind_descent_us) / 1e6 - 0.010
    assert d.status().failsafe_phase == 2 and np.all(d.forces == 0)
    assert abs(t - total) <= 2 * STEP_US / 1e6, (t, total)  # to the step


def test_the_board_clock_jumping_forward_in_failsafe_does_not_skip_the_hold() -> None:
    d = Driven()
    d.take_off()
    d.run(0.12, None)
    assert d.mode == "failsafe"
    d.local_us += 10_000_000  # the board's clock jumps 10 s ahead (the host's does not)
    d.host_offset_us += 10_000_000
    held = [d.step() for _ in range(200)]  # 0.4 s more
    assert d.mode == "failsafe" and d.status().failsafe_phase == 0
    assert all(f.min() > 0.2 for f in held), "the hold is not skipped: motors keep hovering"


def test_an_armed_module_that_loses_its_poses_disarms_before_the_start() -> None:
    d = Driven()
    d.configure()
    d.sync()
    d.pose((0.0, 0.0, 1.0))
    d.step()
    assert d.ack(P.Arm()).code == 0
    assert d.ack(P.Start(d.host_us() + 2_000_000)).code == 0
    d.run(0.2, None)
    s = d.status()
    assert s.mode == "synced" and s.safety_reason == HMQ_ERR_NO_MOCAP
    d.run(2.0, hover_at())
    assert d.mode == "synced" and np.all(d.forces == 0)  # it never takes off blind, nor later


def test_arming_needs_a_fresh_pose() -> None:
    d = Driven()
    d.configure()
    d.sync()
    d.pose((0.0, 0.0, 1.0))
    d.step(60)  # 120 ms: older than arm_mocap_age_us
    assert d.ack(P.Arm()).code == HMQ_ERR_NO_MOCAP
    d.pose((0.0, 0.0, 1.0))
    d.step()
    assert d.ack(P.Arm()).code == 0


def test_a_structure_held_still_in_the_air_below_its_landing_reference_is_not_touched_down() -> None:
    """Touch-down needs both: not descending, and asking for less lift than hover. Here the structure
    stays 0.5 m below where the landing's reference still is, so the controller asks for more than hover."""
    d = Driven()
    d.take_off()
    assert d.ack(P.Land()).code == 0
    d.run(1.2, hover_at((0.0, 0.0, 0.5)))  # the reference passes 0.55 m only after 1.5 s
    assert d.mode == "landing", d.mode
    d.run(1.5, hover_at((0.0, 0.0, 0.5)))  # then below it, asking for less: it is on something
    assert d.mode == "synced"
