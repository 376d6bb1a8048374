/*
 * hmq_module_priv.h: what the module runtime's files share (not a public API).
 *   hmq_module.c         init, limits and gains, the control step, status
 *   hmq_module_rx.c      packets in (dispatch, clock, poses, commands) and out (replies, STATUS)
 *   hmq_module_upload.c  chunked uploads and what a commit applies
 *   hmq_modes.c          the mode machine
 */
#ifndef HMQ_MODULE_PRIV_H
#define HMQ_MODULE_PRIV_H

#include "hmq_module.h"

#define HMQ_NEVER UINT32_MAX

static inline const struct hmq_config *hmq_active_config(const struct hmq_module *m) { return &m->cfg[m->active]; }

static inline bool hmq_configured(const struct hmq_module *m) { return hmq_active_config(m)->valid; }

/* structure time (us) at the board's local time, 0 until the clock is synchronised */
static inline uint64_t hmq_structure_at(const struct hmq_module *m, uint64_t local_us) {
  return hmq_clock_synced(&m->clock) ? hmq_clock_host_time(&m->clock, local_us) : 0;
}

/* structure time now: at the last step, or the clock's reading before the first */
static inline uint64_t hmq_structure_now(const struct hmq_module *m) {
  return m->stepped ? m->structure_us : hmq_structure_at(m, m->now_local_us);
}

/* age of the newest pose at structure time now; HMQ_NEVER before the first or without a clock */
static inline uint32_t hmq_mocap_age_us(const struct hmq_module *m, uint64_t now) {
  if (!m->est.initialized || now == 0) return HMQ_NEVER; /* no time to read the pose's age in */
  if (now < m->est.last_mocap_us) return 0;
  uint64_t age = now - m->est.last_mocap_us;
  return age > HMQ_NEVER ? HMQ_NEVER : (uint32_t)age;
}

/* the platform has withdrawn the motors for less than its re-arm grace (hmq_module_set_rearm_grace): not a disarm yet */
static inline bool hmq_rearming(const struct hmq_module *m) {
  return !m->motors_allowed && m->withdrawn && m->mono_us - m->withdrawn_us < m->rearm_grace_us;
}

/* outgoing packets (hmq_module_rx.c) */
void hmq_tx_push(struct hmq_module *m, const uint8_t *pkt, size_t len);
void hmq_send_status(struct hmq_module *m);

void hmq_send_ack(struct hmq_module *m, uint8_t for_type, int code);

/* a dropped packet: counted and remembered; returns code */
int hmq_drop(struct hmq_module *m, int code);

/* ... and answered when the host asked for an answer */
int hmq_refuse(struct hmq_module *m, uint8_t type, int code);

/* a ROTOR_REPORT of this module's stopped rotors not yet announced, at most every HMQ_ROTOR_REPORT_US */
void hmq_report_rotors(struct hmq_module *m);

/* uploads (hmq_module_upload.c) */
int hmq_on_upload_begin(struct hmq_module *m, const uint8_t *a, size_t n);
int hmq_on_upload_chunk(struct hmq_module *m, const uint8_t *a, size_t n);
int hmq_on_upload_commit(struct hmq_module *m, const uint8_t *a, size_t n);

#endif /* HMQ_MODULE_PRIV_H */
