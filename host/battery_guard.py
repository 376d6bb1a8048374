"""fly's battery guard: no take-off on a low battery, and a landing before a module's pack gives out.

The Crazyflie firmware (``pm_stm32f4.c``) only warns about a low battery: once the voltage has stayed at or
below ``pm.lowVoltage`` for 5 s, ``pm.state`` turns to low power (3) and the LEDs and buzzer say so. It
does not land. Built with ``CONFIG_PM_AUTO_SHUTDOWN`` (off by default), it also switches the board off once
the voltage has stayed below the critical voltage (``criticalLowVoltage``: a Bolt's 6.0 V, a CF2's 3.0 V)
for 5 s, in flight too. Without that option the pack sags on until the rotors no longer hold the structure
up. Either way, one module of a docked structure giving out is four rotors gone at once. So ``fly``
watches each module's ``pm.vbat`` and ``pm.state`` (the transport's log block, 1 Hz) and:

- before arming, refuses a module whose ``pm.state`` is low power or shutdown, or whose voltage is at or
  below its low voltage (not flown, exit 1: charge or swap it);
- in flight, lands when a module's ``pm.state`` turns to low power, or, sooner, when its voltage is at or
  below its low voltage in ``LOW_READINGS`` readings in a row (a decision: the firmware's 5 s under the
  rotors' load is what a sagging pack may not have left; two readings, 1-2 s, so that one dip as the
  rotors spin up does not end a flight).

A module's low voltage is its ``pm.lowVoltage`` parameter where its firmware has one (read once, before
the flight), else its structure file's board's default (host/boards.py), else unknown: then only its
``pm.state`` is judged. A reading that is not a positive finite voltage is no reading.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

LOW_READINGS = 2  # in a row at or below the low voltage, in flight: land
PM_STATES = {0: "battery", 1: "charging", 2: "charged", 3: "low power", 4: "shutdown"}
PM_LOW_POWER, PM_SHUTDOWN = 3, 4


@dataclass(frozen=True)
class PowerReading:
    """One module's newest power-management log sample: pm.vbat (V), pm.state, and its count (how many
    samples have arrived: a new one each time the count moves)."""

    vbat: float
    state: int | None
    count: int


class BatteryLow(RuntimeError):
    """A module's battery is too low to take off or to fly on; the message names the module."""


class BatteryGuard:
    def __init__(self, names: Sequence[str], low_voltage: Sequence[float | None],
                 readings: Callable[[], list[PowerReading | None]]) -> None:  # fmt: skip
        if len(names) != len(low_voltage):
            raise ValueError("one low voltage per module")
        self.names, self.low_voltage, self._readings = list(names), list(low_voltage), readings
        self._below = [0] * len(names)  # readings in a row at or below the low voltage
        self._seen = [-1] * len(names)  # the count of the last reading judged
        self.lowest: list[float | None] = [None] * len(names)  # V, the lowest reading since the guard began

    def _who(self, i: int) -> str:
        return f"module {i + 1} ({self.names[i]})"

    def _why(self, i: int, r: PowerReading) -> str | None:
        """What is wrong with module i's battery in reading r, judged alone, or None."""
        if r.state in (PM_LOW_POWER, PM_SHUTDOWN):
            return f"pm.state {PM_STATES[r.state]} at {r.vbat:.2f} V"
        low = self.low_voltage[i]
        if low is not None and r.vbat <= low:
            return f"{r.vbat:.2f} V, at or below its low voltage {low:.2f} V"
        return None

    def _valid(self) -> list[tuple[int, PowerReading]]:
        """Every module's newest reading that is a voltage, the lowest kept."""
        out = []
        for i, r in enumerate(self._readings()):
            if r is None or not (math.isfinite(r.vbat) and r.vbat > 0.0):
                continue
            low = self.lowest[i]
            self.lowest[i] = r.vbat if low is None else min(low, r.vbat)
            out.append((i, r))
        return out

    def check_before_arming(self) -> None:
        """BatteryLow for the first module whose newest reading is low (one low module: not flown)."""
        for i, r in self._valid():
            if (why := self._why(i, r)) is not None:
                raise BatteryLow(f"{self._who(i)} battery low ({why}): not flown; charge or swap it")

    def check_in_flight(self) -> None:
        """BatteryLow when a module's pm.state turns to low power or shutdown, or its voltage is at or below
        its low voltage in LOW_READINGS new readings in a row."""
        for i, r in self._valid():
            if r.count == self._seen[i]:
                continue  # judged already: the log block comes at 1 Hz, the check at 10
            self._seen[i] = r.count
            why = self._why(i, r)
            if why is not None and r.state in (PM_LOW_POWER, PM_SHUTDOWN):
                raise BatteryLow(f"{self._who(i)} battery low ({why}): landing while it still holds the structure up")
            self._below[i] = self._below[i] + 1 if why is not None else 0
            if self._below[i] >= LOW_READINGS:
                raise BatteryLow(f"{self._who(i)} battery low ({why}, {self._below[i]} readings in a row): landing "
                                 "while it still holds the structure up")  # fmt: skip


def low_voltages(n_modules: int, boards: Sequence[str | None], param: Callable[[int], float | None]) -> list[float | None]:
    """Each module's low voltage: its pm.lowVoltage (param(i), None where its firmware has none), else its
    structure file's board's default, else None."""
    from .boards import BOARDS

    out: list[float | None] = []
    for i in range(n_modules):
        v = param(i)
        if v is not None and math.isfinite(v) and v > 0.0:
            out.append(float(v))
        else:
            b = boards[i]
            out.append(BOARDS[b].low_voltage if b in BOARDS else None)
    return out
