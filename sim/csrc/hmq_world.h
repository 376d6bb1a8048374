/*
 * hmq_world.h: the simulator's inner loop in C. A structure's rigid-body
 * physics (double precision, RK4 at 1 kHz, rotor lag and limits), every
 * module's sensors (at its board: lever arm, vibration, noise, bias) and every
 * module's compiled runtime stepped
 * at 500 Hz on its own clock, in one call for many steps.
 *
 * This is the same model as sim/physics.py and sim/world.py (the numpy
 * reference the tests compare it with); the radio channel between the host
 * and the modules is hmq_radio.h's; Python keeps the motion-capture relay and
 * the commander, and calls hmq_world_run_radio() between their events. Host
 * code only: it never goes on a board.
 */
#ifndef HMQ_WORLD_H
#define HMQ_WORLD_H

#include <stdbool.h>
#include <stdint.h>

#include "hmq_actuator.h"
#include "hmq_health.h"
#include "hmq_module.h"
#include "hmq_radio.h"
#include "hmq_vibration.h"

#define HMQ_WORLD_HISTORY 16384 /* control steps kept: 32 s */

struct hmq_world_step {
  uint64_t t_us;                    /* host time at the end of the step */
  double pos[3], quat[4];           /* S in the world */
  float command[HMQ_MAX_ROTORS];    /* N, commanded this step */
  float att_ref[4];                 /* module 1's desired ^W q_F */
  float ref_pos[3];                 /* module 1's position reference */
  uint8_t mode0;                    /* module 1's mode */
  float vbat[HMQ_MAX_MODULES];      /* V, each module's battery at its terminals */
};

struct hmq_world {
  int n_modules, n_rotors;
  double A[6][HMQ_MAX_ROTORS];
  double mass, inertia[3][3], inertia_inv[3][3];
  double max_thrust[HMQ_MAX_ROTORS];  /* N: the ideal board's limit, the true curve's T(1) */
  double thrust_gain[HMQ_MAX_ROTORS]; /* each rotor's true thrust relative to its curve */
  double R_SM[HMQ_MAX_MODULES][3][3];
  double rotor_tau_s;
  double gyro_noise, accel_noise;   /* per sample, std */
  double gyro_bias[HMQ_MAX_MODULES][3], accel_bias[HMQ_MAX_MODULES][3];
  double boot_us[HMQ_MAX_MODULES], drift[HMQ_MAX_MODULES]; /* local = boot + (1 + drift) host */
  uint64_t rng[4];
  /* state */
  bool held;
  double pos[3], vel[3], quat[4], omega[3];
  double thrust[HMQ_MAX_ROTORS];
  uint64_t now_us, next_step_us;
  /* the log of the steps taken */
  struct hmq_world_step hist[HMQ_WORLD_HISTORY];
  uint32_t hist_head, hist_count;
  uint64_t total_steps;             /* steps ever taken: the log's sequence number */
  struct hmq_radio radio;
  /* the floor, for the bridge's sessions that start and end on the ground (off in hmodquad sim) */
  bool has_ground;
  bool on_ground;                   /* resting on it: still, the floor pushes back g */
  double ground_z;                  /* m: S's origin's height when the structure stands on the floor */
  /* a locked module's motors stay off whatever it commands: the Bolt's platform arming */
  uint8_t motors_locked[HMQ_MAX_MODULES];
  /* m/s, world: the velocity the floor took away during the last control step (a touch-down);
   * the accelerometers feel it as the impact's average acceleration over the next step */
  double impact_dv[3];
  /* rotor failures (hmodquad sim --fail-rotor): host us at which rotor c stops for good; 0: never */
  uint64_t rotor_fail_us[HMQ_MAX_ROTORS];
  /* each module's IMU sits on its board at the module's centre (sense()): this far from the true
     centre of mass, in S, so it reads the lever arm's alpha x r + omega x (omega x r) too */
  double board_S[HMQ_MAX_MODULES][3];   /* m */
  struct hmq_vibration vibration;       /* the rotors' vibration reaching each board */
  /* each module's board and battery between its commands and its rotors (hmq_actuator.h) */
  struct hmq_actuator act[HMQ_MAX_MODULES];
  float u[HMQ_MAX_ROTORS];          /* the modules' last commands, 0..1 */
  /* the platform is armed (idle thrust): 1 = while the module runtime is armed or flying (hmodquad
   * sim, which has no platform arming), 0 = whenever its motors are not locked (the bridge) */
  uint8_t arm_with_mode;
  uint8_t armed[HMQ_MAX_MODULES];   /* this step's platform arming */
  /* for the benchmark (make bench): when set, the CPU time spent inside hmq_module_step and inside
   * hmq_module_receive (the radio's deliveries), each summed over every module, and how many calls there
   * were: what the modules' own code costs the loop. The timer costs more than a step (two system calls per
   * reading pair, its own share measured and taken off each call): the loop itself runs several times
   * slower while it is set */
  uint8_t time_modules;
  uint64_t module_step_ns, module_steps, module_rx_ns, module_rx;
  /* each module's firmware propeller test (hmq_health.h; the bridge serves its parameters and logs). While
   * one runs it has the module's 1 kHz loop: the runtime is not stepped and the motors get the test's
   * ratios whatever the platform's arming (motorsSetRatio()); its accelerometer sample each 1 ms is the
   * board's, with the vibration unfiltered (the driver's 500 Hz low-pass at 1 kHz: its cutoff is at the
   * Nyquist rate, where the design's zeros and poles meet at z = -1 and it passes every frequency) */
  struct hmq_health health[HMQ_MAX_MODULES];
  uint8_t testing[HMQ_MAX_MODULES]; /* this control step, module i's motors are the test's */
};

/* sizeof(struct hmq_world), for the ctypes mirror's check */
unsigned long hmq_world_sizeof(void);

/* zero everything but the step log (read only up to hist_count) and seed the noise; the caller then fills
 * the geometry, parameters and state */
void hmq_world_init(struct hmq_world *w, uint64_t seed);

/*
 * Run control steps (each: sensors, every module's step, 2 physics steps)
 * while the next one is due at or before until_us. Stops early, after a step,
 * when a module has a packet to send. Returns the number of steps taken.
 */
int hmq_world_run(struct hmq_world *w, struct hmq_module *const *modules, uint64_t until_us);

/*
 * With the radio in C (hmq_radio.h): host -> module packets go through
 * hmq_world_send or a broadcast (on every radio, or on one) and are delivered
 * at their arrival time inside the run; what modules send goes back through
 * the channel. hmq_world_run_radio runs until until_us or until a packet for
 * the host has arrived, whichever is first, and hmq_world_host_pop hands out
 * the arrived ones (returns the length, 0 when none; *module gets the sender).
 */
void hmq_world_send(struct hmq_world *w, int module, const uint8_t *pkt, size_t len, uint64_t now_us);
void hmq_world_broadcast(struct hmq_world *w, const uint8_t *pkt, size_t len, uint64_t now_us);
void hmq_world_broadcast_on(struct hmq_world *w, int radio, const uint8_t *pkt, size_t len, uint64_t now_us);
int hmq_world_run_radio(struct hmq_world *w, struct hmq_module *const *modules, uint64_t until_us);
size_t hmq_world_host_pop(struct hmq_world *w, uint64_t now_us, uint8_t *out, int *module);

/* what module i's gyro (rad/s) and accelerometer (m/s^2) read now, in its frame, noise drawn (for tests) */
void hmq_world_sense(struct hmq_world *w, int module, double gyro[3], double accel[3]);

/* the trajectory's position reference at n times (s): out gets n x 3 floats (for the log) */
void hmq_traj_sample_positions(const struct hmq_traj *t, const double *times, int n, double *out);

/* the logged step at or before t_us (for the motion capture); NULL when none */
const struct hmq_world_step *hmq_world_at(const struct hmq_world *w, uint64_t t_us);

/*
 * For a medium modelled outside this file (the CAN bus, sim/can_network.py), instead of the radio:
 * hmq_world_deliver hands one packet to every module in module_mask (bit i: module i) as arriving at
 * host time at_us, on each one's own clock; the caller runs the steps before at_us first
 * (hmq_world_run up to at_us - 1). hmq_world_pop_sent hands out one packet a module queued (0 when
 * none), with the host time of the step that queued it: call it after each hmq_world_run, which
 * stops right after such a step.
 */
void hmq_world_deliver(struct hmq_world *w, struct hmq_module *const *modules, uint32_t module_mask, const uint8_t *pkt,
                       size_t len, uint64_t at_us);
size_t hmq_world_pop_sent(struct hmq_world *w, struct hmq_module *const *modules, uint8_t *out, int *module,
                          uint64_t *at_us);

/*
 * For a firmware in the loop (hmq_sitl.c), where the modules' steps run in
 * other processes: module's sensors now (rad/s, m/s^2, its frame, with noise
 * and bias), its local clock at a host time, one physics step under given
 * rotor commands u (0..1, each motor's 16-bit ratio / 65535: through the boards' chains, sim/csrc/hmq_actuator.c,
 * without their idle thrust, the firmware's own), and one entry of the step log (t_us: host time; command: N).
 */
void hmq_world_sense_module(struct hmq_world *w, int module, double gyro[3], double accel[3]);
uint64_t hmq_world_local_us(const struct hmq_world *w, int module, uint64_t host_us);
double hmq_world_uniform(struct hmq_world *w); /* [0, 1), from the world's seeded noise */
void hmq_world_physics(struct hmq_world *w, const float *u, double dt_s);
void hmq_world_log_step(struct hmq_world *w, uint64_t t_us, const double *command, uint8_t mode0, const float ref_pos[3]);

#endif /* HMQ_WORLD_H */
