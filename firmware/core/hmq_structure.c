#include "hmq_structure.h"

#include <string.h>

#include "hmq_error.h"

void hmq_module_params_default(struct hmq_module_params *p) {
  memset(p, 0, sizeof(*p));
  p->mass = 0.135f; /* the paper's module, battery included */
  p->size[0] = 0.12f;
  p->size[1] = 0.12f;
  p->size[2] = 0.06f;
  p->rotor_offset = 0.035f;
  for (int j = 0; j < HMQ_ROTORS_PER_MODULE; j++) p->max_thrust[j] = 1.0f;
  p->km_over_kf = 0.008f;
  p->has_inertia = false;
  p->inertia = hmq_mzero();
}

/* ---- validation ---- */

static bool inertia_is_spd(struct hmq_mat33 I) {
  const float tol = 1e-6f;
  for (int i = 0; i < 3; i++)
    for (int j = i + 1; j < 3; j++)
      if (fabsf(I.m[i][j] - I.m[j][i]) > tol * (fabsf(I.m[i][i]) + fabsf(I.m[j][j]))) return false;
  /* Sylvester's criterion: leading principal minors positive */
  float m1 = I.m[0][0];
  float m2 = I.m[0][0] * I.m[1][1] - I.m[0][1] * I.m[1][0];
  float m3 = I.m[0][0] * (I.m[1][1] * I.m[2][2] - I.m[1][2] * I.m[2][1]) -
             I.m[0][1] * (I.m[1][0] * I.m[2][2] - I.m[1][2] * I.m[2][0]) +
             I.m[0][2] * (I.m[1][0] * I.m[2][1] - I.m[1][1] * I.m[2][0]);
  return m1 > 0.0f && m2 > 0.0f && m3 > 0.0f;
}

static int validate_module(const struct hmq_module_spec *m) {
  const struct hmq_module_params *p = &m->params;
  if (!isfinite(m->x) || !isfinite(m->y) || !isfinite(m->yaw) || !isfinite(p->mass) ||
      !isfinite(p->rotor_offset) || !isfinite(p->km_over_kf))
    return HMQ_ERR_NONFINITE;
  for (int k = 0; k < 3; k++)
    if (!isfinite(p->size[k])) return HMQ_ERR_NONFINITE;
  for (int j = 0; j < HMQ_ROTORS_PER_MODULE; j++)
    if (!isfinite(p->max_thrust[j]) || !isfinite(m->tilt[j].roll) || !isfinite(m->tilt[j].pitch))
      return HMQ_ERR_NONFINITE;
  if (p->has_inertia && !hmq_misfinite(p->inertia)) return HMQ_ERR_NONFINITE;

  /* physical bounds: a module of a structure that flies (and float32 products that stay finite) */
  if (!(p->mass > 0.0f && p->mass <= HMQ_MODULE_MAX_MASS)) return HMQ_ERR_MASS;
  for (int k = 0; k < 3; k++)
    if (!(p->size[k] > 0.0f && p->size[k] <= HMQ_MODULE_MAX_SIZE)) return HMQ_ERR_SIZE;
  if (!(p->rotor_offset > 0.0f && p->rotor_offset <= HMQ_MODULE_MAX_SIZE)) return HMQ_ERR_ROTOR_OFFSET;
  for (int j = 0; j < HMQ_ROTORS_PER_MODULE; j++)
    if (!(p->max_thrust[j] > 0.0f && p->max_thrust[j] <= HMQ_ROTOR_MAX_THRUST)) return HMQ_ERR_MAX_THRUST;
  if (!(p->km_over_kf >= 0.0f && p->km_over_kf <= HMQ_ROTOR_MAX_DRAG_RATIO)) return HMQ_ERR_DRAG_RATIO;
  if (p->has_inertia && !inertia_is_spd(p->inertia)) return HMQ_ERR_INERTIA;
  if (p->has_inertia)
    for (int k = 0; k < 3; k++)
      if (p->inertia.m[k][k] > HMQ_MODULE_MAX_INERTIA) return HMQ_ERR_INERTIA;
  if (p->has_motor) {
    for (int j = 0; j < HMQ_ROTORS_PER_MODULE; j++) {
      int err = hmq_motor_validate(&p->motor[j]);
      if (err) return err;
      float t1 = hmq_motor_thrust(&p->motor[j], 1.0f); /* the model and max_thrust must say the same */
      if (fabsf(t1 - p->max_thrust[j]) > HMQ_MOTOR_MAX_TOL * p->max_thrust[j]) return HMQ_ERR_MOTOR_CURVE;
    }
  }
  const float half_pi = 0.5f * HMQ_PI + 1e-6f;
  for (int j = 0; j < HMQ_ROTORS_PER_MODULE; j++)
    if (fabsf(m->tilt[j].roll) > half_pi || fabsf(m->tilt[j].pitch) > half_pi) return HMQ_ERR_TILT;
  return HMQ_OK;
}

/*
 * Largest separation of two yawed footprints along the separating axis
 * theorem's four candidate axes: < 0 means they interpenetrate by that much,
 * 0 means they touch, > 0 is the gap.
 */
static float footprint_separation(const struct hmq_module_spec *a, const struct hmq_module_spec *b) {
  const struct hmq_module_spec *rect[2] = {a, b};
  float axes[4][2];
  for (int r = 0; r < 2; r++) {
    float c = hmq_cosf(rect[r]->yaw), s = hmq_sinf(rect[r]->yaw);
    axes[2 * r][0] = c;
    axes[2 * r][1] = s;
    axes[2 * r + 1][0] = -s;
    axes[2 * r + 1][1] = c;
  }
  float dx = b->x - a->x, dy = b->y - a->y;
  float best = -1e30f;
  for (int k = 0; k < 4; k++) {
    float nx = axes[k][0], ny = axes[k][1];
    float reach = 0.0f;
    for (int r = 0; r < 2; r++) {
      float hx = 0.5f * rect[r]->params.size[0], hy = 0.5f * rect[r]->params.size[1];
      reach += hx * fabsf(nx * axes[2 * r][0] + ny * axes[2 * r][1]) +
               hy * fabsf(nx * axes[2 * r + 1][0] + ny * axes[2 * r + 1][1]);
    }
    float sep = fabsf(nx * dx + ny * dy) - reach;
    if (sep > best) best = sep;
  }
  return best;
}

/* overlap and connectivity (footprints touching within HMQ_DOCK_TOL) */
static int validate_docking(const struct hmq_structure_spec *spec, int *bad) {
  int n = spec->n_modules;
  bool touch[HMQ_MAX_MODULES][HMQ_MAX_MODULES] = {{false}};
  for (int i = 0; i < n; i++) {
    for (int k = i + 1; k < n; k++) {
      float sep = footprint_separation(&spec->modules[i], &spec->modules[k]);
      if (sep < -HMQ_DOCK_TOL) {
        *bad = k;
        return HMQ_ERR_OVERLAP;
      }
      touch[i][k] = touch[k][i] = sep <= HMQ_DOCK_TOL;
    }
  }
  /* flood fill from module 0; n passes are enough for n nodes */
  bool reached[HMQ_MAX_MODULES] = {false};
  reached[0] = true;
  for (int pass = 0; pass < n; pass++)
    for (int i = 0; i < n; i++)
      if (reached[i])
        for (int k = 0; k < n; k++)
          if (touch[i][k]) reached[k] = true;
  for (int i = 0; i < n; i++) {
    if (!reached[i]) {
      *bad = i;
      return HMQ_ERR_DISCONNECTED;
    }
  }
  return HMQ_OK;
}

/* ---- model ---- */

/* solid cuboid about its centre, in its own frame */
static struct hmq_mat33 cuboid_inertia(float mass, const float size[3]) {
  float a2 = size[0] * size[0], b2 = size[1] * size[1], c2 = size[2] * size[2];
  return hmq_mdiag(hmq_mkvec(mass * (b2 + c2) / 12.0f, mass * (a2 + c2) / 12.0f, mass * (a2 + b2) / 12.0f));
}

/* parallel-axis term m (|d|^2 I - d d^T) */
static struct hmq_mat33 parallel_axis(float mass, struct hmq_vec d) {
  return hmq_mscl(mass, hmq_msub(hmq_mscl(hmq_vmag2(d), hmq_meye()), hmq_mouter(d, d)));
}

int hmq_structure_build(const struct hmq_structure_spec *spec, struct hmq_structure *out, int *bad_module) {
  int bad_local;
  int *bad = bad_module ? bad_module : &bad_local;
  *bad = -1;
  if (!spec || !out) return HMQ_ERR_NULL;
  memset(out, 0, sizeof(*out));
  int n = spec->n_modules;
  if (n < 1 || n > HMQ_MAX_MODULES) return HMQ_ERR_MODULE_COUNT;
  for (int i = 0; i < n; i++) {
    int err = validate_module(&spec->modules[i]);
    if (err) {
      *bad = i;
      return err;
    }
  }
  const struct hmq_module_spec *first = &spec->modules[0];
  if (first->x != 0.0f || first->y != 0.0f || first->yaw != 0.0f) {
    *bad = 0;
    return HMQ_ERR_FIRST_MODULE;
  }
  int err = validate_docking(spec, bad);
  if (err) return err;

  struct hmq_structure *s = out;
  s->n_modules = (uint8_t)n;
  s->n_rotors = (uint8_t)(n * HMQ_ROTORS_PER_MODULE);

  /* mass and centre of mass: every module's COM at its centre, z = 0 */
  struct hmq_vec moment = hmq_vzero();
  for (int i = 0; i < n; i++) {
    const struct hmq_module_spec *m = &spec->modules[i];
    s->mass += m->params.mass;
    moment = hmq_vadd(moment, hmq_vscl(m->params.mass, hmq_mkvec(m->x, m->y, 0.0f)));
  }
  s->com = hmq_vscl(1.0f / s->mass, moment);

  s->inertia = hmq_mzero();
  for (int i = 0; i < n; i++) {
    const struct hmq_module_spec *m = &spec->modules[i];
    const struct hmq_module_params *p = &m->params;
    struct hmq_mat33 R = hmq_rot_z(m->yaw); /* S_R_Mi */
    struct hmq_vec centre = hmq_vsub(hmq_mkvec(m->x, m->y, 0.0f), s->com);
    struct hmq_mat33 I_m = p->has_inertia ? p->inertia : cuboid_inertia(p->mass, p->size);
    struct hmq_mat33 I_s = hmq_mmul(hmq_mmul(R, I_m), hmq_mtranspose(R));
    s->inertia = hmq_madd(s->inertia, hmq_madd(I_s, parallel_axis(p->mass, centre)));

    for (int j = 0; j < HMQ_ROTORS_PER_MODULE; j++) {
      int c = HMQ_ROTORS_PER_MODULE * i + j;
      struct hmq_vec pos = hmq_vadd(centre, hmq_mvmul(R, hmq_rotor_offset(j, p->rotor_offset)));
      struct hmq_vec axis = hmq_mvmul(R, hmq_tilt_axis(m->tilt[j]));
      float kappa = hmq_rotor_kappa(j);
      s->rotor_pos[c] = pos;
      s->rotor_axis[c] = axis;
      s->rotor_kappa[c] = kappa;
      s->max_thrust[c] = p->max_thrust[j];
      if (p->has_motor) s->motor[c] = p->motor[j];
      else hmq_motor_linear(&s->motor[c], p->max_thrust[j]);
      s->min_thrust[c] = hmq_motor_thrust(&s->motor[c], s->motor[c].idle);
      s->km_over_kf[c] = p->km_over_kf;
      /* eqs. (fstructure)-(Acomponents): column c is [axis; p x axis + kappa km/kf axis] */
      struct hmq_vec tau = hmq_vadd(hmq_vcross(pos, axis), hmq_vscl(kappa * p->km_over_kf, axis));
      s->A[0][c] = axis.x;
      s->A[1][c] = axis.y;
      s->A[2][c] = axis.z;
      s->A[3][c] = tau.x;
      s->A[4][c] = tau.y;
      s->A[5][c] = tau.z;
    }
  }
  return HMQ_OK;
}

/* ---- module design ---- */

int hmq_module_balance(const struct hmq_module_spec *m, struct hmq_balance *out) {
  if (!m || !out) return HMQ_ERR_NULL;
  int err = validate_module(m);
  if (err) return err;
  struct hmq_balance b;
  memset(&b, 0, sizeof(b));
  for (int j = 0; j < HMQ_ROTORS_PER_MODULE; j++) {
    struct hmq_vec axis = hmq_tilt_axis(m->tilt[j]);
    struct hmq_vec pos = hmq_rotor_offset(j, m->params.rotor_offset);
    b.torque_thrust = hmq_vadd(b.torque_thrust, hmq_vcross(pos, axis));
    b.torque_drag = hmq_vadd(b.torque_drag, hmq_vscl(hmq_rotor_kappa(j), axis));
    b.force = hmq_vadd(b.force, axis);
  }
  b.torque = hmq_vadd(b.torque_thrust, hmq_vscl(m->params.km_over_kf, b.torque_drag));
  b.balanced = hmq_vmag(b.torque) < HMQ_BALANCE_TOL && hmq_vmag(b.force) > 0.0f;
  *out = b;
  return HMQ_OK;
}

int hmq_rmodule_tilt(struct hmq_vec d, struct hmq_tilt *out) {
  if (!out) return HMQ_ERR_NULL;
  if (!hmq_visfinite(d)) return HMQ_ERR_NONFINITE;
  float n = hmq_vmag(d);
  if (fabsf(n - 1.0f) > 1e-4f || d.z < 0.0f) return HMQ_ERR_TILT;
  d = hmq_vscl(1.0f / n, d);
  /* axis = (cos(roll) sin(pitch), -sin(roll), cos(roll) cos(pitch)) */
  struct hmq_tilt t;
  t.roll = asinf(hmq_clampf(-d.y, -1.0f, 1.0f));
  t.pitch = (d.x == 0.0f && d.z == 0.0f) ? 0.0f : atan2f(d.x, d.z);
  *out = t;
  return HMQ_OK;
}
