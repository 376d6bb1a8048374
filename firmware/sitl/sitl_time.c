/*
 * sitl_time.c: the microsecond timer (usec_time.h). On the board TIM7 counts
 * the MCU crystal's microseconds; here it is the module's clock as the bridge
 * gives it with every message (its crystal's drift and boot offset applied),
 * constant between two messages: the firmware's CPU takes no time.
 */
#include "usec_time.h"

#include "sitl.h"

void usecTimerInit(void) {}
void usecTimerReset(void) {}
uint64_t usecTimestamp(void) { return sitlLocalUs(); }
