/*
 * hmq_linalg.h: small dense matrices of fixed capacity (at most 6 rows, 32
 * columns) and their singular value decomposition, rank and Moore-Penrose
 * pseudo-inverse, in float32 with no heap.
 *
 * The SVD is a one-sided (Hestenes) Jacobi iteration on M = A^T: plane
 * rotations orthogonalise the columns of M, so singular values come out with
 * an accuracy relative to sigma_max of a few float32 epsilons (no squaring of
 * the condition number, unlike an eigen solver on A A^T). That accuracy is
 * what makes the rank tolerance below meaningful in float32.
 *
 * Rank tolerance: a singular value counts when sigma_i > tol * sigma_max.
 * HMQ_RANK_TOL = 1e-3: for two modules pitched +-eps the second force
 * singular value is tan(eps) * sigma_max, so directions weaker than a tilt of
 * about 0.06 deg are treated as absent. That is far above float32 round-off
 * (~1e-6 relative here) and far below any tilt a wedge mount makes.
 */
#ifndef HMQ_LINALG_H
#define HMQ_LINALG_H

#include <stdint.h>

#define HMQ_LA_MAX_ROWS 6
#define HMQ_LA_MAX_COLS 32
#define HMQ_RANK_TOL 1e-3f
#define HMQ_SVD_MAX_SWEEPS 30

/* A (rows x cols), rows <= 6, cols <= 32: A = U diag(sigma) V^T */
struct hmq_svd {
  uint8_t rows, cols;
  float sigma[HMQ_LA_MAX_ROWS];                     /* descending, >= 0 */
  float u[HMQ_LA_MAX_ROWS][HMQ_LA_MAX_ROWS];        /* column i: i-th left singular vector */
  float w[HMQ_LA_MAX_COLS][HMQ_LA_MAX_ROWS];        /* column i: A^T u_i = sigma_i v_i */
};

/*
 * SVD of the leading rows x cols block of a. Returns HMQ_OK, HMQ_ERR_NULL,
 * HMQ_ERR_NONFINITE, or HMQ_ERR_ALLOCATION if the dimensions exceed capacity.
 * rows > cols is allowed: the extra singular values are zero. The iteration stops after HMQ_SVD_MAX_SWEEPS sweeps.
 */
int hmq_svd(const float a[][HMQ_LA_MAX_COLS], int rows, int cols, struct hmq_svd *out);

/* number of singular values above tol * sigma_max */
int hmq_svd_rank(const struct hmq_svd *svd, float tol);

/* pinv (cols x rows) = V diag(1/sigma) U^T, dropping sigma_i <= tol * sigma_max */
void hmq_svd_pinv(const struct hmq_svd *svd, float tol, float pinv[][HMQ_LA_MAX_ROWS]);

#endif /* HMQ_LINALG_H */
