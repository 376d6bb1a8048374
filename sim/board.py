"""The firmware around the app, as a simulated module's endpoint reports it: power, motors, supervisor, decks.

A Crazyflie running the app also serves the firmware's own parameters and log
variables, and clients read them without checking they exist: cfclient's flight
tab reads ``deck.bcFlow``, ``deck.bcFlow2``, ... unguarded (a ``KeyError``
otherwise) and logs ``stabilizer.thrust``, ``motor.m1..m4``, ``sys.canfly`` and
``supervisor.info``; its main window logs ``pm.vbat`` and ``pm.state`` for the
battery bar. The bridge's endpoints serve those groups with the names, types and
meanings of crazyflie-firmware 2a18fc29 (``src/hal/src/pm_stm32f4.c``,
``src/drivers/src/motors.c``, ``src/modules/src/stabilizer.c``,
``src/modules/src/supervisor.c``, the deck drivers), computed from the simulated
module instead of measured:

- ``deck.*``: the deck group of a default build (``cf2_defconfig``: the 18 deck
  drivers compiled in), every one 0: no deck is attached.
- ``pm``: ``vbat`` (V) and ``state`` from the bridge's power hook: the simulated
  battery (``sim/actuators.py``: its terminal voltage, and ``pmUpdateState()``'s
  0 battery / 3 low power once below the board's low-voltage threshold for 5 s;
  no USB, so never charging or charged), ``vbatMV``, ``batteryLevel`` from the
  firmware's LiPo table (per cell, as the firmware applies it to every platform).
- ``motor.m1..m4``: the 16-bit ratio each motor gets (the command ``u * 65535``),
  0 while the platform is not armed (``motorsStop()``).
- ``stabilizer.thrust``: the firmware logs ``control.thrust``, the legacy field of
  ``control_t``'s union; in ``controlModeForce`` it lies on
  ``normalizedForces[2]``, so a board running the app logs M3's normalised force
  (0..1) there, and so does the endpoint.
- ``sys.canfly``, ``sys.isFlying``, ``sys.isTumbled`` and ``supervisor.info``
  (bits: 0 can arm, 1 armed, 2 auto-arm, 3 can fly, 4 flying, 5 tumbled,
  6 locked, 7 crashed, 8 high-level commander flying, 9 its trajectory finished,
  10 it is disabled, 11 deck fault): a Bolt-like module (arming required) can
  arm until armed, then can fly; a CF2-like one arms itself. "Flying" is the
  supervisor's: a motor commanded above powerDist.idleThrust (a Bolt's 7000, else 0)
  within the last 2 s. The supervisor's preflight (30 s) and landed (3 s) timeouts
  disarm a board that requires arming; one that arms itself goes through them all
  the same and arms itself again, the motors not allowed meanwhile (EmulatedBoard). No tumble, lock, crash or
  commander watchdog is modelled (the module runtime has its own failsafes);
  the high-level commander never ran, so its trajectory reads finished.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

from hmodquad.runtime import RuntimeStatus

from .module_vars import Power

Number = int | float

PARAM_CORE = 0x20  # param.h: a core parameter (stable API)
UINT16_MAX = 65535

# pm_stm32f4.c: LiPoTypicalChargeCurve, the voltage at 0 %, 10 %, ... 90 % charge
LIPO_CHARGE_CURVE_V = (3.00, 3.78, 3.83, 3.87, 3.89, 3.92, 3.96, 4.00, 4.04, 4.10)
IS_FLYING_HYSTERESIS_MS = 2000  # supervisor.c: low thrust this long before "not flying"
PREFLIGHT_TIMEOUT_MS = 30_000  # supervisor.prefltTimeout: armed this long without flying, the platform disarms
LANDED_TIMEOUT_MS = 3_000  # supervisor.landedTimeout (LANDING_TIMEOUT_MS): landed this long, it disarms
# A board that arms itself, at either timeout: the supervisor (25 Hz, a tick each) goes through these states
# before ReadyToFly again, its preflight timeout from there; the motors are allowed only in Arming. Measured
# through the firmware in the loop built to arm itself: supervisor.info 0x4, 0x7, 0x6, then 0xE, 40 ms each.
SUPERVISOR_TICK_MS = 40
REARM_STATES = {"ready": ("PreFlChecksNotPassed", "PreFlChecksPassed", "Arming"),  # the preflight timeout
                "landed": ("Reset", "PreFlChecksNotPassed", "PreFlChecksPassed", "Arming")}  # the landed one
PREFLIGHT_REARM_MS = SUPERVISOR_TICK_MS * (len(REARM_STATES["ready"]) - 1)  # 80 ms with the motors not allowed
LANDED_REARM_MS = SUPERVISOR_TICK_MS * (len(REARM_STATES["landed"]) - 1)  # 120 ms
REARM_GRACE_US = 200_000  # HMQ_REARM_GRACE_CRAZYFLIE_US: what the app gives the runtime on such a board


def battery_level_percent(vbat: float) -> int:
    """pmBatteryChargeFromVoltage() * 10: the firmware's charge estimate, in steps of 10 %."""
    if vbat < LIPO_CHARGE_CURVE_V[0]:
        return 0
    if vbat > LIPO_CHARGE_CURVE_V[9]:
        return 90
    charge = 0
    while vbat > LIPO_CHARGE_CURVE_V[charge]:
        charge += 1
    return 10 * charge


@dataclass(frozen=True)
class BoardState:
    """One instant of the emulated firmware's view of its module."""

    status: RuntimeStatus
    vbat: float
    pm_state: int
    motor_ratios: tuple[int, int, int, int]
    armed: bool
    auto_arm: bool
    is_flying: bool
    timed_out: bool = False  # the supervisor's preflight or landed timeout disarms the platform now
    rearm_state: str | None = None  # a board that arms itself, after a timeout: its supervisor state (REARM_STATES)

    @property
    def rearming(self) -> bool:
        """Between a timeout and the re-arm's Arming: the motors not allowed."""
        return self.rearm_state is not None and self.rearm_state != "Arming"

    @property
    def can_fly(self) -> bool:
        return self.armed and self.rearm_state is None

    @property
    def info(self) -> int:
        """supervisor.info, updateLogData()'s bit field."""
        # PreFlChecksPassed: a Bolt not armed yet, a CF2 the tick it arms itself
        can_arm = self.rearm_state == "PreFlChecksPassed" or (self.rearm_state is None and not self.armed and not self.auto_arm)
        bits = 0x0001 if can_arm else 0
        bits |= 0x0002 if self.armed else 0
        bits |= 0x0004 if self.auto_arm else 0
        bits |= 0x0008 if self.can_fly else 0
        bits |= 0x0010 if self.is_flying else 0
        return bits | 0x0200  # no high-level trajectory: plan_is_finished() is true


class EmulatedBoard:
    """Tracks what the firmware's supervisor would have seen of a simulated module; its power as the hook says.

    idle: powerDist.idleThrust where the board raises its armed motors to it (a Bolt's 7000), else 0. The
    supervisor's two timeouts (supervisor_state_machine.c, 2a18fc29): armed (ReadyToFly) for
    PREFLIGHT_TIMEOUT_MS without flying, or landed (Flying, then no motor above the idle for
    IS_FLYING_HYSTERESIS_MS) for LANDED_TIMEOUT_MS. A board that requires arming is disarmed
    (BoardState.timed_out); one that arms itself (a CF2) goes through REARM_STATES a tick each and arms
    itself again, the motors not allowed for PREFLIGHT_REARM_MS or LANDED_REARM_MS (BoardState.rearming),
    and its timeouts start over at ReadyToFly: on the ground, every 30.1 s and a little more (the firmware's
    30.16 s: its ticks)."""

    def __init__(self, auto_arm: bool, power: Callable[[], Power], idle: int = 0) -> None:
        self.auto_arm, self._power, self.idle = auto_arm, power, idle
        self._last_thrust_ms: float | None = None
        self._phase: str | None = None  # the supervisor's "ready", "flying" or "landed" while armed
        self._phase_ms = 0.0
        self._rearm: tuple[float, tuple[str, ...]] | None = None  # a board that arms itself: since when, which states

    def update(self, now_ms: float, armed: bool, motor_ratios: Sequence[int], status: RuntimeStatus) -> BoardState:
        """motor_ratios: what each motor is commanded before the idle (the app's u * 65535)."""
        ratios = tuple(int(r) for r in motor_ratios)
        if any(r > self.idle for r in ratios):  # isFlyingCheck(): a motor above the idle thrust
            self._last_thrust_ms = now_ms
        power = self._power()
        flying = self._last_thrust_ms is not None and now_ms - self._last_thrust_ms < IS_FLYING_HYSTERESIS_MS
        timed_out = self._supervise(now_ms, armed, flying)
        state = self._rearm_state(now_ms)
        armed_now = armed and state not in ("Reset", "PreFlChecksNotPassed")  # it arms itself in PreFlChecksPassed
        return BoardState(status, float(power.vbat), int(power.state), ratios[:4], armed_now,  # type: ignore[arg-type]
                          self.auto_arm, flying, timed_out, state)  # fmt: skip

    def disarmed(self) -> None:
        """The platform was disarmed (a request, or a timeout): the next arming starts the preflight timeout."""
        self._phase = None

    def _rearm_state(self, now_ms: float) -> str | None:
        """A board that arms itself, after a timeout: its supervisor state now (REARM_STATES, a tick each);
        None once it is in ReadyToFly again (the re-arm is then forgotten)."""
        if self._rearm is None:
            return None
        since, states = self._rearm
        tick = max(0, int((now_ms - since) // SUPERVISOR_TICK_MS))
        if tick >= len(states):
            self._rearm = None
            return None
        return states[tick]

    def _supervise(self, now_ms: float, armed: bool, flying: bool) -> bool:
        if not armed:
            self._phase = None
            return False
        if self._rearm_state(now_ms) is not None:  # re-arming; once armed again, its timeout runs from now
            return False
        if self._phase is None:  # ReadyToFly: the preflight timeout runs from the arming
            self._phase, self._phase_ms = "ready", now_ms
        if flying:
            self._phase = "flying"
            return False
        if self._phase == "flying":  # Landed: the landed timeout runs from here
            self._phase, self._phase_ms = "landed", now_ms
        limit = PREFLIGHT_TIMEOUT_MS if self._phase == "ready" else LANDED_TIMEOUT_MS
        if now_ms - self._phase_ms > limit:
            if self.auto_arm:
                self._rearm = (now_ms, REARM_STATES[self._phase])
            self._phase = None
            return not self.auto_arm
        return False


@dataclass(frozen=True)
class BoardLogVar:
    group: str
    name: str
    ctype: str
    read: Callable[[BoardState], Number]

    @property
    def full_name(self) -> str:
        return f"{self.group}.{self.name}"


@dataclass(frozen=True)
class BoardParamVar:
    """A read-only firmware parameter (every one served here is)."""

    group: str
    name: str
    ctype: str
    value: Number
    flags: int = PARAM_CORE

    @property
    def full_name(self) -> str:
        return f"{self.group}.{self.name}"


# the deck group of a default 2a18fc29 build, in its TOC order; bcOA and bcCamLink are not PARAM_CORE
_DECKS = ("bcActiveMarker", "bcAI", "bcBuzzer", "bcFlow", "bcFlow2", "bcLedRing", "bcLighthouse4", "bcDWM1000",
          "bcLoco", "bcMultiranger", "bcOA", "bcUSD", "bcZRanger", "bcZRanger2", "bcColorLedBot", "bcColorLedTop",
          "bcCam", "bcCamLink")  # fmt: skip
BOARD_PARAMS: tuple[BoardParamVar, ...] = tuple(
    BoardParamVar("deck", d, "uint8_t", 0, 0 if d in ("bcOA", "bcCamLink") else PARAM_CORE) for d in _DECKS
)

BOARD_LOGS: tuple[BoardLogVar, ...] = (
    BoardLogVar("pm", "vbat", "float", lambda b: b.vbat),
    BoardLogVar("pm", "vbatMV", "uint16_t", lambda b: int(b.vbat * 1000)),
    BoardLogVar("pm", "state", "int8_t", lambda b: b.pm_state),
    BoardLogVar("pm", "batteryLevel", "uint8_t", lambda b: battery_level_percent(b.vbat)),
    *(BoardLogVar("motor", f"m{j + 1}", "uint16_t", (lambda b, j=j: b.motor_ratios[j])) for j in range(4)),
    BoardLogVar("stabilizer", "thrust", "float", lambda b: float(b.status.forces[2])),  # control.thrust = M3's force
    BoardLogVar("sys", "canfly", "uint8_t", lambda b: int(b.can_fly)),
    BoardLogVar("sys", "isFlying", "uint8_t", lambda b: int(b.is_flying)),
    BoardLogVar("sys", "isTumbled", "uint8_t", lambda b: 0),
    BoardLogVar("supervisor", "info", "uint16_t", lambda b: b.info),
)


def board_param_type(p: BoardParamVar) -> int:
    """The TOC's type byte of a board parameter: its C type, read-only, and its flags."""
    from .module_vars import PARAM_READ_ONLY, PARAM_TYPES

    return PARAM_TYPES[p.ctype] | PARAM_READ_ONLY | p.flags


def motor_ratios(commands: Sequence[float], locked: bool) -> tuple[int, int, int, int]:
    """What motorsSetRatio() gets in controlModeForce: each command u clipped to [0, 1] times 65535; 0 when stopped."""
    if locked:
        return (0, 0, 0, 0)
    return tuple(int(min(max(float(f), 0.0), 1.0) * UINT16_MAX) for f in commands[:4])  # type: ignore[return-value]
