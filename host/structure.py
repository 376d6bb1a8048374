"""Structures: what the modules are, and what the C core computes from them.

Units are SI and angles radians throughout this module; degrees appear only at
the edges (structure files, the CLI). Rotor order is M1..M4 as the Crazyflie's
motors (front-right, rear-right, rear-left, front-left).
"""

from __future__ import annotations

import ctypes as C
from dataclasses import dataclass, field, replace

import numpy as np

from . import _native as N
from .motor import MotorModel

Vec2 = tuple[float, float]
Vec3 = tuple[float, float, float]
Tilt = tuple[float, float]  # (roll, pitch), rad, eq. (ori): Rot(y, pitch) Rot(x, roll)


class StructureError(ValueError):
    """The core refused a structure; ``module`` is the 0-based offending module or None."""

    def __init__(self, message: str, module: int | None = None, code: int = 0) -> None:
        super().__init__(message)
        self.module = module
        self.code = code


@dataclass(frozen=True)
class ModuleParams:
    """Physical parameters of one module."""

    mass: float  # kg
    size: Vec3  # m, cuboid extents along module x, y, z
    rotor_offset: float  # m, rotors at (+-d, +-d, 0)
    max_thrust: tuple[float, float, float, float]  # N per rotor, M1..M4
    km_over_kf: float  # m, drag torque per newton of thrust
    inertia: tuple[Vec3, Vec3, Vec3] | None = None  # kg m^2 about the module COM; None: solid cuboid
    motor: MotorModel | None = None  # None: linear rotors, T(u) = max_thrust u, idle 0; else max_thrust = T(1)
    board: str | None = None  # a hmodquad.boards name ("bolt", "cf2", ...); None: the simulator's ideal actuator

    @classmethod
    def default(cls) -> ModuleParams:
        """The core's defaults: the paper's 135 g, 12 cm module."""
        p = N.ModuleParams()
        N.lib().hmq_module_params_default(C.byref(p))
        return cls(
            mass=float(p.mass),
            size=(float(p.size[0]), float(p.size[1]), float(p.size[2])),
            rotor_offset=float(p.rotor_offset),
            max_thrust=tuple(float(v) for v in p.max_thrust),  # type: ignore[arg-type]
            km_over_kf=float(p.km_over_kf),
        )


@dataclass(frozen=True)
class ModuleSpec:
    """One module: where it is docked and how its rotors are tilted."""

    name: str
    position: Vec2  # m, centre in the first module's frame
    yaw: float  # rad, relative to the first module
    tilts: tuple[Tilt, Tilt, Tilt, Tilt]  # per rotor, M1..M4
    params: ModuleParams

    @classmethod
    def r_module(
        cls,
        name: str,
        position: Vec2,
        roll: float = 0.0,
        pitch: float = 0.0,
        yaw: float = 0.0,
        params: ModuleParams | None = None,
    ) -> ModuleSpec:
        """An R-module: all four rotors share one tilt (roll, pitch in rad)."""
        return cls(name, position, yaw, ((roll, pitch),) * 4, params or ModuleParams.default())

    @classmethod
    def from_c(cls, name: str, m: N.ModuleSpec) -> ModuleSpec:
        p = m.params
        inertia = _mat(p.inertia) if p.has_inertia else None
        motor = None
        if p.has_motor:
            curves = tuple(tuple(float(v) for v in p.motor[j].curve) for j in range(4))
            motor = MotorModel(curves, float(p.motor[0].idle))  # type: ignore[arg-type]
        params = ModuleParams(
            mass=float(p.mass),
            size=(float(p.size[0]), float(p.size[1]), float(p.size[2])),
            rotor_offset=float(p.rotor_offset),
            max_thrust=tuple(float(v) for v in p.max_thrust),  # type: ignore[arg-type]
            km_over_kf=float(p.km_over_kf),
            inertia=None if inertia is None else tuple(tuple(float(v) for v in row) for row in inertia),  # type: ignore[arg-type]
            motor=motor,
        )
        tilts = tuple((float(t.roll), float(t.pitch)) for t in m.tilt)
        return cls(name, (float(m.x), float(m.y)), float(m.yaw), tilts, params)  # type: ignore[arg-type]

    def to_c(self) -> N.ModuleSpec:
        m = N.ModuleSpec()
        m.x, m.y = self.position
        m.yaw = self.yaw
        for j, (roll, pitch) in enumerate(self.tilts):
            m.tilt[j].roll, m.tilt[j].pitch = roll, pitch
        p = self.params
        m.params.mass = p.mass
        for k in range(3):
            m.params.size[k] = p.size[k]
        m.params.rotor_offset = p.rotor_offset
        for j in range(4):
            m.params.max_thrust[j] = p.max_thrust[j]
        m.params.km_over_kf = p.km_over_kf
        m.params.has_inertia = p.inertia is not None
        if p.inertia is not None:
            for r in range(3):
                for c in range(3):
                    m.params.inertia.m[r][c] = p.inertia[r][c]
        m.params.has_motor = p.motor is not None
        if p.motor is not None:
            for j, curve in enumerate(p.motor.curves):
                for k in range(3):
                    m.params.motor[j].curve[k] = curve[k]
                m.params.motor[j].idle = p.motor.idle
        return m


@dataclass(frozen=True)
class StructureSpec:
    """A structure: modules in order; the first defines the structure frame S."""

    modules: tuple[ModuleSpec, ...]
    name: str = "structure"

    def to_c(self) -> N.StructureSpec:
        if not 1 <= len(self.modules) <= N.MAX_MODULES:
            raise StructureError(f"a structure has 1 to {N.MAX_MODULES} modules, this one has {len(self.modules)}")
        s = N.StructureSpec()
        s.n_modules = len(self.modules)
        for i, m in enumerate(self.modules):
            s.modules[i] = m.to_c()
        return s

    def with_name(self, name: str) -> StructureSpec:
        return replace(self, name=name)


@dataclass(frozen=True)
class Hover:
    """Rotor thrusts that hold the structure still with z_F vertical: the bounded allocation the modules fly.

    feasible: some allocation within every rotor's range gives the hover wrench. bounded: the
    paper's pseudo-inverse hover leaves a range (pinv_* are its fractions), so the modules hover on
    the bounded allocation instead. shortfall: the largest axis error, in rotor newtons (hmq_alloc.h).
    """

    feasible: bool
    max_rotor_fraction: float
    min_rotor_fraction: float
    thrusts: np.ndarray  # N, (4n,)
    bounded: bool = False
    pinv_max_fraction: float = 0.0
    pinv_min_fraction: float = 0.0
    shortfall: float = 0.0


@dataclass(frozen=True)
class Balance:
    """A module's balance (Problem 1) with every rotor at 1 N, in its own frame."""

    balanced: bool
    torque: np.ndarray  # N m per N
    torque_thrust: np.ndarray  # eq. (Atf0) residual
    torque_drag: np.ndarray  # eq. (Atd0) residual
    force: np.ndarray  # eq. (F): lambda R* e3


def _vec(v: N.Vec) -> np.ndarray:
    return np.array([v.x, v.y, v.z], dtype=np.float64)


def _mat(m: N.Mat33) -> np.ndarray:
    return np.array([[m.m[r][c] for c in range(3)] for r in range(3)], dtype=np.float64)


@dataclass(frozen=True)
class Structure:
    """A configured structure, as every module computes it on commit."""

    spec: StructureSpec
    mass: float  # kg
    com: np.ndarray  # m, in the first module's frame
    inertia: np.ndarray  # kg m^2, about the COM, in S
    A: np.ndarray  # 6 x 4n design matrix
    rotor_positions: np.ndarray  # m, 4n x 3, in S
    rotor_axes: np.ndarray  # 4n x 3, unit thrust directions in S
    max_thrust: np.ndarray  # N, 4n: T(1)
    min_thrust: np.ndarray  # N, 4n: T(idle), the least an armed rotor gives (0 without a motor model)
    thrust_curves: np.ndarray  # N, 4n x 3: each rotor's (c0, c1, c2), T(u) = c0 + c1 u + c2 u^2
    idle: np.ndarray  # 4n: each rotor's idle command
    sigma_force: np.ndarray  # singular values of A_f
    sigma: np.ndarray  # singular values of A
    rank_force: int
    rank: int
    dof: int
    R_SF: np.ndarray  # ^S R_F
    axis5: str  # 5 DOF: the F axis of the allocation's second force row, "x" or "y"
    allocation: np.ndarray  # B: dof x 4n
    allocation_pinv: np.ndarray  # B^+: 4n x dof
    allocation_weighted: np.ndarray  # P N T B: dof x 4n, rows in F axes, prioritised (hmq_alloc.h)
    wrench_weighting: np.ndarray  # P N T: dof x dof, a wrench in those units
    priorities: np.ndarray  # the diagonal of P
    hover: Hover
    config: N.Config = field(repr=False, compare=False)

    @property
    def n_modules(self) -> int:
        return len(self.spec.modules)

    def module_rows(self, module: int) -> np.ndarray:
        """The module's own four rows of B^+ (what its firmware multiplies)."""
        if not 0 <= module < self.n_modules:
            raise IndexError(f"module {module} outside 0..{self.n_modules - 1}")
        return self.allocation_pinv[4 * module : 4 * module + 4]


def build(spec: StructureSpec) -> Structure:
    """Validate and configure a structure with the C core; raises StructureError."""
    c_spec = spec.to_c()
    cfg = N.Config()
    bad = C.c_int(-1)
    code = N.lib().hmq_config_build(C.byref(c_spec), C.byref(cfg), C.byref(bad))
    if code != 0:
        module = bad.value if bad.value >= 0 else None
        raise StructureError(N.lib().hmq_strerror(code).decode(), module, code)
    s, n = cfg.s, cfg.s.n_rotors
    A = np.array([[cfg.s.A[r][c] for c in range(n)] for r in range(6)], dtype=np.float64)
    dof = int(cfg.dof)
    B = np.array([[cfg.alloc.B[r][c] for c in range(n)] for r in range(dof)], dtype=np.float64)
    pinv = np.array([[cfg.alloc.pinv[c][r] for r in range(dof)] for c in range(n)], dtype=np.float64)
    h = cfg.hover
    hover = Hover(
        feasible=bool(h.feasible),
        max_rotor_fraction=float(h.max_rotor_fraction),
        min_rotor_fraction=float(h.min_rotor_fraction),
        thrusts=np.array(h.u[:n], dtype=np.float64),
        bounded=bool(h.bounded),
        pinv_max_fraction=float(h.pinv_max_fraction),
        pinv_min_fraction=float(h.pinv_min_fraction),
        shortfall=float(h.shortfall),
    )
    Bw = np.array([[cfg.alloc.Bw[r][c] for c in range(n)] for r in range(dof)], dtype=np.float64)
    Tw = np.array([[cfg.alloc.Tw[r][c] for c in range(dof)] for r in range(dof)], dtype=np.float64)
    return Structure(
        spec=spec,
        mass=float(s.mass),
        com=_vec(s.com),
        inertia=_mat(s.inertia),
        A=A,
        rotor_positions=np.array([[p.x, p.y, p.z] for p in s.rotor_pos[:n]]),
        rotor_axes=np.array([[a.x, a.y, a.z] for a in s.rotor_axis[:n]]),
        max_thrust=np.array(s.max_thrust[:n], dtype=np.float64),
        min_thrust=np.array(s.min_thrust[:n], dtype=np.float64),
        thrust_curves=np.array([list(s.motor[c].curve) for c in range(n)], dtype=np.float64),
        idle=np.array([s.motor[c].idle for c in range(n)], dtype=np.float64),
        sigma_force=np.array(cfg.f.sigma[:], dtype=np.float64),
        sigma=np.array(cfg.sigma[:], dtype=np.float64),
        rank_force=int(cfg.f.rank_force),
        rank=int(cfg.rank),
        dof=dof,
        R_SF=_mat(cfg.f.R_SF),
        axis5="y" if cfg.alloc.axis5 == 1 else "x",
        allocation=B,
        allocation_pinv=pinv,
        allocation_weighted=Bw,
        wrench_weighting=Tw,
        priorities=np.array(cfg.alloc.weight[:dof], dtype=np.float64),
        hover=hover,
        config=cfg,
    )


def module_balance(module: ModuleSpec) -> Balance:
    """Problem 1: is the module balanced (no torque with identical rotor thrusts)?"""
    out = N.Balance()
    code = N.lib().hmq_module_balance(C.byref(module.to_c()), C.byref(out))
    if code != 0:
        raise StructureError(N.lib().hmq_strerror(code).decode(), None, code)
    return Balance(
        balanced=bool(out.balanced),
        torque=_vec(out.torque),
        torque_thrust=_vec(out.torque_thrust),
        torque_drag=_vec(out.torque_drag),
        force=_vec(out.force),
    )


def rmodule_tilt(direction: np.ndarray | Vec3) -> Tilt:
    """Problem 1 for an R-module: the (roll, pitch) whose thrust axis is ``direction``."""
    d = np.asarray(direction, dtype=np.float64)
    out = N.Tilt()
    code = N.lib().hmq_rmodule_tilt(N.Vec(*d), C.byref(out))
    if code != 0:
        raise StructureError(
            f"cannot build an R-module for direction {d.tolist()}: {N.lib().hmq_strerror(code).decode()}"
            " (it must be a unit vector with z >= 0)",
            None,
            code,
        )
    return (float(out.roll), float(out.pitch))
