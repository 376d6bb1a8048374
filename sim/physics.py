"""The structure's rigid-body physics: Newton-Euler (the paper's eqs. (newton), (euler)).

This is the numpy reference of the C loop in ``sim/csrc/hmq_world.c`` (the
tests fly one session in both and compare); :mod:`hmodquad.sim.world` plugs it
into the loopback transport.

State: position and velocity of S's origin (the centre of mass) in the world,
^W q_S as (w, x, y, z), angular velocity in S, and each rotor's actual thrust.
Rotors follow their commands with a first-order lag and are limited to
[0, max_thrust]. Forces and torques are summed through the design matrix A,
i.e. the true geometry of every rotor (eqs. (fstructure), (taustructure)).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from hmodquad.structure import Structure

GRAVITY = 9.81  # m/s^2
ROTOR_TAU_S = 0.03  # s: a 2-inch propeller on a 1108-size motor spins up in a few tens of ms


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """(w, x, y, z) -> 3 x 3; a (4, n) array gives (3, 3, n)."""
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b for 3-vectors; numpy's cross costs ten times more on one pair."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _quat_rate(q: np.ndarray, w_body: np.ndarray) -> np.ndarray:
    """dq/dt = q (x) (0, w) / 2."""
    qw, qv = q[0], q[1:]
    return 0.5 * np.concatenate(([-qv @ w_body], qw * w_body + _cross(qv, w_body)))


@dataclass
class BodyState:
    pos: np.ndarray  # m, world
    vel: np.ndarray  # m/s, world
    quat: np.ndarray  # ^W q_S, (w, x, y, z)
    omega: np.ndarray  # rad/s, in S


class StructurePhysics:
    """One rigid structure and its rotors."""

    def __init__(self, structure: Structure, rotor_tau_s: float = ROTOR_TAU_S, true: Any = None) -> None:
        """`true` (a hmodquad.sim.world.TrueModel) makes the physics differ from the configured structure."""
        self.structure = structure
        self.mass = structure.mass if true is None else true.mass
        self.inertia = structure.inertia if true is None else true.inertia
        self.inertia_inv = np.linalg.inv(self.inertia)
        self.A = structure.A if true is None else true.A
        self.max_thrust = structure.max_thrust
        self.rotor_tau_s = rotor_tau_s
        self.thrust_gain = np.ones(len(self.max_thrust)) if true is None else true.thrust_gain
        self.state = BodyState(np.zeros(3), np.zeros(3), np.array([1.0, 0, 0, 0]), np.zeros(3))
        self.thrust = np.zeros(len(self.max_thrust))  # N, actual
        self.accel = np.zeros(3)  # m/s^2, world, of the last step

    def _derivative(self, x: np.ndarray, wrench: np.ndarray) -> np.ndarray:
        v, q, w = x[3:6], x[6:10], x[10:13]
        acc = quat_to_matrix(q) @ wrench[:3] / self.mass - np.array([0.0, 0.0, GRAVITY])
        dw = self.inertia_inv @ (wrench[3:] - _cross(w, self.inertia @ w))
        return np.concatenate([v, acc, _quat_rate(q, w), dw])

    def step(self, command_n: np.ndarray, dt: float) -> None:
        """Advance dt seconds with the rotors commanded to command_n (N each): an ideal actuator within [0, max_thrust]."""
        self.step_toward(np.clip(command_n * self.thrust_gain, 0.0, self.max_thrust), dt)

    def step_toward(self, target: np.ndarray, dt: float) -> None:
        """Advance dt seconds with each rotor lagging toward its target thrust (N; sim/actuators.py's chain)."""
        # the rotors' first-order lag, exact over the step; thrust held over the RK4 stages
        self.thrust = target + (self.thrust - target) * np.exp(-dt / self.rotor_tau_s)
        wrench = self.A @ self.thrust
        s = self.state
        x = np.concatenate([s.pos, s.vel, s.quat, s.omega])
        k1 = self._derivative(x, wrench)
        k2 = self._derivative(x + 0.5 * dt * k1, wrench)
        k3 = self._derivative(x + 0.5 * dt * k2, wrench)
        k4 = self._derivative(x + dt * k3, wrench)
        x = x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        q = x[6:10] / np.linalg.norm(x[6:10])
        self.accel = (x[3:6] - s.vel) / dt
        self.state = BodyState(x[0:3], x[3:6], q, x[10:13])

    def specific_force_S(self) -> np.ndarray:
        """What an accelerometer at the centre of mass measures, in S (m/s^2)."""
        return self.A[:3] @ self.thrust / self.mass

    def angular_acceleration(self) -> np.ndarray:
        """d omega / dt in S (rad/s^2) at the present state and rotor thrusts, eq. (euler)."""
        w = self.state.omega
        return self.inertia_inv @ (self.A[3:] @ self.thrust - _cross(w, self.inertia @ w))

    def specific_force_at(self, r_S: np.ndarray) -> np.ndarray:
        """What an accelerometer at r_S (m, in S, from the centre of mass) measures, in S (m/s^2):
        f_COM + alpha x r + omega x (omega x r), the rigid body's acceleration there less gravity."""
        w = self.state.omega
        return self.specific_force_S() + _cross(self.angular_acceleration(), r_S) + _cross(w, _cross(w, r_S))

    def hover_at(self, pos: np.ndarray, quat: np.ndarray) -> None:
        """Place the structure at rest at a pose, rotors at their hover thrusts."""
        self.state = BodyState(np.asarray(pos, dtype=float), np.zeros(3), np.asarray(quat, dtype=float), np.zeros(3))
        self.thrust = np.clip(self.structure.hover.thrusts, 0.0, self.max_thrust)


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """Rotation matrix -> (w, x, y, z) with w >= 0 (Shepperd: the largest pivot)."""
    tr = float(np.trace(R))
    if tr > max(R[0, 0], R[1, 1], R[2, 2]):
        s = 2.0 * np.sqrt(1.0 + tr)
        q = np.array([0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s])
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = np.array([(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s])
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = np.array([(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s])
    else:
        s = 2.0 * np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = np.array([(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s])
    q = q / np.linalg.norm(q)
    return q if q[0] >= 0 else -q
