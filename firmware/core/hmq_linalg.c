#include "hmq_linalg.h"

#include <math.h>
#include <string.h>

#include "hmq_error.h"

/* below this relative correlation two columns count as orthogonal */
#define HMQ_JACOBI_EPS 2e-7f

/* rotate columns p and q of the n x k array x by (c, s) */
static void rotate_columns(float x[][HMQ_LA_MAX_ROWS], int n, int p, int q, float c, float s) {
  for (int r = 0; r < n; r++) {
    float xp = x[r][p], xq = x[r][q];
    x[r][p] = c * xp - s * xq;
    x[r][q] = s * xp + c * xq;
  }
}

static void swap_columns(float x[][HMQ_LA_MAX_ROWS], int n, int p, int q) {
  for (int r = 0; r < n; r++) {
    float t = x[r][p];
    x[r][p] = x[r][q];
    x[r][q] = t;
  }
}

/* one Jacobi sweep over all column pairs; returns whether any pair was rotated */
static int jacobi_sweep(struct hmq_svd *s) {
  int k = s->rows, n = s->cols, rotated = 0;
  for (int p = 0; p < k - 1; p++) {
    for (int q = p + 1; q < k; q++) {
      float alpha = 0.0f, beta = 0.0f, gamma = 0.0f;
      for (int r = 0; r < n; r++) {
        alpha += s->w[r][p] * s->w[r][p];
        beta += s->w[r][q] * s->w[r][q];
        gamma += s->w[r][p] * s->w[r][q];
      }
      if (!(fabsf(gamma) > HMQ_JACOBI_EPS * sqrtf(alpha * beta))) continue;
      /* the rotation that zeroes the (p, q) entry of M^T M */
      float zeta = (beta - alpha) / (2.0f * gamma);
      float t = copysignf(1.0f, zeta) / (fabsf(zeta) + sqrtf(1.0f + zeta * zeta));
      float c = 1.0f / sqrtf(1.0f + t * t);
      float sn = c * t;
      rotate_columns(s->w, n, p, q, c, sn);
      rotate_columns(s->u, k, p, q, c, sn);
      rotated = 1;
    }
  }
  return rotated;
}

int hmq_svd(const float a[][HMQ_LA_MAX_COLS], int rows, int cols, struct hmq_svd *out) {
  if (!a || !out) return HMQ_ERR_NULL;
  if (rows < 1 || cols < 1 || rows > HMQ_LA_MAX_ROWS || cols > HMQ_LA_MAX_COLS)
    return HMQ_ERR_ALLOCATION;
  for (int i = 0; i < rows; i++)
    for (int j = 0; j < cols; j++)
      if (!isfinite(a[i][j])) return HMQ_ERR_NONFINITE;

  struct hmq_svd *s = out;
  memset(s, 0, sizeof(*s));
  s->rows = (uint8_t)rows;
  s->cols = (uint8_t)cols;
  for (int j = 0; j < cols; j++)
    for (int i = 0; i < rows; i++) s->w[j][i] = a[i][j]; /* M = A^T */
  for (int i = 0; i < rows; i++) s->u[i][i] = 1.0f;

  for (int sweep = 0; sweep < HMQ_SVD_MAX_SWEEPS; sweep++)
    if (!jacobi_sweep(s)) break;

  for (int i = 0; i < rows; i++) {
    float n2 = 0.0f;
    for (int j = 0; j < cols; j++) n2 += s->w[j][i] * s->w[j][i];
    s->sigma[i] = sqrtf(n2);
  }
  /* selection sort, descending: at most 6 values */
  for (int i = 0; i < rows - 1; i++) {
    int best = i;
    for (int j = i + 1; j < rows; j++)
      if (s->sigma[j] > s->sigma[best]) best = j;
    if (best != i) {
      float t = s->sigma[i];
      s->sigma[i] = s->sigma[best];
      s->sigma[best] = t;
      swap_columns(s->w, cols, i, best);
      swap_columns(s->u, rows, i, best);
    }
  }
  return HMQ_OK;
}

int hmq_svd_rank(const struct hmq_svd *svd, float tol) {
  int rank = 0;
  float limit = tol * svd->sigma[0];
  for (int i = 0; i < svd->rows; i++)
    if (svd->sigma[i] > limit) rank++;
  return rank;
}

void hmq_svd_pinv(const struct hmq_svd *svd, float tol, float pinv[][HMQ_LA_MAX_ROWS]) {
  float limit = tol * svd->sigma[0];
  for (int j = 0; j < svd->cols; j++) {
    for (int r = 0; r < svd->rows; r++) {
      float acc = 0.0f;
      for (int i = 0; i < svd->rows; i++) {
        if (!(svd->sigma[i] > limit)) continue;
        /* w_i = sigma_i v_i, so v_i / sigma_i = w_i / sigma_i^2 */
        acc += svd->w[j][i] * svd->u[r][i] / (svd->sigma[i] * svd->sigma[i]);
      }
      pinv[j][r] = acc;
    }
  }
}
