"""The H-ModQuad controller, run by the C core exactly as on board (``hmq_control.h``)."""

from __future__ import annotations

import ctypes as C
import math
from dataclasses import dataclass

import numpy as np

from . import _native as N
from .structure import Structure
from .trajectory import Reference

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class Gains:
    """Diagonal gains: kp (1/s^2) and kv (1/s) per world axis, kR (1/s^2) and kw (1/s) per F axis.

    ki (1/s^3, per world axis) is a position integral and kiR (1/s^3, per F axis) an attitude
    integral the module runtime applies (0: the paper's PD law); this stateless Controller does not
    integrate. max_tilt (rad) bounds how far the commanded acceleration a_r may lean from vertical
    (the controller's envelope, hmq_control.h). Ranges are the C core's (hmq_gains_validate):
    kp (0, 400], kv (0, 100], kR (0, 4000], kw (0, 250], ki [0, 100], kiR [0, 2000], max_tilt [5, 80] deg.
    """

    kp: Vec3
    kv: Vec3
    kR: Vec3
    kw: Vec3
    ki: Vec3 = (0.0, 0.0, 0.0)
    max_tilt: float = math.radians(35.0)
    kiR: Vec3 = (0.0, 0.0, 0.0)  # after max_tilt: Gains(kp, kv, kR, kw, ki, max_tilt) keeps its meaning

    @classmethod
    def default(cls) -> Gains:
        g = N.Gains()
        N.lib().hmq_gains_default(C.byref(g))
        return cls.from_c(g)

    @classmethod
    def from_c(cls, g: N.Gains) -> Gains:
        def t(v: N.Vec) -> Vec3:
            return (float(v.x), float(v.y), float(v.z))

        return cls(t(g.kp), t(g.kv), t(g.kR), t(g.kw), t(g.ki), float(g.max_tilt), t(g.kiR))

    def to_c(self) -> N.Gains:
        g = N.Gains(kp=N.Vec(*self.kp), kv=N.Vec(*self.kv), kR=N.Vec(*self.kR), kw=N.Vec(*self.kw), ki=N.Vec(*self.ki),
                    kiR=N.Vec(*self.kiR), max_tilt=self.max_tilt)  # fmt: skip
        N.check(N.lib().hmq_gains_validate(C.byref(g)))
        return g


@dataclass(frozen=True)
class State:
    """The structure's estimated state."""

    pos: np.ndarray  # m, S's origin in the world
    vel: np.ndarray  # m/s, world
    quat: np.ndarray  # ^W q_S as (w, x, y, z)
    omega: np.ndarray  # rad/s, in S

    @classmethod
    def at_rest(cls, pos: np.ndarray | Vec3, quat: np.ndarray | None = None) -> State:
        q = np.array([1.0, 0.0, 0.0, 0.0]) if quat is None else np.asarray(quat, dtype=np.float64)
        return cls(np.asarray(pos, dtype=np.float64), np.zeros(3), q, np.zeros(3))

    def to_c(self) -> N.State:
        return N.State(N.Vec(*self.pos), N.Vec(*self.vel), N.Quat(*self.quat), N.Vec(*self.omega))


@dataclass(frozen=True)
class ControlOutput:
    wrench: np.ndarray  # the dof-row wrench B^+ multiplies
    a_r: np.ndarray  # m/s^2, world, eq. (fd)
    R_des: np.ndarray  # ^W R_F^d
    e_R: np.ndarray  # F coordinates
    e_w: np.ndarray  # F coordinates
    torque: np.ndarray  # N m, S


def _vec(v: N.Vec) -> np.ndarray:
    return np.array([v.x, v.y, v.z], dtype=np.float64)


class Controller:
    """One structure's controller; the configuration is the one the structure was built with."""

    def __init__(self, structure: Structure, gains: Gains | None = None, failed_rotors: int = 0) -> None:
        self.structure = structure
        self.gains = gains or Gains.default()
        self._gains = self.gains.to_c()
        self._lib = N.lib()
        # the bounded allocation's state, as a module keeps it (warm start from the last call)
        self._work = N.AllocWork()
        self._lib.hmq_alloc_work_init(C.byref(self._work))
        self._work.failed = failed_rotors

    def _output(self, out: N.ControlOut) -> ControlOutput:
        return ControlOutput(
            wrench=np.array(out.wrench[: out.rows], dtype=np.float64),
            a_r=_vec(out.a_r),
            R_des=np.array([[out.R_des.m[r][c] for c in range(3)] for r in range(3)], dtype=np.float64),
            e_R=_vec(out.e_R),
            e_w=_vec(out.e_w),
            torque=_vec(out.torque),
        )

    def thrusts(self, state: State, ref: Reference) -> tuple[np.ndarray, ControlOutput]:
        """All 4n rotor thrusts in N (not clipped), and the controller's intermediate values."""
        u = (C.c_float * N.MAX_ROTORS)()
        out = N.ControlOut()
        code = self._lib.hmq_control_structure(
            C.byref(self.structure.config), C.byref(self._gains), C.byref(state.to_c()), C.byref(ref.to_c()),
            C.byref(out), u,
        )
        N.check(code)
        n = len(self.structure.max_thrust)
        return np.array(u[:n], dtype=np.float64), self._output(out)

    def module_forces(self, module: int, state: State, ref: Reference) -> tuple[np.ndarray, int]:
        """One module's four normalised forces in [0, 1] (M1..M4) from the bounded allocation, and its
        saturation bit mask (rotors at a bound of their range when the pseudo-inverse left one)."""
        forces = (C.c_float * 4)()
        sat = C.c_uint8(0)
        code = self._lib.hmq_control_module(
            C.byref(self.structure.config), C.byref(self._gains), C.byref(state.to_c()), C.byref(ref.to_c()),
            module, C.byref(self._work), None, forces, C.byref(sat),
        )
        N.check(code, module)
        return np.array(forces[:], dtype=np.float64), int(sat.value)

    @property
    def last_allocation(self) -> np.ndarray:
        """Every rotor's thrust (N) of the last module_forces() call's bounded allocation."""
        return np.array(self._work.u[: len(self.structure.max_thrust)], dtype=np.float64)
