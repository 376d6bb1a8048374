/*
 * hmq_module.h: one module's complete on-board program, independent of the
 * Crazyflie firmware. The glue (or the simulator) calls three functions:
 *
 *   hmq_module_receive()  for each packet from the host (app channel);
 *   hmq_module_step()     at the control rate, with the module's own gyro
 *                         (rad/s) and accelerometer (specific force, m/s^2),
 *                         both in the module's frame, and its local clock (us);
 *                         it returns the four normalised rotor forces M1..M4;
 *   hmq_module_pop_tx()   to collect the packets to send back.
 *
 * With gains.ki > 0 the runtime integrates the position error while flying
 * or landing (reset at the start, frozen while a rotor saturates, clamped to
 * HMQ_INTEGRAL_MAX_ACCEL) and adds ki * integral to the reference acceleration.
 *
 * Modes:
 *   IDLE        no configuration
 *   CONFIGURED  a structure is configured (and a program may be loaded)
 *   SYNCED      ... and the structure clock is synchronised
 *   ARMED       armed, motors off, waiting for the start time (START)
 *   FLYING      flying the program
 *   LANDING     descending at land_speed to land_z, then motors off -> SYNCED
 *   FAILSAFE    mocap lost in flight: hold attitude and hover thrust for
 *               failsafe_hold_us, then descend blind at blind_thrust x hover for
 *               blind_descent_us, then motors off. A pose arriving meanwhile
 *               turns it into LANDING. DISARM leaves it once motors are off.
 *   EMERGENCY   motors off at once (EMERGENCY packet, or an internal fault);
 *               DISARM leaves it.
 * No packet from the host for host_timeout_us: FLYING lands, ARMED disarms.
 *
 * Every packet is validated before anything changes; a bad one increments
 * rx_errors, sets last_error and, for requests, gets an error reply.
 * A new configuration is built into a second buffer and swapped in only when
 * it is valid, so the previous one stays active on refusal. Uploads and new
 * configurations are refused (HMQ_ERR_BUSY) while ARMED, FLYING, LANDING or
 * in FAILSAFE: a program is never replaced in flight.
 */
#ifndef HMQ_MODULE_H
#define HMQ_MODULE_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "hmq_clock.h"
#include "hmq_config.h"
#include "hmq_control.h"
#include "hmq_estimator.h"
#include "hmq_program.h"
#include "hmq_proto.h"
#include "hmq_upload.h"

enum hmq_mode {
  HMQ_MODE_IDLE = 0,
  HMQ_MODE_CONFIGURED = 1,
  HMQ_MODE_SYNCED = 2,
  HMQ_MODE_ARMED = 3,
  HMQ_MODE_FLYING = 4,
  HMQ_MODE_LANDING = 5,
  HMQ_MODE_FAILSAFE = 6,
  HMQ_MODE_EMERGENCY = 7,
};

/* safety limits; defaults in hmq_limits_default() */
struct hmq_limits {
  uint32_t mocap_timeout_us;   /* 100 ms: a pose older than this in flight -> FAILSAFE */
  uint32_t arm_mocap_age_us;   /* 100 ms: arming needs a pose at most this old */
  uint32_t failsafe_hold_us;   /* 1 s of attitude hold at hover thrust */
  uint32_t blind_descent_us;   /* 3 s of blind descent, then motors off */
  float blind_thrust;          /* 0.85: fraction of hover thrust while descending blind */
  uint32_t host_timeout_us;    /* 1 s without any packet from the host -> land */
  float land_speed;            /* 0.3 m/s */
  float land_z;                /* 0.05 m: S's height at which the motors stop */
  uint32_t status_period_us;   /* 200 ms between unsolicited status packets (0: none) */
};

#define HMQ_TX_QUEUE 8
#define HMQ_INTEGRAL_MAX_ACCEL 2.0f /* m/s^2 per axis: the most the position integral may add */

struct hmq_upload_state {
  bool active;
  uint8_t kind;
  uint16_t total, received, next_seq;
  uint32_t crc;
  uint8_t data[HMQ_UPLOAD_MAX];
  /* the answer to the last commit of each kind, repeated if its reply was lost */
  uint8_t last_commit[3][HMQ_PROTO_MTU];
  uint8_t last_commit_len[3];
};

struct hmq_module {
  uint8_t mode;
  int8_t last_error;
  uint8_t index;                   /* this module's place in the structure */
  uint8_t failsafe_phase;          /* 0 hold, 1 descend, 2 motors off */
  struct hmq_config cfg[2];        /* the active one and the one being built */
  uint8_t active;                  /* index into cfg */
  struct hmq_gains gains;
  struct hmq_limits limits;
  struct hmq_est_gains est_gains;
  struct hmq_program program;
  bool has_program;
  struct hmq_upload_state up;
  struct hmq_clock clock;
  struct hmq_estimator est;
  uint64_t start_us;               /* structure time of the program's start */
  bool started;
  uint64_t mode_since_us;          /* structure time the current mode began */
  struct hmq_vec land_from;        /* where the landing started */
  float land_yaw;
  bool host_seen;
  bool beacons_broadcast;          /* the last beacon said it was broadcast */
  uint64_t last_rx_local_us, last_status_local_us, now_local_us;
  /* counters */
  uint32_t rx_ok, rx_errors, saturated_steps, steps, tx_dropped, mocap_dropped;
  /* the last step's outputs, for telemetry and logs */
  float forces[HMQ_ROTORS_PER_MODULE];
  struct hmq_reference ref;
  struct hmq_quat att_ref;         /* ^W q_F desired at the last controlled step */
  struct hmq_vec pos_integral;     /* m s, of the position error while flying (gains.ki) */
  uint64_t last_control_us;        /* structure time of the last controlled step */
  /* outgoing packets */
  uint8_t tx[HMQ_TX_QUEUE][HMQ_PROTO_MTU];
  uint8_t tx_len[HMQ_TX_QUEUE];
  uint8_t tx_head, tx_count;
};

/* a status snapshot, as the STATUS packet carries it and a little more */
struct hmq_module_status {
  uint8_t mode;
  int8_t last_error;
  uint8_t index;
  bool configured, has_program, synced, mocap_fresh;
  uint8_t dof;
  uint32_t clock_spread_us, latency_us;
  uint32_t mocap_age_us;           /* UINT32_MAX: never */
  uint32_t rx_ok, rx_errors, saturated_steps, tx_dropped, mocap_dropped;
  uint64_t structure_time_us;      /* at the last step */
  struct hmq_vec pos, vel;         /* estimate */
  struct hmq_quat quat;
  float forces[HMQ_ROTORS_PER_MODULE];
  struct hmq_reference ref;        /* the last step's reference */
  struct hmq_quat att_ref;         /* ^W q_F desired at the last controlled step */
  int64_t clock_offset_us;         /* local - structure clock at the last step (latency removed) */
  float clock_drift_ppm;           /* the local crystal against the host's */
};

void hmq_limits_default(struct hmq_limits *l);
void hmq_module_init(struct hmq_module *m);

/* set limits or gains (validated; the old ones stay on error); refused while flying */
int hmq_module_set_limits(struct hmq_module *m, const struct hmq_limits *l);
int hmq_module_set_gains(struct hmq_module *m, const struct hmq_gains *g);
void hmq_module_get_limits(const struct hmq_module *m, struct hmq_limits *l);
void hmq_module_get_gains(const struct hmq_module *m, struct hmq_gains *g);

/* one packet from the host, received at local_us; returns HMQ_OK or why it was dropped */
int hmq_module_receive(struct hmq_module *m, const uint8_t *pkt, size_t len, uint64_t local_us);

/* one control step; forces gets M1..M4 in [0, 1] */
void hmq_module_step(struct hmq_module *m, uint64_t local_us, struct hmq_vec gyro, struct hmq_vec accel,
                     float forces[HMQ_ROTORS_PER_MODULE]);

/* the next packet to send (copied into buf, at least HMQ_PROTO_MTU bytes); 0 when none */
size_t hmq_module_pop_tx(struct hmq_module *m, uint8_t *buf);

void hmq_module_get_status(const struct hmq_module *m, struct hmq_module_status *s);

#endif /* HMQ_MODULE_H */
