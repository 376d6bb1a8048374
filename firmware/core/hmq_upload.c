#include "hmq_upload.h"

#include <string.h>

#include "hmq_error.h"
#include "hmq_proto.h"

/* a bounds-checked reader over an upload */
struct reader {
  const uint8_t *p;
  size_t left;
  bool ok;
};

static uint8_t rd_u8(struct reader *r) {
  if (r->left < 1) {
    r->ok = false;
    return 0;
  }
  r->left--;
  return *r->p++;
}

static float rd_f32(struct reader *r) {
  if (r->left < 4) {
    r->ok = false;
    return 0.0f;
  }
  float f = hmq_get_f32(r->p);
  r->p += 4;
  r->left -= 4;
  if (!isfinite(f)) r->ok = false;
  return f;
}

int hmq_decode_config(const uint8_t *data, size_t len, struct hmq_structure_spec *spec, uint8_t *module_index) {
  if (!data || !spec || !module_index) return HMQ_ERR_NULL;
  struct reader r = {data, len, true};
  uint8_t format = rd_u8(&r), index = rd_u8(&r), n = rd_u8(&r);
  if (!r.ok || (format != HMQ_CONFIG_FORMAT_LINEAR && format != HMQ_CONFIG_FORMAT)) return HMQ_ERR_UPLOAD_FORMAT;
  if (n < 1 || n > HMQ_MAX_MODULES || index >= n) return HMQ_ERR_UPLOAD_FORMAT;
  memset(spec, 0, sizeof(*spec));
  spec->n_modules = n;
  for (int i = 0; i < n; i++) {
    struct hmq_module_spec *m = &spec->modules[i];
    struct hmq_module_params *p = &m->params;
    m->x = rd_f32(&r);
    m->y = rd_f32(&r);
    m->yaw = rd_f32(&r);
    for (int j = 0; j < HMQ_ROTORS_PER_MODULE; j++) {
      m->tilt[j].roll = rd_f32(&r);
      m->tilt[j].pitch = rd_f32(&r);
    }
    p->mass = rd_f32(&r);
    for (int k = 0; k < 3; k++) p->size[k] = rd_f32(&r);
    p->rotor_offset = rd_f32(&r);
    for (int j = 0; j < HMQ_ROTORS_PER_MODULE; j++) p->max_thrust[j] = rd_f32(&r);
    p->km_over_kf = rd_f32(&r);
    uint8_t has_inertia = rd_u8(&r);
    if (has_inertia > 1) r.ok = false;
    p->has_inertia = has_inertia == 1;
    if (p->has_inertia) {
      float xx = rd_f32(&r), yy = rd_f32(&r), zz = rd_f32(&r), xy = rd_f32(&r), xz = rd_f32(&r), yz = rd_f32(&r);
      struct hmq_mat33 I = {{{xx, xy, xz}, {xy, yy, yz}, {xz, yz, zz}}};
      p->inertia = I;
    }
    uint8_t has_motor = format == HMQ_CONFIG_FORMAT ? rd_u8(&r) : 0;
    if (has_motor > 1) r.ok = false;
    p->has_motor = has_motor == 1;
    if (p->has_motor) {
      float idle = rd_f32(&r);
      for (int j = 0; j < HMQ_ROTORS_PER_MODULE; j++) {
        for (int k = 0; k < 3; k++) p->motor[j].curve[k] = rd_f32(&r);
        p->motor[j].idle = idle; /* one board, one idle */
      }
    }
    if (!r.ok) return HMQ_ERR_UPLOAD_FORMAT;
  }
  if (r.left != 0) return HMQ_ERR_UPLOAD_FORMAT;
  *module_index = index;
  return HMQ_OK;
}

int hmq_decode_program(const uint8_t *data, size_t len, struct hmq_program *program) {
  if (!data || !program) return HMQ_ERR_NULL;
  struct reader r = {data, len, true};
  uint8_t format = rd_u8(&r), n = rd_u8(&r);
  if (!r.ok || format != HMQ_PROGRAM_FORMAT || n < 1 || n > HMQ_PROGRAM_MAX) return HMQ_ERR_UPLOAD_FORMAT;
  struct hmq_program p;
  memset(&p, 0, sizeof(p));
  p.n = n;
  for (int k = 0; k < n; k++) {
    struct hmq_traj *t = &p.seg[k];
    p.duration[k] = rd_f32(&r);
    t->kind = rd_u8(&r);
    t->attitude = rd_u8(&r);
    float *fields[] = {&t->x, &t->y, &t->z, &t->x0, &t->y0, &t->z0, &t->radius, &t->period, &t->z_min,
                       &t->z_max, &t->period_z, &t->length, &t->width, &t->corner, &t->ramp, &t->yaw,
                       &t->yaw_rate, &t->pitch, &t->roll};
    for (unsigned f = 0; f < sizeof(fields) / sizeof(fields[0]); f++) *fields[f] = rd_f32(&r);
    if (!r.ok) return HMQ_ERR_UPLOAD_FORMAT;
  }
  if (r.left != 0) return HMQ_ERR_UPLOAD_FORMAT;
  *program = p;
  return HMQ_OK;
}

static uint32_t digest_value(uint32_t crc, float v) {
  uint8_t b[4];
  hmq_put_u32(b, (uint32_t)(int32_t)lroundf(v * 1e5f));
  return hmq_crc32(crc, b, 4);
}

uint32_t hmq_config_digest(const struct hmq_config *c) {
  const uint8_t head[3] = {c->dof, c->rank, c->f.rank_force};
  uint32_t crc = hmq_crc32(0, head, 3);
  for (int i = 0; i < 3; i++)
    for (int j = 0; j < 3; j++) crc = digest_value(digest_value(crc, c->f.R_SF.m[i][j]), c->s.inertia.m[i][j] * 1e3f);
  crc = digest_value(crc, c->s.mass);
  for (int r = 0; r < 6; r++)
    for (int k = 0; k < c->s.n_rotors; k++) crc = digest_value(crc, c->s.A[r][k]);
  for (int k = 0; k < c->s.n_rotors; k++)
    for (int r = 0; r < c->dof; r++) crc = digest_value(crc, c->alloc.pinv[k][r]);
  for (int k = 0; k < c->s.n_rotors; k++) { /* the actuators: what the mixer's last stage uses */
    const struct hmq_motor *mo = &c->s.motor[k];
    crc = digest_value(digest_value(crc, c->s.max_thrust[k]), c->s.min_thrust[k]);
    crc = digest_value(digest_value(digest_value(digest_value(crc, mo->curve[0]), mo->curve[1]), mo->curve[2]), mo->idle);
  }
  return crc;
}
