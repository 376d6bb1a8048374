"""``name=value`` settings of a simulated flight: every :class:`Imperfections` field and the gains.

One vocabulary for ``hmodquad sim --set NAME=VALUE --gain NAME=VALUE`` and for campaign files
(``set:`` and ``vary:``), so every run of a campaign can be replayed alone on the command line.

- Imperfections: the field names of :class:`hmodquad.sim.world.Imperfections`, in its units (the
  ``_us`` fields are integers), each within the domain below.
- Gains: ``kp``, ``kv``, ``kR``, ``kw``, ``ki`` set all three axes at once; ``kp_x`` .. ``ki_z`` one axis
  (x, y, z: world axes for kp, kv, ki; F axes for kR, kw). Whole-vector names apply before per-axis
  ones, so ``ki=3`` with ``ki_z=5`` means (3, 3, 5).
"""

from __future__ import annotations

import functools
import math
import struct
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, fields, replace

from hmodquad.control import Gains

from .world import Imperfections


class OverrideError(ValueError):
    """A setting is unknown, of the wrong type or outside its domain; the message names it."""


@dataclass(frozen=True)
class Domain:
    """The values a setting may take: [low, high], each bound open or closed; integers or reals."""

    low: float = -math.inf
    high: float = math.inf
    low_open: bool = False
    high_open: bool = False
    integer: bool = False
    unit: str = ""

    def check(self, name: str, value: float) -> None:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise OverrideError(f"{name}: expected a number, got {type(value).__name__}")
        if not math.isfinite(value):
            raise OverrideError(f"{name}: must be finite, got {value}")
        if self.integer and value != int(value):
            raise OverrideError(f"{name}: must be a whole number{f' of {self.unit}' if self.unit else ''}, got {value:g}")
        below = value <= self.low if self.low_open else value < self.low
        above = value >= self.high if self.high_open else value > self.high
        if below or above:
            raise OverrideError(f"{name}: must be {self.describe()}, got {value:g}")

    def contains(self, value: float) -> bool:
        try:
            self.check("", value)
        except OverrideError:
            return False
        return True

    def describe(self) -> str:
        lo = "(" if self.low_open else "["
        hi = ")" if self.high_open else "]"
        return f"in {lo}{self.low:g}, {self.high:g}{hi}{self._unit()}"

    def _unit(self) -> str:
        return f" {self.unit}" if self.unit else ""


def _nonneg(high: float = math.inf, unit: str = "", *, integer: bool = False, high_open: bool = False) -> Domain:
    return Domain(0.0, high, high_open=high_open, integer=integer, unit=unit)


# Why each bound: a relative thrust error of 1 or more could make a rotor's thrust coefficient zero or
# negative; a mass or inertia error of -1 or less makes it zero or negative; probabilities are
# probabilities; latencies and jitters are unsigned microseconds in the C radio and at most a second
# here (a pose older than the estimator's 128 ms history is already useless).
IMPERFECTION_DOMAINS: dict[str, Domain] = {
    "gyro_noise_rad_s": _nonneg(10.0, "rad/s"),
    "gyro_bias_rad_s": _nonneg(10.0, "rad/s"),
    "accel_noise_m_s2": _nonneg(100.0, "m/s^2"),
    "accel_bias_m_s2": _nonneg(100.0, "m/s^2"),
    "mocap_noise_m": _nonneg(1.0, "m"),
    "mocap_noise_rad": _nonneg(math.pi, "rad"),
    "mocap_latency_us": _nonneg(1_000_000, "us", integer=True),
    "mocap_dropout": _nonneg(1.0),
    "radio_latency_us": _nonneg(1_000_000, "us", integer=True),
    "radio_jitter_us": _nonneg(1_000_000, "us", integer=True),
    "radio_loss": _nonneg(1.0),
    "clock_drift_ppm": _nonneg(10_000.0, "ppm"),
    "rotor_thrust_error": _nonneg(1.0, high_open=True),
    "rotor_tilt_error_deg": _nonneg(45.0, "deg"),
    "mass_error": Domain(-1.0, 10.0, low_open=True),
    "inertia_error": Domain(-1.0, 10.0, low_open=True),
    "com_offset_m": _nonneg(1.0, "m"),
}

GAIN_VECTORS = ("kp", "kv", "kR", "kw", "ki", "kiR")
AXES = ("x", "y", "z")
GAIN_NAMES = GAIN_VECTORS + tuple(f"{g}_{a}" for g in GAIN_VECTORS for a in AXES)
SEED_DOMAIN = Domain(0, 2**63 - 1, integer=True)


# the core's ranges (hmq_gains_validate, hmq_control.h): a value outside is named here, with its range, before
# anything runs or connects (the core's own refusal names neither the gain nor the range)
GAIN_RANGES = {"kp": (400.0, "1/s^2"), "kv": (100.0, "1/s"), "kR": (4000.0, "1/s^2"), "kw": (250.0, "1/s"),
               "ki": (100.0, "1/s^3"), "kiR": (2000.0, "1/s^3")}  # fmt: skip


def _gain_domain(name: str) -> Domain:
    vector = name.split("_")[0]
    high, unit = GAIN_RANGES[vector]
    return Domain(0.0, high, low_open=vector not in ("ki", "kiR"), unit=unit)  # an integral of 0: none


@functools.cache
def imperfection_fields() -> dict[str, type]:
    """Every settable Imperfections field and its type (int or float). The actuator fields
    (true_thrust_curve, battery_charge: None by default, not numbers) have options of their own."""
    kinds = {f.name: type(getattr(Imperfections(), f.name)) for f in fields(Imperfections)}
    return {name: kind for name, kind in kinds.items() if kind in (int, float)}


def domain(name: str) -> Domain:
    """The domain of a setting name (an Imperfections field, a gain or ``seed``)."""
    if name == "seed":
        return SEED_DOMAIN
    if name in GAIN_NAMES:
        return _gain_domain(name)
    kinds = imperfection_fields()
    if name in kinds:
        # a field added to Imperfections after this table: any finite number of its type
        return IMPERFECTION_DOMAINS.get(name, Domain(integer=kinds[name] is int))
    raise OverrideError(f"unknown setting {name!r}; known: the Imperfections fields "
                        f"({', '.join(kinds)}), the gains ({', '.join(GAIN_VECTORS)} or one axis, e.g. ki_z)")  # fmt: skip


def is_gain(name: str) -> bool:
    return name in GAIN_NAMES


def check(name: str, value: float) -> float | int:
    """The value, checked against its domain and made an int where the setting is one."""
    d = domain(name)
    d.check(name, value)
    return int(value) if d.integer else float(value)


def parse_assignment(text: str) -> tuple[str, float | int]:
    """``NAME=VALUE`` from the command line, checked."""
    name, eq, raw = text.partition("=")
    name = name.strip()
    if not eq or not name or not raw.strip():
        raise OverrideError(f"{text!r}: expected NAME=VALUE")
    domain(name)  # an unknown name before a bad number
    try:
        value = float(raw)
    except ValueError:
        raise OverrideError(f"{name}: {raw.strip()!r} is not a number") from None
    return name, check(name, value)


def parse_assignments(texts: Iterable[str], *, gains: bool) -> dict[str, float | int]:
    """Repeated ``--set``/``--gain`` options: each name once, each of the right kind."""
    out: dict[str, float | int] = {}
    for text in texts:
        name, value = parse_assignment(text)
        if is_gain(name) != gains:
            option = "--gain" if is_gain(name) else "--set"
            raise OverrideError(f"{name}: a {'gain' if is_gain(name) else 'world setting'}; give it with {option}")
        if name == "seed":
            raise OverrideError("seed: give it with --seed")
        if name in out:
            raise OverrideError(f"{name}: given twice")
        out[name] = value
    return out


def apply_imperfections(base: Imperfections, values: Mapping[str, float | int]) -> Imperfections:
    """base with the given fields replaced (each checked)."""
    changes = {name: check(name, v) for name, v in values.items() if not is_gain(name) and name != "seed"}
    return replace(base, **changes)


def apply_gains(base: Gains, values: Mapping[str, float | int]) -> Gains:
    """base with the given gains replaced: whole vectors first, then single axes; checked by the core."""
    vectors = {g: list(getattr(base, g)) for g in GAIN_VECTORS}
    ordered = sorted((n for n in values if is_gain(n)), key=lambda n: ("_" in n, n))
    for name in ordered:
        value = float(check(name, values[name]))
        vector, _, axis = name.partition("_")
        if axis:
            vectors[vector][AXES.index(axis)] = value
        else:
            vectors[vector] = [value] * 3
    gains = replace(base, **{g: tuple(v) for g, v in vectors.items()})  # base's max_tilt kept
    unstable = integral_bound_violation(gains)
    if unstable:
        raise OverrideError(f"gains refused: {unstable}")
    try:
        gains.to_c()  # the core's own check (finite, kp..kw > 0, ki >= 0)
    except Exception as e:  # noqa: BLE001 - the core's error, named
        raise OverrideError(f"gains refused by the module runtime: {e}") from None
    return gains


def f32(v: float) -> float:
    """v as float32 holds it (the core's gains, a board's float parameter)."""
    return float(struct.unpack("<f", struct.pack("<f", v))[0])


def integral_bound_violation(gains: Gains) -> str | None:
    """The first axis whose integral is at or past its loop's stability bound (hmq_gains_validate's rule:
    ki < kp kv and kiR < kR kw on each axis), said in one phrase; None when every axis is within."""
    for integral, p, d, loop in (("ki", "kp", "kv", "position"), ("kiR", "kR", "kw", "attitude")):
        for k, axis in enumerate(AXES):
            # in float32, as the core compares (23.9999999 is 24 there: named here, not refused there unnamed)
            i, kp, kd = (f32(getattr(gains, g)[k]) for g in (integral, p, d))
            if i > 0 and not i < f32(kp * kd):
                return (f"{integral}_{axis} = {i:g} must be below {p}_{axis} x {d}_{axis} = {kp * kd:g} "
                        f"(the {loop} loop's stability bound)")  # fmt: skip
    return None


def format_value(value: float | int) -> str:
    """The shortest text that reads back as exactly this value (so a replay is the same run)."""
    if isinstance(value, int) and not isinstance(value, bool):
        return str(value)
    x = float(value)
    if x.is_integer() and abs(x) < 1e15:
        return str(int(x))  # 3.0 as 3: float("3") is 3.0 again
    return repr(x)
