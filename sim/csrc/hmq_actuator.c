#include "hmq_actuator.h"

#include <math.h>
#include <string.h>

#define RATIO_MAX 65535
#define LOW_DURATION_US 5000000u /* DEFAULT_BAT_LOW_DURATION_TO_TRIGGER_SEC */

/* pm_stm32f4.c's LiPoTypicalChargeCurve (0 %, 10 %, ... 90 %) and a full cell at 100 % */
static const double lipo_curve[11] = {3.00, 3.78, 3.83, 3.87, 3.89, 3.92, 3.96, 4.00, 4.04, 4.10, 4.20};

double hmq_lipo_cell_voltage(double charge) {
  if (!(charge > 0.0)) return lipo_curve[0];
  if (charge >= 1.0) return lipo_curve[10];
  double x = charge * 10.0;
  int k = (int)x;
  return lipo_curve[k] + (x - k) * (lipo_curve[k + 1] - lipo_curve[k]);
}

static double curve_at(const double c[3], double u) { return c[0] + u * (c[1] + u * c[2]); }

static void motor_thrusts(const struct hmq_actuator *a, double target_n[4]);

void hmq_actuator_reset(struct hmq_actuator *a, double charge, uint64_t now_us) {
  struct hmq_battery *b = &a->battery;
  b->charge = charge;
  b->voltage = b->enabled ? b->cells * hmq_lipo_cell_voltage(charge) : b->v_ref;
  b->current = 0.0;
  b->above_low_us = now_us;
  b->pm_state = HMQ_PM_BATTERY;
  a->supply_filtered = 4.2f; /* stabilizer.c: static float supplyVoltage = 4.2 */
  memset(a->ratio, 0, sizeof(a->ratio));
}

float hmq_cf2_compensate(const struct hmq_actuator *a, float ithrust, float supply_voltage) {
  /* motors.c, motorsCompensateBatteryVoltage(), in the firmware's float arithmetic */
  const float k0 = a->vmotor2thrust[0], k1 = a->vmotor2thrust[1], k2 = a->vmotor2thrust[2], k3 = a->vmotor2thrust[3];
  if (supply_voltage < 2.0f) return 0.0f;
  float thrust = (ithrust / 65535.0f) * a->thrust_max;
  if (thrust < a->thrust_min) return 0.0f;
  const float p = -k2 / (3.0f * k3);
  float q = p * p * p + (k2 * k1 - 3.0f * k3 * (k0 - thrust)) / (6.0f * k3 * k3);
  const float r = k1 / (3.0f * k3);
  float rp = r - p * p;
  float qrp = sqrtf(q * q + rp * rp * rp);
  float motor_voltage = cbrtf(q + qrp) + cbrtf(q - qrp) + p;
  float ratio = motor_voltage / supply_voltage;
  return 65535.0f * ratio;
}

/* powerDistributionCap(): take the excess of the highest off all four, then at least idle */
static void cap(const int32_t value[4], uint32_t idle, uint16_t ratio[4]) {
  int32_t highest = 0;
  for (int j = 0; j < 4; j++)
    if (value[j] > highest) highest = value[j];
  int32_t reduction = highest > RATIO_MAX ? highest - RATIO_MAX : 0;
  for (int j = 0; j < 4; j++) {
    float v = (float)(value[j] - reduction);
    ratio[j] = (uint16_t)(v < (float)idle ? (float)idle : v);
  }
}

void hmq_actuator_targets(struct hmq_actuator *a, const float u[4], bool running, bool armed, double target_n[4]) {
  if (a->board == HMQ_BOARD_IDEAL) {
    for (int j = 0; j < 4; j++) {
      double uj = running ? (double)u[j] : 0.0;
      uj = uj < 0.0 ? 0.0 : (uj > 1.0 ? 1.0 : uj);
      target_n[j] = curve_at(a->true_curve[j], uj);
    }
    return;
  }
  struct hmq_battery *b = &a->battery;
  if (!running) { /* the supervisor stops the motors: motorsStop(), and no compensation runs */
    memset(a->ratio, 0, sizeof(a->ratio));
    for (int j = 0; j < 4; j++) target_n[j] = 0.0;
    return;
  }
  if (a->board == HMQ_BOARD_CF2) /* stabilizer.c's batteryCompensation(): b = 0.01 each 1 kHz tick */
    a->supply_filtered = a->supply_filtered + 0.01f * ((float)b->voltage - a->supply_filtered);
  int32_t value[4];
  for (int j = 0; j < 4; j++) {
    float f = u[j] < 0.0f ? 0.0f : (u[j] > 1.0f ? 1.0f : u[j]); /* powerDistributionForce() */
    value[j] = (int32_t)(f * 65535.0f);
    if (a->board == HMQ_BOARD_CF2) value[j] = (int32_t)hmq_cf2_compensate(a, (float)value[j], a->supply_filtered);
  }
  cap(value, armed ? a->idle_thrust : 0u, a->ratio);
  motor_thrusts(a, target_n);
}

void hmq_actuator_ratios(struct hmq_actuator *a, const uint16_t ratio[4], double target_n[4]) {
  memcpy(a->ratio, ratio, sizeof(a->ratio));
  if (a->board == HMQ_BOARD_IDEAL) { /* the ideal board's motor: the true curve at ratio / 65535 */
    for (int j = 0; j < 4; j++) target_n[j] = curve_at(a->true_curve[j], (double)ratio[j] / RATIO_MAX);
    return;
  }
  motor_thrusts(a, target_n);
}

/* the motors at a->ratio: each rotor's thrust (N) at the battery's voltage now */
static void motor_thrusts(const struct hmq_actuator *a, double target_n[4]) {
  const struct hmq_battery *b = &a->battery;
  for (int j = 0; j < 4; j++) {
    double t;
    if (a->board == HMQ_BOARD_CF2) { /* 8-bit PWM: motorsConv16ToBits(), duty over a period of 256 */
      double vm = (double)(a->ratio[j] >> 8) / 256.0 * b->voltage;
      const float *k = a->vmotor2thrust;
      t = (double)k[0] + vm * ((double)k[1] + vm * ((double)k[2] + vm * (double)k[3]));
    } else { /* the Bolt's ESC: throttle = ratio / 65535, thrust falls with the battery */
      double throttle = (double)a->ratio[j] / RATIO_MAX;
      t = curve_at(a->true_curve[j], throttle) * pow(b->voltage / b->v_ref, a->voltage_exponent);
    }
    target_n[j] = t > 0.0 ? t : 0.0;
  }
}

void hmq_battery_step(struct hmq_actuator *a, const double thrust_n[4], double dt, uint64_t now_us) {
  struct hmq_battery *b = &a->battery;
  if (a->board == HMQ_BOARD_IDEAL || !b->enabled) {
    b->voltage = b->v_ref;
    b->current = 0.0;
  } else {
    double power = 0.0;
    for (int j = 0; j < 4; j++) power += a->power_per_thrust * pow(thrust_n[j] > 0.0 ? thrust_n[j] : 0.0, 1.5);
    /* V = ocv - R (i_avionics + P / V)  <=>  V^2 - (ocv - R i_av) V + R P = 0: the larger root */
    double ocv = b->cells * hmq_lipo_cell_voltage(b->charge), head = ocv - b->r_ohm * b->avionics_a;
    double disc = head * head - 4.0 * b->r_ohm * power;
    b->voltage = disc > 0.0 ? 0.5 * (head + sqrt(disc)) : 0.5 * head; /* beyond it: the pack's most power */
    b->current = b->avionics_a + power / b->voltage;
    b->charge -= b->current * dt / b->capacity_c;
    if (b->charge < 0.0) b->charge = 0.0;
  }
  if (b->voltage > b->low_voltage) b->above_low_us = now_us;
  b->pm_state = now_us - b->above_low_us > LOW_DURATION_US ? HMQ_PM_LOW_POWER : HMQ_PM_BATTERY;
}
