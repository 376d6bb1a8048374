#include "hmq_radio.h"

#include <math.h>
#include <string.h>

#include "hmq_rng.h"

void hmq_radio_params_default(struct hmq_radio_params *p) {
  p->airtime = 1;
  p->bit_rate_bps = 2000000;
  p->address_bytes = 5;
  p->crc_bytes = 2;
  p->settle_us = 130;
  p->irq_us = 6;
  p->ard_us = 500;
  p->arc = 3;
  p->usb_bulk_us = 830;
  p->usb_setup_us = 1000;
  p->resends = 100;
  p->poll_idle_us = 10000;
  p->poll_burst = 10;
  p->ping_period_us = 100000;
}

void hmq_radio_init(struct hmq_radio *r, uint32_t n_modules, uint64_t seed) {
  memset(r, 0, sizeof(*r));
  r->n_modules = n_modules > HMQ_MAX_MODULES ? HMQ_MAX_MODULES : n_modules;
  r->n_radios = 1;
  for (int k = 0; k < HMQ_RADIO_MAX; k++) {
    hmq_radio_params_default(&r->params[k]);
    r->params[k].airtime = 0;
    r->channel[k].addressed = -2;
  }
  hmq_rng_seed(r->rng, seed ^ 0x7261646961ull); /* its own stream: the sensors' draws do not depend on the radio's */
}

/* ---- costs ---- */

double hmq_radio_on_air_us(const struct hmq_radio_params *p, unsigned payload_bytes) {
  if (p->bit_rate_bps == 0) return 0.0;
  unsigned bits = 8u * (1u + p->address_bytes + payload_bytes + p->crc_bytes) + 9u; /* + the packet control field */
  return (double)bits * 1e6 / (double)p->bit_rate_bps;
}

double hmq_radio_unicast_us(const struct hmq_radio_params *p, unsigned payload_bytes, unsigned ack_payload_bytes,
                            unsigned setups) {
  return (double)setups * p->usb_setup_us + 2.0 * p->usb_bulk_us + 2.0 * p->settle_us +
         hmq_radio_on_air_us(p, payload_bytes) + hmq_radio_on_air_us(p, ack_payload_bytes) + p->irq_us;
}

double hmq_radio_retransmit_us(const struct hmq_radio_params *p, unsigned payload_bytes) {
  return hmq_radio_on_air_us(p, payload_bytes) + p->ard_us;
}

double hmq_radio_broadcast_us(const struct hmq_radio_params *p, unsigned payload_bytes, unsigned setups) {
  return (double)setups * p->usb_setup_us + p->usb_bulk_us + p->settle_us + hmq_radio_on_air_us(p, payload_bytes) +
         p->irq_us;
}

/* ---- small helpers ---- */

static bool lost(struct hmq_radio *r, double loss) { return loss > 0.0 && hmq_rng_uniform01(r->rng) < loss; }

static uint32_t jitter(struct hmq_radio *r, uint32_t max_us) {
  return max_us ? (uint32_t)(hmq_rng_uniform01(r->rng) * (double)(max_us + 1)) : 0;
}

static struct hmq_radio_packet *ring_head(struct hmq_radio_ring *q) { return q->count ? &q->p[q->head] : NULL; }

static bool ring_push(struct hmq_radio *r, struct hmq_radio_ring *q, int module, const uint8_t *pkt, size_t len,
                      uint64_t at_us) {
  if (q->count == HMQ_RADIO_RING) return false;
  struct hmq_radio_packet *p = &q->p[(q->head + q->count) % HMQ_RADIO_RING];
  p->at_us = at_us;
  p->module = (uint8_t)module;
  p->len = (uint8_t)len;
  p->stamp_at = 0;
  p->link = 0;
  p->order = r->order++;
  memcpy(p->data, pkt, len);
  q->count++;
  return true;
}

static struct hmq_radio_packet *ring_tail(struct hmq_radio_ring *q) {
  return &q->p[(q->head + q->count - 1) % HMQ_RADIO_RING];
}

static void ring_pop(struct hmq_radio_ring *q) {
  q->head = (uint8_t)((q->head + 1) % HMQ_RADIO_RING);
  q->count--;
}

/* into a pool past the channel, arriving at at_us */
static void pool_put(struct hmq_radio *r, struct hmq_radio_packet *pool, uint32_t *n, int module, const uint8_t *pkt,
                     size_t len, uint64_t at_us) {
  if (*n == HMQ_RADIO_QUEUE) {
    r->overflow++;
    return;
  }
  struct hmq_radio_packet *p = &pool[(*n)++];
  p->at_us = at_us;
  p->module = (uint8_t)module;
  p->len = (uint8_t)len;
  p->stamp_at = 0;
  p->link = 0;
  memcpy(p->data, pkt, len);
}

/* offered to the ideal channel: lost, or in the pool after the link's latency and jitter */
static void ideal(struct hmq_radio *r, struct hmq_radio_packet *pool, uint32_t *n, int module, const uint8_t *pkt,
                  size_t len, uint64_t at_us) {
  r->sent++;
  if (lost(r, r->link[module].loss)) {
    r->lost++;
    return;
  }
  pool_put(r, pool, n, module, pkt, len, at_us);
}

static uint64_t at_us(double t) { return t <= 0.0 ? 0 : (uint64_t)llround(t); }

static const struct hmq_radio_params *params_of(const struct hmq_radio *r, int module) {
  return &r->params[r->link[module].radio];
}

/* how long a packet waited for the radio: its transaction started (or its ack arrived) at start_us */
static void note_wait(uint64_t *sum, uint32_t *max, uint64_t start_us, uint64_t ready_us) {
  uint64_t wait = start_us > ready_us ? start_us - ready_us : 0;
  *sum += wait;
  if (wait > *max) *max = wait > UINT32_MAX ? UINT32_MAX : (uint32_t)wait;
}

/* ---- the host's side ---- */

void hmq_radio_send(struct hmq_radio *r, int module, const uint8_t *pkt, size_t len, uint64_t now_us) {
  if (module < 0 || module >= (int)r->n_modules || len == 0 || len > HMQ_PROTO_MTU) return;
  const struct hmq_radio_link *l = &r->link[module];
  if (!params_of(r, module)->airtime) {
    uint64_t at = now_us + l->latency_us + jitter(r, l->jitter_us);
    ideal(r, r->down, &r->n_down, module, pkt, len, at);
    return;
  }
  if (!ring_push(r, &r->host_q[module], module, pkt, len, now_us)) r->channel[l->radio].stats.queue_drops++;
}

void hmq_radio_broadcast(struct hmq_radio *r, int radio, const uint8_t *pkt, size_t len, uint64_t now_us) {
  hmq_radio_broadcast_stamped(r, radio, pkt, len, 0, now_us);
}

void hmq_radio_broadcast_stamped(struct hmq_radio *r, int radio, const uint8_t *pkt, size_t len, unsigned stamp_at,
                                 uint64_t now_us) {
  if (len == 0 || len > HMQ_PROTO_MTU || (stamp_at && stamp_at + 8 > len)) return;
  for (uint32_t k = 0; k < r->n_radios; k++) {
    if (radio >= 0 && (uint32_t)radio != k) continue;
    if (r->params[k].airtime) {
      struct hmq_radio_ring *q = &r->channel[k].casts;
      if (ring_push(r, q, 0xFF, pkt, len, now_us))
        ring_tail(q)->stamp_at = (uint8_t)stamp_at;
      else
        r->channel[k].stats.queue_drops++;
      continue;
    }
    /* the ideal channel: one transmission, so one delay for everyone (each module's own spread on top) */
    uint32_t widest = 0;
    for (uint32_t i = 0; i < r->n_modules; i++)
      if (r->link[i].radio == k && r->link[i].jitter_us > widest) widest = r->link[i].jitter_us;
    uint32_t common = jitter(r, widest);
    for (uint32_t i = 0; i < r->n_modules; i++) {
      const struct hmq_radio_link *l = &r->link[i];
      if (l->radio != k) continue;
      uint32_t j = common < l->jitter_us ? common : l->jitter_us;
      uint64_t at = now_us + l->latency_us + j + jitter(r, l->spread_us);
      ideal(r, r->down, &r->n_down, (int)i, pkt, len, at);
    }
  }
}

int hmq_radio_earliest(const struct hmq_radio_packet *pool, uint32_t n) {
  int best = -1;
  for (uint32_t k = 0; k < n; k++)
    if (best < 0 || pool[k].at_us < pool[best].at_us) best = (int)k;
  return best;
}

void hmq_radio_take(struct hmq_radio_packet *pool, uint32_t *n, int k) { pool[k] = pool[--(*n)]; }

size_t hmq_radio_host_pop(struct hmq_radio *r, uint64_t now_us, uint8_t *out, int *module) {
  int k = hmq_radio_earliest(r->up, r->n_up);
  if (k < 0 || r->up[k].at_us > now_us) return 0;
  size_t len = r->up[k].len;
  memcpy(out, r->up[k].data, len);
  *module = r->up[k].module;
  hmq_radio_take(r->up, &r->n_up, k);
  return len;
}

/* ---- the modules' side ---- */

void hmq_radio_module_send(struct hmq_radio *r, int module, const uint8_t *pkt, size_t len, uint64_t now_us) {
  if (module < 0 || module >= (int)r->n_modules || len == 0 || len > HMQ_PROTO_MTU) return;
  const struct hmq_radio_link *l = &r->link[module];
  if (!params_of(r, module)->airtime) {
    uint64_t at = now_us + l->latency_us + jitter(r, l->jitter_us);
    ideal(r, r->up, &r->n_up, module, pkt, len, at);
    return;
  }
  if (!ring_push(r, &r->ack_q[module], module, pkt, len, now_us)) r->channel[l->radio].stats.queue_drops++;
}

/* ---- transactions ---- */

enum kind { NONE, BROADCAST, DATA, PING, POLL };

/* cflib's ping: CRTP link-control echo (port 15, channel 0), a header byte and a double */
#define PING_LEN 9

struct next {
  uint64_t start_us;
  enum kind kind;
  int module;
};

/* what radio k does next, and when */
static struct next next_of(const struct hmq_radio *r, uint32_t k) {
  struct next n = {UINT64_MAX, NONE, -1};
  if (!r->params[k].airtime) return n;
  const struct hmq_radio_channel *c = &r->channel[k];
  uint64_t ready = UINT64_MAX;
  uint32_t first = UINT32_MAX; /* among links ready at one instant, the packet queued first; polls and pings after */
  for (uint32_t i = 0; i < r->n_modules; i++) {
    if (r->link[i].radio != k) continue;
    const struct hmq_radio_ring *q = &r->host_q[i];
    bool pings = r->params[k].ping_period_us > 0;
    enum kind kind = q->count ? DATA : (pings && r->ping_due_us[i] <= r->poll_due_us[i]) ? PING : POLL;
    uint64_t t = kind == DATA ? q->p[q->head].at_us : kind == PING ? r->ping_due_us[i] : r->poll_due_us[i];
    if (kind == DATA && pings && r->ping_due_us[i] < t) { /* a ping already due goes before newer data */
      kind = PING;
      t = r->ping_due_us[i];
    }
    uint32_t order = kind == DATA ? q->p[q->head].order : UINT32_MAX;
    if (r->resend_kind[i] != NONE) { /* cflib sends the unacknowledged packet again, in its turn */
      kind = (enum kind)r->resend_kind[i];
      t = r->resend_due_us[i];
      order = UINT32_MAX;
    }
    if (t < ready || (t == ready && order < first)) {
      ready = t;
      first = order;
      n.kind = kind;
      n.module = (int)i;
    }
  }
  if (c->casts.count) { /* a broadcast takes the radio as soon as it frees */
    uint64_t t = c->casts.p[c->casts.head].at_us;
    uint64_t start = t > c->free_us ? t : c->free_us;
    uint64_t other = ready > c->free_us ? ready : c->free_us;
    if (n.kind == NONE || start <= other) {
      n.kind = BROADCAST;
      n.module = -1;
      ready = t;
    }
  }
  if (n.kind != NONE) n.start_us = ready > c->free_us ? ready : c->free_us;
  return n;
}

uint64_t hmq_radio_next_start_us(const struct hmq_radio *r) {
  uint64_t best = UINT64_MAX;
  for (uint32_t k = 0; k < r->n_radios; k++) {
    struct next n = next_of(r, k);
    if (n.start_us < best) best = n.start_us;
  }
  return best;
}

static void finish(struct hmq_radio_channel *c, uint64_t start_us, double end, unsigned setups, double air) {
  uint64_t e = at_us(end);
  if (e <= start_us) e = start_us + 1; /* time always moves on */
  c->free_us = e;
  c->stats.busy_us += e - start_us;
  c->stats.air_us += (uint64_t)llround(air);
  c->stats.setups += setups;
}

static void broadcast_now(struct hmq_radio *r, uint32_t k, uint64_t t0) {
  struct hmq_radio_channel *c = &r->channel[k];
  const struct hmq_radio_params *p = &r->params[k];
  struct hmq_radio_packet *pkt = ring_head(&c->casts);
  unsigned setups = (c->addressed != HMQ_RADIO_BROADCAST_ADDRESS ? 1u : 0u) + (c->ack_off ? 0u : 1u);
  unsigned len = pkt->len + 1u; /* the CRTP header */
  double toa = hmq_radio_on_air_us(p, len);
  double written = (double)t0 + setups * (double)p->usb_setup_us; /* the transport writes it to the dongle */
  double air_end = written + p->usb_bulk_us + p->settle_us + toa;
  if (pkt->stamp_at) { /* stamped now, not when it was queued */
    uint64_t host_us = hmq_get_u64(pkt->data + pkt->stamp_at);
    hmq_put_u64(pkt->data + pkt->stamp_at, host_us + (at_us(written) - pkt->at_us));
  }
  /* one transmission, heard at one instant; past the air each module's board has its own delay */
  for (uint32_t i = 0; i < r->n_modules; i++) {
    const struct hmq_radio_link *l = &r->link[i];
    if (l->radio != k) continue;
    r->sent++;
    if (lost(r, l->loss)) {
      r->lost++;
      c->stats.broadcast_misses++;
      continue;
    }
    uint64_t at = at_us(air_end) + l->latency_us + jitter(r, l->jitter_us) + jitter(r, l->spread_us);
    pool_put(r, r->down, &r->n_down, (int)i, pkt->data, pkt->len, at);
  }
  note_wait(&c->stats.cast_wait_sum_us, &c->stats.cast_wait_max_us, t0, pkt->at_us);
  c->stats.broadcasts++;
  c->stats.attempts++;
  c->addressed = HMQ_RADIO_BROADCAST_ADDRESS;
  c->ack_off = 1;
  finish(c, t0, air_end + p->irq_us, setups, toa);
  ring_pop(&c->casts);
}

/* one of cflib's sends to module m from t0: a host packet (DATA), cflib's ping, or its null packet (POLL); ARC
 * retransmissions in the dongle. Unacknowledged, cflib sends the same packet again (up to `resends` times), each
 * send a transaction of its own that takes its turn when the failure is back (radiodriver.py's link thread puts
 * it on the shared radio's queue after the status of the last): other links and broadcasts go in between. */
static void unicast_now(struct hmq_radio *r, int m, enum kind kind, uint64_t t0) {
  const struct hmq_radio_link *l = &r->link[m];
  struct hmq_radio_channel *c = &r->channel[l->radio];
  const struct hmq_radio_params *p = &r->params[l->radio];
  bool poll = kind == POLL, data = kind == DATA, again = r->resend_kind[m] != NONE;
  struct hmq_radio_packet *pkt = data ? ring_head(&r->host_q[m]) : NULL;
  struct hmq_radio_packet *up = ring_head(&r->ack_q[m]);
  unsigned setups = (c->addressed != m ? 1u : 0u) + (c->ack_off ? 1u : 0u);
  unsigned len = poll ? 1u : kind == PING ? PING_LEN + 1u : pkt->len + 1u, ack_len = up ? up->len + 1u : 0u;
  double toa = hmq_radio_on_air_us(p, len), toa_ack = hmq_radio_on_air_us(p, ack_len);
  double t = (double)t0 + setups * (double)p->usb_setup_us + p->usb_bulk_us; /* the packet is in the dongle */
  double air = 0.0, heard_at = -1.0, end = 0.0;
  bool acked = false;
  if (again) c->stats.resends++;
  for (uint32_t a = 0; a <= p->arc; a++) {
    double on_air = t + p->settle_us + a * (toa + p->ard_us);
    c->stats.attempts++;
    if (a > 0) c->stats.retransmits++;
    air += toa;
    if (lost(r, l->loss)) continue;
    if (!r->heard[m] && heard_at < 0.0) heard_at = on_air + toa; /* Safelink: later copies are dropped */
    air += toa_ack;
    if (lost(r, l->loss)) continue;
    acked = true;
    end = on_air + toa + p->settle_us + toa_ack + p->irq_us + p->usb_bulk_us;
    break;
  }
  if (!acked) end = t + p->settle_us + (p->arc + 1.0) * (toa + p->ard_us) + p->usb_bulk_us; /* the failure is back */
  if (heard_at >= 0.0) r->heard[m] = 1;
  bool done = acked || r->sends[m] >= p->resends; /* acknowledged, or cflib gives it up */
  if (kind == PING) {
    if (!again) {
      c->stats.pings++;
      r->ping_due_us[m] = t0 + p->ping_period_us;
    }
    if (heard_at >= 0.0) { /* the firmware echoes it: it waits for an ack like any packet of the module's */
      static const uint8_t echo[PING_LEN] = {0};
      if (ring_push(r, &r->ack_q[m], m, echo, PING_LEN, at_us(heard_at))) ring_tail(&r->ack_q[m])->link = 1;
    }
  } else if (data) {
    if (!again) note_wait(&c->stats.wait_sum_us, &c->stats.wait_max_us, t0, pkt->at_us);
    if (heard_at >= 0.0)
      pool_put(r, r->down, &r->n_down, m, pkt->data, pkt->len, at_us(heard_at) + l->latency_us + jitter(r, l->jitter_us));
    if (done) {
      r->sent++;
      if (!r->heard[m]) r->lost++;
      if (!acked) c->stats.failed++;
      c->stats.unicasts++;
      ring_pop(&r->host_q[m]);
    }
  } else if (!again) {
    c->stats.polls++;
  }
  if (acked && up) { /* the ack carried the module's packet to the host */
    if (up->link) {
      c->stats.pings++; /* cflib's link statistics take it: not the application's */
    } else {
      r->sent++;
      pool_put(r, r->up, &r->n_up, m, up->data, up->len, at_us(end) + l->latency_us + jitter(r, l->jitter_us));
      note_wait(&c->stats.up_wait_sum_us, &c->stats.up_wait_max_us, at_us(end), up->at_us);
      c->stats.uplinks++;
    }
    ring_pop(&r->ack_q[m]);
  }
  /* cflib's link thread: at once after an ack with data, for a burst of empty ones, then it relaxes */
  if (acked) r->empty_polls[m] = up ? 0 : r->empty_polls[m] + 1;
  c->addressed = m;
  c->ack_off = 0;
  finish(c, t0, end, setups, air);
  if (!data) c->stats.link_us += c->free_us - t0;
  if (done) {
    r->resend_kind[m] = NONE;
    r->sends[m] = 0;
    r->heard[m] = 0;
  } else { /* sent again when the failure is back, in its turn */
    r->resend_kind[m] = (uint8_t)kind;
    r->resend_due_us[m] = c->free_us;
    r->sends[m]++;
  }
  r->poll_due_us[m] = c->free_us + (acked && r->empty_polls[m] > p->poll_burst ? p->poll_idle_us : 0);
}

void hmq_radio_start_next(struct hmq_radio *r) {
  struct next best = {UINT64_MAX, NONE, -1};
  uint32_t radio = 0;
  for (uint32_t k = 0; k < r->n_radios; k++) {
    struct next n = next_of(r, k);
    if (n.start_us < best.start_us) {
      best = n;
      radio = k;
    }
  }
  switch (best.kind) {
    case BROADCAST: broadcast_now(r, radio, best.start_us); break;
    case DATA:
    case PING:
    case POLL: unicast_now(r, best.module, best.kind, best.start_us); break;
    case NONE: break;
  }
}
