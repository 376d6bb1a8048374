"""Trajectory specs on the command line: ``NAME:key=value,...``.

Lengths in metres, periods in seconds, angles in degrees, rates in deg/s:

    hover:x=,y=,z=,yaw=
    circle:x=,y=,z=,radius=,period=
    helix:x=,y=,radius=,z_min=,z_max=,period_xy=,period_z=,yaw_rate=
    rectangle:x=,y=,z=,length=,width=,period=,corner=

Every kind also takes ``yaw=``, ``yaw_rate=``, ``pitch=`` (5 and 6 DOF),
``roll=`` (6 DOF) and, for the periodic ones, ``ramp=`` (s).
"""

from __future__ import annotations

import math

from .trajectory import Trajectory, TrajectoryError

_COMMON = {"yaw": "yaw", "yaw_rate": "yaw_rate", "pitch": "pitch", "roll": "roll"}
KEYS: dict[str, dict[str, str]] = {
    "hover": {"x": "x", "y": "y", "z": "z"},
    "circle": {"x": "x", "y": "y", "z": "z", "radius": "radius", "period": "period", "ramp": "ramp"},
    "helix": {
        "x": "x", "y": "y", "radius": "radius", "z_min": "z_min", "z_max": "z_max",
        "period_xy": "period", "period_z": "period_z", "ramp": "ramp",
    },
    "rectangle": {
        "x": "x", "y": "y", "z": "z", "length": "length", "width": "width", "period": "period",
        "corner": "corner", "ramp": "ramp",
    },
}
ANGLES = {"yaw", "pitch", "roll", "yaw_rate"}
_TILT_LIMIT = math.radians(89.0)
_RANGES = {
    "radius": (lambda v: v > 0, "must be > 0 m"),
    "period": (lambda v: v > 0, "must be > 0 s"),
    "period_xy": (lambda v: v > 0, "must be > 0 s"),
    "period_z": (lambda v: v > 0, "must be > 0 s"),
    "length": (lambda v: v > 0, "must be > 0 m"),
    "width": (lambda v: v > 0, "must be > 0 m"),
    "corner": (lambda v: 0 <= v <= 1, "must be in [0, 1]"),
    "ramp": (lambda v: v >= 0, "must be >= 0 s"),
    "pitch": (lambda v: abs(v) < _TILT_LIMIT, "must be within +-89 deg"),
    "roll": (lambda v: abs(v) < _TILT_LIMIT, "must be within +-89 deg"),
}


def parse_trajectory_spec(spec: str) -> Trajectory:
    """Parse a spec; raises TrajectoryError naming what is wrong."""
    name, _, rest = spec.partition(":")
    name = name.strip()
    if name not in KEYS:
        raise TrajectoryError(f"unknown trajectory {name!r} in {spec!r}; known: {', '.join(KEYS)}")
    allowed = {**KEYS[name], **_COMMON}
    values: dict[str, float] = {}
    for item in filter(None, (part.strip() for part in rest.split(","))):
        key, eq, text = item.partition("=")
        key = key.strip()
        if key not in allowed:
            raise TrajectoryError(f"{name}: unknown key {key!r}; {name} takes {', '.join(allowed)}")
        if not eq or not text.strip():
            raise TrajectoryError(f"{name}: {key} needs a value ({key}=NUMBER)")
        try:
            value = float(text)
        except ValueError:
            raise TrajectoryError(f"{name}: {key}={text!r} is not a number") from None
        if not math.isfinite(value):
            raise TrajectoryError(f"{name}: {key} must be finite")
        if key in values:
            raise TrajectoryError(f"{name}: {key} given twice")
        values[key] = math.radians(value) if key in ANGLES else value
    for key, value in values.items():
        check = _RANGES.get(key)
        if check and not check[0](value):
            raise TrajectoryError(f"{name}: {key} {check[1]}")
    if "z_min" in values or "z_max" in values:
        lo, hi = values.get("z_min", Trajectory.z_min), values.get("z_max", Trajectory.z_max)
        if hi < lo:
            raise TrajectoryError(f"{name}: z_max ({hi:g}) is below z_min ({lo:g})")
    fields = {allowed[k]: v for k, v in values.items()}
    if name == "hover":
        fields.setdefault("ramp", 0.0)
    traj = Trajectory(kind=name, **fields)  # type: ignore[arg-type]
    traj.validate()
    return traj


def require_dof(traj: Trajectory, dof: int) -> None:
    """A clear refusal of attitude references the structure cannot track."""
    if traj.pitch is not None and dof < 5:
        raise TrajectoryError(f"a pitch reference needs 5 or 6 controllable DOF; this structure has {dof}")
    if traj.roll is not None and dof < 6:
        raise TrajectoryError(f"a roll reference needs 6 controllable DOF; this structure has {dof}")
    traj.validate(dof)
