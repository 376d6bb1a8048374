/*
 * hmq_vibration.h: the rotors' vibration at each module's accelerometer, as
 * the Crazyflie firmware hands it to the controller. Host code only (the
 * simulator's sensors); the numpy twin is sim/vibration.py.
 *
 * Each rotor's once-per-revolution imbalance shakes its own module's board
 * (the docking joints between modules are taken to damp the others'): an
 * acceleration of peak amplitude_m_s2 x (T / T_max), rotating in the rotor's
 * disk plane at the shaft rate f = rotor_hz x sqrt(T / T_max) (thrust and the
 * imbalance force both grow with the square of the speed). The board samples
 * it at 1 kHz and the firmware low-passes each axis with a 2nd-order 30 Hz
 * Butterworth before the controller reads it (sensors_bmi088_bmp3xx.c,
 * firmware 2a18fc29: lpf2pInit(&accLpf[i], 1000, ACCEL_LPF_CUTOFF_FREQ = 30)).
 * out[] is that filtered vibration, added to what the accelerometer reads.
 * The filter acts on the vibration only: the lag it gives the rest of the
 * signal is not modelled (docs/simulator.md). The firmware in the loop takes
 * it unfiltered: there the firmware's own driver filters (sitl_sensors.c, at
 * 30 Hz in flight and 500 Hz in its propeller test, as sensors_bmi088_bmp3xx.c).
 * raw[] keeps it unfiltered for the bridge's own emulation of that test
 * (hmq_health.h), whose 500 Hz at 1 kHz passes every frequency.
 */
#ifndef HMQ_VIBRATION_H
#define HMQ_VIBRATION_H

#include <stdbool.h>

#include "hmq_structure.h"

#define HMQ_BOARD_ACCEL_LPF_HZ 30.0 /* the firmware's accelerometer low-pass in flight */

/* a 2nd-order low-pass in direct form II: y = b0 d0 + b1 d1 + b2 d2, d0 = x - a1 d1 - a2 d2 */
struct hmq_lpf2 {
  double b0, b1, b2, a1, a2;
};

struct hmq_vibration {
  double amplitude_m_s2;               /* peak, one rotor at full thrust at its own board, unfiltered; 0: off */
  double rotor_hz;                     /* shaft rate at full thrust */
  double disk[HMQ_MAX_ROTORS][2][3];   /* each rotor's disk plane in its module's frame: cos and sin directions,
                                          in the rotor's sense of rotation */
  double phase[HMQ_MAX_ROTORS];        /* rad, each rotor's imbalance */
  struct hmq_lpf2 lpf;                 /* the board's low-pass at the sample rate */
  double delay[HMQ_MAX_MODULES][3][2]; /* the filter's state, per module and axis */
  double out[HMQ_MAX_MODULES][3];      /* m/s^2, module frame: the filtered vibration the controller reads */
  double raw[HMQ_MAX_MODULES][3];      /* m/s^2, module frame: as the accelerometer feels it, unfiltered */
};

/* the Butterworth low-pass at cutoff_hz for samples at sample_hz (bilinear, prewarped: the firmware's design) */
struct hmq_lpf2 hmq_lpf2_butterworth(double sample_hz, double cutoff_hz);

/* one sample, dt seconds after the last: advance each rotor's phase at its thrust (N), update out[] (through
 * the board's low-pass when filtered, else as the accelerometer feels it) */
void hmq_vibration_sample(struct hmq_vibration *v, int n_rotors, const double *thrust, const double *max_thrust,
                          double dt, bool filtered);

#endif /* HMQ_VIBRATION_H */
