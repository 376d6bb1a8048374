/*
 * hmq_radio.h: the radio channel between the host and the modules, as a
 * Crazyradio driven by cflib carries it (docs/radio.md has every figure and
 * its source). Host code only, shared by the simulator and the bridge.
 *
 * Each radio is one channel: it carries one transaction at a time, in the
 * order cflib's shared-radio thread serves its links.
 *   - A unicast is a transaction: the USB bulk transfer to the dongle, the
 *     Enhanced ShockBurst packet (TX settling, time on air), the module's
 *     acknowledgement (RX settling, the ack on air with its payload, the IRQ),
 *     the bulk transfer back. A lost packet or ack is retransmitted ARD later,
 *     up to ARC times; then cflib sends it again (up to `resends` times) before
 *     it gives up. Each of cflib's sends is a transaction of its own: the link's
 *     thread puts it on the shared radio's queue when the failure is back, so
 *     packets and polls of other links that became ready before it, and
 *     broadcasts, go between two sends (a link whose module stopped answering
 *     holds the radio for one send at a time, not for all of them). The module
 *     gets a packet once (Safelink), at the first attempt it hears.
 *   - A module -> host packet waits in the module's radio queue and rides on
 *     the payload of the next acknowledgement the module sends; cflib polls
 *     every link with null packets to collect them (back to back for
 *     `poll_burst` polls after an ack that carried data, then every
 *     `poll_idle_us`).
 *   - A broadcast is one transmission without acknowledgement or retry to the
 *     broadcast address: each module on the radio hears it or not. The dongle
 *     sends no status back, so only the bulk transfer out counts.
 *   - cflib pings every link every `ping_period_us` (its link statistics): a
 *     9-byte packet the firmware echoes, which rides back on a later ack and
 *     is never handed to the host's application.
 *   - Re-addressing the dongle (another module, the broadcast address) and
 *     switching acknowledgements on or off each cost a USB vendor setup.
 *   - Broadcasts go first when the radio frees (the transport's broadcast
 *     takes the radio between two of cflib's transactions); links are served
 *     in the order their packets or polls became ready.
 * Around the channel each link has a latency plus a uniform jitter, its own
 * for every packet (and a broadcast's spread on top): the board's path (the
 * nRF51, syslink, the firmware's tasks) for what the host sends, the host's
 * stack for what it receives; loss is per packet (and ack) on air.
 *
 * With `airtime` 0 a radio is the ideal channel: no airtime, no queueing, no
 * polls; a packet arrives after its link's latency and jitter or is lost, a
 * broadcast with one jitter draw for all its modules (the jitter then stands
 * for the whole path) plus each one's spread: the loopback's link model
 * (host/loopback.py), which the numpy twin of the simulator uses.
 *
 * Times are microseconds of host time, durations computed in double and
 * rounded to the microsecond when a transaction is scheduled.
 */
#ifndef HMQ_RADIO_H
#define HMQ_RADIO_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "hmq_proto.h"
#include "hmq_structure.h"

#define HMQ_RADIO_MAX 8           /* radios (Crazyradio dongles) */
#define HMQ_RADIO_QUEUE 256       /* packets past the channel, on their way, each direction */
#define HMQ_RADIO_RING 16         /* packets waiting for the radio: per module each way, broadcasts per radio */
#define HMQ_RADIO_BROADCAST_ADDRESS (-1)

/* one radio and its channel; defaults in hmq_radio_params_default() (docs/radio.md) */
struct hmq_radio_params {
  uint32_t airtime;         /* 1: the channel below; 0: the ideal channel */
  uint32_t bit_rate_bps;    /* 2 000 000: radio://.../2M */
  uint32_t address_bytes;   /* 5 */
  uint32_t crc_bytes;       /* 2 */
  uint32_t settle_us;       /* 130: standby to TX or RX (Tstby2a) */
  uint32_t irq_us;          /* 6: TIRQ at 2 Mbps */
  uint32_t ard_us;          /* 500: auto-retransmit delay, end of a packet to its retransmission */
  uint32_t arc;             /* 3: automatic retransmissions */
  uint32_t usb_bulk_us;     /* 830: one bulk transfer between the host and the dongle */
  uint32_t usb_setup_us;    /* 1000: one vendor setup (address, channel, acknowledgements on or off) */
  uint32_t resends;         /* 100: cflib sends an unacknowledged packet again this many times */
  uint32_t poll_idle_us;    /* 10 000: cflib's wait between empty polls of a quiet link */
  uint32_t poll_burst;      /* 10: polls sent back to back after an ack that carried data */
  uint32_t ping_period_us;  /* 100 000: cflib's link-statistics ping (9 bytes, echoed) on every link; 0: none */
};

/* one module's link */
struct hmq_radio_link {
  uint32_t radio;                            /* the radio that serves it */
  uint32_t latency_us, jitter_us, spread_us; /* around the channel (see above) */
  double loss;                               /* probability a packet or an ack is lost on air */
};

struct hmq_radio_packet {
  uint64_t at_us;   /* arrives (pools), or became ready to send (queues) */
  uint8_t module;   /* to (host -> module) or from (module -> host) */
  uint8_t len;
  uint8_t stamp_at; /* a broadcast's u64 host time at this byte is stamped as it leaves (0: none) */
  uint8_t link;     /* 1: cflib's own link traffic (a ping's echo), carried but never handed to the host */
  uint8_t data[HMQ_PROTO_MTU];
  uint32_t order;   /* queues: handed over in this order (packets queued at one instant keep it) */
};

struct hmq_radio_ring {
  struct hmq_radio_packet p[HMQ_RADIO_RING];
  uint8_t head, count;
};

/* what a radio did, since the start */
struct hmq_radio_stats {
  uint64_t busy_us;          /* transactions' durations, summed (utilisation = busy / elapsed) */
  uint64_t air_us;           /* of which packets and acks on air */
  uint64_t link_us;          /* of which cflib's own polls and pings (they fill what the traffic leaves) */
  uint32_t unicasts;         /* host packets carried (delivered or given up) */
  uint32_t broadcasts;
  uint32_t polls;            /* null packets */
  uint32_t pings;            /* cflib's pings, and their echoes carried back */
  uint32_t attempts;         /* packets on air (first tries, retransmissions and resends) */
  uint32_t retransmits;      /* automatic retransmissions */
  uint32_t resends;          /* cflib's sends again after ARC retransmissions failed (a transaction each) */
  uint32_t failed;           /* unicasts given up after every resend */
  uint32_t setups;           /* USB vendor setups */
  uint32_t uplinks;          /* module packets carried on acks */
  uint32_t queue_drops;      /* packets refused: the queue to the radio was full */
  uint32_t broadcast_misses; /* a module did not hear a broadcast */
  /* how long packets waited: a host packet for its transaction to start, a module packet for an ack */
  uint32_t wait_max_us, cast_wait_max_us, up_wait_max_us;
  uint64_t wait_sum_us, cast_wait_sum_us, up_wait_sum_us; /* summed, for the means */
};

/* a radio's state */
struct hmq_radio_channel {
  uint64_t free_us;          /* the end of the transaction in progress */
  int32_t addressed;         /* the module the dongle is set to; HMQ_RADIO_BROADCAST_ADDRESS; -2 none yet */
  uint32_t ack_off;          /* acknowledgements are off (after a broadcast) */
  struct hmq_radio_ring casts;
  struct hmq_radio_stats stats;
};

struct hmq_radio {
  uint32_t n_modules, n_radios;
  struct hmq_radio_params params[HMQ_RADIO_MAX];
  struct hmq_radio_link link[HMQ_MAX_MODULES];
  struct hmq_radio_channel channel[HMQ_RADIO_MAX];
  struct hmq_radio_ring host_q[HMQ_MAX_MODULES]; /* host -> module, waiting for the radio */
  struct hmq_radio_ring ack_q[HMQ_MAX_MODULES];  /* module -> host, waiting for an ack */
  uint64_t poll_due_us[HMQ_MAX_MODULES];         /* when cflib polls the link next */
  uint64_t ping_due_us[HMQ_MAX_MODULES];         /* when cflib pings it next */
  uint32_t empty_polls[HMQ_MAX_MODULES];         /* acks without data since the last with */
  /* cflib sending an unacknowledged packet again: the same packet (data, ping or null), a transaction each */
  uint64_t resend_due_us[HMQ_MAX_MODULES];       /* when the failure is back and the link sends it again */
  uint32_t sends[HMQ_MAX_MODULES];               /* sends of that packet so far, unacknowledged */
  uint8_t resend_kind[HMQ_MAX_MODULES];          /* what is sent again (0: nothing) */
  uint8_t heard[HMQ_MAX_MODULES];                /* the module heard it (Safelink: later copies are dropped) */
  /* past the channel: unordered pools, each packet with its arrival time */
  struct hmq_radio_packet down[HMQ_RADIO_QUEUE], up[HMQ_RADIO_QUEUE];
  uint32_t n_down, n_up;
  uint32_t sent, lost, overflow; /* packets offered (each way), lost on air, refused (pools full) */
  uint32_t order;                /* the next queued packet's place */
  uint64_t rng[4];
};

/* the Crazyradio's figures (docs/radio.md) */
void hmq_radio_params_default(struct hmq_radio_params *p);

/* every module on radio 0, every radio ideal (airtime 0) with the default figures otherwise */
void hmq_radio_init(struct hmq_radio *r, uint32_t n_modules, uint64_t seed);

/* ---- costs, for the simulation and for the commander's budget ---- */

/* one ESB packet with `payload` bytes on air: preamble, address, 9-bit control field, payload, CRC */
double hmq_radio_on_air_us(const struct hmq_radio_params *p, unsigned payload_bytes);

/* a unicast acknowledged at the first attempt, its ack carrying ack_payload bytes, after `setups` vendor setups */
double hmq_radio_unicast_us(const struct hmq_radio_params *p, unsigned payload_bytes, unsigned ack_payload_bytes,
                            unsigned setups);

/* what each failed attempt adds: the packet on air and the retransmit delay */
double hmq_radio_retransmit_us(const struct hmq_radio_params *p, unsigned payload_bytes);

/* a broadcast: the bulk transfer out, TX settling, the packet on air, the IRQ, after `setups` vendor setups */
double hmq_radio_broadcast_us(const struct hmq_radio_params *p, unsigned payload_bytes, unsigned setups);

/* ---- the host's side ---- */

/* an app-channel packet (len <= HMQ_PROTO_MTU) to one module, handed over at now_us */
void hmq_radio_send(struct hmq_radio *r, int module, const uint8_t *pkt, size_t len, uint64_t now_us);

/* one broadcast on radio `radio` (every radio when negative), reaching its modules */
void hmq_radio_broadcast(struct hmq_radio *r, int radio, const uint8_t *pkt, size_t len, uint64_t now_us);

/*
 * ... whose u64 host time at byte stamp_at (the SYNC_BEACON's host_us: 4) is
 * stamped when the host writes it to the dongle, after it waited for the radio
 * and re-addressed it: the transport stamps a beacon as it leaves.
 */
void hmq_radio_broadcast_stamped(struct hmq_radio *r, int radio, const uint8_t *pkt, size_t len, unsigned stamp_at,
                                 uint64_t now_us);

/* the earliest module packet that has reached the host by now_us: its length (0: none), *module the sender */
size_t hmq_radio_host_pop(struct hmq_radio *r, uint64_t now_us, uint8_t *out, int *module);

/* ---- the modules' side ---- */

/* a packet a module sends at now_us (it waits for an ack on a real radio) */
void hmq_radio_module_send(struct hmq_radio *r, int module, const uint8_t *pkt, size_t len, uint64_t now_us);

/* ---- the event loop (hmq_world_run_radio drives it) ---- */

/* when the next transaction starts given what is queued now; UINT64_MAX when the radios have nothing to do */
uint64_t hmq_radio_next_start_us(const struct hmq_radio *r);

/* start the earliest transaction (at hmq_radio_next_start_us): its packets go into the pools with their arrival times */
void hmq_radio_start_next(struct hmq_radio *r);

/* the earliest packet in a pool: its index, -1 when empty */
int hmq_radio_earliest(const struct hmq_radio_packet *pool, uint32_t n);

/* take packet k out of a pool */
void hmq_radio_take(struct hmq_radio_packet *pool, uint32_t *n, int k);

#endif /* HMQ_RADIO_H */
