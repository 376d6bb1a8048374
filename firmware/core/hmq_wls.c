#include "hmq_wls.h"

#include <math.h>
#include <string.h>

#include "hmq_error.h"

/* a multiplier counts as wrong-signed beyond this fraction of the widest box side:
 * below it, freeing the variable would gain less than float32 resolves */
#define HMQ_WLS_MU_TOL 1e-5f

static void rank_one(float M[][HMQ_LA_MAX_ROWS], const float B[][HMQ_LA_MAX_COLS], int rows, int i, float sign) {
  for (int a = 0; a < rows; a++)
    for (int b = 0; b <= a; b++) M[a][b] += sign * B[a][i] * B[b][i];
}

/* M lambda = r by Cholesky of the lower triangle of M; a pivot below gamma / 2 can only be
 * rounding (M >= gamma I), so it is raised to gamma / 2 */
static void cholesky_solve(struct hmq_wls_work *w, int rows, float gamma) {
  for (int j = 0; j < rows; j++) {
    float d = w->M[j][j];
    for (int k = 0; k < j; k++) d -= w->L[j][k] * w->L[j][k];
    d = sqrtf(d > 0.5f * gamma ? d : 0.5f * gamma);
    w->L[j][j] = d;
    for (int i = j + 1; i < rows; i++) {
      float s = w->M[i][j];
      for (int k = 0; k < j; k++) s -= w->L[i][k] * w->L[j][k];
      w->L[i][j] = s / d;
    }
  }
  for (int i = 0; i < rows; i++) { /* L z = r */
    float s = w->r[i];
    for (int k = 0; k < i; k++) s -= w->L[i][k] * w->lambda[k];
    w->lambda[i] = s / w->L[i][i];
  }
  for (int i = rows - 1; i >= 0; i--) { /* L^T lambda = z */
    float s = w->lambda[i];
    for (int k = i + 1; k < rows; k++) s -= w->L[k][i] * w->lambda[k];
    w->lambda[i] = s / w->L[i][i];
  }
}

static float column_dot(const float B[][HMQ_LA_MAX_COLS], int rows, int i, const float *v) {
  float s = 0.0f;
  for (int a = 0; a < rows; a++) s += B[a][i] * v[a];
  return s;
}

int hmq_wls_solve(const float B[][HMQ_LA_MAX_COLS], int rows, int n, float gamma, const float *e, const float *lo,
                  const float *hi, int max_iter, float *x, uint8_t *side, struct hmq_wls_work *w,
                  struct hmq_wls_result *res) {
  if (!B || !e || !lo || !hi || !x || !side || !w || !res) return HMQ_ERR_NULL;
  if (rows < 1 || rows > HMQ_LA_MAX_ROWS || n < 1 || n > HMQ_LA_MAX_COLS || !(gamma > 0.0f) || max_iter < 1 ||
      max_iter > HMQ_WLS_MAX_ITER)
    return HMQ_ERR_ALLOCATION;
  if (!isfinite(gamma)) return HMQ_ERR_NONFINITE;
  float width = 0.0f;
  for (int i = 0; i < n; i++) {
    if (!isfinite(lo[i]) || !isfinite(hi[i])) return HMQ_ERR_NONFINITE;
    if (lo[i] > hi[i]) return HMQ_ERR_ALLOCATION;
    width = fmaxf(width, hi[i] - lo[i]);
  }
  for (int a = 0; a < rows; a++) {
    if (!isfinite(e[a])) return HMQ_ERR_NONFINITE;
    for (int i = 0; i < n; i++)
      if (!isfinite(B[a][i])) return HMQ_ERR_NONFINITE;
  }
  memset(res, 0, sizeof(*res));
  const float mu_tol = HMQ_WLS_MU_TOL * (width > 0.0f ? width : 1.0f);

  /* the start: held variables at their bound, free ones clamped into the box (NaN -> lo) */
  memset(w->M, 0, sizeof(w->M));
  for (int a = 0; a < rows; a++) w->M[a][a] = gamma;
  for (int i = 0; i < n; i++) {
    if (lo[i] == hi[i]) side[i] = HMQ_WLS_FIXED;
    else if (side[i] == HMQ_WLS_FIXED || side[i] > HMQ_WLS_FIXED) side[i] = HMQ_WLS_FREE;
    if (side[i] == HMQ_WLS_LOWER || side[i] == HMQ_WLS_FIXED) x[i] = lo[i];
    else if (side[i] == HMQ_WLS_UPPER) x[i] = hi[i];
    else {
      x[i] = x[i] >= lo[i] ? (x[i] <= hi[i] ? x[i] : hi[i]) : lo[i];
      rank_one(w->M, B, rows, i, 1.0f);
    }
  }

  /* r = B_A x_A - e, kept up to date as variables change sides (O(rows) each, not O(rows n)) */
  for (int a = 0; a < rows; a++) {
    float s = -e[a];
    for (int i = 0; i < n; i++)
      if (side[i] != HMQ_WLS_FREE) s += B[a][i] * x[i];
    w->r[a] = s;
  }
  /* A variable freed for a wrong-signed multiplier and then blocked at once (no step) on the bound it
   * left was freed for float32's rounding, not for the problem: in exact arithmetic a freed variable moves
   * into the box. It is not freed again until a step is taken; without this the two alternated until
   * max_iter (a 4 x 4 problem with gamma 1e-4 did, tests/test_wls.py). */
  uint32_t stuck = 0;
  int freed = -1;
  uint8_t freed_from = HMQ_WLS_FREE;
  for (int it = 0; it < max_iter; it++) {
    res->iterations = (uint8_t)(it + 1);
    cholesky_solve(w, rows, gamma);
    /* the free subproblem's solution, and how far towards it the box lets us go */
    float alpha = 1.0f;
    int block = -1;
    uint8_t block_side = HMQ_WLS_FREE;
    for (int i = 0; i < n; i++) {
      if (side[i] != HMQ_WLS_FREE) continue;
      float xs = -column_dot(B, rows, i, w->lambda);
      w->xs[i] = xs;
      float step = xs - x[i];
      if (xs < lo[i] && step < 0.0f) {
        float a = (lo[i] - x[i]) / step;
        if (a < alpha) alpha = a, block = i, block_side = HMQ_WLS_LOWER;
      } else if (xs > hi[i] && step > 0.0f) {
        float a = (hi[i] - x[i]) / step;
        if (a < alpha) alpha = a, block = i, block_side = HMQ_WLS_UPPER;
      }
    }
    if (block >= 0) {
      alpha = alpha > 0.0f ? alpha : 0.0f;
      if (alpha > 0.0f) stuck = 0;
      else if (block == freed && block_side == freed_from) stuck |= 1u << block;
      freed = -1;
      for (int i = 0; i < n; i++)
        if (side[i] == HMQ_WLS_FREE) x[i] += alpha * (w->xs[i] - x[i]);
      x[block] = block_side == HMQ_WLS_LOWER ? lo[block] : hi[block];
      side[block] = block_side;
      rank_one(w->M, B, rows, block, -1.0f);
      for (int a = 0; a < rows; a++) w->r[a] += B[a][block] * x[block];
      continue;
    }
    /* a full step after freeing a variable is a step too (x moved); the re-solve after a block is not */
    if (freed >= 0) stuck = 0;
    freed = -1;
    for (int i = 0; i < n; i++)
      if (side[i] == HMQ_WLS_FREE) x[i] = w->xs[i] < lo[i] ? lo[i] : (w->xs[i] > hi[i] ? hi[i] : w->xs[i]);
    /* optimal for this active set: free the held variable whose multiplier is most wrong */
    int worst = -1;
    float worst_mu = mu_tol;
    for (int i = 0; i < n; i++) {
      if ((side[i] != HMQ_WLS_LOWER && side[i] != HMQ_WLS_UPPER) || ((stuck >> i) & 1u)) continue;
      float mu = column_dot(B, rows, i, w->lambda) + x[i];
      float wrong = side[i] == HMQ_WLS_LOWER ? -mu : mu;
      if (wrong > worst_mu) worst_mu = wrong, worst = i;
    }
    if (worst < 0) {
      res->converged = true;
      break;
    }
    freed = worst;
    freed_from = side[worst];
    side[worst] = HMQ_WLS_FREE;
    rank_one(w->M, B, rows, worst, 1.0f);
    for (int a = 0; a < rows; a++) w->r[a] -= B[a][worst] * x[worst];
  }
  for (int a = 0; a < rows; a++) {
    float s = -e[a];
    for (int i = 0; i < n; i++) s += B[a][i] * x[i];
    res->residual[a] = s;
  }
  return HMQ_OK;
}
