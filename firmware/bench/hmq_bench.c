/*
 * hmq_bench: how long the core takes on this machine, as JSON on stdout.
 *
 *   control_structure_ns  one control step computing all 4n rotor thrusts
 *   control_module_ns     one control step computing one module's four forces
 *                         (what each board runs at 500 Hz)
 *   configure_us          hmq_config_build: model, SVDs, F-frame, pseudo-inverse
 *   packet_ns             hmq_module_receive per packet, by type, on a synced module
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

static size_t beacon(uint8_t *p, uint16_t seq, uint64_t host_us, uint8_t type) {
  p[0] = HMQ_PROTO_VERSION;
  p[1] = type;
  hmq_put_u16(p + 2, seq);
  hmq_put_u64(p + 4, host_us);
  p[12] = HMQ_BEACON_BROADCAST;
  return 13;
}

static void bench_packets(void) {
  static struct hmq_module m;
  hmq_module_init(&m);
  uint8_t p[HMQ_PROTO_MTU], out[HMQ_PROTO_MTU];
  uint64_t local = 5000000, host = 0;
  for (int k = 0; k < 200; k++) {
    host += 10000;
    local += 10000;
    hmq_module_receive(&m, p, beacon(p, (uint16_t)k, host, HMQ_MSG_SYNC_BEACON), local);
  }
  uint8_t rtt[8] = {HMQ_PROTO_VERSION, HMQ_MSG_SYNC_RTT, 0, 0};
  hmq_put_u32(rtt + 4, 2000);
  hmq_module_receive(&m, rtt, sizeof(rtt), local);

  const int iters = 20000;
  double b[BATCHES], mo[BATCHES], st[BATCHES], bad[BATCHES];
  for (int r = 0; r < BATCHES; r++) {
    double t0 = now_ns();
    for (int k = 0; k < iters; k++) {
      host += 10000;
      local += 10000;
      hmq_module_receive(&m, p, beacon(p, (uint16_t)k, host, HMQ_MSG_SYNC_BEACON), local);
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

int main(void) {
  static const int sizes[4] = {1, 2, 4, 8};
  printf("{\n  \"what\": \"host C timings of firmware/core (median of %d batches)\",\n", BATCHES);
  printf("  \"units\": {\"control_structure_ns\": \"ns\", \"control_module_ns\": \"ns\", \"configure_us\": \"us\", \"packet_ns\": \"ns\"},\n");
  printf("  \"config_bytes\": %u,\n  \"module_bytes\": %u,\n", (unsigned)sizeof(struct hmq_config),
         (unsigned)sizeof(struct hmq_module));
  bench_packets();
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
