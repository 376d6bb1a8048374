"""The world the loopback's modules fly in: physics, their sensors, and a motion-capture system.

Plug a :class:`SimWorld` into :class:`hmodquad.loopback.LoopbackTransport`
(``world=``) and the commander's ``mocap=``: each module then reads its own
gyro and accelerometer (in its own frame, on its own board away from the
centre of mass, with the rotors' vibration, noise and bias) from the physics, its rotor forces drive the physics, and the commander relays
motion-capture frames taken at 120 Hz, delivered late and sometimes lost,
exactly as it would from a real system.

Until a module first commands thrust the structure is held still at its start
pose (on a stand, as it were: the modules are configured and synchronised
first); it is released hovering, rotors at their hover thrusts.
"""

from __future__ import annotations

import bisect
import math
import random
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from hmodquad.commander import Pose
from hmodquad.loopback import Link
from hmodquad.structure import Structure

from .actuators import IDEAL, ActuatorChain, module_actuators
from .physics import GRAVITY, StructurePhysics, quat_to_matrix
from .vibration import BoardVibration

PHYSICS_DT_S = 0.001  # 1 kHz, two RK4 steps per 500 Hz control step


@dataclass(frozen=True)
class Imperfections:
    """What makes the simulated world unlike the model. Defaults are the simulator's defaults."""

    gyro_noise_rad_s: float = 0.005  # white, per 500 Hz sample (0.3 deg/s): a MEMS gyro like the BMI088
    gyro_bias_rad_s: float = 0.005  # constant per module and axis, uniform +-
    accel_noise_m_s2: float = 0.05  # white, per sample
    accel_bias_m_s2: float = 0.05  # constant per module and axis, uniform +-
    # each rotor's imbalance at its own board, peak at full thrust, before the board's 30 Hz filter
    # (sim/vibration.py; an assumption of the right order, see docs/simulator.md): at hover the
    # filter leaves 0.015-0.06 m/s^2 RMS per horizontal axis for the controller
    accel_vibration_m_s2: float = 10.0
    mocap_noise_m: float = 0.0005  # per axis, per frame (a well-calibrated optical system)
    mocap_noise_rad: float = 0.002  # per axis, per frame (0.1 deg)
    mocap_latency_us: int = 10_000  # from the frame being taken to the host having it
    mocap_dropout: float = 0.005  # probability a frame is lost
    # the radio channel: a Crazyradio's airtime, retries, queueing and polls (sim/csrc/hmq_radio.h,
    # docs/radio.md); off, the ideal channel: only the delays and loss below
    radio_airtime: bool = True
    # past the channel, each packet, each way: the board's path (a 38-byte syslink frame at 1 Mbaud is
    # 0.38 ms, then the firmware's tasks, the app task within a 1 ms tick) and the host's stack
    radio_latency_us: int = 500  # minimum
    radio_jitter_us: int = 1000  # uniform [0, jitter]
    radio_loss: float = 0.01  # each packet (and each acknowledgement), each way
    clock_drift_ppm: float = 100.0  # each module's crystal, uniform +-
    rotor_thrust_error: float = 0.0  # each rotor's true thrust coefficient, relative, uniform +-
    rotor_tilt_error_deg: float = 0.0  # each rotor's true roll and pitch, uniform +-
    mass_error: float = 0.0  # the true mass, relative
    inertia_error: float = 0.0  # the true inertia, relative (all axes together)
    com_offset_m: float = 0.0  # the true centre of mass, this far from the configured one, in S's xy plane
    # the actuators (sim/actuators.py; off when None)
    true_thrust_curve: tuple[float, float, float] | None = None  # every rotor's true T(u), N; None: as configured
    battery_charge: float | None = None  # the LiPo's state of charge at the start, 0..1; None: an ideal supply

    @classmethod
    def ideal(cls) -> Imperfections:
        """Every imperfection off: exact sensors, instant lossless radio, perfect clocks, the configured actuators."""
        return cls(**{f.name: None if f.default is None else 0 for f in fields(cls)})


def radio_links(imperfections: Imperfections, n_modules: int, seed: int) -> list[Link]:
    """Each module's simulated link and clock: the imperfections' radio, a drift and a boot offset drawn per module."""
    rng = random.Random(seed)
    imp = imperfections
    return [
        Link(
            latency_us=imp.radio_latency_us,
            jitter_us=imp.radio_jitter_us,
            loss=imp.radio_loss,
            drift_ppm=rng.uniform(-1, 1) * imp.clock_drift_ppm,
            boot_offset_us=rng.randint(0, 10**9),
        )
        for _ in range(n_modules)
    ]


@dataclass(frozen=True)
class TrueModel:
    """The structure as it really is, where it differs from what the modules were configured with."""

    A: np.ndarray  # 6 x 4n, about the true centre of mass
    mass: float
    inertia: np.ndarray
    thrust_gain: np.ndarray  # per rotor
    com_offset: np.ndarray = field(default_factory=lambda: np.zeros(3))  # m, in S: the true centre of mass

    @classmethod
    def of(cls, structure: Structure, imp: Imperfections, rng: np.random.Generator) -> TrueModel:
        n_rotors = len(structure.max_thrust)
        gain = 1.0 + rng.uniform(-1, 1, n_rotors) * imp.rotor_thrust_error
        A = structure.A.copy()
        if imp.rotor_tilt_error_deg:
            err = np.radians(imp.rotor_tilt_error_deg) * rng.uniform(-1, 1, (n_rotors, 2))
            for c in range(n_rotors):
                m = structure.spec.modules[c // 4]
                roll, pitch = m.tilts[c % 4]
                axis = _rot_z(m.yaw) @ _rot_y(pitch + err[c, 1]) @ _rot_x(roll + err[c, 0]) @ np.array([0.0, 0.0, 1.0])
                drag = A[3:, c] - np.cross(structure.rotor_positions[c], A[:3, c])  # kappa km/kf axis
                drag_per_axis = float(drag @ A[:3, c])  # kappa km/kf
                A[:3, c] = axis
                A[3:, c] = np.cross(structure.rotor_positions[c], axis) + drag_per_axis * axis
        offset = np.zeros(3)
        if imp.com_offset_m:
            angle = rng.uniform(0.0, 2 * np.pi)
            offset = imp.com_offset_m * np.array([np.cos(angle), np.sin(angle), 0.0])
            A[3:] -= np.cross(offset, A[:3].T).T  # the lever arms about the true centre of mass
        return cls(A, structure.mass * (1 + imp.mass_error), structure.inertia * (1 + imp.inertia_error), gain, offset)

    def boards(self, structure: Structure) -> np.ndarray:
        """n x 3 (m, in S): each module's IMU, on its board at the module's centre, from the true centre of mass."""
        centres = np.array([[m.position[0], m.position[1], 0.0] for m in structure.spec.modules])
        return centres - structure.com - self.com_offset


def _rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _noisy_quat(q: Sequence[float], rx: float, ry: float, rz: float) -> tuple[float, float, float, float]:
    """exp(r / 2) (x) q for a small rotation vector r, in plain floats (a 120 Hz hot path)."""
    angle = math.sqrt(rx * rx + ry * ry + rz * rz)
    if angle < 1e-12:
        return (float(q[0]), float(q[1]), float(q[2]), float(q[3]))
    k = math.sin(angle / 2) / angle
    aw, ax, ay, az = math.cos(angle / 2), k * rx, k * ry, k * rz
    bw, bx, by, bz = (float(v) for v in q)
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


class WithMocap:
    """What both worlds give the commander: a motion-capture source and its switch (self._mocap)."""

    _mocap: MocapFrames

    @property
    def mocap_on(self) -> bool:
        return self._mocap.on

    @mocap_on.setter
    def mocap_on(self, on: bool) -> None:
        self._mocap.on = on

    def mocap(self, now_us: int) -> Pose | None:
        return self._mocap(now_us)


class SimWorld(WithMocap):
    def __init__(
        self,
        structure: Structure,
        start_pos: np.ndarray,
        start_quat: np.ndarray,
        *,
        imperfections: Imperfections | None = None,
        mocap_rate_hz: float = 120.0,
        seed: int = 0,
    ) -> None:
        imp = Imperfections.ideal() if imperfections is None else imperfections
        self.imperfections = imp
        self._rng = np.random.default_rng(seed)
        n_rotors = len(structure.max_thrust)
        self.true = TrueModel.of(structure, imp, self._rng)
        self.physics = StructurePhysics(structure, true=self.true)
        self.physics.hover_at(start_pos, start_quat)
        self.held = True
        n = len(structure.spec.modules)
        self.R_SM = [_rot_z(m.yaw) for m in structure.spec.modules]
        self.boards = self.true.boards(structure)
        self.vibration = BoardVibration(structure, imp.accel_vibration_m_s2, seed)
        self.gyro_bias = self._rng.uniform(-1, 1, (n, 3)) * imp.gyro_bias_rad_s
        self.accel_bias = self._rng.uniform(-1, 1, (n, 3)) * imp.accel_bias_m_s2
        self.max_thrust = structure.max_thrust
        self.actuators = module_actuators(structure, imp.true_thrust_curve, imp.battery_charge)
        self.chains = [ActuatorChain(a) for a in self.actuators]
        self._cfg_curves = np.concatenate([a.cfg_curves for a in self.actuators])
        self._true_max = np.concatenate([a.true_curves.sum(axis=1) for a in self.actuators])
        self._modules: Sequence[Any] = ()  # the runtimes, for their modes (the platform is armed with them)
        self._mocap = MocapFrames(imp, self._rng, self.pose_at, mocap_rate_hz)
        self._times: list[int] = [0]
        self._poses: list[tuple[np.ndarray, np.ndarray]] = [(self.physics.state.pos.copy(), self.physics.state.quat.copy())]
        self.commands = np.zeros(n_rotors)  # N, the last step's commanded thrusts

    # ---- what the modules sense ----

    def sensors(self, module: int, now_us: int) -> tuple[np.ndarray, np.ndarray]:
        """The module's gyro (rad/s) and accelerometer (m/s^2) in its own frame, read on its board."""
        s = self.physics.state
        if self.held:
            f_S = quat_to_matrix(s.quat).T @ np.array([0.0, 0.0, GRAVITY])  # the stand holds it up
        else:
            f_S = self.physics.specific_force_at(self.boards[module])
        R = self.R_SM[module]
        imp = self.imperfections
        gyro = R.T @ s.omega + self.gyro_bias[module]
        accel = R.T @ f_S + self.vibration.out[module] + self.accel_bias[module]
        if imp.gyro_noise_rad_s:
            gyro = gyro + self._rng.normal(0.0, imp.gyro_noise_rad_s, 3)
        if imp.accel_noise_m_s2:
            accel = accel + self._rng.normal(0.0, imp.accel_noise_m_s2, 3)
        return gyro, accel

    def watch(self, modules: Sequence[Any]) -> None:
        """The module runtimes (the loopback passes them): the platform is armed while each one is."""
        self._modules = modules

    def _armed(self) -> list[bool]:
        if not self._modules:
            return [True] * len(self.chains)
        return [m.status().mode in ("armed", "flying", "landing", "failsafe") for m in self._modules]

    def apply(self, forces: np.ndarray, now_us: int, dt_us: int) -> None:
        """The modules' commands u (n x 4) for the next dt_us, through each board to its rotors."""
        u = np.asarray(forces, dtype=np.float64).ravel()
        k = self._cfg_curves
        self.commands = k[:, 0] + u * (k[:, 1] + u * k[:, 2])  # N: what the modules ask for (the log)
        if self.held and np.any(u > 0):
            self.held = False
        if not self.held:
            armed = self._armed()
            steps = max(1, round(dt_us * 1e-6 / PHYSICS_DT_S))
            dt = dt_us * 1e-6 / steps
            for s in range(steps):
                target = np.concatenate([c.targets(u[4 * i : 4 * i + 4], True, armed[i]) for i, c in enumerate(self.chains)])
                target = target * self.physics.thrust_gain
                ideal = np.repeat([a.kind == IDEAL for a in self.actuators], 4)
                target = np.where(ideal, np.minimum(target, self._true_max), target)
                self.physics.step_toward(np.maximum(target, 0.0), dt)
                self.vibration.sample(self.physics.thrust, dt)
                t_us = now_us + s * dt_us // steps
                for i, c in enumerate(self.chains):
                    c.battery_step(self.physics.thrust[4 * i : 4 * i + 4], dt, t_us)
        self._times.append(now_us + dt_us)
        self._poses.append((self.physics.state.pos.copy(), self.physics.state.quat.copy()))
        if len(self._times) > 4096:
            del self._times[:2048], self._poses[:2048]

    # ---- the motion-capture system, for the commander ----

    def pose_at(self, t_us: int) -> tuple[np.ndarray, np.ndarray]:
        k = max(0, bisect.bisect_right(self._times, t_us) - 1)
        return self._poses[k]

class MocapFrames:
    """A motion-capture system: frames on a 120 Hz grid, delivered late, noisy, sometimes lost."""

    def __init__(
        self,
        imperfections: Imperfections,
        rng: np.random.Generator,
        pose_at: Callable[[int], tuple[np.ndarray, np.ndarray]],
        rate_hz: float = 120.0,
    ) -> None:
        self.imp = imperfections
        self.rng = rng
        self.pose_at = pose_at
        self.period_us = int(1e6 / rate_hz)
        self.on = True
        self._frame: tuple[int, Pose | None] = (-1, None)

    def __call__(self, now_us: int) -> Pose | None:
        """The newest frame the host has at now_us, or None (off, lost, or none yet)."""
        if not self.on:
            return None
        imp = self.imp
        frame = (now_us - imp.mocap_latency_us) // self.period_us
        if frame < 0:
            return None
        if frame != self._frame[0]:  # each frame is drawn once: its noise, and whether it is lost
            taken = int(frame * self.period_us)
            pos, quat = self.pose_at(taken)
            if imp.mocap_dropout and self.rng.random() < imp.mocap_dropout:
                pose = None
            else:
                if imp.mocap_noise_m or imp.mocap_noise_rad:
                    noise = self.rng.standard_normal(6).tolist()  # one draw per frame: position, attitude
                    sm, sr = imp.mocap_noise_m, imp.mocap_noise_rad
                    pos = [pos[k] + sm * noise[k] for k in range(3)]
                    if sr:
                        quat = _noisy_quat(quat, sr * noise[3], sr * noise[4], sr * noise[5])
                pose = Pose(taken, np.asarray(pos), np.asarray(quat))
            self._frame = (frame, pose)
        return self._frame[1]
