"""A rotor's motor model: thrust (N) at the board's command u in [0, 1], and its checks.

``T(u) = c0 + c1 u + c2 u^2`` per rotor (M1..M4) and an idle command, the least an armed
motor gets. The C core (``firmware/core/hmq_motor.h``) inverts it in the mixer's last stage;
this module is its Python side: the structure file's ``motor:`` block, the checks with
messages a person can act on, and the numpy reference the tests hold the C inversion to.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

Curve = tuple[float, float, float]  # N: (c0, c1, c2)

MAX_THRUST_REL_TOL = 1e-6  # max_thrust and a curve's T(1) "agree" within this, relative (float64 sums)


def curve_problem(c: Sequence[float]) -> str | None:
    """What is wrong with a thrust curve (None: nothing). Same rules as hmq_motor_validate()."""
    c0, c1, c2 = (float(v) for v in c)
    if not all(np.isfinite((c0, c1, c2))):
        return "must be finite"
    if c0 < 0:
        return f"T(0) = c0 = {c0:g} N < 0: a rotor cannot pull"
    if c1 < 0:
        return f"decreasing on [0, 1]: T'(0) = c1 = {c1:g} < 0"
    if c1 + 2 * c2 < 0:
        return f"decreasing on [0, 1]: T'(1) = c1 + 2 c2 = {c1 + 2 * c2:g} < 0"
    if not c1 + c2 > 0:
        return "T(1) = T(0): a flat curve gives no control"
    return None


def thrust(c: Sequence[float], u: np.ndarray | float) -> np.ndarray:
    """T(u), N (float64)."""
    c0, c1, c2 = (float(v) for v in c)
    return c0 + np.asarray(u, dtype=np.float64) * (c1 + np.asarray(u, dtype=np.float64) * c2)


def command(c: Sequence[float], thrust_n: np.ndarray | float) -> np.ndarray:
    """The exact inverse in float64 (numpy's quadratic root), clipped to [0, 1]: the reference for the C."""
    c0, c1, c2 = (float(v) for v in c)
    t = np.asarray(thrust_n, dtype=np.float64)
    d = t - c0
    if c2 == 0.0:
        u = d / c1
    else:
        u = (-c1 + np.sqrt(np.maximum(c1 * c1 + 4.0 * c2 * d, 0.0))) / (2.0 * c2)
    u = np.where(d <= 0, 0.0, np.where(t >= c0 + c1 + c2, 1.0, u))
    return np.clip(u, 0.0, 1.0)


@dataclass(frozen=True)
class MotorModel:
    """One module's rotors: a thrust curve each (M1..M4) and the board's idle command."""

    curves: tuple[Curve, Curve, Curve, Curve]
    idle: float = 0.0  # in [0, 1): on a Bolt, powerDist.idleThrust / 65535

    @classmethod
    def uniform(cls, curve: Sequence[float], idle: float = 0.0) -> MotorModel:
        c = tuple(float(v) for v in curve)
        return cls((c, c, c, c), float(idle))  # type: ignore[arg-type]

    @classmethod
    def linear(cls, max_thrust: Sequence[float]) -> MotorModel:
        """What a rotor without a motor model is: T(u) = max_thrust u, idle 0."""
        return cls(tuple((0.0, float(m), 0.0) for m in max_thrust), 0.0)  # type: ignore[arg-type]

    @property
    def max_thrust(self) -> tuple[float, float, float, float]:
        """T(1) per rotor, N."""
        return tuple(float(thrust(c, 1.0)) for c in self.curves)  # type: ignore[return-value]

    @property
    def min_thrust(self) -> tuple[float, float, float, float]:
        """T(idle) per rotor, N: the least an armed rotor gives."""
        return tuple(float(thrust(c, self.idle)) for c in self.curves)  # type: ignore[return-value]

    def problem(self) -> str | None:
        for j, c in enumerate(self.curves):
            p = curve_problem(c)
            if p is not None:
                return p if len(set(self.curves)) == 1 else f"M{j + 1}: {p}"
        if not (np.isfinite(self.idle) and 0.0 <= self.idle < 1.0):
            return f"idle must lie in [0, 1), got {self.idle:g}"
        return None
