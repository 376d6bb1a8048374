#include "hmq_control.h"

#include <string.h>

#include "hmq_error.h"

#define HMQ_MIN_ACCEL 1e-3f  /* m/s^2: below it a_r has no direction */
#define HMQ_MIN_CROSS 1e-4f  /* |a x b| below it: a and b count as parallel */

void hmq_gains_default(struct hmq_gains *g) {
  /* position: about 2.4 rad/s natural frequency, damping 0.8 (z a little stiffer);
   * attitude: about 11 rad/s roll/pitch and 6 rad/s yaw, damping 0.8, well
   * inside a 500 Hz loop and tens of ms of rotor lag */
  g->kp = hmq_mkvec(6.0f, 6.0f, 8.0f);
  g->kv = hmq_mkvec(4.0f, 4.0f, 4.5f);
  g->kR = hmq_mkvec(120.0f, 120.0f, 40.0f);
  g->kw = hmq_mkvec(17.5f, 17.5f, 10.0f);
  g->ki = hmq_vzero();
  g->kiR = hmq_vzero();
  g->max_tilt = 35.0f * HMQ_PI / 180.0f;
}

/* every component in (lo, hi], or [lo, hi] when lo may be reached */
static bool vec_within(struct hmq_vec v, float lo, float hi, bool lo_included) {
  const float c[3] = {v.x, v.y, v.z};
  for (int i = 0; i < 3; i++) {
    if (!(c[i] <= hi)) return false;
    if (lo_included ? !(c[i] >= lo) : !(c[i] > lo)) return false;
  }
  return true;
}

int hmq_gains_validate(const struct hmq_gains *g) {
  if (!g) return HMQ_ERR_NULL;
  const struct hmq_vec v[6] = {g->kp, g->kv, g->kR, g->kw, g->ki, g->kiR};
  for (int i = 0; i < 6; i++)
    if (!hmq_visfinite(v[i])) return HMQ_ERR_NONFINITE;
  if (!isfinite(g->max_tilt)) return HMQ_ERR_NONFINITE;
  const float deg = HMQ_PI / 180.0f;
  bool ok = vec_within(g->kp, 0.0f, 400.0f, false) && vec_within(g->kv, 0.0f, 100.0f, false) &&
            vec_within(g->kR, 0.0f, 4000.0f, false) && vec_within(g->kw, 0.0f, 250.0f, false) &&
            vec_within(g->ki, 0.0f, 100.0f, true) && vec_within(g->kiR, 0.0f, 2000.0f, true) && g->max_tilt >= 5.0f * deg && g->max_tilt <= 80.0f * deg;
  /* each integral loop (a double integrator under PD plus integral: s^3 + kv s^2 + kp s + ki) is stable
   * only while kp kv > ki, the attitude's while kR kw > kiR, per axis: at or past that bound it diverges
   * even without the rotors' lag */
  ok = ok && g->ki.x < g->kp.x * g->kv.x && g->ki.y < g->kp.y * g->kv.y && g->ki.z < g->kp.z * g->kv.z;
  ok = ok && g->kiR.x < g->kR.x * g->kw.x && g->kiR.y < g->kR.y * g->kw.y && g->kiR.z < g->kR.z * g->kw.z;
  return ok ? HMQ_OK : HMQ_ERR_GAIN;
}

/* the envelope (see hmq_control.h): lift within [HMQ_MIN_LIFT, HMQ_MAX_LIFT] g, lean within max_tilt */
static struct hmq_vec envelope(struct hmq_vec a, float max_tilt) {
  float z = hmq_clampf(a.z, HMQ_MIN_LIFT * HMQ_GRAVITY, HMQ_MAX_LIFT * HMQ_GRAVITY);
  float h = sqrtf(a.x * a.x + a.y * a.y), h_max = z * hmq_sinf(max_tilt) / hmq_cosf(max_tilt);
  float k = h > h_max ? h_max / h : 1.0f;
  return hmq_mkvec(k * a.x, k * a.y, z);
}

static struct hmq_vec direction_or_up(struct hmq_vec a) {
  float n = hmq_vmag(a);
  return n > HMQ_MIN_ACCEL ? hmq_vscl(1.0f / n, a) : hmq_mkvec(0.0f, 0.0f, 1.0f);
}

/* the stages of hmq_control_wrench() are kept out of line (noinline): each one's
 * matrix temporaries then live in its own frame, one stage at a time, which
 * keeps the 500 Hz step within the Crazyflie's 1.8 KB stabilizer stack */
/* eq. (direction4) */
HMQ_OWN_FRAME static struct hmq_mat33 desired_attitude4(struct hmq_vec a_r, float yaw) {
  struct hmq_vec z = direction_or_up(a_r);
  struct hmq_vec xc = hmq_mkvec(hmq_cosf(yaw), hmq_sinf(yaw), 0.0f);
  struct hmq_vec y = hmq_vcross(z, xc);
  if (hmq_vmag(y) < HMQ_MIN_CROSS) y = hmq_mkvec(-hmq_sinf(yaw), hmq_cosf(yaw), 0.0f);
  y = hmq_vnormalize(y);
  return hmq_mcolumns(hmq_vcross(y, z), y, z);
}

/* eq. (direction5) */
HMQ_OWN_FRAME static struct hmq_mat33 desired_attitude5(struct hmq_vec a_r, float yaw, float pitch) {
  struct hmq_mat33 Ryp = hmq_mmul(hmq_rot_z(yaw), hmq_rot_y(pitch));
  struct hmq_vec zc = direction_or_up(a_r);
  struct hmq_vec x = hmq_mcolumn(Ryp, 0);
  struct hmq_vec y = hmq_vcross(zc, x);
  if (hmq_vmag(y) < HMQ_MIN_CROSS) y = hmq_mcolumn(Ryp, 1);
  y = hmq_vnormalize(y);
  return hmq_mcolumns(x, y, hmq_vcross(x, y));
}

HMQ_OWN_FRAME static struct hmq_mat33 desired_attitude6(float yaw, float pitch, float roll) {
  return hmq_mmul(hmq_rot_z(yaw), hmq_mmul(hmq_rot_y(pitch), hmq_rot_x(roll)));
}

static bool state_is_finite(const struct hmq_state *x, const struct hmq_reference *r) {
  return hmq_visfinite(x->pos) && hmq_visfinite(x->vel) && hmq_visfinite(x->omega) && isfinite(x->quat.w) &&
         isfinite(x->quat.x) && isfinite(x->quat.y) && isfinite(x->quat.z) && hmq_visfinite(r->pos) &&
         hmq_visfinite(r->vel) && hmq_visfinite(r->acc) && isfinite(r->yaw) && isfinite(r->yaw_rate) &&
         isfinite(r->pitch) && isfinite(r->roll);
}

static struct hmq_mat33 desired_attitude(int dof, struct hmq_vec a_r, const struct hmq_reference *ref) {
  if (dof == 4) return desired_attitude4(a_r, ref->yaw);
  if (dof == 5) return desired_attitude5(a_r, ref->yaw, ref->pitch);
  return desired_attitude6(ref->yaw, ref->pitch, ref->roll);
}

/* attitude and angular-velocity errors on F and the torque (S) that corrects them */
HMQ_OWN_FRAME static void attitude_control(const struct hmq_config *c, const struct hmq_gains *g,
                                           const struct hmq_state *x, const struct hmq_reference *ref,
                                           const struct hmq_mat33 *R, struct hmq_control_out *o) {
  /* attitude error on F: e_R = vee(R_d^T R - R^T R_d) / 2, the antisymmetric part of R_d^T R */
  o->e_R = hmq_mskew_vee(hmq_mtmul(o->R_des, *R));
  const struct hmq_mat33 R_SF = c->f.R_SF;
  struct hmq_vec w_F = hmq_mtvmul(R_SF, x->omega);
  struct hmq_vec w_d = hmq_mkvec(0.0f, 0.0f, ref->yaw_rate);
  o->e_w = hmq_vsub(w_F, hmq_mtvmul(*R, w_d));
  /* plus the reference's angular acceleration: 0 from a trajectory, the runtime's attitude integral */
  struct hmq_vec a_R = hmq_attitude_accel(g, ref->alpha, o->e_R, o->e_w);
  const struct hmq_mat33 *I = &c->s.inertia;
  o->torque = hmq_vadd(hmq_mvmul(*I, hmq_mvmul(R_SF, a_R)), hmq_vcross(x->omega, hmq_mvmul(*I, x->omega)));

}

int hmq_control_wrench(const struct hmq_config *c, const struct hmq_gains *g, const struct hmq_state *x,
                       const struct hmq_reference *ref, struct hmq_control_out *out) {
  if (!c || !g || !x || !ref || !out) return HMQ_ERR_NULL;
  if (!c->valid) return HMQ_ERR_NOT_CONFIGURED;
  if (!state_is_finite(x, ref)) return HMQ_ERR_NONFINITE;
  /* a quaternion that far from unit norm is a corrupted estimate, not round-off */
  float qn = hmq_qnorm(x->quat);
  if (qn < 0.9f || qn > 1.1f) return HMQ_ERR_QUATERNION;
  /* every check is above: from here on nothing fails, so out is written in place */
  struct hmq_control_out *o = out;
  memset(o, 0, sizeof(*o));
  o->rows = c->dof;

  /* eq. (fd) */
  struct hmq_vec e_r = hmq_vsub(ref->pos, x->pos), e_v = hmq_vsub(ref->vel, x->vel);
  o->a_r = envelope(hmq_vadd(hmq_vadd(hmq_veltmul(g->kp, e_r), hmq_veltmul(g->kv, e_v)),
                            hmq_vadd(hmq_mkvec(0.0f, 0.0f, HMQ_GRAVITY), ref->acc)),
                   g->max_tilt);

  struct hmq_mat33 R_WS = hmq_quat2rotmat(hmq_qnormalize(x->quat));
  struct hmq_mat33 R = hmq_mmul(R_WS, c->f.R_SF); /* ^W R_F now */
  o->R_des = desired_attitude(c->dof, o->a_r, ref);
  attitude_control(c, g, x, ref, &R, o);

  /* the force rows of the wrench */
  struct hmq_vec force = hmq_vscl(c->s.mass, o->a_r); /* N, world */
  int t0;
  if (c->dof == 4) {
    o->wrench[0] = hmq_vdot(force, hmq_mcolumn(R, 2));
    t0 = 1;
  } else if (c->dof == 5) {
    o->wrench[0] = hmq_vdot(force, hmq_mcolumn(R, 2));
    o->wrench[1] = hmq_vdot(force, hmq_mcolumn(R, c->alloc.axis5 == HMQ_AXIS5_Y ? 1 : 0));
    t0 = 2;
  } else {
    struct hmq_vec f_S = hmq_mtvmul(R_WS, force);
    o->wrench[0] = f_S.x;
    o->wrench[1] = f_S.y;
    o->wrench[2] = f_S.z;
    t0 = 3;
  }
  o->wrench[t0] = o->torque.x;
  o->wrench[t0 + 1] = o->torque.y;
  o->wrench[t0 + 2] = o->torque.z;
  return HMQ_OK;
}

int hmq_control_structure(const struct hmq_config *c, const struct hmq_gains *g, const struct hmq_state *x,
                          const struct hmq_reference *ref, struct hmq_control_out *out,
                          float u[HMQ_MAX_ROTORS]) {
  struct hmq_control_out local;
  if (!u) return HMQ_ERR_NULL;
  if (!out) out = &local;
  int err = hmq_control_wrench(c, g, x, ref, out);
  if (err) return err;
  hmq_alloc_apply(&c->alloc, out->wrench, 0, c->s.n_rotors, u);
  return HMQ_OK;
}

int hmq_control_module(const struct hmq_config *c, const struct hmq_gains *g, const struct hmq_state *x,
                       const struct hmq_reference *ref, int module, struct hmq_alloc_work *work,
                       struct hmq_control_out *out, float forces[HMQ_ROTORS_PER_MODULE], uint8_t *saturated) {
  struct hmq_control_out local;
  if (!forces || !c || !work) return HMQ_ERR_NULL;
  if (!out) out = &local;
  if (module < 0 || module >= c->s.n_modules) return HMQ_ERR_MODULE_INDEX;
  int err = hmq_control_wrench(c, g, x, ref, out);
  if (err) return err;
  err = hmq_alloc_bounded(&c->alloc, &c->s, out->wrench, work);
  if (err) return err;
  int first = HMQ_ROTORS_PER_MODULE * module;
  uint8_t mask = 0;
  for (int j = 0; j < HMQ_ROTORS_PER_MODULE; j++) {
    int r = first + j;
    float u = work->u[r];
    if (work->bounded && (u <= work->lo[r] || u >= work->hi[r])) mask |= (uint8_t)(1u << j);
  }
  /* the last stage (contract 1): each rotor's thrust (N), which the allocation keeps within
   * [min_thrust, max_thrust] = [T(idle), T(1)], to the board's command u in [0, 1] through its
   * motor curve; without a motor model u = thrust / max_thrust clipped to [0, 1], as before */
  for (int j = 0; j < HMQ_ROTORS_PER_MODULE; j++)
    forces[j] = hmq_motor_command(&c->s.motor[first + j], work->u[first + j]);
  if (saturated) *saturated = mask;
  return HMQ_OK;
}
