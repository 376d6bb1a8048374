#include "hmq_motor.h"

#include <math.h>

#include "hmq_error.h"

void hmq_motor_linear(struct hmq_motor *m, float max_thrust) {
  m->curve[0] = 0.0f;
  m->curve[1] = max_thrust;
  m->curve[2] = 0.0f;
  m->idle = 0.0f;
}

int hmq_motor_validate(const struct hmq_motor *m) {
  const float c0 = m->curve[0], c1 = m->curve[1], c2 = m->curve[2];
  if (!isfinite(c0) || !isfinite(c1) || !isfinite(c2) || !isfinite(m->idle)) return HMQ_ERR_NONFINITE;
  if (!(c0 >= 0.0f)) return HMQ_ERR_MOTOR_CURVE;                          /* a rotor cannot pull */
  if (!(c1 >= 0.0f) || !(c1 + 2.0f * c2 >= 0.0f)) return HMQ_ERR_MOTOR_CURVE; /* decreasing somewhere */
  if (!(c1 + c2 > 0.0f)) return HMQ_ERR_MOTOR_CURVE;                      /* T(1) = T(0): flat */
  if (!(m->idle >= 0.0f && m->idle < 1.0f)) return HMQ_ERR_MOTOR_IDLE;
  return HMQ_OK;
}

float hmq_motor_thrust(const struct hmq_motor *m, float u) {
  return m->curve[0] + u * (m->curve[1] + u * m->curve[2]);
}

float hmq_motor_command(const struct hmq_motor *m, float thrust_n) {
  const float c1 = m->curve[1], c2 = m->curve[2];
  float d = thrust_n - m->curve[0];
  if (!(d > 0.0f)) return 0.0f; /* at or below T(0), or NaN */
  if (!(thrust_n < m->curve[0] + c1 + c2)) return 1.0f; /* at or above T(1) */
  if (c2 == 0.0f) return fminf(d / c1, 1.0f);
  /* c1^2 + 4 c2 d >= (c1 + 2 c2)^2 >= 0 for d <= T(1) - c0 when c2 < 0; clamp the round-off */
  float disc = fmaxf(c1 * c1 + 4.0f * c2 * d, 0.0f);
  float u = 2.0f * d / (c1 + sqrtf(disc));
  return fminf(fmaxf(u, 0.0f), 1.0f);
}
