#include "hmq_fframe.h"

#include <string.h>

#include "hmq_error.h"

static const struct hmq_vec e_axis[3] = {{1.0f, 0.0f, 0.0f}, {0.0f, 1.0f, 0.0f}, {0.0f, 0.0f, 1.0f}};

/* below this |cos| a reference direction is taken as perpendicular: float32 cannot tell its sign */
#define HMQ_ORIENT_TOL 1e-3f

/* flip v so that its first clearly non-zero component along ref[0], ref[1], ref[2] is positive */
static struct hmq_vec orient(struct hmq_vec v, const struct hmq_vec ref[3]) {
  for (int k = 0; k < 3; k++) {
    float d = hmq_vdot(v, ref[k]);
    if (fabsf(d) > HMQ_ORIENT_TOL) return d > 0.0f ? v : hmq_vneg(v);
  }
  return v;
}

static struct hmq_vec svd_u(const struct hmq_svd *svd, int i) {
  return hmq_mkvec(svd->u[0][i], svd->u[1][i], svd->u[2][i]);
}

/* z_F: the top left singular vector, or within a tie the unit vector of the tied span closest to e3 */
static struct hmq_vec major_axis(const struct hmq_svd *svd) {
  int tied = 1;
  while (tied < 3 && svd->sigma[0] - svd->sigma[tied] <= HMQ_TIE_TOL * svd->sigma[0]) tied++;
  if (tied == 1) return svd_u(svd, 0);
  static const int preference[3] = {2, 0, 1}; /* e3, then e1, then e2 */
  for (int k = 0; k < 3; k++) {
    struct hmq_vec e = e_axis[preference[k]], proj = hmq_vzero();
    for (int i = 0; i < tied; i++) proj = hmq_vadd(proj, hmq_vscl(hmq_vdot(svd_u(svd, i), e), svd_u(svd, i)));
    if (hmq_vmag(proj) > 0.1f) return hmq_vnormalize(proj);
  }
  return svd_u(svd, 0);
}

/* x_F: the direction of largest thrust normal to z, i.e. the top eigenvector of A_f A_f^T on that plane */
static struct hmq_vec minor_axis(const struct hmq_structure *s, struct hmq_vec z, float sigma_max) {
  /* an orthonormal basis (b1, b2) of the plane, built from the axis least aligned with z */
  int k = 0;
  for (int i = 1; i < 3; i++)
    if (fabsf(hmq_vget(z, i)) < fabsf(hmq_vget(z, k))) k = i;
  struct hmq_vec b1 = hmq_vnormalize(hmq_vsub(e_axis[k], hmq_vscl(hmq_vget(z, k), z)));
  struct hmq_vec b2 = hmq_vcross(z, b1);
  float p = 0.0f, q = 0.0f, r = 0.0f; /* [b1 b2]^T A_f A_f^T [b1 b2] */
  for (int c = 0; c < s->n_rotors; c++) {
    float f1 = hmq_vdot(b1, s->rotor_axis[c]), f2 = hmq_vdot(b2, s->rotor_axis[c]);
    p += f1 * f1;
    q += f1 * f2;
    r += f2 * f2;
  }
  float mean = 0.5f * (p + r), half = sqrtf(0.25f * (p - r) * (p - r) + q * q);
  float s1 = sqrtf(mean + half), s2 = sqrtf(fmaxf(mean - half, 0.0f));
  if (s1 - s2 <= HMQ_TIE_TOL * sigma_max) {
    /* every direction of the plane is as strong: the one closest to e1 (then e2) */
    for (int i = 0; i < 2; i++) {
      struct hmq_vec proj = hmq_vsub(e_axis[i], hmq_vscl(hmq_vdot(e_axis[i], z), z));
      if (hmq_vmag(proj) > 0.1f) return hmq_vnormalize(proj);
    }
  }
  float theta = 0.5f * atan2f(2.0f * q, p - r);
  return hmq_vadd(hmq_vscl(hmq_cosf(theta), b1), hmq_vscl(hmq_sinf(theta), b2));
}

int hmq_fframe_compute(const struct hmq_structure_spec *spec, const struct hmq_structure *s,
                       struct hmq_fframe *out) {
  if (!spec || !s || !out) return HMQ_ERR_NULL;
  if (s->n_rotors == 0) return HMQ_ERR_NOT_CONFIGURED;
  struct hmq_svd svd;
  int err = hmq_svd(s->A, 3, s->n_rotors, &svd);
  if (err) return err;

  struct hmq_fframe f;
  memset(&f, 0, sizeof(f));
  for (int i = 0; i < 3; i++) f.sigma[i] = svd.sigma[i];
  f.rank_force = (uint8_t)hmq_svd_rank(&svd, HMQ_RANK_TOL);

  struct hmq_vec mean_thrust = hmq_vzero();
  for (int c = 0; c < s->n_rotors; c++) mean_thrust = hmq_vadd(mean_thrust, s->rotor_axis[c]);
  const struct hmq_vec z_ref[3] = {hmq_vnormalize(mean_thrust), e_axis[2], e_axis[0]};
  struct hmq_vec z = orient(major_axis(&svd), z_ref);

  if (f.rank_force == 1) {
    for (int c = 0; c < s->n_rotors; c++) {
      if (hmq_vdot(s->rotor_axis[c], z) <= 0.0f) continue;
      const struct hmq_module_spec *m = &spec->modules[c / HMQ_ROTORS_PER_MODULE];
      struct hmq_tilt t = m->tilt[c % HMQ_ROTORS_PER_MODULE];
      /* Rot(z, yaw) Rot(y, pitch) Rot(x, roll): that rotor's frame in S */
      f.R_SF = hmq_mmul(hmq_rot_z(m->yaw), hmq_mmul(hmq_rot_y(t.pitch), hmq_rot_x(t.roll)));
      *out = f;
      return HMQ_OK;
    }
  }
  const struct hmq_vec x_ref[3] = {e_axis[0], e_axis[1], e_axis[2]};
  struct hmq_vec x = orient(minor_axis(s, z, svd.sigma[0]), x_ref);
  x = hmq_vnormalize(hmq_vsub(x, hmq_vscl(hmq_vdot(x, z), z))); /* exactly normal to z */
  f.R_SF = hmq_mcolumns(x, hmq_vcross(z, x), z);
  *out = f;
  return HMQ_OK;
}
