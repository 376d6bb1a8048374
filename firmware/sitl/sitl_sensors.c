/*
 * sitl_sensors.c: the IMU (sensors.h), fed by the bridge's simulated IMU.
 *
 * What the firmware's BMI088 driver does with a sample, done here with the
 * simulator's, in the data-ready interrupt itself (the driver has a task for
 * it because it reads the chip over SPI; nothing is read here, and a task
 * would cost two thread switches of the POSIX port per sample): remove the
 * gyro bias found while still at boot (the mean
 * of the first SENSORS_NBR_OF_BIAS_SAMPLES samples; the firmware also waits
 * for their variance to settle, which a module resting on the floor meets),
 * low-pass gyro and accelerometer with the firmware's own 2-pole filter at
 * the driver's cutoffs (80 Hz, 30 Hz at 1 kHz), hand both to the estimator
 * (estimatorEnqueue), release the stabilizer (sensorsWaitDataReady). No
 * magnetometer, no barometer (imu_sensors.BMP3XX reads 0).
 */
#include <string.h>

#include "FreeRTOS.h"
#include "queue.h"
#include "semphr.h"
#include "task.h"

#include "config.h"
#include "estimator.h"
#include "filter.h"
#include "param.h"
#include "sensors.h"
#include "static_mem.h"
#include "system.h"
#include "usec_time.h"

#include "sitl.h"

#define IMU_RATE_HZ 1000
#define GYRO_LPF_CUTOFF_HZ 80  /* sensors_bmi088_bmp3xx.c: GYRO_LPF_CUTOFF_FREQ */
#define ACCEL_LPF_CUTOFF_HZ 30 /* ACCEL_LPF_CUTOFF_FREQ */
#define PROPTEST_ACCEL_LPF_CUTOFF_HZ 500 /* sensorsBmi088Bmp3xxSetAccMode(ACC_MODE_PROPTEST) */
#define BIAS_SAMPLES 512       /* SENSORS_NBR_OF_BIAS_SAMPLES */

static bool isInit;
static sensorData_t sensorData;
static volatile bool systemStarted;
static Axis3f gyroBias, gyroSum;
static int biasSamples;
static bool calibrated;
static lpf2pData gyroLpf[3], accLpf[3];
static uint8_t barometerPresent; /* 0: the simulator has no barometer */

static xQueueHandle accelerometerDataQueue, gyroDataQueue;
STATIC_MEM_QUEUE_ALLOC(accelerometerDataQueue, 1, sizeof(Axis3f));
STATIC_MEM_QUEUE_ALLOC(gyroDataQueue, 1, sizeof(Axis3f));
static SemaphoreHandle_t dataReady;
static StaticSemaphore_t dataReadyBuffer;

/* the data-ready interrupt: what the driver's sensors task does with a sample, here (see the top) */
void sitlImuSample(const float gyro_dps[3], const float acc_g[3]) {
  if (!isInit || !systemStarted) return; /* the driver's task waits for systemWaitStart() before its first sample */
  sensorData.interruptTimestamp = usecTimestamp();
  if (!calibrated) {
    gyroSum.x += gyro_dps[0], gyroSum.y += gyro_dps[1], gyroSum.z += gyro_dps[2];
    if (++biasSamples == BIAS_SAMPLES) {
      gyroBias.x = gyroSum.x / BIAS_SAMPLES, gyroBias.y = gyroSum.y / BIAS_SAMPLES, gyroBias.z = gyroSum.z / BIAS_SAMPLES;
      calibrated = true;
    }
  }
  const float g[3] = {gyro_dps[0] - gyroBias.x, gyro_dps[1] - gyroBias.y, gyro_dps[2] - gyroBias.z};
  for (int i = 0; i < 3; i++) {
    sensorData.gyro.axis[i] = lpf2pApply(&gyroLpf[i], g[i]);
    sensorData.acc.axis[i] = lpf2pApply(&accLpf[i], acc_g[i]);
  }
  measurement_t m;
  m.type = MeasurementTypeGyroscope;
  m.data.gyroscope.gyro = sensorData.gyro;
  estimatorEnqueue(&m);
  m.type = MeasurementTypeAcceleration;
  m.data.acceleration.acc = sensorData.acc;
  estimatorEnqueue(&m);
  xQueueOverwrite(accelerometerDataQueue, &sensorData.acc);
  xQueueOverwrite(gyroDataQueue, &sensorData.gyro);
  xSemaphoreGive(dataReady); /* the stabilizer's sensorsWaitDataReady() */
}

/* the sensors task only waits for the system to start, as the driver's does before its first sample */
STATIC_MEM_TASK_ALLOC(sensorsTask, SENSORS_TASK_STACKSIZE);
static void sensorsTask(void *param) {
  systemWaitStart();
  systemStarted = true;
  vTaskDelete(NULL);
}

void sensorsInit(void) {
  if (isInit) return;
  for (int i = 0; i < 3; i++) {
    lpf2pInit(&gyroLpf[i], IMU_RATE_HZ, GYRO_LPF_CUTOFF_HZ);
    lpf2pInit(&accLpf[i], IMU_RATE_HZ, ACCEL_LPF_CUTOFF_HZ);
  }
  accelerometerDataQueue = STATIC_MEM_QUEUE_CREATE(accelerometerDataQueue);
  gyroDataQueue = STATIC_MEM_QUEUE_CREATE(gyroDataQueue);
  dataReady = xSemaphoreCreateBinaryStatic(&dataReadyBuffer);
  STATIC_MEM_TASK_CREATE(sensorsTask, sensorsTask, SENSORS_TASK_NAME, NULL, SENSORS_TASK_PRI);
  isInit = true;
}

bool sensorsTest(void) { return isInit; }
bool sensorsAreCalibrated(void) { return calibrated; }
bool sensorsManufacturingTest(void) { return true; }

void sensorsAcquire(sensorData_t *sensors) {
  sensors->gyro = sensorData.gyro;
  sensors->acc = sensorData.acc;
  sensors->interruptTimestamp = sensorData.interruptTimestamp;
}

void sensorsWaitDataReady(void) { xSemaphoreTake(dataReady, portMAX_DELAY); }
bool sensorsReadGyro(Axis3f *gyro) { return pdTRUE == xQueueReceive(gyroDataQueue, gyro, 0); }
bool sensorsReadAcc(Axis3f *acc) { return pdTRUE == xQueueReceive(accelerometerDataQueue, acc, 0); }
bool sensorsReadMag(Axis3f *mag) { return false; }
bool sensorsReadBaro(baro_t *baro) { return false; }
void sensorsSuspend(void) {}
void sensorsResume(void) {}
bool isSensorsSuspended(void) { return false; }
/* the propeller test (health.c) listens to the motors' vibration: the driver opens its accelerometer filter to
 * 500 Hz for it and back to 30 Hz for flight (sensors_bmi088_bmp3xx.c; the chip's own bandwidth, 280 / 145 Hz,
 * is not modelled) */
void sensorsSetAccMode(accModes accMode) {
  for (int i = 0; i < 3; i++)
    lpf2pInit(&accLpf[i], IMU_RATE_HZ, accMode == ACC_MODE_PROPTEST ? PROPTEST_ACCEL_LPF_CUTOFF_HZ : ACCEL_LPF_CUTOFF_HZ);
}

PARAM_GROUP_START(imu_sensors)
PARAM_ADD(PARAM_UINT8 | PARAM_RONLY, BMP3XX, &barometerPresent)
PARAM_GROUP_STOP(imu_sensors)
