#include "hmq_clock.h"

#include <string.h>

void hmq_clock_init(struct hmq_clock *c) { memset(c, 0, sizeof(*c)); }

static const struct hmq_clock_sample *sample(const struct hmq_clock *c, int i) {
  /* i = 0 is the oldest */
  int start = c->count < HMQ_CLOCK_WINDOW ? 0 : c->head;
  return &c->s[(start + i) % HMQ_CLOCK_WINDOW];
}

static int64_t delay(const struct hmq_clock_sample *s) { return (int64_t)(s->local_us - s->host_us); }

/* index of the least-delayed sample in [from, to) */
static int least_delayed(const struct hmq_clock *c, int from, int to) {
  int best = from;
  for (int i = from + 1; i < to; i++)
    if (delay(sample(c, i)) < delay(sample(c, best))) best = i;
  return best;
}

static void estimate(struct hmq_clock *c) {
  int n = c->count;
  const struct hmq_clock_sample *newest = sample(c, n - 1);
  c->ref_local_us = newest->local_us;
  c->drift = 0.0f;
  if (n >= 4) {
    const struct hmq_clock_sample *a = sample(c, least_delayed(c, 0, n / 2));
    const struct hmq_clock_sample *b = sample(c, least_delayed(c, n / 2, n));
    int64_t dt = (int64_t)(b->local_us - a->local_us);
    if (dt > 100000) { /* 100 ms at least, or the slope is noise */
      float drift = (float)(delay(b) - delay(a)) / (float)dt;
      if (drift > HMQ_CLOCK_MAX_DRIFT) drift = HMQ_CLOCK_MAX_DRIFT;
      if (drift < -HMQ_CLOCK_MAX_DRIFT) drift = -HMQ_CLOCK_MAX_DRIFT;
      c->drift = drift;
    }
  }
  /* corrected delay of sample i, referred to ref_local_us */
  int64_t best = INT64_MAX;
  int64_t corrected[HMQ_CLOCK_WINDOW];
  for (int i = 0; i < n; i++) {
    const struct hmq_clock_sample *s = sample(c, i);
    float back = (float)(int64_t)(s->local_us - c->ref_local_us); /* <= 0 */
    corrected[i] = delay(s) - (int64_t)(c->drift * back);
    if (corrected[i] < best) best = corrected[i];
  }
  c->offset_us = best;
  uint64_t above = 0;
  for (int i = 0; i < n; i++) above += (uint64_t)(corrected[i] - best);
  c->spread_us = (uint32_t)(above / (uint64_t)n);
}

bool hmq_clock_add_sample(struct hmq_clock *c, uint64_t local_us, uint64_t host_us) {
  if (c->count > 0) {
    const struct hmq_clock_sample *last = sample(c, c->count - 1);
    if (host_us + HMQ_CLOCK_RESET_US < last->host_us) {
      /* the host restarted: its old samples describe another clock */
      uint32_t rejected = c->rejected;
      hmq_clock_init(c);
      c->rejected = rejected;
    } else if (host_us <= last->host_us || local_us <= last->local_us) {
      c->rejected++; /* reordered or duplicated */
      return false;
    }
  }
  c->s[c->head] = (struct hmq_clock_sample){local_us, host_us};
  c->head = (uint8_t)((c->head + 1) % HMQ_CLOCK_WINDOW);
  if (c->count < HMQ_CLOCK_WINDOW) c->count++;
  estimate(c);
  return true;
}

void hmq_clock_add_rtt(struct hmq_clock *c, uint32_t rtt_us) {
  c->rtt[c->rtt_head] = rtt_us;
  c->rtt_head = (uint8_t)((c->rtt_head + 1) % HMQ_CLOCK_RTT_WINDOW);
  if (c->rtt_count < HMQ_CLOCK_RTT_WINDOW) c->rtt_count++;
  uint32_t best = c->rtt[0];
  for (int i = 1; i < c->rtt_count; i++)
    if (c->rtt[i] < best) best = c->rtt[i];
  c->latency_us = best / 2;
}

uint64_t hmq_clock_span_us(const struct hmq_clock *c) {
  if (c->count < 2) return 0;
  return sample(c, c->count - 1)->local_us - sample(c, 0)->local_us;
}

bool hmq_clock_synced(const struct hmq_clock *c) {
  return c->count >= HMQ_CLOCK_MIN_SAMPLES && hmq_clock_span_us(c) >= HMQ_CLOCK_MIN_SPAN_US && c->rtt_count > 0;
}

uint64_t hmq_clock_host_time(const struct hmq_clock *c, uint64_t local_us) {
  float ahead = (float)(int64_t)(local_us - c->ref_local_us);
  int64_t delay_now = c->offset_us + (int64_t)(c->drift * ahead);
  return (uint64_t)((int64_t)local_us - delay_now + (int64_t)c->latency_us);
}
