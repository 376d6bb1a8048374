/*
 * hmq_fframe.h: the F-frame (the paper's Definition "F-frame", Section
 * "Control"), from the SVD of the force rows A_f of the design matrix.
 *
 *   z_F: the left singular vector of A_f with the largest singular value,
 *        signed so that z_F . (A_f 1) > 0 (towards the mean thrust); when z_F
 *        is perpendicular to the mean thrust (|cos| < 1e-3), towards e3, then e1.
 *   x_F: rank(A_f) > 1: the direction of largest thrust in the plane normal
 *        to z_F, i.e. the second left singular vector, signed so x_F . e1 > 0
 *        (then e2, e3 when that is zero).
 *        rank(A_f) = 1: S rotated by the rotors' common rotation, taken from
 *        the first rotor that thrusts along +z_F: ^S R_F = ^S R_Mi ^Mi R_j.
 *   y_F = z_F x x_F, ^S R_F = [x_F y_F z_F].
 *
 * Ties (singular values within HMQ_TIE_TOL * sigma_max of each other) leave a
 * subspace of equally good axes; we pick the one closest to S's own axis:
 * z_F closest to e3, x_F closest to e1. Symmetric structures (the paper's 5-
 * and 6-DOF examples) so get F = S, as the paper states.
 */
#ifndef HMQ_FFRAME_H
#define HMQ_FFRAME_H

#include "hmq_linalg.h"
#include "hmq_math.h"
#include "hmq_structure.h"

#define HMQ_TIE_TOL 1e-4f

struct hmq_fframe {
  float sigma[3];        /* singular values of A_f, descending */
  uint8_t rank_force;    /* rank(A_f) with HMQ_RANK_TOL */
  struct hmq_mat33 R_SF; /* ^S R_F */
};

int hmq_fframe_compute(const struct hmq_structure_spec *spec, const struct hmq_structure *s,
                       struct hmq_fframe *out);

#endif /* HMQ_FFRAME_H */
