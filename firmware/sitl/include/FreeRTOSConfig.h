/*
 * FreeRTOSConfig.h for the firmware in the loop: the firmware's own
 * configuration (src/config/FreeRTOSConfig.h, found next on the include path),
 * with what the POSIX port needs instead of the Cortex-M4's. Everything a task
 * sees (tick rate, priorities, heap, stack sizes, hooks) stays the firmware's.
 */
#ifndef SITL_FREERTOS_CONFIG_H
#define SITL_FREERTOS_CONFIG_H
#include_next "FreeRTOSConfig.h"

/* the Cortex-M interrupt priorities mean nothing to the POSIX port */
#undef configKERNEL_INTERRUPT_PRIORITY
#undef configMAX_SYSCALL_INTERRUPT_PRIORITY
#undef xPortPendSVHandler
#undef xPortSysTickHandler
#undef vPortSVCHandler
/* run-time statistics: the POSIX port's own counter (portmacro.h), not the board's TIM7 */
#undef portCONFIGURE_TIMER_FOR_RUN_TIME_STATS
#undef portGET_RUN_TIME_COUNTER_VALUE

#endif /* SITL_FREERTOS_CONFIG_H */
