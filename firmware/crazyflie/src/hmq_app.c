/*
 * hmq_app.c: the H-ModQuad module runtime (firmware/core/hmq_module.h) as a
 * Crazyflie out-of-tree app. Glue only: everything that decides something is
 * in the core, the same C the simulator runs.
 *
 *   stabilizer task, 1 kHz   controllerOutOfTree(): at 500 Hz one
 *                            hmq_module_step() from the IMU, four normalised
 *                            forces out in controlModeForce (M1..M4: the
 *                            core's rotor order is the firmware's motor order)
 *   CRTP rx task             appchannelArrival(): stamps each app-channel
 *                            packet as it arrives from the radio link
 *   app task                 appMain(): app-channel packets into
 *                            hmq_module_receive() with their arrival stamps,
 *                            the module's replies and telemetry back out
 *
 * Handover: the module state is touched only under one FreeRTOS mutex. The
 * app task holds it for one packet's receive (a few us; a configuration commit,
 * refused while armed or flying, takes longer) and for popping replies. The
 * stabilizer waits at most one tick for it; with priority inheritance the app
 * task finishes its packet first, so a step is skipped (and counted in
 * hmqCnt.lock_skip, the last forces staying applied) only while a commit runs
 * with the motors off. No pose, configuration or program is ever read half
 * written. Logs read a status snapshot the stabilizer copies under the lock
 * each step (through a second buffer, so no field passes through zero); a log
 * packet may mix two consecutive snapshots (32-bit reads are atomic on the
 * M4), never a torn value.
 *
 * The supervisor. Before every step the runtime is told whether the
 * supervisor lets the motors run (supervisorAreMotorsAllowedToRun(): the 30 s
 * preflight timeout, the landed timeout, a Bolt's disarm, the tumble check, an
 * emergency stop all say no); a module that was flying then goes to EMERGENCY
 * (HMQ_ERR_MOTORS_STOPPED), so nothing winds up meanwhile and no force returns
 * by itself on re-arm. A board that arms itself (built without
 * CONFIG_MOTORS_REQUIRE_ARMING, as a CF2 is: supervisor.c's AUTO_ARMING) goes
 * through its preflight timeout every 30 s on the ground all the same and arms
 * itself again, the motors not allowed for two of the supervisor's 40 ms ticks:
 * the runtime is given HMQ_REARM_GRACE_CRAZYFLIE_US for it in ARMED
 * (hmq_module_set_rearm_grace), where a module waiting for its start took it
 * for a disarm and went to rest.
 *
 * The supervisor's commander watchdog (a setpoint older than 2 s while flying
 * locks the board: COMMANDER_WDT_TIMEOUT_SHUTDOWN) would cut a structure the
 * runtime flies, since the runtime, not the commander, drives the motors. The
 * app task therefore posts a setpoint the controller ignores every 100 ms at
 * COMMANDER_PRIORITY_EXTRX, but only while the runtime is stepping (its step
 * ran within KEEPALIVE_STEP_MS) and either the host link is healthy (the runtime took a well-formed packet
 * within its host_timeout_us) or the runtime is flying the
 * structure on its own (FLYING, LANDING or FAILSAFE with forces on the
 * motors: its host timeout and failsafes bring it down), and until the
 * supervisor has seen it land. A hung app task or a stalled step stops the posts, and the
 * supervisor cuts 2 s later. While posted, the keep-alive locks out every
 * other setpoint source (CRTP setpoints: cfclient, a joystick, cflib's
 * commander; the commander's priority stays EXTRX until a client relaxes it)
 * and stops the high-level commander at each post (commanderSetSetpoint calls
 * crtpCommanderHighLevelStop() above HIGHLEVEL priority).
 *
 * The tumble check (supervisor.tmblChckEn: body acc.z below 0.5 g for 1 s,
 * about 60 deg of tilt) is the host's to set: `hmodquad fly` turns it off only
 * for a program whose attitude envelope needs more, and says so.
 *
 * Stamps. A packet's arrival time goes into the structure clock and the
 * latency estimate, so it is taken where the packet arrives: a CRTP callback
 * on the platform port (the CRTP rx task, priority 2, right after the radio
 * link delivered it) notes each app-channel packet's time and digest in a
 * queue; the app task (priority 1, behind the platform service task at
 * priority 0 and the app channel's 10-packet queue) matches what it dequeues to
 * those notes. The difference is logged (hmqCnt.rx_delay_us, rx_dly_max_us), and the
 * packets that took their note's stamp are counted (hmqCnt.rx_stamped);
 * an arrival that never reaches the app task was dropped by the app channel's
 * full queue and is counted, one per packet (hmqCnt.rx_overflow). A reply
 * appchannelSendDataPacket() could not queue is counted (hmqCnt.tx_fail).
 *
 * Frames and units: sensorData_t gyro is deg/s and acc is in g, both in the
 * body frame (x forward, y left, z up), which is the core's module frame; the
 * core wants rad/s and specific force in m/s^2. The firmware's state_t and the
 * commander's setpoints are ignored (the stock estimators assume thrust along
 * body z, which tilted rotors break); the core estimates the structure's pose
 * from mocap packets and this module's gyro and accelerometer.
 */
#include <stdbool.h>
#include <stdint.h>
#include <string.h>

#include "FreeRTOS.h"
#include "semphr.h"
#include "task.h"

#include "app.h"
#include "app_channel.h"
#include "autoconf.h"
#include "commander.h"
#include "controller.h"
#include "crtp.h"
#include "log.h"
#include "param.h"
#include "platform_defaults.h" /* may define CONFIG_MOTORS_REQUIRE_ARMING (a BigQuad deck), as supervisor.c sees it */
#include "stabilizer_types.h"
#include "supervisor.h"
#include "usec_time.h"

#include "hmq_error.h"
#include "hmq_module.h"

#define DEG_TO_RAD 0.017453292519943295f
#define G_TO_M_S2 9.81f
#define RX_TIMEOUT_MS 10
#define KEEPALIVE_MS 100
#define KEEPALIVE_STEP_MS 100  /* the runtime counts as stepping if a step ran this recently */
#define APPCHANNEL_CRTP_CH 2   /* platformservice.c: the app channel is channel 2 of the platform port */
#define ARRIVALS 32            /* notes of arrived packets: more than the platform queue (16) and the app channel's (10) */

_Static_assert(HMQ_ROTORS_PER_MODULE == STABILIZER_NR_OF_MOTORS,
               "the core's rotors M1..M4 are the firmware's motors: normalizedForces[] has one per motor");
_Static_assert(HMQ_PROTO_MTU <= APPCHANNEL_MTU, "a protocol packet must fit one app-channel packet");

static struct hmq_module module;          /* ~15 KB: the whole on-board program's state */
static SemaphoreHandle_t lock;
static StaticSemaphore_t lockBuffer;

/* what the logs read: a copy taken under the lock, and values derived from it.
 * The core fills `fresh` (clearing it first); `status` then changes word by
 * word from one step's value to the next, never through zero. */
static struct hmq_module_status status, fresh;
static uint32_t timeMs;
static float clockOffsetMs;
static uint32_t lockSkips;
static volatile uint32_t steps;              /* runtime steps taken: the app task sees the runtime alive */
static uint32_t rxOverflows, txFails;        /* packets: lost in the app channel's queue; not queued to send */
static uint32_t rxDelayUs, rxDelayMaxUs;     /* arrival (CRTP rx) to hand-over (app task), last and largest */
static uint32_t arrivalsLost;                /* arrival notes forgotten: more arrived than both queues hold */
static uint32_t rxStamped;                   /* packets handed over with their arrival note's stamp */
static uint32_t keepAlives;                  /* keep-alive setpoints posted */

/* app-channel packets as the CRTP rx task saw them arrive, oldest first (a ring, under a critical section) */
struct arrival {
  uint64_t us;
  uint32_t digest;
  uint8_t size;
};
static struct arrival arrivals[ARRIVALS];
static uint8_t arrivalsFirst, arrivalsCount;

/* parameter shadows: written by the param task, applied through the core's validation */
static struct hmq_gains gainsParam;
static struct hmq_limits limitsParam;

/* ---- the stabilizer side ---- */

void controllerOutOfTreeInit(void) {
  if (lock != NULL) return; /* the firmware calls this again when the controller is switched */
  hmq_module_init(&module);
#ifndef CONFIG_MOTORS_REQUIRE_ARMING /* supervisor.c's AUTO_ARMING: the board re-arms itself */
  hmq_module_set_rearm_grace(&module, HMQ_REARM_GRACE_CRAZYFLIE_US);
#endif
  hmq_module_get_gains(&module, &gainsParam);
  hmq_module_get_limits(&module, &limitsParam);
  lock = xSemaphoreCreateMutexStatic(&lockBuffer);
}

bool controllerOutOfTreeTest(void) { return lock != NULL; }

void controllerOutOfTree(control_t *control, const setpoint_t *setpoint, const sensorData_t *sensors,
                         const state_t *state, const stabilizerStep_t stabilizerStep) {
  (void)setpoint;
  (void)state;
  if (!RATE_DO_EXECUTE(ATTITUDE_RATE, stabilizerStep)) return; /* the last output stays applied */
  struct hmq_vec gyro = hmq_mkvec(sensors->gyro.x * DEG_TO_RAD, sensors->gyro.y * DEG_TO_RAD,
                                  sensors->gyro.z * DEG_TO_RAD);
  struct hmq_vec accel = hmq_mkvec(sensors->acc.x * G_TO_M_S2, sensors->acc.y * G_TO_M_S2,
                                   sensors->acc.z * G_TO_M_S2);
  if (xSemaphoreTake(lock, 1) != pdTRUE) {
    lockSkips++;
    return;
  }
  float forces[HMQ_ROTORS_PER_MODULE];
  hmq_module_set_motors_allowed(&module, supervisorAreMotorsAllowedToRun());
  hmq_module_step(&module, usecTimestamp(), gyro, accel, forces);
  hmq_module_get_status(&module, &fresh);
  xSemaphoreGive(lock);
  steps++;
  status = fresh;
  timeMs = (uint32_t)(status.structure_time_us / 1000u);
  clockOffsetMs = (float)status.clock_offset_us / 1000.0f;
  control->controlMode = controlModeForce;
  for (int i = 0; i < HMQ_ROTORS_PER_MODULE; i++) control->normalizedForces[i] = forces[i];
}

/* ---- arrivals: stamped in the CRTP rx task, matched in the app task ---- */

static uint32_t digest(const uint8_t *data, uint8_t size) { /* FNV-1a */
  uint32_t h = 2166136261u;
  for (uint8_t i = 0; i < size; i++) h = (h ^ data[i]) * 16777619u;
  return h;
}

/* crtp.c calls this for every platform-port packet, after queueing it for the platform service task */
static void appchannelArrival(CRTPPacket *p) {
  /* an empty packet is dequeued as 0 bytes, which appchannelReceiveDataPacket() also returns for "nothing came":
   * the app task never matches it, so a note of it would be counted lost (rx_overflow) at the next match */
  if (p->channel != APPCHANNEL_CRTP_CH || p->size == 0) return;
  struct arrival a = {usecTimestamp(), digest(p->data, p->size), p->size};
  taskENTER_CRITICAL();
  if (arrivalsCount == ARRIVALS) { /* more than both queues hold: forget the oldest note */
    arrivalsFirst = (uint8_t)((arrivalsFirst + 1) % ARRIVALS);
    arrivalsCount--;
    arrivalsLost++;
  }
  arrivals[(arrivalsFirst + arrivalsCount) % ARRIVALS] = a;
  arrivalsCount++;
  taskEXIT_CRITICAL();
}

/*
 * The arrival time of a packet just dequeued: the oldest note that matches it.
 * Older notes are of packets that arrived and never reached the app task (the
 * app channel's queue was full): each is counted. Without a match (its note
 * was forgotten) nothing is consumed and the dequeue time stands.
 */
static uint64_t arrivalOf(const uint8_t *data, size_t n, uint64_t dequeuedUs) {
  uint32_t d = digest(data, (uint8_t)n);
  uint64_t us = dequeuedUs;
  taskENTER_CRITICAL();
  for (uint8_t k = 0; k < arrivalsCount; k++) {
    const struct arrival *a = &arrivals[(arrivalsFirst + k) % ARRIVALS];
    if (a->size == n && a->digest == d) {
      us = a->us;
      rxStamped++;
      rxOverflows += k;
      arrivalsFirst = (uint8_t)((arrivalsFirst + k + 1) % ARRIVALS);
      arrivalsCount = (uint8_t)(arrivalsCount - k - 1);
      break;
    }
  }
  taskEXIT_CRITICAL();
  return us;
}

/* ---- the app task: the radio side ---- */

/* the runtime is flying the structure (its own host timeout and failsafes bring it down): a mode that drives
 * the motors, and forces on them (a failsafe's last phase, motors off, is not) */
static bool runtimeFlies(const struct hmq_module_status *s) {
  bool driving = s->mode == HMQ_MODE_FLYING || s->mode == HMQ_MODE_LANDING || s->mode == HMQ_MODE_FAILSAFE;
  bool forces = false;
  for (int i = 0; i < HMQ_ROTORS_PER_MODULE; i++) forces |= s->forces[i] > 0.0f;
  return driving && forces;
}

void appMain(void) {
  static uint8_t rx[APPCHANNEL_MTU];
  static uint8_t out[HMQ_TX_QUEUE][HMQ_PROTO_MTU];
  static size_t outLen[HMQ_TX_QUEUE];
  static setpoint_t keepAlive; /* never read by controllerOutOfTree */
  TickType_t lastKeepAlive = 0, lastStepSeen = 0;
  uint32_t stepsSeen = 0;
  while (lock == NULL) vTaskDelay(M2T(10)); /* the stabilizer initialises the controller */
  crtpRegisterPortCB(CRTP_PORT_PLATFORM, appchannelArrival);
  for (;;) {
    size_t n = appchannelReceiveDataPacket(rx, sizeof(rx), RX_TIMEOUT_MS);
    uint64_t nowUs = usecTimestamp();
    uint64_t arrivedUs = n > 0 ? arrivalOf(rx, n, nowUs) : nowUs;
    if (n > 0) {
      uint64_t delay = nowUs - arrivedUs;
      rxDelayUs = delay > UINT32_MAX ? UINT32_MAX : (uint32_t)delay;
      if (rxDelayUs > rxDelayMaxUs) rxDelayMaxUs = rxDelayUs;
    }
    int count = 0;
    xSemaphoreTake(lock, portMAX_DELAY);
    if (n > 0) hmq_module_receive(&module, rx, n, arrivedUs);
    while (count < HMQ_TX_QUEUE && (outLen[count] = hmq_module_pop_tx(&module, out[count])) > 0) count++;
    /* the runtime's own view of the host (hmq_module.c's host_lost): a well-formed packet within its host
     * timeout; a packet it refused (garbage, another client's) is no host */
    bool hostHealthy = module.host_seen && module.mono_us - module.last_rx_us <= module.limits.host_timeout_us;
    xSemaphoreGive(lock);
    bool flies = runtimeFlies(&status); /* the stabilizer's last snapshot */
    for (int k = 0; k < count; k++)
      if (appchannelSendDataPacket(out[k], outLen[k]) == 0) txFails++; /* non-blocking: the CRTP queue was full */
    (void)appchannelHasOverflowOccurred(); /* the sticky flag says "some"; the notes above count them */

    TickType_t now = xTaskGetTickCount();
    if (steps != stepsSeen) {
      stepsSeen = steps;
      lastStepSeen = now;
    }
    bool stepping = now - lastStepSeen <= M2T(KEEPALIVE_STEP_MS);
    /* after the runtime's own landing or failsafe the supervisor still counts the board as flying for 2 s
     * (IS_FLYING_HYSTERESIS_THRESHOLD): posts until it has landed, else its watchdog would lock the board */
    if (stepping && (hostHealthy || flies || supervisorIsFlying()) && now - lastKeepAlive >= M2T(KEEPALIVE_MS)) {
      commanderSetSetpoint(&keepAlive, COMMANDER_PRIORITY_EXTRX);
      lastKeepAlive = now;
      keepAlives++;
    }
  }
}

/* ---- parameters: applied through the core; a refused value is put back ---- */

static void applyGains(void) {
  if (lock == NULL) return; /* not initialised yet: the shadow is applied by nobody, read back at init */
  xSemaphoreTake(lock, portMAX_DELAY);
  if (hmq_module_set_gains(&module, &gainsParam) != HMQ_OK) hmq_module_get_gains(&module, &gainsParam);
  xSemaphoreGive(lock);
}

static void applyLimits(void) {
  if (lock == NULL) return;
  xSemaphoreTake(lock, portMAX_DELAY);
  if (hmq_module_set_limits(&module, &limitsParam) != HMQ_OK) hmq_module_get_limits(&module, &limitsParam);
  xSemaphoreGive(lock);
}

/* the names are the bridge's (sim/module_vars.py): a test compares them */
PARAM_GROUP_START(hmqGain)
PARAM_ADD_WITH_CALLBACK(PARAM_FLOAT, kp_x, &gainsParam.kp.x, &applyGains)
PARAM_ADD_WITH_CALLBACK(PARAM_FLOAT, kp_y, &gainsParam.kp.y, &applyGains)
PARAM_ADD_WITH_CALLBACK(PARAM_FLOAT, kp_z, &gainsParam.kp.z, &applyGains)
PARAM_ADD_WITH_CALLBACK(PARAM_FLOAT, kv_x, &gainsParam.kv.x, &applyGains)
PARAM_ADD_WITH_CALLBACK(PARAM_FLOAT, kv_y, &gainsParam.kv.y, &applyGains)
PARAM_ADD_WITH_CALLBACK(PARAM_FLOAT, kv_z, &gainsParam.kv.z, &applyGains)
PARAM_ADD_WITH_CALLBACK(PARAM_FLOAT, kR_x, &gainsParam.kR.x, &applyGains)
PARAM_ADD_WITH_CALLBACK(PARAM_FLOAT, kR_y, &gainsParam.kR.y, &applyGains)
PARAM_ADD_WITH_CALLBACK(PARAM_FLOAT, kR_z, &gainsParam.kR.z, &applyGains)
PARAM_ADD_WITH_CALLBACK(PARAM_FLOAT, kw_x, &gainsParam.kw.x, &applyGains)
PARAM_ADD_WITH_CALLBACK(PARAM_FLOAT, kw_y, &gainsParam.kw.y, &applyGains)
PARAM_ADD_WITH_CALLBACK(PARAM_FLOAT, kw_z, &gainsParam.kw.z, &applyGains)
PARAM_ADD_WITH_CALLBACK(PARAM_FLOAT, ki_x, &gainsParam.ki.x, &applyGains)
PARAM_ADD_WITH_CALLBACK(PARAM_FLOAT, ki_y, &gainsParam.ki.y, &applyGains)
PARAM_ADD_WITH_CALLBACK(PARAM_FLOAT, ki_z, &gainsParam.ki.z, &applyGains)
PARAM_ADD_WITH_CALLBACK(PARAM_FLOAT, kiR_x, &gainsParam.kiR.x, &applyGains)
PARAM_ADD_WITH_CALLBACK(PARAM_FLOAT, kiR_y, &gainsParam.kiR.y, &applyGains)
PARAM_ADD_WITH_CALLBACK(PARAM_FLOAT, kiR_z, &gainsParam.kiR.z, &applyGains)
PARAM_ADD_WITH_CALLBACK(PARAM_FLOAT, max_tilt, &gainsParam.max_tilt, &applyGains)
PARAM_GROUP_STOP(hmqGain)

PARAM_GROUP_START(hmqLimit)
PARAM_ADD_WITH_CALLBACK(PARAM_UINT32, mocap_to_us, &limitsParam.mocap_timeout_us, &applyLimits)
PARAM_ADD_WITH_CALLBACK(PARAM_UINT32, arm_age_us, &limitsParam.arm_mocap_age_us, &applyLimits)
PARAM_ADD_WITH_CALLBACK(PARAM_UINT32, fs_hold_us, &limitsParam.failsafe_hold_us, &applyLimits)
PARAM_ADD_WITH_CALLBACK(PARAM_UINT32, blind_us, &limitsParam.blind_descent_us, &applyLimits)
PARAM_ADD_WITH_CALLBACK(PARAM_FLOAT, blind_thrust, &limitsParam.blind_thrust, &applyLimits)
PARAM_ADD_WITH_CALLBACK(PARAM_UINT32, host_to_us, &limitsParam.host_timeout_us, &applyLimits)
PARAM_ADD_WITH_CALLBACK(PARAM_FLOAT, land_speed, &limitsParam.land_speed, &applyLimits)
PARAM_ADD_WITH_CALLBACK(PARAM_FLOAT, land_z, &limitsParam.land_z, &applyLimits)
PARAM_ADD_WITH_CALLBACK(PARAM_UINT32, status_us, &limitsParam.status_period_us, &applyLimits)
PARAM_ADD_WITH_CALLBACK(PARAM_FLOAT, att_err, &limitsParam.max_att_error, &applyLimits)
PARAM_ADD_WITH_CALLBACK(PARAM_FLOAT, pos_err, &limitsParam.max_pos_error, &applyLimits)
PARAM_ADD_WITH_CALLBACK(PARAM_UINT32, lost_us, &limitsParam.lost_control_us, &applyLimits)
PARAM_GROUP_STOP(hmqLimit)

PARAM_GROUP_START(hmq)
PARAM_ADD(PARAM_UINT8 | PARAM_RONLY, index, &status.index)
PARAM_GROUP_STOP(hmq)

LOG_GROUP_START(hmq)
LOG_ADD(LOG_UINT8, mode, &status.mode)
LOG_ADD(LOG_INT8, err, &status.last_error)
LOG_ADD(LOG_UINT8, dof, &status.dof)
LOG_ADD(LOG_UINT8, synced, &status.synced)
LOG_ADD(LOG_UINT32, t_ms, &timeMs)
LOG_ADD(LOG_FLOAT, clk_off_ms, &clockOffsetMs)
LOG_ADD(LOG_FLOAT, clk_drift, &status.clock_drift_ppm)
LOG_ADD(LOG_UINT32, clk_spread_us, &status.clock_spread_us)
LOG_ADD(LOG_UINT32, latency_us, &status.latency_us)
LOG_ADD(LOG_UINT32, mocap_age_us, &status.mocap_age_us)
LOG_ADD(LOG_INT8, reason, &status.safety_reason)
LOG_ADD(LOG_UINT8, motors_ok, &status.motors_allowed)
LOG_GROUP_STOP(hmq)

LOG_GROUP_START(hmqEst)
LOG_ADD(LOG_FLOAT, x, &status.pos.x)
LOG_ADD(LOG_FLOAT, y, &status.pos.y)
LOG_ADD(LOG_FLOAT, z, &status.pos.z)
LOG_ADD(LOG_FLOAT, vx, &status.vel.x)
LOG_ADD(LOG_FLOAT, vy, &status.vel.y)
LOG_ADD(LOG_FLOAT, vz, &status.vel.z)
LOG_ADD(LOG_FLOAT, qw, &status.quat.w)
LOG_ADD(LOG_FLOAT, qx, &status.quat.x)
LOG_ADD(LOG_FLOAT, qy, &status.quat.y)
LOG_ADD(LOG_FLOAT, qz, &status.quat.z)
LOG_GROUP_STOP(hmqEst)

LOG_GROUP_START(hmqRef)
LOG_ADD(LOG_FLOAT, x, &status.ref.pos.x)
LOG_ADD(LOG_FLOAT, y, &status.ref.pos.y)
LOG_ADD(LOG_FLOAT, z, &status.ref.pos.z)
LOG_GROUP_STOP(hmqRef)

LOG_GROUP_START(hmqMot)
LOG_ADD(LOG_FLOAT, f1, &status.forces[0])
LOG_ADD(LOG_FLOAT, f2, &status.forces[1])
LOG_ADD(LOG_FLOAT, f3, &status.forces[2])
LOG_ADD(LOG_FLOAT, f4, &status.forces[3])
LOG_GROUP_STOP(hmqMot)

/* what the integrals add now: the position's acceleration (m/s^2, world), the attitude's (rad/s^2, F axes) */
LOG_GROUP_START(hmqInt)
LOG_ADD(LOG_FLOAT, ax, &status.integral_acc.x)
LOG_ADD(LOG_FLOAT, ay, &status.integral_acc.y)
LOG_ADD(LOG_FLOAT, az, &status.integral_acc.z)
LOG_ADD(LOG_FLOAT, alphax, &status.integral_alpha.x)
LOG_ADD(LOG_FLOAT, alphay, &status.integral_alpha.y)
LOG_ADD(LOG_FLOAT, alphaz, &status.integral_alpha.z)
LOG_GROUP_STOP(hmqInt)

LOG_GROUP_START(hmqCnt)
LOG_ADD(LOG_UINT32, rx_ok, &status.rx_ok)
LOG_ADD(LOG_UINT32, rx_err, &status.rx_errors)
LOG_ADD(LOG_UINT32, sat, &status.saturated_steps)
LOG_ADD(LOG_UINT32, tx_drop, &status.tx_dropped)
LOG_ADD(LOG_UINT32, mocap_drop, &status.mocap_dropped)
LOG_ADD(LOG_UINT32, lock_skip, &lockSkips)
LOG_ADD(LOG_UINT32, rx_overflow, &rxOverflows)
LOG_ADD(LOG_UINT32, gated, &status.mocap_gated)
LOG_ADD(LOG_UINT32, reacquired, &status.mocap_reacquired)
LOG_ADD(LOG_UINT32, clk_outlier, &status.clock_outliers)
LOG_ADD(LOG_UINT32, clk_crowded, &status.clock_crowded)
LOG_ADD(LOG_UINT32, failsafes, &status.failsafes)
LOG_ADD(LOG_UINT32, emergencies, &status.emergencies)
LOG_ADD(LOG_UINT32, imu_reject, &status.imu_rejected)
LOG_ADD(LOG_UINT32, tx_fail, &txFails)
LOG_ADD(LOG_UINT32, rx_delay_us, &rxDelayUs)
LOG_ADD(LOG_UINT32, rx_dly_max_us, &rxDelayMaxUs)
LOG_ADD(LOG_UINT32, notes_lost, &arrivalsLost)
LOG_ADD(LOG_UINT32, keep_alive, &keepAlives)
LOG_ADD(LOG_UINT32, rx_stamped, &rxStamped)
LOG_GROUP_STOP(hmqCnt)
