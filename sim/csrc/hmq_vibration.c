#include "hmq_vibration.h"

#include <math.h>

struct hmq_lpf2 hmq_lpf2_butterworth(double sample_hz, double cutoff_hz) {
  double k = tan(M_PI * cutoff_hz / sample_hz); /* the analogue cutoff, prewarped */
  double n = 1.0 + M_SQRT2 * k + k * k;
  struct hmq_lpf2 f;
  f.b0 = k * k / n;
  f.b1 = 2.0 * f.b0;
  f.b2 = f.b0;
  f.a1 = 2.0 * (k * k - 1.0) / n;
  f.a2 = (1.0 - M_SQRT2 * k + k * k) / n;
  return f;
}

static double lpf2_apply(const struct hmq_lpf2 *f, double d[2], double x) {
  double d0 = x - f->a1 * d[0] - f->a2 * d[1];
  double y = f->b0 * d0 + f->b1 * d[0] + f->b2 * d[1];
  d[1] = d[0];
  d[0] = d0;
  return y;
}

void hmq_vibration_sample(struct hmq_vibration *v, int n_rotors, const double *thrust, const double *max_thrust,
                          double dt, bool filtered) {
  if (!(v->amplitude_m_s2 > 0.0)) return;
  double raw[HMQ_MAX_MODULES][3] = {{0.0}};
  for (int c = 0; c < n_rotors; c++) {
    double frac = max_thrust[c] > 0.0 && thrust[c] > 0.0 ? thrust[c] / max_thrust[c] : 0.0;
    v->phase[c] += 2.0 * M_PI * v->rotor_hz * sqrt(frac) * dt;
    while (v->phase[c] >= 2.0 * M_PI) v->phase[c] -= 2.0 * M_PI; /* once at most at 1 kHz: cheaper than fmod */
    double a = v->amplitude_m_s2 * frac, cs = a * cos(v->phase[c]), sn = a * sin(v->phase[c]);
    double *board = raw[c / HMQ_ROTORS_PER_MODULE];
    for (int k = 0; k < 3; k++) board[k] += cs * v->disk[c][0][k] + sn * v->disk[c][1][k];
  }
  for (int i = 0; i < (n_rotors + HMQ_ROTORS_PER_MODULE - 1) / HMQ_ROTORS_PER_MODULE; i++)
    for (int k = 0; k < 3; k++) {
      v->raw[i][k] = raw[i][k];
      v->out[i][k] = filtered ? lpf2_apply(&v->lpf, v->delay[i][k], raw[i][k]) : raw[i][k];
    }
}
