#include "hmq_health.h"

#include <string.h>

/* platform_defaults.h at 2a18fc29: HEALTH_BRUSHED_* and HEALTH_BRUSHLESS_*, and the thresholds' defaults */
#define BRUSHED_ON_MS 50
#define BRUSHED_OFF_MS 950
#define BRUSHED_VARIANCE_START_MS 0
#define BRUSHED_OWN_RATIO 0xFFFF
#define BRUSHLESS_ON_MS 2000
#define BRUSHLESS_OFF_MS 1000
#define BRUSHLESS_VARIANCE_START_MS 1500
#define BRUSHLESS_OWN_RATIO 0 /* the user must set propTestPWMRatio: a brushless motor does not spin otherwise */
#define THRESHOLD_DEFAULT 0.0f
#define THRESHOLD_LOW_DEFAULT 0.01f

void hmq_health_init(struct hmq_health *h, bool brushless) {
  memset(h, 0, sizeof(*h));
  h->threshold = THRESHOLD_DEFAULT;
  h->threshold_low = THRESHOLD_LOW_DEFAULT;
  h->prop_test_pwm_ratio = 0; /* CONFIG_MOTORS_DEFAULT_PROP_TEST_PWM_RATIO's default */
  h->on_ms = brushless ? BRUSHLESS_ON_MS : BRUSHED_ON_MS;
  h->off_ms = brushless ? BRUSHLESS_OFF_MS : BRUSHED_OFF_MS;
  h->variance_start_ms = brushless ? BRUSHLESS_VARIANCE_START_MS : BRUSHED_VARIANCE_START_MS;
  h->own_ratio = brushless ? BRUSHLESS_OWN_RATIO : BRUSHED_OWN_RATIO;
  h->state = HMQ_HEALTH_IDLE;
}

bool hmq_health_runs(struct hmq_health *h) {
  /* the beeps block the stabilizer task: nobody looks at a start request until they end */
  if (h->start_prop_test && h->state != HMQ_HEALTH_BEEPING) {
    h->start_prop_test = 0;
    h->motor_pass = 0;
    memset(h->ratio, 0, sizeof(h->ratio)); /* motorsStop() */
    h->state = HMQ_HEALTH_NOISE_FLOOR;     /* tick and motor are kept: the firmware's restart */
  }
  return h->state != HMQ_HEALTH_IDLE;
}

/* the firmware's variance(): the sum of squared deviations, sum x^2 - (sum x)^2 / n, in float */
static float deviations(const float *x, int n) {
  float sum = 0.0f, sum_sq = 0.0f;
  for (int k = 0; k < n; k++) {
    sum += x[k];
    sum_sq += x[k] * x[k];
  }
  return sum_sq - sum * sum / (float)n;
}

static void finish(struct hmq_health *h) {
  h->test_count++;
  h->motor_pass |= HMQ_HEALTH_FINISHED;
  h->state = HMQ_HEALTH_IDLE;
}

static void evaluate(struct hmq_health *h) {
  int failed = 0;
  for (int m = 0; m < 4; m++) {
    if (h->threshold == 0.0f) continue; /* no threshold set: no verdict, no bit */
    float xy = h->var_x[m] + h->var_y[m];
    if (xy >= h->threshold_low && xy <= h->threshold)
      h->motor_pass |= (uint8_t)(1u << m);
    else
      failed++;
  }
  if (failed == 0) {
    finish(h);
    return;
  }
  h->beep_ms = (uint32_t)failed * HMQ_HEALTH_BEEP_MS;
  h->state = HMQ_HEALTH_BEEPING;
}

static void measure(struct hmq_health *h, const float acc_g[3]) {
  int32_t k = (int32_t)h->tick - (int32_t)h->variance_start_ms;
  if (k >= 0 && k < HMQ_HEALTH_SAMPLES) {
    h->acc_x[k] = acc_g[0];
    h->acc_y[k] = acc_g[1];
  }
  h->tick++;
  if (k == HMQ_HEALTH_SAMPLES) {
    h->var_x[h->motor] = deviations(h->acc_x, HMQ_HEALTH_SAMPLES);
    h->var_y[h->motor] = deviations(h->acc_y, HMQ_HEALTH_SAMPLES);
  }
  if (h->tick == 1 && h->on_ms > 0) {
    h->ratio[h->motor] = h->prop_test_pwm_ratio > 0 ? h->prop_test_pwm_ratio : h->own_ratio;
  } else if (h->tick == h->on_ms) {
    h->ratio[h->motor] = 0;
  } else if (h->tick >= (uint32_t)h->on_ms + h->off_ms) {
    h->tick = 0;
    if (++h->motor >= 4) {
      h->motor = 0;
      h->state = HMQ_HEALTH_EVALUATE;
    }
  }
}

void hmq_health_step(struct hmq_health *h, const float acc_g[3]) {
  switch (h->state) {
  case HMQ_HEALTH_NOISE_FLOOR:
    if (h->tick < HMQ_HEALTH_SAMPLES) {
      h->acc_x[h->tick] = acc_g[0];
      h->acc_y[h->tick] = acc_g[1];
    } else {
      h->overrun++; /* on a board: written past the buffers */
    }
    if (++h->tick >= HMQ_HEALTH_SAMPLES) {
      h->tick = 0;
      h->noise_x = deviations(h->acc_x, HMQ_HEALTH_SAMPLES);
      h->noise_y = deviations(h->acc_y, HMQ_HEALTH_SAMPLES);
      h->state = HMQ_HEALTH_MEASURE;
    }
    break;
  case HMQ_HEALTH_MEASURE:
    measure(h, acc_g);
    break;
  case HMQ_HEALTH_EVALUATE:
    evaluate(h);
    break;
  case HMQ_HEALTH_BEEPING:
    if (h->beep_ms > 0) h->beep_ms--;
    if (h->beep_ms == 0) finish(h);
    break;
  default:
    break;
  }
}

unsigned long hmq_health_sizeof(void) { return (unsigned long)sizeof(struct hmq_health); }
