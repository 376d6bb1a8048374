/*
 * hmq_bench: how long the core takes on this machine, as JSON on stdout.
 *
 *   control_structure_ns  one control step computing all 4n rotor thrusts
 *   control_module_ns     one control step computing one module's four forces
 *                         (what each board runs at 500 Hz)
 *   configure_us          hmq_config_build: model, SVDs, F-frame, pseudo-inverse
 *   packet_ns             hmq_module_receive per packet, by type, on a synced module
 *   module_step_ns        hmq_module_step of a rect6 module flying a hover (estimator,
 *                         program, controller, its own four thrusts), poses at 120 Hz
 *
 * for structures of 1, 2, 4 and 8 modules in each DOF case. A single module
 * has four rotors, so rank(A) <= 4: its 5- and 6-DOF entries are null.
 * Host timings (not the Cortex-M4's); medians of repeated batches.
 */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <string.h>
#include <time.h>

#include "hmq_config.h"
#include "hmq_control.h"
#include "hmq_error.h"
#include "hmq_module.h"
#include "hmq_presets.h"
#include "hmq_upload.h"
#include "hmq_proto.h"
#include "hmq_structure.h"

#define BATCHES 15

static double now_ns(void) {
  struct timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return (double)ts.tv_sec * 1e9 + (double)ts.tv_nsec;
}

static void sort(double *v, int n) {
  for (int i = 1; i < n; i++)
    for (int j = i; j > 0 && v[j] < v[j - 1]; j--) {
      double t = v[j];
      v[j] = v[j - 1];
      v[j - 1] = t;
    }
}

/* modules in two columns; tilts chosen for the DOF */
static void make_structure(int n, int dof, struct hmq_structure_spec *spec) {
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

static volatile float sink;

/* median ns per call of a control step over BATCHES batches of iters calls */
static double time_control(const struct hmq_config *c, int per_module, int iters) {
  struct hmq_gains g;
  hmq_gains_default(&g);
  double samples[BATCHES];
  float u[HMQ_MAX_ROTORS];
  for (int b = 0; b < BATCHES; b++) {
    double t0 = now_ns();
    for (int k = 0; k < iters; k++) {
      float s = 1e-4f * (float)(k % 100);
      struct hmq_state x = {{s, -s, 1.0f}, {0.1f, s, 0.0f}, {1.0f, s, -s, 0.5f * s}, {s, 0.2f, -s}};
      struct hmq_reference r = {{0.0f, 0.0f, 1.0f}, {0.2f, 0.0f, 0.0f}, {0.0f, 0.1f, 0.0f}, s, 0.1f, 0.0f, 0.0f};
      if (per_module) {
        uint8_t sat;
        hmq_control_module(c, &g, &x, &r, 0, NULL, u, &sat);
      } else {
        hmq_control_structure(c, &g, &x, &r, NULL, u);
      }
      sink = u[0];
    }
    samples[b] = (now_ns() - t0) / iters;
  }
  sort(samples, BATCHES);
  return samples[BATCHES / 2];
}

static double time_configure(const struct hmq_structure_spec *spec, int iters) {
  static struct hmq_config c;
  double samples[BATCHES];
  for (int b = 0; b < BATCHES; b++) {
    double t0 = now_ns();
    for (int k = 0; k < iters; k++) {
      hmq_config_build(spec, &c, NULL);
      sink = c.alloc.pinv[0][0];
    }
    samples[b] = (now_ns() - t0) / iters;
  }
  sort(samples, BATCHES);
  return samples[BATCHES / 2] / 1e3;
}

static size_t beacon(uint8_t *p, uint16_t seq, uint64_t host_us) {
  p[0] = HMQ_PROTO_VERSION;
  p[1] = HMQ_MSG_SYNC_BEACON;
  hmq_put_u16(p + 2, seq);
  hmq_put_u64(p + 4, host_us);
  p[12] = HMQ_BEACON_BROADCAST;
  return 13;
}

/* 2 s of 100 Hz beacons (a full filter window) and a zero round trip: structure time = host time */
static void synchronise(struct hmq_module *m, uint64_t *local, uint64_t *host) {
  uint8_t p[HMQ_PROTO_MTU];
  for (int k = 0; k < 200; k++) {
    *host += 10000;
    *local += 10000;
    hmq_module_receive(m, p, beacon(p, (uint16_t)k, *host), *local);
  }
  uint8_t rtt[8] = {HMQ_PROTO_VERSION, HMQ_MSG_SYNC_RTT, 0, 0};
  hmq_put_u32(rtt + 4, 0);
  hmq_module_receive(m, rtt, sizeof(rtt), *local);
}

static void bench_packets(void) {
  static struct hmq_module m;
  hmq_module_init(&m);
  uint8_t p[HMQ_PROTO_MTU], out[HMQ_PROTO_MTU];
  uint64_t local = 5000000, host = 0;
  synchronise(&m, &local, &host);

  const int iters = 20000;
  double b[BATCHES], mo[BATCHES], st[BATCHES], bad[BATCHES];
  for (int r = 0; r < BATCHES; r++) {
    double t0 = now_ns();
    for (int k = 0; k < iters; k++) {
      host += 10000;
      local += 10000;
      hmq_module_receive(&m, p, beacon(p, (uint16_t)k, host), local);
    }
    b[r] = (now_ns() - t0) / iters;
    uint8_t mocap[16] = {HMQ_PROTO_VERSION, HMQ_MSG_MOCAP};
    t0 = now_ns();
    for (int k = 0; k < iters; k++) {
      local += 8333;
      host += 8333;
      hmq_put_u32(mocap + 2, (uint32_t)(host - 10000));
      hmq_put_u16(mocap + 8, (uint16_t)(k % 7));
      hmq_put_u16(mocap + 10, 1000);
      hmq_put_u32(mocap + 12, hmq_quat_pack(hmq_mkquat(1.0f, 0.0f, 0.0f, 0.0f)));
      hmq_module_receive(&m, mocap, sizeof(mocap), local);
    }
    mo[r] = (now_ns() - t0) / iters;
    uint8_t status[2] = {HMQ_PROTO_VERSION, HMQ_MSG_STATUS_REQUEST};
    t0 = now_ns();
    for (int k = 0; k < iters; k++) {
      hmq_module_receive(&m, status, sizeof(status), local);
      hmq_module_pop_tx(&m, out);
    }
    st[r] = (now_ns() - t0) / iters;
    uint8_t junk[7] = {HMQ_PROTO_VERSION, 0x7f, 1, 2, 3, 4, 5};
    t0 = now_ns();
    for (int k = 0; k < iters; k++) hmq_module_receive(&m, junk, sizeof(junk), local);
    bad[r] = (now_ns() - t0) / iters;
  }
  sort(b, BATCHES);
  sort(mo, BATCHES);
  sort(st, BATCHES);
  sort(bad, BATCHES);
  printf("  \"packet_ns\": {\"sync_beacon\": %.1f, \"mocap\": %.1f, \"status_request\": %.1f, \"unknown_type\": %.1f},\n",
         b[BATCHES / 2], mo[BATCHES / 2], st[BATCHES / 2], bad[BATCHES / 2]);
}

/* ---- a module flying: the whole 500 Hz step (estimator, program, control, mixer) ---- */

static size_t put_f32s(uint8_t *p, const float *v, int n) {
  for (int i = 0; i < n; i++) hmq_put_f32(p + 4 * i, v[i]);
  return (size_t)(4 * n);
}

/* the configuration upload of a spec for one module (hmq_upload.h's layout) */
static size_t encode_config(const struct hmq_structure_spec *spec, uint8_t index, uint8_t *out) {
  size_t k = 0;
  out[k++] = HMQ_UPLOAD_FORMAT;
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
  out[k++] = HMQ_UPLOAD_FORMAT;
  out[k++] = 1;
  float duration = 0.0f;
  k += put_f32s(out + k, &duration, 1);
  out[k++] = HMQ_TRAJ_HOVER;
  out[k++] = HMQ_ATT_PITCH | HMQ_ATT_ROLL;
  float f[19] = {0.0f, 0.0f, 1.0f};
  k += put_f32s(out + k, f, 19);
  return k;
}

static void upload(struct hmq_module *m, uint8_t kind, const uint8_t *data, size_t len, uint64_t local) {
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

/* median ns per hmq_module_step of a rect6 module flying a hover, with 120 Hz poses; -1 if it never flew */
static double bench_module_step(void) {
  static struct hmq_module m;
  hmq_module_init(&m);
  struct hmq_structure_spec spec;
  hmq_preset_structure(HMQ_PRESET_RECT6, &spec);
  static uint8_t blob[HMQ_UPLOAD_MAX];
  uint64_t local = 5000000, host = 0;
  upload(&m, HMQ_UPLOAD_CONFIG, blob, encode_config(&spec, 0, blob), local);
  upload(&m, HMQ_UPLOAD_PROGRAM, blob, encode_hover_program(blob), local);
  uint8_t p[HMQ_PROTO_MTU], out[HMQ_PROTO_MTU];
  synchronise(&m, &local, &host);
  uint8_t mocap[16] = {HMQ_PROTO_VERSION, HMQ_MSG_MOCAP};
  hmq_put_u16(mocap + 10, 1000); /* z = 1 m */
  hmq_put_u32(mocap + 12, hmq_quat_pack(hmq_mkquat(1.0f, 0.0f, 0.0f, 0.0f)));
  float forces[4];
  struct hmq_vec gyro = {0.0f, 0.0f, 0.0f}, acc = {0.0f, 0.0f, 9.81f};
  double samples[BATCHES];
  int flying = 0;
  for (int r = -1; r < BATCHES; r++) {
    double t0 = now_ns();
    for (int k = 0; k < 2000; k++) {
      local += 2000;
      host += 2000;
      if (k % 4 == 0) { /* a pose every 8 ms, 10 ms old */
        hmq_put_u32(mocap + 2, (uint32_t)(host - 10000));
        hmq_module_receive(&m, mocap, sizeof(mocap), local);
      }
      if (k % 50 == 0) hmq_module_receive(&m, p, beacon(p, (uint16_t)k, host), local);
      hmq_module_step(&m, local, gyro, acc, forces);
      while (hmq_module_pop_tx(&m, out) > 0) {
      }
      if (r == -1 && k == 10) { /* arm and start once poses flow */
        uint8_t arm[2] = {HMQ_PROTO_VERSION, HMQ_MSG_ARM}, start[10] = {HMQ_PROTO_VERSION, HMQ_MSG_START};
        hmq_module_receive(&m, arm, 2, local);
        hmq_put_u64(start + 2, host + 4000);
        hmq_module_receive(&m, start, 10, local);
      }
    }
    if (r >= 0) samples[r] = (now_ns() - t0) / 2000;
    flying = m.mode == HMQ_MODE_FLYING;
  }
  sort(samples, BATCHES);
  return flying ? samples[BATCHES / 2] : -1.0;
}

int main(void) {
  static const int sizes[4] = {1, 2, 4, 8};
  printf("{\n  \"what\": \"host C timings of firmware/core (median of %d batches)\",\n", BATCHES);
  printf("  \"units\": {\"control_structure_ns\": \"ns\", \"control_module_ns\": \"ns\", \"configure_us\": \"us\", \"packet_ns\": \"ns\", \"module_step_ns\": \"ns\"},\n");
  printf("  \"config_bytes\": %u,\n  \"module_bytes\": %u,\n", (unsigned)sizeof(struct hmq_config),
         (unsigned)sizeof(struct hmq_module));
  bench_packets();
  printf("  \"module_step_ns\": %.1f,\n", bench_module_step());
  printf("  \"cases\": [\n");
  int first = 1;
  for (int dof = 4; dof <= 6; dof++) {
    for (int k = 0; k < 4; k++) {
      int n = sizes[k];
      struct hmq_structure_spec spec;
      make_structure(n, dof, &spec);
      static struct hmq_config c;
      int err = hmq_config_build(&spec, &c, NULL);
      printf("%s    {\"dof\": %d, \"modules\": %d, ", first ? "" : ",\n", dof, n);
      first = 0;
      if (n == 1 && dof > 4) {
        printf("\"control_structure_ns\": null, \"control_module_ns\": null, \"configure_us\": null, "
               "\"note\": \"one module has 4 rotors: rank(A) <= 4\"}");
        continue;
      }
      if (err || c.dof != dof) {
        fprintf(stderr, "hmq_bench: the %d-module %d-DOF layout gave %s (DOF %d)\n", n, dof, hmq_strerror(err),
                c.dof);
        return 1;
      }
      printf("\"control_structure_ns\": %.1f, \"control_module_ns\": %.1f, \"configure_us\": %.2f}",
             time_control(&c, 0, 20000), time_control(&c, 1, 20000), time_configure(&spec, 200));
    }
  }
  printf("\n  ]\n}\n");
  return 0;
}
