/*
 * hmq_math.h: value-type 3-D math for the H-ModQuad core, in the style of the
 * Crazyflie firmware's math3d.h (header only, static inline, float32 only).
 *
 * Conventions
 *   - struct hmq_vec  {x, y, z}
 *   - struct hmq_mat33 is row-major: m[row][col]
 *   - struct hmq_quat is (w, x, y, z), Hamilton product, unit quaternions
 *     rotate body vectors into the world frame: v_world = q * v_body * q^-1.
 *   - Rotations are active: hmq_rot_x(a) rotates vectors by +a about x.
 */
#ifndef HMQ_MATH_H
#define HMQ_MATH_H

#include <math.h>
#include <stdbool.h>

#define HMQ_PI 3.14159265358979323846f

/* a function kept out of line, so that its temporaries live in a frame of their own, one at a
 * time: what keeps the 500 Hz step within the Crazyflie's 1.8 KB stabilizer stack */
#if defined(__GNUC__)
#define HMQ_OWN_FRAME __attribute__((noinline))
#else
#define HMQ_OWN_FRAME
#endif

struct hmq_vec {
  float x, y, z;
};

struct hmq_mat33 {
  float m[3][3];
};

struct hmq_quat {
  float w, x, y, z;
};

/* ---- vectors ---- */

static inline struct hmq_vec hmq_mkvec(float x, float y, float z) {
  struct hmq_vec v = {x, y, z};
  return v;
}
static inline struct hmq_vec hmq_vzero(void) { return hmq_mkvec(0.0f, 0.0f, 0.0f); }
static inline struct hmq_vec hmq_vadd(struct hmq_vec a, struct hmq_vec b) {
  return hmq_mkvec(a.x + b.x, a.y + b.y, a.z + b.z);
}
static inline struct hmq_vec hmq_vsub(struct hmq_vec a, struct hmq_vec b) {
  return hmq_mkvec(a.x - b.x, a.y - b.y, a.z - b.z);
}
static inline struct hmq_vec hmq_vscl(float s, struct hmq_vec a) {
  return hmq_mkvec(s * a.x, s * a.y, s * a.z);
}
static inline struct hmq_vec hmq_vneg(struct hmq_vec a) { return hmq_mkvec(-a.x, -a.y, -a.z); }
/* element-wise product: applies a diagonal gain matrix stored as a vector */
static inline struct hmq_vec hmq_veltmul(struct hmq_vec a, struct hmq_vec b) {
  return hmq_mkvec(a.x * b.x, a.y * b.y, a.z * b.z);
}
static inline float hmq_vdot(struct hmq_vec a, struct hmq_vec b) {
  return a.x * b.x + a.y * b.y + a.z * b.z;
}
static inline struct hmq_vec hmq_vcross(struct hmq_vec a, struct hmq_vec b) {
  return hmq_mkvec(a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x);
}
static inline float hmq_vmag2(struct hmq_vec a) { return hmq_vdot(a, a); }
static inline float hmq_vmag(struct hmq_vec a) { return sqrtf(hmq_vdot(a, a)); }
/* unit vector; the zero vector stays zero (callers check the norm first where it matters) */
static inline struct hmq_vec hmq_vnormalize(struct hmq_vec a) {
  float n = hmq_vmag(a);
  return n > 0.0f ? hmq_vscl(1.0f / n, a) : a;
}
static inline float hmq_vget(struct hmq_vec a, int i) { return i == 0 ? a.x : (i == 1 ? a.y : a.z); }
static inline bool hmq_visfinite(struct hmq_vec a) {
  return isfinite(a.x) && isfinite(a.y) && isfinite(a.z);
}

/* ---- 3x3 matrices ---- */

static inline struct hmq_mat33 hmq_meye(void) {
  struct hmq_mat33 r = {{{1.0f, 0.0f, 0.0f}, {0.0f, 1.0f, 0.0f}, {0.0f, 0.0f, 1.0f}}};
  return r;
}
static inline struct hmq_mat33 hmq_mzero(void) {
  struct hmq_mat33 r = {{{0.0f, 0.0f, 0.0f}, {0.0f, 0.0f, 0.0f}, {0.0f, 0.0f, 0.0f}}};
  return r;
}
static inline struct hmq_mat33 hmq_mcolumns(struct hmq_vec a, struct hmq_vec b, struct hmq_vec c) {
  struct hmq_mat33 r = {{{a.x, b.x, c.x}, {a.y, b.y, c.y}, {a.z, b.z, c.z}}};
  return r;
}
static inline struct hmq_vec hmq_mcolumn(struct hmq_mat33 a, int col) {
  return hmq_mkvec(a.m[0][col], a.m[1][col], a.m[2][col]);
}
static inline struct hmq_mat33 hmq_mdiag(struct hmq_vec d) {
  struct hmq_mat33 r = hmq_mzero();
  r.m[0][0] = d.x;
  r.m[1][1] = d.y;
  r.m[2][2] = d.z;
  return r;
}
static inline struct hmq_mat33 hmq_mtranspose(struct hmq_mat33 a) {
  struct hmq_mat33 r;
  for (int i = 0; i < 3; i++)
    for (int j = 0; j < 3; j++) r.m[i][j] = a.m[j][i];
  return r;
}
static inline struct hmq_mat33 hmq_madd(struct hmq_mat33 a, struct hmq_mat33 b) {
  struct hmq_mat33 r;
  for (int i = 0; i < 3; i++)
    for (int j = 0; j < 3; j++) r.m[i][j] = a.m[i][j] + b.m[i][j];
  return r;
}
static inline struct hmq_mat33 hmq_msub(struct hmq_mat33 a, struct hmq_mat33 b) {
  struct hmq_mat33 r;
  for (int i = 0; i < 3; i++)
    for (int j = 0; j < 3; j++) r.m[i][j] = a.m[i][j] - b.m[i][j];
  return r;
}
static inline struct hmq_mat33 hmq_mscl(float s, struct hmq_mat33 a) {
  struct hmq_mat33 r;
  for (int i = 0; i < 3; i++)
    for (int j = 0; j < 3; j++) r.m[i][j] = s * a.m[i][j];
  return r;
}
static inline struct hmq_vec hmq_mvmul(struct hmq_mat33 a, struct hmq_vec v) {
  return hmq_mkvec(a.m[0][0] * v.x + a.m[0][1] * v.y + a.m[0][2] * v.z,
                   a.m[1][0] * v.x + a.m[1][1] * v.y + a.m[1][2] * v.z,
                   a.m[2][0] * v.x + a.m[2][1] * v.y + a.m[2][2] * v.z);
}
/* a^T v without forming the transpose */
static inline struct hmq_vec hmq_mtvmul(struct hmq_mat33 a, struct hmq_vec v) {
  return hmq_mkvec(a.m[0][0] * v.x + a.m[1][0] * v.y + a.m[2][0] * v.z,
                   a.m[0][1] * v.x + a.m[1][1] * v.y + a.m[2][1] * v.z,
                   a.m[0][2] * v.x + a.m[1][2] * v.y + a.m[2][2] * v.z);
}
/* a b, column by column: the same sums as the element loops (a.m[i][0] b.m[0][j] + ... in that order),
 * written out, which the compilers turn into straight-line code (the loops cost more than the sums) */
static inline struct hmq_mat33 hmq_mmul(struct hmq_mat33 a, struct hmq_mat33 b) {
  return hmq_mcolumns(hmq_mvmul(a, hmq_mcolumn(b, 0)), hmq_mvmul(a, hmq_mcolumn(b, 1)), hmq_mvmul(a, hmq_mcolumn(b, 2)));
}
/* a^T b without forming the transpose, column by column as hmq_mmul */
static inline struct hmq_mat33 hmq_mtmul(struct hmq_mat33 a, struct hmq_mat33 b) {
  return hmq_mcolumns(hmq_mtvmul(a, hmq_mcolumn(b, 0)), hmq_mtvmul(a, hmq_mcolumn(b, 1)),
                      hmq_mtvmul(a, hmq_mcolumn(b, 2)));
}
/* outer product a b^T */
static inline struct hmq_mat33 hmq_mouter(struct hmq_vec a, struct hmq_vec b) {
  struct hmq_mat33 r = {{{a.x * b.x, a.x * b.y, a.x * b.z},
                         {a.y * b.x, a.y * b.y, a.y * b.z},
                         {a.z * b.x, a.z * b.y, a.z * b.z}}};
  return r;
}
/* the "vee" map of a skew-symmetric matrix */
static inline struct hmq_vec hmq_mvee(struct hmq_mat33 s) {
  return hmq_mkvec(s.m[2][1], s.m[0][2], s.m[1][0]);
}
/* vee((a - a^T) / 2): the axial vector of a's antisymmetric part */
static inline struct hmq_vec hmq_mskew_vee(struct hmq_mat33 a) {
  return hmq_mkvec(0.5f * (a.m[2][1] - a.m[1][2]), 0.5f * (a.m[0][2] - a.m[2][0]), 0.5f * (a.m[1][0] - a.m[0][1]));
}
static inline bool hmq_misfinite(struct hmq_mat33 a) {
  for (int i = 0; i < 3; i++)
    for (int j = 0; j < 3; j++)
      if (!isfinite(a.m[i][j])) return false;
  return true;
}

/* ---- trigonometry: every sine and cosine of the core goes through these ---- */

/* a, wrapped into [-pi, pi]. Then newlib's sinf and cosf never take their
 * large-argument path (|a| > 2^7 pi/2: __kernel_rem_pio2f, a 400-byte frame),
 * which keeps the stack bound of firmware/stack_depth.py true. Beyond 1e7 rad
 * float32 holds no fraction of a turn: such an angle becomes 0. */
static inline float hmq_wrap_pi(float a) {
  if (a >= -HMQ_PI && a <= HMQ_PI) return a;
  float r = a - 2.0f * HMQ_PI * floorf((a + HMQ_PI) / (2.0f * HMQ_PI));
  /* rounding can leave r a hair beyond +-pi (a = 3 pi in float32 gives -pi - 2e-7): that is +-pi,
   * not 0, or cos(3 pi) would come out +1. Far beyond, |a| is past float32's resolution of an
   * angle (> ~1e7): 0. NaN passes through. */
  if (fabsf(r) <= HMQ_PI || isnan(r)) return r;
  if (fabsf(r) <= HMQ_PI + 1e-3f) return r < 0.0f ? -HMQ_PI : HMQ_PI;
  return 0.0f;
}
static inline float hmq_sinf(float a) { return sinf(hmq_wrap_pi(a)); }
static inline float hmq_cosf(float a) { return cosf(hmq_wrap_pi(a)); }

/* ---- elementary rotations (active, right-handed) ---- */

static inline struct hmq_mat33 hmq_rot_x(float a) {
  float c = hmq_cosf(a), s = hmq_sinf(a);
  struct hmq_mat33 r = {{{1.0f, 0.0f, 0.0f}, {0.0f, c, -s}, {0.0f, s, c}}};
  return r;
}
static inline struct hmq_mat33 hmq_rot_y(float a) {
  float c = hmq_cosf(a), s = hmq_sinf(a);
  struct hmq_mat33 r = {{{c, 0.0f, s}, {0.0f, 1.0f, 0.0f}, {-s, 0.0f, c}}};
  return r;
}
static inline struct hmq_mat33 hmq_rot_z(float a) {
  float c = hmq_cosf(a), s = hmq_sinf(a);
  struct hmq_mat33 r = {{{c, -s, 0.0f}, {s, c, 0.0f}, {0.0f, 0.0f, 1.0f}}};
  return r;
}

/* ---- quaternions (w, x, y, z) ---- */

static inline struct hmq_quat hmq_mkquat(float w, float x, float y, float z) {
  struct hmq_quat q = {w, x, y, z};
  return q;
}
static inline float hmq_qnorm(struct hmq_quat q) {
  return sqrtf(q.w * q.w + q.x * q.x + q.y * q.y + q.z * q.z);
}
static inline struct hmq_quat hmq_qnormalize(struct hmq_quat q) {
  float n = hmq_qnorm(q);
  if (!(n > 0.0f)) return hmq_mkquat(1.0f, 0.0f, 0.0f, 0.0f);
  float s = 1.0f / n;
  return hmq_mkquat(s * q.w, s * q.x, s * q.y, s * q.z);
}
static inline struct hmq_quat hmq_qqmul(struct hmq_quat a, struct hmq_quat b) {
  return hmq_mkquat(a.w * b.w - a.x * b.x - a.y * b.y - a.z * b.z,
                    a.w * b.x + a.x * b.w + a.y * b.z - a.z * b.y,
                    a.w * b.y - a.x * b.z + a.y * b.w + a.z * b.x,
                    a.w * b.z + a.x * b.y - a.y * b.x + a.z * b.w);
}
static inline struct hmq_quat hmq_qinv(struct hmq_quat q) { return hmq_mkquat(q.w, -q.x, -q.y, -q.z); }
/* rotation matrix of a unit quaternion */
static inline struct hmq_mat33 hmq_quat2rotmat(struct hmq_quat q) {
  float w = q.w, x = q.x, y = q.y, z = q.z;
  struct hmq_mat33 r = {{{1.0f - 2.0f * (y * y + z * z), 2.0f * (x * y - w * z), 2.0f * (x * z + w * y)},
                         {2.0f * (x * y + w * z), 1.0f - 2.0f * (x * x + z * z), 2.0f * (y * z - w * x)},
                         {2.0f * (x * z - w * y), 2.0f * (y * z + w * x), 1.0f - 2.0f * (x * x + y * y)}}};
  return r;
}
/* quaternion of a rotation matrix (Shepperd's method: the largest pivot keeps it well conditioned) */
static inline struct hmq_quat hmq_rotmat2quat(struct hmq_mat33 r) {
  float tr = r.m[0][0] + r.m[1][1] + r.m[2][2];
  struct hmq_quat q;
  if (tr > r.m[0][0] && tr > r.m[1][1] && tr > r.m[2][2]) {
    float s = 2.0f * sqrtf(1.0f + tr);
    q = hmq_mkquat(0.25f * s, (r.m[2][1] - r.m[1][2]) / s, (r.m[0][2] - r.m[2][0]) / s,
                   (r.m[1][0] - r.m[0][1]) / s);
  } else if (r.m[0][0] > r.m[1][1] && r.m[0][0] > r.m[2][2]) {
    float s = 2.0f * sqrtf(1.0f + r.m[0][0] - r.m[1][1] - r.m[2][2]);
    q = hmq_mkquat((r.m[2][1] - r.m[1][2]) / s, 0.25f * s, (r.m[0][1] + r.m[1][0]) / s,
                   (r.m[0][2] + r.m[2][0]) / s);
  } else if (r.m[1][1] > r.m[2][2]) {
    float s = 2.0f * sqrtf(1.0f + r.m[1][1] - r.m[0][0] - r.m[2][2]);
    q = hmq_mkquat((r.m[0][2] - r.m[2][0]) / s, (r.m[0][1] + r.m[1][0]) / s, 0.25f * s,
                   (r.m[1][2] + r.m[2][1]) / s);
  } else {
    float s = 2.0f * sqrtf(1.0f + r.m[2][2] - r.m[0][0] - r.m[1][1]);
    q = hmq_mkquat((r.m[1][0] - r.m[0][1]) / s, (r.m[0][2] + r.m[2][0]) / s,
                   (r.m[1][2] + r.m[2][1]) / s, 0.25f * s);
  }
  if (q.w < 0.0f) q = hmq_mkquat(-q.w, -q.x, -q.y, -q.z); /* one sign for equal rotations */
  return hmq_qnormalize(q);
}

/* ---- scalars ---- */

static inline float hmq_clampf(float v, float lo, float hi) { return v < lo ? lo : (v > hi ? hi : v); }
static inline float hmq_radians(float deg) { return deg * (HMQ_PI / 180.0f); }

#endif /* HMQ_MATH_H */
