"""The firmware's ``health`` group on a bridge module's endpoint: its propeller test's parameters and logs.

The test itself runs in the C world, at each module's 1 kHz step (``sim/csrc/hmq_health.h``: health.c of
crazyflie-firmware 2a18fc29 as the host sees it); here are the names, types and meanings a client reads and
writes, in the firmware's TOC order, each served from that module's ``struct hmq_health``:

- parameters: ``startPropTest`` (uint8; nonzero starts the test at the next step, which clears it; written
  while a test runs, the firmware's restart), ``propTestThreshold`` and ``propTestThresholdL`` (float; the
  upper bound, 0: none and no pass bits, and the lower one, default 0.01), ``propTestPWMRatio`` (uint16; the
  ratio each motor spins at, read as each motor starts; 0: the board's own, full power on a brushed board,
  nothing on a brushless one). Core parameters, as the firmware's; the firmware's three persistent ones are
  served as plain ones (no persistent storage on the endpoints: cflib would ask their extended type);
- logs: ``motorVarXM1`` .. ``motorVarYM4`` (float, the sum of squared deviations of 100 samples, g^2),
  ``motorPass`` (uint8: bit m-1 motor m passed, where an upper bound is set; 0x80 the test finished) and
  ``motorTestCount`` (uint16, tests finished since power-on).

Not served: the battery test (``startBatTest``, ``batTestPWMRatio``, ``batterySag``, ``batteryPass``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from .cworld import HealthC

Number = int | float
PARAM_CORE = 0x20  # param.h


@dataclass(frozen=True)
class HealthParamVar:
    group: str
    name: str
    ctype: str
    read: Callable[[HealthC], Number]
    write: Callable[[HealthC, Number], None]
    flags: int = PARAM_CORE

    @property
    def full_name(self) -> str:
        return f"{self.group}.{self.name}"


@dataclass(frozen=True)
class HealthLogVar:
    group: str
    name: str
    ctype: str
    read: Callable[[HealthC], Number]

    @property
    def full_name(self) -> str:
        return f"{self.group}.{self.name}"


def _field(name: str, ctype: str, field: str, mask: int | None = None) -> HealthParamVar:
    def write(h: HealthC, value: Number) -> None:
        setattr(h, field, int(value) & mask if mask is not None else float(value))

    return HealthParamVar("health", name, ctype, lambda h: getattr(h, field), write)


HEALTH_PARAMS: tuple[HealthParamVar, ...] = (
    _field("startPropTest", "uint8_t", "start_prop_test", 0xFF),
    _field("propTestThreshold", "float", "threshold"),
    _field("propTestThresholdL", "float", "threshold_low"),
    _field("propTestPWMRatio", "uint16_t", "prop_test_pwm_ratio", 0xFFFF),
)


def _variance(axis: str, motor: int) -> HealthLogVar:
    field = "var_x" if axis == "X" else "var_y"
    return HealthLogVar("health", f"motorVar{axis}M{motor + 1}", "float", lambda h: float(getattr(h, field)[motor]))


HEALTH_LOGS: tuple[HealthLogVar, ...] = (
    *(_variance(axis, m) for m in range(4) for axis in "XY"),
    HealthLogVar("health", "motorPass", "uint8_t", lambda h: int(h.motor_pass)),
    HealthLogVar("health", "motorTestCount", "uint16_t", lambda h: int(h.test_count)),
)
