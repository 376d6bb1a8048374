/*
 * hmq_app.c: the H-ModQuad module runtime (firmware/core/hmq_module.h) as a
 * Crazyflie out-of-tree app. Glue only: everything that decides something is
 * in the core, the same C the simulator runs.
 *
 *   stabilizer task, 1 kHz   controllerOutOfTree(): at 500 Hz one
 *                            hmq_module_step() from the IMU, four normalised
 *                            forces out in controlModeForce (M1..M4: the
 *                            core's rotor order is the firmware's motor order)
 *   app task                 appMain(): app-channel packets into
 *                            hmq_module_receive(), the module's replies and
 *                            telemetry back out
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
 * The firmware's supervisor stops the motors when no setpoint has come for 2 s
 * (COMMANDER_WDT_TIMEOUT_SHUTDOWN). The module runtime, not the commander,
 * drives the motors here and has its own host timeout (a silent host makes it
 * land), so the app task posts a setpoint the controller ignores every 100 ms
 * at the highest priority, unconditionally, to keep that watchdog quiet.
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
#include "commander.h"
#include "controller.h"
#include "log.h"
#include "param.h"
#include "stabilizer_types.h"
#include "usec_time.h"

#include "hmq_error.h"
#include "hmq_module.h"

#define DEG_TO_RAD 0.017453292519943295f
#define G_TO_M_S2 9.81f
#define RX_TIMEOUT_MS 10
#define KEEPALIVE_MS 100

static struct hmq_module module;          /* ~15 KB: the whole on-board program's state */
static SemaphoreHandle_t lock;
static StaticSemaphore_t lockBuffer;

/* what the logs read: a copy taken under the lock, and values derived from it.
 * The core fills `fresh` (clearing it first); `status` then changes word by
 * word from one step's value to the next, never through zero. */
static struct hmq_module_status status, fresh;
static uint32_t timeMs;
static float clockOffsetMs;
static uint32_t lockSkips, rxOverflows;

/* parameter shadows: written by the param task, applied through the core's validation */
static struct hmq_gains gainsParam;
static struct hmq_limits limitsParam;

/* ---- the stabilizer side ---- */

void controllerOutOfTreeInit(void) {
  if (lock != NULL) return; /* the firmware calls this again when the controller is switched */
  hmq_module_init(&module);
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
  hmq_module_step(&module, usecTimestamp(), gyro, accel, forces);
  hmq_module_get_status(&module, &fresh);
  xSemaphoreGive(lock);
  status = fresh;
  timeMs = (uint32_t)(status.structure_time_us / 1000u);
  clockOffsetMs = (float)status.clock_offset_us / 1000.0f;
  control->controlMode = controlModeForce;
  for (int i = 0; i < HMQ_ROTORS_PER_MODULE; i++) control->normalizedForces[i] = forces[i];
}

/* ---- the app task: the radio side ---- */

void appMain(void) {
  static uint8_t rx[APPCHANNEL_MTU];
  static uint8_t out[HMQ_TX_QUEUE][HMQ_PROTO_MTU];
  static size_t outLen[HMQ_TX_QUEUE];
  static setpoint_t keepAlive; /* never read by controllerOutOfTree */
  TickType_t lastKeepAlive = 0;
  while (lock == NULL) vTaskDelay(M2T(10)); /* the stabilizer initialises the controller */
  for (;;) {
    if (xTaskGetTickCount() - lastKeepAlive >= M2T(KEEPALIVE_MS)) {
      commanderSetSetpoint(&keepAlive, COMMANDER_PRIORITY_EXTRX);
      lastKeepAlive = xTaskGetTickCount();
    }
    size_t n = appchannelReceiveDataPacket(rx, sizeof(rx), RX_TIMEOUT_MS);
    uint64_t receivedUs = usecTimestamp();
    int count = 0;
    xSemaphoreTake(lock, portMAX_DELAY);
    if (n > 0) hmq_module_receive(&module, rx, n, receivedUs);
    while (count < HMQ_TX_QUEUE && (outLen[count] = hmq_module_pop_tx(&module, out[count])) > 0) count++;
    xSemaphoreGive(lock);
    for (int k = 0; k < count; k++) appchannelSendDataPacket(out[k], outLen[k]); /* non-blocking */
    if (appchannelHasOverflowOccurred()) rxOverflows++;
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
LOG_ADD(LOG_UINT32, failsafes, &status.failsafes)
LOG_ADD(LOG_UINT32, emergencies, &status.emergencies)
LOG_ADD(LOG_UINT32, imu_reject, &status.imu_rejected)
LOG_GROUP_STOP(hmqCnt)
