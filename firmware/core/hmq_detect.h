/*
 * hmq_detect.h: a module watches its own rotors. Every step it compares what
 * the structure does with what the allocation commanded:
 *
 *   measured   y = [specific force (accelerometer, in S); angular acceleration
 *                   (the gyro's rate in S, differenced)]
 *   predicted  y_p = [A_f u_l / M + alpha x b + w x (w x b); alpha = I^-1 (A_tau u_l - w x I w)]
 *
 * with b the module's board (its IMU, the module's centre) in S, and u_l the
 * commanded thrusts of every rotor of the structure (the module
 * solves the whole allocation, so it knows them) through a first-order lag of
 * HMQ_DETECT_ROTOR_TAU. Both go through the same low-pass (HMQ_DETECT_FAST_TAU),
 * and the residual r = y - y_p is taken against its own slow average
 * (HMQ_DETECT_SLOW_TAU; filled in the first HMQ_DETECT_FILL_S, standing still
 * while a rotor looks stopped), so a steady mismatch (sensor bias, a mass or thrust
 * error) never looks like a failure; a rotor that stops makes r jump to -s_k,
 * s_k = [A_f e_k / M + alpha_k x b; alpha_k = I^-1 A_tau e_k] u_l,k, what rotor k was giving.
 *
 * For every rotor k still in the allocation the deficit d_k = -(s_k . r) /
 * (s_k . s_k) (weighted by the noise scales) and how much of r it explains are
 * computed; this module suspects its own rotor j when j explains r best, with
 * HMQ_DETECT_MIN_DEFICIT <= d_j <= HMQ_DETECT_MAX_DEFICIT, at least HMQ_DETECT_MIN_EXPLAINED of r and a
 * signal at least HMQ_DETECT_MIN_SNR noise scales strong, for HMQ_DETECT_CONFIRM_S
 * in a row. Its effectiveness estimate of rotor j is 1 - d_j. Only its own
 * rotors are reported: the others' owners see the same motion.
 */
#ifndef HMQ_DETECT_H
#define HMQ_DETECT_H

#include <stdbool.h>
#include <stdint.h>

#include "hmq_math.h"
#include "hmq_structure.h"

#define HMQ_DETECT_ROTOR_TAU 0.03f   /* s: the rotors' thrust lag the module assumes */
#define HMQ_DETECT_FAST_TAU 0.01f    /* s: low-pass of measured and predicted alike */
#define HMQ_DETECT_SLOW_TAU 2.0f     /* s: the residual's slow baseline */
#define HMQ_DETECT_NOISE_ACCEL 0.05f /* m/s^2: scale of the specific-force residual */
#define HMQ_DETECT_NOISE_ALPHA 1.5f  /* rad/s^2: scale of the angular-acceleration residual */
#define HMQ_DETECT_MIN_DEFICIT 0.6f  /* of the rotor's thrust */
#define HMQ_DETECT_MAX_DEFICIT 1.5f  /* a rotor cannot lose more than it gives: a stopped one shows d = 1 (0.99 at
                                      * the median, 1.02 at p90 of the steps tests/test_rotor_failure.py's stops are
                                      * seen at), plus the thrust model's error; what the allocation cannot give at
                                      * its bounds (a saturated start) grows d through 1.1 .. 5 on a good rotor */
#define HMQ_DETECT_MIN_EXPLAINED 0.8f
#define HMQ_DETECT_MIN_SNR 8.0f
#define HMQ_DETECT_CONFIRM_S 0.03f   /* s in a row */
#define HMQ_DETECT_SETTLE_S 0.5f     /* s after the detector starts before anything counts */
#define HMQ_DETECT_FILL_TAU 0.05f    /* s: the baseline's time constant for its first fill */
#define HMQ_DETECT_FILL_S 0.2f       /* s: that fill (4 time constants: 98 % of the steady mismatch, whatever
                                      * it looks like); after it the baseline moves with HMQ_DETECT_SLOW_TAU
                                      * and stands still while a rotor looks stopped */
#define HMQ_DETECT_MIN_HEIGHT 0.1f   /* m above land_z: below it the structure may be on the floor (no watch) */

struct hmq_detect {
  bool running;
  float time_s;                          /* since the detector started */
  struct hmq_mat33 I_inv;                /* 1/(kg m^2): the structure's inverse inertia, in S */
  struct hmq_vec board;                  /* m: the module's board (its IMU) in S */
  float inv_mass;                        /* 1/kg: the structure's */
  float sig_dir[HMQ_MAX_ROTORS][6];      /* each rotor's signature per newton, over the noise scales: its direction */
  float sig_norm[HMQ_MAX_ROTORS];        /* and its length */
  struct hmq_vec prev_omega;             /* rad/s, S */
  float u_lag[HMQ_MAX_ROTORS];           /* N: the model of what each rotor gives */
  float meas[6], pred[6];                /* low-passed */
  float slow[6];                         /* the residual's slow baseline */
  float held_s[HMQ_ROTORS_PER_MODULE];   /* how long each own rotor has been suspected */
  float effectiveness[HMQ_ROTORS_PER_MODULE]; /* 1 - the deficit estimate of the last step */
  uint8_t detected;                      /* bit j: own rotor j found stopped */
};

/* forget everything (a new flight, a new configuration) */
void hmq_detect_reset(struct hmq_detect *d);

/*
 * One control step of dt_s: omega (rad/s, S, bias removed) and specific force
 * accel_S (m/s^2, S) as the module measures them, u the thrusts (N) it
 * commanded to every rotor of the structure this step, failed the rotors
 * already out of the allocation. Returns the own rotors (bit j) newly found
 * stopped this step.
 */
uint8_t hmq_detect_step(struct hmq_detect *d, const struct hmq_structure *s, int module, uint32_t failed,
                        struct hmq_vec omega, struct hmq_vec accel_S, const float *u, float dt_s);

#endif /* HMQ_DETECT_H */
