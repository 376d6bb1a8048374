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

/* row r of Tw: P N T, with T taking rows [first, first + 3) from S axes into F axes */
static void rotate_rows(float T[][HMQ_LA_MAX_ROWS], int first, struct hmq_mat33 R_SF) {
  for (int k = 0; k < 3; k++)
    for (int l = 0; l < 3; l++) T[first + k][first + l] = R_SF.m[l][k];
}

/* Bw = P N T B and Tw = P N T (hmq_alloc.h) */
static void weigh(const struct hmq_structure *s, struct hmq_mat33 R_SF, struct hmq_alloc *a) {
  int dof = a->dof, t0 = dof - 3;
  memset(a->Tw, 0, sizeof(a->Tw));
  for (int r = 0; r < t0; r++) a->Tw[r][r] = 1.0f;
  if (dof == 6) rotate_rows(a->Tw, 0, R_SF);
  rotate_rows(a->Tw, t0, R_SF);
  for (int r = 0; r < dof; r++) {
    a->weight[r] = HMQ_ALLOC_W_FIRST;
    if (r == dof - 1) a->weight[r] = HMQ_ALLOC_W_YAW;
    else if (dof == 5 && r == 1) a->weight[r] = HMQ_ALLOC_W_FORCE;
    else if (dof == 6 && r < 2) a->weight[r] = HMQ_ALLOC_W_FORCE;
  }
  for (int r = 0; r < dof; r++) {
    float norm2 = 0.0f;
    for (int c = 0; c < s->n_rotors; c++) {
      float v = 0.0f;
      for (int k = 0; k < dof; k++) v += a->Tw[r][k] * a->B[k][c];
      a->Bw[r][c] = v;
      norm2 += v * v;
    }
    /* B has full row rank, so no row of T B is zero */
    a->row_norm[r] = sqrtf(norm2);
    float scale = a->weight[r] / a->row_norm[r];
    for (int c = 0; c < s->n_rotors; c++) a->Bw[r][c] *= scale;
    for (int k = 0; k < dof; k++) a->Tw[r][k] *= scale;
  }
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
  else weigh(s, R_SF, a);
  return err;
}

void hmq_alloc_apply(const struct hmq_alloc *a, const float w[HMQ_LA_MAX_ROWS], int first, int count, float *u) {
  /* every row of B^+ summed over all HMQ_LA_MAX_ROWS columns, a fixed count the compiler unrolls: w is
   * copied with zeros beyond dof (u may also be w), and B^+'s columns beyond dof are zero (hmq_alloc_build),
   * so the terms added are those of the dof-long sum, in the same order, then +0s, which change no sum
   * that starts from +0 */
  float wr[HMQ_LA_MAX_ROWS] = {0.0f};
  for (int r = 0; r < a->dof; r++) wr[r] = w[r];
  for (int k = 0; k < count; k++) {
    const float *row = a->pinv[first + k];
    float acc = 0.0f;
    for (int r = 0; r < HMQ_LA_MAX_ROWS; r++) acc += row[r] * wr[r];
    u[k] = acc;
  }
}

void hmq_alloc_work_init(struct hmq_alloc_work *work) {
  memset(work, 0, sizeof(*work));
  work->max_iter = HMQ_WLS_MAX_ITER;
}

int hmq_alloc_bounded(const struct hmq_alloc *a, const struct hmq_structure *s, const float w[HMQ_LA_MAX_ROWS],
                      struct hmq_alloc_work *work) {
  int n = s->n_rotors, dof = a->dof;
  for (int r = 0; r < dof; r++)
    if (!isfinite(w[r])) {
      memset(work->u, 0, sizeof(work->u));
      work->warm = false;
      return HMQ_ERR_NONFINITE;
    }
  hmq_alloc_apply(a, w, 0, n, work->up);
  bool in_range = true;
  for (int c = 0; c < n; c++) {
    bool dead = (work->failed >> c) & 1u;
    work->lo[c] = dead ? 0.0f : s->min_thrust[c];
    work->hi[c] = dead ? 0.0f : s->max_thrust[c];
    in_range = in_range && work->up[c] >= work->lo[c] && work->up[c] <= work->hi[c];
  }
  work->iterations = 0;
  work->shortfall = 0.0f;
  work->converged = true;
  work->bounded = !in_range;
  if (in_range) { /* the paper's law */
    memcpy(work->u, work->up, (size_t)n * sizeof(float));
    work->warm = false;
    return HMQ_OK;
  }
  /* x = u - u_p, warm-started from the last solution: its active set, and its free rotors' thrusts */
  for (int c = 0; c < n; c++) {
    /* cold: the rotors the pseudo-inverse puts out of range start at the bound they left by (the
     * clipped pseudo-inverse, as wls_alloc starts), which saves an iteration for each that stays */
    if (!work->warm)
      work->side[c] = work->up[c] < work->lo[c] ? HMQ_WLS_LOWER : (work->up[c] > work->hi[c] ? HMQ_WLS_UPPER : HMQ_WLS_FREE);
    work->x[c] = (work->warm ? work->u[c] : work->up[c]) - work->up[c];
    work->lo[c] -= work->up[c];
    work->hi[c] -= work->up[c];
  }
  static const float zero[HMQ_LA_MAX_ROWS] = {0.0f};
  /* cannot fail: sizes, gamma and the bounds were checked when a was built, w above */
  hmq_wls_solve(a->Bw, dof, n, HMQ_ALLOC_GAMMA, zero, work->lo, work->hi, work->max_iter, work->x, work->side,
                &work->wls, &work->res);
  for (int c = 0; c < n; c++) { /* back to thrusts: lo and hi are the rotors' ranges again */
    work->lo[c] += work->up[c];
    work->hi[c] += work->up[c];
    work->u[c] = hmq_clampf(work->up[c] + work->x[c], work->lo[c], work->hi[c]); /* the sum may round past */
  }
  for (int r = 0; r < dof; r++) work->shortfall = fmaxf(work->shortfall, fabsf(work->res.residual[r]) / a->weight[r]);
  work->iterations = work->res.iterations;
  work->converged = work->res.converged;
  work->warm = true;
  return HMQ_OK;
}

void hmq_alloc_hover_wrench(const struct hmq_structure *s, struct hmq_mat33 R_SF, const struct hmq_alloc *a,
                            float w[HMQ_LA_MAX_ROWS]) {
  float weight = s->mass * HMQ_GRAVITY;
  memset(w, 0, HMQ_LA_MAX_ROWS * sizeof(float));
  if (a->dof == 6) {
    struct hmq_vec f = hmq_vscl(weight, hmq_mcolumn(R_SF, 2)); /* along z_F, in S */
    w[0] = f.x;
    w[1] = f.y;
    w[2] = f.z;
  } else {
    w[0] = weight; /* f (4 DOF) or f_z (5 DOF); the second force row of 5 DOF stays 0 */
  }
}

static void fractions(const struct hmq_structure *s, const float *u, float *lo, float *hi) {
  *hi = -1e30f;
  *lo = 1e30f;
  for (int c = 0; c < s->n_rotors; c++) {
    float frac = u[c] / s->max_thrust[c];
    *hi = fmaxf(*hi, frac);
    *lo = fminf(*lo, frac);
  }
}

/* re-solve the last bounded problem (work's sides and x) with the small gamma; the largest row
 * miss in rotor newtons */
static float resolve_unbiased(const struct hmq_alloc *a, const struct hmq_structure *s, struct hmq_alloc_work *work) {
  int n = s->n_rotors;
  for (int c = 0; c < n; c++) {
    work->lo[c] -= work->up[c];
    work->hi[c] -= work->up[c];
  }
  static const float zero[HMQ_LA_MAX_ROWS] = {0.0f};
  hmq_wls_solve(a->Bw, a->dof, n, HMQ_HOVER_CHECK_GAMMA, zero, work->lo, work->hi, HMQ_WLS_MAX_ITER, work->x,
                work->side, &work->wls, &work->res);
  float miss = 0.0f;
  for (int c = 0; c < n; c++) {
    work->lo[c] += work->up[c];
    work->hi[c] += work->up[c];
  }
  for (int r = 0; r < a->dof; r++) miss = fmaxf(miss, fabsf(work->res.residual[r]) / a->weight[r]);
  return miss;
}

bool hmq_alloc_reach(const struct hmq_alloc *a, const struct hmq_structure *s, const float w[HMQ_LA_MAX_ROWS],
                     float scale, struct hmq_alloc_work *work, float miss[HMQ_LA_MAX_ROWS]) {
  for (int r = 0; r < HMQ_LA_MAX_ROWS; r++) miss[r] = 0.0f;
  if (hmq_alloc_bounded(a, s, w, work) != HMQ_OK) return false;
  if (!work->bounded) return true;
  float worst = resolve_unbiased(a, s, work);
  /* rotor newtons -> the row's own units */
  for (int r = 0; r < a->dof; r++) miss[r] = work->res.residual[r] / a->weight[r] * a->row_norm[r];
  return worst <= HMQ_HOVER_TOL * scale;
}

float hmq_alloc_margin(const struct hmq_alloc *a, const struct hmq_structure *s, const float w[HMQ_LA_MAX_ROWS],
                       int row, float sign, struct hmq_alloc_work *work) {
  if (row < 0 || row >= a->dof) return 0.0f;
  /* the step along F's row in the controller's rows: Tw^-1 scales it back; since Tw = P N T with T
   * orthogonal and P N diagonal, e_row in F axes is T^T e_row (N P)^-1 ... i.e. column row of T^T */
  float dir[HMQ_LA_MAX_ROWS] = {0.0f}, trial[HMQ_LA_MAX_ROWS], miss[HMQ_LA_MAX_ROWS];
  float scale = a->row_norm[row] / a->weight[row]; /* Tw[row] = weight / row_norm * T[row] */
  for (int k = 0; k < a->dof; k++) dir[k] = sign * a->Tw[row][k] * scale;
  float range = 0.0f; /* the most the row could ever change: every rotor across its range */
  for (int c = 0; c < s->n_rotors; c++)
    range += fabsf(a->Bw[row][c]) * scale * (s->max_thrust[c] - s->min_thrust[c]);
  float ok = 0.0f, bad = range + 1e-6f;
  float tol = 1e-3f * range;
  for (int it = 0; it < 40 && bad - ok > tol; it++) {
    float t = 0.5f * (ok + bad);
    for (int k = 0; k < a->dof; k++) trial[k] = w[k] + t * dir[k];
    if (hmq_alloc_reach(a, s, trial, 1.0f, work, miss)) ok = t;
    else bad = t;
  }
  return ok;
}

void hmq_alloc_hover(const struct hmq_structure *s, struct hmq_mat33 R_SF, const struct hmq_alloc *a,
                     struct hmq_alloc_work *work, struct hmq_hover *out) {
  float w[HMQ_LA_MAX_ROWS];
  hmq_alloc_hover_wrench(s, R_SF, a, w);
  memset(out, 0, sizeof(*out));
  hmq_alloc_work_init(work);
  hmq_alloc_bounded(a, s, w, work);
  memcpy(out->u, work->u, sizeof(out->u));
  fractions(s, work->up, &out->pinv_min_fraction, &out->pinv_max_fraction);
  fractions(s, work->u, &out->min_rotor_fraction, &out->max_rotor_fraction);
  out->bounded = work->bounded;
  out->shortfall = work->shortfall;
  out->feasible = true;
  if (!work->bounded) return;
  /* Is the hover wrench within reach? gamma's bias (up to about gamma / w^2 of the correction on an
   * axis of weight w) blurs the answer, so ask again with a far smaller gamma, warm-started from the
   * solution: the residual is then what the rotors really cannot give (float32's price of a small
   * gamma, its amplified rounding, only matters when that residual is large anyway). */
  float miss = resolve_unbiased(a, s, work);
  /* the hover thrust in rotor newtons, as the shortfall counts it: z_F's row of Tw w over its weight */
  int z = a->dof == 6 ? 2 : 0;
  float thrust = 0.0f;
  for (int k = 0; k < a->dof; k++) thrust += a->Tw[z][k] * w[k];
  thrust = fabsf(thrust) / a->weight[z];
  out->feasible = miss <= HMQ_HOVER_TOL * thrust;
}
