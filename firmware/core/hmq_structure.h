/*
 * hmq_structure.h: the structure model. Modules, their rotors, and what
 * follows from them: mass, centre of mass, inertia and the design matrix A.
 *
 * Frames and conventions (the paper's, with the Crazyflie's motor layout)
 *   - Module frame M_i: x forward, y left, z up, origin at the module's
 *     centre of mass (the cuboid's centre).
 *   - Module positions (x, y) and yaws are given in the first module's frame;
 *     the first module sits at (0, 0) with yaw 0. S is parallel to M_1 with its
 *     origin at the structure's centre of mass.
 *   - Rotors M1..M4 as the Crazyflie's motors: M1 front-right (+d, -d),
 *     M2 rear-right (-d, -d), M3 rear-left (-d, +d), M4 front-left (+d, +d),
 *     all at z = 0 in the module frame. M1 and M3 spin counter-clockwise seen
 *     from above, M2 and M4 clockwise.
 *   - Rotor j's thrust axis in M_i: Rot(y, pitch_j) Rot(x, roll_j) e3 (eq. (ori)).
 *   - Drag torque of rotor j: kappa_j (km/kf) f_j axis_j with kappa = -1 for the
 *     counter-clockwise rotors (M1, M3) and +1 for the clockwise ones (M2, M4):
 *     a rotor's reaction torque opposes its spin. This is the paper's (-1)^j
 *     of eq. (Atd0); its (-1)^(j+1) in the torque definition is the same
 *     pattern with the opposite spin assignment, and we follow the motors.
 *   - A is 6 x 4n, column 4i+j for module i rotor j, rows [f; tau] in S, in
 *     N per N of rotor thrust (force rows) and N m per N (torque rows).
 */
#ifndef HMQ_STRUCTURE_H
#define HMQ_STRUCTURE_H

#include <stdbool.h>
#include <stdint.h>

#include "hmq_linalg.h"
#include "hmq_math.h"
#include "hmq_motor.h"

#define HMQ_MAX_MODULES 8
#define HMQ_ROTORS_PER_MODULE 4
#define HMQ_MAX_ROTORS (HMQ_MAX_MODULES * HMQ_ROTORS_PER_MODULE)

/* footprints may touch; they overlap when they interpenetrate by more than this (m) */
#define HMQ_DOCK_TOL 1e-3f
/* physical bounds a module's parameters must keep (hmq_structure_build refuses the rest) */
#define HMQ_MODULE_MAX_MASS 10.0f       /* kg */
#define HMQ_MODULE_MAX_SIZE 2.0f        /* m, each extent and the rotor offset */
#define HMQ_ROTOR_MAX_THRUST 50.0f      /* N */
#define HMQ_ROTOR_MAX_DRAG_RATIO 0.1f   /* m */
#define HMQ_MODULE_MAX_INERTIA 10.0f    /* kg m^2, each diagonal entry */

/* a module is balanced when its torque at u = 1 is below this (N m per N of thrust) */
#define HMQ_BALANCE_TOL 1e-4f
/* a motor model's T(1) and the module's max_thrust agree within this, relative (float32 round-off of a sum) */
#define HMQ_MOTOR_MAX_TOL 1e-5f

#if HMQ_MAX_ROTORS > HMQ_LA_MAX_COLS
#error "HMQ_MAX_ROTORS exceeds the linear algebra capacity"
#endif

struct hmq_tilt {
  float roll, pitch; /* rad, alpha_j and beta_j of eq. (ori) */
};

struct hmq_module_params {
  float mass;                        /* kg */
  float size[3];                     /* m, cuboid extents along module x, y, z */
  float rotor_offset;                /* m, rotors at (+-d, +-d, 0) */
  float max_thrust[HMQ_ROTORS_PER_MODULE]; /* N, per rotor, M1..M4 */
  float km_over_kf;                  /* m, drag torque per thrust */
  bool has_inertia;                  /* else a solid cuboid */
  struct hmq_mat33 inertia;          /* kg m^2, about the module's COM, in M_i */
  /* else every rotor is linear, T(u) = max_thrust u, idle 0; with a model each
   * rotor's max_thrust must be its curve's T(1) (within HMQ_MOTOR_MAX_TOL) */
  bool has_motor;
  struct hmq_motor motor[HMQ_ROTORS_PER_MODULE]; /* M1..M4 */
};

struct hmq_module_spec {
  float x, y;                              /* m, centre in the first module's frame */
  float yaw;                               /* rad, M_i relative to M_1 */
  struct hmq_tilt tilt[HMQ_ROTORS_PER_MODULE]; /* M1..M4 */
  struct hmq_module_params params;
};

struct hmq_structure_spec {
  uint8_t n_modules;
  struct hmq_module_spec modules[HMQ_MAX_MODULES];
};

struct hmq_structure {
  uint8_t n_modules, n_rotors;
  float mass;                              /* kg */
  struct hmq_vec com;                      /* m, in the first module's frame */
  struct hmq_mat33 inertia;                /* kg m^2, about the COM, in S */
  struct hmq_vec rotor_pos[HMQ_MAX_ROTORS];  /* m, in S */
  struct hmq_vec rotor_axis[HMQ_MAX_ROTORS]; /* unit thrust direction, in S */
  float rotor_kappa[HMQ_MAX_ROTORS];       /* drag torque sign, -1 or +1 */
  float max_thrust[HMQ_MAX_ROTORS];        /* N */
  float min_thrust[HMQ_MAX_ROTORS];        /* N, T(idle): an armed rotor never gives less */
  float km_over_kf[HMQ_MAX_ROTORS];        /* m */
  float A[HMQ_LA_MAX_ROWS][HMQ_LA_MAX_COLS]; /* design matrix, columns 0..n_rotors-1 */
  struct hmq_motor motor[HMQ_MAX_ROTORS];  /* each rotor's curve: the mixer's last stage (hmq_motor.h) */
};

/* the Crazyflie's drag torque sign of rotor j (0-based, M1..M4) */
static inline float hmq_rotor_kappa(int j) { return (j % 2 == 0) ? -1.0f : 1.0f; }

/* rotor j's position in its module frame (0-based, M1..M4) */
static inline struct hmq_vec hmq_rotor_offset(int j, float d) {
  static const float sx[HMQ_ROTORS_PER_MODULE] = {1.0f, -1.0f, -1.0f, 1.0f};
  static const float sy[HMQ_ROTORS_PER_MODULE] = {-1.0f, -1.0f, 1.0f, 1.0f};
  return hmq_mkvec(sx[j] * d, sy[j] * d, 0.0f);
}

/* a rotor's thrust axis in its module frame, eq. (ori) */
static inline struct hmq_vec hmq_tilt_axis(struct hmq_tilt t) {
  float ca = hmq_cosf(t.roll), sa = hmq_sinf(t.roll), cb = hmq_cosf(t.pitch), sb = hmq_sinf(t.pitch);
  return hmq_mkvec(ca * sb, -sa, ca * cb);
}

/* a module's parameters as the paper's experiments use them */
void hmq_module_params_default(struct hmq_module_params *p);

/*
 * Validate a spec and build the model. bad_module (may be NULL) receives the
 * index of the offending module, or -1. On error *out is zeroed.
 */
int hmq_structure_build(const struct hmq_structure_spec *spec, struct hmq_structure *out,
                        int *bad_module);

/* ---- module design, Problem 1 ---- */

struct hmq_balance {
  bool balanced;          /* total torque at u = 1 below HMQ_BALANCE_TOL */
  struct hmq_vec torque;  /* N m per N: total torque with every rotor at 1 N (eqs. (Atf0) + (Atd0)) */
  struct hmq_vec torque_thrust; /* eq. (Atf0) residual: sum p_j x axis_j */
  struct hmq_vec torque_drag;   /* eq. (Atd0) residual: sum kappa_j axis_j */
  struct hmq_vec force;   /* N per N: sum of axes, = lambda R* e3 (eq. (F)) */
};

/* balance of one module in its own frame */
int hmq_module_balance(const struct hmq_module_spec *m, struct hmq_balance *out);

/*
 * R-module design: the common tilt whose thrust axis is the unit vector
 * direction (in the module frame), i.e. Rot(y, pitch) Rot(x, roll) e3 = direction.
 * Requires direction.z >= 0 (angles within [-90, 90] deg).
 */
int hmq_rmodule_tilt(struct hmq_vec direction, struct hmq_tilt *out);

#endif /* HMQ_STRUCTURE_H */
