/*
 * hmq_control.h: the H-ModQuad controller (Section "Control"), one law per
 * controllable-DOF count, tracking the F-frame's attitude.
 *
 * Position (eq. (fd)):  a_r = Kp e_r + Kv e_v + g e3 + rdd_d           (world)
 * Desired ^W R_F^d = [x_d y_d z_d]:
 *   4 DOF (eq. (direction4)): z_d = a_r/|a_r|, x_c = (cos yaw, sin yaw, 0),
 *          y_d = z_d x x_c / |.|, x_d = y_d x z_d
 *   5 DOF (eq. (direction5)): z_c = a_r/|a_r|, x_d = Rot(z, yaw) Rot(y, pitch) e1,
 *          y_d = z_c x x_d / |.|, z_d = x_d x y_d
 *   6 DOF: Rot(z, yaw) Rot(y, pitch) Rot(x, roll)
 * Attitude error on F, with R = ^W R_S ^S R_F:
 *   e_R = 1/2 (R_d^T R - R^T R_d)^vee,  e_w = w_F - R^T w_d    (F coordinates)
 *   where w_F = ^S R_F^T w is the gyro rate in F and w_d = (0, 0, yaw_rate)
 *   is the reference's rate in the world (pitch and roll references are
 *   held constant by the trajectories).
 *   a_R = -K_R e_R - K_w e_w (F coordinates, so the gains are per F axis),
 *   tau = I_S ^S R_F a_R + w x I_S w                           (S coordinates)
 * Wrench (what B^+ multiplies; see hmq_alloc.h):
 *   4 DOF  [f; tau],   f = M a_r . (R e3)                     (eq. (f4))
 *   5 DOF  [f_z; f_x; tau], f_z = M a_r . (R e3), f_x = M a_r . (R e1)
 *          (f_y = M a_r . (R e2) when the allocation uses the y_F row)
 *   6 DOF  [M ^W R_S^T a_r; tau]                               (eq. (u6))
 * M is the structure's mass, the paper's n m.
 *
 * Decisions where the paper is silent:
 *   - The envelope: a_r is bounded before it is used, its vertical part to
 *     [HMQ_MIN_LIFT, HMQ_MAX_LIFT] g and its horizontal part to
 *     tan(max_tilt) times the vertical one (direction kept). Far from the
 *     reference the PD law would otherwise command an inversion or an
 *     unbounded force; within the envelope the law is the paper's.
 *   - |a_r| < 1e-3 m/s^2 (commanded free fall): z_d/z_c = e3.
 *   - z_d parallel to x_c (4 DOF) or z_c parallel to x_d (5 DOF): the y axis
 *     comes from Rot(z, yaw) e2 instead.
 *   - The paper assumes feasible trajectories and clips. Here the module's
 *     forces come from the bounded allocation (hmq_alloc.h): the paper's
 *     pseudo-inverse whenever it is within every rotor's range, else the
 *     prioritised least-squares allocation within the ranges.
 *
 * Two entry points with the same law: hmq_control_structure() gives all 4n
 * rotor thrusts (N) of the pseudo-inverse, unbounded (the paper's equations),
 * hmq_control_module() one module's four, as the board's commands u in [0, 1]
 * for the firmware's force mode: the decentralized mixer. Its two stages:
 * each module allocates the whole structure's wrench within every rotor's
 * range [min_thrust, max_thrust] (= [T(idle), T(1)]; [0, max_thrust] without
 * a motor model), the same problem on every module from its own wrench, and
 * applies its own four; each thrust then becomes u through the rotor's motor
 * curve (hmq_motor_command: without a model u = thrust / max_thrust).
 */
#ifndef HMQ_CONTROL_H
#define HMQ_CONTROL_H

#include <stdint.h>

#include "hmq_config.h"
#include "hmq_math.h"
#include "hmq_traj.h"

struct hmq_gains {
  struct hmq_vec kp;     /* 1/s^2, position, world axes */
  struct hmq_vec kv;     /* 1/s, velocity, world axes */
  struct hmq_vec kR;     /* 1/s^2, attitude, F axes */
  struct hmq_vec kw;     /* 1/s, angular rate, F axes */
  /* 1/s^3, position integral, world axes: not in the paper, 0 by default (its PD law). The
   * controller here is stateless; the module runtime keeps the integral and feeds ki * integral
   * in as reference acceleration, so this law and hmq_control_*() are unchanged by it. */
  struct hmq_vec ki;
  /* 1/s^3, attitude integral, F axes: not in the paper either, 0 by default. The runtime integrates
   * e_R and feeds -kiR * integral in as the reference's angular acceleration (hmq_reference.alpha),
   * as the Crazyflie firmware's controller_lee.c adds -KI * integral(e_R) to its moment. It takes up
   * a steady torque the PD law otherwise answers with a steady attitude error: a centre of mass off
   * the configured one, a rotor's thrust or tilt error. */
  struct hmq_vec kiR;
  float max_tilt;        /* rad: the most a_r may lean from vertical (the envelope, above) */
};

#define HMQ_MIN_LIFT 0.3f /* g: the least vertical a_r */
#define HMQ_MAX_LIFT 2.0f /* g: the most vertical a_r */

/*
 * Gain ranges (hmq_gains_validate): kp (0, 400] 1/s^2, kv (0, 100] 1/s,
 * kR (0, 4000] 1/s^2, kw (0, 250] 1/s, ki [0, 100] 1/s^3, kiR [0, 2000] 1/s^3, max_tilt
 * [5, 80] deg, and on each axis ki < kp kv and kiR < kR kw (each integral loop's stability bound). Beyond them a loop outruns the 500 Hz step and the rotors' lag,
 * and products with the largest errors the estimate can hold (poses within
 * +-32.7 m) could overflow float32.
 */

/* the structure's state as the estimator gives it */
struct hmq_state {
  struct hmq_vec pos;    /* m, S's origin (COM) in the world */
  struct hmq_vec vel;    /* m/s, world */
  struct hmq_quat quat;  /* ^W q_S, (w, x, y, z) */
  struct hmq_vec omega;  /* rad/s, S's angular velocity in S */
};

struct hmq_control_out {
  uint8_t rows;                    /* = DOF */
  float wrench[HMQ_LA_MAX_ROWS];   /* the w of hmq_alloc.h */
  struct hmq_vec a_r;              /* m/s^2, world */
  struct hmq_mat33 R_des;          /* ^W R_F^d */
  struct hmq_vec e_R, e_w;         /* F coordinates */
  struct hmq_vec torque;           /* N m, S */
};

void hmq_gains_default(struct hmq_gains *g);
int hmq_gains_validate(const struct hmq_gains *g);

/* the attitude law's angular acceleration on F, a_R = alpha_ref - K_R e_R - K_w e_w: the controller's, and
 * the runtime's to judge a saturated step (inline: kept out of hmq_control_out, on the stabilizer's stack) */
static inline struct hmq_vec hmq_attitude_accel(const struct hmq_gains *g, struct hmq_vec alpha, struct hmq_vec e_R,
                                                struct hmq_vec e_w) {
  return hmq_vsub(alpha, hmq_vadd(hmq_veltmul(g->kR, e_R), hmq_veltmul(g->kw, e_w)));
}

/* the wrench the structure needs now; every module computes the same */
int hmq_control_wrench(const struct hmq_config *c, const struct hmq_gains *g, const struct hmq_state *x,
                       const struct hmq_reference *ref, struct hmq_control_out *out);

/* all rotor thrusts u (N, 4n of them, not clipped); out may be NULL */
int hmq_control_structure(const struct hmq_config *c, const struct hmq_gains *g, const struct hmq_state *x,
                          const struct hmq_reference *ref, struct hmq_control_out *out,
                          float u[HMQ_MAX_ROTORS]);

/*
 * One module's four board commands (M1..M4) in [0, 1] from the bounded
 * allocation, through each rotor's motor curve; work (required) holds the
 * failed rotors and the solver's state and gets every rotor's thrust (N);
 * saturated (may be NULL) gets bit j set when the pseudo-inverse left a range
 * and rotor j ends at a bound of its own; out may be NULL.
 */
int hmq_control_module(const struct hmq_config *c, const struct hmq_gains *g, const struct hmq_state *x,
                       const struct hmq_reference *ref, int module, struct hmq_alloc_work *work,
                       struct hmq_control_out *out, float forces[HMQ_ROTORS_PER_MODULE], uint8_t *saturated);

#endif /* HMQ_CONTROL_H */
