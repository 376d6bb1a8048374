"""A closed-loop test harness: the C controller flying the numpy reference dynamics.

Ideal world (true state fed back, no noise), rotors with a first-order lag and
thrust limits [0, max_thrust]: enough to show that the default gains fly the
paper's structures. The simulator proper, with sensors, estimator, latency and
radio, is the simulator's job, not this harness's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

import reference as ref
from hmodquad.control import Controller, State
from hmodquad.structure import Structure
from hmodquad.trajectory import Trajectory

CONTROL_DT = 0.002  # s, the firmware's 500 Hz attitude rate
ROTOR_TAU = 0.03  # s, rotor thrust time constant (a 2-inch prop on a 1108 motor is a few tens of ms)


@dataclass
class FlightLog:
    t: np.ndarray
    pos: np.ndarray
    pos_ref: np.ndarray
    att_err: np.ndarray  # rad, |rotation angle| between ^W R_F and ^W R_F^d
    R_WS: np.ndarray
    saturated: np.ndarray  # fraction of rotors clipped per step

    def after(self, t0: float) -> np.ndarray:
        return self.t >= t0

    def pos_rmse(self, t0: float = 1.0) -> float:
        m = self.after(t0)
        return float(np.sqrt(np.mean(np.sum((self.pos[m] - self.pos_ref[m]) ** 2, axis=1))))

    def att_rmse_deg(self, t0: float = 1.0) -> float:
        m = self.after(t0)
        return float(np.degrees(np.sqrt(np.mean(self.att_err[m] ** 2))))


def rotation_angle(R: np.ndarray) -> float:
    return float(np.arccos(np.clip((np.trace(R) - 1) / 2, -1.0, 1.0)))


def fly(structure: Structure, traj: Trajectory, duration: float) -> FlightLog:
    rs = ref.structure(ref.ref_from_spec(structure.spec))
    controller = Controller(structure)
    r0 = traj.evaluate(0.0)
    # start at rest on the start pose, F at the reference attitude
    _, out0 = controller.thrusts(State.at_rest(r0.pos), r0)
    R_WS0 = out0.R_des @ structure.R_SF.T
    x = np.concatenate([r0.pos, np.zeros(3), ref.R_to_quat(R_WS0), np.zeros(3)])
    thrust = structure.hover.thrusts.clip(0, structure.max_thrust)
    steps = int(round(duration / CONTROL_DT))
    log = {k: [] for k in ("t", "pos", "pos_ref", "att_err", "R_WS", "saturated")}
    alpha = 1.0 - np.exp(-CONTROL_DT / ROTOR_TAU)
    for k in range(steps):
        t = k * CONTROL_DT
        r = traj.evaluate(t)
        state = State(x[0:3], x[3:6], x[6:10], x[10:13])
        u, out = controller.thrusts(state, r)
        command = u.clip(0, structure.max_thrust)
        R_WS = ref.quat_to_R(x[6:10])
        log["t"].append(t)
        log["pos"].append(x[0:3].copy())
        log["pos_ref"].append(r.pos)
        log["att_err"].append(rotation_angle(out.R_des.T @ R_WS @ structure.R_SF))
        log["R_WS"].append(R_WS)
        log["saturated"].append(float(np.mean(command != u)))
        # rotors lag the command; the thrust is held over the step (zero-order hold)
        thrust = thrust + alpha * (command - thrust)
        x = ref.rk4_step(rs, x, thrust, CONTROL_DT)
    return FlightLog(**{k: np.array(v) for k, v in log.items()})
