#include "hmq_estimator.h"

#include <string.h>

#include "hmq_alloc.h" /* HMQ_GRAVITY */
#include "hmq_error.h"

#define HMQ_EST_MAX_DT_US 20000u   /* a longer gap between steps is integrated as this */
#define HMQ_EST_FUTURE_US 5000u    /* a pose this far ahead of us means a clock problem */

void hmq_est_gains_default(struct hmq_est_gains *g) {
  const float w = 2.0f * HMQ_PI * 2.0f; /* a triple pole */
  g->pos_l1 = 3.0f * w;
  g->pos_l2 = 3.0f * w * w;
  g->pos_l3 = w * w * w;
  g->att = 10.0f;
  g->gyro_bias = 2.0f;
  g->use_accel = true;
}

static struct hmq_vec clamp_vec(struct hmq_vec v, float limit) {
  return hmq_mkvec(hmq_clampf(v.x, -limit, limit), hmq_clampf(v.y, -limit, limit), hmq_clampf(v.z, -limit, limit));
}

void hmq_est_init(struct hmq_estimator *e, float module_yaw, const struct hmq_est_gains *g) {
  memset(e, 0, sizeof(*e));
  e->gains = *g;
  e->R_SM = hmq_rot_z(module_yaw);
  e->q = hmq_mkquat(1.0f, 0.0f, 0.0f, 0.0f);
}

static void push_history(struct hmq_estimator *e) {
  struct hmq_est_entry *h = &e->hist[e->hist_head];
  h->t_us = e->t_us;
  h->pos = e->pos;
  h->q = e->q;
  e->hist_head = (uint8_t)((e->hist_head + 1) % HMQ_EST_HISTORY);
  if (e->hist_count < HMQ_EST_HISTORY) e->hist_count++;
}

/* q advanced by the rotation w dt (body rates) */
static struct hmq_quat integrate(struct hmq_quat q, struct hmq_vec w, float dt) {
  struct hmq_vec half = hmq_vscl(0.5f * dt, w);
  float angle = hmq_vmag(half);
  struct hmq_quat dq;
  if (angle > 1e-6f) {
    float s = hmq_sinf(angle) / angle;
    dq = hmq_mkquat(hmq_cosf(angle), s * half.x, s * half.y, s * half.z);
  } else {
    dq = hmq_mkquat(1.0f, half.x, half.y, half.z);
  }
  return hmq_qnormalize(hmq_qqmul(q, dq));
}

void hmq_est_predict(struct hmq_estimator *e, uint64_t t_us, struct hmq_vec gyro, struct hmq_vec accel) {
  e->omega = hmq_vsub(hmq_mvmul(e->R_SM, gyro), e->gyro_bias);
  if (!e->initialized) {
    e->t_us = t_us;
    return;
  }
  if (t_us <= e->t_us) return; /* time standing still or stepping back: nothing to integrate, the history stays ordered */
  uint64_t dt_us = t_us - e->t_us;
  if (dt_us > HMQ_EST_MAX_DT_US) dt_us = HMQ_EST_MAX_DT_US;
  float dt = (float)dt_us * 1e-6f;
  e->t_us = t_us;
  struct hmq_vec a = hmq_vzero();
  if (e->gains.use_accel) {
    struct hmq_mat33 R = hmq_quat2rotmat(e->q);
    a = hmq_vsub(hmq_mvmul(R, hmq_mvmul(e->R_SM, accel)), hmq_mkvec(0.0f, 0.0f, HMQ_GRAVITY));
    a = hmq_vsub(a, e->accel_bias);
  }
  e->pos = hmq_vadd(e->pos, hmq_vadd(hmq_vscl(dt, e->vel), hmq_vscl(0.5f * dt * dt, a)));
  e->vel = hmq_vadd(e->vel, hmq_vscl(dt, a));
  e->q = integrate(e->q, e->omega, dt);
  push_history(e);
}

/* the newest history entry at or before t; NULL if t is older than all of it */
static const struct hmq_est_entry *history_at(const struct hmq_estimator *e, uint64_t t) {
  for (int k = 0; k < e->hist_count; k++) {
    int i = (e->hist_head + HMQ_EST_HISTORY - 1 - k) % HMQ_EST_HISTORY;
    if (e->hist[i].t_us <= t) return &e->hist[i];
  }
  return NULL;
}

/* the rotation vector of a unit quaternion */
static struct hmq_vec rotation_vector(struct hmq_quat q) {
  if (q.w < 0.0f) q = hmq_mkquat(-q.w, -q.x, -q.y, -q.z);
  struct hmq_vec v = hmq_mkvec(q.x, q.y, q.z);
  float s = hmq_vmag(v);
  if (s < 1e-7f) return hmq_vscl(2.0f, v);
  return hmq_vscl(2.0f * atan2f(s, q.w) / s, v);
}

static struct hmq_quat from_rotation_vector(struct hmq_vec r) {
  float angle = hmq_vmag(r);
  if (angle < 1e-7f) return hmq_qnormalize(hmq_mkquat(1.0f, 0.5f * r.x, 0.5f * r.y, 0.5f * r.z));
  float s = hmq_sinf(0.5f * angle) / angle;
  return hmq_mkquat(hmq_cosf(0.5f * angle), s * r.x, s * r.y, s * r.z);
}

/* restart the estimate from a pose (the first one, or a re-acquisition) */
static void restart(struct hmq_estimator *e, uint64_t t_meas_us, struct hmq_vec pos, struct hmq_quat q,
                    struct hmq_vec vel) {
  e->pos = pos;
  e->vel = vel;
  e->q = q;
  e->t_us = t_meas_us > e->t_us ? t_meas_us : e->t_us;
  e->last_mocap_us = t_meas_us;
  e->hist_count = 0;
  e->run = 0;
  push_history(e);
  e->mocap_used++;
}

/*
 * A gated pose: does it continue a run of poses that agree with each other?
 * Returns true when the run is long enough to be believed (the estimate is
 * then restarted from it).
 */
static bool continue_run(struct hmq_estimator *e, uint64_t t_meas_us, struct hmq_vec pos, struct hmq_quat q) {
  bool agrees = e->run > 0 && t_meas_us > e->run_last_us && t_meas_us - e->run_last_us < HMQ_EST_GAP_US &&
                hmq_vmag(hmq_vsub(pos, e->run_last_pos)) <= HMQ_EST_GATE_M &&
                hmq_vmag(rotation_vector(hmq_qqmul(q, hmq_qinv(e->run_last_q)))) <= HMQ_EST_GATE_RAD;
  if (!agrees) {
    e->run = 0;
    e->run_first_us = t_meas_us;
    e->run_first_pos = pos;
  }
  e->run++;
  e->run_last_us = t_meas_us;
  e->run_last_pos = pos;
  e->run_last_q = q;
  return e->run >= HMQ_EST_REACQUIRE;
}

int hmq_est_mocap(struct hmq_estimator *e, uint64_t t_meas_us, struct hmq_vec pos, struct hmq_quat q) {
  if (!hmq_visfinite(pos) || !isfinite(q.w) || !isfinite(q.x) || !isfinite(q.y) || !isfinite(q.z)) {
    e->mocap_rejected++;
    return HMQ_ERR_NONFINITE;
  }
  float qn = hmq_qnorm(q);
  if (qn < 0.9f || qn > 1.1f) {
    e->mocap_rejected++;
    return HMQ_ERR_QUATERNION;
  }
  q = hmq_qnormalize(q);
  if (!e->initialized) {
    e->initialized = true;
    restart(e, t_meas_us, pos, q, hmq_vzero());
    return HMQ_OK;
  }
  if (t_meas_us <= e->last_mocap_us || t_meas_us > e->t_us + HMQ_EST_FUTURE_US) {
    e->mocap_rejected++;
    return HMQ_ERR_STALE;
  }
  const struct hmq_est_entry *then = t_meas_us >= e->t_us ? NULL : history_at(e, t_meas_us);
  struct hmq_vec p_then = e->pos;
  struct hmq_quat q_then = e->q;
  if (t_meas_us < e->t_us) {
    if (!then) {
      e->mocap_rejected++;
      return HMQ_ERR_STALE; /* older than the history we keep */
    }
    p_then = then->pos;
    q_then = then->q;
  }
  struct hmq_vec innov = hmq_vsub(pos, p_then);
  /* world-frame attitude error */
  struct hmq_vec rot_err = rotation_vector(hmq_qqmul(q, hmq_qinv(q_then)));
  if (hmq_vmag(innov) > HMQ_EST_GATE_M || hmq_vmag(rot_err) > HMQ_EST_GATE_RAD) {
    e->mocap_gated++;
    if (!continue_run(e, t_meas_us, pos, q)) return HMQ_ERR_GATED;
    /* the poses agree with each other, not with us: believe them */
    float span = (float)(t_meas_us - e->run_first_us) * 1e-6f;
    struct hmq_vec vel = span > 0.0f ? hmq_vscl(1.0f / span, hmq_vsub(pos, e->run_first_pos)) : hmq_vzero();
    float speed = hmq_vmag(vel);
    if (speed > HMQ_EST_MAX_SPEED) vel = hmq_vscl(HMQ_EST_MAX_SPEED / speed, vel); /* a burst shows any speed */
    restart(e, t_meas_us, pos, q, vel);
    e->mocap_reacquired++;
    return HMQ_OK;
  }
  e->run = 0;
  bool after_gap = t_meas_us - e->last_mocap_us >= HMQ_EST_GAP_US;
  float dt = (float)(t_meas_us - e->last_mocap_us) * 1e-6f;
  dt = hmq_clampf(dt, 0.001f, 0.02f);
  e->last_mocap_us = t_meas_us;
  e->mocap_used++;

  struct hmq_vec dp = hmq_vscl(hmq_clampf(e->gains.pos_l1 * dt, 0.0f, 1.0f), innov);
  struct hmq_vec dv = hmq_vzero();
  if (!after_gap) { /* the drift over a gap is the prediction's error, not a velocity */
    dv = hmq_vscl(e->gains.pos_l2 * dt, innov);
    float n = hmq_vmag(dv);
    if (n > HMQ_EST_MAX_DV) dv = hmq_vscl(HMQ_EST_MAX_DV / n, dv);
  }
  struct hmq_quat dq = from_rotation_vector(hmq_vscl(hmq_clampf(e->gains.att * dt, 0.0f, 1.0f), rot_err));

  e->pos = hmq_vadd(e->pos, dp);
  e->vel = hmq_vadd(e->vel, dv);
  e->q = hmq_qnormalize(hmq_qqmul(dq, e->q));
  if (e->gains.use_accel && !after_gap) /* predictions running low: the bias estimate is too high */
    e->accel_bias = clamp_vec(hmq_vsub(e->accel_bias, hmq_vscl(e->gains.pos_l3 * dt, innov)), HMQ_EST_MAX_ACCEL_BIAS);
  /* the attitude error in S: the gyro over-reads by what the predictions over-rotated */
  struct hmq_vec err_S = hmq_mtvmul(hmq_quat2rotmat(e->q), rot_err);
  if (!after_gap)
    e->gyro_bias = clamp_vec(hmq_vsub(e->gyro_bias, hmq_vscl(e->gains.gyro_bias * dt, err_S)), HMQ_EST_MAX_GYRO_BIAS);
  /* the history after t_meas was predicted without this correction: its newest entries, newest first
   * (the ring is in time order; after a restart it starts mid-ring, so its first slots are not its entries) */
  for (int k = 0; k < e->hist_count; k++) {
    struct hmq_est_entry *h = &e->hist[(e->hist_head + HMQ_EST_HISTORY - 1 - k) % HMQ_EST_HISTORY];
    if (h->t_us < t_meas_us) break;
    h->pos = hmq_vadd(h->pos, dp);
    h->q = hmq_qnormalize(hmq_qqmul(dq, h->q));
  }
  return HMQ_OK;
}
