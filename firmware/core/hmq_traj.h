/*
 * hmq_traj.h: parametric trajectories evaluated on board, with analytic first
 * and second derivatives. Position, velocity and acceleration are continuous
 * for t >= 0 (and at rest at t = 0 when ramp > 0, or always for hover and
 * rectangle), so a structure hovering at the start pose can follow them.
 *
 *   hover      (x, y, z)
 *   circle     centre (x, y, z), radius, period; starts at centre + (radius, 0, 0)
 *   helix      centre (x, y), radius, period (one turn in xy), z oscillating
 *              between z_min and z_max with period_z, starting at z_min
 *   goto       from (x0, y0, z0) to (x, y, z) in `period` seconds, a minimum-jerk
 *              move (quintic time scaling), then holding there: a take-off or a
 *              transfer between two hovers
 *   rectangle  centre (x, y, z), length along world x, width along world y,
 *              period per loop; starts at the (-x, -y) corner, counter-clockwise.
 *              Each side is a minimum-jerk move (quintic time scaling) lasting
 *              (period / 4) (1 + corner); consecutive sides overlap by that
 *              excess, which rounds the corners (corner = 0: sharp corners with a
 *              stop at each, corner = 1: the most rounded).
 *
 * The circle's and helix's phases and the yaw rate run on ramped time
 * rho(t): rho' rises from 0 to 1 over `ramp` seconds along the quintic
 * smoothstep, so the motion starts from rest with continuous acceleration;
 * after the ramp rho(t) = t - ramp / 2.
 *
 * Attitude references are for the F-frame: yaw (+ yaw_rate), pitch (5 and 6
 * DOF), roll (6 DOF), desired ^W R_F = Rot(z, yaw) Rot(y, pitch) Rot(x, roll)
 * (see hmq_control.h for how each DOF uses them). The `attitude` mask says
 * which of pitch and roll the user set: a structure refuses a reference it
 * cannot track (hmq_traj_validate).
 */
#ifndef HMQ_TRAJ_H
#define HMQ_TRAJ_H

#include <stdint.h>

#include "hmq_math.h"

enum hmq_traj_kind {
  HMQ_TRAJ_HOVER = 0,
  HMQ_TRAJ_CIRCLE = 1,
  HMQ_TRAJ_HELIX = 2,
  HMQ_TRAJ_RECTANGLE = 3,
  HMQ_TRAJ_GOTO = 4,
};
#define HMQ_TRAJ_KINDS 5

enum hmq_attitude_mask { HMQ_ATT_PITCH = 1, HMQ_ATT_ROLL = 2 };

struct hmq_traj {
  uint8_t kind;
  uint8_t attitude;          /* hmq_attitude_mask bits */
  float x, y, z;             /* m */
  float x0, y0, z0;          /* m: goto's start */
  float radius;              /* m: circle, helix */
  float period;              /* s: circle, helix (xy turn), rectangle (loop) */
  float z_min, z_max;        /* m: helix */
  float period_z;            /* s: helix */
  float length, width;       /* m: rectangle, along world x and y */
  float corner;              /* rectangle corner rounding, 0..1 */
  float ramp;                /* s, >= 0 */
  float yaw, yaw_rate;       /* rad, rad/s */
  float pitch, roll;         /* rad */
};

struct hmq_reference {
  struct hmq_vec pos, vel, acc; /* m, m/s, m/s^2, world */
  float yaw, yaw_rate;          /* rad, rad/s */
  float pitch, roll;            /* rad */
  struct hmq_vec alpha;         /* rad/s^2, F axes: added to the attitude law's angular acceleration;
                                 * 0 from a trajectory, the attitude integral's -kiR * integral in flight */
};

/* a trajectory with every field set to its default (hover at the origin, ramp 2 s, corner 0.5) */
void hmq_traj_default(struct hmq_traj *t, uint8_t kind);

/*
 * Physical bounds on what a reference may ask (hmq_traj_validate): positions
 * within +-HMQ_TRAJ_MAX_POS (what a pose packet can carry), periods and ramps
 * within [HMQ_TRAJ_MIN_PERIOD, HMQ_TRAJ_MAX_PERIOD], |yaw_rate| up to
 * HMQ_TRAJ_MAX_YAW_RATE, and the peak speed and acceleration of the motion
 * (computed from the closed forms: the quintic's peaks 1.875 and 5.774 per
 * unit of distance and time, a circle's r w and r (w^2 + 1.875 w / ramp))
 * within HMQ_TRAJ_MAX_SPEED and HMQ_TRAJ_MAX_ACCEL. Whether a structure can
 * follow it is another question (the allocation's margins): these bounds
 * refuse what no structure could, and what would overflow float32.
 */
#define HMQ_TRAJ_MAX_POS 30.0f         /* m */
#define HMQ_TRAJ_MIN_PERIOD 0.1f       /* s */
#define HMQ_TRAJ_MAX_PERIOD 3600.0f    /* s */
#define HMQ_TRAJ_MAX_YAW_RATE 6.2832f  /* rad/s: one turn a second */
#define HMQ_TRAJ_MAX_YAW 1000.0f       /* rad: a yaw this large is a corrupted field */
#define HMQ_TRAJ_MAX_SPEED 10.0f       /* m/s */
#define HMQ_TRAJ_MAX_ACCEL 20.0f       /* m/s^2: about 2 g */

/*
 * Check parameters (finite, within the bounds above) and, when dof is 4..6,
 * that the attitude references fit it: pitch needs 5 DOF, roll 6. dof = 0
 * skips that check.
 */
int hmq_traj_validate(const struct hmq_traj *t, int dof);

/* reference at trajectory time t (s); t < 0 gives the start pose at rest */
void hmq_traj_eval(const struct hmq_traj *t, float time, struct hmq_reference *out);

#endif /* HMQ_TRAJ_H */
