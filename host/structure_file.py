"""Structure files (YAML): parsing and validation with errors that name the field.

The format, every key with its unit, default and check, is docs/structure-files.md; files to start
from are in examples/. Angles are degrees in the file and radians from here on.

The motor block and the board (docs/actuators.md): a module's ``motor`` keys override the defaults'
ones key by key. With a thrust curve, max_thrust is T(1); a max_thrust given anywhere that disagrees is
refused. ``idle`` defaults to the board's (a Bolt: 7000 / 65535; a CF2: THRUST_MIN / THRUST_MAX; none:
0). A CF2 reads the command as u x THRUST_MAX newtons (battery compensation), so its curve is linear
with max_thrust = THRUST_MAX (the default there) and its idle at least THRUST_MIN / THRUST_MAX.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace
from dataclasses import field as dataclass_field
from pathlib import Path
from typing import Any

import yaml

from . import _native as N
from .boards import BOARDS
from .motor import MAX_THRUST_REL_TOL, MotorModel, curve_problem, thrust
from .structure import ModuleParams, ModuleSpec, StructureError, StructureSpec, build, Structure

PARAM_KEYS = ("mass", "size", "rotor_offset", "max_thrust", "km_over_kf", "inertia", "board", "motor")
MODULE_KEYS = ("name", "position", "yaw", "tilt", "rotors") + PARAM_KEYS
TOP_KEYS = ("name", "defaults", "modules")
TILT_KEYS = ("roll", "pitch")
MOTOR_KEYS = ("thrust_curve", "idle")

# C error code -> the module field it is about
_CORE_FIELDS = {
    -4: "mass",
    -5: "size",
    -6: "rotor_offset",
    -7: "max_thrust",
    -8: "km_over_kf",
    -9: "inertia",
    -10: "tilt",
    -30: "motor.thrust_curve",
    -31: "motor.idle",
    -11: "position",
    -12: "position",
    -13: "position",
}


class StructureFileError(ValueError):
    """A structure file is wrong; the message names the file and the field."""

    def __init__(self, source: str, field: str, message: str) -> None:
        self.source = source
        self.field = field
        super().__init__(f"{source}: {field}: {message}" if field else f"{source}: {message}")


class _Reader:
    """Typed accessors that raise StructureFileError naming the field."""

    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, field: str, message: str) -> StructureFileError:
        return StructureFileError(self.source, field, message)

    def mapping(self, value: Any, field: str, allowed: tuple[str, ...]) -> Mapping[str, Any]:
        if not isinstance(value, Mapping):
            raise self.fail(field, f"expected a mapping, got {_kind(value)}")
        for key in value:
            if key not in allowed:
                raise self.fail(f"{field}.{key}" if field else str(key), f"unknown key; allowed: {', '.join(allowed)}")
        return value

    def number(self, value: Any, field: str, *, positive: bool = False, nonnegative: bool = False) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.fail(field, f"expected a number, got {_kind(value)}")
        x = float(value)
        if not math.isfinite(x):
            raise self.fail(field, "must be finite")
        if positive and not x > 0:
            raise self.fail(field, f"must be > 0, got {x:g}")
        if nonnegative and x < 0:
            raise self.fail(field, f"must be >= 0, got {x:g}")
        return x

    def numbers(self, value: Any, field: str, count: int, **kw: bool) -> tuple[float, ...]:
        if not isinstance(value, list) or len(value) != count:
            raise self.fail(field, f"expected a list of {count} numbers, got {_kind(value)}")
        return tuple(self.number(v, f"{field}[{i}]", **kw) for i, v in enumerate(value))

    def angle(self, value: Any, field: str) -> float:
        deg = self.number(value, field)
        if abs(deg) > 90.0:
            raise self.fail(field, f"rotor tilts lie in [-90, 90] deg, got {deg:g}")
        return math.radians(deg)

    def tilt(self, value: Any, field: str) -> tuple[float, float]:
        m = self.mapping(value, field, TILT_KEYS)
        return (self.angle(m.get("roll", 0.0), f"{field}.roll"), self.angle(m.get("pitch", 0.0), f"{field}.pitch"))


def _kind(value: Any) -> str:
    if isinstance(value, list):
        return f"a list of {len(value)}"
    if value is None:
        return "nothing"
    return f"{type(value).__name__} {value!r}"


@dataclass
class _Given:
    """Which keys a level (defaults, then a module) gave explicitly, and where: for the motor checks."""

    where: dict[str, str] = dataclass_field(default_factory=dict)  # key -> field it came from
    curves: tuple[tuple[float, float, float], ...] | None = None
    idle: float | None = None
    board: str | None = None

    def over(self, base: _Given) -> _Given:
        """This level's keys on top of base's."""
        return _Given(
            {**base.where, **self.where},
            self.curves if self.curves is not None else base.curves,
            self.idle if self.idle is not None else base.idle,
            self.board if self.board is not None else base.board,
        )


def _motor_block(r: _Reader, raw: Any, field: str, given: _Given) -> None:
    m = r.mapping(raw, field, MOTOR_KEYS)
    if "thrust_curve" in m:
        at = f"{field}.thrust_curve"
        tc = m["thrust_curve"]
        if isinstance(tc, list) and len(tc) == 4 and all(isinstance(row, list) for row in tc):
            curves = tuple(r.numbers(row, f"{at}[{j}]", 3) for j, row in enumerate(tc))
        elif isinstance(tc, list) and len(tc) == 3:
            curves = (r.numbers(tc, at, 3),) * 4
        else:
            raise r.fail(at, f"expected [c0, c1, c2] (N at u in [0, 1]) or 4 of them (M1..M4), got {_kind(tc)}")
        for j, c in enumerate(curves):
            problem = curve_problem(c)
            if problem is not None:
                raise r.fail(at if len(set(curves)) == 1 else f"{at}[{j}]", problem)
        given.curves = curves  # type: ignore[assignment]
        given.where["thrust_curve"] = at
    if "idle" in m:
        at = f"{field}.idle"
        idle = r.number(m["idle"], at, nonnegative=True)
        if not idle < 1.0:
            raise r.fail(at, f"the idle command lies in [0, 1), got {idle:g}")
        given.idle = idle
        given.where["idle"] = at


def _params(r: _Reader, raw: Mapping[str, Any], field: str, base: ModuleParams, given: _Given) -> ModuleParams:
    """The level's parameters over base; given collects what this level said about motors and boards."""

    def at(key: str) -> str:
        return f"{field}.{key}" if field else key

    for key in ("max_thrust", "board", "motor"):
        if key in raw:
            given.where[key] = at(key)
    if "board" in raw:
        b = raw["board"]
        if not isinstance(b, str) or b not in BOARDS:
            raise r.fail(at("board"), f"expected one of {', '.join(BOARDS)}, got {_kind(b)}")
        given.board = b
    if "motor" in raw:
        _motor_block(r, raw["motor"], at("motor"), given)

    mass = r.number(raw["mass"], at("mass"), positive=True) if "mass" in raw else base.mass
    size = r.numbers(raw["size"], at("size"), 3, positive=True) if "size" in raw else base.size
    offset = r.number(raw["rotor_offset"], at("rotor_offset"), positive=True) if "rotor_offset" in raw else base.rotor_offset
    if "max_thrust" in raw:
        mt = raw["max_thrust"]
        if isinstance(mt, list):
            max_thrust = r.numbers(mt, at("max_thrust"), 4, positive=True)
        else:
            max_thrust = (r.number(mt, at("max_thrust"), positive=True),) * 4
    else:
        max_thrust = base.max_thrust
    km = r.number(raw["km_over_kf"], at("km_over_kf"), nonnegative=True) if "km_over_kf" in raw else base.km_over_kf
    inertia = base.inertia
    if "inertia" in raw:
        rows = raw["inertia"]
        if not isinstance(rows, list) or len(rows) != 3:
            raise r.fail(at("inertia"), f"expected a 3x3 list of numbers, got {_kind(rows)}")
        inertia = tuple(r.numbers(row, f"{at('inertia')}[{i}]", 3) for i, row in enumerate(rows))
    return ModuleParams(mass, size, offset, max_thrust, km, inertia)  # type: ignore[arg-type]


def _with_motor(r: _Reader, p: ModuleParams, g: _Given, field: str) -> ModuleParams:
    """The module's motor model and board from what the levels gave (see the module docstring)."""
    b = BOARDS[g.board] if g.board is not None else None
    curves, idle = g.curves, g.idle
    if b is not None and b.compensated:
        assert b.thrust_max is not None and b.thrust_min is not None
        linear = (0.0, b.thrust_max, 0.0)
        if curves is not None and any(abs(c[k] - linear[k]) > MAX_THRUST_REL_TOL * b.thrust_max for c in curves for k in range(3)):
            raise r.fail(g.where["thrust_curve"], f"a {b.name} reads the command as u x THRUST_MAX = {b.thrust_max:g} N "
                         f"(battery compensation): its curve is [0, {b.thrust_max:g}, 0]")  # fmt: skip
        if "max_thrust" in g.where and any(abs(m - b.thrust_max) > MAX_THRUST_REL_TOL * b.thrust_max for m in p.max_thrust):
            raise r.fail(g.where["max_thrust"], f"a {b.name} reads the command as u x THRUST_MAX: max_thrust must be "
                         f"THRUST_MAX = {b.thrust_max:g} N")  # fmt: skip
        if idle is not None and idle < b.default_idle - 1e-12:
            raise r.fail(g.where["idle"], f"a {b.name} gives no thrust below THRUST_MIN = {b.thrust_min:g} N: "
                         f"idle must be >= THRUST_MIN / THRUST_MAX = {b.default_idle:.4f}")  # fmt: skip
        curves = (linear,) * 4
    elif curves is not None:
        t1 = tuple(float(thrust(c, 1.0)) for c in curves)
        if "max_thrust" in g.where:
            bad = [j for j in range(4) if abs(t1[j] - p.max_thrust[j]) > MAX_THRUST_REL_TOL * p.max_thrust[j]]
            if bad:
                j = bad[0]
                raise r.fail(g.where["thrust_curve"], f"T(1) = {t1[j]:g} N (M{j + 1}) disagrees with max_thrust "
                             f"{p.max_thrust[j]:g} N from {g.where['max_thrust']}: give one, or make them agree")  # fmt: skip
    elif idle is not None or (b is not None and b.requires_arming):
        curves = tuple((0.0, m, 0.0) for m in p.max_thrust)  # linear, with the board's idle
    if curves is None:
        return replace(p, board=g.board)
    if idle is None:
        idle = b.default_idle if b is not None else 0.0
    motor = MotorModel(curves, idle)  # type: ignore[arg-type]
    return replace(p, max_thrust=motor.max_thrust, motor=motor, board=g.board)


def parse_structure(data: Any, source: str) -> StructureSpec:
    """Turn parsed YAML into a StructureSpec, or raise StructureFileError."""
    r = _Reader(source)
    top = r.mapping(data, "", TOP_KEYS)
    name = top.get("name", Path(source).stem)
    if not isinstance(name, str) or not name:
        raise r.fail("name", f"expected a non-empty string, got {_kind(name)}")
    defaults = ModuleParams.default()
    given_defaults = _Given()
    if "defaults" in top:
        raw_defaults = r.mapping(top["defaults"], "defaults", PARAM_KEYS)
        defaults = _params(r, raw_defaults, "defaults", defaults, given_defaults)
    if "modules" not in top:
        raise r.fail("modules", "missing: a structure needs at least one module")
    raw_modules = top["modules"]
    if not isinstance(raw_modules, list) or not raw_modules:
        raise r.fail("modules", f"expected a non-empty list of modules, got {_kind(raw_modules)}")
    if len(raw_modules) > N.MAX_MODULES:
        raise r.fail("modules", f"{len(raw_modules)} modules, at most {N.MAX_MODULES} are supported")

    modules: list[ModuleSpec] = []
    for i, raw in enumerate(raw_modules):
        field = f"modules[{i}]"
        m = r.mapping(raw, field, MODULE_KEYS)
        mname = m.get("name", f"m{i + 1}")
        if not isinstance(mname, str) or not mname:
            raise r.fail(f"{field}.name", f"expected a non-empty string, got {_kind(mname)}")
        if any(other.name == mname for other in modules):
            raise r.fail(f"{field}.name", f"duplicate module name {mname!r}")
        if "position" not in m:
            raise r.fail(f"{field}.position", "missing: [x, y] in metres, in the first module's frame")
        position = r.numbers(m["position"], f"{field}.position", 2)
        yaw = math.radians(r.number(m.get("yaw", 0.0), f"{field}.yaw"))
        if "tilt" in m and "rotors" in m:
            raise r.fail(field, "give either tilt (all rotors) or rotors (one tilt each), not both")
        if "rotors" in m:
            rotors = m["rotors"]
            if not isinstance(rotors, list) or len(rotors) != 4:
                raise r.fail(f"{field}.rotors", f"expected 4 entries (M1..M4), got {_kind(rotors)}")
            tilts = tuple(r.tilt(t, f"{field}.rotors[{j}]") for j, t in enumerate(rotors))
        else:
            tilts = (r.tilt(m.get("tilt", {}), f"{field}.tilt"),) * 4
        given = _Given()
        params = _params(r, m, field, defaults, given)
        params = _with_motor(r, params, given.over(given_defaults), field)
        modules.append(ModuleSpec(mname, position, yaw, tilts, params))  # type: ignore[arg-type]
    return StructureSpec(tuple(modules), name=name)


def load_structure_file(path: str | Path) -> StructureSpec:
    """Read and validate a structure file (syntax and fields; the physics is checked by build)."""
    source = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as e:
        raise StructureFileError(source, "", f"cannot read: {e.strerror or e}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else ""
        problem = getattr(e, "problem", None) or str(e)
        raise StructureFileError(source, "", f"YAML syntax error: {where}{problem}") from None
    return parse_structure(data, source)


def build_from_spec(spec: StructureSpec, source: str) -> Structure:
    """build(), with the core's refusals turned into errors that name the module's field."""
    try:
        return build(spec)
    except StructureError as e:
        if e.module is not None:
            key = _CORE_FIELDS.get(e.code, "")
            if key == "tilt" and len(set(spec.modules[e.module].tilts)) > 1:
                key = "rotors"
            field = f"modules[{e.module}]" + (f".{key}" if key else "")
            raise StructureFileError(source, field, f"module {spec.modules[e.module].name!r}: {e}") from None
        raise StructureFileError(source, "modules", str(e)) from None
