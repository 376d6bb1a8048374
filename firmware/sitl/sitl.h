/*
 * sitl.h: the hardware layer of the firmware in the loop, between its parts.
 * Nothing of the firmware includes this; the firmware sees only its own
 * driver and HAL interfaces, which these files implement.
 */
#ifndef SITL_H
#define SITL_H

#include <stdbool.h>
#include <stdint.h>

#include "crtp.h"

/* sitl_loop.c: the lockstep with the bridge */
void sitlLoopInit(int fd);
uint64_t sitlLocalUs(void);                   /* the module's clock now (us) */
float sitlBatteryVoltage(void);               /* V, as the bridge reports it */
bool sitlRadioSend(const CRTPPacket *p);      /* false while the downlink takes nothing */
void sitlWaitForInterrupt(void);              /* what the idle task's wfi does */

/* sitl_sensors.c: the IMU's data-ready interrupt */
void sitlImuSample(const float gyro_dps[3], const float acc_g[3]);

/* sitl_radio.c: a packet from the radio */
void sitlRadioReceive(const uint8_t *crtp, uint8_t len);

/* sitl_cpu.c: the MCU */
void sitlCpuInit(int module);
void sitlCpuReset(const char *why) __attribute__((noreturn));
void sitlRaiseTick(void); /* the SysTick interrupt: the POSIX port's tick handler */

#endif /* SITL_H */
