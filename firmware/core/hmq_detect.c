#include "hmq_detect.h"

#include <string.h>

void hmq_detect_reset(struct hmq_detect *d) {
  memset(d, 0, sizeof(*d));
  for (int j = 0; j < HMQ_ROTORS_PER_MODULE; j++) d->effectiveness[j] = 1.0f;
}

/* the inverse of a symmetric positive definite 3 x 3 (an inertia) by its adjugate */
static struct hmq_mat33 inverse(struct hmq_mat33 a) {
  const float(*m)[3] = a.m;
  struct hmq_mat33 r;
  r.m[0][0] = m[1][1] * m[2][2] - m[1][2] * m[2][1];
  r.m[0][1] = m[0][2] * m[2][1] - m[0][1] * m[2][2];
  r.m[0][2] = m[0][1] * m[1][2] - m[0][2] * m[1][1];
  r.m[1][0] = m[1][2] * m[2][0] - m[1][0] * m[2][2];
  r.m[1][1] = m[0][0] * m[2][2] - m[0][2] * m[2][0];
  r.m[1][2] = m[0][2] * m[1][0] - m[0][0] * m[1][2];
  r.m[2][0] = m[1][0] * m[2][1] - m[1][1] * m[2][0];
  r.m[2][1] = m[0][1] * m[2][0] - m[0][0] * m[2][1];
  r.m[2][2] = m[0][0] * m[1][1] - m[0][1] * m[1][0];
  float det = m[0][0] * r.m[0][0] + m[0][1] * r.m[1][0] + m[0][2] * r.m[2][0];
  return hmq_mscl(1.0f / det, r); /* the structure's build checked the inertia positive definite */
}

/* a first-order low-pass step of gain k = dt / (tau + dt), the gain computed once per step for its tau */
static float lowpass(float y, float x, float k) { return y + k * (x - y); }

/* the residual is taken in noise scales: 1 / each row's scale */
static const float inv_noise[6] = {1.0f / HMQ_DETECT_NOISE_ACCEL, 1.0f / HMQ_DETECT_NOISE_ACCEL,
                                   1.0f / HMQ_DETECT_NOISE_ACCEL, 1.0f / HMQ_DETECT_NOISE_ALPHA,
                                   1.0f / HMQ_DETECT_NOISE_ALPHA, 1.0f / HMQ_DETECT_NOISE_ALPHA};

/* rotor c's signature per newton, scaled by the noise: [A_f e_c / M + alpha_c x b; alpha_c] ./ noise with
 * alpha_c = I^-1 A_tau e_c and b the board's place in S (its accelerometer reads the lever arm too); kept as
 * its direction (a unit vector, zero for a rotor that moves nothing) and its length */
static void signature(const struct hmq_structure *s, const struct hmq_mat33 *I_inv, struct hmq_vec board, int c,
                      float dir[6], float *norm) {
  struct hmq_vec tau = hmq_mkvec(s->A[3][c], s->A[4][c], s->A[5][c]);
  struct hmq_vec alpha = hmq_mvmul(*I_inv, tau);
  struct hmq_vec lever = hmq_vcross(alpha, board);
  float sig[6] = {(s->A[0][c] / s->mass + lever.x) / HMQ_DETECT_NOISE_ACCEL,
                  (s->A[1][c] / s->mass + lever.y) / HMQ_DETECT_NOISE_ACCEL,
                  (s->A[2][c] / s->mass + lever.z) / HMQ_DETECT_NOISE_ACCEL,
                  alpha.x / HMQ_DETECT_NOISE_ALPHA, alpha.y / HMQ_DETECT_NOISE_ALPHA, alpha.z / HMQ_DETECT_NOISE_ALPHA};
  float ss = 0.0f;
  for (int k = 0; k < 6; k++) ss += sig[k] * sig[k];
  *norm = sqrtf(ss);
  float inv = *norm > 0.0f ? 1.0f / *norm : 0.0f;
  for (int k = 0; k < 6; k++) dir[k] = sig[k] * inv;
}

/* the module's board (its centre, where its IMU is) in S: the mean of its four rotors (at (+-d, +-d, 0)) */
static struct hmq_vec board_in_S(const struct hmq_structure *s, int module) {
  struct hmq_vec sum = hmq_vzero();
  for (int j = 0; j < HMQ_ROTORS_PER_MODULE; j++) sum = hmq_vadd(sum, s->rotor_pos[HMQ_ROTORS_PER_MODULE * module + j]);
  return hmq_vscl(1.0f / HMQ_ROTORS_PER_MODULE, sum);
}

uint8_t hmq_detect_step(struct hmq_detect *d, const struct hmq_structure *s, int module, uint32_t failed,
                        struct hmq_vec omega, struct hmq_vec accel_S, const float *u, float dt_s) {
  int n = s->n_rotors;
  if (!(dt_s > 0.0f) || dt_s > 0.05f || !hmq_visfinite(omega) || !hmq_visfinite(accel_S)) return 0;
  if (!d->running) { /* start from what is commanded now: no step at the start */
    hmq_detect_reset(d);
    d->running = true;
    d->I_inv = inverse(s->inertia);
    d->board = board_in_S(s, module);
    d->inv_mass = 1.0f / s->mass;
    for (int c = 0; c < n; c++) signature(s, &d->I_inv, d->board, c, d->sig_dir[c], &d->sig_norm[c]);
    for (int c = 0; c < n; c++) d->u_lag[c] = u[c];
    d->prev_omega = omega;
    return 0;
  }
  d->time_s += dt_s;
  const float k_rotor = dt_s / (HMQ_DETECT_ROTOR_TAU + dt_s);
  const float k_fast = dt_s / (HMQ_DETECT_FAST_TAU + dt_s);
  /* predicted: the force and torque of the lagged commands, A u_l (the same sums in the same order, kept in
   * registers). A rotor out of the allocation gives nothing from now on (it stopped, which is why it is
   * out): its lagged command decaying instead looked like another rotor of the module stopping */
  struct hmq_vec force = hmq_vzero(), torque = hmq_vzero();
  for (int c = 0; c < n; c++) {
    float ul = ((failed >> c) & 1u) ? 0.0f : d->u_lag[c] + k_rotor * (u[c] - d->u_lag[c]);
    d->u_lag[c] = ul;
    force = hmq_vadd(force, hmq_mkvec(s->A[0][c] * ul, s->A[1][c] * ul, s->A[2][c] * ul));
    torque = hmq_vadd(torque, hmq_mkvec(s->A[3][c] * ul, s->A[4][c] * ul, s->A[5][c] * ul));
  }
  struct hmq_vec Iw = hmq_mvmul(s->inertia, omega);
  struct hmq_vec alpha_p = hmq_mvmul(d->I_inv, hmq_vsub(torque, hmq_vcross(omega, Iw)));
  /* at the board b: a_com + alpha x b + omega x (omega x b) */
  struct hmq_vec lever = hmq_vadd(hmq_vcross(alpha_p, d->board), hmq_vcross(omega, hmq_vcross(omega, d->board)));
  struct hmq_vec a_b = hmq_vadd(hmq_vscl(d->inv_mass, force), lever);
  float pred[6] = {a_b.x, a_b.y, a_b.z, alpha_p.x, alpha_p.y, alpha_p.z};
  /* measured */
  struct hmq_vec alpha_m = hmq_vscl(1.0f / dt_s, hmq_vsub(omega, d->prev_omega));
  d->prev_omega = omega;
  float meas[6] = {accel_S.x, accel_S.y, accel_S.z, alpha_m.x, alpha_m.y, alpha_m.z};
  float r[6], res[6], rr = 0.0f;
  for (int k = 0; k < 6; k++) {
    d->meas[k] = lowpass(d->meas[k], meas[k], k_fast);
    d->pred[k] = lowpass(d->pred[k], pred[k], k_fast);
    res[k] = d->meas[k] - d->pred[k];
    r[k] = (res[k] - d->slow[k]) * inv_noise[k];
    rr += r[k] * r[k];
  }

  /*
   * The single rotor that explains r best, as hmq_detect.h defines it, without a division per rotor.
   * Rotor c's s_c is its signature times its lagged thrust: s_c = un dir_c with un = u_lag,c |sig_c| and
   * dir_c the unit direction, so with p = dir_c . r:
   *   s_c . r = un p,   s_c . s_c = un^2,   d_c = -(s_c . r) / (s_c . s_c) = -p / un,
   *   explained_c = 1 - |r + d_c s_c|^2 / |r|^2 = (s_c . r)^2 / (s_c . s_c) / |r|^2 = p^2 / |r|^2,
   *   signal_c = d_c |s_c| = |p| (for a candidate, s_c . r < 0).
   * A candidate has s_c . r < 0 and s_c . s_c > 0, and |r|^2 is common to all, so the best explained is
   * the largest p^2 and only that rotor's d, explained and signal are computed. The same test as
   * computing each s_c, d_c and explained_c, with no division per rotor (3 before) and 10 multiplications
   * (19 before); the results differ only by float rounding (two rotors whose explained_c agree to a
   * few parts in 10^7 may swap places). No best when |r|^2 is 0 (nothing to explain) or not finite
   * (before, every explained_c was then 0 or NaN).
   */
  int best = -1;
  float best_p = 0.0f, best_p2 = 0.0f, best_un = 0.0f;
  if (rr > 0.0f && isfinite(rr)) {
    for (int c = 0; c < n; c++) {
      if ((failed >> c) & 1u) continue;
      const float *dir = d->sig_dir[c];
      float p = dir[0] * r[0] + dir[1] * r[1] + dir[2] * r[2] + dir[3] * r[3] + dir[4] * r[4] + dir[5] * r[5];
      float un = d->u_lag[c] * d->sig_norm[c];
      if (un * p < 0.0f && un * un > 0.0f && p * p > best_p2) { /* a candidate, and the best so far */
        best = c;
        best_p = p;
        best_p2 = p * p;
        best_un = un;
      }
    }
  }
  float best_deficit = 0.0f, best_explained = 0.0f, best_snr = 0.0f;
  if (best >= 0) {
    best_deficit = -best_p / best_un;
    best_explained = best_p2 / rr;
    best_snr = fabsf(best_p);
  }
  /* the baseline follows the residual: quickly for its first fill, then slowly, and not at all while a
   * rotor looks stopped. (It used to follow quickly for the whole settling time: a rotor that stopped
   * then went into it and was never found.) */
  bool looks_stopped = best >= 0 && best_deficit >= HMQ_DETECT_MIN_DEFICIT && best_deficit <= HMQ_DETECT_MAX_DEFICIT &&
                       best_explained >= HMQ_DETECT_MIN_EXPLAINED && best_snr >= HMQ_DETECT_MIN_SNR;
  if (d->time_s < HMQ_DETECT_FILL_S || !looks_stopped) {
    float slow_tau = d->time_s < HMQ_DETECT_FILL_S ? HMQ_DETECT_FILL_TAU : HMQ_DETECT_SLOW_TAU;
    float k_slow = dt_s / (slow_tau + dt_s);
    for (int k = 0; k < 6; k++) d->slow[k] = lowpass(d->slow[k], res[k], k_slow);
  }
  uint8_t newly = 0;
  int first = HMQ_ROTORS_PER_MODULE * module;
  for (int j = 0; j < HMQ_ROTORS_PER_MODULE; j++) {
    int c = first + j;
    bool suspect = d->time_s >= HMQ_DETECT_SETTLE_S && best == c && looks_stopped;
    d->effectiveness[j] = best == c ? hmq_clampf(1.0f - best_deficit, 0.0f, 1.0f) : 1.0f;
    d->held_s[j] = suspect ? d->held_s[j] + dt_s : 0.0f;
    if (d->held_s[j] >= HMQ_DETECT_CONFIRM_S && !((d->detected >> j) & 1u)) {
      d->detected |= (uint8_t)(1u << j);
      newly |= (uint8_t)(1u << j);
    }
  }
  return newly;
}
