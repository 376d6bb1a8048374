/*
 * hmq_clock.h: the structure clock. The host is the reference; each module
 * estimates the offset and drift of its local microsecond clock against it.
 *
 * Samples: (local receive time, host send time) pairs from sync beacons
 * (broadcast or unicast) and sync requests. Radio latency is positive and
 * jittery, so local - host = offset + latency: the samples with the least
 * delay tell the truth. Like NTP's clock filter we keep the minimum:
 *   - drift: the slope between the least-delayed sample of the older half of
 *     the window and that of the newer half (clamped to +-HMQ_CLOCK_MAX_DRIFT);
 *   - offset: the least drift-corrected delay over the whole window;
 *   - latency: half the smallest round-trip time the host has reported
 *     (SYNC_RTT), which assumes symmetric links.
 * host_time(local) = local - (offset + drift (local - ref)) + latency.
 *
 * The estimate is recomputed when a sample arrives (tens of Hz), never in the
 * control step, which only evaluates the line.
 */
#ifndef HMQ_CLOCK_H
#define HMQ_CLOCK_H

#include <stdbool.h>
#include <stdint.h>

#define HMQ_CLOCK_WINDOW 64          /* samples: 1.3 s of beacons at 50 Hz */
#define HMQ_CLOCK_RTT_WINDOW 16      /* round-trip samples */
#define HMQ_CLOCK_MIN_SAMPLES 16     /* synced needs this many samples ... */
#define HMQ_CLOCK_MIN_SPAN_US 500000 /* ... spanning this long, and one RTT */
#define HMQ_CLOCK_MAX_DRIFT 5e-4f    /* 500 ppm: far beyond any crystal */
#define HMQ_CLOCK_RESET_US 1000000   /* host time stepping back by more than this: the host restarted */

struct hmq_clock_sample {
  uint64_t local_us, host_us;
};

struct hmq_clock {
  struct hmq_clock_sample s[HMQ_CLOCK_WINDOW]; /* ring, oldest at head when full */
  uint8_t head, count;
  uint32_t rtt[HMQ_CLOCK_RTT_WINDOW];
  uint8_t rtt_head, rtt_count;
  /* the estimate */
  uint64_t ref_local_us; /* newest sample's local time */
  int64_t offset_us;     /* min delay (local - host) at ref, latency included */
  float drift;           /* d(local - host) / d(local) */
  uint32_t latency_us;   /* one-way, min RTT / 2 */
  uint32_t spread_us;    /* mean corrected delay above the minimum: the jitter seen */
  uint32_t rejected;     /* samples refused (host time going backwards) */
};

void hmq_clock_init(struct hmq_clock *c);

/* a beacon: the host sent at host_us, we received at local_us; false if refused */
bool hmq_clock_add_sample(struct hmq_clock *c, uint64_t local_us, uint64_t host_us);

/* a round-trip time measured by the host */
void hmq_clock_add_rtt(struct hmq_clock *c, uint32_t rtt_us);

bool hmq_clock_synced(const struct hmq_clock *c);

/* the host's clock (structure time, us) at the given local time */
uint64_t hmq_clock_host_time(const struct hmq_clock *c, uint64_t local_us);

/* span of the window, us */
uint64_t hmq_clock_span_us(const struct hmq_clock *c);

#endif /* HMQ_CLOCK_H */
