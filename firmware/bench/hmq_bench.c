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
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "hmq_config.h"
#include "hmq_control.h"
#include "hmq_error.h"
#include "hmq_module.h"
#include "hmq_presets.h"
#include "hmq_upload.h"
#include "hmq_proto.h"
#include "hmq_scenario.h"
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

static volatile float sink;

/* median ns per call of a control step over BATCHES batches of iters calls */
static double time_control(const struct hmq_config *c, int per_module, int iters) {
  struct hmq_gains g;
  hmq_gains_default(&g);
  double samples[BATCHES];
  float u[HMQ_MAX_ROTORS];
  static struct hmq_alloc_work work;
  hmq_alloc_work_init(&work);
  for (int b = 0; b < BATCHES; b++) {
    double t0 = now_ns();
    for (int k = 0; k < iters; k++) {
      float s = 1e-4f * (float)(k % 100);
      struct hmq_state x = {{s, -s, 1.0f}, {0.1f, s, 0.0f}, {1.0f, s, -s, 0.5f * s}, {s, 0.2f, -s}};
      struct hmq_reference r = {{0.0f, 0.0f, 1.0f}, {0.2f, 0.0f, 0.0f}, {0.0f, 0.1f, 0.0f}, s, 0.1f, 0.0f, 0.0f, {0.0f, 0.0f, 0.0f}};
      if (per_module) {
        uint8_t sat;
        hmq_control_module(c, &g, &x, &r, 0, &work, NULL, u, &sat);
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

static void bench_packets(void) {
  static struct hmq_module m;
  hmq_module_init(&m);
  uint8_t p[HMQ_PROTO_MTU], out[HMQ_PROTO_MTU];
  uint64_t local = 5000000, host = 0;
  hmq_scenario_synchronise(&m, &local, &host);

  const int iters = 20000;
  double b[BATCHES], mo[BATCHES], st[BATCHES], bad[BATCHES];
  for (int r = 0; r < BATCHES; r++) {
    double t0 = now_ns();
    for (int k = 0; k < iters; k++) {
      host += 10000;
      local += 10000;
      hmq_module_receive(&m, p, hmq_scenario_beacon(p, (uint16_t)k, host), local);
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

/* median ns per hmq_module_step of a rect6 module flying a hover, with 120 Hz poses; -1 if it never flew */
static double bench_module_step(void) {
  static struct hmq_module m;
  struct hmq_scenario s;
  hmq_scenario_fly(&m, &s);
  float forces[4];
  double samples[BATCHES];
  for (int r = 0; r < BATCHES; r++) {
    double t0 = now_ns();
    for (int k = 0; k < 2000; k++) hmq_scenario_tick(&m, &s, forces);
    samples[r] = (now_ns() - t0) / 2000;
  }
  sort(samples, BATCHES);
  return m.mode == HMQ_MODE_FLYING ? samples[BATCHES / 2] : -1.0;
}

/* the bounded allocation's worst cases (hmq_scenario_alloc_wrench), cold, for 1, 4 and 8 modules */
static void bench_allocation(void) {
  static const int sizes[3] = {1, 4, 8};
  printf("  \"allocation\": [");
  for (int k = 0; k < 3; k++) {
    struct hmq_structure_spec spec;
    static struct hmq_config c;
    static struct hmq_alloc_work work;
    hmq_scenario_alloc_structure(sizes[k], &spec);
    if (hmq_config_build(&spec, &c, NULL)) {
      fprintf(stderr, "hmq_bench: the %d-module allocation structure does not build\n", sizes[k]);
      exit(1);
    }
    double worst = 0.0, sum = 0.0, per_iteration = 0.0;
    int worst_it = 0, bounded = 0, cases = 500;
    for (int i = 0; i < cases; i++) {
      float w[HMQ_LA_MAX_ROWS];
      hmq_scenario_alloc_wrench(&c, i, w);
      double best = 1e30;
      for (int rep = 0; rep < 20; rep++) { /* the least of 20: the call, not the machine's noise */
        hmq_alloc_work_init(&work);
        double t0 = now_ns();
        hmq_alloc_bounded(&c.alloc, &c.s, w, &work);
        double dt = now_ns() - t0;
        if (dt < best) best = dt;
      }
      sum += best;
      bounded += work.bounded;
      if (best > worst) worst = best;
      if (work.iterations > worst_it) worst_it = work.iterations;
      /* the cost of an iteration, from the long solves (their fixed part spread over many) */
      if (work.iterations >= 8 && best / work.iterations > per_iteration) per_iteration = best / work.iterations;
    }
    double step_worst = 0.0; /* one 500 Hz step: at most HMQ_ALLOC_STEP_ITER iterations */
    for (int i = 0; i < cases; i++) {
      float w[HMQ_LA_MAX_ROWS];
      hmq_scenario_alloc_wrench(&c, i, w);
      double best = 1e30;
      for (int rep = 0; rep < 20; rep++) {
        hmq_alloc_work_init(&work);
        work.max_iter = HMQ_ALLOC_STEP_ITER;
        double t0 = now_ns();
        hmq_alloc_bounded(&c.alloc, &c.s, w, &work);
        double dt = now_ns() - t0;
        if (dt < best) best = dt;
      }
      if (best > step_worst) step_worst = best;
    }
    printf("%s\n    {\"modules\": %d, \"rotors\": %d, \"dof\": %d, \"cases\": %d, \"bounded\": %d, "
           "\"cold_mean_ns\": %.0f, \"cold_max_ns\": %.0f, \"cold_max_iterations\": %d, \"per_iteration_ns\": %.0f, "
           "\"step_iterations\": %d, \"step_max_ns\": %.0f}",
           k ? "," : "", sizes[k], c.s.n_rotors, c.dof, cases, bounded, sum / cases, worst, worst_it, per_iteration,
           HMQ_ALLOC_STEP_ITER, step_worst);
  }
  printf("\n  ],\n");
}

int main(void) {
  static const int sizes[4] = {1, 2, 4, 8};
  printf("{\n  \"what\": \"host C timings of firmware/core (median of %d batches)\",\n", BATCHES);
  printf("  \"units\": {\"control_structure_ns\": \"ns\", \"control_module_ns\": \"ns\", \"configure_us\": \"us\", \"packet_ns\": \"ns\", \"module_step_ns\": \"ns\"},\n");
  printf("  \"config_bytes\": %u,\n  \"module_bytes\": %u,\n", (unsigned)sizeof(struct hmq_config),
         (unsigned)sizeof(struct hmq_module));
  bench_packets();
  printf("  \"module_step_ns\": %.1f,\n", bench_module_step());
  bench_allocation();
  printf("  \"cases\": [\n");
  int first = 1;
  for (int dof = 4; dof <= 6; dof++) {
    for (int k = 0; k < 4; k++) {
      int n = sizes[k];
      struct hmq_structure_spec spec;
      hmq_scenario_structure(n, dof, &spec);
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
