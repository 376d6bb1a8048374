/*
 * sitl_loop.c: the lockstep between one firmware process and the bridge.
 *
 * The bridge owns time (sitl_wire.h). The firmware runs until every task has
 * stopped: then its idle task reaches the firmware's own idle hook, whose
 * `wfi` lands here. Here the answer to the last message goes out (the CRTP
 * packets sent meanwhile, then DONE with the motors' ratios) and the next
 * message is read:
 *   TICK   the SysTick: the port's tick handler runs on this thread (what
 *          its SIGALRM would run), then the IMU's data-ready interrupt; the
 *          tasks they wake run before this returns
 *   RADIO  a CRTP packet from the radio, into the link's queue
 *   LINK   the radio's downlink opens or closes
 * Every task switch happens inside FreeRTOS's own calls on the tasks' own
 * threads, so nothing here races the scheduler. The bridge closing its end is
 * the power going off: the process exits.
 */
#define _GNU_SOURCE
#include <errno.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <unistd.h>

#include "FreeRTOS.h"
#include "task.h"

#include "log.h"
#include "motors.h"

#include "sitl.h"
#include "sitl_wire.h"

#define OUTBOX 64 /* CRTP packets the radio holds for the downlink between two answers */

static int sock = -1;
static uint64_t localUs;
static float vbat = 8.4f;
static bool downlinkOk = true;
static bool owesAnswer;
static struct sitl_tx outbox[OUTBOX];
static int outboxCount;

/* the app's log variables the bridge's log and status line show, found once the log subsystem is up */
static logVarId_t idMode, idRefX, idRefY, idRefZ, idTimeMs, idInfo;
static bool idsFound;

void sitlLoopInit(int fd) { sock = fd; }

uint64_t sitlLocalUs(void) { return localUs; }

float sitlBatteryVoltage(void) { return vbat; }

bool sitlRadioSend(const CRTPPacket *p) {
  if (!downlinkOk || outboxCount == OUTBOX || p->size > CRTP_MAX_DATA_SIZE) return false;
  struct sitl_tx *t = &outbox[outboxCount++];
  t->type = SITL_TX;
  t->len = (uint8_t)(p->size + 1);
  memcpy(t->crtp, &p->header, (size_t)p->size + 1);
  return true;
}

static void sendOrDie(const void *msg, size_t len) {
  while (send(sock, msg, len, MSG_NOSIGNAL) < 0) {
    if (errno == EINTR) continue;
    exit(0); /* the bridge is gone: power off */
  }
}

static void findAppVariables(void) {
  if (idsFound || !logTest()) return;
  idMode = logGetVarId("hmq", "mode");
  idRefX = logGetVarId("hmqRef", "x");
  idRefY = logGetVarId("hmqRef", "y");
  idRefZ = logGetVarId("hmqRef", "z");
  idTimeMs = logGetVarId("hmq", "t_ms");
  idInfo = logGetVarId("supervisor", "info");
  idsFound = true;
}

static void answer(void) {
  for (int k = 0; k < outboxCount; k++) sendOrDie(&outbox[k], 2u + outbox[k].len);
  outboxCount = 0;
  struct sitl_done d;
  memset(&d, 0, sizeof(d));
  d.type = SITL_DONE;
  d.local_us = localUs;
  for (int i = 0; i < 4; i++) d.motor_ratio[i] = motorsGetRatio((uint32_t)i);
  findAppVariables();
  d.app_mode = 0xFF;
  if (idsFound && logVarIdIsValid(idMode)) {
    d.app_mode = (uint8_t)logGetUint(idMode);
    d.app_ref_pos[0] = logGetFloat(idRefX);
    d.app_ref_pos[1] = logGetFloat(idRefY);
    d.app_ref_pos[2] = logGetFloat(idRefZ);
    d.app_t_ms = logGetUint(idTimeMs);
  }
  if (idsFound && logVarIdIsValid(idInfo)) {
    unsigned int info = logGetUint(idInfo);
    d.supervisor_info_lo = (uint8_t)(info & 0xFF);
    d.supervisor_info_hi = (uint8_t)(info >> 8);
  }
  sendOrDie(&d, sizeof(d));
}

void sitlWaitForInterrupt(void) {
  if (owesAnswer) {
    answer();
    owesAnswer = false;
  }
  union {
    uint8_t type;
    struct sitl_tick tick;
    struct sitl_radio radio;
    struct sitl_link link;
    uint8_t raw[64];
  } m;
  ssize_t n;
  while ((n = recv(sock, &m, sizeof(m), 0)) < 0) {
    if (errno != EINTR) {
      perror("hmodquad-sitl: the bridge's socket");
      exit(1);
    }
  }
  if (n == 0) exit(0); /* the bridge closed its end: power off */
  owesAnswer = true;
  switch (m.type) {
    case SITL_TICK: {
      if ((size_t)n != sizeof(m.tick)) break;
      localUs = m.tick.local_us;
      vbat = m.tick.vbat_v;
      float gyro[3], acc[3];
      memcpy(gyro, m.tick.gyro_dps, sizeof(gyro));
      memcpy(acc, m.tick.acc_g, sizeof(acc));
      sitlRaiseTick(); /* the SysTick: FreeRTOS's tick handler, then whatever it wakes */
      sitlImuSample(gyro, acc);
      return;
    }
    case SITL_RADIO: {
      if ((size_t)n != sizeof(m.radio) || m.radio.len == 0 || m.radio.len > SITL_CRTP_MAX) break;
      localUs = m.radio.local_us;
      uint8_t crtp[SITL_CRTP_MAX];
      memcpy(crtp, m.radio.crtp, sizeof(crtp));
      sitlRadioReceive(crtp, m.radio.len);
      return;
    }
    case SITL_LINK:
      if ((size_t)n != sizeof(m.link)) break;
      downlinkOk = m.link.downlink_ok != 0;
      return;
    default:
      break;
  }
  fprintf(stderr, "hmodquad-sitl: a malformed message from the bridge (type 0x%02x, %zd bytes)\n", m.type, n);
  exit(2);
}
