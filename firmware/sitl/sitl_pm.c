/*
 * sitl_pm.c: power management (pm.h), on the battery the bridge simulates.
 *
 * The board's nRF51 measures the battery and reports it over syslink; here
 * each TICK carries the voltage (sitl_wire.h; the bridge's battery hook, a
 * full pack until the simulator models one). The rest is pm_stm32f4.c's
 * logic: every 100 ms the charge level from the firmware's LiPo table and the
 * state (battery, or low power after DEFAULT_BAT_LOW_DURATION_TO_TRIGGER_SEC
 * below the platform's low voltage; no USB, so never charging or charged),
 * with the same log and parameter names (cfclient's battery bar logs pm.vbat
 * and pm.state).
 */
#include "FreeRTOS.h"
#include "task.h"

#include "config.h"
#include "log.h"
#include "param.h"
#include "platform_defaults.h"
#include "pm.h"
#include "static_mem.h"
#include "system.h"

#include "sitl.h"

#define PM_BAT_LOW_TIMEOUT M2T(1000 * DEFAULT_BAT_LOW_DURATION_TO_TRIGGER_SEC)

static const float lipoChargeCurve[10] = {3.00f, 3.78f, 3.83f, 3.87f, 3.89f, 3.92f, 3.96f, 4.00f, 4.04f, 4.10f};

static bool isInit;
static float batteryVoltage, batteryVoltageMin = 6.0f, batteryVoltageMax = 0.0f;
static uint16_t batteryVoltageMV;
static float extBatteryVoltage, extBatteryCurrent, chargeCurrent;
static uint16_t extBatteryVoltageMV;
static float batteryLowVoltage = DEFAULT_BAT_LOW_VOLTAGE;
static float batteryCriticalLowVoltage = DEFAULT_BAT_CRITICAL_LOW_VOLTAGE;
static int8_t pmState;
static uint8_t batteryLevel;
static uint32_t batteryLowTimeStamp;

STATIC_MEM_TASK_ALLOC(pmTask, PM_TASK_STACKSIZE);

static void setBatteryVoltage(float v) {
  batteryVoltage = v;
  batteryVoltageMV = (uint16_t)(v * 1000.0f);
  if (batteryVoltageMax < v) batteryVoltageMax = v;
  if (batteryVoltageMin > v) batteryVoltageMin = v;
}

static int32_t chargeFromVoltage(float v) { /* pmBatteryChargeFromVoltage */
  if (v < lipoChargeCurve[0]) return 0;
  if (v > lipoChargeCurve[9]) return 9;
  int charge = 0;
  while (v > lipoChargeCurve[charge]) charge++;
  return charge;
}

void pmTask(void *param) {
  batteryLowTimeStamp = xTaskGetTickCount();
  systemWaitStart();
  for (;;) {
    vTaskDelay(100);
    setBatteryVoltage(sitlBatteryVoltage());
    batteryLevel = (uint8_t)(chargeFromVoltage(batteryVoltage) * 10);
    uint32_t now = xTaskGetTickCount();
    if (batteryVoltage > batteryLowVoltage) batteryLowTimeStamp = now;
    pmState = (now - batteryLowTimeStamp > PM_BAT_LOW_TIMEOUT) ? lowPower : battery;
  }
}

void pmInit(void) {
  if (isInit) return;
  setBatteryVoltage(sitlBatteryVoltage());
  STATIC_MEM_TASK_CREATE(pmTask, pmTask, PM_TASK_NAME, NULL, PM_TASK_PRI);
  isInit = true;
}

bool pmTest(void) { return isInit; }
void pmSetChargeState(PMChargeStates chgState) {}
void pmSyslinkUpdate(SyslinkPacket *slp) {}
float pmGetBatteryVoltage(void) { return batteryVoltage; }
float pmGetBatteryVoltageMin(void) { return batteryVoltageMin; }
float pmGetBatteryVoltageMax(void) { return batteryVoltageMax; }
bool pmIsBatteryLow(void) { return pmState == lowPower; }
bool pmIsChargerConnected(void) { return false; }
bool pmIsCharging(void) { return false; }
bool pmIsDischarging(void) { return pmState == battery || pmState == lowPower; }
void pmEnableExtBatteryVoltMeasuring(const deckPin_t pin, float multiplier) {}
float pmMeasureExtBatteryVoltage(void) { return 0.0f; }
void pmEnableExtBatteryCurrMeasuring(const deckPin_t pin, float ampPerVolt) {}
float pmMeasureExtBatteryCurrent(void) { return 0.0f; }
void pmIgnoreChargedState(bool ignore) {}
bool pmRegisterGracefulShutdownCallback(graceful_shutdown_callback_t cb) { return true; }
void pmSystemShutdownSTM(void) {}

LOG_GROUP_START(pm)
LOG_ADD_CORE(LOG_FLOAT, vbat, &batteryVoltage)
LOG_ADD(LOG_UINT16, vbatMV, &batteryVoltageMV)
LOG_ADD(LOG_FLOAT, extVbat, &extBatteryVoltage)
LOG_ADD(LOG_UINT16, extVbatMV, &extBatteryVoltageMV)
LOG_ADD(LOG_FLOAT, extCurr, &extBatteryCurrent)
LOG_ADD(LOG_FLOAT, chargeCurrent, &chargeCurrent)
LOG_ADD_CORE(LOG_INT8, state, &pmState)
LOG_ADD_CORE(LOG_UINT8, batteryLevel, &batteryLevel)
LOG_GROUP_STOP(pm)

PARAM_GROUP_START(pm)
PARAM_ADD_CORE(PARAM_FLOAT | PARAM_PERSISTENT, lowVoltage, &batteryLowVoltage)
PARAM_ADD_CORE(PARAM_FLOAT | PARAM_PERSISTENT, criticalLowVoltage, &batteryCriticalLowVoltage)
PARAM_GROUP_STOP(pm)
