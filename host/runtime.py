"""One module's on-board program (``hmq_module.h``), run in this process through ctypes.

This is the exact C that runs on a board: the loopback transport and the
simulator drive it with packets, sensor readings and a local clock.
"""

from __future__ import annotations

import ctypes as C
import math
from dataclasses import dataclass

import numpy as np

from . import _native as N
from .control import Gains
from .protocol import MODES

G = 9.81


@dataclass(frozen=True)
class Limits:
    """Safety limits; units in the names. Defaults from the C core."""

    mocap_timeout_us: int
    arm_mocap_age_us: int
    failsafe_hold_us: int
    blind_descent_us: int
    blind_thrust: float
    host_timeout_us: int
    land_speed: float
    land_z: float
    status_period_us: int
    # lost control: F's attitude error (rad) or the position error (m) beyond these for lost_control_us
    # (defaults as the C core's, so code that built a Limits before these existed still does)
    max_att_error: float = C.c_float(math.radians(30.0)).value  # as the core stores it (float32)
    max_pos_error: float = 1.0
    lost_control_us: int = 500_000

    @classmethod
    def default(cls) -> Limits:
        c = N.Limits()
        N.lib().hmq_limits_default(C.byref(c))
        return cls(**{name: getattr(c, name) for name, _ in N.Limits._fields_})

    def to_c(self) -> N.Limits:
        return N.Limits(**self.__dict__)


@dataclass(frozen=True)
class RuntimeStatus:
    """What the module reports about itself (a superset of its STATUS packet)."""

    mode: str
    last_error: int
    index: int
    configured: bool
    has_program: bool
    synced: bool
    mocap_fresh: bool
    motors_allowed: bool
    safety_reason: int  # hmq_error code of the last failsafe, emergency or forced landing (0: none)
    failsafe_phase: int  # 0 hold, 1 blind descent, 2 motors off
    dof: int
    clock_spread_us: int
    latency_us: int
    mocap_age_us: int
    rx_ok: int
    rx_errors: int
    saturated_steps: int
    tx_dropped: int
    mocap_dropped: int
    mocap_gated: int  # poses the estimator's innovation gate refused
    mocap_reacquired: int  # times a run of consistent gated poses restarted the estimate
    clock_outliers: int  # beacons refused while the clock was held (armed or flying)
    clock_resets: int  # host restarts followed on the ground
    failsafes: int
    emergencies: int
    imu_rejected: int  # IMU samples not finite or beyond any board's full scale, replaced by the last good one
    structure_time_us: int
    pos: np.ndarray
    vel: np.ndarray
    quat: np.ndarray
    forces: np.ndarray
    ref_pos: np.ndarray  # m, the last step's position reference
    att_ref: np.ndarray  # ^W q_F desired at the last controlled step, (w, x, y, z)
    clock_offset_us: int  # local - structure clock at the last step
    clock_drift_ppm: float  # the module's crystal against the host's, as estimated
    failed_rotors: int = 0  # bit 4 i + j: rotors the module's allocation leaves out
    bounded_steps: int = 0  # steps the pseudo-inverse left a rotor's range (bounded allocation flown)
    short_steps: int = 0  # steps the rotors could not give the wrench
    rotors_detected: int = 0  # bit j: own rotor M(j+1) found stopped (hmq_detect.h)
    rotor_effectiveness: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
    poses_rx: int = 0  # motion-capture poses received (and read) since boot
    pose_age_max_us: int = 0  # the oldest on arrival since the last STATUS (structure time minus its stamp)
    integral_acc: tuple[float, float, float] = (0.0, 0.0, 0.0)  # m/s^2, world: what the position integral adds now
    integral_alpha: tuple[float, float, float] = (0.0, 0.0, 0.0)  # rad/s^2, F axes: what the attitude integral adds
    clock_crowded: int = 0  # clock samples refused as more than the window's span holds (a flood, poses >= 254 Hz)


class ModuleRuntime:
    """A module's runtime state, owned by Python, stepped by the caller."""

    def __init__(self) -> None:
        self._lib = N.lib()
        self._mem = C.create_string_buffer(N.module_size())
        self._ptr = C.cast(self._mem, C.c_void_p)
        self._lib.hmq_module_init(self._ptr)
        self._forces = (C.c_float * 4)()
        self._tx = C.create_string_buffer(32)
        self._status_buf = N.ModuleStatus()
        self._status_ref = C.byref(self._status_buf)

    def set_limits(self, limits: Limits) -> None:
        N.check(self._lib.hmq_module_set_limits(self._ptr, C.byref(limits.to_c())))

    def set_motors_allowed(self, allowed: bool) -> None:
        """What the platform says (a Crazyflie's supervisor, the simulator's platform lock); see hmq_module.h."""
        self._lib.hmq_module_set_motors_allowed(self._ptr, bool(allowed))

    def set_rearm_grace(self, grace_us: int) -> None:
        """How long a platform that arms itself may withdraw the motors before ARMED takes it for a disarm
        (us, 0..HMQ_REARM_GRACE_MAX_US; 0 after init); see hmq_module.h. Raises if refused (busy, too long)."""
        N.check(self._lib.hmq_module_set_rearm_grace(self._ptr, int(grace_us)))

    def set_gains(self, gains: Gains) -> None:
        N.check(self._lib.hmq_module_set_gains(self._ptr, C.byref(gains.to_c())))

    def limits(self) -> Limits:
        c = N.Limits()
        self._lib.hmq_module_get_limits(self._ptr, C.byref(c))
        return Limits(**{name: getattr(c, name) for name, _ in N.Limits._fields_})

    def gains(self) -> Gains:
        c = N.Gains()
        self._lib.hmq_module_get_gains(self._ptr, C.byref(c))
        return Gains.from_c(c)

    def receive(self, packet: bytes, local_us: int) -> int:
        """Hand the module one packet; returns the core's code (0: accepted)."""
        return int(self._lib.hmq_module_receive(self._ptr, packet, len(packet), local_us))

    def step(self, local_us: int, gyro: np.ndarray | None = None, accel: np.ndarray | None = None) -> np.ndarray:
        """One control step; default sensors are a module at rest (no rotation, specific force g up)."""
        g = N.Vec(0.0, 0.0, 0.0) if gyro is None else N.Vec(*gyro)
        a = N.Vec(0.0, 0.0, G) if accel is None else N.Vec(*accel)
        self._lib.hmq_module_step(self._ptr, local_us, g, a, self._forces)
        return np.array(self._forces[:], dtype=np.float64)

    def pop_tx(self) -> list[bytes]:
        out = []
        while (n := self._lib.hmq_module_pop_tx(self._ptr, self._tx)) > 0:
            out.append(self._tx.raw[:n])
        return out

    def clock_reading(self) -> tuple[int, int]:
        """(structure_time_us, pose_age_max_us) of status(), without building the rest: the simulator reads
        them every 0.1 s of every flight, where status() would cost more than the module's own steps."""
        s = self._status_buf
        self._lib.hmq_module_get_status(self._ptr, self._status_ref)
        return s.structure_time_us, s.pose_age_max_us

    def status(self) -> RuntimeStatus:
        s = N.ModuleStatus()
        self._lib.hmq_module_get_status(self._ptr, C.byref(s))

        def v(x: N.Vec) -> np.ndarray:
            return np.array([x.x, x.y, x.z])

        return RuntimeStatus(
            mode=MODES[s.mode],
            last_error=int(s.last_error),
            index=int(s.index),
            configured=bool(s.configured),
            has_program=bool(s.has_program),
            synced=bool(s.synced),
            mocap_fresh=bool(s.mocap_fresh),
            motors_allowed=bool(s.motors_allowed),
            safety_reason=int(s.safety_reason),
            failsafe_phase=int(s.failsafe_phase),
            dof=int(s.dof),
            clock_spread_us=int(s.clock_spread_us),
            latency_us=int(s.latency_us),
            mocap_age_us=int(s.mocap_age_us),
            rx_ok=int(s.rx_ok),
            rx_errors=int(s.rx_errors),
            saturated_steps=int(s.saturated_steps),
            tx_dropped=int(s.tx_dropped),
            mocap_dropped=int(s.mocap_dropped),
            mocap_gated=int(s.mocap_gated),
            mocap_reacquired=int(s.mocap_reacquired),
            clock_outliers=int(s.clock_outliers),
            clock_resets=int(s.clock_resets),
            failsafes=int(s.failsafes),
            emergencies=int(s.emergencies),
            imu_rejected=int(s.imu_rejected),
            structure_time_us=int(s.structure_time_us),
            pos=v(s.pos),
            vel=v(s.vel),
            quat=np.array([s.quat.w, s.quat.x, s.quat.y, s.quat.z]),
            forces=np.array(s.forces[:]),
            ref_pos=v(s.ref.pos),
            att_ref=np.array([s.att_ref.w, s.att_ref.x, s.att_ref.y, s.att_ref.z]),
            clock_offset_us=int(s.clock_offset_us),
            clock_drift_ppm=float(s.clock_drift_ppm),
            failed_rotors=int(s.failed_rotors),
            bounded_steps=int(s.bounded_steps),
            short_steps=int(s.short_steps),
            rotors_detected=int(s.rotors_detected),
            rotor_effectiveness=tuple(float(v) for v in s.rotor_effectiveness),  # type: ignore[arg-type]
            poses_rx=int(s.poses_rx),
            pose_age_max_us=int(s.pose_age_max_us),
            integral_acc=(float(s.integral_acc.x), float(s.integral_acc.y), float(s.integral_acc.z)),
            integral_alpha=(float(s.integral_alpha.x), float(s.integral_alpha.y), float(s.integral_alpha.z)),
            clock_crowded=int(s.clock_crowded),
        )
