/*
 * hmq_module.h: one module's complete on-board program, independent of the
 * Crazyflie firmware. The glue (or the simulator) calls three functions:
 *
 *   hmq_module_receive()  for each packet from the host (app channel);
 *   hmq_module_step()     at the control rate, with the module's own gyro
 *                         (rad/s) and accelerometer (specific force, m/s^2),
 *                         both in the module's frame, and its local clock (us);
 *                         it returns the board's four commands M1..M4 in [0, 1]
 *                         (each rotor's thrust through its motor curve, hmq_motor.h);
 *   hmq_module_pop_tx()   to collect the packets to send back.
 *
 * With gains.ki > 0 the runtime integrates the position error while flying
 * or landing (reset at the start; while the allocation cannot give the wrench
 * each axis moves only where that eases its demand, so it winds no further, still
 * unwinds when it is itself what the rotors cannot give, and is kept through a
 * disturbance the other way; standing still while the motors are stopped;
 * clamped to HMQ_INTEGRAL_MAX_ACCEL) and adds
 * ki * integral to the reference acceleration.
 *
 * With gains.kiR > 0 it integrates the attitude error e_R (F axes) the same way,
 * but only airborne (HMQ_DETECT_MIN_HEIGHT above land_z: on the floor the floor
 * holds the attitude, and an integral wound up there would kick at lift-off),
 * clamped to HMQ_ATT_INTEGRAL_MAX_ALPHA, and feeds -kiR * integral in as the
 * reference's angular acceleration; in a failsafe it is applied frozen (the
 * torque it learnt, a centre of mass off its configured place, is still there).
 *
 * The modes and every transition between them, with the safety rule behind
 * each, are one table in hmq_modes.c (see hmq_modes.h). The runtime keeps
 * these invariants on every step:
 *   (a) it is never FLYING or LANDING without a synchronised clock and a pose
 *       fresher than mocap_timeout_us: losing either is a failsafe;
 *   (b) every output is finite and in [0, 1], checked last: a violation is an
 *       EMERGENCY with reason HMQ_ERR_OUTPUT;
 *   (c) every value that arrives (packet, parameter, upload) is checked
 *       against physical bounds before anything changes (the ranges are in
 *       struct hmq_limits, hmq_gains_validate, hmq_traj_validate and
 *       hmq_structure_build).
 * Timers (failsafe, landing, watchdogs, host timeout) run on the module's own
 * monotonic time: local time that never runs backwards and advances at most
 * HMQ_MAX_STEP_US per step, so a clock that jumps cannot skip a failsafe; while
 * busy, a step whose local clock stood still or ran back is a clock fault and
 * counts HMQ_NOMINAL_STEP_US, so a clock that stops cannot hold one off, and
 * structure time then advances with module time until the module is at rest.
 * Armed or flying, the structure clock is held (hmq_clock.h): no resets,
 * outliers refused, corrections slewed.
 *
 * Rotor failures: ROTOR_FAILED (from the host, on an operator's command or a
 * module's report) sets the rotors the allocation leaves out (range [0, 0]),
 * applied from the next step on; in flight the announced rotors join the set
 * (it only grows). While flying
 * or landing each module watches its own rotors (hmq_detect.h) and sends
 * ROTOR_REPORT when one stops, repeated every HMQ_ROTOR_REPORT_US until the
 * host announces it.
 * An IMU sample that no board can give (not finite, beyond HMQ_IMU_MAX_GYRO or
 * HMQ_IMU_MAX_ACCEL) is replaced by the last good one and counted, so one glitch
 * never reaches the estimate; more than HMQ_IMU_BAD_STEPS in a row while busy is
 * a fault (EMERGENCY, HMQ_ERR_SENSOR), and arming needs a good sample.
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
#include "hmq_detect.h"
#include "hmq_delivery.h"
#include "hmq_estimator.h"
#include "hmq_monitor.h"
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

/* safety limits; defaults in hmq_limits_default(), [ranges] enforced by hmq_module_set_limits() */
struct hmq_limits {
  uint32_t mocap_timeout_us;   /* 100 ms [10 ms, 500 ms]: flying without a pose this long -> FAILSAFE */
  uint32_t arm_mocap_age_us;   /* 100 ms [1 ms, 1 s]: arming needs a pose at most this old */
  uint32_t failsafe_hold_us;   /* 1 s [100 ms, 5 s]: failsafe holds level, velocity 0 on the IMU */
  uint32_t blind_descent_us;   /* 3 s [500 ms, 20 s]: then descends at land_speed on the IMU, then motors off */
  float blind_thrust;          /* 0.85 [0.5, 1): the least lift while descending blind, fraction of hover */
  uint32_t host_timeout_us;    /* 1 s [100 ms, 10 s]: without any packet from the host -> land */
  float land_speed;            /* 0.3 m/s [0.05, 1] */
  float land_z;                /* 0.05 m [0, 1]: S's height at which a landing stops the motors */
  uint32_t status_period_us;   /* 200 ms, 0 (none) or [20 ms, 10 s] between unsolicited STATUS packets */
  float max_att_error;         /* 30 deg [5, 90] (rad): F's attitude error ... */
  float max_pos_error;         /* 1 m [0.1, 10]: ... or position error beyond this ... */
  uint32_t lost_control_us;    /* 0.5 s [50 ms, 5 s]: ... for this long: lost control */
};

#define HMQ_MAX_STEP_US 20000u /* the most the module's own time advances in one step */
#define HMQ_NOMINAL_STEP_US 2000u /* 500 Hz: what a step counts when the board's clock stands still or runs back while busy */

/* IMU samples beyond these (or not finite) are no board's reading: replaced by the last good one */
#define HMQ_IMU_MAX_GYRO 50.0f   /* rad/s: every board's full scale is below (BMI088, MPU-9250: 2000 deg/s = 34.9 rad/s) */
#define HMQ_IMU_MAX_ACCEL 300.0f /* m/s^2: ... (BMI088: 24 g = 235 m/s^2) */
#define HMQ_IMU_BAD_STEPS 10     /* consecutive refused samples (20 ms) after which, busy, the IMU is a fault */

#define HMQ_TX_QUEUE 8
#define HMQ_ROTOR_REPORT_US 200000 /* a detected rotor not yet announced is reported again this often */
#define HMQ_INTEGRAL_MAX_ACCEL 2.0f /* m/s^2 per axis: the most the position integral may add */
#define HMQ_ATT_INTEGRAL_MAX_ALPHA 100.0f /* rad/s^2 per F axis: the most the attitude integral may add (helix4's
                                          * centre of mass 1 cm off asks 65, rect6's 19) */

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

enum hmq_failsafe_phase { HMQ_FAILSAFE_HOLD = 0, HMQ_FAILSAFE_DESCEND = 1, HMQ_FAILSAFE_DOWN = 2 };

struct hmq_module {
  uint8_t mode;
  int8_t last_error;
  uint8_t index;                   /* this module's place in the structure */
  uint8_t failsafe_phase;          /* enum hmq_failsafe_phase */
  int8_t safety_reason;            /* why the last failsafe, emergency or forced landing began (hmq_error) */
  bool motors_allowed;             /* what the platform says (hmq_module_set_motors_allowed) */
  bool withdrawn;                  /* the motors not allowed since withdrawn_us (mono), at the steps that saw it */
  uint64_t withdrawn_us;
  uint32_t rearm_grace_us;         /* a withdrawal shorter than this is the platform re-arming (hmq_module_set_rearm_grace) */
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
  /* the module's own time: local time that never runs backwards (see above) */
  uint64_t mono_us, last_local_us, now_local_us;
  bool stepped;                    /* last_local_us is valid */
  bool local_went_back;            /* armed or flying, the board's clock ran backwards or stood still: not a time to fly on */
  uint64_t structure_us;           /* structure time at the last step; never backwards while busy */
  uint64_t mode_since_us;          /* mono time the current mode (or failsafe phase) began */
  uint64_t land_deadline_us;       /* mono time a landing gives up and stops the motors */
  struct hmq_vec land_from;        /* where the landing started */
  float land_yaw;
  bool host_seen;
  bool beacons_broadcast;          /* the last beacon said it was broadcast */
  uint8_t status_mode;             /* the mode the last STATUS carried: another is sent at once */
  uint64_t last_rx_us, last_status_us; /* mono */
  struct hmq_monitor monitor;      /* touch-down detector and loss-of-control watchdog */
  struct hmq_vec imu_gyro, imu_accel; /* the last IMU sample within range (used in place of one that is not) */
  uint8_t imu_bad_steps;           /* consecutive steps whose sample was refused */
  /* counters */
  uint32_t rx_ok, rx_errors, saturated_steps, steps, tx_dropped, mocap_dropped;
  uint32_t failsafes, emergencies; /* times each was entered */
  struct hmq_delivery delivery;    /* poses received and how late (STATUS bytes 25..27) */
  /* the bounded allocation (hmq_alloc.h): the structure's failed rotors (bit 4 i + j), steps the
   * pseudo-inverse left a range, steps the wrench could not be given, and the solver's state */
  uint32_t failed_rotors;
  uint32_t bounded_steps, short_steps;
  struct hmq_alloc_work alloc_work;
  /* rotor failures: the module's watch on its own rotors (hmq_detect.h) and its reports */
  struct hmq_detect detect;
  struct hmq_vec accel_m;          /* m/s^2, the last step's specific force, module frame */
  uint64_t last_report_us;         /* module time of the last ROTOR_REPORT (repeated until announced) */
  uint64_t detect_last_us;         /* structure time of the detector's last step */
  uint32_t imu_rejected;           /* IMU samples refused (not finite, beyond full scale) */
  /* the last step's outputs, for telemetry and logs */
  float forces[HMQ_ROTORS_PER_MODULE];
  struct hmq_reference ref;
  struct hmq_quat att_ref;         /* ^W q_F desired at the last controlled step */
  struct hmq_vec pos_integral;     /* m s, of the position error while flying (gains.ki) */
  struct hmq_vec att_integral;     /* rad s, of the attitude error e_R (F axes) while airborne (gains.kiR) */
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
  bool motors_allowed;
  int8_t safety_reason;
  uint8_t failsafe_phase;
  uint8_t dof;
  uint32_t clock_spread_us, latency_us;
  uint32_t mocap_age_us;           /* UINT32_MAX: never */
  uint32_t rx_ok, rx_errors, saturated_steps, tx_dropped, mocap_dropped;
  uint32_t mocap_gated, mocap_reacquired;  /* the estimator's innovation gate */
  uint32_t clock_outliers, clock_resets;   /* beacons refused in flight; host restarts followed on the ground */
  uint32_t failsafes, emergencies;
  uint32_t failed_rotors;          /* bit 4 i + j: the allocation leaves that rotor out */
  uint8_t rotors_detected;         /* bit j: own rotor M(j+1) found stopped by this module */
  float rotor_effectiveness[HMQ_ROTORS_PER_MODULE]; /* 1 - the detector's deficit estimate */
  uint32_t bounded_steps, short_steps; /* see struct hmq_module */
  uint32_t imu_rejected;           /* IMU samples not finite or beyond full scale, replaced by the last good one */
  uint64_t structure_time_us;      /* at the last step */
  struct hmq_vec pos, vel;         /* estimate */
  struct hmq_quat quat;
  float forces[HMQ_ROTORS_PER_MODULE];
  struct hmq_reference ref;        /* the last step's reference */
  struct hmq_quat att_ref;         /* ^W q_F desired at the last controlled step */
  int64_t clock_offset_us;         /* local - structure clock at the last step (latency removed) */
  float clock_drift_ppm;           /* the local crystal against the host's */
  uint32_t poses_rx;               /* poses received (and read) since boot */
  uint32_t pose_age_max_us;        /* the oldest on arrival since the last STATUS */
  struct hmq_vec integral_acc;     /* m/s^2, world: what the position integral adds now (ki * integral, clamped) */
  struct hmq_vec integral_alpha;   /* rad/s^2, F axes: what the attitude integral adds now (-kiR * integral, clamped) */
  uint32_t clock_crowded;          /* clock samples refused as too many for the window's span (hmq_clock.h) */
};

void hmq_limits_default(struct hmq_limits *l);
int hmq_limits_validate(const struct hmq_limits *l); /* HMQ_OK, or why not (each field within its [range]) */
void hmq_module_init(struct hmq_module *m);

/* set limits or gains (validated against their ranges; the old ones stay on error); refused while busy */
int hmq_module_set_limits(struct hmq_module *m, const struct hmq_limits *l);
int hmq_module_set_gains(struct hmq_module *m, const struct hmq_gains *g);
void hmq_module_get_limits(const struct hmq_module *m, struct hmq_limits *l);
void hmq_module_get_gains(const struct hmq_module *m, struct hmq_gains *g);

/* one packet from the host, received at local_us; returns HMQ_OK or why it was dropped */
int hmq_module_receive(struct hmq_module *m, const uint8_t *pkt, size_t len, uint64_t local_us);

/*
 * Whether the platform lets the motors run (a Crazyflie's supervisor; the
 * simulator's platform lock). Call it before each step; true after init.
 * Not allowed: zero output, no integration; ARMED disarms, FLYING, LANDING
 * and FAILSAFE become EMERGENCY (HMQ_ERR_MOTORS_STOPPED), left only by DISARM.
 */
void hmq_module_set_motors_allowed(struct hmq_module *m, bool allowed);

/*
 * A platform that arms itself (a Crazyflie built without CONFIG_MOTORS_REQUIRE_ARMING, as a CF2 is)
 * withdraws the motors' permission for a moment and gives it back by itself: its supervisor's preflight
 * timeout, every 30 s on the ground, goes through two of its 40 ms ticks with the motors not allowed
 * (docs/runtime.md). grace_us (0 after init: every withdrawal is a disarm) is how long such a withdrawal
 * may last before an ARMED module takes it for a disarm; during it ARM is accepted and the start waits
 * (it begins when the motors are allowed again, late by at most grace_us). FLYING, LANDING and FAILSAFE
 * are never given grace. At most HMQ_REARM_GRACE_MAX_US; HMQ_ERR_BUSY armed or flying, the old value kept.
 */
#define HMQ_REARM_GRACE_MAX_US 500000u
#define HMQ_REARM_GRACE_CRAZYFLIE_US 200000u /* the supervisor's re-arm takes 80 ms (two 25 Hz ticks): 2.5 times */
int hmq_module_set_rearm_grace(struct hmq_module *m, uint32_t grace_us);

/* one control step; forces gets M1..M4 in [0, 1] */
void hmq_module_step(struct hmq_module *m, uint64_t local_us, struct hmq_vec gyro, struct hmq_vec accel,
                     float forces[HMQ_ROTORS_PER_MODULE]);

/* the next packet to send (copied into buf, at least HMQ_PROTO_MTU bytes); 0 when none */
size_t hmq_module_pop_tx(struct hmq_module *m, uint8_t *buf);

void hmq_module_get_status(const struct hmq_module *m, struct hmq_module_status *s);

#endif /* HMQ_MODULE_H */
