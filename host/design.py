"""``hmodquad design``: what a structure can do, as a report for people and for programs."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .allocation import F_AXES, margins
from .motor import command
from .structure import Structure, module_balance


def euler_zyx_deg(R: np.ndarray) -> tuple[float, float, float]:
    """(roll, pitch, yaw) in degrees with R = Rot(z, yaw) Rot(y, pitch) Rot(x, roll)."""
    pitch = math.asin(max(-1.0, min(1.0, -R[2, 0])))
    roll = math.atan2(R[2, 1], R[2, 2])
    yaw = math.atan2(R[1, 0], R[0, 0])
    return tuple(math.degrees(a) + 0.0 for a in (roll, pitch, yaw))  # type: ignore[return-value]


def _rows(a: np.ndarray, digits: int = 6) -> list[list[float]]:
    return [[round(float(v), digits) + 0.0 for v in row] for row in np.atleast_2d(a)]


def _motor_report(s: Structure, module: int) -> dict[str, Any]:
    """The module's rotors as the mixer's last stage sees them (the linear model when the file gives none)."""
    rotors = range(4 * module, 4 * module + 4)
    curves = [_rows(s.thrust_curves[c])[0] for c in rotors]
    hover = [round(float(command(s.thrust_curves[c], s.hover.thrusts[c])), 6) for c in rotors]
    return {
        "model": "curve" if s.spec.modules[module].params.motor is not None else "linear",
        "thrust_curve": curves,  # M1..M4, N: [c0, c1, c2]
        "idle": round(float(s.idle[4 * module]), 6),
        "max_thrust": [round(float(s.max_thrust[c]), 6) for c in rotors],
        "min_thrust": [round(float(s.min_thrust[c]), 6) for c in rotors],
        "hover_command": hover,  # the board's command u at hover
    }


def design_report(s: Structure) -> dict[str, Any]:
    """Everything `hmodquad design --json` prints."""
    roll, pitch, yaw = euler_zyx_deg(s.R_SF)
    modules = []
    for i, m in enumerate(s.spec.modules):
        b = module_balance(m)
        axis = b.force / np.linalg.norm(b.force) if np.linalg.norm(b.force) > 0 else b.force
        modules.append(
            {
                "name": m.name,
                "position": [float(m.position[0]), float(m.position[1])],
                "yaw_deg": math.degrees(m.yaw),
                "tilts_deg": [[math.degrees(r), math.degrees(p)] for r, p in m.tilts],
                "balanced": b.balanced,
                "torque_at_unit_thrust": _rows(b.torque)[0],
                "thrust_axis": _rows(axis)[0],
                "hover_thrust_n": _rows(s.hover.thrusts[4 * i : 4 * i + 4])[0],
                "board": m.params.board,
                "motor": _motor_report(s, i),
            }
        )
    return {
        "name": s.spec.name,
        "n_modules": s.n_modules,
        "n_rotors": 4 * s.n_modules,
        "dof": s.dof,
        "rank": s.rank,
        "rank_force": s.rank_force,
        "sigma": _rows(s.sigma)[0],
        "sigma_force": _rows(s.sigma_force)[0],
        "F": _rows(s.R_SF),
        "F_euler_deg": {"roll": round(roll, 4), "pitch": round(pitch, 4), "yaw": round(yaw, 4)},
        "A": _rows(s.A),
        "mass": round(s.mass, 6),
        "com": _rows(s.com)[0],
        "inertia": _rows(s.inertia, 9),
        "allocation_axis5": s.axis5 if s.dof == 5 else None,
        "modules": modules,
        "hover": {
            "feasible": s.hover.feasible,
            "max_rotor_fraction": round(s.hover.max_rotor_fraction, 6),
            "min_rotor_fraction": round(s.hover.min_rotor_fraction, 6),
            # the paper's pseudo-inverse hover; when it leaves a range the modules fly the bounded one
            "bounded": s.hover.bounded,
            "pinv_max_rotor_fraction": round(s.hover.pinv_max_fraction, 6),
            "pinv_min_rotor_fraction": round(s.hover.pinv_min_fraction, 6),
        },
        # N (forces) or N m (torques) along F's axes: the most the rotors can add at hover
        "margins": {
            axis: None if m is None else {k: round(v, 6) for k, v in m.items()}
            for axis, m in (margins(s) if s.hover.feasible else {a: None for a in F_AXES}).items()
        },
    }


def format_report(r: dict[str, Any]) -> str:
    """A summary a person can read at a glance."""

    def vec(v: list[float], fmt: str = "{:+.3f}") -> str:
        return "(" + ", ".join(fmt.format(x) for x in v) + ")"

    e = r["F_euler_deg"]
    lines = [
        f"structure {r['name']}: {r['n_modules']} module(s), {r['n_rotors']} rotors, mass {r['mass']:.3f} kg",
        f"  controllable DOF   {r['dof']}   (rank A = {r['rank']}, rank A_f = {r['rank_force']})",
        "  singular values    A_f: " + " ".join(f"{x:.4f}" for x in r["sigma_force"]),
        "                     A:   " + " ".join(f"{x:.4f}" for x in r["sigma"]),
        f"  F-frame ^S R_F     roll {e['roll']:+.2f} deg, pitch {e['pitch']:+.2f} deg, yaw {e['yaw']:+.2f} deg",
    ]
    lines += ["                     " + "  ".join(f"{x:+.4f}" for x in row) for row in r["F"]]
    lines += [
        f"  centre of mass     {vec(r['com'])} m in the first module's frame",
        "  inertia (kg m^2)   " + "  ".join(f"{x:+.3e}" for x in r["inertia"][0]),
    ]
    lines += ["                     " + "  ".join(f"{x:+.3e}" for x in row) for row in r["inertia"][1:]]
    h = r["hover"]
    verdict = "feasible" if h["feasible"] else "NOT feasible"
    how = ("bounded allocation; the pseudo-inverse's would need "
           f"{100 * h['pinv_min_rotor_fraction']:.1f}% .. {100 * h['pinv_max_rotor_fraction']:.1f}%") if h["bounded"] else "pseudo-inverse"  # fmt: skip
    lines.append(
        f"  hover              {verdict}: rotors at {100 * h['min_rotor_fraction']:.1f}% .. "
        f"{100 * h['max_rotor_fraction']:.1f}% of max thrust ({how})"
    )
    if any(v is not None for v in r["margins"].values()):
        lines.append("  margins at hover   the most the rotors can add along F's axes (N, N m)")
        cells = []
        for axis, m in r["margins"].items():
            unit = "N" if axis.startswith("f") else "N m"
            cells.append(f"    {axis:<6} " + ("not controlled" if m is None else f"+{m['plus']:.3f} / -{m['minus']:.3f} {unit}"))
        lines += cells
    lines.append("  modules")
    width = max(len(m["name"]) for m in r["modules"])
    for m in r["modules"]:
        state = "balanced" if m["balanced"] else "NOT balanced, torque " + vec(m["torque_at_unit_thrust"], "{:+.4f}") + " N m/N"
        lines.append(
            f"    {m['name']:<{width}}  at {vec(m['position'])} m, yaw {m['yaw_deg']:+.0f} deg, "
            f"thrust axis {vec(m['thrust_axis'], '{:+.3f}')}: {state}"
        )
        if m["motor"]["model"] != "linear" or m["board"]:  # files without motors print as they always did
            lines.append(f"    {'':<{width}}  {_motor_line(m)}")
    return "\n".join(lines)


def _curve_text(c: list[float]) -> str:
    return f"T(u) = {c[0]:.4g} + {c[1]:.4g} u + {c[2]:.4g} u^2 N"


def _motor_line(m: dict[str, Any]) -> str:
    mo = m["motor"]
    board = f"{m['board']}, " if m["board"] else ""
    curves = mo["thrust_curve"]
    if all(c == curves[0] for c in curves):
        curve = _curve_text(curves[0])
    else:
        curve = "; ".join(f"M{j + 1} {_curve_text(c)}" for j, c in enumerate(curves))
    if mo["model"] == "linear":
        curve += " (linear: no motor model)"
    hover = mo["hover_command"]
    return (f"motor {board}{curve}, idle {mo['idle']:.4f} (T {min(mo['min_thrust']):.4g} N), "
            f"hover at u = {min(hover):.3f}..{max(hover):.3f}")  # fmt: skip
