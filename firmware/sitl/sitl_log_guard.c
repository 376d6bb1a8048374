/*
 * sitl_log_guard.c: a stale log-block run the board survives and a PC does not.
 *
 * Firmware 2a18fc29, log.c: when the link drops, logRunBlock() calls
 * logReset(), which deletes every block and frees its ops (variable = NULL),
 * then crtpReset(). A run of another block that its timer had already put on
 * the worker queue still holds that block, whose ops list was never cleared,
 * and logRunBlock() then copies each variable from NULL. On the STM32 address
 * 0 is the flash's alias: the read returns the vector table, the link is still
 * down, so nothing is sent. On Linux it is SIGSEGV: a module died a second or
 * two after cflib disconnected (seen with a cflib script, 2 of 3 cycles).
 *
 * The hardware layer cannot map page 0 without privileges
 * (vm.mmap_min_addr), so the link step wraps the two calls log.c makes into
 * other files: every log run it queues carries the count of log resets at
 * that moment, and a run queued before a reset is dropped, the outcome the
 * board has. crtpReset() is called only by log.c, right after logReset().
 * Nothing else of the firmware changes.
 */
#include <errno.h>

#include "FreeRTOS.h"
#include "task.h"

#include "crtp.h"
#include "worker.h"

#define PENDING_LOG_RUNS 16 /* more than the worker queue holds (WORKER_QUEUE_LENGTH 5) */

void logRunBlock(void *arg);
int __real_workerSchedule(void (*function)(void *), void *arg);
int __real_crtpReset(void);

static uint32_t logResets;
static uint32_t pending[PENDING_LOG_RUNS]; /* the reset count at each queued run, oldest first */
static uint8_t pendingFirst, pendingCount;

static void runLogBlockUnlessReset(void *arg) {
  taskENTER_CRITICAL();
  uint32_t queuedAt = pending[pendingFirst];
  pendingFirst = (uint8_t)((pendingFirst + 1) % PENDING_LOG_RUNS);
  pendingCount--;
  bool stale = queuedAt != logResets;
  taskEXIT_CRITICAL();
  if (!stale) logRunBlock(arg);
}

int __wrap_workerSchedule(void (*function)(void *), void *arg) {
  if (function != logRunBlock) return __real_workerSchedule(function, arg);
  int result = ENOMEM; /* as a full worker queue: log.c drops that sample */
  taskENTER_CRITICAL();
  if (pendingCount < PENDING_LOG_RUNS) {
    result = __real_workerSchedule(runLogBlockUnlessReset, arg);
    if (result == 0) {
      pending[(pendingFirst + pendingCount) % PENDING_LOG_RUNS] = logResets;
      pendingCount++;
    }
  }
  taskEXIT_CRITICAL();
  return result;
}

int __wrap_crtpReset(void) {
  taskENTER_CRITICAL();
  logResets++;
  taskEXIT_CRITICAL();
  return __real_crtpReset();
}
