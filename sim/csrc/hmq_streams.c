#include "hmq_streams.h"

#include <math.h>
#include <string.h>

#include "hmq_proto.h"

#define MOCAP_RANGE_M 32.767 /* int16 millimetres (host/protocol.py MOCAP_RANGE_M) */
#define HMQ_BEACON_STAMP_AT 4 /* byte of a beacon's host_us (protocol.py BEACON_STAMP_AT): stamped as it leaves */

unsigned long hmq_streams_sizeof(void) { return (unsigned long)sizeof(struct hmq_streams); }

/* ---- the motion capture: sim/world.py MocapFrames.__call__, term for term ---- */

/* exp(r / 2) (x) q for a small rotation vector r: sim/world.py _noisy_quat, the same operations in the same order */
static void noisy_quat(double q[4], double rx, double ry, double rz) {
  double angle = sqrt(rx * rx + ry * ry + rz * rz);
  if (angle < 1e-12) return;
  double k = sin(angle / 2) / angle;
  double aw = cos(angle / 2), ax = k * rx, ay = k * ry, az = k * rz;
  double bw = q[0], bx = q[1], by = q[2], bz = q[3];
  q[0] = aw * bw - ax * bx - ay * by - az * bz;
  q[1] = aw * bx + ax * bw + ay * bz - az * by;
  q[2] = aw * by - ax * bz + ay * bw + az * bx;
  q[3] = aw * bz + ax * by - ay * bx + az * bw;
}

/* the frame the host has at now_us: -1 when none yet (the first one is still on its way) */
static int64_t frame_at(const struct hmq_streams *s, uint64_t now_us) {
  int64_t since = (int64_t)now_us - s->mocap_latency_us;
  return since < 0 ? -1 : since / s->frame_period_us;
}

/* a new frame must be drawn at now_us, and there is no record for it */
static bool needs_record(const struct hmq_streams *s, uint64_t now_us) {
  if (!s->relay || s->pose_period_us <= 0 || !s->mocap_on || (int64_t)now_us < s->next_pose_us) return false;
  int64_t frame = frame_at(s, now_us);
  return frame >= 0 && frame != s->frame && s->next_record >= s->n_records;
}

/* the newest frame the host has at now_us; false when off, lost or none yet */
static bool mocap_pose(const struct hmq_world *w, struct hmq_streams *s, uint64_t now_us) {
  if (!s->mocap_on) return false;
  int64_t frame = frame_at(s, now_us);
  if (frame < 0) return false;
  if (frame != s->frame) { /* each frame drawn once: its noise, and whether it is lost */
    int64_t taken = frame * s->frame_period_us;
    const struct hmq_world_step *h = hmq_world_at(w, (uint64_t)taken);
    double pos[3], quat[4];
    memcpy(pos, h ? h->pos : w->pos, sizeof(pos)); /* CWorld.pose_at: before the first step, the state */
    memcpy(quat, h ? h->quat : w->quat, sizeof(quat));
    const struct hmq_mocap_record *r = &s->records[s->next_record++];
    s->frame_has_pose = !r->dropped;
    if (!r->dropped) {
      if (r->has_noise) {
        for (int k = 0; k < 3; k++) pos[k] = pos[k] + s->noise_m * r->noise[k];
        if (s->noise_rad != 0.0)
          noisy_quat(quat, s->noise_rad * r->noise[3], s->noise_rad * r->noise[4], s->noise_rad * r->noise[5]);
      }
      s->frame_t_us = taken;
      memcpy(s->frame_pos, pos, sizeof(pos));
      memcpy(s->frame_quat, quat, sizeof(quat));
    }
    s->frame = frame;
  }
  return s->frame_has_pose;
}

/* ---- packets: host/protocol.py's encodings ---- */

static size_t beacon_packet(uint8_t *p, uint32_t seq, uint64_t host_us, uint8_t flags) {
  p[0] = HMQ_PROTO_VERSION, p[1] = HMQ_MSG_SYNC_BEACON;
  hmq_put_u16(p + 2, (uint16_t)seq);
  hmq_put_u64(p + 4, host_us);
  p[12] = flags;
  return 13;
}

/* C's lroundf in float64: halves away from zero (protocol.py _round_half_away) */
static double round_half_away(double x) { return copysign(floor(fabs(x) + 0.5), x); }

/* Mocap.from_pose(...)'s fields (t_us u32, x y z i16 mm, quat u32) into p; false when the pose cannot go in
 * the packet (out of +-32.767 m, not finite) */
static bool mocap_fields(uint8_t *p, int64_t t_us, const double pos[3], const double quat[4]) {
  for (int k = 0; k < 3; k++)
    if (!isfinite(pos[k]) || fabs(pos[k]) > MOCAP_RANGE_M) return false;
  hmq_put_u32(p, (uint32_t)((uint64_t)t_us & 0xFFFFFFFFu));
  for (int k = 0; k < 3; k++) hmq_put_u16(p + 4 + 2 * k, (uint16_t)(int16_t)round_half_away(pos[k] * 1000.0));
  struct hmq_quat q = hmq_mkquat((float)quat[0], (float)quat[1], (float)quat[2], (float)quat[3]);
  hmq_put_u32(p + 10, hmq_quat_pack(q));
  return true;
}

/* MOCAP_BEACON: a beacon's fields, then the pose's (14 bytes, from mocap_fields) */
static size_t pose_beacon_packet(uint8_t *p, uint32_t seq, uint64_t host_us, uint8_t flags, const uint8_t pose[14]) {
  beacon_packet(p, seq, host_us, flags);
  p[1] = HMQ_MSG_MOCAP_BEACON;
  memcpy(p + 13, pose, 14);
  return 27;
}

/* StreamScheduler._in_turn: the channel's modules starting with the (round % n)-th */
static int in_turn(const struct hmq_streams *s, uint32_t c, uint32_t round, int k) {
  uint32_t n = s->channel_n[c];
  return s->channel_modules[c][(round % n + (uint32_t)k) % n];
}

/* StreamScheduler._beacons: one stamped broadcast per broadcasting channel, else one to each module in turn */
static void send_beacons(struct hmq_world *w, struct hmq_streams *s) {
  uint8_t p[HMQ_PROTO_MTU];
  s->beacon_seq = (s->beacon_seq + 1) & 0xFFFFu;
  for (uint32_t c = 0; c < s->n_channels; c++) {
    if (s->channel_broadcast[c]) {
      size_t len = beacon_packet(p, s->beacon_seq, w->now_us, HMQ_BEACON_BROADCAST);
      hmq_radio_broadcast_stamped(&w->radio, (int)c, p, len, HMQ_BEACON_STAMP_AT, w->now_us);
    } else {
      for (int k = 0; k < s->channel_n[c]; k++)
        hmq_world_send(w, in_turn(s, c, s->beacon_seq, k), p, beacon_packet(p, s->beacon_seq, w->now_us, 0), w->now_us);
    }
  }
  s->beacons_sent++;
}

/* StreamScheduler._pose: the pose with a beacon in it, on every channel */
static void send_pose(struct hmq_world *w, struct hmq_streams *s, const uint8_t pose[14]) {
  uint8_t p[HMQ_PROTO_MTU];
  s->pose_times[s->n_pose_times++] = (int64_t)w->now_us;
  s->beacon_seq = (s->beacon_seq + 1) & 0xFFFFu;
  for (uint32_t c = 0; c < s->n_channels; c++) {
    if (s->channel_broadcast[c]) {
      size_t len = pose_beacon_packet(p, s->beacon_seq, w->now_us, HMQ_BEACON_BROADCAST, pose);
      hmq_radio_broadcast_stamped(&w->radio, (int)c, p, len, HMQ_BEACON_STAMP_AT, w->now_us);
    } else {
      for (int k = 0; k < s->channel_n[c]; k++)
        hmq_world_send(w, in_turn(s, c, s->poses_sent, k), p, pose_beacon_packet(p, s->beacon_seq, w->now_us, 0, pose),
                       w->now_us);
    }
  }
  s->poses_sent++;
}

/* StreamScheduler.run, after Python's announcement: the pose (carrying a beacon), else a plain beacon when due;
 * returns whether a probe is due (Python's) */
static bool run_streams(struct hmq_world *w, struct hmq_streams *s) {
  int64_t now = (int64_t)w->now_us;
  bool carried = false;
  if (s->relay && s->pose_period_us > 0 && now >= s->next_pose_us) {
    s->next_pose_us = now + s->pose_period_us;
    uint8_t fields[14];
    if (mocap_pose(w, s, (uint64_t)now) && s->frame_t_us != s->last_pose_t_us) {
      s->last_pose_t_us = s->frame_t_us;
      if (!mocap_fields(fields, s->frame_t_us, s->frame_pos, s->frame_quat)) {
        s->mocap_rejected++; /* the modules' own mocap timeout takes over if it lasts */
      } else {
        send_pose(w, s, fields);
        carried = true;
      }
    }
  }
  if (carried) { /* the pose carried a beacon: the next plain one only if poses stop */
    s->next_beacon_us = now + s->beacon_period_us;
  } else if (now >= s->next_beacon_us) {
    s->next_beacon_us = now + s->beacon_period_us;
    send_beacons(w, s);
  }
  return s->probing && now >= s->next_probe_us;
}

/* ---- what reaches the host ---- */

/* a STATUS whose mode Python already has: it only stores it, so it can wait for the next handback */
static bool keeps(struct hmq_streams *s, const struct hmq_radio_packet *p) {
  if (p->len != HMQ_STATUS_BYTES || p->data[0] != HMQ_PROTO_VERSION || p->data[1] != HMQ_MSG_STATUS) return false;
  uint8_t mode = p->data[2];
  if (s->known_mode[p->module] == mode) return true;
  s->known_mode[p->module] = mode; /* Python sees it at this handback */
  return false;
}

/* SimTransport.receive(timeout_s) with the timeout as Commander.pump computes it; false when a packet needs Python */
static bool receive(struct hmq_world *w, struct hmq_module *const *modules, struct hmq_streams *s, uint64_t wake) {
  uint64_t now = w->now_us;
  double timeout_s = (double)(int64_t)(wake - now) / 1e6; /* pump: max(0.0, (wake - now) / 1e6) */
  if (timeout_s < 0.0) timeout_s = 0.0;
  int64_t timeout_us = (int64_t)(timeout_s * 1e6); /* receive: max(0, int(timeout_s * 1e6)) */
  if (timeout_us < 0) timeout_us = 0;
  uint32_t before = s->n_out;
  bool python = false;
  for (int pass = 0; pass < 2; pass++) {
    if (pass == 0 && w->radio.n_up == 0) continue;
    if (pass == 1) {
      if (s->n_out > before) break; /* the first pop found some: no waiting */
      hmq_world_run_radio(w, modules, w->now_us + (uint64_t)timeout_us);
    }
    int from;
    for (;;) {
      struct hmq_radio_packet *p = &s->out[s->n_out];
      size_t len = hmq_world_host_pop(w, w->now_us, p->data, &from);
      if (len == 0) break;
      p->len = (uint8_t)len, p->module = (uint8_t)from, p->at_us = w->now_us;
      s->n_out++;
      if (keeps(s, p))
        s->statuses_kept++;
      else
        python = true;
    }
  }
  return !python;
}

int hmq_streams_pump(struct hmq_world *w, struct hmq_module *const *modules, struct hmq_streams *s,
                     uint64_t deadline_us, uint64_t wake_us) {
  for (;;) {
    uint64_t now = w->now_us;
    if (!s->resume) {
      if (now >= wake_us) return HMQ_STREAMS_WAKE; /* before the streams, as Python's announcement is */
      if (needs_record(s, now)) return HMQ_STREAMS_RECORDS_OUT;
      if (s->n_out + HMQ_RADIO_QUEUE > HMQ_STREAMS_OUT || s->n_pose_times == HMQ_STREAMS_POSE_TIMES)
        return HMQ_STREAMS_OUT_FULL; /* room for a whole batch, and a pose */
      if (run_streams(w, s)) {
        s->resume = 1;
        return HMQ_STREAMS_PROBE;
      }
    }
    s->resume = 0;
    if (now >= deadline_us) return HMQ_STREAMS_DEADLINE;
    int64_t wake = s->next_beacon_us; /* StreamScheduler.next_due_us, then min with the deadline */
    if (s->relay && s->pose_period_us > 0 && s->next_pose_us < wake) wake = s->next_pose_us;
    if (s->probing && s->next_probe_us < wake) wake = s->next_probe_us;
    if ((int64_t)deadline_us < wake) wake = (int64_t)deadline_us;
    if (!receive(w, modules, s, (uint64_t)wake)) {
      s->handbacks++;
      return HMQ_STREAMS_PACKETS;
    }
  }
}
