"""The Crazyflie supervisor's tumble check against a program's attitude envelope.

The firmware's supervisor (crazyflie-firmware 2a18fc29, ``supervisor.c``,
``isTumbledCheck``) cuts the motors when the body accelerometer's z reading
stays below 0.5 g for 1 s (about 60 deg of tilt when still) or below -0.2 g
(upside down) for 0.1 s; the parameter ``supervisor.tmblChckEn`` turns it on or
off. A module's body frame is S turned about z (modules dock level), so what
its accelerometer reads along z is the structure's specific force along z_S.

A structure whose program keeps that specific force above the trip level flies
with the check on, where it still catches a crash. A 5- or 6-DOF structure told
to hold a large attitude would be cut by it, so ``hmodquad fly`` turns it off
for such a program (the module runtime's own failsafes then stand alone) and
says so. The decision samples the whole program (take-off and trajectory) every
10 ms and keeps a margin of 0.1 g for tracking errors and vibration.

Specific force along z_S at a reference (a the reference acceleration, g e3):
- 6 DOF: z_S = ^W R_F^d (^S R_F)^T e3 with ^W R_F^d = Rot(z, yaw) Rot(y, pitch)
  Rot(x, roll), so f_z = z_S . (a + g e3);
- 4 DOF: the force is along z_F, which the controller turns along a + g e3, so
  f_z = |a + g e3| (^S R_F)_zz;
- 5 DOF: bounded below by |a + g e3| cos(angle(a + g e3, e3) + |pitch| + |roll|
  + angle(z_S, z_F)), the tilt of z_S from the force being at most those angles.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .structure import Structure
from .trajectory import Reference, Trajectory

G = 9.81
TRIP_ACC_Z_G = 0.5  # SUPERVISOR_TUMBLE_CHECK_ACCEPTED_TILT_ACCZ
TRIP_TIME_S = 1.0  # SUPERVISOR_TUMBLE_CHECK_ACCEPTED_TILT_TIME
MARGIN_G = 0.1
SAMPLE_S = 0.01
PARAM = "supervisor.tmblChckEn"


@dataclass(frozen=True)
class TumbleDecision:
    enable: bool
    min_acc_z_g: float  # the least specific force along z_S the program needs (g)
    at_s: float  # program time of that least value

    def describe(self) -> str:
        verdict = "on" if self.enable else "off"
        why = (f"the program's least specific force along z_S is {self.min_acc_z_g:.2f} g at t = {self.at_s:.2f} s; "
               f"the supervisor trips below {TRIP_ACC_Z_G:g} g held {TRIP_TIME_S:g} s (margin {MARGIN_G:g} g)")  # fmt: skip
        return f"tumble check {verdict}: {why}"


def _rot(yaw: float, pitch: float, roll: float) -> np.ndarray:
    cy, sy, cp, sp, cr, sr = math.cos(yaw), math.sin(yaw), math.cos(pitch), math.sin(pitch), math.cos(roll), math.sin(roll)
    Rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    Ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    Rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    return Rz @ Ry @ Rx


def specific_force_z_g(structure: Structure, ref: Reference) -> float:
    """The specific force along z_S (in g) the structure has while following ref exactly."""
    f = np.asarray(ref.acc, dtype=np.float64) + np.array([0.0, 0.0, G])
    norm = float(np.linalg.norm(f))
    cos_sf = float(np.clip(structure.R_SF[2, 2], -1.0, 1.0))  # z_S . z_F
    if structure.dof == 6:
        z_s = _rot(ref.yaw, ref.pitch, ref.roll) @ structure.R_SF.T @ np.array([0.0, 0.0, 1.0])
        return float(z_s @ f) / G
    if structure.dof == 4:
        return norm * cos_sf / G
    tilt = math.acos(float(np.clip(f[2] / norm, -1.0, 1.0))) if norm > 0 else 0.0
    bound = tilt + abs(ref.pitch) + abs(ref.roll) + math.acos(cos_sf)
    return norm * math.cos(min(bound, math.pi)) / G


def decide(structure: Structure, program: Sequence[tuple[float, Trajectory]]) -> TumbleDecision:
    """Whether the tumble check can stay on for this program (segments of (duration s, trajectory))."""
    worst, at, t0 = math.inf, 0.0, 0.0
    for duration, trajectory in program:
        for tau in np.arange(0.0, max(duration, 0.0) + 1e-9, SAMPLE_S):
            v = specific_force_z_g(structure, trajectory.evaluate(float(tau)))
            if v < worst:
                worst, at = v, t0 + float(tau)
        t0 += duration
    return TumbleDecision(worst >= TRIP_ACC_Z_G + MARGIN_G, worst, at)
