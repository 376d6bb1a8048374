#include "hmq_module.h"

#include <string.h>

#include "hmq_error.h"
#include "hmq_module_priv.h"
#include "hmq_modes.h"

#define LAND_PUSH_M 0.3f /* a landing's reference ends this far below land_z: on the floor it asks for less than hover */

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
  l->max_att_error = 30.0f * HMQ_PI / 180.0f;
  l->max_pos_error = 1.0f;
  l->lost_control_us = 500000;
}

void hmq_module_init(struct hmq_module *m) {
  memset(m, 0, sizeof(*m));
  hmq_gains_default(&m->gains);
  hmq_limits_default(&m->limits);
  hmq_est_gains_default(&m->est_gains);
  hmq_clock_init(&m->clock);
  hmq_est_init(&m->est, 0.0f, &m->est_gains);
  m->att_ref = hmq_mkquat(1.0f, 0.0f, 0.0f, 0.0f);
  m->imu_accel = hmq_mkvec(0.0f, 0.0f, HMQ_GRAVITY); /* at rest, until the first sample */
  m->mode = HMQ_MODE_IDLE;
  m->motors_allowed = true;
}

/* ---- limits and gains ---- */

static bool within_u32(uint32_t v, uint32_t lo, uint32_t hi) { return v >= lo && v <= hi; }
static bool within(float v, float lo, float hi) { return v >= lo && v <= hi; } /* false for NaN */

int hmq_limits_validate(const struct hmq_limits *l) {
  if (!l) return HMQ_ERR_NULL;
  const float deg = HMQ_PI / 180.0f;
  if (!isfinite(l->blind_thrust) || !isfinite(l->land_speed) || !isfinite(l->land_z) || !isfinite(l->max_att_error) ||
      !isfinite(l->max_pos_error))
    return HMQ_ERR_NONFINITE;
  bool ok = within_u32(l->mocap_timeout_us, 10000u, 500000u) && within_u32(l->arm_mocap_age_us, 1000u, 1000000u) &&
            within_u32(l->failsafe_hold_us, 100000u, 5000000u) && within_u32(l->blind_descent_us, 500000u, 20000000u) &&
            l->blind_thrust >= 0.5f && l->blind_thrust < 1.0f && within_u32(l->host_timeout_us, 100000u, 10000000u) &&
            within(l->land_speed, 0.05f, 1.0f) && within(l->land_z, 0.0f, 1.0f) &&
            (l->status_period_us == 0 || within_u32(l->status_period_us, 20000u, 10000000u)) &&
            within(l->max_att_error, 5.0f * deg, 90.0f * deg) && within(l->max_pos_error, 0.1f, 10.0f) &&
            within_u32(l->lost_control_us, 50000u, 5000000u);
  return ok ? HMQ_OK : HMQ_ERR_LIMIT;
}

int hmq_module_set_limits(struct hmq_module *m, const struct hmq_limits *l) {
  if (!m || !l) return HMQ_ERR_NULL;
  if (hmq_mode_busy(m)) return HMQ_ERR_BUSY;
  int err = hmq_limits_validate(l);
  if (err) return err;
  m->limits = *l;
  return HMQ_OK;
}

int hmq_module_set_gains(struct hmq_module *m, const struct hmq_gains *g) {
  if (!m || !g) return HMQ_ERR_NULL;
  if (hmq_mode_busy(m)) return HMQ_ERR_BUSY;
  int err = hmq_gains_validate(g);
  if (err) return err;
  m->gains = *g;
  return HMQ_OK;
}

void hmq_module_get_limits(const struct hmq_module *m, struct hmq_limits *l) { *l = m->limits; }

void hmq_module_get_gains(const struct hmq_module *m, struct hmq_gains *g) { *g = m->gains; }

void hmq_module_set_motors_allowed(struct hmq_module *m, bool allowed) {
  if (!m) return;
  if (!allowed && !m->withdrawn) m->withdrawn_us = m->mono_us; /* the last step's time: the grace errs short */
  m->withdrawn = !allowed;
  m->motors_allowed = allowed;
}

int hmq_module_set_rearm_grace(struct hmq_module *m, uint32_t grace_us) {
  if (!m) return HMQ_ERR_NULL;
  if (grace_us > HMQ_REARM_GRACE_MAX_US) return HMQ_ERR_LIMIT;
  if (hmq_mode_busy(m)) return HMQ_ERR_BUSY;
  m->rearm_grace_us = grace_us;
  return HMQ_OK;
}

/* ---- the control step ---- */

/*
 * The module's own time: local time that never runs backwards, at most HMQ_MAX_STEP_US a step.
 * Busy, a board clock that runs back or stands still is a fault (the module fails safe), the step
 * counts HMQ_NOMINAL_STEP_US, and from then until the module is at rest structure time advances
 * with module time (the clock's line read at a local time that jumped means nothing): otherwise no
 * timer would run, the last pose would stay fresh, the IMU would not be integrated, and the
 * failsafe's descent would judge touch-down on a frozen estimate, or never end.
 */
static void advance_time(struct hmq_module *m, uint64_t local_us) {
  bool busy = hmq_mode_busy(m);
  uint64_t mono_before = m->mono_us;
  if (m->stepped) {
    int64_t d = (int64_t)(local_us - m->last_local_us);
    if (d > 0) m->mono_us += (uint64_t)d > HMQ_MAX_STEP_US ? HMQ_MAX_STEP_US : (uint64_t)d;
    if (d <= 0 && busy) {
      m->local_went_back = true;
      m->mono_us += HMQ_NOMINAL_STEP_US;
    }
  }
  if (!busy) m->local_went_back = false;
  m->last_local_us = local_us;
  m->now_local_us = local_us;
  /* structure time, never backwards while busy */
  uint64_t now = hmq_structure_at(m, local_us);
  if (m->stepped && busy && now < m->structure_us) now = m->structure_us;
  if (m->stepped && busy && m->local_went_back && m->structure_us != 0)
    now = m->structure_us + (m->mono_us - mono_before);
  m->structure_us = now;
  m->stepped = true;
}

static bool motors_run(const struct hmq_module *m) {
  return m->mode == HMQ_MODE_FLYING || m->mode == HMQ_MODE_LANDING ||
         (m->mode == HMQ_MODE_FAILSAFE && m->failsafe_phase != HMQ_FAILSAFE_DOWN);
}

/* every component within +-limit (false for NaN) */
static bool imu_within(struct hmq_vec v, float limit) {
  return fabsf(v.x) <= limit && fabsf(v.y) <= limit && fabsf(v.z) <= limit;
}

/* this step's IMU sample, or the last good one in place of one no board can give */
static void imu_sample(struct hmq_module *m, struct hmq_vec *gyro, struct hmq_vec *accel) {
  if (imu_within(*gyro, HMQ_IMU_MAX_GYRO) && imu_within(*accel, HMQ_IMU_MAX_ACCEL)) {
    m->imu_gyro = *gyro;
    m->imu_accel = *accel;
    m->imu_bad_steps = 0;
    return;
  }
  m->imu_rejected++;
  if (m->imu_bad_steps < UINT8_MAX) m->imu_bad_steps++;
  *gyro = m->imu_gyro;
  *accel = m->imu_accel;
}

/* what the module noticed before this step's control: commands' consequences and lost inputs */
HMQ_OWN_FRAME static void watch(struct hmq_module *m, uint64_t now, bool synced) {
  const struct hmq_limits *L = &m->limits;
  /* a platform re-arming itself is given its grace in ARMED only: in the air a withdrawal stopped the motors */
  if (!m->motors_allowed && !(m->mode == HMQ_MODE_ARMED && hmq_rearming(m)))
    hmq_mode_event(m, HMQ_EV_MOTORS_STOPPED, HMQ_ERR_MOTORS_STOPPED);
  if (m->imu_bad_steps > HMQ_IMU_BAD_STEPS && hmq_mode_busy(m)) hmq_mode_event(m, HMQ_EV_FAULT, HMQ_ERR_SENSOR);
  bool host_lost = m->host_seen && m->mono_us - m->last_rx_us > L->host_timeout_us;
  bool pose_fresh = hmq_mocap_age_us(m, now) <= L->mocap_timeout_us;
  bool time_ok = synced && hmq_clock_trusted(&m->clock) && !m->local_went_back;
  int lost = !time_ok ? HMQ_ERR_NOT_SYNCED : (!pose_fresh ? HMQ_ERR_NO_MOCAP : HMQ_OK);
  uint64_t in_mode = m->mono_us - m->mode_since_us;
  switch (m->mode) {
    case HMQ_MODE_ARMED:
      if (host_lost) hmq_mode_event(m, HMQ_EV_HOST_LOST, HMQ_ERR_HOST_LOST);
      else if (lost) hmq_mode_event(m, HMQ_EV_FEEDBACK_LOST, lost);
      else if (m->started && now >= m->start_us && m->motors_allowed) hmq_mode_event(m, HMQ_EV_START_TIME, 0);
      break;
    case HMQ_MODE_FLYING:
    case HMQ_MODE_LANDING:
      if (lost) hmq_mode_event(m, HMQ_EV_FEEDBACK_LOST, lost);
      else if (host_lost) hmq_mode_event(m, HMQ_EV_HOST_LOST, HMQ_ERR_HOST_LOST);
      else if (m->mode == HMQ_MODE_LANDING && m->mono_us > m->land_deadline_us)
        hmq_mode_event(m, HMQ_EV_TIMEOUT, HMQ_ERR_LANDING_TIMEOUT);
      break;
    case HMQ_MODE_FAILSAFE:
      if (m->failsafe_phase == HMQ_FAILSAFE_DOWN) break;
      if (!lost) {
        hmq_mode_event(m, HMQ_EV_FEEDBACK_BACK, 0); /* the poses are back: land under control */
        break;
      }
      if (m->failsafe_phase == HMQ_FAILSAFE_HOLD && in_mode > L->failsafe_hold_us) {
        m->failsafe_phase = HMQ_FAILSAFE_DESCEND;
        hmq_monitor_reset(&m->monitor);
      }
      if (in_mode > (uint64_t)L->failsafe_hold_us + L->blind_descent_us) hmq_mode_event(m, HMQ_EV_TIMEOUT, 0);
      break;
    default:
      break;
  }
}

/* the position integral's acceleration, ki * integral, each axis within +-HMQ_INTEGRAL_MAX_ACCEL */
static struct hmq_vec integral_accel(const struct hmq_module *m) {
  struct hmq_vec a = hmq_veltmul(m->gains.ki, m->pos_integral);
  const float lim = HMQ_INTEGRAL_MAX_ACCEL;
  return hmq_mkvec(hmq_clampf(a.x, -lim, lim), hmq_clampf(a.y, -lim, lim), hmq_clampf(a.z, -lim, lim));
}

/* the attitude integral's angular acceleration, -kiR * integral, each axis within +-HMQ_ATT_INTEGRAL_MAX_ALPHA */
static struct hmq_vec att_integral_alpha(const struct hmq_module *m) {
  struct hmq_vec a = hmq_vneg(hmq_veltmul(m->gains.kiR, m->att_integral));
  const float lim = HMQ_ATT_INTEGRAL_MAX_ALPHA;
  return hmq_mkvec(hmq_clampf(a.x, -lim, lim), hmq_clampf(a.y, -lim, lim), hmq_clampf(a.z, -lim, lim));
}

/* one axis: i + dt e with k (i + dt e) kept within +-lim, so that it can unwind at once. While the rotors
 * cannot give the wrench it moves only where that eases the axis's demand (conditional integration):
 * sign * e, the way the step moves what the integral adds (+1: ki i, -1: -kiR i), against the demand's sign.
 * So it winds no further, an integral that is itself what they cannot give still unwinds, and one that a
 * disturbance the other way saturates is kept (shrinking it then only asks more, and an error of either
 * sign would ratchet it to 0: only shrinking, never growing) */
static float integral_axis(float i, float e, float dt, float k, float lim, float sign, float demand, bool saturated) {
  if (saturated && !(sign * e * demand < 0.0f)) return i;
  float next = i + dt * e;
  if (k > 0.0f) next = hmq_clampf(next, -lim / k, lim / k);
  return next;
}

static struct hmq_vec integral_step(struct hmq_vec i, struct hmq_vec e, float dt, struct hmq_vec k, float lim, float sign,
                                    struct hmq_vec demand, bool saturated) {
  return hmq_mkvec(integral_axis(i.x, e.x, dt, k.x, lim, sign, demand.x, saturated),
                   integral_axis(i.y, e.y, dt, k.y, lim, sign, demand.y, saturated),
                   integral_axis(i.z, e.z, dt, k.z, lim, sign, demand.z, saturated));
}

/* the integrals' step after a controlled one: the position's (a flying or landing reference), the attitude's
 * (airborne, not in a failsafe); while saturated each moves only where it eases the demand: the commanded
 * acceleration less gravity, the attitude law's angular acceleration a_R */
HMQ_OWN_FRAME static void integrate(struct hmq_module *m, const struct hmq_reference *ref, const struct hmq_control_out *out,
                                    struct hmq_vec alpha, bool use_integral, bool saturated) {
  uint64_t now = m->est.t_us;
  if (m->last_control_us != 0 && now > m->last_control_us) {
    float dt = hmq_clampf((float)(now - m->last_control_us) * 1e-6f, 0.0f, 0.02f);
    if (use_integral) {
      struct hmq_vec demand = saturated ? hmq_vsub(out->a_r, hmq_mkvec(0.0f, 0.0f, HMQ_GRAVITY)) : hmq_vzero(); /* judged only then */
      m->pos_integral = integral_step(m->pos_integral, hmq_vsub(ref->pos, m->est.pos), dt, m->gains.ki,
                                      HMQ_INTEGRAL_MAX_ACCEL, 1.0f, demand, saturated);
    }
    bool airborne = m->est.pos.z > m->limits.land_z + HMQ_DETECT_MIN_HEIGHT;
    bool any_kiR = m->gains.kiR.x > 0.0f || m->gains.kiR.y > 0.0f || m->gains.kiR.z > 0.0f; /* else it adds 0 */
    if (use_integral && airborne && any_kiR && hmq_visfinite(out->e_R)) {
      /* the attitude law's a_R, as the controller computed it, needed only to judge a saturated step */
      struct hmq_vec a_R = saturated ? hmq_attitude_accel(&m->gains, alpha, out->e_R, out->e_w) : hmq_vzero();
      m->att_integral = integral_step(m->att_integral, out->e_R, dt, m->gains.kiR, HMQ_ATT_INTEGRAL_MAX_ALPHA, -1.0f,
                                      a_R, saturated);
    }
  }
  m->last_control_us = now;
}

/*
 * The failsafe's reference: no position (there are no poses), the velocity
 * the IMU-propagated estimate has driven to v_z_des (0 while holding,
 * -land_speed while descending) and to 0 horizontally, level, the vertical
 * command within [blind_thrust, 2 - blind_thrust] of hover. Expressed as zero
 * errors plus a feed-forward, so the controller's law computes exactly that.
 */
HMQ_OWN_FRAME static void blind_reference(const struct hmq_module *m, float v_z_des, struct hmq_reference *ref) {
  const float g = HMQ_GRAVITY, kv = m->gains.kv.z, b = m->limits.blind_thrust;
  memset(ref, 0, sizeof(*ref));
  ref->pos = m->est.pos;
  ref->vel = m->est.vel;
  float az = hmq_clampf(kv * (v_z_des - m->est.vel.z), (b - 1.0f) * g, (1.0f - b) * g);
  ref->acc = hmq_mkvec(-m->gains.kv.x * m->est.vel.x, -m->gains.kv.y * m->est.vel.y, az);
  ref->yaw = m->land_yaw;
}

/* the landing's reference: down at land_speed from where it began, level, to LAND_PUSH_M below land_z */
HMQ_OWN_FRAME static void landing_reference(const struct hmq_module *m, struct hmq_reference *ref) {
  const struct hmq_limits *L = &m->limits;
  float elapsed = (float)(m->mono_us - m->mode_since_us) * 1e-6f;
  float z = m->land_from.z - L->land_speed * elapsed, floor = L->land_z - LAND_PUSH_M;
  memset(ref, 0, sizeof(*ref));
  ref->pos = hmq_mkvec(m->land_from.x, m->land_from.y, z > floor ? z : floor);
  ref->vel = hmq_mkvec(0.0f, 0.0f, z > floor ? -L->land_speed : 0.0f);
  ref->yaw = m->land_yaw;
}

/* the current mode's reference, or false when its motors are off; may end the program (-> LANDING) */
HMQ_OWN_FRAME static bool mode_reference(struct hmq_module *m, uint64_t now, bool *use_integral) {
  *use_integral = true;
  if (m->mode == HMQ_MODE_FLYING) {
    bool done;
    hmq_program_eval(&m->program, (float)(int64_t)(now - m->start_us) * 1e-6f, &m->ref, &done);
    if (!done) return true;
    hmq_mode_event(m, HMQ_EV_PROGRAM_DONE, 0);
  }
  if (m->mode == HMQ_MODE_LANDING) {
    landing_reference(m, &m->ref);
    return true;
  }
  if (motors_run(m)) { /* FAILSAFE, holding or descending */
    *use_integral = false;
    blind_reference(m, m->failsafe_phase == HMQ_FAILSAFE_HOLD ? 0.0f : -m->limits.land_speed, &m->ref);
    return true;
  }
  return false;
}

/* after the control: touch-down and loss of control */
HMQ_OWN_FRAME static void judge(struct hmq_module *m, const struct hmq_control_out *out) {
  const struct hmq_limits *L = &m->limits;
  struct hmq_mat33 R = hmq_mmul(hmq_quat2rotmat(hmq_qnormalize(m->est.q)), hmq_active_config(m)->f.R_SF);
  float att_err = hmq_rotation_angle(out->R_des, R);
  float pos_err = m->mode == HMQ_MODE_FAILSAFE ? 0.0f : hmq_vmag(hmq_vsub(m->ref.pos, m->est.pos));
  if (hmq_monitor_lost_control(&m->monitor, m->mono_us, att_err, pos_err, L->max_att_error, L->max_pos_error,
                               L->lost_control_us)) {
    hmq_mode_event(m, HMQ_EV_LOST_CONTROL, HMQ_ERR_LOST_CONTROL);
    return;
  }
  bool descending = m->mode == HMQ_MODE_LANDING ||
                    (m->mode == HMQ_MODE_FAILSAFE && m->failsafe_phase == HMQ_FAILSAFE_DESCEND);
  if (!descending) return;
  if ((m->mode == HMQ_MODE_LANDING && m->est.pos.z <= L->land_z) ||
      hmq_monitor_touchdown(&m->monitor, m->mono_us, m->est.vel.z, out->a_r.z))
    hmq_mode_event(m, HMQ_EV_TOUCHDOWN, 0);
}

/* each module watches its own rotors (hmq_detect.h), but only in the air: on the floor the floor takes
 * up what the rotors give, which would look like rotors giving nothing; the watch restarts on lift-off */
HMQ_OWN_FRAME static void watch_rotors(struct hmq_module *m) {
  bool airborne = m->est.pos.z > m->limits.land_z + HMQ_DETECT_MIN_HEIGHT;
  if (!airborne || (m->mode != HMQ_MODE_FLYING && m->mode != HMQ_MODE_LANDING)) {
    if (m->detect.running) hmq_detect_reset(&m->detect);
    return;
  }
  uint64_t now = m->est.t_us;
  float dt = m->detect_last_us != 0 && now > m->detect_last_us ? (float)(now - m->detect_last_us) * 1e-6f : 0.002f;
  m->detect_last_us = now;
  struct hmq_vec accel_S = hmq_mvmul(m->est.R_SM, m->accel_m);
  hmq_detect_step(&m->detect, &hmq_active_config(m)->s, m->index, m->failed_rotors, m->est.omega, accel_S,
                  m->alloc_work.u, dt);
  hmq_report_rotors(m);
}

HMQ_OWN_FRAME static void control(struct hmq_module *m, bool use_integral, float forces[HMQ_ROTORS_PER_MODULE]) {
  struct hmq_state x = {m->est.pos, m->est.vel, m->est.q, m->est.omega};
  struct hmq_reference ref = m->ref;
  if (use_integral) ref.acc = hmq_vadd(ref.acc, integral_accel(m));
  ref.alpha = att_integral_alpha(m); /* in a failsafe too, frozen: the torque it took up is still there */
  uint8_t sat = 0;
  struct hmq_control_out out;
  m->alloc_work.failed = m->failed_rotors;
  int err = hmq_control_module(hmq_active_config(m), &m->gains, &x, &ref, m->index, &m->alloc_work, &out, forces, &sat);
  if (err) { /* an estimate the controller refuses: nothing sensible to fly on */
    m->last_error = (int8_t)err;
    hmq_mode_event(m, HMQ_EV_FAULT, err);
    return;
  }
  if (sat) m->saturated_steps++;
  /* the rotors could not give the wrench: the integrals may only shrink (no wind-up), on every module alike */
  bool short_of_wrench = m->alloc_work.bounded && m->alloc_work.shortfall > HMQ_ALLOC_SHORT;
  if (m->alloc_work.bounded) m->bounded_steps++;
  if (short_of_wrench) m->short_steps++;
  m->att_ref = hmq_rotmat2quat(out.R_des);
  integrate(m, &m->ref, &out, ref.alpha, use_integral, short_of_wrench);
  watch_rotors(m);
  judge(m, &out);
}

void hmq_module_step(struct hmq_module *m, uint64_t local_us, struct hmq_vec gyro, struct hmq_vec accel,
                     float forces[HMQ_ROTORS_PER_MODULE]) {
  hmq_clock_hold(&m->clock, hmq_mode_busy(m), local_us);
  advance_time(m, local_us);
  m->steps++;
  memset(forces, 0, HMQ_ROTORS_PER_MODULE * sizeof(float));
  imu_sample(m, &gyro, &accel);
  m->accel_m = accel; /* the sample the estimate takes, for the rotor detector */
  bool synced = hmq_clock_synced(&m->clock);
  uint64_t now = hmq_structure_now(m);
  if (synced) hmq_est_predict(&m->est, now, gyro, accel);
  if (m->mode <= HMQ_MODE_SYNCED) m->mode = hmq_rest_mode(m);

  watch(m, now, synced);
  bool use_integral;
  if (m->motors_allowed && mode_reference(m, now, &use_integral)) control(m, use_integral, forces);

  /* invariant (b), checked last: whatever decided them, the outputs leave finite and in [0, 1] */
  for (int j = 0; j < HMQ_ROTORS_PER_MODULE; j++)
    if (!(forces[j] >= 0.0f && forces[j] <= 1.0f)) hmq_mode_event(m, HMQ_EV_FAULT, HMQ_ERR_OUTPUT);
  if (!motors_run(m) || !m->motors_allowed) memset(forces, 0, HMQ_ROTORS_PER_MODULE * sizeof(float));
  memcpy(m->forces, forces, sizeof(m->forces));
  hmq_clock_hold(&m->clock, hmq_mode_busy(m), local_us);
  /* unsolicited STATUS: every status_period_us, and at once on a mode change (a module that fails safe,
   * lands for its own reason or stops while the others fly: the host lands them all, and a period could
   * pass the whole of a failsafe, a landing and the stop at the floor between two) */
  bool due = m->mono_us - m->last_status_us >= m->limits.status_period_us || m->mode != m->status_mode;
  if (m->host_seen && m->limits.status_period_us && due) hmq_send_status(m);
}

void hmq_module_get_status(const struct hmq_module *m, struct hmq_module_status *s) {
  memset(s, 0, sizeof(*s));
  uint64_t now = hmq_structure_now(m);
  s->mode = m->mode;
  s->last_error = m->last_error;
  s->index = m->index;
  s->configured = hmq_configured(m);
  s->has_program = m->has_program;
  s->synced = hmq_clock_synced(&m->clock);
  s->mocap_age_us = hmq_mocap_age_us(m, now);
  s->mocap_fresh = s->mocap_age_us <= m->limits.mocap_timeout_us;
  s->motors_allowed = m->motors_allowed;
  s->safety_reason = m->safety_reason;
  s->failsafe_phase = m->failsafe_phase;
  s->dof = hmq_configured(m) ? hmq_active_config(m)->dof : 0;
  s->clock_spread_us = m->clock.spread_us;
  s->latency_us = m->clock.latency_us;
  s->rx_ok = m->rx_ok;
  s->rx_errors = m->rx_errors;
  s->saturated_steps = m->saturated_steps;
  s->tx_dropped = m->tx_dropped;
  s->mocap_dropped = m->mocap_dropped;
  s->poses_rx = m->delivery.poses;
  s->pose_age_max_us = m->delivery.age_max_us;
  s->integral_acc = integral_accel(m);
  s->integral_alpha = att_integral_alpha(m);
  s->clock_crowded = m->clock.crowded;
  s->mocap_gated = m->est.mocap_gated;
  s->mocap_reacquired = m->est.mocap_reacquired;
  s->clock_outliers = m->clock.outliers;
  s->clock_resets = m->clock.resets;
  s->failsafes = m->failsafes;
  s->emergencies = m->emergencies;
  s->failed_rotors = m->failed_rotors;
  s->rotors_detected = m->detect.detected;
  for (int j = 0; j < HMQ_ROTORS_PER_MODULE; j++) s->rotor_effectiveness[j] = m->detect.effectiveness[j];
  s->bounded_steps = m->bounded_steps;
  s->short_steps = m->short_steps;
  s->imu_rejected = m->imu_rejected;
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
