/*
 * hmq_alloc.h: control allocation, computed once per configuration (never in
 * the control step). Each DOF count has its own allocation matrix B and
 * wrench vector w, with u = B^+ w the least-squares rotor thrusts (N):
 *
 *   4 DOF  B = A4 = [v4f^T; A_tau]          w = [f; tau]              (eq. (u4))
 *          v4f = A_f^T z_F: each rotor's thrust along z_F. For the
 *          rank(A_f) = 1 structures the paper considers, its entries are
 *          exactly +-1, the paper's v4f; for others it is the projection.
 *   5 DOF  B = A5 = [z_F^T A_f; x_F^T A_f; A_tau]  w = [f_z; f_x; tau]  (eq. (u5))
 *          If that is not full row rank, the paper's fallback: the y_F row
 *          replaces the x_F row (axis5 = HMQ_AXIS5_Y) and w = [f_z; f_y; tau].
 *   6 DOF  B = A                            w = [f (in S); tau]       (eq. (u6))
 *
 * tau is in S. Each module's rotors are rows 4i..4i+3 of B^+.
 */
#ifndef HMQ_ALLOC_H
#define HMQ_ALLOC_H

#include <stdbool.h>
#include <stdint.h>

#include "hmq_linalg.h"
#include "hmq_math.h"
#include "hmq_structure.h"

#define HMQ_GRAVITY 9.81f /* m/s^2 */

enum hmq_axis5 { HMQ_AXIS5_X = 0, HMQ_AXIS5_Y = 1 };

struct hmq_alloc {
  uint8_t dof;   /* 4, 5 or 6: also the number of rows of B */
  uint8_t axis5; /* 5 DOF: the F axis of the second force row */
  float B[HMQ_LA_MAX_ROWS][HMQ_LA_MAX_COLS];
  float pinv[HMQ_LA_MAX_COLS][HMQ_LA_MAX_ROWS]; /* B^+, n_rotors x dof */
};

/* build B and B^+ for the given DOF (4, 5 or 6) */
int hmq_alloc_build(const struct hmq_structure *s, struct hmq_mat33 R_SF, int dof, struct hmq_alloc *out);

/* u = B^+ w for rotors [first, first + count) */
void hmq_alloc_apply(const struct hmq_alloc *a, const float w[HMQ_LA_MAX_ROWS], int first, int count,
                     float *u);

struct hmq_hover {
  bool feasible;             /* every rotor within [0, max_thrust] */
  float max_rotor_fraction;  /* max over rotors of u / max_thrust */
  float min_rotor_fraction;  /* min over rotors of u / max_thrust (< 0: a rotor must push) */
  float u[HMQ_MAX_ROTORS];   /* N, hover thrusts with z_F vertical */
};

/* hover with z_F along gravity's opposite, at rest */
void hmq_alloc_hover(const struct hmq_structure *s, struct hmq_mat33 R_SF, const struct hmq_alloc *a,
                     struct hmq_hover *out);

#endif /* HMQ_ALLOC_H */
