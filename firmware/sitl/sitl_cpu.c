/*
 * sitl_cpu.c: the STM32F405 as far as the firmware touches it directly.
 *
 * - System memory: the firmware reads its unique ID (0x1FFF7A10), flash size
 *   (0x1FFF7A22) and device type string (OTP, 0x1FFF7800) at fixed
 *   addresses; that page is mapped there, the ID carrying the module's index,
 *   the OTP "0;CB10" (a Crazyflie Bolt 1.0, the paper's modules' board).
 * - The ITM's stimulus ports (0xE0000000): the firmware's FreeRTOS trace
 *   hooks write a word there at every task switch, tick and queue event
 *   (src/config/trace.h); a page nobody reads, as a board with no debugger.
 * - The system control block and core debug registers (the firmware asks
 *   whether it runs in an interrupt and whether a debugger is attached: no).
 * - A reset (NVIC_SystemReset after an assert): the process ends, saying why.
 * - The SysTick and the interrupt mask: the POSIX port asks setitimer() for a
 *   wall-clock timer and sigaction() to run its tick handler on SIGALRM; it
 *   gets no timer, and the lockstep calls that handler at each TICK
 *   (sitl_loop.c). Interrupts are only ever raised there, by the idle task
 *   between two of its own calls, so the port's critical sections need not
 *   mask signals (pthread_sigmask, a system call at every queue operation,
 *   becomes a no-op; measured: 270 -> 95 us of CPU per tick of an idle module).
 * - Task stacks: the port runs each task on a thread whose stack is the
 *   task's FreeRTOS stack; the board's word counts are too small for x86-64,
 *   so each thread gets its own from a static pool.
 */
#define _GNU_SOURCE
#include <pthread.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>
#include <sys/time.h>
#include <unistd.h>

#include "stm32f4xx.h"

#include "sitl.h"

#define SYSTEM_MEMORY_PAGE 0x1FFF7000UL
#define ITM_PAGE 0xE0000000UL
#define OTP_BLOCK0 0x1FFF7800UL
#define UNIQUE_ID 0x1FFF7A10UL
#define FLASH_SIZE_KB 0x1FFF7A22UL
#define DEVICE_TYPE "0;CB10" /* platform_stm32f4.c reads this; platform_bolt.c knows CB10 */

#define TASK_STACK_BYTES (256u * 1024u)
#define TASK_STACKS 64

SCB_Type sitlScb;
CoreDebug_Type sitlCoreDebug;

/* the initial values of .data, where the board's flash keeps them (sitl.ld: _sidata) */
extern char _sdata, _edata;
char sitlInitialData[512 * 1024];
__attribute__((constructor(101))) static void keepInitialData(void) {
  size_t n = (size_t)(&_edata - &_sdata);
  if (n > sizeof(sitlInitialData)) sitlCpuReset("the firmware's .data is larger than the copy of its initial values");
  memcpy(sitlInitialData, &_sdata, n);
}

static void mapPage(unsigned long address, const char *what) {
  void *page = mmap((void *)address, 4096, PROT_READ | PROT_WRITE, MAP_PRIVATE | MAP_ANONYMOUS | MAP_FIXED_NOREPLACE, -1, 0);
  if (page != (void *)address) {
    fprintf(stderr, "hmodquad-sitl: cannot map %s at 0x%08lx: ", what, address);
    perror("");
    exit(1);
  }
}

void sitlCpuInit(int module) {
  mapPage(SYSTEM_MEMORY_PAGE, "the MCU's system memory");
  mapPage(ITM_PAGE, "the ITM's stimulus ports");
  memcpy((void *)OTP_BLOCK0, DEVICE_TYPE, sizeof(DEVICE_TYPE));
  const uint32_t id[3] = {0x484D5100u | (uint32_t)(module & 0xFF), 0x5349544Cu /* "SITL" */, 0x00000001u};
  memcpy((void *)UNIQUE_ID, id, sizeof(id));
  const uint16_t flashKb = 1024;
  memcpy((void *)FLASH_SIZE_KB, &flashKb, sizeof(flashKb));
}

void sitlCpuReset(const char *why) {
  fprintf(stderr, "hmodquad-sitl: the MCU resets: %s\n", why);
  fflush(stderr);
  _exit(3);
}

void NVIC_SystemReset(void) { sitlCpuReset("NVIC_SystemReset (after an assert, see the console)"); }

/* ---- the POSIX port's calls into libc that the hardware layer answers (see the Makefile's PORT_CFLAGS) ---- */

int sitl_setitimer(int which, const struct itimerval *value, struct itimerval *old) {
  (void)which;
  (void)value;
  if (old) memset(old, 0, sizeof(*old));
  return 0; /* no wall-clock timer: the bridge's TICK is the SysTick */
}

static void (*tickHandler)(int);

void sitlRaiseTick(void) {
  if (tickHandler == NULL) sitlCpuReset("the POSIX port set no tick handler");
  tickHandler(SIGALRM);
}

int sitl_sigaction(int signum, const struct sigaction *act, struct sigaction *old) {
  if (old) memset(old, 0, sizeof(*old));
  if (signum == SIGALRM && act && act->sa_handler != SIG_IGN && act->sa_handler != SIG_DFL) tickHandler = act->sa_handler;
  return 0; /* SIGALRM is never raised: the lockstep calls the handler; SIG_RESUME ends the scheduler, never done */
}

int sitl_pthread_sigmask(int how, const sigset_t *set, sigset_t *old) {
  if (old) sigemptyset(old);
  return 0;
}

int sitl_getitimer(int which, struct itimerval *value) {
  (void)which;
  memset(value, 0, sizeof(*value));
  return 0;
}

int sitl_pthread_attr_setstack(pthread_attr_t *attr, void *stack, size_t size) {
  static uint8_t pool[TASK_STACKS][TASK_STACK_BYTES] __attribute__((aligned(64)));
  static int used;
  (void)stack;
  (void)size;
  if (used == TASK_STACKS) sitlCpuReset("more tasks than the hardware layer's stack pool holds");
  return pthread_attr_setstack(attr, pool[used++], TASK_STACK_BYTES);
}
