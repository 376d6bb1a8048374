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

static float lowpass(float y, float x, float dt, float tau) { return y + (dt / (tau + dt)) * (x - y); }

/* rotor c's signature per newton, scaled by the noise: [A_f e_c / M + alpha_c x b; alpha_c] ./ noise with
 * alpha_c = I^-1 A_tau e_c and b the board's place in S (its accelerometer reads the lever arm too) */
static void signature(const struct hmq_structure *s, const struct hmq_mat33 *I_inv, struct hmq_vec board, int c,
                      float out[6]) {
  struct hmq_vec tau = hmq_mkvec(s->A[3][c], s->A[4][c], s->A[5][c]);
  struct hmq_vec alpha = hmq_mvmul(*I_inv, tau);
  struct hmq_vec lever = hmq_vcross(alpha, board);
  out[0] = (s->A[0][c] / s->mass + lever.x) / HMQ_DETECT_NOISE_ACCEL;
  out[1] = (s->A[1][c] / s->mass + lever.y) / HMQ_DETECT_NOISE_ACCEL;
  out[2] = (s->A[2][c] / s->mass + lever.z) / HMQ_DETECT_NOISE_ACCEL;
  out[3] = alpha.x / HMQ_DETECT_NOISE_ALPHA;
  out[4] = alpha.y / HMQ_DETECT_NOISE_ALPHA;
  out[5] = alpha.z / HMQ_DETECT_NOISE_ALPHA;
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
    for (int c = 0; c < n; c++) signature(s, &d->I_inv, d->board, c, d->sig[c]);
    for (int c = 0; c < n; c++) d->u_lag[c] = u[c];
    d->prev_omega = omega;
    return 0;
  }
  d->time_s += dt_s;
  float a = dt_s / (HMQ_DETECT_ROTOR_TAU + dt_s);
  /* a rotor out of the allocation gives nothing from now on (it stopped, which is why it is out): its
   * lagged command decaying instead looked like another rotor of the module stopping */
  for (int c = 0; c < n; c++) d->u_lag[c] = ((failed >> c) & 1u) ? 0.0f : d->u_lag[c] + a * (u[c] - d->u_lag[c]);

  /* predicted: the wrench of the lagged commands */
  float w[6] = {0.0f};
  for (int c = 0; c < n; c++)
    for (int r = 0; r < 6; r++) w[r] += s->A[r][c] * d->u_lag[c];
  struct hmq_vec Iw = hmq_mvmul(s->inertia, omega);
  struct hmq_vec tau = hmq_vsub(hmq_mkvec(w[3], w[4], w[5]), hmq_vcross(omega, Iw));
  struct hmq_vec alpha_p = hmq_mvmul(d->I_inv, tau);
  /* at the board b: a_com + alpha x b + omega x (omega x b) */
  struct hmq_vec lever = hmq_vadd(hmq_vcross(alpha_p, d->board), hmq_vcross(omega, hmq_vcross(omega, d->board)));
  float pred[6] = {w[0] / s->mass + lever.x, w[1] / s->mass + lever.y, w[2] / s->mass + lever.z,
                   alpha_p.x, alpha_p.y, alpha_p.z};
  /* measured */
  struct hmq_vec alpha_m = hmq_vscl(1.0f / dt_s, hmq_vsub(omega, d->prev_omega));
  d->prev_omega = omega;
  float meas[6] = {accel_S.x, accel_S.y, accel_S.z, alpha_m.x, alpha_m.y, alpha_m.z};
  float r[6], res[6];
  static const float noise[6] = {HMQ_DETECT_NOISE_ACCEL, HMQ_DETECT_NOISE_ACCEL, HMQ_DETECT_NOISE_ACCEL,
                                 HMQ_DETECT_NOISE_ALPHA, HMQ_DETECT_NOISE_ALPHA, HMQ_DETECT_NOISE_ALPHA};
  for (int k = 0; k < 6; k++) {
    d->meas[k] = lowpass(d->meas[k], meas[k], dt_s, HMQ_DETECT_FAST_TAU);
    d->pred[k] = lowpass(d->pred[k], pred[k], dt_s, HMQ_DETECT_FAST_TAU);
    res[k] = d->meas[k] - d->pred[k];
    r[k] = (res[k] - d->slow[k]) / noise[k];
  }
  float rr = 0.0f;
  for (int k = 0; k < 6; k++) rr += r[k] * r[k];

  /* the single rotor that explains r best */
  int best = -1;
  float best_explained = 0.0f, best_deficit = 0.0f, best_snr = 0.0f;
  for (int c = 0; c < n; c++) {
    if ((failed >> c) & 1u) continue;
    float ss = 0.0f, sr = 0.0f, u = d->u_lag[c];
    for (int k = 0; k < 6; k++) {
      float sk = d->sig[c][k] * u;
      ss += sk * sk;
      sr += sk * r[k];
    }
    if (!(ss > 0.0f)) continue;
    float deficit = -sr / ss;
    float explained = rr > 0.0f ? (sr * sr / ss) / rr : 0.0f; /* 1 - |r + d s|^2 / |r|^2 */
    if (sr < 0.0f && explained > best_explained) {
      best = c;
      best_explained = explained;
      best_deficit = deficit;
      best_snr = deficit * sqrtf(ss);
    }
  }
  /* the baseline follows the residual: quickly for its first fill, then slowly, and not at all while a
   * rotor looks stopped. (It used to follow quickly for the whole settling time: a rotor that stopped
   * then went into it and was never found.) */
  bool looks_stopped = best >= 0 && best_deficit >= HMQ_DETECT_MIN_DEFICIT &&
                       best_explained >= HMQ_DETECT_MIN_EXPLAINED && best_snr >= HMQ_DETECT_MIN_SNR;
  if (d->time_s < HMQ_DETECT_FILL_S || !looks_stopped) {
    float slow_tau = d->time_s < HMQ_DETECT_FILL_S ? HMQ_DETECT_FILL_TAU : HMQ_DETECT_SLOW_TAU;
    for (int k = 0; k < 6; k++) d->slow[k] = lowpass(d->slow[k], res[k], dt_s, slow_tau);
  }
  uint8_t newly = 0;
  int first = HMQ_ROTORS_PER_MODULE * module;
  for (int j = 0; j < HMQ_ROTORS_PER_MODULE; j++) {
    int c = first + j;
    bool suspect = d->time_s >= HMQ_DETECT_SETTLE_S && best == c && best_deficit >= HMQ_DETECT_MIN_DEFICIT &&
                   best_explained >= HMQ_DETECT_MIN_EXPLAINED && best_snr >= HMQ_DETECT_MIN_SNR;
    d->effectiveness[j] = best == c ? hmq_clampf(1.0f - best_deficit, 0.0f, 1.0f) : 1.0f;
    d->held_s[j] = suspect ? d->held_s[j] + dt_s : 0.0f;
    if (d->held_s[j] >= HMQ_DETECT_CONFIRM_S && !((d->detected >> j) & 1u)) {
      d->detected |= (uint8_t)(1u << j);
      newly |= (uint8_t)(1u << j);
    }
  }
  return newly;
}
