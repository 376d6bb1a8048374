/*
 * hmq_sitl.h: the bridge's side of the firmware in the loop. One firmware
 * process per module (firmware/sitl), each on a SOCK_SEQPACKET socket
 * (firmware/sitl/sitl_wire.h), stepped in lockstep with the world's physics:
 *
 *   every 1 ms of host time: each module's IMU sample (the world's sensors)
 *   goes out as a TICK at the module's local time, every firmware answers
 *   with its motors' ratios, and the physics runs 1 ms under those ratios
 *   (ratio / 65535 of each rotor's max thrust, the world's linear motor);
 *   between ticks: CRTP packets from the clients reach their firmware at the
 *   time the link model says, and what the firmwares send reaches the host
 *   (hmq_sitl_host_pop) after the link's latency.
 *
 * The link: app-channel packets take the world's radio (per module latency
 * and uniform jitter each way, its loss), the firmware's other CRTP services
 * go straight through, as the bridge's emulated endpoints answer them (their
 * TOC downloads over cflib's UDP driver have no resend); each class in order.
 */
#ifndef HMQ_SITL_H
#define HMQ_SITL_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "hmq_world.h"

#define HMQ_SITL_QUEUE 512
#define HMQ_SITL_TICK_US 1000
#define HMQ_SITL_CRTP_MAX 31

struct hmq_sitl_packet {
  uint64_t at_us; /* host time it arrives */
  uint8_t module;
  uint8_t len;
  uint8_t data[HMQ_SITL_CRTP_MAX];
};

struct hmq_sitl {
  int n_modules;
  int fd[HMQ_MAX_MODULES];
  int answer_timeout_ms;            /* wall time a firmware has to answer before it counts as hung */
  uint64_t next_tick_us;            /* host time of the next tick */
  float vbat[HMQ_MAX_MODULES];      /* V at each board (the caller's battery) */
  /* what each firmware said last */
  uint16_t ratio[HMQ_MAX_MODULES][4];
  uint8_t app_mode[HMQ_MAX_MODULES];
  float app_ref[HMQ_MAX_MODULES][3];
  uint32_t app_t_ms[HMQ_MAX_MODULES];
  uint16_t supervisor_info[HMQ_MAX_MODULES];
  /* the links, in order each way */
  uint64_t down_last_us[2 * HMQ_MAX_MODULES], up_last_us[2 * HMQ_MAX_MODULES]; /* [2 i + app channel] */
  struct hmq_sitl_packet down[HMQ_SITL_QUEUE], up[HMQ_SITL_QUEUE];
  uint32_t n_down, n_up;
  uint32_t sent, lost, overflow;
  uint64_t ticks;
  /* a firmware that died, hung or spoke nonsense: which, and why */
  int failed_module;
  int error;                        /* 0, or HMQ_SITL_ERR_* */
};

enum { HMQ_SITL_ERR_DIED = 1, HMQ_SITL_ERR_HUNG = 2, HMQ_SITL_ERR_PROTOCOL = 3 };

/* sizeof(struct hmq_sitl), for the ctypes mirror's check */
unsigned long hmq_sitl_sizeof(void);

/* the world's time is the bridge's; n fds, one per module, in module order */
void hmq_sitl_init(struct hmq_sitl *s, int n, const int *fds, uint64_t now_us);

/*
 * Run ticks and packet deliveries while the next is due at or before
 * until_us; returns early once a packet has reached the host. Returns the
 * ticks run, or -1 when a firmware failed (failed_module, error).
 */
int hmq_sitl_run(struct hmq_sitl *s, struct hmq_world *w, uint64_t until_us);

/* a CRTP packet (header + data) from a client for module, at host time now_us */
void hmq_sitl_send(struct hmq_sitl *s, struct hmq_world *w, int module, const uint8_t *crtp, size_t len, uint64_t now_us);

/* the next packet that has reached the host by now_us: its length (0: none), *module the sender */
size_t hmq_sitl_host_pop(struct hmq_sitl *s, uint64_t now_us, uint8_t *out, int *module);

/* the earliest host time a packet reaches the host (UINT64_MAX: none in flight) */
uint64_t hmq_sitl_next_up_us(const struct hmq_sitl *s);

/* open or close module's downlink (a test of the firmware's send failures); -1 when it failed */
int hmq_sitl_link(struct hmq_sitl *s, struct hmq_world *w, int module, bool downlink_ok);

#endif /* HMQ_SITL_H */
