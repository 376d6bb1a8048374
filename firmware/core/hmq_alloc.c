#include "hmq_alloc.h"

#include <string.h>

#include "hmq_error.h"

/* row r of B = d^T A_f */
static void set_force_row(float B[][HMQ_LA_MAX_COLS], int r, const struct hmq_structure *s, struct hmq_vec d) {
  for (int c = 0; c < s->n_rotors; c++) B[r][c] = hmq_vdot(d, s->rotor_axis[c]);
}

static void set_torque_rows(float B[][HMQ_LA_MAX_COLS], int first, const struct hmq_structure *s) {
  for (int k = 0; k < 3; k++)
    for (int c = 0; c < s->n_rotors; c++) B[first + k][c] = s->A[3 + k][c];
}

/* fill B^+; fails unless B has full row rank */
static int finish(const struct hmq_structure *s, struct hmq_alloc *a) {
  struct hmq_svd svd;
  int err = hmq_svd(a->B, a->dof, s->n_rotors, &svd);
  if (err) return err;
  if (hmq_svd_rank(&svd, HMQ_RANK_TOL) != a->dof) return HMQ_ERR_ALLOCATION;
  hmq_svd_pinv(&svd, HMQ_RANK_TOL, a->pinv);
  return HMQ_OK;
}

int hmq_alloc_build(const struct hmq_structure *s, struct hmq_mat33 R_SF, int dof, struct hmq_alloc *out) {
  if (!s || !out) return HMQ_ERR_NULL;
  if (dof < 4 || dof > 6) return HMQ_ERR_RANK;
  struct hmq_alloc *a = out;
  memset(a, 0, sizeof(*a));
  a->dof = (uint8_t)dof;
  struct hmq_vec xF = hmq_mcolumn(R_SF, 0), yF = hmq_mcolumn(R_SF, 1), zF = hmq_mcolumn(R_SF, 2);
  int err;
  if (dof == 4) {
    set_force_row(a->B, 0, s, zF);
    set_torque_rows(a->B, 1, s);
    err = finish(s, a);
  } else if (dof == 5) {
    set_force_row(a->B, 0, s, zF);
    set_force_row(a->B, 1, s, xF);
    set_torque_rows(a->B, 2, s);
    a->axis5 = HMQ_AXIS5_X;
    err = finish(s, a);
    if (err == HMQ_ERR_ALLOCATION) { /* all rotors in F's yz-plane: use the y_F row */
      set_force_row(a->B, 1, s, yF);
      a->axis5 = HMQ_AXIS5_Y;
      err = finish(s, a);
    }
  } else {
    for (int r = 0; r < 6; r++)
      for (int c = 0; c < s->n_rotors; c++) a->B[r][c] = s->A[r][c];
    err = finish(s, a);
  }
  if (err) memset(a, 0, sizeof(*a));
  return err;
}

void hmq_alloc_apply(const struct hmq_alloc *a, const float w[HMQ_LA_MAX_ROWS], int first, int count, float *u) {
  for (int k = 0; k < count; k++) {
    const float *row = a->pinv[first + k];
    float acc = 0.0f;
    for (int r = 0; r < a->dof; r++) acc += row[r] * w[r];
    u[k] = acc;
  }
}

void hmq_alloc_hover(const struct hmq_structure *s, struct hmq_mat33 R_SF, const struct hmq_alloc *a,
                     struct hmq_hover *out) {
  float w[HMQ_LA_MAX_ROWS] = {0.0f};
  float weight = s->mass * HMQ_GRAVITY;
  if (a->dof == 6) {
    struct hmq_vec f = hmq_vscl(weight, hmq_mcolumn(R_SF, 2)); /* along z_F, in S */
    w[0] = f.x;
    w[1] = f.y;
    w[2] = f.z;
  } else {
    w[0] = weight; /* f (4 DOF) or f_z (5 DOF); the second force row of 5 DOF stays 0 */
  }
  memset(out, 0, sizeof(*out));
  hmq_alloc_apply(a, w, 0, s->n_rotors, out->u);
  out->max_rotor_fraction = -1e30f;
  out->min_rotor_fraction = 1e30f;
  for (int c = 0; c < s->n_rotors; c++) {
    float frac = out->u[c] / s->max_thrust[c];
    out->max_rotor_fraction = fmaxf(out->max_rotor_fraction, frac);
    out->min_rotor_fraction = fminf(out->min_rotor_fraction, frac);
  }
  /* a rotor may be asked for a hair below zero by round-off */
  out->feasible = out->min_rotor_fraction >= -1e-5f && out->max_rotor_fraction <= 1.0f;
}
