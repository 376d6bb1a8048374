"""Trajectories checked before flight: can the rotors give the wrench a program asks for, all along it?

The wrench a program needs at time t is what the rigid body must feel to follow the reference exactly:
the force M (g e3 + rdd_d) in the controller's rows (hmq_control.h, with the attitude the DOF's law
gives for it) and the torque I_S wdot + w x I_S w of the attitude reference's own motion (w and wdot
by central differences of ^W R_S^d over the samples). Each sample goes to the core's
hmq_alloc_reach(): the bounded allocation, less the failed rotors, with no bias to speak of. The
controller's feedback needs room on top; the check says only what cannot be flown at all.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .allocation import hover_wrench, margins, reach, row_axes
from .control import Controller, State
from .structure import Structure
from .trajectory import Trajectory

SAMPLE_S = 0.01  # the wrench is sampled every 10 ms (the trajectories' fastest features are 100s of ms)
OPEN_ENDED_S = 30.0  # an open-ended last segment is checked to this program time unless told otherwise
G = 9.81


@dataclass(frozen=True)
class Verdict:
    feasible: bool
    samples: int
    time_s: float = math.nan  # the first time the rotors cannot give the wrench (from the program's start)
    axis: str = ""  # the F axis it misses most (f_x .. tau_z)
    miss: float = 0.0  # N or N m: by how much
    needed: float = 0.0  # N or N m: what that axis needs there (the program's wrench along it)

    def describe(self) -> str:
        if self.feasible:
            return f"feasible ({self.samples} samples)"
        unit = "N" if self.axis.startswith("f") else "N m"
        what = "force" if self.axis.startswith("f") else "torque"
        return (f"at t = {self.time_s:.2f} s the rotors cannot give the {what} along {self.axis} it needs "
                f"({self.needed:+.3f} {unit})")  # fmt: skip


def _vee(m: np.ndarray) -> np.ndarray:
    return np.array([m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]]) / 2.0


def repeats_after(traj: Trajectory) -> float | None:
    """The segment-local time (s) from which the reference repeats itself with traj.period, or None.

    What repeats is the whole reference (position, velocity, acceleration, attitude), so its wrench
    does too: one period past that time holds every wrench the segment will ever ask for. A turning
    yaw changes the wrench in the structure's frame, so yaw_rate != 0 repeats nothing here.
    """
    if traj.yaw_rate != 0.0:
        return None
    if traj.kind == "rectangle":
        return traj.period  # the first loop has no previous loop's last side running into it
    if traj.kind == "circle" or (traj.kind == "helix" and traj.period_z == traj.period):
        return traj.ramp  # after the ramp the phase runs at 2 pi / period (hmq_traj.c)
    if traj.kind == "goto":
        return traj.period  # at rest at its target from then on
    return None


def sample_times(segments: Sequence[tuple[float, Trajectory]], horizon_s: float | None) -> list[tuple[float, int, float]]:
    """(program time, segment, segment-local time) every SAMPLE_S over the program's whole length.

    A segment whose reference repeats (repeats_after) is sampled to one period past that time only:
    the rest asks for nothing new, and a 3000 s circle is checked as fast as a 30 s one.
    """
    out: list[tuple[float, int, float]] = []
    start = 0.0
    for k, (duration, traj) in enumerate(segments):
        last = k == len(segments) - 1
        # an open-ended segment (duration 0) runs to the horizon, counted from the program's start
        length = duration if duration > 0 else max(SAMPLE_S, (OPEN_ENDED_S if horizon_s is None else horizon_s) - start)
        repeat = repeats_after(traj)
        sampled = length if repeat is None else min(length, repeat + traj.period)
        n = max(1, int(math.ceil(sampled / SAMPLE_S - 1e-9)))
        if traj.kind == "hover" and traj.yaw_rate == 0.0:
            n = 2  # a still reference: its wrench is the same all along
        for i in range(n + (1 if last or sampled < length else 0)):  # evenly spaced, the sampled span's end once
            local = (sampled if sampled < length else length) * i / n
            out.append((start + local, k, local))
        start += length
    return out


def required_wrenches(structure: Structure, segments: Sequence[tuple[float, Trajectory]],
                      horizon_s: float | None = None) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """The program's wrench (dof rows, as the controller's) at every sample: (times s, n x dof)."""
    controller = Controller(structure)
    times = sample_times(segments, horizon_s)
    R_SF = structure.R_SF
    forces, R_WS = [], []
    M = structure.mass
    for _, k, local in times:
        ref = segments[k][1].evaluate(local)
        # the desired attitude depends on the position and velocity errors (zero here), not on the attitude
        _, out = controller.thrusts(State(ref.pos, ref.vel, np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3)), ref)
        R = out.R_des @ R_SF.T  # ^W R_S on the reference
        f = M * (np.array([0.0, 0.0, G]) + ref.acc)  # N, world: the controller's M a_r at zero error
        if structure.dof == 4:
            forces.append([f @ out.R_des[:, 2]])
        elif structure.dof == 5:
            forces.append([f @ out.R_des[:, 2], f @ out.R_des[:, 1 if structure.axis5 == "y" else 0]])
        else:
            forces.append(R.T @ f)
        R_WS.append(R)
    t = np.array([p for p, _, _ in times])
    R_WS_arr = np.array(R_WS)
    # the attitude reference's motion: w_S = vee(R^T dR/dt), wdot by differencing w
    omega = np.zeros((len(t), 3))
    for i in range(len(t)):
        a, b = max(i - 1, 0), min(i + 1, len(t) - 1)
        if b > a and t[b] > t[a]:
            omega[i] = _vee(R_WS_arr[i].T @ (R_WS_arr[b] - R_WS_arr[a]) / (t[b] - t[a]))
    wdot = np.gradient(omega, t, axis=0) if len(t) > 1 else np.zeros_like(omega)
    I = structure.inertia
    torque = wdot @ I.T + np.cross(omega, omega @ I.T)
    return t, np.column_stack([np.array(forces), torque])


def check_program(structure: Structure, segments: Sequence[tuple[float, Trajectory]], *,
                  horizon_s: float | None = None, failed_rotors: int = 0) -> Verdict:  # fmt: skip
    """The first time (if any) the program asks for a wrench the rotors cannot give."""
    t, wrenches = required_wrenches(structure, segments, horizon_s)
    axes = row_axes(structure)
    row_norm = np.array(structure.config.alloc.row_norm[: structure.dof], dtype=np.float64)
    T = np.eye(structure.dof)  # the rows into F axes (hmq_alloc.h)
    T[structure.dof - 3 :, structure.dof - 3 :] = structure.R_SF.T
    if structure.dof == 6:
        T[:3, :3] = structure.R_SF.T
    # which axis asks too much: the solver gives way on the lowest priority first, so its misses do
    # not say; the demand beyond hover against the hover margin along each axis does
    hover = T @ hover_wrench(structure)
    m = margins(structure, failed_rotors=failed_rotors)
    for ti, w in zip(t, wrenches):
        r = reach(structure, w, failed_rotors)
        if not r.reachable:
            extra = T @ w - hover
            ratio = []
            for k, a in enumerate(axes):
                room = m[a]["plus" if extra[k] >= 0 else "minus"] if m[a] else 0.0
                ratio.append(abs(extra[k]) / max(room, 1e-9))
            k = int(np.argmax(ratio))
            return Verdict(False, len(t), float(ti), axes[k], float(r.miss[axes[k]]), float((T @ w)[k]))
    return Verdict(True, len(t))
