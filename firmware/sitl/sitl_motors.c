/*
 * sitl_motors.c: the motor driver (motors.h). The firmware's power
 * distribution sets each motor's 16-bit ratio here; the bridge reads the
 * ratios after every tick (sitl_loop.c: DONE) and its physics turns them into
 * thrust. A Bolt's motors are brushless ESCs: no battery compensation (the
 * board's firmware has none without CONFIG_ENABLE_THRUST_BAT_COMPENSATED).
 * motorPowerSet (cfclient's motor test) overrides the ratios as motors.c does.
 */
#include <string.h>

#include "config.h"
#include "log.h"
#include "motors.h"
#include "param.h"
#include "platform_defaults.h"

#ifdef CONFIG_ENABLE_THRUST_BAT_COMPENSATED
#error "the firmware in the loop is a Bolt: its ESCs get the ratio as it is (no battery compensation)"
#endif

static const MotorPerifDef brushless = {.drvType = BRUSHLESS};
static const MotorPerifDef brushed = {.drvType = BRUSHED};
const MotorPerifDef *motorMapNoMotors[NBR_OF_MOTORS] = {&brushless, &brushless, &brushless, &brushless};
const MotorPerifDef *motorMapDefaultBrushed[NBR_OF_MOTORS] = {&brushed, &brushed, &brushed, &brushed};
const MotorPerifDef *motorMapDefaltConBrushless[NBR_OF_MOTORS] = {&brushless, &brushless, &brushless, &brushless};
const MotorPerifDef *motorMapBigQuadDeck[NBR_OF_MOTORS] = {&brushless, &brushless, &brushless, &brushless};
const MotorPerifDef *motorMapBoltBrushless[NBR_OF_MOTORS] = {&brushless, &brushless, &brushless, &brushless};
const MotorPerifDef *motorMapBolt11Brushless[NBR_OF_MOTORS] = {&brushless, &brushless, &brushless, &brushless};
const MotorPerifDef *motorMapBolt11Brushed[NBR_OF_MOTORS] = {&brushed, &brushed, &brushed, &brushed};
const MotorPerifDef *motorMapCF21Brushless[NBR_OF_MOTORS] = {&brushless, &brushless, &brushless, &brushless};
const uint16_t testsound[NBR_OF_MOTORS] = {A4, A5, F5, D5};

static const MotorHealthTestDef brushlessHealthTest = {
    .onPeriodMsec = HEALTH_BRUSHLESS_ON_PERIOD_MSEC,
    .offPeriodMsec = HEALTH_BRUSHLESS_OFF_PERIOD_MSEC,
    .varianceMeasurementStartMsec = HEALTH_BRUSHLESS_VARIANCE_START_MSEC,
};

static bool isInit;
static const MotorPerifDef **motorMap;
static uint16_t motorRatios[NBR_OF_MOTORS]; /* what the ESCs get */
static uint8_t motorSetEnable;
static uint16_t motorPowerSet[NBR_OF_MOTORS];

void motorsInit(const MotorPerifDef **motorMapSelect) {
  motorMap = motorMapSelect;
  memset(motorRatios, 0, sizeof(motorRatios));
  isInit = true;
}

void motorsDeInit(const MotorPerifDef **motorMapSelect) { isInit = false; }
bool motorsTest(void) { return isInit; }

void motorsSetRatio(uint32_t id, uint16_t ithrust) {
  if (!isInit || id >= NBR_OF_MOTORS) return;
  uint16_t ratio = ithrust;
  if (motorSetEnable == 1) ratio = motorPowerSet[id];
  else if (motorSetEnable == 2) ratio = motorPowerSet[MOTOR_M1];
  motorRatios[id] = ratio;
}

uint16_t motorsGetRatio(uint32_t id) { return id < NBR_OF_MOTORS ? motorRatios[id] : 0; }

void motorsStop(void) {
  for (uint32_t i = 0; i < NBR_OF_MOTORS; i++) motorRatios[i] = 0;
}

float motorsCompensateBatteryVoltage(uint32_t id, float iThrust, float supplyVoltage) { return iThrust; }

const MotorHealthTestDef *motorsGetHealthTestSettings(uint32_t id) { return &brushlessHealthTest; }

uint16_t motorsGetRPM(uint32_t motorId) { return UINT16_MAX; } /* no RPM telemetry (DShot off) */
void motorsResetESCs(void) {}
void motorsBurstDshot(void) {}
void motorsDshotBidirectionalEnable(bool enable) {}
void motorsEnablePWM(void) {}
void motorsDisablePWM(void) {}
void motorsEnablePassthough(uint32_t id) {}
void motorsESCSetInput(uint32_t id) {}
void motorsESCSetOutput(uint32_t id) {}
void motorsESCSetHi(uint32_t id) {}
void motorsESCSetLo(uint32_t id) {}
int motorsESCIsHi(uint32_t id) { return 0; }
int motorsESCIsLo(uint32_t id) { return 1; }
void motorsBeep(int id, bool enable, uint16_t frequency, uint16_t ratio) {}
void motorsTestTask(void *params) {}

PARAM_GROUP_START(motorPowerSet)
PARAM_ADD_CORE(PARAM_UINT8, enable, &motorSetEnable)
PARAM_ADD_CORE(PARAM_UINT16, m1, &motorPowerSet[0])
PARAM_ADD_CORE(PARAM_UINT16, m2, &motorPowerSet[1])
PARAM_ADD_CORE(PARAM_UINT16, m3, &motorPowerSet[2])
PARAM_ADD_CORE(PARAM_UINT16, m4, &motorPowerSet[3])
PARAM_GROUP_STOP(motorPowerSet)

LOG_GROUP_START(motor)
LOG_ADD_CORE(LOG_UINT16, m1, &motorRatios[MOTOR_M1])
LOG_ADD_CORE(LOG_UINT16, m2, &motorRatios[MOTOR_M2])
LOG_ADD_CORE(LOG_UINT16, m3, &motorRatios[MOTOR_M3])
LOG_ADD_CORE(LOG_UINT16, m4, &motorRatios[MOTOR_M4])
LOG_GROUP_STOP(motor)
