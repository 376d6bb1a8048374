/*
 * hmq_scenario: the situations the benchmarks time, shared by the host
 * benchmark (hmq_bench.c) and the Cortex-M4 one (m4/): a rect6 module
 * configured, synchronised and flying a hover with 120 Hz poses, and the
 * structures of 1-8 modules in each DOF case.
 */
#include "hmq_scenario.h"

#include <string.h>

#include "hmq_presets.h"
#include "hmq_upload.h"

/* modules in two columns; tilts chosen for the DOF */
void hmq_scenario_structure(int n, int dof, struct hmq_structure_spec *spec) {
  memset(spec, 0, sizeof(*spec));
  spec->n_modules = (uint8_t)n;
  for (int i = 0; i < n; i++) {
    struct hmq_module_spec *m = &spec->modules[i];
    hmq_module_params_default(&m->params);
    m->x = -0.12f * (float)(i / 2);
    m->y = -0.12f * (float)(i % 2);
    float roll = 0.0f, pitch = 0.0f;
    if (dof == 5) {
      pitch = (i % 2 == 0) ? 30.0f : -30.0f;
    } else if (dof == 6) {
      static const float r[4] = {0.0f, 30.0f, 0.0f, -30.0f}, p[4] = {30.0f, -30.0f, -30.0f, 0.0f};
      roll = r[i % 4];
      pitch = p[i % 4];
    }
    for (int j = 0; j < HMQ_ROTORS_PER_MODULE; j++) {
      m->tilt[j].roll = hmq_radians(roll);
      m->tilt[j].pitch = hmq_radians(pitch);
    }
    if (dof == 6 && n == 2 && i == 1) {
      /* two R-modules give only two thrust directions: the second module splays
       * its right rotors (M1, M2) and left rotors (M3, M4) outwards, +-30 deg in
       * roll, which is balanced and adds the third direction */
      for (int j = 0; j < HMQ_ROTORS_PER_MODULE; j++) {
        m->tilt[j].roll = hmq_radians(j < 2 ? 30.0f : -30.0f);
        m->tilt[j].pitch = 0.0f;
      }
    }
  }
}

size_t hmq_scenario_beacon(uint8_t *p, uint16_t seq, uint64_t host_us) {
  p[0] = HMQ_PROTO_VERSION;
  p[1] = HMQ_MSG_SYNC_BEACON;
  hmq_put_u16(p + 2, seq);
  hmq_put_u64(p + 4, host_us);
  p[12] = HMQ_BEACON_BROADCAST;
  return 13;
}

/* 2 s of 100 Hz beacons (a full filter window) and a zero round trip: structure time = host time */
void hmq_scenario_synchronise(struct hmq_module *m, uint64_t *local, uint64_t *host) {
  uint8_t p[HMQ_PROTO_MTU];
  for (int k = 0; k < 200; k++) {
    *host += 10000;
    *local += 10000;
    hmq_module_receive(m, p, hmq_scenario_beacon(p, (uint16_t)k, *host), *local);
  }
  uint8_t rtt[8] = {HMQ_PROTO_VERSION, HMQ_MSG_SYNC_RTT, 0, 0};
  hmq_put_u32(rtt + 4, 0);
  hmq_module_receive(m, rtt, sizeof(rtt), *local);
}


static size_t put_f32s(uint8_t *p, const float *v, int n) {
  for (int i = 0; i < n; i++) hmq_put_f32(p + 4 * i, v[i]);
  return (size_t)(4 * n);
}

/* the configuration upload of a spec for one module (hmq_upload.h's layout) */
static size_t encode_config(const struct hmq_structure_spec *spec, uint8_t index, uint8_t *out) {
  size_t k = 0;
  out[k++] = HMQ_CONFIG_FORMAT_LINEAR;
  out[k++] = index;
  out[k++] = spec->n_modules;
  for (int i = 0; i < spec->n_modules; i++) {
    const struct hmq_module_spec *m = &spec->modules[i];
    const struct hmq_module_params *p = &m->params;
    float head[3] = {m->x, m->y, m->yaw};
    k += put_f32s(out + k, head, 3);
    for (int j = 0; j < HMQ_ROTORS_PER_MODULE; j++) {
      float t[2] = {m->tilt[j].roll, m->tilt[j].pitch};
      k += put_f32s(out + k, t, 2);
    }
    float par[10] = {p->mass, p->size[0], p->size[1], p->size[2], p->rotor_offset,
                     p->max_thrust[0], p->max_thrust[1], p->max_thrust[2], p->max_thrust[3], p->km_over_kf};
    k += put_f32s(out + k, par, 10);
    out[k++] = 0;
  }
  return k;
}

/* a one-segment hover program at z = 1 m */
static size_t encode_hover_program(uint8_t *out) {
  size_t k = 0;
  out[k++] = HMQ_PROGRAM_FORMAT;
  out[k++] = 1;
  float duration = 0.0f;
  k += put_f32s(out + k, &duration, 1);
  out[k++] = HMQ_TRAJ_HOVER;
  out[k++] = HMQ_ATT_PITCH | HMQ_ATT_ROLL;
  float f[19] = {0.0f, 0.0f, 1.0f};
  k += put_f32s(out + k, f, 19);
  return k;
}

void hmq_scenario_upload(struct hmq_module *m, uint8_t kind, const uint8_t *data, size_t len, uint64_t local) {
  uint8_t p[HMQ_PROTO_MTU], out[HMQ_PROTO_MTU];
  p[0] = HMQ_PROTO_VERSION;
  p[1] = HMQ_MSG_UPLOAD_BEGIN;
  p[2] = kind;
  hmq_put_u16(p + 3, (uint16_t)len);
  hmq_put_u32(p + 5, hmq_crc32(0, data, len));
  hmq_module_receive(m, p, 9, local);
  for (uint16_t seq = 0; (size_t)seq * HMQ_CHUNK_DATA < len; seq++) {
    size_t n = len - (size_t)seq * HMQ_CHUNK_DATA;
    if (n > HMQ_CHUNK_DATA) n = HMQ_CHUNK_DATA;
    p[1] = HMQ_MSG_UPLOAD_CHUNK;
    p[2] = kind;
    hmq_put_u16(p + 3, seq);
    memcpy(p + 5, data + (size_t)seq * HMQ_CHUNK_DATA, n);
    hmq_module_receive(m, p, 5 + n, local);
  }
  p[1] = HMQ_MSG_UPLOAD_COMMIT;
  p[2] = kind;
  hmq_module_receive(m, p, 3, local);
  while (hmq_module_pop_tx(m, out) > 0) {
  }
}


void hmq_scenario_fly(struct hmq_module *m, struct hmq_scenario *s) {
  hmq_module_init(m);
  memset(s, 0, sizeof(*s));
  struct hmq_structure_spec spec;
  hmq_preset_structure(HMQ_PRESET_RECT6, &spec);
  static uint8_t blob[HMQ_UPLOAD_MAX];
  s->local = 5000000;
  hmq_scenario_upload(m, HMQ_UPLOAD_CONFIG, blob, encode_config(&spec, 0, blob), s->local);
  hmq_scenario_upload(m, HMQ_UPLOAD_PROGRAM, blob, encode_hover_program(blob), s->local);
  hmq_scenario_synchronise(m, &s->local, &s->host);
  float forces[HMQ_ROTORS_PER_MODULE];
  for (int k = 0; k < 20; k++) {
    hmq_scenario_tick(m, s, forces);
    if (k == 10) { /* arm and start once poses flow */
      uint8_t arm[2] = {HMQ_PROTO_VERSION, HMQ_MSG_ARM}, start[10] = {HMQ_PROTO_VERSION, HMQ_MSG_START};
      hmq_module_receive(m, arm, 2, s->local);
      hmq_put_u64(start + 2, s->host + 4000);
      hmq_module_receive(m, start, 10, s->local);
    }
  }
}

void hmq_scenario_mocap(struct hmq_module *m, struct hmq_scenario *s) {
  uint8_t mocap[16] = {HMQ_PROTO_VERSION, HMQ_MSG_MOCAP};
  hmq_put_u32(mocap + 2, (uint32_t)(s->host - 10000)); /* 10 ms old */
  hmq_put_u16(mocap + 10, 1000);                     /* z = 1 m */
  hmq_put_u32(mocap + 12, hmq_quat_pack(hmq_mkquat(1.0f, 0.0f, 0.0f, 0.0f)));
  hmq_module_receive(m, mocap, sizeof(mocap), s->local);
}

void hmq_scenario_tick(struct hmq_module *m, struct hmq_scenario *s, float forces[HMQ_ROTORS_PER_MODULE]) {
  uint8_t p[HMQ_PROTO_MTU], out[HMQ_PROTO_MTU];
  s->local += 2000;
  s->host += 2000;
  if (s->k % 4 == 0) hmq_scenario_mocap(m, s); /* a pose every 8 ms */
  if (s->k % 50 == 0) hmq_module_receive(m, p, hmq_scenario_beacon(p, (uint16_t)s->k, s->host), s->local);
  hmq_scenario_step(m, s, forces);
  while (hmq_module_pop_tx(m, out) > 0) {
  }
  s->k++;
}

void hmq_scenario_step(struct hmq_module *m, struct hmq_scenario *s, float forces[HMQ_ROTORS_PER_MODULE]) {
  const struct hmq_vec gyro = {0.0f, 0.0f, 0.0f}, acc = {0.0f, 0.0f, 9.81f};
  hmq_module_step(m, s->local, gyro, acc, forces);
}

void hmq_scenario_alloc_structure(int n, struct hmq_structure_spec *spec) {
  if (n == 1) {
    hmq_preset_structure(HMQ_PRESET_HELIX4, spec);
    return;
  }
  hmq_scenario_structure(n, 6, spec);
}

void hmq_scenario_alloc_wrench(const struct hmq_config *c, int k, float w[HMQ_LA_MAX_ROWS]) {
  hmq_alloc_hover_wrench(&c->s, c->f.R_SF, &c->alloc, w);
  uint32_t x = 2463534242u + 7919u * (uint32_t)k; /* xorshift32: the same sequence everywhere */
  for (int r = 0; r < c->dof; r++) {
    x ^= x << 13;
    x ^= x >> 17;
    x ^= x << 5;
    float u = (float)(x >> 8) / 16777216.0f * 2.0f - 1.0f; /* [-1, 1) */
    float row = 0.0f;
    for (int j = 0; j < c->s.n_rotors; j++) row += fabsf(c->alloc.B[r][j]) * c->s.max_thrust[j];
    w[r] += 3.0f * u * row / (float)c->dof;
  }
}
