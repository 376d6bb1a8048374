#include "hmq_clock.h"

#include <string.h>

void hmq_clock_init(struct hmq_clock *c) { memset(c, 0, sizeof(*c)); }

/* i = 0 is the oldest */
static const struct hmq_clock_sample *sample(const struct hmq_clock *c, int i) {
  int start = c->count < HMQ_CLOCK_WINDOW ? 0 : c->head;
  return &c->s[(start + i) % HMQ_CLOCK_WINDOW];
}

static const struct hmq_clock_sample *bucket(const struct hmq_clock *c, int i) {
  int start = c->bucket_count < HMQ_CLOCK_BUCKETS ? 0 : c->bucket_head;
  return &c->bucket[(start + i) % HMQ_CLOCK_BUCKETS];
}

static int64_t delay(const struct hmq_clock_sample *s) { return (int64_t)(s->local_us - s->host_us); }

/*
 * The drift's share of the delay dt_us from the reference: (int64_t)(drift * (float)dt_us), through 32-bit
 * integers when dt_us fits them (35 minutes). The value is the same (the same integer rounds to the same
 * float, and |drift * dt_us| <= HMQ_CLOCK_MAX_DRIFT * 2^31 truncates to the same integer); on a Cortex-M4
 * the 32-bit conversions are single instructions, the 64-bit ones library calls.
 */
static int64_t drift_us(float drift, int64_t dt_us) {
  if (dt_us > INT32_MIN && dt_us < INT32_MAX) return (int32_t)(drift * (float)(int32_t)dt_us);
  return (int64_t)(drift * (float)dt_us);
}

/* least-squares slope of delay against local time through the bucket minima (closed buckets only) */
static float drift_from_buckets(const struct hmq_clock *c) {
  int n = c->bucket_count;
  if (n < 4) return 0.0f;
  const struct hmq_clock_sample *last = bucket(c, n - 1);
  /* over a shorter span the slope is noise */
  if (last->local_us - bucket(c, 0)->local_us < HMQ_CLOCK_DRIFT_SPAN_US) return 0.0f;
  float sx = 0.0f, sy = 0.0f, sxx = 0.0f, sxy = 0.0f;
  for (int i = 0; i < n; i++) {
    const struct hmq_clock_sample *b = bucket(c, i);
    float x = (float)(int64_t)(b->local_us - last->local_us) * 1e-6f; /* s, <= 0 */
    float y = (float)(delay(b) - delay(last));                         /* us */
    sx += x;
    sy += y;
    sxx += x * x;
    sxy += x * y;
  }
  float den = (float)n * sxx - sx * sx;
  if (!(den > 0.0f)) return 0.0f;
  float slope = ((float)n * sxy - sx * sy) / den * 1e-6f; /* us per us */
  if (slope > HMQ_CLOCK_MAX_DRIFT) slope = HMQ_CLOCK_MAX_DRIFT;
  if (slope < -HMQ_CLOCK_MAX_DRIFT) slope = -HMQ_CLOCK_MAX_DRIFT;
  return slope;
}

/* the drift depends on the closed buckets alone: it is computed again when they change, not per sample */
static void close_bucket(struct hmq_clock *c) {
  c->bucket[c->bucket_head] = c->open;
  c->bucket_head = (uint8_t)((c->bucket_head + 1) % HMQ_CLOCK_BUCKETS);
  if (c->bucket_count < HMQ_CLOCK_BUCKETS) c->bucket_count++;
  c->open_valid = false;
  c->drift = drift_from_buckets(c);
}

/* the offset (least drift-corrected delay) and the spread (mean corrected delay above it) at the newest
 * sample, in one pass over the window in storage order: the least does not depend on the order, and the
 * sum is taken modulo 2^64 as before, so sum - n * least is exactly the sum of the differences */
static void estimate(struct hmq_clock *c) {
  int n = c->count;
  if (n < 1) return;
  c->ref_local_us = sample(c, n - 1)->local_us;
  int64_t best = INT64_MAX;
  uint64_t sum = 0;
  for (int i = 0; i < n; i++) { /* the window's n samples are c->s[0 .. n-1], oldest or not */
    const struct hmq_clock_sample *s = &c->s[i];
    int64_t corrected = delay(s) - drift_us(c->drift, (int64_t)(s->local_us - c->ref_local_us)); /* back: <= 0 */
    if (corrected < best) best = corrected;
    sum += (uint64_t)corrected;
  }
  c->offset_us = best;
  c->spread_us = (uint32_t)((sum - (uint64_t)n * (uint64_t)best) / (uint64_t)n);
}

/* drop every sample, keep the round trips (the link has not changed) */
static void forget_samples(struct hmq_clock *c) {
  c->head = c->count = 0;
  c->bucket_head = c->bucket_count = 0;
  c->open_valid = false;
  c->drift = 0.0f; /* drift_from_buckets() of no bucket */
}

/* the line alone at local_us (structure time, us): no pending slew */
static int64_t line_time(const struct hmq_clock *c, uint64_t local_us) {
  int64_t delay_now = c->offset_us + drift_us(c->drift, (int64_t)(local_us - c->ref_local_us));
  return (int64_t)local_us - delay_now + (int64_t)c->latency_us;
}

/* the part of the pending correction not yet applied at local_us */
static int64_t slew_left(const struct hmq_clock *c, uint64_t local_us) {
  if (c->slew_us == 0) return 0;
  int64_t since = (int64_t)(local_us - c->slew_local_us);
  int64_t done = since > 0 ? since / HMQ_CLOCK_SLEW_DIVISOR : 0;
  if (c->slew_us > 0) return c->slew_us > done ? c->slew_us - done : 0;
  return -c->slew_us > done ? c->slew_us + done : 0;
}

/* after the estimate changed at local_us: held, what the output was becomes the slew's start */
static void slew_from(struct hmq_clock *c, int64_t before_us, uint64_t local_us) {
  if (!c->held) return;
  int64_t s = before_us - line_time(c, local_us);
  c->slew_us = s;
  c->slew_local_us = local_us;
  if (s > HMQ_CLOCK_FAULT_US || s < -HMQ_CLOCK_FAULT_US) c->fault = true;
}

/* the line's delay (local - host) at local_us */
static int64_t predicted_delay(const struct hmq_clock *c, uint64_t local_us) {
  return (int64_t)local_us - (line_time(c, local_us) - (int64_t)c->latency_us);
}

bool hmq_clock_add_sample(struct hmq_clock *c, uint64_t local_us, uint64_t host_us) {
  if (local_us >= HMQ_CLOCK_MAX_US || host_us >= HMQ_CLOCK_MAX_US) {
    c->rejected++;
    return false;
  }
  bool synced = hmq_clock_synced(c);
  int64_t before = synced ? (int64_t)hmq_clock_host_time(c, local_us) : 0;
  if (c->count > 0) {
    const struct hmq_clock_sample *last = sample(c, c->count - 1);
    int64_t d = (int64_t)(local_us - host_us);
    int64_t line = synced ? predicted_delay(c, local_us) : 0;
    bool far_future = synced && d < line - HMQ_CLOCK_RESET_US;
    bool from_future = synced && d < line - HMQ_CLOCK_OUTLIER_US;
    bool late = synced && d > line + HMQ_CLOCK_LATE_US;
    if (host_us + HMQ_CLOCK_RESET_US < last->host_us || far_future) {
      if (c->held) { /* in flight a restart is never followed: the poses would all go stale instead */
        c->outliers++;
        return false;
      }
      forget_samples(c); /* the host restarted: its old samples describe another clock */
      c->resets++;
      synced = false;
    } else if (host_us <= last->host_us || local_us <= last->local_us) {
      c->rejected++; /* reordered or duplicated */
      return false;
    } else if (c->held && (from_future || late)) {
      c->outliers++; /* the min filter would take the first for the truth; the second drags it */
      return false;
    }
  }
  struct hmq_clock_sample s = {local_us, host_us};
  if (c->count == HMQ_CLOCK_WINDOW && local_us - sample(c, 1)->local_us < HMQ_CLOCK_MIN_SPAN_US) {
    struct hmq_clock_sample *newest = &c->s[(c->head + HMQ_CLOCK_WINDOW - 1) % HMQ_CLOCK_WINDOW];
    /* evicting the oldest would leave too short a span (see above): the better of the two, drift corrected */
    if (delay(&s) - drift_us(c->drift, (int64_t)(local_us - newest->local_us)) >= delay(newest)) {
      c->crowded++;
      return false;
    }
    *newest = s;
  } else {
    c->s[c->head] = s;
    c->head = (uint8_t)((c->head + 1) % HMQ_CLOCK_WINDOW);
    if (c->count < HMQ_CLOCK_WINDOW) c->count++;
  }
  if (c->open_valid && local_us - c->open_start_us >= HMQ_CLOCK_BUCKET_US &&
      c->open_samples >= HMQ_CLOCK_BUCKET_SAMPLES)
    close_bucket(c);
  if (!c->open_valid) {
    c->open = s;
    c->open_start_us = local_us;
    c->open_valid = true;
    c->open_samples = 0;
  } else if (delay(&s) < delay(&c->open)) {
    c->open = s;
  }
  c->open_samples++;
  estimate(c);
  if (synced) slew_from(c, before, local_us);
  return true;
}

void hmq_clock_add_rtt(struct hmq_clock *c, uint32_t rtt_us, uint64_t local_us) {
  bool synced = hmq_clock_synced(c);
  int64_t before = synced ? (int64_t)hmq_clock_host_time(c, local_us) : 0;
  c->rtt[c->rtt_head] = rtt_us;
  c->rtt_head = (uint8_t)((c->rtt_head + 1) % HMQ_CLOCK_RTT_WINDOW);
  if (c->rtt_count < HMQ_CLOCK_RTT_WINDOW) c->rtt_count++;
  uint32_t best = c->rtt[0];
  for (int i = 1; i < c->rtt_count; i++)
    if (c->rtt[i] < best) best = c->rtt[i];
  c->latency_us = best / 2;
  if (synced) slew_from(c, before, local_us);
}

void hmq_clock_hold(struct hmq_clock *c, bool held, uint64_t local_us) {
  if (held == c->held) return;
  if (!held) { /* back on the ground: what is left of the correction applies now */
    c->slew_us = 0;
    c->fault = false;
  }
  c->held = held;
  c->slew_local_us = local_us;
}

uint64_t hmq_clock_span_us(const struct hmq_clock *c) {
  if (c->count < 2) return 0;
  return sample(c, c->count - 1)->local_us - sample(c, 0)->local_us;
}

bool hmq_clock_synced(const struct hmq_clock *c) {
  return c->count >= HMQ_CLOCK_MIN_SAMPLES && hmq_clock_span_us(c) >= HMQ_CLOCK_MIN_SPAN_US && c->rtt_count > 0;
}

bool hmq_clock_trusted(const struct hmq_clock *c) { return hmq_clock_synced(c) && !c->fault; }

uint64_t hmq_clock_host_time(const struct hmq_clock *c, uint64_t local_us) {
  return (uint64_t)(line_time(c, local_us) + slew_left(c, local_us));
}
