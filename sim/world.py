"""The world the loopback's modules fly in: physics, their sensors, and a motion-capture system.

Plug a :class:`SimWorld` into :class:`hmodquad.loopback.LoopbackTransport`
(``world=``) and the commander's ``mocap=``: each module then reads its own
gyro and accelerometer (in its own frame) from the physics, its rotor forces
drive the physics, and the commander relays motion-capture poses taken at
120 Hz with a latency, exactly as it would from a real system.

Until a module first commands thrust the structure is held still at its start
pose (on a stand, as it were: the modules are configured and synchronised
first); it is released hovering, rotors at their hover thrusts.
"""

from __future__ import annotations

import bisect

import numpy as np

from hmodquad.commander import Pose
from hmodquad.structure import Structure

from .physics import GRAVITY, StructurePhysics, quat_to_matrix

PHYSICS_DT_S = 0.001  # 1 kHz, two RK4 steps per 500 Hz control step


def _rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


class SimWorld:
    def __init__(
        self,
        structure: Structure,
        start_pos: np.ndarray,
        start_quat: np.ndarray,
        *,
        mocap_rate_hz: float = 120.0,
        mocap_latency_us: int = 10_000,
        mocap_noise_m: float = 0.0,
        seed: int = 0,
    ) -> None:
        self.physics = StructurePhysics(structure)
        self.physics.hover_at(start_pos, start_quat)
        self.held = True
        self.R_SM = [_rot_z(m.yaw) for m in structure.spec.modules]
        self.max_thrust = structure.max_thrust
        self.mocap_period_us = int(1e6 / mocap_rate_hz)
        self.mocap_latency_us = mocap_latency_us
        self.mocap_noise_m = mocap_noise_m
        self.mocap_on = True
        self._rng = np.random.default_rng(seed)
        self._times: list[int] = [0]
        self._poses: list[tuple[np.ndarray, np.ndarray]] = [(self.physics.state.pos.copy(), self.physics.state.quat.copy())]

    # ---- what the modules sense ----

    def sensors(self, module: int, now_us: int) -> tuple[np.ndarray, np.ndarray]:
        s = self.physics.state
        if self.held:
            f_S = quat_to_matrix(s.quat).T @ np.array([0.0, 0.0, GRAVITY])  # the stand holds it up
        else:
            f_S = self.physics.specific_force_S()
        R = self.R_SM[module]
        return R.T @ s.omega, R.T @ f_S

    def apply(self, forces: np.ndarray, now_us: int, dt_us: int) -> None:
        """The modules' normalised rotor forces (n x 4) for the next dt_us."""
        command = np.asarray(forces).ravel() * self.max_thrust
        if self.held and np.any(command > 0):
            self.held = False
        if not self.held:
            steps = max(1, round(dt_us * 1e-6 / PHYSICS_DT_S))
            for _ in range(steps):
                self.physics.step(command, dt_us * 1e-6 / steps)
        self._times.append(now_us + dt_us)
        self._poses.append((self.physics.state.pos.copy(), self.physics.state.quat.copy()))
        if len(self._times) > 4096:
            del self._times[:2048], self._poses[:2048]

    # ---- the motion-capture system, for the commander ----

    def pose_at(self, t_us: int) -> tuple[np.ndarray, np.ndarray]:
        k = max(0, bisect.bisect_right(self._times, t_us) - 1)
        return self._poses[k]

    def mocap(self, now_us: int) -> Pose | None:
        """The newest frame: taken on the 120 Hz grid, delivered mocap_latency_us later."""
        if not self.mocap_on:
            return None
        taken = (now_us - self.mocap_latency_us) // self.mocap_period_us * self.mocap_period_us
        if taken < 0:
            return None
        pos, quat = self.pose_at(taken)
        if self.mocap_noise_m > 0:
            pos = pos + self._rng.normal(0.0, self.mocap_noise_m, 3)
        return Pose(int(taken), pos, quat)
