"""A module's parameters and log variables, by the names the Crazyflie app declares.

``firmware/crazyflie/src/hmq_app.c`` declares the same groups, names and types
with the firmware's PARAM_ADD / LOG_ADD macros (a test compares the two), so a
cfclient or cflib script reads ``hmqEst.x`` or writes ``hmqGain.kp_z`` the same
way on a bridge endpoint and on a board. Group + name + 1 stays within the
firmware's 26 characters.

Units: m, m/s, s, microseconds where the name ends in _us, forces as the board's
commands u in 0..1 (thrust / max thrust without a motor model; docs/actuators.md),
gains as in ``hmq_control.h``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

from hmodquad.protocol import MODES
from hmodquad.runtime import ModuleRuntime, RuntimeStatus

Number = int | float

# the firmware's log and param type codes (log.h, param.h), by C type
LOG_TYPES = {"uint8_t": 0x01, "uint16_t": 0x02, "uint32_t": 0x03, "int8_t": 0x04, "int16_t": 0x05, "int32_t": 0x06, "float": 0x07}
PARAM_TYPES = {"int8_t": 0x00, "int16_t": 0x01, "int32_t": 0x02, "uint8_t": 0x08, "uint16_t": 0x09, "uint32_t": 0x0A, "float": 0x06}
STRUCT_CODES = {"uint8_t": "B", "uint16_t": "H", "uint32_t": "I", "int8_t": "b", "int16_t": "h", "int32_t": "i", "float": "f"}
PARAM_READ_ONLY = 0x40
NAME_LIMIT = 26  # group + name + 1, the firmware's limit


@dataclass(frozen=True)
class LogVar:
    group: str
    name: str
    ctype: str
    read: Callable[[RuntimeStatus], Number]

    @property
    def full_name(self) -> str:
        return f"{self.group}.{self.name}"


@dataclass(frozen=True)
class ParamVar:
    group: str
    name: str
    ctype: str
    read: Callable[[ModuleRuntime], Number]
    write: Callable[[ModuleRuntime, Number], None] | None  # None: read-only

    @property
    def full_name(self) -> str:
        return f"{self.group}.{self.name}"


def _gain(field: str, axis: int) -> ParamVar:
    def read(m: ModuleRuntime) -> float:
        return float(getattr(m.gains(), field)[axis])

    def write(m: ModuleRuntime, value: Number) -> None:
        g = m.gains()
        v = list(getattr(g, field))
        v[axis] = float(value)
        m.set_gains(replace(g, **{field: tuple(v)}))  # raises if the core refuses: the old gains stay

    return ParamVar("hmqGain", f"{field}_{'xyz'[axis]}", "float", read, write)


def _limit(name: str, field: str, ctype: str) -> ParamVar:
    def read(m: ModuleRuntime) -> Number:
        return getattr(m.limits(), field)

    def write(m: ModuleRuntime, value: Number) -> None:
        m.set_limits(replace(m.limits(), **{field: float(value) if ctype == "float" else int(value)}))

    return ParamVar("hmqLimit", name, ctype, read, write)


def _max_tilt() -> ParamVar:
    def write(m: ModuleRuntime, value: Number) -> None:
        m.set_gains(replace(m.gains(), max_tilt=float(value)))

    return ParamVar("hmqGain", "max_tilt", "float", lambda m: float(m.gains().max_tilt), write)


PARAMS: tuple[ParamVar, ...] = (
    *(_gain(f, a) for f in ("kp", "kv", "kR", "kw", "ki", "kiR") for a in range(3)),
    _max_tilt(),
    _limit("mocap_to_us", "mocap_timeout_us", "uint32_t"),
    _limit("arm_age_us", "arm_mocap_age_us", "uint32_t"),
    _limit("fs_hold_us", "failsafe_hold_us", "uint32_t"),
    _limit("blind_us", "blind_descent_us", "uint32_t"),
    _limit("blind_thrust", "blind_thrust", "float"),
    _limit("host_to_us", "host_timeout_us", "uint32_t"),
    _limit("land_speed", "land_speed", "float"),
    _limit("land_z", "land_z", "float"),
    _limit("status_us", "status_period_us", "uint32_t"),
    _limit("att_err", "max_att_error", "float"),
    _limit("pos_err", "max_pos_error", "float"),
    _limit("lost_us", "lost_control_us", "uint32_t"),
    ParamVar("hmq", "index", "uint8_t", lambda m: m.status().index, None),
)


def _mode(s: RuntimeStatus) -> int:
    return MODES.index(s.mode)


LOGS: tuple[LogVar, ...] = (
    LogVar("hmq", "mode", "uint8_t", _mode),
    LogVar("hmq", "err", "int8_t", lambda s: s.last_error),
    LogVar("hmq", "dof", "uint8_t", lambda s: s.dof),
    LogVar("hmq", "synced", "uint8_t", lambda s: int(s.synced)),
    LogVar("hmq", "t_ms", "uint32_t", lambda s: (s.structure_time_us // 1000) & 0xFFFFFFFF),
    LogVar("hmq", "clk_off_ms", "float", lambda s: s.clock_offset_us / 1000.0),
    LogVar("hmq", "clk_drift", "float", lambda s: s.clock_drift_ppm),
    LogVar("hmq", "clk_spread_us", "uint32_t", lambda s: s.clock_spread_us),
    LogVar("hmq", "latency_us", "uint32_t", lambda s: s.latency_us),
    LogVar("hmq", "mocap_age_us", "uint32_t", lambda s: s.mocap_age_us),
    LogVar("hmq", "reason", "int8_t", lambda s: s.safety_reason),
    LogVar("hmq", "motors_ok", "uint8_t", lambda s: int(s.motors_allowed)),
    *(LogVar("hmqEst", k, "float", (lambda s, i=i: float(s.pos[i]))) for i, k in enumerate(("x", "y", "z"))),
    *(LogVar("hmqEst", k, "float", (lambda s, i=i: float(s.vel[i]))) for i, k in enumerate(("vx", "vy", "vz"))),
    *(LogVar("hmqEst", k, "float", (lambda s, i=i: float(s.quat[i]))) for i, k in enumerate(("qw", "qx", "qy", "qz"))),
    *(LogVar("hmqRef", k, "float", (lambda s, i=i: float(s.ref_pos[i]))) for i, k in enumerate(("x", "y", "z"))),
    *(LogVar("hmqMot", f"f{j + 1}", "float", (lambda s, j=j: float(s.forces[j]))) for j in range(4)),
    # what the integrals add now: the position's acceleration (m/s^2, world), the attitude's (rad/s^2, F axes)
    *(LogVar("hmqInt", f"a{k}", "float", (lambda s, i=i: float(s.integral_acc[i]))) for i, k in enumerate("xyz")),
    *(LogVar("hmqInt", f"alpha{k}", "float", (lambda s, i=i: float(s.integral_alpha[i]))) for i, k in enumerate("xyz")),
    LogVar("hmqCnt", "rx_ok", "uint32_t", lambda s: s.rx_ok),
    LogVar("hmqCnt", "rx_err", "uint32_t", lambda s: s.rx_errors),
    LogVar("hmqCnt", "sat", "uint32_t", lambda s: s.saturated_steps),
    LogVar("hmqCnt", "tx_drop", "uint32_t", lambda s: s.tx_dropped),
    LogVar("hmqCnt", "mocap_drop", "uint32_t", lambda s: s.mocap_dropped),
    # the board's glue counts these: stabilizer steps skipped while a commit held the lock; app-channel
    # packets lost in the app channel's full receive queue, one per packet; replies the CRTP queue had no room
    # for; the delay from a packet's arrival (CRTP rx task) to its hand-over (app task), last and largest;
    # arrival notes forgotten; keep-alive setpoints posted. A simulated endpoint hands packets straight to the
    # runtime and has no supervisor: always 0 here
    LogVar("hmqCnt", "lock_skip", "uint32_t", lambda s: 0),
    LogVar("hmqCnt", "rx_overflow", "uint32_t", lambda s: 0),
    LogVar("hmqCnt", "gated", "uint32_t", lambda s: s.mocap_gated),
    LogVar("hmqCnt", "reacquired", "uint32_t", lambda s: s.mocap_reacquired),
    LogVar("hmqCnt", "clk_outlier", "uint32_t", lambda s: s.clock_outliers),
    LogVar("hmqCnt", "clk_crowded", "uint32_t", lambda s: s.clock_crowded),
    LogVar("hmqCnt", "failsafes", "uint32_t", lambda s: s.failsafes),
    LogVar("hmqCnt", "emergencies", "uint32_t", lambda s: s.emergencies),
    LogVar("hmqCnt", "imu_reject", "uint32_t", lambda s: s.imu_rejected),
    LogVar("hmqCnt", "tx_fail", "uint32_t", lambda s: 0),
    LogVar("hmqCnt", "rx_delay_us", "uint32_t", lambda s: 0),
    LogVar("hmqCnt", "rx_dly_max_us", "uint32_t", lambda s: 0),
    LogVar("hmqCnt", "notes_lost", "uint32_t", lambda s: 0),
    LogVar("hmqCnt", "keep_alive", "uint32_t", lambda s: 0),  # the supervisor's keep-alive posts (no supervisor here)
    LogVar("hmqCnt", "rx_stamped", "uint32_t", lambda s: 0),  # packets that took their arrival note (no CRTP rx task here)
)


@dataclass(frozen=True)
class Power:
    """What the firmware's power management reports (pm_stm32f4.c): the hook the bridge fills from its battery;
    board.py serves it as pm.vbat, pm.vbatMV, pm.state, pm.batteryLevel."""

    vbat: float = 4.2  # V at the battery's terminals
    state: int = 0  # pm.state: 0 battery, 1 charging, 2 charged, 3 low power, 4 shutdown
