#include "hmq_world.h"

#include <math.h>
#include <stddef.h>
#include <string.h>
#include <time.h>

#include "hmq_rng.h"

#define CONTROL_US 2000
#define PHYSICS_SUBSTEPS 2
#define GRAVITY 9.81

/* ---- noise ---- */

static inline double uniform01(uint64_t s[4]) { return hmq_rng_uniform01(s); }

static inline double gaussian(uint64_t s[4]) { return hmq_rng_gaussian(s); }

void hmq_world_init(struct hmq_world *w, uint64_t seed) {
  /* everything but the step log, which is read only up to hist_count: its 4 MB stay untouched until
   * steps are logged (a session's set-up otherwise spent milliseconds faulting them in) */
  memset(w, 0, offsetof(struct hmq_world, hist));
  memset(&w->hist_head, 0, sizeof(*w) - offsetof(struct hmq_world, hist_head));
  hmq_rng_seed(w->rng, seed);
  hmq_radio_init(&w->radio, 0, seed);
  w->quat[0] = 1.0;
  w->held = true;
  w->rotor_tau_s = 0.03;
  /* the board samples its accelerometer at every physics step (1 kHz, as the firmware's sensor task) */
  w->vibration.lpf = hmq_lpf2_butterworth(1e6 * PHYSICS_SUBSTEPS / CONTROL_US, HMQ_BOARD_ACCEL_LPF_HZ);
}

/* ---- rigid body ---- */

static void rotation(const double q[4], double R[3][3]) {
  double a = q[0], b = q[1], c = q[2], d = q[3];
  R[0][0] = 1 - 2 * (c * c + d * d), R[0][1] = 2 * (b * c - a * d), R[0][2] = 2 * (b * d + a * c);
  R[1][0] = 2 * (b * c + a * d), R[1][1] = 1 - 2 * (b * b + d * d), R[1][2] = 2 * (c * d - a * b);
  R[2][0] = 2 * (b * d - a * c), R[2][1] = 2 * (c * d + a * b), R[2][2] = 1 - 2 * (b * b + c * c);
}

static void mv(const double M[3][3], const double v[3], double out[3]) {
  for (int i = 0; i < 3; i++) out[i] = M[i][0] * v[0] + M[i][1] * v[1] + M[i][2] * v[2];
}

static void mtv(const double M[3][3], const double v[3], double out[3]) {
  for (int i = 0; i < 3; i++) out[i] = M[0][i] * v[0] + M[1][i] * v[1] + M[2][i] * v[2];
}

static void cross(const double a[3], const double b[3], double out[3]) {
  out[0] = a[1] * b[2] - a[2] * b[1];
  out[1] = a[2] * b[0] - a[0] * b[2];
  out[2] = a[0] * b[1] - a[1] * b[0];
}

/* d omega / dt in S, eq. (euler): I^-1 (tau - omega x I omega) */
static void angular_acceleration(const struct hmq_world *w, const double om[3], const double torque[3],
                                 double alpha[3]) {
  double Iw[3], wxIw[3];
  mv(w->inertia, om, Iw);
  cross(om, Iw, wxIw);
  double tau[3] = {torque[0] - wxIw[0], torque[1] - wxIw[1], torque[2] - wxIw[2]};
  mv(w->inertia_inv, tau, alpha);
}

/* x = [pos vel quat omega], eqs. (newton) and (euler) with the wrench held over the step */
static void derivative(const struct hmq_world *w, const double x[13], const double wrench[6], double dx[13]) {
  double R[3][3], f[3];
  rotation(x + 6, R);
  mv(R, wrench, f);
  for (int i = 0; i < 3; i++) {
    dx[i] = x[3 + i];
    dx[3 + i] = f[i] / w->mass;
  }
  dx[5] -= GRAVITY;
  const double *q = x + 6, *om = x + 10;
  dx[6] = 0.5 * (-q[1] * om[0] - q[2] * om[1] - q[3] * om[2]);
  dx[7] = 0.5 * (q[0] * om[0] + q[2] * om[2] - q[3] * om[1]);
  dx[8] = 0.5 * (q[0] * om[1] + q[3] * om[0] - q[1] * om[2]);
  dx[9] = 0.5 * (q[0] * om[2] + q[1] * om[1] - q[2] * om[0]);
  angular_acceleration(w, om, wrench + 3, dx + 10);
}

/* on the floor the structure stays put until its rotors lift more than its weight */
static bool resting(const struct hmq_world *w, const double wrench[6]) {
  if (!w->has_ground || w->pos[2] > w->ground_z) return false;
  double R[3][3], f_W[3];
  rotation(w->quat, R);
  mv(R, wrench, f_W);
  return f_W[2] <= w->mass * GRAVITY;
}

/* ---- rotor failures: a stopped rotor gives nothing from its failure time on ---- */

static bool rotor_failed(const struct hmq_world *w, int c) {
  return w->rotor_fail_us[c] != 0 && w->now_us >= w->rotor_fail_us[c];
}

/* each rotor's thrust: the boards' chains (1 kHz, as the firmware's stabilizer), then the rotor lag */
static void rotor_step(struct hmq_world *w, double dt, uint64_t now_us) {
  double decay = exp(-dt / w->rotor_tau_s);
  for (int i = 0; i < w->n_modules; i++) {
    struct hmq_actuator *a = &w->act[i];
    double target[HMQ_ROTORS_PER_MODULE];
    if (w->testing[i]) /* the propeller test sets the motors itself */
      hmq_actuator_ratios(a, w->health[i].ratio, target);
    else
      hmq_actuator_targets(a, &w->u[HMQ_ROTORS_PER_MODULE * i], !w->motors_locked[i], w->armed[i], target);
    for (int j = 0; j < HMQ_ROTORS_PER_MODULE; j++) {
      int c = HMQ_ROTORS_PER_MODULE * i + j;
      double t = target[j] * w->thrust_gain[c];
      if (a->board == HMQ_BOARD_IDEAL) t = t > w->max_thrust[c] ? w->max_thrust[c] : t;
      t = t < 0.0 ? 0.0 : t;
      if (rotor_failed(w, c)) t = 0.0; /* stopped: it spins down with the rotor lag, whatever it is told */
      w->thrust[c] = t + (w->thrust[c] - t) * decay;
    }
    hmq_battery_step(a, &w->thrust[HMQ_ROTORS_PER_MODULE * i], dt, now_us);
  }
}

static void physics_step(struct hmq_world *w, double dt, uint64_t now_us) {
  double wrench[6] = {0};
  rotor_step(w, dt, now_us);
  for (int c = 0; c < w->n_rotors; c++)
    for (int r = 0; r < 6; r++) wrench[r] += w->A[r][c] * w->thrust[c];
  w->on_ground = resting(w, wrench);
  if (w->on_ground) return;
  double x[13], k[4][13], tmp[13];
  memcpy(x, w->pos, sizeof(w->pos));
  memcpy(x + 3, w->vel, sizeof(w->vel));
  memcpy(x + 6, w->quat, sizeof(w->quat));
  memcpy(x + 10, w->omega, sizeof(w->omega));
  static const double stage[4] = {0.0, 0.5, 0.5, 1.0};
  for (int s = 0; s < 4; s++) {
    for (int i = 0; i < 13; i++) tmp[i] = s == 0 ? x[i] : x[i] + stage[s] * dt * k[s - 1][i];
    derivative(w, tmp, wrench, k[s]);
  }
  for (int i = 0; i < 13; i++) x[i] += dt / 6.0 * (k[0][i] + 2 * k[1][i] + 2 * k[2][i] + k[3][i]);
  double n = sqrt(x[6] * x[6] + x[7] * x[7] + x[8] * x[8] + x[9] * x[9]);
  for (int i = 6; i < 10; i++) x[i] /= n;
  memcpy(w->pos, x, sizeof(w->pos));
  memcpy(w->vel, x + 3, sizeof(w->vel));
  memcpy(w->quat, x + 6, sizeof(w->quat));
  memcpy(w->omega, x + 10, sizeof(w->omega));
  if (w->has_ground && w->pos[2] < w->ground_z) { /* touch-down: inelastic, the floor stops it */
    w->pos[2] = w->ground_z;
    for (int i = 0; i < 3; i++) w->impact_dv[i] -= w->vel[i];
    memset(w->vel, 0, sizeof(w->vel));
    memset(w->omega, 0, sizeof(w->omega));
  }
}

/* ---- sensors: at each module's board, in the module's own frame ---- */

/*
 * What every board of the structure reads alike at one instant: the rotation, and the specific force at
 * the centre of mass with the angular acceleration (m/s^2 and rad/s^2, in S) of the flying rigid body
 * (the rotors' force over the mass; alpha from their torque now). Computed once per control step for
 * all the modules: nothing changes between their sensors' samples.
 */
struct body_now {
  double R[3][3];
  bool still;                     /* held on its stand or resting on the floor */
  double f_com[3], alpha[3];      /* when flying */
};

static void body_now(const struct hmq_world *w, struct body_now *b) {
  rotation(w->quat, b->R);
  b->still = w->held || w->on_ground;
  if (b->still) return;
  double wrench[6] = {0};
  for (int k = 0; k < 6; k++)
    for (int c = 0; c < w->n_rotors; c++) wrench[k] += w->A[k][c] * w->thrust[c];
  angular_acceleration(w, w->omega, wrench + 3, b->alpha);
  for (int k = 0; k < 3; k++) b->f_com[k] = wrench[k] / w->mass;
}

/* the specific force (what an accelerometer reads, m/s^2, in S) at the point r (m, in S, from the centre
 * of mass) of the flying rigid body: f_COM + alpha x r + omega x (omega x r) */
static void specific_force_at(const struct hmq_world *w, const struct body_now *b, const double r[3], double f_S[3]) {
  double tangential[3], wxr[3], centripetal[3];
  cross(b->alpha, r, tangential);
  cross(w->omega, r, wxr);
  cross(w->omega, wxr, centripetal);
  for (int k = 0; k < 3; k++) f_S[k] = b->f_com[k] + tangential[k] + centripetal[k];
}

/* module i's gyro and accelerometer with the rotors' vibration vib (m/s^2, its frame) */
static void sense_with(struct hmq_world *w, const struct body_now *b, int i, const double vib[3], struct hmq_vec *gyro,
                       struct hmq_vec *accel) {
  double f_S[3], g[3], a[3];
  if (b->still) { /* the stand or the floor holds it still: the same at every board */
    const double up[3] = {0.0, 0.0, GRAVITY};
    mtv(b->R, up, f_S);
  } else {
    specific_force_at(w, b, w->board_S[i], f_S);
  }
  if (w->impact_dv[0] != 0.0 || w->impact_dv[1] != 0.0 || w->impact_dv[2] != 0.0) {
    double dv_S[3]; /* the impact, spread over the control step that felt it */
    mtv(b->R, w->impact_dv, dv_S);
    for (int k = 0; k < 3; k++) f_S[k] += dv_S[k] / (CONTROL_US * 1e-6);
  }
  mtv(w->R_SM[i], w->omega, g);
  mtv(w->R_SM[i], f_S, a);
  for (int k = 0; k < 3; k++) {
    g[k] += w->gyro_bias[i][k] + (w->gyro_noise > 0.0 ? w->gyro_noise * gaussian(w->rng) : 0.0);
    a[k] += vib[k] + w->accel_bias[i][k] +
            (w->accel_noise > 0.0 ? w->accel_noise * gaussian(w->rng) : 0.0);
  }
  *gyro = hmq_mkvec((float)g[0], (float)g[1], (float)g[2]);
  *accel = hmq_mkvec((float)a[0], (float)a[1], (float)a[2]);
}

/* what the module's controller reads: the vibration through the board's low-pass */
static void sense(struct hmq_world *w, const struct body_now *b, int i, struct hmq_vec *gyro, struct hmq_vec *accel) {
  sense_with(w, b, i, w->vibration.out[i], gyro, accel);
}

void hmq_world_sense(struct hmq_world *w, int module, double gyro[3], double accel[3]) {
  if (module < 0 || module >= w->n_modules) return;
  struct hmq_vec g, a;
  struct body_now b;
  body_now(w, &b);
  sense(w, &b, module, &g, &a);
  gyro[0] = g.x, gyro[1] = g.y, gyro[2] = g.z;
  accel[0] = a.x, accel[1] = a.y, accel[2] = a.z;
}

static uint64_t local_us(const struct hmq_world *w, int i, uint64_t host_us) {
  return (uint64_t)(w->boot_us[i] + (1.0 + w->drift[i]) * (double)host_us);
}

/* this thread's CPU time: what the code between two readings cost, whatever else the machine ran meanwhile
 * (the wall clock counted every moment the process was off its core as the modules' work) */
static uint64_t cpu_ns(void) {
  struct timespec t;
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &t);
  return (uint64_t)t.tv_sec * 1000000000ull + (uint64_t)t.tv_nsec;
}

/*
 * The CPU time of one call between the readings t0 (taken just before it) and t1 (just after), less the
 * clock's own share: an empty interval read at once, the same two halves of two readings. That share is
 * about 1 us here (a system call: this clock has no vDSO), more than a module step, so it is measured at
 * every call rather than assumed. A call's figure may come out below 0 by the jitter; the sums are modulo
 * 2^64, so they are exact as long as the total is not.
 */
static uint64_t cpu_of_call_ns(uint64_t t0, uint64_t t1) {
  uint64_t e0 = cpu_ns(), e1 = cpu_ns();
  return (t1 - t0) - (e1 - e0);
}

/* each module's 1 kHz stabilizer step as far as its propeller test goes (before the physics' 1 ms): the test
 * takes the step when it runs, sampling the board's accelerometer (g, as the firmware's driver hands it over) */
static void health_steps(struct hmq_world *w) {
  struct body_now b;
  bool looked = false;
  for (int i = 0; i < w->n_modules; i++) {
    const struct hmq_health *idle = &w->health[i];
    if (idle->state == HMQ_HEALTH_IDLE && !idle->start_prop_test) continue; /* the common case, without a call */
    if (!hmq_health_runs(&w->health[i])) continue;
    if (!looked) body_now(w, &b), looked = true;
    struct hmq_vec gyro, accel;
    sense_with(w, &b, i, w->vibration.raw[i], &gyro, &accel);
    const float acc_g[3] = {accel.x / (float)GRAVITY, accel.y / (float)GRAVITY, accel.z / (float)GRAVITY};
    hmq_health_step(&w->health[i], acc_g);
    w->testing[i] = 1; /* its motors are the test's for the rest of this control step */
  }
}

/* one control step at w->next_step_us; returns whether a module has a packet to send */
static bool control_step(struct hmq_world *w, struct hmq_module *const *modules) {
  w->now_us = w->next_step_us;
  double command[HMQ_MAX_ROTORS];
  bool any_tx = false, any_thrust = false;
  struct body_now b;
  body_now(w, &b);
  for (int i = 0; i < w->n_modules; i++) {
    struct hmq_vec gyro, accel;
    float forces[HMQ_ROTORS_PER_MODULE];
    const struct hmq_health *h = &w->health[i];
    w->testing[i] = h->state != HMQ_HEALTH_IDLE || h->start_prop_test;
    if (w->testing[i]) { /* the propeller test has the loop: no runtime step; the log has the test's ratios */
      w->armed[i] = 0;
      for (int j = 0; j < HMQ_ROTORS_PER_MODULE; j++) {
        const double *k = w->act[i].cfg_curve[j], r = (double)h->ratio[j] / 65535.0;
        command[HMQ_ROTORS_PER_MODULE * i + j] = k[0] + r * (k[1] + r * k[2]);
        any_thrust |= h->ratio[j] > 0;
      }
      any_tx |= modules[i]->tx_count > 0;
      continue;
    }
    sense(w, &b, i, &gyro, &accel);
    hmq_module_set_motors_allowed(modules[i], !w->motors_locked[i]); /* the platform's word, as a board's supervisor */
    uint64_t t0 = w->time_modules ? cpu_ns() : 0;
    hmq_module_step(modules[i], local_us(w, i, w->now_us), gyro, accel, forces);
    if (w->time_modules) {
      w->module_step_ns += cpu_of_call_ns(t0, cpu_ns());
      w->module_steps++;
    }
    uint8_t mode = modules[i]->mode;
    w->armed[i] = w->arm_with_mode ? (mode >= HMQ_MODE_ARMED && mode <= HMQ_MODE_FAILSAFE) : !w->motors_locked[i];
    for (int j = 0; j < HMQ_ROTORS_PER_MODULE; j++) {
      int c = HMQ_ROTORS_PER_MODULE * i + j;
      w->u[c] = forces[j];
      /* the log's commanded thrust: what the module asks for, through the curve it was configured with */
      const double *k = w->act[i].cfg_curve[j];
      command[c] = w->motors_locked[i] ? 0.0 : k[0] + (double)forces[j] * (k[1] + (double)forces[j] * k[2]);
      any_thrust |= w->motors_locked[i] ? false : forces[j] > 0.0f;
    }
    any_tx |= modules[i]->tx_count > 0;
  }
  memset(w->impact_dv, 0, sizeof(w->impact_dv)); /* every module has felt it */
  if (w->held && any_thrust) w->held = false;
  if (!w->held)
    for (int s = 0; s < PHYSICS_SUBSTEPS; s++) {
      health_steps(w);
      physics_step(w, CONTROL_US * 1e-6 / PHYSICS_SUBSTEPS, w->now_us + (uint64_t)(s * CONTROL_US / PHYSICS_SUBSTEPS));
      hmq_vibration_sample(&w->vibration, w->n_rotors, w->thrust, w->max_thrust, CONTROL_US * 1e-6 / PHYSICS_SUBSTEPS,
                           true);
    }
  w->next_step_us += CONTROL_US;
  struct hmq_world_step *h = &w->hist[w->hist_head];
  h->t_us = w->next_step_us;
  memcpy(h->pos, w->pos, sizeof(h->pos));
  memcpy(h->quat, w->quat, sizeof(h->quat));
  for (int c = 0; c < w->n_rotors; c++) h->command[c] = (float)command[c];
  const struct hmq_quat *q = &modules[0]->att_ref;
  h->att_ref[0] = q->w, h->att_ref[1] = q->x, h->att_ref[2] = q->y, h->att_ref[3] = q->z;
  h->ref_pos[0] = modules[0]->ref.pos.x, h->ref_pos[1] = modules[0]->ref.pos.y, h->ref_pos[2] = modules[0]->ref.pos.z;
  h->mode0 = modules[0]->mode;
  for (int i = 0; i < w->n_modules; i++) h->vbat[i] = (float)w->act[i].battery.voltage;
  w->hist_head = (w->hist_head + 1) % HMQ_WORLD_HISTORY;
  if (w->hist_count < HMQ_WORLD_HISTORY) w->hist_count++;
  w->total_steps++;
  return any_tx;
}

int hmq_world_run(struct hmq_world *w, struct hmq_module *const *modules, uint64_t until_us) {
  int steps = 0;
  while (w->next_step_us <= until_us) {
    bool tx = control_step(w, modules);
    steps++;
    if (tx) break;
  }
  return steps;
}

/* ---- the radio (hmq_radio.h) ---- */

void hmq_world_send(struct hmq_world *w, int module, const uint8_t *pkt, size_t len, uint64_t now_us) {
  hmq_radio_send(&w->radio, module, pkt, len, now_us);
}

void hmq_world_broadcast(struct hmq_world *w, const uint8_t *pkt, size_t len, uint64_t now_us) {
  hmq_radio_broadcast(&w->radio, -1, pkt, len, now_us);
}

void hmq_world_broadcast_on(struct hmq_world *w, int radio, const uint8_t *pkt, size_t len, uint64_t now_us) {
  if (radio >= 0) hmq_radio_broadcast(&w->radio, radio, pkt, len, now_us);
}

/*
 * Events in time order: a packet reaching a module, one reaching the host (the
 * run stops for it), a transaction starting on a radio, a control step. At one
 * instant deliveries come first, then the step, then the radio, so a module
 * steps with what has arrived and the radio carries what the step sent.
 */
int hmq_world_run_radio(struct hmq_world *w, struct hmq_module *const *modules, uint64_t until_us) {
  struct hmq_radio *r = &w->radio;
  r->n_modules = (uint32_t)w->n_modules;
  int steps = 0;
  uint8_t out[HMQ_PROTO_MTU];
  for (;;) {
    int d = hmq_radio_earliest(r->down, r->n_down), u = hmq_radio_earliest(r->up, r->n_up);
    uint64_t t_down = d >= 0 ? r->down[d].at_us : UINT64_MAX, t_up = u >= 0 ? r->up[u].at_us : UINT64_MAX;
    uint64_t t_step = w->next_step_us, t_radio = hmq_radio_next_start_us(r);
    if (t_down <= t_step && t_down <= t_up && t_down <= t_radio && t_down <= until_us) {
      struct hmq_radio_packet *p = &r->down[d];
      uint64_t t0 = w->time_modules ? cpu_ns() : 0;
      hmq_module_receive(modules[p->module], p->data, p->len, local_us(w, p->module, p->at_us));
      if (w->time_modules) {
        w->module_rx_ns += cpu_of_call_ns(t0, cpu_ns());
        w->module_rx++;
      }
      hmq_radio_take(r->down, &r->n_down, d);
      continue;
    }
    if (t_up <= t_step && t_up <= t_radio && t_up <= until_us) { /* the host has a packet */
      w->now_us = t_up > w->now_us ? t_up : w->now_us;
      return steps;
    }
    if (t_radio < t_step && t_radio <= until_us) {
      hmq_radio_start_next(r);
      continue;
    }
    if (t_step > until_us) break;
    if (control_step(w, modules)) {
      for (int i = 0; i < w->n_modules; i++) {
        size_t len;
        while ((len = hmq_module_pop_tx(modules[i], out)) > 0) hmq_radio_module_send(r, i, out, len, w->now_us);
      }
    }
    steps++;
  }
  if (until_us > w->now_us) w->now_us = until_us;
  return steps;
}

size_t hmq_world_host_pop(struct hmq_world *w, uint64_t now_us, uint8_t *out, int *module) {
  return hmq_radio_host_pop(&w->radio, now_us, out, module);
}

void hmq_traj_sample_positions(const struct hmq_traj *t, const double *times, int n, double *out) {
  struct hmq_reference r;
  for (int k = 0; k < n; k++) {
    hmq_traj_eval(t, (float)times[k], &r);
    out[3 * k] = r.pos.x, out[3 * k + 1] = r.pos.y, out[3 * k + 2] = r.pos.z;
  }
}

unsigned long hmq_world_sizeof(void) { return (unsigned long)sizeof(struct hmq_world); }

/* ---- for a firmware in the loop (hmq_sitl.c): the world without the modules' steps ---- */

void hmq_world_sense_module(struct hmq_world *w, int module, double gyro[3], double accel[3]) {
  struct hmq_vec g, a;
  struct body_now b;
  body_now(w, &b);
  sense(w, &b, module, &g, &a);
  gyro[0] = g.x, gyro[1] = g.y, gyro[2] = g.z;
  accel[0] = a.x, accel[1] = a.y, accel[2] = a.z;
}

uint64_t hmq_world_local_us(const struct hmq_world *w, int module, uint64_t host_us) { return local_us(w, module, host_us); }

double hmq_world_uniform(struct hmq_world *w) { return uniform01(w->rng); }

void hmq_world_physics(struct hmq_world *w, const float *u, double dt_s) {
  bool any_thrust = false;
  for (int c = 0; c < w->n_rotors; c++) {
    w->u[c] = u[c];
    any_thrust |= u[c] > 0.0f;
  }
  /* the firmware's ratios carry its supervisor's idle thrust already: the boards' chains add none */
  for (int i = 0; i < w->n_modules; i++) w->armed[i] = 0;
  if (w->held && any_thrust) w->held = false;
  if (w->held) return;
  physics_step(w, dt_s, w->now_us);
  /* the rotors shake the boards, on the floor too (the firmware's propeller test listens for that); unfiltered:
   * the firmware's own driver filters what its accelerometer reads */
  hmq_vibration_sample(&w->vibration, w->n_rotors, w->thrust, w->max_thrust, dt_s, false);
}

void hmq_world_log_step(struct hmq_world *w, uint64_t t_us, const double *command, uint8_t mode0, const float ref_pos[3]) {
  struct hmq_world_step *h = &w->hist[w->hist_head];
  h->t_us = t_us;
  memcpy(h->pos, w->pos, sizeof(h->pos));
  memcpy(h->quat, w->quat, sizeof(h->quat));
  for (int c = 0; c < w->n_rotors; c++) h->command[c] = (float)command[c];
  h->att_ref[0] = 1.0f, h->att_ref[1] = h->att_ref[2] = h->att_ref[3] = 0.0f; /* the firmware does not log it */
  memcpy(h->ref_pos, ref_pos, sizeof(h->ref_pos));
  h->mode0 = mode0;
  w->hist_head = (w->hist_head + 1) % HMQ_WORLD_HISTORY;
  if (w->hist_count < HMQ_WORLD_HISTORY) w->hist_count++;
  w->total_steps++;
}

const struct hmq_world_step *hmq_world_at(const struct hmq_world *w, uint64_t t_us) {
  /* newest first: motion capture asks for the recent past */
  for (uint32_t k = 0; k < w->hist_count; k++) {
    const struct hmq_world_step *h = &w->hist[(w->hist_head + HMQ_WORLD_HISTORY - 1 - k) % HMQ_WORLD_HISTORY];
    if (h->t_us <= t_us) return h;
  }
  return NULL;
}

/* ---- a medium modelled outside this file (the CAN bus, sim/can_network.py) ----
 * That model decides when each packet arrives; here it is handed to the modules at exactly that host
 * time (on their own clocks), and what the modules send is handed out with the time of the step that
 * produced it. The radio above is not involved. */

void hmq_world_deliver(struct hmq_world *w, struct hmq_module *const *modules, uint32_t module_mask, const uint8_t *pkt,
                       size_t len, uint64_t at_us) {
  for (int i = 0; i < w->n_modules; i++)
    if (module_mask & (1u << i)) hmq_module_receive(modules[i], pkt, len, local_us(w, i, at_us));
}

size_t hmq_world_pop_sent(struct hmq_world *w, struct hmq_module *const *modules, uint8_t *out, int *module,
                          uint64_t *at_us) {
  for (int i = 0; i < w->n_modules; i++) {
    size_t len = hmq_module_pop_tx(modules[i], out);
    if (len > 0) {
      *module = i;
      *at_us = w->now_us; /* the step that queued it: hmq_world_run stops right after it */
      return len;
    }
  }
  return 0;
}
