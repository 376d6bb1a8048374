#include <string.h>

#include "hmq_error.h"
#include "hmq_module_priv.h"
#include "hmq_modes.h"

/* packets in (dispatch, clock, poses, commands) and out (replies, STATUS) */

#define START_AHEAD_MAX_US 60000000u /* a start more than 60 s ahead is a corrupted time, not a plan */

/* ---- outgoing packets ---- */

void hmq_tx_push(struct hmq_module *m, const uint8_t *pkt, size_t len) {
  if (m->tx_count == HMQ_TX_QUEUE) {
    m->tx_dropped++;
    return;
  }
  int slot = (m->tx_head + m->tx_count) % HMQ_TX_QUEUE;
  memcpy(m->tx[slot], pkt, len);
  m->tx_len[slot] = (uint8_t)len;
  m->tx_count++;
}

static void header(uint8_t *p, uint8_t type) {
  p[0] = HMQ_PROTO_VERSION;
  p[1] = type;
}

void hmq_send_ack(struct hmq_module *m, uint8_t for_type, int code) {
  uint8_t p[5];
  header(p, HMQ_MSG_ACK);
  p[2] = for_type;
  p[3] = (uint8_t)(int8_t)code;
  p[4] = m->mode;
  hmq_tx_push(m, p, sizeof(p));
}

static uint16_t sat16(uint32_t v) { return v > 0xFFFFu ? 0xFFFFu : (uint16_t)v; }

static uint8_t popcount32(uint32_t v) {
  uint8_t n = 0;
  for (; v; v &= v - 1) n++;
  return n;
}

void hmq_send_status(struct hmq_module *m) {
  uint8_t p[HMQ_STATUS_BYTES];
  memset(p, 0, sizeof(p));
  uint64_t now = hmq_structure_now(m);
  uint32_t age = hmq_mocap_age_us(m, now);
  header(p, HMQ_MSG_STATUS);
  p[2] = m->mode;
  p[3] = (uint8_t)m->last_error;
  p[4] = (uint8_t)((hmq_configured(m) ? HMQ_STATUS_CONFIGURED : 0u) | (m->has_program ? HMQ_STATUS_PROGRAM : 0u) |
                   (hmq_clock_synced(&m->clock) ? HMQ_STATUS_SYNCED : 0u) |
                   (age <= m->limits.mocap_timeout_us ? HMQ_STATUS_MOCAP_FRESH : 0u) |
                   (m->started ? HMQ_STATUS_STARTED : 0u) | (m->motors_allowed ? HMQ_STATUS_MOTORS_ALLOWED : 0u));
  p[5] = m->index;
  hmq_put_u16(p + 6, sat16(m->clock.spread_us));
  hmq_put_u16(p + 8, sat16(m->clock.latency_us));
  hmq_put_u16(p + 10, age == HMQ_NEVER ? 0xFFFFu : sat16(age / 1000u));
  hmq_put_u16(p + 12, sat16(m->saturated_steps));
  hmq_put_u16(p + 14, sat16(m->rx_errors));
  hmq_put_u64(p + 16, now);
  p[24] = (uint8_t)m->safety_reason;
  /* 25..27: pose delivery: how many arrived (mod 256) and the oldest on arrival since the last STATUS (0.1 ms);
   * 28: this module's rotors out of the allocation (low nibble) and found stopped by it (high); 29: how many
   * rotors of the structure its allocation leaves out */
  p[25] = (uint8_t)m->delivery.poses;
  hmq_put_u16(p + 26, sat16(hmq_delivery_take_age_max(&m->delivery) / 100u));
  p[28] = (uint8_t)(((m->failed_rotors >> (HMQ_ROTORS_PER_MODULE * m->index)) & 0xFu) | (m->detect.detected << 4));
  p[29] = popcount32(m->failed_rotors);
  hmq_tx_push(m, p, sizeof(p));
  m->last_status_us = m->mono_us;
  m->status_mode = m->mode;
}

int hmq_drop(struct hmq_module *m, int code) {
  m->rx_errors++;
  m->last_error = (int8_t)code;
  return code;
}

int hmq_refuse(struct hmq_module *m, uint8_t type, int code) {
  hmq_drop(m, code);
  switch (type) {
    case HMQ_MSG_STATUS_REQUEST:
    case HMQ_MSG_UPLOAD_BEGIN:
    case HMQ_MSG_ARM:
    case HMQ_MSG_START:
    case HMQ_MSG_LAND:
    case HMQ_MSG_DISARM:
    case HMQ_MSG_EMERGENCY:
    case HMQ_MSG_ROTOR_FAILED:
      hmq_send_ack(m, type, code);
      break;
    default:
      break; /* beacons and poses are never answered; chunks and commits answer themselves */
  }
  return code;
}

/* ---- clock ---- */

static int on_sync(struct hmq_module *m, uint8_t type, const uint8_t *a, size_t n, uint64_t local_us) {
  if (n != (type == HMQ_MSG_SYNC_BEACON ? 11u : 10u)) return hmq_drop(m, HMQ_ERR_PACKET_LENGTH);
  uint16_t seq = hmq_get_u16(a);
  uint64_t host_us = hmq_get_u64(a + 2);
  if (host_us >= HMQ_CLOCK_MAX_US) return hmq_drop(m, HMQ_ERR_PACKET_RANGE);
  /* a broadcast beacon reaches every module with the same delay, so its error is common to the
   * structure and cancels between modules; when beacons are broadcast, unicast requests (each
   * link's own jitter) stay out of the filter. Without broadcast every sample helps. */
  if (type == HMQ_MSG_SYNC_BEACON) {
    m->beacons_broadcast = (a[10] & HMQ_BEACON_BROADCAST) != 0;
    hmq_clock_add_sample(&m->clock, local_us, host_us);
  } else if (!m->beacons_broadcast) {
    hmq_clock_add_sample(&m->clock, local_us, host_us);
  }
  if (type == HMQ_MSG_SYNC_REQUEST) {
    uint8_t p[26];
    header(p, HMQ_MSG_SYNC_REPLY);
    hmq_put_u16(p + 2, seq);
    hmq_put_u32(p + 4, (uint32_t)host_us);
    hmq_put_u64(p + 8, local_us);
    hmq_put_u16(p + 16, 0); /* turnaround: filled in when the packet leaves (hmq_module_pop_tx) */
    hmq_put_u64(p + 18, hmq_clock_synced(&m->clock) ? hmq_clock_host_time(&m->clock, local_us) : UINT64_MAX);
    hmq_tx_push(m, p, sizeof(p));
  }
  return HMQ_OK;
}

static int on_sync_rtt(struct hmq_module *m, const uint8_t *a, size_t n, uint64_t local_us) {
  if (n != 6) return hmq_drop(m, HMQ_ERR_PACKET_LENGTH);
  uint32_t rtt = hmq_get_u32(a + 2);
  if (rtt > 1000000u) return hmq_drop(m, HMQ_ERR_PACKET_RANGE);
  hmq_clock_add_rtt(&m->clock, rtt, local_us);
  return HMQ_OK;
}

/* ---- mocap ---- */

static int on_mocap(struct hmq_module *m, const uint8_t *a, size_t n, uint64_t local_us) {
  if (n != 14) return hmq_drop(m, HMQ_ERR_PACKET_LENGTH);
  if (!hmq_clock_synced(&m->clock)) {
    m->mocap_dropped++; /* a pose stamped in a time we cannot read yet */
    return HMQ_ERR_NOT_SYNCED;
  }
  uint64_t now = hmq_clock_host_time(&m->clock, local_us);
  /* the stamp carries the low 32 bits of structure time: the full time is the nearest one */
  int32_t back = (int32_t)((uint32_t)now - hmq_get_u32(a));
  uint64_t t = (uint64_t)((int64_t)now - back);
  struct hmq_vec pos = hmq_mkvec(0.001f * (float)(int16_t)hmq_get_u16(a + 4), 0.001f * (float)(int16_t)hmq_get_u16(a + 6),
                                 0.001f * (float)(int16_t)hmq_get_u16(a + 8));
  struct hmq_quat q = hmq_quat_unpack(hmq_get_u32(a + 10));
  hmq_delivery_pose(&m->delivery, now, t);
  int err = hmq_est_mocap(&m->est, t, pos, q);
  if (err) m->mocap_dropped++;
  return err;
}

/* a beacon and a pose in one packet (MOCAP_BEACON): the beacon first, so the pose is read on the clock it
 * just updated; one broadcast per pose then carries both (docs/radio.md) */
static int on_mocap_beacon(struct hmq_module *m, const uint8_t *a, size_t n, uint64_t local_us) {
  if (n != 25) return hmq_drop(m, HMQ_ERR_PACKET_LENGTH);
  int err = on_sync(m, HMQ_MSG_SYNC_BEACON, a, 11, local_us);
  return err ? err : on_mocap(m, a + 11, 14, local_us);
}

/* ---- commands ---- */

/* ARM's guards, each with its reason; the mode table decides the rest */
static int arm_guards(const struct hmq_module *m) {
  if (m->mode == HMQ_MODE_ARMED || m->mode > HMQ_MODE_SYNCED) return HMQ_OK; /* a retry, or the table refuses */
  if (!hmq_configured(m)) return HMQ_ERR_NO_CONFIG;
  if (!hmq_clock_synced(&m->clock)) return HMQ_ERR_NOT_SYNCED;
  if (!m->has_program || hmq_program_validate(&m->program, hmq_active_config(m)->dof) != HMQ_OK)
    return HMQ_ERR_NO_PROGRAM;
  if (hmq_mocap_age_us(m, hmq_structure_now(m)) > m->limits.arm_mocap_age_us) return HMQ_ERR_NO_MOCAP;
  if (!m->motors_allowed && !hmq_rearming(m)) return HMQ_ERR_MOTORS_STOPPED;
  if (m->imu_bad_steps > 0) return HMQ_ERR_SENSOR;
  return HMQ_OK;
}

/* START: one structure, one start. A start already past is refused, never joined late. */
static int on_start(struct hmq_module *m, uint64_t start) {
  /* started: the same time again is a retry whose ack was lost; another time (a START delayed from an
   * earlier attempt, or forged) is not this structure's start and never moves it */
  if (m->started && (m->mode == HMQ_MODE_ARMED || m->mode == HMQ_MODE_FLYING))
    return start == m->start_us ? HMQ_OK : HMQ_ERR_BUSY;
  if (start >= HMQ_CLOCK_MAX_US) return HMQ_ERR_PACKET_RANGE;
  if (m->mode != HMQ_MODE_ARMED) return HMQ_ERR_BUSY;
  uint64_t now = hmq_structure_now(m);
  if (start < now) return HMQ_ERR_START_LATE;
  if (start - now > START_AHEAD_MAX_US) return HMQ_ERR_PACKET_RANGE;
  m->start_us = start;
  m->started = true;
  return HMQ_OK;
}

static int on_command(struct hmq_module *m, uint8_t type, const uint8_t *a, size_t n) {
  size_t want = type == HMQ_MSG_START ? 8 : 0;
  if (n != want) return hmq_refuse(m, type, HMQ_ERR_PACKET_LENGTH);
  int err;
  switch (type) {
    case HMQ_MSG_ARM:
      err = arm_guards(m);
      if (!err) err = hmq_mode_event(m, HMQ_EV_ARM, 0);
      break;
    case HMQ_MSG_START: err = on_start(m, hmq_get_u64(a)); break;
    case HMQ_MSG_LAND: err = hmq_mode_event(m, HMQ_EV_LAND, 0); break;
    case HMQ_MSG_DISARM: err = hmq_mode_event(m, HMQ_EV_DISARM, 0); break;
    default: err = hmq_mode_event(m, HMQ_EV_EMERGENCY, HMQ_ERR_EMERGENCY_STOP); break;
  }
  if (err) return hmq_refuse(m, type, err);
  hmq_send_ack(m, type, HMQ_OK);
  return HMQ_OK;
}

/* ---- rotor failures (issue 13, docs/allocation.md) ---- */

static int on_rotor_failed(struct hmq_module *m, const uint8_t *a, size_t n) {
  if (n != 4) return hmq_refuse(m, HMQ_MSG_ROTOR_FAILED, HMQ_ERR_PACKET_LENGTH);
  if (!hmq_configured(m)) return hmq_refuse(m, HMQ_MSG_ROTOR_FAILED, HMQ_ERR_NO_CONFIG);
  uint32_t mask = hmq_get_u32(a);
  int n_rotors = hmq_active_config(m)->s.n_rotors;
  if (n_rotors < 32 && (mask >> n_rotors) != 0) return hmq_refuse(m, HMQ_MSG_ROTOR_FAILED, HMQ_ERR_PACKET_RANGE);
  /* in flight a rotor once out stays out (giving it back is for the ground): the announced rotors join
   * the set, so that a host that lost track of it (restarted) can still announce another one */
  if (hmq_mode_busy(m)) mask |= m->failed_rotors;
  m->failed_rotors = mask; /* the next step allocates without them */
  hmq_send_ack(m, HMQ_MSG_ROTOR_FAILED, HMQ_OK);
  return HMQ_OK;
}

void hmq_report_rotors(struct hmq_module *m) {
  uint8_t own = (uint8_t)((m->failed_rotors >> (HMQ_ROTORS_PER_MODULE * m->index)) & 0xFu);
  uint8_t pending = (uint8_t)(m->detect.detected & ~own);
  if (!pending || (m->last_report_us != 0 && m->mono_us - m->last_report_us < HMQ_ROTOR_REPORT_US)) return;
  uint8_t p[12];
  header(p, HMQ_MSG_ROTOR_REPORT);
  p[2] = m->index;
  p[3] = m->detect.detected;
  for (int j = 0; j < HMQ_ROTORS_PER_MODULE; j++)
    p[4 + j] = (uint8_t)(hmq_clampf(m->detect.effectiveness[j], 0.0f, 1.0f) * 100.0f + 0.5f);
  hmq_put_u32(p + 8, (uint32_t)(hmq_structure_now(m) / 1000u));
  hmq_tx_push(m, p, sizeof(p));
  m->last_report_us = m->mono_us;
}

int hmq_module_receive(struct hmq_module *m, const uint8_t *pkt, size_t len, uint64_t local_us) {
  if (!m || !pkt) return HMQ_ERR_NULL;
  if (len < HMQ_PROTO_HEADER || len > HMQ_PROTO_MTU) return hmq_drop(m, HMQ_ERR_PACKET_LENGTH);
  uint8_t type = pkt[1];
  if (pkt[0] != HMQ_PROTO_VERSION) return hmq_refuse(m, type, HMQ_ERR_PACKET_VERSION);
  const uint8_t *a = pkt + HMQ_PROTO_HEADER;
  size_t n = len - HMQ_PROTO_HEADER;
  int err;
  switch (type) {
    case HMQ_MSG_STATUS_REQUEST:
      if (n != 0) return hmq_refuse(m, type, HMQ_ERR_PACKET_LENGTH);
      hmq_send_status(m);
      err = HMQ_OK;
      break;
    case HMQ_MSG_UPLOAD_BEGIN: err = hmq_on_upload_begin(m, a, n); break;
    case HMQ_MSG_UPLOAD_CHUNK: err = hmq_on_upload_chunk(m, a, n); break;
    case HMQ_MSG_UPLOAD_COMMIT: err = hmq_on_upload_commit(m, a, n); break;
    case HMQ_MSG_SYNC_BEACON:
    case HMQ_MSG_SYNC_REQUEST: err = on_sync(m, type, a, n, local_us); break;
    case HMQ_MSG_SYNC_RTT: err = on_sync_rtt(m, a, n, local_us); break;
    case HMQ_MSG_MOCAP: err = on_mocap(m, a, n, local_us); break;
    case HMQ_MSG_MOCAP_BEACON: err = on_mocap_beacon(m, a, n, local_us); break;
    case HMQ_MSG_ARM:
    case HMQ_MSG_START:
    case HMQ_MSG_LAND:
    case HMQ_MSG_DISARM:
    case HMQ_MSG_EMERGENCY: err = on_command(m, type, a, n); break;
    case HMQ_MSG_ROTOR_FAILED: err = on_rotor_failed(m, a, n); break;
    default:
      return hmq_drop(m, HMQ_ERR_PACKET_TYPE);
  }
  /* a well-formed packet, even a refused request, shows the host is there */
  if (err != HMQ_ERR_PACKET_LENGTH) {
    m->host_seen = true;
    m->last_rx_us = m->mono_us;
  }
  if (!err) m->rx_ok++;
  return err;
}

size_t hmq_module_pop_tx(struct hmq_module *m, uint8_t *buf) {
  if (!m || !buf || m->tx_count == 0) return 0;
  uint8_t *p = m->tx[m->tx_head];
  size_t len = m->tx_len[m->tx_head];
  if (p[1] == HMQ_MSG_SYNC_REPLY) {
    uint64_t rx = hmq_get_u64(p + 8);
    uint64_t turnaround = m->now_local_us > rx ? m->now_local_us - rx : 0;
    hmq_put_u16(p + 16, turnaround > 0xFFFFu ? 0xFFFFu : (uint16_t)turnaround);
  }
  memcpy(buf, p, len);
  m->tx_head = (uint8_t)((m->tx_head + 1) % HMQ_TX_QUEUE);
  m->tx_count--;
  return len;
}
