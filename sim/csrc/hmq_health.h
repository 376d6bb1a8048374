/*
 * hmq_health.h: the Crazyflie firmware's propeller test (health.c, crazyflie-firmware 2a18fc29) as a
 * simulated module of the bridge runs it. Host code only: the firmware in the loop runs the firmware's
 * own; this is its behaviour as the host sees it, written from that file's description, not its code.
 *
 * health.startPropTest set: at the next 1 kHz stabilizer step the test takes the loop from the
 * controller (the app's module runtime is not stepped while it runs, nor does the supervisor look),
 * stops the motors, clears motorPass and:
 *   1. the noise floor: 100 accelerometer samples, motors off;
 *   2. each motor M1..M4 in turn: on at the second step of its period (at propTestPWMRatio, read then,
 *      or the board's own ratio when that is 0: full power on a brushed board, none on a brushless one)
 *      until step on_ms, off until the period ends at on_ms + off_ms; the variance of 100 samples from
 *      step variance_start_ms, X and Y: sum of squared deviations, in g^2 (brushed: 50 ms on, 950 off,
 *      from 0; brushless: 2000 on, 1000 off, from 1500);
 *   3. the step after: each motor judged, low <= X + Y <= high where high > 0 (its bit in motorPass),
 *      nothing where high is 0; a failed motor beeps three times (3 x 150 ms, the loop blocked, the
 *      motor at no thrust); then motorTestCount steps and motorPass gets its finished bit 0x80.
 * Written again while a test runs (health.c's restart): the state goes back to the noise floor, motorPass
 * to 0 and the motors stop, but the sample index and the motor under test are kept: a restart during a
 * motor's period takes one noise sample at that index (on a board past the end of its 100-sample buffers,
 * into other RAM: here dropped and counted in overrun), then goes on with that motor from the start
 * of its period. The battery test (startBatTest) is not emulated.
 */
#ifndef HMQ_HEALTH_H
#define HMQ_HEALTH_H

#include <stdbool.h>
#include <stdint.h>

#define HMQ_HEALTH_SAMPLES 100
#define HMQ_HEALTH_FINISHED 0x80
#define HMQ_HEALTH_BEEP_MS 450 /* a failed motor's three beeps: 3 x (MOTORS_TEST_ON_TIME_MS 50 + 100) ms */

enum { HMQ_HEALTH_IDLE = 0, HMQ_HEALTH_NOISE_FLOOR, HMQ_HEALTH_MEASURE, HMQ_HEALTH_EVALUATE, HMQ_HEALTH_BEEPING };

struct hmq_health {
  /* the parameters (health.*) */
  uint8_t start_prop_test;       /* startPropTest: nonzero starts the test at the next step */
  uint16_t prop_test_pwm_ratio;  /* propTestPWMRatio: 0, the board's own */
  float threshold;               /* propTestThreshold: 0, no upper bound and no pass bits */
  float threshold_low;           /* propTestThresholdL */
  /* the board's test (motorsGetHealthTestSettings) */
  uint16_t on_ms, off_ms, variance_start_ms, own_ratio;
  /* the logs */
  float var_x[4], var_y[4];      /* motorVarXM1 .. motorVarYM4: g^2 */
  uint8_t motor_pass;            /* motorPass */
  uint16_t test_count;           /* motorTestCount */
  /* the state */
  uint8_t state;
  uint8_t motor;                 /* the motor under test, 0..3 */
  uint32_t tick;                 /* steps into the noise floor or the motor's period */
  uint32_t beep_ms;              /* left of the failed motors' beeps */
  float noise_x, noise_y;        /* the noise floor's variances */
  float acc_x[HMQ_HEALTH_SAMPLES], acc_y[HMQ_HEALTH_SAMPLES];
  uint16_t ratio[4];             /* the motors as the test sets them */
  uint32_t overrun;              /* samples a restart wrote past the buffers (dropped here) */
};

/* sizeof(struct hmq_health), for the ctypes mirror's check */
unsigned long hmq_health_sizeof(void);

/* a board's defaults: brushless (a Bolt) or brushed (a CF2) */
void hmq_health_init(struct hmq_health *h, bool brushless);

/* healthShallWeRunTest(): takes a start request; whether the test has the stabilizer loop this step */
bool hmq_health_runs(struct hmq_health *h);

/* healthRunTests(): one 1 kHz step with the accelerometer's sample (g, the board's frame, as the driver
 * hands it over in the test); h->ratio is then what the motors get until the next step */
void hmq_health_step(struct hmq_health *h, const float acc_g[3]);

#endif /* HMQ_HEALTH_H */
