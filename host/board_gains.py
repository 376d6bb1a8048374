"""The controller gains on the boards: read from every module's ``hmqGain`` parameters, set for a flight.

The modules of one structure must fly the same gains (each computes the whole structure's wrench), so
``hmodquad fly`` reads every module's before it arms, refuses modules that disagree, and says which
gains are not the defaults. ``--gain NAME=VALUE`` (the names of ``hmodquad sim --gain``) is applied on
top of what the modules hold, checked whole first (ranges, each integral below its loop's stability
bound) so that nothing is half-applied by a refusal, then written one parameter at a time in an order
whose every intermediate set the app accepts: an integral the PD writes would put at its loop's bound is
lowered first, then the PD gains and max_tilt, then the integrals (each write is read back). A write that fails
all the same (a module armed or flying refuses every gain, a link goes) puts the modules already written
back to the gains they held, so that they still fly alike; the error names the module, and any module
that could not be put back with what it now holds. What is written stays on the boards until they
reboot, as any parameter write does.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import replace
from typing import Protocol

from .cflib_transport import ParamError
from .control import Gains
from .sim.overrides import AXES, OverrideError, f32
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
        try:
            value = params.get_param(module, name)
        except ParamError as e:  # no answer: a link lost
            raise BoardGainsError(f"module {module + 1}: reading the gains: {e}") from None
        g = with_value(g, field, axis, value)
    return g


def differences(a: Gains, b: Gains) -> list[tuple[str, float, float]]:
    """(parameter, a's value, b's) wherever the two differ as the boards hold them."""
    return [(name, value_of(a, f, k), value_of(b, f, k)) for name, f, k in PARAMS
            if f32(value_of(a, f, k)) != f32(value_of(b, f, k))]  # fmt: skip


LOOPS = {"ki": ("kp", "kv"), "kiR": ("kR", "kw")}  # each integral's loop: its bound is kp kv, kR kw per axis


def write_plan(current: Gains, target: Gains) -> list[tuple[str, float]]:
    """The writes from current to target, each intermediate set within the app's rules (every integral
    below its loop's bound, in float32 as the core compares): the integrals that the PD writes would put at
    their bound first lowered (to their target where that is below every bound on the way, else to 0), then
    the PD gains and max_tilt, then the integrals. An integral whose loop's gains on its axis do not change,
    or stay far enough above it, is not written twice (each write is two exchanges over the radio)."""
    now = {name: value_of(current, f, k) for name, f, k in PARAMS}
    want = {name: value_of(target, f, k) for name, f, k in PARAMS}
    integrals = [name for name, f, _ in PARAMS if f in INTEGRAL_VECTORS]
    others = [name for name in now if name not in integrals]

    def differs(name: str) -> bool:
        return f32(now[name]) != f32(want[name])

    def bounds(integral: str) -> list[float]:
        """The integral's bound after each PD write of its axis (kp before kv, kR before kw: PARAMS' order)."""
        vector, _, axis = integral.partition(".")[2].partition("_")
        p, d = (f"hmqGain.{v}_{axis}" for v in LOOPS[vector])
        states = [(now[p], now[d])] + ([(want[p], now[d])] if differs(p) else []) + ([(want[p], want[d])] if differs(d) else [])
        return [f32(f32(a) * f32(b)) for a, b in states[1:]]

    plan: list[tuple[str, float]] = []
    for name in integrals:
        on_the_way = bounds(name)
        if all(f32(now[name]) < b for b in on_the_way):
            continue  # safe as it is
        lower = want[name] if f32(want[name]) < f32(now[name]) and all(f32(want[name]) < b for b in on_the_way) else 0.0
        plan.append((name, lower))
        now[name] = lower
    plan += [(name, want[name]) for name in others if differs(name)]
    plan += [(name, want[name]) for name in integrals if differs(name)]
    return plan


def set_board_gains(params: GainParams, n_modules: int, overrides: Mapping[str, float | int],
                    apply: Callable[[Gains, Mapping[str, float | int]], Gains],
                    say: Callable[[str], None] = lambda _: None) -> Gains:  # fmt: skip
    """Every module's gains read, checked alike, overrides applied (apply: sim.overrides.apply_gains, which
    raises on a set the core would refuse) and written; returns the gains every module now flies."""
    current, target = check_board_gains(params, n_modules, overrides, apply, say)
    return write_board_gains(params, current, target, say)


def check_board_gains(params: GainParams, n_modules: int, overrides: Mapping[str, float | int],
                      apply: Callable[[Gains, Mapping[str, float | int]], Gains],
                      say: Callable[[str], None] = lambda _: None) -> tuple[list[Gains], Gains]:  # fmt: skip
    """set_board_gains' reading and checking, nothing written: what each module holds and the gains they
    are all to fly (BoardGainsError, OverrideError)."""
    say(f"reading the gains of {n_modules} modules")
    current = [read_gains(params, i) for i in range(n_modules)]
    targets = []
    for i, c in enumerate(current):
        try:
            targets.append(apply(c, overrides) if overrides else c)
        except OverrideError as e:  # past module 1: refused on this module's own gains, which differ from module 1's
            if i == 0:
                raise
            raise BoardGainsError(f"module {i + 1} (its gains are not module 1's: {_first_difference(current[0], c)}): {e}") from None
    for i in range(1, n_modules):
        if diff := differences(targets[0], targets[i]):
            name, a, b = diff[0]
            raise BoardGainsError(f"module {i + 1} flies {name} = {b:g}, module 1 {a:g}: the modules of one structure "
                                  f"must fly the same gains (set it with --gain {name.split('.')[1]}=VALUE, or reboot "
                                  "the modules for the defaults)")  # fmt: skip
    return current, targets[0]


def write_board_gains(params: GainParams, current: list[Gains], target: Gains, say: Callable[[str], None] = lambda _: None) -> Gains:
    """Every module from current[i] to target (check_board_gains'), each write read back; a failure puts the
    modules written back (BoardGainsError)."""
    n_modules = len(current)
    held = list(current)  # what each module holds, as its read-backs said
    pending: tuple[int, str, float] | None = None  # the write under way: it may have landed
    putting_back = False  # a failed write's put-back under way (its own Ctrl-C says what it left)
    try:
        for i in range(n_modules):
            plan = write_plan(current[i], target)
            if plan:
                say(f"module {i + 1}: writing {len(plan)} gain parameters")
            for name, value in plan:
                pending = (i, name, value)
                try:
                    params.set_param(i, name, value)  # read back: raises ParamError where the app kept another value
                except ParamError as e:
                    if refused(params, i, name, value):
                        why, unsure = " (the set was checked whole: a module armed or flying refuses every gain)", None
                    else:  # no answer: the write may have landed
                        why, unsure = "", name
                        held[i] = with_value(held[i], *FIELDS[name], value)
                    putting_back = True
                    after = _put_back_unless_stopped(params, held, current, say, (i, unsure), f"after module {i + 1}'s write failed ({e})")
                    raise BoardGainsError(f"module {i + 1}: {e}{why}; {after}") from None
                held[i] = with_value(held[i], *FIELDS[name], value)
                pending = None
    except KeyboardInterrupt as e:  # Ctrl-C or SIGTERM mid-write, or between two writes (the status line, say)
        if putting_back:
            raise  # the put-back's own: it says what it left
        in_doubt: tuple[int, str | None] = (-1, None)
        if pending is not None:  # the write under way may have landed
            j, name, value = pending
            held[j] = with_value(held[j], *FIELDS[name], value)
            in_doubt = (j, name)
        after = _put_back_unless_stopped(params, held, current, say, in_doubt, "")
        raise type(e)(f"while writing the gains: {after}") from None
    return target


def _put_back_unless_stopped(params: GainParams, held: list[Gains], before: list[Gains], say: Callable[[str], None],
                             unsure: tuple[int, str | None], after: str) -> str:  # fmt: skip
    """put_back's phrase; a Ctrl-C or SIGTERM while putting back (a person who will not wait for the writes)
    stops it, raised again with what each module may now hold, so that a stop always says what it left."""
    try:
        return put_back(params, held, before, say, unsure)
    except KeyboardInterrupt as e:
        left = "; ".join(f"module {i + 1} may hold " + ", ".join(f"{name.split('.')[1]}={b:g}" for name, _, b in diff)
                         for i in range(len(held)) if (diff := differences(before[i], held[i])))  # fmt: skip
        where = f" {after}" if after else ""
        raise type(e)(f"while putting back the gains{where}: {left or 'no module changed'}: the modules may not fly the "
                      "same gains; the next fly names any that differ (reboot them for the defaults)") from None


FIELDS = {name: (field, axis) for name, field, axis in PARAMS}


def _first_difference(a: Gains, b: Gains) -> str:
    name, x, y = differences(a, b)[0]
    return f"{name} = {y:g}, module 1 {x:g}"


def refused(params: GainParams, module: int, name: str, value: float) -> bool:
    """The module answers, with another value than the one written: its app refused the write."""
    try:
        return f32(params.get_param(module, name)) != f32(value)
    except ParamError:
        return False  # no answer: the link, not the app


def put_back(params: GainParams, held: list[Gains], before: list[Gains], say: Callable[[str], None],
             unsure: tuple[int, str | None] = (-1, None)) -> str:  # fmt: skip
    """Every module that holds other gains than before written back to them (held[i] is updated as each
    write is read back; unsure: a module and a parameter whose write went unanswered, in held as if it had
    landed); what became of them, said in one phrase."""
    restored: list[int] = []
    left: list[str] = []
    for i in range(len(held)):
        plan = write_plan(held[i], before[i])
        if not plan:
            continue
        say(f"module {i + 1}: putting back {len(plan)} gain parameters")
        try:
            for name, value in plan:
                params.set_param(i, name, value)
                held[i] = with_value(held[i], *FIELDS[name], value)
            restored.append(i)
        except ParamError as e:
            now = ", ".join(f"{'perhaps ' if (i, name) == unsure else ''}{name.split('.')[1]}={b:g}"
                            for name, _, b in differences(before[i], held[i]))  # fmt: skip
            left.append(f"module {i + 1} now holds {now} ({e})")
    if not left:
        many = len(restored) > 1
        back = f"module{'s' if many else ''} {', '.join(str(i + 1) for i in restored)}"
        return (f"{back} put back to the gains {'they' if many else 'it'} held: " if restored else "") + "no module's gains changed"
    return ("could not put back every module: " + "; ".join(left) + ": the modules do not fly the same gains; reboot those "
            "for the defaults, or run fly again with the same --gain once every module answers, on the ground and disarmed")  # fmt: skip


def not_default(g: Gains) -> dict[str, float]:
    """The parameters whose value is not the firmware's default, as the boards hold them."""
    return {name.split(".")[1]: f32(b) for name, _, b in differences(Gains.default(), g)}
