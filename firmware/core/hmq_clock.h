/*
 * hmq_clock.h: the structure clock. The host is the reference; each module
 * estimates the offset and drift of its local microsecond clock against it.
 *
 * Samples are (local receive time, host send time) pairs from sync beacons
 * (broadcast or unicast) and sync requests. Radio latency is positive and
 * jittery: local - host = offset + drift t + latency + jitter, with jitter >= 0,
 * so the least-delayed samples tell the truth, as in NTP's clock filter.
 *   - drift: a least-squares line through the least-delayed sample of each
 *     bucket of 16 samples and at least 250 ms, over the last 32 buckets (used
 *     once they span 1 s, taken as 0 before; clamped to +-HMQ_CLOCK_MAX_DRIFT).
 *     With broadcast beacons the slope's early noise is common to all modules
 *     and cancels between them; with unicast beacons it does not, and a
 *     structure synchronised by unicast needs about 4 s to agree within 0.2 ms
 *     (see docs/benchmarks.md, "Clock synchronisation"). Bucket minima are
 *     nearly free of jitter, and a long span makes the slope precise.
 *   - offset: the least drift-corrected delay over the last HMQ_CLOCK_WINDOW
 *     samples, referred to the newest one.
 *   - latency: half the smallest round-trip time the host reports (SYNC_RTT).
 *     The commander reports the structure-wide minimum to every module, so all
 *     modules subtract the same latency from the same broadcast.
 * host_time(local) = local - (offset + drift (local - ref)) + latency.
 *
 * Held (the module is armed or flying: hmq_clock_hold), the clock protects the
 * flight instead of following the host blindly:
 *   - it never forgets its samples: a host time stepping back (a stale,
 *     duplicated or spoofed beacon, or a host that restarted) is refused and
 *     counted, never taken for a restart (on the ground it resets as before);
 *   - a sample whose delay lies more than HMQ_CLOCK_OUTLIER_US below the line
 *     (a host time from the future) or more than HMQ_CLOCK_LATE_US above it
 *     (held in a queue) is refused and counted in `outliers`: the min filter
 *     would take the first for the truth, and a window of the second would
 *     drag the estimate;
 *   - a change of the estimate (a new least delay, drift, latency) is not
 *     applied as a step: the difference is slewed away at 1/HMQ_CLOCK_SLEW_DIVISOR
 *     of the time that passes, so structure time is continuous, runs within
 *     5 % of the local clock's rate and never backwards in flight;
 *   - a correction still pending beyond HMQ_CLOCK_FAULT_US means the clock can
 *     no longer be trusted: `fault` is set (hmq_clock_trusted() is false) until
 *     the clock is released on the ground; the module then fails safe.
 *
 * Samples faster than HMQ_CLOCK_WINDOW in HMQ_CLOCK_MIN_SPAN_US (127 gaps in 0.5 s: 254 Hz) would
 * shrink the window below the span `synced` needs, and a synced module would lose its clock, in flight
 * its poses with it. Every mocap pose carries a beacon, so poses relayed at 254 Hz and more (fly
 * --pose-hz takes up to 500) did this, as would a host's bug. A full window therefore keeps its span: a sample
 * that would shrink it takes the newest sample's place when its drift-corrected delay is less (the
 * better truth), else it is refused and counted in `crowded`. At the default rates (120 Hz of poses,
 * 20-100 Hz of beacons, the probes) the window spans about 1 s and this never happens.
 *
 * The estimate is recomputed when a sample arrives (tens of Hz; the drift only
 * when a bucket closes, the one thing it depends on), never in the control
 * step, which only evaluates the line.
 */
#ifndef HMQ_CLOCK_H
#define HMQ_CLOCK_H

#include <stdbool.h>
#include <stdint.h>

#define HMQ_CLOCK_WINDOW 128         /* samples for the offset: 1.3 s of beacons at 100 Hz */
#define HMQ_CLOCK_BUCKETS 32         /* bucket minima for the drift ... */
#define HMQ_CLOCK_BUCKET_US 250000   /* ... each at least 250 ms ... */
#define HMQ_CLOCK_BUCKET_SAMPLES 16  /* ... and 16 samples long: 8 s at 100 Hz, 25 s at 20 Hz */
#define HMQ_CLOCK_RTT_WINDOW 16      /* round-trip reports */
#define HMQ_CLOCK_MIN_SAMPLES 16     /* synced needs this many samples ... */
#define HMQ_CLOCK_MIN_SPAN_US 500000 /* ... spanning this long, and one RTT */
#define HMQ_CLOCK_DRIFT_SPAN_US 1000000 /* the drift is estimated once the buckets span 1 s */
#define HMQ_CLOCK_MAX_DRIFT 2e-4f    /* 200 ppm: twice the crystals' worst case */
#define HMQ_CLOCK_RESET_US 1000000   /* host time stepping back by more than this: the host restarted */
#define HMQ_CLOCK_MAX_US (1ull << 62) /* times at or beyond (146 000 years) are refused: no overflow */
#define HMQ_CLOCK_OUTLIER_US 1000    /* held: a delay this far below the line is refused */
#define HMQ_CLOCK_LATE_US 250000     /* held: ... and one this far above it */
#define HMQ_CLOCK_SLEW_DIVISOR 20    /* held: corrections applied at 1/20 of elapsed time (1 ms in 20 ms) */
#define HMQ_CLOCK_FAULT_US 50000     /* held: a pending correction beyond this is a clock fault */

struct hmq_clock_sample {
  uint64_t local_us, host_us;
};

struct hmq_clock {
  struct hmq_clock_sample s[HMQ_CLOCK_WINDOW]; /* ring, oldest at head when full */
  uint8_t head, count;
  struct hmq_clock_sample bucket[HMQ_CLOCK_BUCKETS]; /* least-delayed sample of each closed bucket */
  uint8_t bucket_head, bucket_count;
  struct hmq_clock_sample open;  /* least-delayed sample of the bucket being filled */
  uint64_t open_start_us;        /* local time the open bucket began */
  uint8_t open_samples;
  bool open_valid;
  uint32_t rtt[HMQ_CLOCK_RTT_WINDOW];
  uint8_t rtt_head, rtt_count;
  /* the estimate */
  uint64_t ref_local_us; /* newest sample's local time */
  int64_t offset_us;     /* least delay (local - host) at ref, latency included */
  float drift;           /* d(local - host) / d(local) */
  uint32_t latency_us;   /* one-way, min RTT / 2 */
  uint32_t spread_us;    /* mean corrected delay above the least: the jitter seen */
  uint32_t rejected;     /* samples refused (host time going backwards) */
  uint32_t crowded;      /* samples refused as too many: they would shrink a full window below its span */
  uint32_t outliers;     /* held: samples refused as outliers (a host time stepping back, or from the future) */
  uint32_t resets;       /* on the ground: host restarts followed */
  bool held;             /* armed or flying: no resets, outliers refused, corrections slewed */
  bool fault;            /* held: a correction beyond HMQ_CLOCK_FAULT_US was needed (cleared on release) */
  int64_t slew_us;       /* correction still to apply at slew_local_us (added to the line's time) */
  uint64_t slew_local_us;
};

void hmq_clock_init(struct hmq_clock *c);

/* a beacon: the host sent at host_us, we received at local_us; false if refused
 * (reordered, duplicated, or a time >= HMQ_CLOCK_MAX_US) */
bool hmq_clock_add_sample(struct hmq_clock *c, uint64_t local_us, uint64_t host_us);

/* a round-trip time measured by the host, reported to us at local_us */
void hmq_clock_add_rtt(struct hmq_clock *c, uint32_t rtt_us, uint64_t local_us);

/* hold the clock (armed or flying) or release it (on the ground); see above */
void hmq_clock_hold(struct hmq_clock *c, bool held, uint64_t local_us);

bool hmq_clock_synced(const struct hmq_clock *c);

/* synchronised and not faulted: a time to fly on */
bool hmq_clock_trusted(const struct hmq_clock *c);

/* the host's clock (structure time, us) at the given local time, the pending slew included */
uint64_t hmq_clock_host_time(const struct hmq_clock *c, uint64_t local_us);

/* span of the sample window, us */
uint64_t hmq_clock_span_us(const struct hmq_clock *c);

#endif /* HMQ_CLOCK_H */
