/*
 * hmq_actuator.h: a module's board between its command and its rotors, as the
 * simulator models it (host code, never on a board). sim/actuators.py is the
 * Python twin the tests hold it to; host/boards.py has the boards' figures.
 *
 * Each 1 ms (the firmware's stabilizer rate), per rotor, from the module's
 * command u (crazyflie-firmware 2a18fc29):
 *   1. controlModeForce: u clipped to [0, 1], int32 value = u * 65535
 *      (float product, truncated);
 *   2. CF2 only, batteryCompensation(): the value read as thrust
 *      value / 65535 * THRUST_MAX (N); 0 below THRUST_MIN; else the firmware's
 *      cubic motor-voltage fit inverted and divided by the battery voltage
 *      low-passed with b = 0.01 per tick from 4.2 V at boot; * 65535;
 *   3. powerDistributionCap(): the excess of the highest motor over 65535
 *      taken off all four, then each raised to the idle thrust while armed
 *      (powerDist.idleThrust; 0 on a CF2, which has no arming);
 *   4. the motor: a Bolt's ESC throttle is ratio / 65535 and its thrust the
 *      true curve at that throttle times (V / v_ref)^k (V the battery's
 *      terminal voltage); a CF2's 8-bit PWM duty is (ratio >> 8) / 256 and
 *      its thrust the cubic fit at duty * V.
 *   The ideal board (no board named): thrust = the true curve at u, exactly,
 *   no battery, no idle, no steps: today's simulator when the curve is linear.
 * Not modelled: the ESC's own resolution (DSHOT's 2000 steps), motor heating,
 * the nRF's battery-voltage sampling (the terminal voltage is read each tick).
 *
 * The battery: open-circuit voltage from the state of charge (the firmware's
 * LiPoTypicalChargeCurve, 4.20 V per cell at 100 %, linear between), an
 * internal resistance, and a draw of avionics_a plus, per rotor, the
 * electrical power power_per_thrust * T^1.5 (momentum theory over an
 * efficiency); the terminal voltage solves V = OCV - R (avionics + P / V).
 * pm.state as pm_stm32f4.c: low power (3) once the voltage has stayed at or
 * below low_voltage for 5 s, else battery (0).
 */
#ifndef HMQ_ACTUATOR_H
#define HMQ_ACTUATOR_H

#include <stdbool.h>
#include <stdint.h>

#define HMQ_BOARD_IDEAL 0
#define HMQ_BOARD_BOLT 1
#define HMQ_BOARD_CF2 2

#define HMQ_PM_BATTERY 0
#define HMQ_PM_LOW_POWER 3

struct hmq_battery {
  bool enabled;          /* else an ideal supply at v_ref */
  uint8_t cells;
  uint8_t pm_state;      /* pm.state: HMQ_PM_BATTERY or HMQ_PM_LOW_POWER */
  double capacity_c;     /* C (mAh * 3.6) */
  double charge;         /* state of charge, 0..1 */
  double r_ohm;          /* internal resistance of the pack */
  double avionics_a;     /* the board's own draw, A */
  double v_ref;          /* V: the ideal supply, and a Bolt curve's reference voltage */
  double low_voltage;    /* V: pm's DEFAULT_BAT_LOW_VOLTAGE */
  double voltage;        /* V at the terminals (pm.vbat) */
  double current;        /* A drawn */
  uint64_t above_low_us; /* host time the voltage was last above low_voltage */
};

struct hmq_actuator {
  uint8_t board;               /* HMQ_BOARD_* */
  uint16_t idle_thrust;        /* of 65535: powerDist.idleThrust while armed (Bolt) */
  double cfg_curve[4][3];      /* N at u: what the module was configured with (the log's commanded thrust) */
  double true_curve[4][3];     /* N at the ESC throttle (Bolt) or at u (ideal), at v_ref */
  double voltage_exponent;     /* Bolt: thrust at one throttle scales as (V / v_ref)^k */
  double power_per_thrust;     /* W per N^1.5, per rotor */
  float thrust_max, thrust_min, vmotor2thrust[4]; /* CF2: platform_defaults_cf2.h */
  float supply_filtered;       /* CF2: stabilizer.c's low-passed battery voltage */
  struct hmq_battery battery;
  uint16_t ratio[4];           /* the motors' last 16-bit ratios (after the cap) */
};

/* fill the state a board starts with (the battery full to charge, the filter at 4.2 V) */
void hmq_actuator_reset(struct hmq_actuator *a, double charge, uint64_t now_us);

/*
 * One tick: the rotors' target thrusts (N) for the module's commands u.
 * running: the supervisor lets the motors run (else every ratio is 0);
 * armed: the platform is armed (the idle thrust applies).
 */
void hmq_actuator_targets(struct hmq_actuator *a, const float u[4], bool running, bool armed, double target_n[4]);

/*
 * One tick with the motors set directly, as motorsSetRatio() sets them (the firmware's propeller test,
 * sim/csrc/hmq_health.h): the rotors' target thrusts (N) for these 16-bit ratios, with no battery
 * compensation, no cap and no idle thrust (the supervisor and power distribution do not run).
 */
void hmq_actuator_ratios(struct hmq_actuator *a, const uint16_t ratio[4], double target_n[4]);

/* the battery over dt seconds with the rotors at thrust_n (N): charge, voltage, current, pm.state */
void hmq_battery_step(struct hmq_actuator *a, const double thrust_n[4], double dt, uint64_t now_us);

/* the firmware's motorsCompensateBatteryVoltage() (CF2): the 16-bit ratio, may exceed 65535 */
float hmq_cf2_compensate(const struct hmq_actuator *a, float ithrust, float supply_voltage);

/* a LiPo cell's open-circuit voltage at a state of charge 0..1 */
double hmq_lipo_cell_voltage(double charge);

#endif /* HMQ_ACTUATOR_H */
