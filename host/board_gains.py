"""The controller gains on the boards: read from every module's ``hmqGain`` parameters, set for a flight.

The modules of one structure must fly the same gains (each computes the whole structure's wrench), so
``hmodquad fly`` reads every module's before it arms, refuses modules that disagree, and says which
gains are not the defaults. ``--gain NAME=VALUE`` (the names of ``hmodquad sim --gain``) is applied on
top of what the modules hold, checked whole first (ranges, each integral below its loop's stability
bound) so that nothing is half-applied by a refusal, then written one parameter at a time in an order
whose every intermediate set the app accepts: the integrals that are not 0 go to 0 first when a PD gain
changes, then the PD gains and max_tilt, then the integrals (each write is read back). What is written
stays on the boards until they reboot, as any parameter write does.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Mapping
from dataclasses import replace
from typing import Protocol

from .control import Gains

AXES = ("x", "y", "z")
PD_VECTORS = ("kp", "kv", "kR", "kw")
INTEGRAL_VECTORS = ("ki", "kiR")
# (parameter, Gains field, axis or None): the app's hmqGain group (firmware/crazyflie/src/hmq_app.c)
PARAMS: tuple[tuple[str, str, int | None], ...] = (
    *((f"hmqGain.{v}_{a}", v, k) for v in PD_VECTORS + INTEGRAL_VECTORS for k, a in enumerate(AXES)),
    ("hmqGain.max_tilt", "max_tilt", None),
)


class BoardGainsError(RuntimeError):
    """Gains that cannot be flown as asked; one line naming the module and the parameter."""


class GainParams(Protocol):
    def has_param(self, module: int, name: str) -> bool: ...

    def get_param(self, module: int, name: str) -> float: ...

    def set_param(self, module: int, name: str, value: float) -> float: ...


def f32(x: float) -> float:
    """x as the boards hold it (a float parameter)."""
    return float(struct.unpack("<f", struct.pack("<f", x))[0])


def value_of(g: Gains, field: str, axis: int | None) -> float:
    v = getattr(g, field)
    return float(v if axis is None else v[axis])


def with_value(g: Gains, field: str, axis: int | None, value: float) -> Gains:
    if axis is None:
        return replace(g, **{field: value})
    v = list(getattr(g, field))
    v[axis] = value
    return replace(g, **{field: tuple(v)})


def read_gains(params: GainParams, module: int) -> Gains:
    g = Gains.default()
    for name, field, axis in PARAMS:
        if not params.has_param(module, name):
            raise BoardGainsError(f"module {module + 1} has no parameter {name}: its app is older than this "
                                  "hmodquad (flash the app of this version)")  # fmt: skip
        g = with_value(g, field, axis, params.get_param(module, name))
    return g


def differences(a: Gains, b: Gains) -> list[tuple[str, float, float]]:
    """(parameter, a's value, b's) wherever the two differ as the boards hold them."""
    return [(name, value_of(a, f, k), value_of(b, f, k)) for name, f, k in PARAMS
            if f32(value_of(a, f, k)) != f32(value_of(b, f, k))]  # fmt: skip


def write_plan(current: Gains, target: Gains) -> list[tuple[str, float]]:
    """The writes from current to target, each intermediate set within the app's rules (every integral
    below its loop's bound): when a PD gain changes the integrals that are not 0 go to 0 first, then the
    PD gains and max_tilt, then the integrals."""
    now = {name: value_of(current, f, k) for name, f, k in PARAMS}
    want = {name: value_of(target, f, k) for name, f, k in PARAMS}
    integrals = [name for name, f, _ in PARAMS if f in INTEGRAL_VECTORS]
    others = [name for name in now if name not in integrals]

    def differs(name: str) -> bool:
        return f32(now[name]) != f32(want[name])

    plan: list[tuple[str, float]] = []
    if any(differs(name) for name, f, _ in PARAMS if f in PD_VECTORS):
        for name in integrals:
            if now[name] != 0.0:
                plan.append((name, 0.0))
                now[name] = 0.0
    plan += [(name, want[name]) for name in others if differs(name)]
    plan += [(name, want[name]) for name in integrals if differs(name)]
    return plan


def set_board_gains(params: GainParams, n_modules: int, overrides: Mapping[str, float | int],
                    apply: Callable[[Gains, Mapping[str, float | int]], Gains],
                    say: Callable[[str], None] = lambda _: None) -> Gains:  # fmt: skip
    """Every module's gains read, checked alike, overrides applied (apply: sim.overrides.apply_gains, which
    raises on a set the core would refuse) and written; returns the gains every module now flies."""
    say(f"reading the gains of {n_modules} modules")
    current = [read_gains(params, i) for i in range(n_modules)]
    targets = [apply(c, overrides) if overrides else c for c in current]
    for i in range(1, n_modules):
        if diff := differences(targets[0], targets[i]):
            name, a, b = diff[0]
            raise BoardGainsError(f"module {i + 1} flies {name} = {b:g}, module 1 {a:g}: the modules of one structure "
                                  f"must fly the same gains (set it with --gain {name.split('.')[1]}=VALUE, or reboot "
                                  "the modules for the defaults)")  # fmt: skip
    target = targets[0]
    for i in range(n_modules):
        plan = write_plan(current[i], target)
        if plan:
            say(f"module {i + 1}: writing {len(plan)} gain parameters")
        for name, value in plan:
            params.set_param(i, name, value)  # read back: raises ParamError where the app kept another value
    return target


def not_default(g: Gains) -> dict[str, float]:
    """The parameters whose value is not the firmware's default, as the boards hold them."""
    return {name.split(".")[1]: f32(b) for name, _, b in differences(Gains.default(), g)}
