"""Parametric trajectories, evaluated by the C core exactly as on board (``hmq_traj.h``).

SI units, angles in radians. Attitude references are for the F-frame.
"""

from __future__ import annotations

import ctypes as C
from dataclasses import dataclass, field, fields, replace

import numpy as np

from . import _native as N

KINDS = ("hover", "circle", "helix", "rectangle", "goto")
PITCH, ROLL = 1, 2  # hmq_attitude_mask


class TrajectoryError(ValueError):
    """The core refused a trajectory."""

    def __init__(self, message: str, code: int = 0) -> None:
        super().__init__(message)
        self.code = code


@dataclass(frozen=True)
class Reference:
    """The reference at one instant."""

    pos: np.ndarray  # m, world
    vel: np.ndarray  # m/s
    acc: np.ndarray  # m/s^2
    yaw: float = 0.0  # rad
    yaw_rate: float = 0.0  # rad/s
    pitch: float = 0.0  # rad
    roll: float = 0.0  # rad
    # rad/s^2, F axes: added to the attitude law's angular acceleration (a trajectory's is 0; the module
    # runtime puts its attitude integral there, hmq_traj.h)
    alpha: np.ndarray = field(default_factory=lambda: np.zeros(3))

    @classmethod
    def hover(cls, pos: np.ndarray | tuple[float, float, float], yaw: float = 0.0) -> Reference:
        z = np.zeros(3)
        return cls(np.asarray(pos, dtype=np.float64), z, z.copy(), yaw=yaw)

    def to_c(self) -> N.Reference:
        return N.Reference(
            N.Vec(*self.pos), N.Vec(*self.vel), N.Vec(*self.acc), self.yaw, self.yaw_rate, self.pitch, self.roll,
            N.Vec(*self.alpha),
        )

    @classmethod
    def from_c(cls, r: N.Reference) -> Reference:
        def v(x: N.Vec) -> np.ndarray:
            return np.array([x.x, x.y, x.z], dtype=np.float64)

        return cls(v(r.pos), v(r.vel), v(r.acc), float(r.yaw), float(r.yaw_rate), float(r.pitch), float(r.roll), v(r.alpha))


@dataclass(frozen=True)
class Trajectory:
    """One parametric trajectory; the fields mean what ``hmq_traj.h`` says."""

    kind: str = "hover"
    x: float = 0.0
    y: float = 0.0
    z: float = 1.0
    x0: float = 0.0  # goto's start
    y0: float = 0.0
    z0: float = 0.0
    radius: float = 0.5
    period: float = 10.0
    z_min: float = 0.5
    z_max: float = 1.0
    period_z: float = 10.0
    length: float = 0.8
    width: float = 0.6
    corner: float = 0.5
    ramp: float = 2.0
    yaw: float = 0.0
    yaw_rate: float = 0.0
    pitch: float | None = None  # None: not referenced (held at 0 where the DOF control it)
    roll: float | None = None

    def to_c(self) -> N.Traj:
        if self.kind not in KINDS:
            raise TrajectoryError(f"unknown trajectory {self.kind!r}; known: {', '.join(KINDS)}")
        t = N.Traj()
        t.kind = KINDS.index(self.kind)
        t.attitude = (PITCH if self.pitch is not None else 0) | (ROLL if self.roll is not None else 0)
        for f in fields(self):
            if f.name in ("kind", "pitch", "roll"):
                continue
            setattr(t, f.name, float(getattr(self, f.name)))
        t.pitch = self.pitch or 0.0
        t.roll = self.roll or 0.0
        return t

    @classmethod
    def from_c(cls, t: N.Traj) -> Trajectory:
        values = {f.name: float(getattr(t, f.name)) for f in fields(cls) if f.name not in ("kind", "pitch", "roll")}
        return cls(
            kind=KINDS[t.kind],
            pitch=float(t.pitch) if t.attitude & PITCH else None,
            roll=float(t.roll) if t.attitude & ROLL else None,
            **values,
        )

    def with_(self, **changes: object) -> Trajectory:
        return replace(self, **changes)  # type: ignore[arg-type]

    def validate(self, dof: int = 0) -> None:
        """Raise TrajectoryError if a parameter is out of range or the DOF cannot track the attitude."""
        code = N.lib().hmq_traj_validate(C.byref(self.to_c()), dof)
        if code != 0:
            raise TrajectoryError(N.lib().hmq_strerror(code).decode(), code)

    def evaluate(self, t: float) -> Reference:
        """The reference at trajectory time t (s)."""
        out = N.Reference()
        N.lib().hmq_traj_eval(C.byref(self.to_c()), t, C.byref(out))
        return Reference.from_c(out)

    def sample(self, times: np.ndarray) -> dict[str, np.ndarray]:
        """pos, vel, acc (len x 3) and yaw, yaw_rate (len) at the given times."""
        c = self.to_c()
        out = N.Reference()
        fn = N.lib().hmq_traj_eval
        rows = []
        for t in np.asarray(times, dtype=np.float64):
            fn(C.byref(c), float(t), C.byref(out))
            rows.append(
                (out.pos.x, out.pos.y, out.pos.z, out.vel.x, out.vel.y, out.vel.z,
                 out.acc.x, out.acc.y, out.acc.z, out.yaw, out.yaw_rate)
            )
        a = np.array(rows, dtype=np.float64).reshape(-1, 11)
        return {"pos": a[:, 0:3], "vel": a[:, 3:6], "acc": a[:, 6:9], "yaw": a[:, 9], "yaw_rate": a[:, 10]}
