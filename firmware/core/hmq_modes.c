#include "hmq_modes.h"

#include <string.h>

#include "hmq_error.h"
#include "hmq_module.h"

/*
 * The table's states are the modes plus one: FAILSAFE with its motors off
 * (FAILSAFE_DOWN), which the host sees as FAILSAFE but which DISARM may end.
 */
#define S_DOWN 8
#define S(mode) (1u << (mode))
#define AT_REST (S(HMQ_MODE_IDLE) | S(HMQ_MODE_CONFIGURED) | S(HMQ_MODE_SYNCED))
#define ANY 0x1FFu

/* targets beyond the modes */
enum { TO_SAME = 16, TO_REST = 17, TO_FAILSAFE_DOWN = 18 };

struct hmq_transition {
  uint16_t from;  /* states, as bits */
  uint8_t event;
  uint8_t to;     /* a mode, or TO_* */
};

/* first match wins: the order is part of the rules */
static const struct hmq_transition TRANSITIONS[] = {
    /* from                                   event                  to                   why */
    {ANY,                                     HMQ_EV_EMERGENCY,      HMQ_MODE_EMERGENCY}, /* the host's E-stop, from anywhere */
    {ANY,                                     HMQ_EV_FAULT,          HMQ_MODE_EMERGENCY}, /* nothing sensible to fly on */
    {S(HMQ_MODE_EMERGENCY),                   HMQ_EV_DISARM,         TO_REST},            /* the only way out */
    {AT_REST,                                 HMQ_EV_ARM,            HMQ_MODE_ARMED},     /* guards: config, sync, program, pose, motors */
    {AT_REST,                                 HMQ_EV_DISARM,         TO_SAME},            /* already down */
    {AT_REST,                                 HMQ_EV_LAND,           TO_SAME},
    {S(HMQ_MODE_ARMED),                       HMQ_EV_ARM,            TO_SAME},            /* a retry whose ack was lost */
    {S(HMQ_MODE_ARMED),                       HMQ_EV_START_TIME,     HMQ_MODE_FLYING},
    {S(HMQ_MODE_ARMED),                       HMQ_EV_DISARM,         TO_REST},
    {S(HMQ_MODE_ARMED),                       HMQ_EV_LAND,           TO_REST},            /* never took off */
    {S(HMQ_MODE_ARMED),                       HMQ_EV_HOST_LOST,      TO_REST},
    {S(HMQ_MODE_ARMED),                       HMQ_EV_FEEDBACK_LOST,  TO_REST},            /* never take off blind */
    {S(HMQ_MODE_ARMED),                       HMQ_EV_MOTORS_STOPPED, TO_REST},            /* the platform disarmed */
    {S(HMQ_MODE_FLYING) | S(HMQ_MODE_LANDING) | S(HMQ_MODE_FAILSAFE),
                                              HMQ_EV_MOTORS_STOPPED, HMQ_MODE_EMERGENCY}, /* forces must not return by themselves */
    {S(HMQ_MODE_FLYING) | S(HMQ_MODE_LANDING), HMQ_EV_FEEDBACK_LOST, HMQ_MODE_FAILSAFE},  /* invariant (a) */
    {S(HMQ_MODE_FLYING),                      HMQ_EV_LOST_CONTROL,   HMQ_MODE_LANDING},   /* level, descend in place */
    {S(HMQ_MODE_LANDING) | S(HMQ_MODE_FAILSAFE),
                                              HMQ_EV_LOST_CONTROL,   HMQ_MODE_EMERGENCY}, /* not even a landing holds: stop */
    {S(HMQ_MODE_FLYING),                      HMQ_EV_LAND,           HMQ_MODE_LANDING},
    {S(HMQ_MODE_FLYING),                      HMQ_EV_PROGRAM_DONE,   HMQ_MODE_LANDING},
    {S(HMQ_MODE_FLYING),                      HMQ_EV_HOST_LOST,      HMQ_MODE_LANDING},
    {S(HMQ_MODE_LANDING),                     HMQ_EV_LAND,           TO_SAME},
    {S(HMQ_MODE_LANDING),                     HMQ_EV_TOUCHDOWN,      TO_REST},
    {S(HMQ_MODE_LANDING),                     HMQ_EV_TIMEOUT,        TO_REST},            /* motors off: it should be down */
    {S(HMQ_MODE_FAILSAFE),                    HMQ_EV_FEEDBACK_BACK,  HMQ_MODE_LANDING},   /* land under control */
    {S(HMQ_MODE_FAILSAFE),                    HMQ_EV_TOUCHDOWN,      TO_FAILSAFE_DOWN},
    {S(HMQ_MODE_FAILSAFE),                    HMQ_EV_TIMEOUT,        TO_FAILSAFE_DOWN},
    {S(HMQ_MODE_FAILSAFE) | S(S_DOWN),        HMQ_EV_LAND,           TO_SAME},            /* it comes down by itself */
    {S(S_DOWN),                               HMQ_EV_DISARM,         TO_REST},
};

static unsigned state_of(const struct hmq_module *m) {
  if (m->mode == HMQ_MODE_FAILSAFE && m->failsafe_phase == HMQ_FAILSAFE_DOWN) return S_DOWN;
  return m->mode;
}

uint8_t hmq_rest_mode(const struct hmq_module *m) {
  if (!m->cfg[m->active].valid) return HMQ_MODE_IDLE;
  return hmq_clock_synced(&m->clock) ? HMQ_MODE_SYNCED : HMQ_MODE_CONFIGURED;
}

bool hmq_mode_busy(const struct hmq_module *m) {
  return m->mode == HMQ_MODE_ARMED || m->mode == HMQ_MODE_FLYING || m->mode == HMQ_MODE_LANDING ||
         m->mode == HMQ_MODE_FAILSAFE;
}

/* landing from where the structure is now, level, at the yaw it flew */
static void enter_landing(struct hmq_module *m) {
  m->land_from = m->est.pos;
  m->land_yaw = m->ref.yaw;
  float height = m->land_from.z - m->limits.land_z;
  float seconds = (height > 0.0f ? height : 0.0f) / m->limits.land_speed + 5.0f; /* 5 s to spare */
  m->land_deadline_us = m->mono_us + (uint64_t)(seconds * 1e6f);
}

static void enter(struct hmq_module *m, uint8_t to) {
  uint8_t from = m->mode;
  m->mode_since_us = m->mono_us;
  hmq_monitor_reset(&m->monitor);
  switch (to) {
    case TO_REST:
      m->mode = hmq_rest_mode(m);
      m->started = false;
      break;
    case TO_FAILSAFE_DOWN:
      m->failsafe_phase = HMQ_FAILSAFE_DOWN;
      break;
    case HMQ_MODE_ARMED:
      m->mode = to;
      m->started = false;
      m->safety_reason = 0; /* a new flight: the last one's reason is history */
      break;
    case HMQ_MODE_FLYING:
      m->mode = to;
      m->pos_integral = hmq_vzero(); /* each flight integrates its own errors */
      m->att_integral = hmq_vzero();
      m->last_control_us = 0;
      break;
    case HMQ_MODE_LANDING:
      m->mode = to;
      enter_landing(m);
      break;
    case HMQ_MODE_FAILSAFE:
      m->mode = to;
      m->failsafe_phase = HMQ_FAILSAFE_HOLD;
      m->land_yaw = m->ref.yaw;
      m->failsafes++;
      break;
    default: /* HMQ_MODE_EMERGENCY */
      m->mode = to;
      m->started = false;
      memset(m->forces, 0, sizeof(m->forces));
      if (from != HMQ_MODE_EMERGENCY) m->emergencies++;
      break;
  }
}

int hmq_mode_event(struct hmq_module *m, enum hmq_event ev, int reason) {
  unsigned state = state_of(m);
  for (unsigned k = 0; k < sizeof(TRANSITIONS) / sizeof(TRANSITIONS[0]); k++) {
    const struct hmq_transition *t = &TRANSITIONS[k];
    if (t->event != ev || !(t->from & (1u << state))) continue;
    if (t->to == TO_SAME) return HMQ_OK;
    if (reason) m->safety_reason = (int8_t)reason; /* the host's own commands carry none */
    enter(m, t->to);
    return HMQ_OK;
  }
  return HMQ_ERR_BUSY;
}
