"""The Crazyflie firmware's propeller test on every module, before a flight: a motor dead on the floor is found.

A rotor already dead when the structure takes off goes into the in-flight rotor watch's baseline and is
never reported (docs/allocation.md): telling it from a mass error needs excitation a hover does not give.
The firmware has that excitation: its propeller test (``health.c``, firmware 2a18fc29) spins each motor
alone and measures the board's accelerometer variance, X + Y, over 100 samples (its units: the sum of
squared deviations, g^2). A stopped motor or a lost propeller does not shake the board.

What runs here, for each module in turn (the modules are docked: one module's motor shakes the others'
boards, so two modules tested at once could each pass on the other's vibration):

1. read ``health.propTestThresholdL`` and ``health.propTestThreshold`` (low and high) and
   ``health.propTestPWMRatio``; write the ratio given (read back), else refuse a ratio of 0 on a board not
   known to be brushed: a brushless board's motors do not spin then (the firmware's default, for safety);
2. write ``health.startPropTest`` = 1 and wait for ``health.motorTestCount`` to step and bit 7 of
   ``health.motorPass`` (the test finished);
3. read ``health.motorVarXM1`` .. ``health.motorVarYM4``; restore the ratio found.

**Judging (a decision).** A motor passes when low <= X + Y and, where the firmware has an upper threshold
(high > 0), X + Y <= high: the firmware's own rule (``evaluatePropTest``). The firmware judges nothing
when high is 0 (its default on every platform: ``motorPass`` then carries only the finished bit); the
bound that finds a dead motor is the low one (default 0.01), so the same rule is applied here with low
alone. Where high > 0 the firmware's pass bits are the verdict (they follow the same rule; a disagreement
is reported). low <= 0 passes a motor that does not spin and is refused.

**A test already running** (``motorPass`` without its finished bit, after a test had finished or with pass
bits set) is not started over: the firmware's restart resets its state but not its sample index, which then
runs past its 100-sample buffers. The first test since boot, still running, looks like no test at all
(0 and 0) and cannot be told apart. A test stopped part way (Ctrl-C, a timeout) puts the board's ratio back
at once: the motors not yet spun spin at the board's own ratio (a brushless board's 0: not at all; a
brushed board's 0: full power for 50 ms, the firmware's default test).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

MOTORS = 4
FINISHED_BIT = 0x80  # HEALTH_MOTOR_TEST_FINISHED_BIT
TEST_TIMEOUT_S = 30.0  # per module: the firmware's test takes 4.1 s on a brushed board, 12.1 s on a brushless one
POLL_S = 0.25
RATIO = "health.propTestPWMRatio"
LOW, HIGH = "health.propTestThresholdL", "health.propTestThreshold"
START, COUNT, PASS = "health.startPropTest", "health.motorTestCount", "health.motorPass"
VARIANCES = [f"health.motorVar{axis}M{m}" for m in range(1, MOTORS + 1) for axis in "XY"]
PARAMS = (RATIO, LOW, HIGH, START)
LOGS = (COUNT, PASS, *VARIANCES)


class PropTestError(RuntimeError):
    """The test cannot run or did not finish on a module (no such parameter, no answer, a ratio of 0 on a
    brushless board): one line naming the module; nothing was judged."""


class PropTestLink(Protocol):
    """What the test needs of each module's firmware (the cflib transport)."""

    def has_param(self, module: int, name: str) -> bool: ...

    def has_log(self, module: int, name: str) -> bool: ...

    def get_param(self, module: int, name: str) -> float: ...

    def set_param(self, module: int, name: str, value: float) -> float: ...

    def write_param(self, module: int, name: str, value: float) -> None: ...

    def read_log(self, module: int, names: Sequence[str]) -> dict[str, float]: ...

    def end_log_reads(self, module: int) -> None: ...


@dataclass(frozen=True)
class MotorResult:
    motor: int  # 1..4 (M1..M4)
    var_x: float  # the firmware's units (sum of squared deviations over 100 samples, g^2)
    var_y: float
    passed: bool

    @property
    def var_xy(self) -> float:
        return self.var_x + self.var_y


@dataclass(frozen=True)
class ModuleResult:
    module: int  # 0-based
    name: str
    low: float
    high: float  # 0: the firmware has no upper threshold
    ratio: int  # the PWM ratio the motors were spun at (0 on a brushed board: the firmware's full power)
    motor_pass: int  # health.motorPass as the firmware left it
    motors: tuple[MotorResult, ...]
    disagreement: str = ""  # where high > 0: the firmware's bits against the rule, if they differ

    @property
    def failed(self) -> list[int]:
        return [m.motor for m in self.motors if not m.passed]

    def to_json(self) -> dict[str, object]:
        return {"module": self.module + 1, "name": self.name, "low": self.low, "high": self.high, "ratio": self.ratio,
                "motor_pass": self.motor_pass, "failed": self.failed, "disagreement": self.disagreement,
                "motors": [{"motor": m.motor, "var_x": m.var_x, "var_y": m.var_y, "passed": m.passed} for m in self.motors]}  # fmt: skip


def judge(var_xy: float, low: float, high: float) -> bool:
    """The firmware's rule (evaluatePropTest), with its low bound applied also where it has no high one."""
    return var_xy >= low and (high == 0.0 or var_xy <= high)


def run_prop_test(
    link: PropTestLink,
    names: Sequence[str],
    brushed: Sequence[bool],
    *,
    ratio: int | None = None,
    timeout_s: float = TEST_TIMEOUT_S,
    say: Callable[[str], None] = lambda _text: None,
    clock: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
) -> list[ModuleResult]:
    """Test every module's motors, one module at a time; each module's result (raises PropTestError if the test
    cannot run or does not finish on one: the modules tested before it keep their results in the message)."""
    if ratio is not None and not 0 < ratio <= 0xFFFF:
        raise PropTestError(f"the propeller test's PWM ratio must be within 1..65535, got {ratio}")
    results: list[ModuleResult] = []
    for i, name in enumerate(names):
        who = f"module {i + 1} ({name})"
        missing = [p for p in PARAMS if not link.has_param(i, p)] + [v for v in LOGS if not link.has_log(i, v)]
        if missing:
            raise PropTestError(f"{who} has no {missing[0]}: its firmware has no propeller test, or one older than "
                                "the one read here (crazyflie-firmware 2a18fc29's health.c)")  # fmt: skip
        low, high = link.get_param(i, LOW), link.get_param(i, HIGH)
        if not low > 0.0:  # X + Y >= 0 always: a motor that does not spin would pass
            raise PropTestError(f"{who}: {LOW} = {low:g}: a motor that does not spin would pass (its X + Y is the "
                                "accelerometer's noise alone); set it above the board's noise (the firmware's default "
                                "is 0.01)")  # fmt: skip
        found = int(link.get_param(i, RATIO))
        if ratio is None and found == 0 and not brushed[i]:
            raise PropTestError(f"{who}: {RATIO} is 0, so a brushless board's motors do not spin in the test (the "
                                "firmware's default); give the ratio to spin them at (of 65535, e.g. 20000)")  # fmt: skip
        changed = ratio is not None and found != ratio
        used, wrote, started = found, False, False
        try:
            now = link.read_log(i, [COUNT, PASS])
            before, bits = int(now[COUNT]), int(now[PASS])
            if not bits & FINISHED_BIT and (before > 0 or bits):  # motorPass is zeroed as a test starts
                raise PropTestError(f"{who}: a propeller test is running on it ({COUNT} {before}, {PASS} 0x{bits:02x}): "
                                    "wait for its end (4.1 s on a brushed board, 12.1 s on a brushless one) and try "
                                    "again; one started over it runs past the firmware's sample buffers")  # fmt: skip
            # after the check: a running test reads the ratio as each of its motors starts
            if changed:  # inside: a write that landed but whose read-back was lost is put back too
                wrote = True
                used = int(link.set_param(i, RATIO, ratio))
            say(f"propeller test: {who}, each motor alone (keep clear of the propellers)")
            started = True  # from here the firmware runs its test to its end whatever happens here
            link.write_param(i, START, 1)
            deadline = clock() + timeout_s
            while True:
                sleep(POLL_S)
                got = link.read_log(i, [COUNT, PASS])
                if int(got[COUNT]) != before and int(got[PASS]) & FINISHED_BIT:
                    break
                if clock() > deadline:
                    raise PropTestError(f"{who}: the propeller test did not finish within {timeout_s:g} s "
                                        f"({COUNT} {int(got[COUNT])}, {PASS} 0x{int(got[PASS]):02x})")  # fmt: skip
            values = link.read_log(i, VARIANCES[:4]) | link.read_log(i, VARIANCES[4:])
            link.end_log_reads(i)  # nothing of the test streams on during the flight
        except BaseException:
            try:
                link.end_log_reads(i)
            except Exception:  # noqa: BLE001 - a dead link: its log blocks went with it
                pass
            if wrote:  # the board as it was found; a restore that fails too does not hide why the test stopped
                try:
                    link.set_param(i, RATIO, found)
                except Exception as e:  # noqa: BLE001 - a dead link, a refusal: the first failure is the one to report
                    say(f"{who}: {RATIO} could not be put back to {found} ({e})")
            if started:  # the first test since boot, still running, reads as none: a retry now would start over it
                say(f"{who}: its propeller test may run on to its end (4.1 s on a brushed board, 12.1 s on a brushless "
                    "one): wait that long before testing it again")  # fmt: skip
            raise
        if changed:
            link.set_param(i, RATIO, found)  # the board as it was found
        bits = int(got[PASS])
        motors = []
        for m in range(1, MOTORS + 1):
            vx, vy = values[f"health.motorVarXM{m}"], values[f"health.motorVarYM{m}"]
            rule = judge(vx + vy, low, high)
            motors.append(MotorResult(m, vx, vy, bool(bits >> (m - 1) & 1) if high > 0.0 else rule))
        differ = [m for m in motors if high > 0.0 and m.passed != judge(m.var_xy, low, high)]
        disagreement = ", ".join(f"M{m.motor}: the firmware says {'pass' if m.passed else 'fail'}" for m in differ)
        results.append(ModuleResult(i, name, low, high, used, bits, tuple(motors), disagreement))
    return results


def format_results(results: Sequence[ModuleResult]) -> list[str]:
    """A line per module: each motor's X + Y variance, and its verdict."""
    lines = []
    for r in results:
        bound = f"[{r.low:g}, {r.high:g}]" if r.high > 0.0 else f">= {r.low:g}"
        motors = "  ".join(f"M{m.motor} {m.var_xy:8.4g}{'' if m.passed else ' FAIL'}" for m in r.motors)
        verdict = "pass" if not r.failed else "FAILED: " + ", ".join(f"M{m}" for m in r.failed)
        lines.append(f"  module {r.module + 1} ({r.name}): {motors}  (X+Y {bound}, ratio {r.ratio}) {verdict}"
                     + (f"; {r.disagreement}" if r.disagreement else ""))  # fmt: skip
    return lines
