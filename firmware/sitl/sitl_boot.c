/*
 * sitl_boot.c: power-on. The firmware's own main() (src/init/main.c) runs the
 * board; before it, the hardware comes up: the command line says which socket
 * is the bridge and which module this is. The process dies with the bridge
 * (PR_SET_PDEATHSIG), as a board does when its battery is pulled.
 *
 *   hmodquad-sitl --fd N --module I [--parent PID] [--cpu C]
 *
 * --cpu keeps every thread of the process on one CPU: the POSIX port hands
 * the CPU from task to task through a condition variable per thread, several
 * times per tick, and a handoff on the same CPU costs less (measured: about
 * 15 % more ticks per second for rect6's four modules on two cores).
 */
#define _GNU_SOURCE
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sched.h>
#include <sys/prctl.h>
#include <unistd.h>

#include "sitl.h"

static void usage(const char *why) {
  fprintf(stderr, "hmodquad-sitl: %s\nusage: hmodquad-sitl --fd N --module I [--parent PID]\n"
                  "(started by `hmodquad bridge STRUCTURE --firmware hmodquad-sitl`, one per module)\n", why);
  exit(2);
}

static long number(const char *flag, const char *text, long lo, long hi) {
  char *end;
  long v = strtol(text, &end, 10);
  if (*text == '\0' || *end != '\0' || v < lo || v > hi) {
    fprintf(stderr, "hmodquad-sitl: %s %s: not a number in %ld..%ld\n", flag, text, lo, hi);
    exit(2);
  }
  return v;
}

__attribute__((constructor)) static void powerOn(int argc, char **argv) {
  long fd = -1, module = -1, parent = -1, cpu = -1;
  for (int i = 1; i < argc; i++) {
    if (i + 1 >= argc) usage("every option takes a value");
    if (strcmp(argv[i], "--fd") == 0) fd = number("--fd", argv[++i], 0, 1 << 20);
    else if (strcmp(argv[i], "--module") == 0) module = number("--module", argv[++i], 0, 255);
    else if (strcmp(argv[i], "--parent") == 0) parent = number("--parent", argv[++i], 1, 1 << 30);
    else if (strcmp(argv[i], "--cpu") == 0) cpu = number("--cpu", argv[++i], 0, CPU_SETSIZE - 1);
    else usage("unknown option");
  }
  if (fd < 0 || module < 0) usage("--fd and --module are needed");
  prctl(PR_SET_PDEATHSIG, SIGKILL);
  if (parent > 0 && getppid() != parent) exit(0); /* the bridge died before we got here */
  setvbuf(stderr, NULL, _IOLBF, 0);
  if (cpu >= 0) {
    cpu_set_t set;
    CPU_ZERO(&set);
    CPU_SET((int)cpu, &set);
    if (sched_setaffinity(0, sizeof(set), &set) != 0) perror("hmodquad-sitl: --cpu (running on any CPU instead)");
  }
  sitlCpuInit((int)module);
  sitlLoopInit((int)fd);
}
