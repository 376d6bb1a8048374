"""The boards a module can be: what their firmware does between the module's command and the motors.

Read from bitcraze/crazyflie-firmware 2a18fc29 (``power_distribution_quadrotor.c``, ``motors.c``,
``stabilizer.c``, ``pm_stm32f4.c``, ``platform_defaults_cf2.h``, ``platform_defaults_bolt.h``,
``Kconfig``). The module's command u in [0, 1] goes out as ``u * 65535`` (controlModeForce, clipped
to [0, 1]); then:

- **Bolt** (brushless, ``CONFIG_MOTORS_REQUIRE_ARMING``): no battery compensation: the value is the
  ESC throttle, raised to ``powerDist.idleThrust`` (default 7000) while armed. Thrust is the
  motor's own curve and falls with the battery voltage. 2S LiPo (pm low 6.4 V, critical 6.0 V).
- **CF2** (brushed, ``CONFIG_ENABLE_THRUST_BAT_COMPENSATED``, on by default): the value is read as
  thrust ``u * THRUST_MAX`` newtons; below ``THRUST_MIN`` the motor gets 0; above, the firmware
  inverts its cubic motor-voltage fit and divides by the (low-passed) battery voltage. So thrust is
  linear in u above THRUST_MIN, and right only if the module's max_thrust is THRUST_MAX. No idle
  (no arming). 1S LiPo (pm low 3.2 V, critical 3.0 V), 8-bit PWM.

The battery figures (capacity, internal resistance, electrical power per thrust) are this project's
choices for the simulator, stated in docs/actuators.md; the firmware does not know them.
"""

from __future__ import annotations

from dataclasses import dataclass

UINT16_MAX = 65535
IDLE_THRUST_DEFAULT = 7000  # CONFIG_MOTORS_DEFAULT_IDLE_THRUST where arming is required (Kconfig)
BAT_LOW_DURATION_S = 5.0  # DEFAULT_BAT_LOW_DURATION_TO_TRIGGER_SEC
PM_BATTERY, PM_LOW_POWER = 0, 3  # pm.state: 0 battery, 1 charging, 2 charged, 3 low power, 4 shutdown


@dataclass(frozen=True)
class Board:
    name: str
    brushless: bool  # an ESC takes the command as throttle
    requires_arming: bool  # CONFIG_MOTORS_REQUIRE_ARMING: idle thrust while armed
    idle_thrust: int  # powerDist.idleThrust default (of 65535)
    cells: int  # LiPo cells in series
    low_voltage: float  # V, DEFAULT_BAT_LOW_VOLTAGE: below it for 5 s, pm.state = low power
    critical_voltage: float  # V, DEFAULT_BAT_CRITICAL_LOW_VOLTAGE
    # battery compensation (CF2 only): THRUST_MAX, THRUST_MIN (N per motor) and VMOTOR2THRUST0..3
    thrust_max: float | None = None
    thrust_min: float | None = None
    vmotor2thrust: tuple[float, float, float, float] | None = None
    # the simulator's battery and power draw (not the firmware's)
    capacity_mah: float = 450.0
    resistance_ohm: float = 0.12  # the pack's internal resistance, wiring included
    avionics_a: float = 0.15  # the board's own draw, A
    power_per_thrust: float = 41.0  # W per N^1.5 and rotor: P = T^1.5 / (eta sqrt(2 rho A_disk))
    pwm_bits: int = 16  # what reaches the motor: the brushed CF2 drives 8-bit PWM (motors.h)

    @property
    def compensated(self) -> bool:
        return self.vmotor2thrust is not None

    @property
    def default_idle(self) -> float:
        """The motor block's idle when the file gives none: the board's idle, or THRUST_MIN / THRUST_MAX."""
        if self.compensated:
            assert self.thrust_min is not None and self.thrust_max is not None
            return self.thrust_min / self.thrust_max
        return self.idle_thrust / UINT16_MAX if self.requires_arming else 0.0

    @property
    def reference_voltage(self) -> float:
        """V: the loaded pack voltage a Bolt's thrust curve is taken to be measured at (3.8 V per cell)."""
        return 3.8 * self.cells


BOARDS: dict[str, Board] = {
    "bolt": Board("bolt", brushless=True, requires_arming=True, idle_thrust=IDLE_THRUST_DEFAULT, cells=2,
                  low_voltage=6.4, critical_voltage=6.0),
    # CONFIG_CRAZYFLIE_21_PLUS, the firmware's default CF2 set-up (2.1+ propellers)
    "cf2": Board("cf2", brushless=False, requires_arming=False, idle_thrust=0, cells=1, low_voltage=3.2,
                 critical_voltage=3.0, thrust_max=0.12, thrust_min=0.012817578393224994,
                 vmotor2thrust=(-0.02476537915958403, 0.06523793527519485, -0.026792504967750107, 0.006776789303971145),
                 capacity_mah=250.0, resistance_ohm=0.15, avionics_a=0.10, power_per_thrust=106.0, pwm_bits=8),
    # CONFIG_CRAZYFLIE_THRUST_UPGRADE_KIT
    "cf2-upgrade": Board("cf2-upgrade", brushless=False, requires_arming=False, idle_thrust=0, cells=1,
                         low_voltage=3.2, critical_voltage=3.0, thrust_max=0.18, thrust_min=0.01922636758983749,
                         vmotor2thrust=(0.006728127583707208, 0.01011557616217668, 0.010263198062061085, 0.0028358638322392503),
                         capacity_mah=350.0, resistance_ohm=0.12, avionics_a=0.10, power_per_thrust=90.0, pwm_bits=8),
    # CONFIG_CRAZYFLIE_LEGACY_PROPELLERS
    "cf2-legacy": Board("cf2-legacy", brushless=False, requires_arming=False, idle_thrust=0, cells=1,
                        low_voltage=3.2, critical_voltage=3.0, thrust_max=0.12, thrust_min=0.012817578393224994,
                        vmotor2thrust=(-0.014830744918356092, 0.04724465241828281, -0.01847364358025878, 0.005960923942142),
                        capacity_mah=250.0, resistance_ohm=0.15, avionics_a=0.10, power_per_thrust=106.0, pwm_bits=8),
}  # fmt: skip


def board(name: str) -> Board:
    try:
        return BOARDS[name]
    except KeyError:
        raise ValueError(f"unknown board {name!r}; known: {', '.join(BOARDS)}") from None
