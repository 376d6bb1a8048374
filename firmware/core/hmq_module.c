#include "hmq_module.h"

#include <string.h>

#include "hmq_error.h"

#define NEVER UINT32_MAX

void hmq_limits_default(struct hmq_limits *l) {
  l->mocap_timeout_us = 100000;
  l->arm_mocap_age_us = 100000;
  l->failsafe_hold_us = 1000000;
  l->blind_descent_us = 3000000;
  l->blind_thrust = 0.85f;
  l->host_timeout_us = 1000000;
  l->land_speed = 0.3f;
  l->land_z = 0.05f;
  l->status_period_us = 200000;
}

void hmq_module_init(struct hmq_module *m) {
  memset(m, 0, sizeof(*m));
  hmq_gains_default(&m->gains);
  hmq_limits_default(&m->limits);
  hmq_est_gains_default(&m->est_gains);
  hmq_clock_init(&m->clock);
  hmq_est_init(&m->est, 0.0f, &m->est_gains);
  m->att_ref = hmq_mkquat(1.0f, 0.0f, 0.0f, 0.0f);
  m->mode = HMQ_MODE_IDLE;
}

static const struct hmq_config *active_config(const struct hmq_module *m) { return &m->cfg[m->active]; }

static bool configured(const struct hmq_module *m) { return active_config(m)->valid; }

/* armed, or the motors may be turning */
static bool busy(const struct hmq_module *m) {
  return m->mode == HMQ_MODE_ARMED || m->mode == HMQ_MODE_FLYING || m->mode == HMQ_MODE_LANDING ||
         m->mode == HMQ_MODE_FAILSAFE;
}

/* the mode a module at rest is in */
static uint8_t rest_mode(const struct hmq_module *m) {
  if (!configured(m)) return HMQ_MODE_IDLE;
  return hmq_clock_synced(&m->clock) ? HMQ_MODE_SYNCED : HMQ_MODE_CONFIGURED;
}

static uint64_t structure_now(const struct hmq_module *m) {
  return hmq_clock_synced(&m->clock) ? hmq_clock_host_time(&m->clock, m->now_local_us) : 0;
}

static uint32_t mocap_age_us(const struct hmq_module *m, uint64_t now) {
  if (!m->est.initialized || now < m->est.last_mocap_us) return m->est.initialized ? 0 : NEVER;
  uint64_t age = now - m->est.last_mocap_us;
  return age > NEVER ? NEVER : (uint32_t)age;
}

static void set_mode(struct hmq_module *m, uint8_t mode) {
  m->mode = mode;
  m->mode_since_us = structure_now(m);
}

/* ---- outgoing packets ---- */

static void tx_push(struct hmq_module *m, const uint8_t *pkt, size_t len) {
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

static void send_ack(struct hmq_module *m, uint8_t for_type, int code) {
  uint8_t p[5];
  header(p, HMQ_MSG_ACK);
  p[2] = for_type;
  p[3] = (uint8_t)(int8_t)code;
  p[4] = m->mode;
  tx_push(m, p, sizeof(p));
}

static uint16_t sat16(uint32_t v) { return v > 0xFFFFu ? 0xFFFFu : (uint16_t)v; }

static void send_status(struct hmq_module *m) {
  uint8_t p[24];
  uint64_t now = structure_now(m);
  uint32_t age = mocap_age_us(m, now);
  header(p, HMQ_MSG_STATUS);
  p[2] = m->mode;
  p[3] = (uint8_t)m->last_error;
  p[4] = (uint8_t)((configured(m) ? 1u : 0u) | (m->has_program ? 2u : 0u) | (hmq_clock_synced(&m->clock) ? 4u : 0u) |
                   (age <= m->limits.mocap_timeout_us ? 8u : 0u) | (m->started ? 16u : 0u));
  p[5] = m->index;
  hmq_put_u16(p + 6, sat16(m->clock.spread_us));
  hmq_put_u16(p + 8, sat16(m->clock.latency_us));
  hmq_put_u16(p + 10, age == NEVER ? 0xFFFFu : sat16(age / 1000u));
  hmq_put_u16(p + 12, sat16(m->saturated_steps));
  hmq_put_u16(p + 14, sat16(m->rx_errors));
  hmq_put_u64(p + 16, now);
  tx_push(m, p, sizeof(p));
  m->last_status_local_us = m->now_local_us;
}

/* a dropped packet: counted and remembered */
static int drop(struct hmq_module *m, int code) {
  m->rx_errors++;
  m->last_error = (int8_t)code;
  return code;
}

/* ... and answered when the host asked for an answer */
static int refuse(struct hmq_module *m, uint8_t type, int code) {
  drop(m, code);
  switch (type) {
    case HMQ_MSG_STATUS_REQUEST:
    case HMQ_MSG_UPLOAD_BEGIN:
    case HMQ_MSG_ARM:
    case HMQ_MSG_START:
    case HMQ_MSG_LAND:
    case HMQ_MSG_DISARM:
    case HMQ_MSG_EMERGENCY:
      send_ack(m, type, code);
      break;
    default:
      break; /* beacons and poses are never answered; chunks and commits answer themselves */
  }
  return code;
}

/* ---- uploads ---- */

static int apply_config(struct hmq_module *m, const uint8_t *data, size_t len) {
  struct hmq_structure_spec spec;
  uint8_t index;
  int err = hmq_decode_config(data, len, &spec, &index);
  if (err) return err;
  struct hmq_config *next = &m->cfg[1 - m->active];
  err = hmq_config_build(&spec, next, NULL);
  if (err) return err;
  if (!next->hover.feasible) {
    next->valid = false;
    return HMQ_ERR_HOVER;
  }
  m->active = (uint8_t)(1 - m->active);
  m->index = index;
  hmq_est_init(&m->est, spec.modules[index].yaw, &m->est_gains);
  if (m->has_program && hmq_program_validate(&m->program, next->dof) != HMQ_OK) m->has_program = false;
  m->mode = rest_mode(m);
  return HMQ_OK;
}

static int apply_program(struct hmq_module *m, const uint8_t *data, size_t len) {
  struct hmq_program p;
  int err = hmq_decode_program(data, len, &p);
  if (err) return err;
  err = hmq_program_validate(&p, configured(m) ? active_config(m)->dof : 0);
  if (err) return err;
  m->program = p;
  m->has_program = true;
  return HMQ_OK;
}

static void send_commit_result(struct hmq_module *m, uint8_t kind, int code) {
  uint8_t p[11];
  const struct hmq_config *c = active_config(m);
  bool cfg_ok = code == HMQ_OK && kind == HMQ_UPLOAD_CONFIG;
  header(p, HMQ_MSG_COMMIT_RESULT);
  p[2] = kind;
  p[3] = (uint8_t)(int8_t)code;
  p[4] = cfg_ok ? c->rank : 0;
  p[5] = cfg_ok ? c->dof : 0;
  p[6] = m->index;
  hmq_put_u32(p + 7, cfg_ok ? hmq_config_digest(c) : 0);
  tx_push(m, p, sizeof(p));
  if (kind < 3) {
    memcpy(m->up.last_commit[kind], p, sizeof(p));
    m->up.last_commit_len[kind] = sizeof(p);
  }
}

static void send_chunk_ack(struct hmq_module *m, uint8_t kind, uint16_t seq, int code) {
  uint8_t p[6];
  header(p, HMQ_MSG_CHUNK_ACK);
  p[2] = kind;
  hmq_put_u16(p + 3, seq);
  p[5] = (uint8_t)(int8_t)code;
  tx_push(m, p, sizeof(p));
}

static int on_upload_begin(struct hmq_module *m, const uint8_t *a, size_t n) {
  if (n != 7) return refuse(m, HMQ_MSG_UPLOAD_BEGIN, HMQ_ERR_PACKET_LENGTH);
  uint8_t kind = a[0];
  uint16_t total = hmq_get_u16(a + 1);
  if ((kind != HMQ_UPLOAD_CONFIG && kind != HMQ_UPLOAD_PROGRAM) || total < 1 || total > HMQ_UPLOAD_MAX)
    return refuse(m, HMQ_MSG_UPLOAD_BEGIN, HMQ_ERR_PACKET_RANGE);
  if (busy(m)) return refuse(m, HMQ_MSG_UPLOAD_BEGIN, HMQ_ERR_BUSY);
  m->up.active = true;
  m->up.kind = kind;
  m->up.total = total;
  m->up.received = 0;
  m->up.next_seq = 0;
  m->up.crc = hmq_get_u32(a + 3);
  send_ack(m, HMQ_MSG_UPLOAD_BEGIN, HMQ_OK);
  return HMQ_OK;
}

static int on_upload_chunk(struct hmq_module *m, const uint8_t *a, size_t n) {
  if (n < 4) return drop(m, HMQ_ERR_PACKET_LENGTH);
  uint8_t kind = a[0];
  uint16_t seq = hmq_get_u16(a + 1);
  size_t len = n - 3;
  int err = HMQ_OK;
  if (!m->up.active || kind != m->up.kind) err = HMQ_ERR_UPLOAD_STATE;
  else if (m->up.next_seq > 0 && seq == m->up.next_seq - 1) {
    send_chunk_ack(m, kind, seq, HMQ_OK); /* a retry whose ack was lost: already have it */
    return HMQ_OK;
  } else if (seq != m->up.next_seq) err = HMQ_ERR_CHUNK_ORDER;
  else if (m->up.received + len > m->up.total) err = HMQ_ERR_UPLOAD_STATE;
  if (err) {
    send_chunk_ack(m, kind, m->up.next_seq, err); /* says which chunk it expects */
    return drop(m, err);
  }
  memcpy(m->up.data + m->up.received, a + 3, len);
  m->up.received = (uint16_t)(m->up.received + len);
  m->up.next_seq++;
  send_chunk_ack(m, kind, seq, HMQ_OK);
  return HMQ_OK;
}

static int on_upload_commit(struct hmq_module *m, const uint8_t *a, size_t n) {
  if (n != 1) return drop(m, HMQ_ERR_PACKET_LENGTH);
  uint8_t kind = a[0];
  if (kind != HMQ_UPLOAD_CONFIG && kind != HMQ_UPLOAD_PROGRAM) return drop(m, HMQ_ERR_PACKET_RANGE);
  if (!m->up.active && m->up.last_commit_len[kind]) {
    tx_push(m, m->up.last_commit[kind], m->up.last_commit_len[kind]); /* the reply was lost: say it again */
    return HMQ_OK;
  }
  int err = HMQ_OK;
  if (!m->up.active || kind != m->up.kind || m->up.received != m->up.total) err = HMQ_ERR_UPLOAD_STATE;
  else if (hmq_crc32(0, m->up.data, m->up.total) != m->up.crc) err = HMQ_ERR_UPLOAD_CRC;
  else if (busy(m)) err = HMQ_ERR_BUSY;
  m->up.active = false;
  if (!err) err = kind == HMQ_UPLOAD_CONFIG ? apply_config(m, m->up.data, m->up.total)
                                            : apply_program(m, m->up.data, m->up.total);
  send_commit_result(m, kind, err);
  return err ? drop(m, err) : HMQ_OK;
}

/* ---- clock ---- */

static int on_sync(struct hmq_module *m, uint8_t type, const uint8_t *a, size_t n, uint64_t local_us) {
  if (n != (type == HMQ_MSG_SYNC_BEACON ? 11u : 10u)) return drop(m, HMQ_ERR_PACKET_LENGTH);
  uint16_t seq = hmq_get_u16(a);
  uint64_t host_us = hmq_get_u64(a + 2);
  if (host_us >= HMQ_CLOCK_MAX_US) return drop(m, HMQ_ERR_PACKET_RANGE);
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
    tx_push(m, p, sizeof(p));
  }
  return HMQ_OK;
}

static int on_sync_rtt(struct hmq_module *m, const uint8_t *a, size_t n) {
  if (n != 6) return drop(m, HMQ_ERR_PACKET_LENGTH);
  uint32_t rtt = hmq_get_u32(a + 2);
  if (rtt > 1000000u) return drop(m, HMQ_ERR_PACKET_RANGE);
  hmq_clock_add_rtt(&m->clock, rtt);
  return HMQ_OK;
}

/* ---- mocap ---- */

static int on_mocap(struct hmq_module *m, const uint8_t *a, size_t n, uint64_t local_us) {
  if (n != 14) return drop(m, HMQ_ERR_PACKET_LENGTH);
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
  int err = hmq_est_mocap(&m->est, t, pos, q);
  if (err) m->mocap_dropped++;
  return err;
}

/* ---- commands ---- */

static void start_landing(struct hmq_module *m) {
  set_mode(m, HMQ_MODE_LANDING);
  m->land_from = m->est.pos;
  m->land_yaw = m->ref.yaw;
}

static int try_arm(struct hmq_module *m) {
  if (m->mode == HMQ_MODE_ARMED && !m->started) return HMQ_OK; /* a retry whose ack was lost */
  if (busy(m) || m->mode == HMQ_MODE_EMERGENCY) return HMQ_ERR_BUSY;
  if (!configured(m)) return HMQ_ERR_NO_CONFIG;
  if (!hmq_clock_synced(&m->clock)) return HMQ_ERR_NOT_SYNCED;
  if (!m->has_program || hmq_program_validate(&m->program, active_config(m)->dof) != HMQ_OK)
    return HMQ_ERR_NO_PROGRAM;
  if (mocap_age_us(m, structure_now(m)) > m->limits.arm_mocap_age_us) return HMQ_ERR_NO_MOCAP;
  set_mode(m, HMQ_MODE_ARMED);
  m->started = false;
  return HMQ_OK;
}

static int try_disarm(struct hmq_module *m) {
  if (m->mode == HMQ_MODE_FLYING || m->mode == HMQ_MODE_LANDING) return HMQ_ERR_BUSY;
  if (m->mode == HMQ_MODE_FAILSAFE && m->failsafe_phase < 2) return HMQ_ERR_BUSY;
  m->started = false;
  set_mode(m, rest_mode(m));
  return HMQ_OK;
}

static int on_command(struct hmq_module *m, uint8_t type, const uint8_t *a, size_t n) {
  size_t want = type == HMQ_MSG_START ? 8 : 0;
  if (n != want) return refuse(m, type, HMQ_ERR_PACKET_LENGTH);
  int err = HMQ_OK;
  switch (type) {
    case HMQ_MSG_ARM:
      err = try_arm(m);
      break;
    case HMQ_MSG_START: {
      uint64_t start = hmq_get_u64(a);
      bool retry = m->started && start == m->start_us &&
                   (m->mode == HMQ_MODE_ARMED || m->mode == HMQ_MODE_FLYING); /* its ack was lost */
      if (retry) err = HMQ_OK;
      else if (start >= HMQ_CLOCK_MAX_US) err = HMQ_ERR_PACKET_RANGE;
      else if (m->mode != HMQ_MODE_ARMED) err = HMQ_ERR_BUSY;
      else if (start + 500000u < structure_now(m)) err = HMQ_ERR_PACKET_RANGE; /* more than 0.5 s late */
      else {
        m->start_us = start;
        m->started = true;
      }
      break;
    }
    case HMQ_MSG_LAND:
      if (m->mode == HMQ_MODE_FLYING || (m->mode == HMQ_MODE_FAILSAFE && m->failsafe_phase < 2 &&
                                         mocap_age_us(m, structure_now(m)) <= m->limits.mocap_timeout_us))
        start_landing(m);
      else if (m->mode == HMQ_MODE_ARMED) err = try_disarm(m);
      else if (m->mode != HMQ_MODE_LANDING && m->mode != HMQ_MODE_FAILSAFE) err = HMQ_OK; /* on the ground already */
      break;
    case HMQ_MSG_DISARM:
      err = try_disarm(m);
      break;
    default: /* HMQ_MSG_EMERGENCY */
      set_mode(m, HMQ_MODE_EMERGENCY);
      memset(m->forces, 0, sizeof(m->forces));
      m->started = false;
      break;
  }
  if (err) return refuse(m, type, err);
  send_ack(m, type, HMQ_OK);
  return HMQ_OK;
}

int hmq_module_receive(struct hmq_module *m, const uint8_t *pkt, size_t len, uint64_t local_us) {
  if (!m || !pkt) return HMQ_ERR_NULL;
  if (len < HMQ_PROTO_HEADER || len > HMQ_PROTO_MTU) return drop(m, HMQ_ERR_PACKET_LENGTH);
  uint8_t type = pkt[1];
  if (pkt[0] != HMQ_PROTO_VERSION) return refuse(m, type, HMQ_ERR_PACKET_VERSION);
  const uint8_t *a = pkt + HMQ_PROTO_HEADER;
  size_t n = len - HMQ_PROTO_HEADER;
  int err;
  switch (type) {
    case HMQ_MSG_STATUS_REQUEST:
      if (n != 0) return refuse(m, type, HMQ_ERR_PACKET_LENGTH);
      send_status(m);
      err = HMQ_OK;
      break;
    case HMQ_MSG_UPLOAD_BEGIN: err = on_upload_begin(m, a, n); break;
    case HMQ_MSG_UPLOAD_CHUNK: err = on_upload_chunk(m, a, n); break;
    case HMQ_MSG_UPLOAD_COMMIT: err = on_upload_commit(m, a, n); break;
    case HMQ_MSG_SYNC_BEACON:
    case HMQ_MSG_SYNC_REQUEST: err = on_sync(m, type, a, n, local_us); break;
    case HMQ_MSG_SYNC_RTT: err = on_sync_rtt(m, a, n); break;
    case HMQ_MSG_MOCAP: err = on_mocap(m, a, n, local_us); break;
    case HMQ_MSG_ARM:
    case HMQ_MSG_START:
    case HMQ_MSG_LAND:
    case HMQ_MSG_DISARM:
    case HMQ_MSG_EMERGENCY: err = on_command(m, type, a, n); break;
    default:
      return drop(m, HMQ_ERR_PACKET_TYPE);
  }
  /* a well-formed packet, even a refused request, shows the host is there */
  if (err != HMQ_ERR_PACKET_LENGTH) {
    m->host_seen = true;
    m->last_rx_local_us = local_us;
  }
  if (!err) m->rx_ok++;
  return err;
}

/* ---- the control step ---- */

/* the position integral's acceleration, ki * integral, each axis within +-HMQ_INTEGRAL_MAX_ACCEL */
static struct hmq_vec integral_accel(const struct hmq_module *m) {
  struct hmq_vec a = hmq_veltmul(m->gains.ki, m->pos_integral);
  const float lim = HMQ_INTEGRAL_MAX_ACCEL;
  return hmq_mkvec(hmq_clampf(a.x, -lim, lim), hmq_clampf(a.y, -lim, lim), hmq_clampf(a.z, -lim, lim));
}

static void control(struct hmq_module *m, const struct hmq_reference *ref_in, float forces[HMQ_ROTORS_PER_MODULE]) {
  struct hmq_state x = {m->est.pos, m->est.vel, m->est.q, m->est.omega};
  struct hmq_reference ref = *ref_in;
  ref.acc = hmq_vadd(ref.acc, integral_accel(m));
  uint8_t sat = 0;
  struct hmq_control_out out;
  int err = hmq_control_module(active_config(m), &m->gains, &x, &ref, m->index, &out, forces, &sat);
  if (err) {
    /* an estimate the controller refuses: nothing sensible to fly on */
    m->last_error = (int8_t)err;
    set_mode(m, HMQ_MODE_EMERGENCY);
    memset(forces, 0, HMQ_ROTORS_PER_MODULE * sizeof(float));
    return;
  }
  if (sat) m->saturated_steps++;
  m->att_ref = hmq_rotmat2quat(out.R_des);
  uint64_t now = m->est.t_us;
  if (!sat && m->last_control_us != 0 && now > m->last_control_us) { /* frozen while saturated: no wind-up */
    float dt = hmq_clampf((float)(now - m->last_control_us) * 1e-6f, 0.0f, 0.02f);
    struct hmq_vec next = hmq_vadd(m->pos_integral, hmq_vscl(dt, hmq_vsub(ref_in->pos, m->est.pos)));
    struct hmq_vec ki = m->gains.ki;
    const float lim = HMQ_INTEGRAL_MAX_ACCEL;
    /* keep ki * integral within the clamp, so that it can unwind at once */
    if (ki.x > 0.0f) next.x = hmq_clampf(next.x, -lim / ki.x, lim / ki.x);
    if (ki.y > 0.0f) next.y = hmq_clampf(next.y, -lim / ki.y, lim / ki.y);
    if (ki.z > 0.0f) next.z = hmq_clampf(next.z, -lim / ki.z, lim / ki.z);
    m->pos_integral = next;
  }
  m->last_control_us = now;
}

/* hold the estimate itself as the reference: zero position and velocity error, so
 * a_r = g e3 + acc: attitude hold with (scaled) hover thrust */
static void hold_reference(const struct hmq_module *m, float thrust_fraction, struct hmq_reference *ref) {
  memset(ref, 0, sizeof(*ref));
  ref->pos = m->est.pos;
  ref->vel = m->est.vel;
  ref->acc = hmq_mkvec(0.0f, 0.0f, (thrust_fraction - 1.0f) * HMQ_GRAVITY);
  ref->yaw = m->land_yaw;
}

void hmq_module_step(struct hmq_module *m, uint64_t local_us, struct hmq_vec gyro, struct hmq_vec accel,
                     float forces[HMQ_ROTORS_PER_MODULE]) {
  m->now_local_us = local_us;
  m->steps++;
  memset(forces, 0, HMQ_ROTORS_PER_MODULE * sizeof(float));
  bool synced = hmq_clock_synced(&m->clock);
  uint64_t now = structure_now(m);
  if (synced) hmq_est_predict(&m->est, now, gyro, accel);
  if (m->mode <= HMQ_MODE_SYNCED) m->mode = rest_mode(m);

  bool host_lost = m->host_seen && local_us - m->last_rx_local_us > m->limits.host_timeout_us;
  uint32_t age = mocap_age_us(m, now);
  bool mocap_ok = age <= m->limits.mocap_timeout_us;
  const struct hmq_limits *L = &m->limits;

  switch (m->mode) {
    case HMQ_MODE_ARMED:
      if (host_lost) try_disarm(m);
      else if (m->started && now >= m->start_us) {
        set_mode(m, HMQ_MODE_FLYING);
        m->pos_integral = hmq_vzero(); /* each flight integrates its own errors */
        m->last_control_us = 0;
      }
      break;
    case HMQ_MODE_FLYING: {
      if (!mocap_ok) {
        set_mode(m, HMQ_MODE_FAILSAFE);
        m->failsafe_phase = 0;
        m->land_yaw = m->ref.yaw;
        break;
      }
      if (host_lost) {
        start_landing(m);
        break;
      }
      bool done;
      hmq_program_eval(&m->program, (float)(int64_t)(now - m->start_us) * 1e-6f, &m->ref, &done);
      if (done) start_landing(m);
      control(m, &m->ref, forces);
      break;
    }
    case HMQ_MODE_LANDING: {
      if (!mocap_ok) {
        set_mode(m, HMQ_MODE_FAILSAFE);
        m->failsafe_phase = 0;
        break;
      }
      if (m->est.pos.z <= L->land_z) {
        set_mode(m, rest_mode(m)); /* down: motors off */
        m->started = false;
        break;
      }
      float elapsed = (float)(int64_t)(now - m->mode_since_us) * 1e-6f;
      float z = m->land_from.z - L->land_speed * elapsed, floor = L->land_z - 0.1f;
      memset(&m->ref, 0, sizeof(m->ref));
      m->ref.pos = hmq_mkvec(m->land_from.x, m->land_from.y, z > floor ? z : floor);
      m->ref.vel = hmq_mkvec(0.0f, 0.0f, z > floor ? -L->land_speed : 0.0f);
      m->ref.yaw = m->land_yaw;
      control(m, &m->ref, forces);
      break;
    }
    case HMQ_MODE_FAILSAFE: {
      uint64_t elapsed = now - m->mode_since_us;
      if (m->failsafe_phase < 2 && mocap_ok) {
        start_landing(m); /* the poses are back: land under control */
        break;
      }
      if (m->failsafe_phase == 0 && elapsed > L->failsafe_hold_us) m->failsafe_phase = 1;
      if (m->failsafe_phase == 1 && elapsed > (uint64_t)L->failsafe_hold_us + L->blind_descent_us)
        m->failsafe_phase = 2;
      if (m->failsafe_phase == 2) break; /* motors off */
      hold_reference(m, m->failsafe_phase == 0 ? 1.0f : L->blind_thrust, &m->ref);
      control(m, &m->ref, forces);
      break;
    }
    default:
      break; /* IDLE, CONFIGURED, SYNCED, EMERGENCY: motors off */
  }
  if (m->mode == HMQ_MODE_EMERGENCY) memset(forces, 0, HMQ_ROTORS_PER_MODULE * sizeof(float));
  memcpy(m->forces, forces, sizeof(m->forces));
  if (m->host_seen && L->status_period_us && local_us - m->last_status_local_us >= L->status_period_us)
    send_status(m);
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

int hmq_module_set_limits(struct hmq_module *m, const struct hmq_limits *l) {
  if (!m || !l) return HMQ_ERR_NULL;
  if (busy(m)) return HMQ_ERR_BUSY;
  if (!isfinite(l->blind_thrust) || !isfinite(l->land_speed) || !isfinite(l->land_z)) return HMQ_ERR_NONFINITE;
  if (l->blind_thrust <= 0.0f || l->blind_thrust > 1.0f || l->land_speed <= 0.0f || l->mocap_timeout_us == 0 ||
      l->host_timeout_us == 0)
    return HMQ_ERR_PACKET_RANGE;
  m->limits = *l;
  return HMQ_OK;
}

int hmq_module_set_gains(struct hmq_module *m, const struct hmq_gains *g) {
  if (!m || !g) return HMQ_ERR_NULL;
  if (busy(m)) return HMQ_ERR_BUSY;
  int err = hmq_gains_validate(g);
  if (err) return err;
  m->gains = *g;
  return HMQ_OK;
}

void hmq_module_get_limits(const struct hmq_module *m, struct hmq_limits *l) { *l = m->limits; }

void hmq_module_get_gains(const struct hmq_module *m, struct hmq_gains *g) { *g = m->gains; }

void hmq_module_get_status(const struct hmq_module *m, struct hmq_module_status *s) {
  memset(s, 0, sizeof(*s));
  uint64_t now = structure_now(m);
  s->mode = m->mode;
  s->last_error = m->last_error;
  s->index = m->index;
  s->configured = configured(m);
  s->has_program = m->has_program;
  s->synced = hmq_clock_synced(&m->clock);
  s->mocap_age_us = mocap_age_us(m, now);
  s->mocap_fresh = s->mocap_age_us <= m->limits.mocap_timeout_us;
  s->dof = configured(m) ? active_config(m)->dof : 0;
  s->clock_spread_us = m->clock.spread_us;
  s->latency_us = m->clock.latency_us;
  s->rx_ok = m->rx_ok;
  s->rx_errors = m->rx_errors;
  s->saturated_steps = m->saturated_steps;
  s->tx_dropped = m->tx_dropped;
  s->mocap_dropped = m->mocap_dropped;
  s->structure_time_us = now;
  s->pos = m->est.pos;
  s->vel = m->est.vel;
  s->quat = m->est.q;
  memcpy(s->forces, m->forces, sizeof(s->forces));
  s->ref = m->ref;
  s->att_ref = m->att_ref;
  s->clock_offset_us = (int64_t)m->now_local_us - (int64_t)now;
  s->clock_drift_ppm = m->clock.drift * 1e6f;
}
