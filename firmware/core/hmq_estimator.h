/*
 * hmq_estimator.h: the structure's pose and velocity on one module, from its
 * own gyro and accelerometer (at the control rate) and motion-capture poses
 * stamped in structure time.
 *
 *   predict (every control step): the gyro, rotated from the module frame into
 *     S by the module's yaw, integrates the attitude; the accelerometer's
 *     specific force, rotated into the world, minus gravity integrates
 *     velocity and position. No assumption that thrust is along body z: the
 *     specific force is measured, whatever the rotors' tilts.
 *   correct (each mocap pose): the pose was taken at t_meas, in the past. The
 *     module keeps a short history of its predictions; the innovation is the
 *     pose minus the prediction *at t_meas*, and the correction is applied to
 *     the present state and to the history after t_meas (so the next pose is
 *     not corrected twice). This compensates the mocap's latency.
 *   The correction is a third-order complementary filter on position,
 *   velocity and the accelerometer's bias (in the world frame; gains
 *   L1 = 3 w, L2 = 3 w^2, L3 = w^3, a triple pole at w = 2 pi 2 Hz, scaled by
 *   the time between poses) and, on attitude, a proportional correction
 *   (10 1/s) with an integral one that estimates the gyro's bias (2 1/s^2),
 *   as Mahony's filter does. Without the bias states a 0.05 m/s^2 accelerometer
 *   bias alone left a few millimetres of steady position error.
 *
 * Poses are gated: one whose innovation exceeds HMQ_EST_GATE_M or
 * HMQ_EST_GATE_RAD (a glitch, a mislabelled marker, a jump after a gap) is not
 * used and counted in mocap_gated. HMQ_EST_REACQUIRE consecutive gated poses
 * that agree with each other (each within the gate of the one before) are
 * taken as the truth instead: the estimate restarts from the newest of them,
 * with the velocity they show, at most HMQ_EST_MAX_SPEED (poses microseconds
 * apart would otherwise show any speed at all) (mocap_reacquired). A velocity correction is
 * bounded by HMQ_EST_MAX_DV per pose, and the first pose after a gap of
 * HMQ_EST_GAP_US or more corrects the position only: the prediction's drift
 * over the gap is not a velocity.
 *
 * The accelerometer sits on the module, not at the COM: rotational terms
 * (w x (w x r), dw/dt x r) are small at the rates a structure flies and the
 * mocap correction absorbs them.
 */
#ifndef HMQ_ESTIMATOR_H
#define HMQ_ESTIMATOR_H

#include <stdbool.h>
#include <stdint.h>

#include "hmq_math.h"

#define HMQ_EST_HISTORY 64 /* control steps kept: 128 ms at 500 Hz, the longest mocap latency we compensate */

struct hmq_est_gains {
  float pos_l1;    /* 1/s */
  float pos_l2;    /* 1/s^2 */
  float pos_l3;    /* 1/s^3: accelerometer bias */
  float att;       /* 1/s */
  float gyro_bias; /* 1/s^2 */
  bool use_accel;  /* integrate the accelerometer (else constant velocity between poses) */
};

#define HMQ_EST_GATE_M 0.05f    /* m: position innovation beyond which a pose is gated */
#define HMQ_EST_GATE_RAD 0.26f  /* rad (15 deg): attitude innovation beyond which a pose is gated */
#define HMQ_EST_REACQUIRE 5     /* consecutive consistent gated poses that restart the estimate */
#define HMQ_EST_MAX_DV 0.1f     /* m/s: the most one pose may change the velocity */
#define HMQ_EST_GAP_US 50000u   /* a pose this long after the previous one corrects the position only */
#define HMQ_EST_MAX_SPEED 10.0f /* m/s: a re-acquisition's velocity at most this (HMQ_TRAJ_MAX_SPEED: no reference is faster) */

#define HMQ_EST_MAX_ACCEL_BIAS 1.0f /* m/s^2: the estimates are clamped to what a MEMS part can be off */
#define HMQ_EST_MAX_GYRO_BIAS 0.2f  /* rad/s */

struct hmq_est_entry {
  uint64_t t_us;
  struct hmq_vec pos;
  struct hmq_quat q;
};

struct hmq_estimator {
  bool initialized;
  struct hmq_est_gains gains;
  struct hmq_mat33 R_SM;   /* module frame -> S: the module's yaw in the structure */
  uint64_t t_us;           /* structure time of the state */
  struct hmq_vec pos, vel; /* world */
  struct hmq_quat q;       /* ^W q_S */
  struct hmq_vec omega;    /* rad/s, S, bias removed */
  struct hmq_vec accel_bias; /* m/s^2, world: subtracted from the rotated specific force */
  struct hmq_vec gyro_bias;  /* rad/s, S */
  struct hmq_est_entry hist[HMQ_EST_HISTORY];
  uint8_t hist_head, hist_count;
  uint64_t last_mocap_us;  /* structure time of the newest pose used */
  uint32_t mocap_used, mocap_rejected;
  uint32_t mocap_gated, mocap_reacquired;
  /* the run of consecutive gated poses that agree with each other */
  uint8_t run;
  uint64_t run_first_us, run_last_us;
  struct hmq_vec run_first_pos, run_last_pos;
  struct hmq_quat run_last_q;
};

void hmq_est_gains_default(struct hmq_est_gains *g);
void hmq_est_init(struct hmq_estimator *e, float module_yaw, const struct hmq_est_gains *g);

/* one control step at structure time t_us; gyro rad/s and specific force m/s^2, both in the module frame */
void hmq_est_predict(struct hmq_estimator *e, uint64_t t_us, struct hmq_vec gyro, struct hmq_vec accel);

/*
 * A pose of S (world position m, ^W q_S) taken at structure time t_meas_us.
 * Refused (HMQ_ERR_...) when not finite, older than the history or than the
 * previous pose, from the future by more than 5 ms, or gated (HMQ_ERR_GATED;
 * HMQ_OK when it completes a re-acquisition).
 */
int hmq_est_mocap(struct hmq_estimator *e, uint64_t t_meas_us, struct hmq_vec pos, struct hmq_quat q);

#endif /* HMQ_ESTIMATOR_H */
