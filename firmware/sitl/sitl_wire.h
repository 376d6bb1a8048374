/*
 * sitl_wire.h: the messages between `hmodquad bridge --firmware` and one
 * firmware process, over a SOCK_SEQPACKET socket (one message per packet,
 * little-endian, packed). Shared by the firmware's hardware layer
 * (firmware/sitl) and the bridge's lockstep (sim/csrc/hmq_sitl.c).
 *
 * The bridge owns time. Each message it sends happens at the module's local
 * time `local_us` (the module's crystal: boot offset and drift applied), and
 * the firmware answers it with DONE once every task has run to a stop (its
 * idle task reached `wfi`): the firmware's CPU is infinitely fast in simulated
 * time, so an answer always belongs to the instant asked about.
 *
 *   bridge -> firmware  TICK    a 1 ms FreeRTOS tick, then an IMU sample
 *                      RADIO   one CRTP packet arriving from the radio
 *                      LINK    the radio's downlink accepts packets or not
 *   firmware -> bridge  TX      one CRTP packet for the radio (before DONE)
 *                      DONE    what the motors get now, and what the app logs
 */
#ifndef SITL_WIRE_H
#define SITL_WIRE_H

#include <stdint.h>

#define SITL_WIRE_VERSION 1
#define SITL_CRTP_MAX 31 /* header byte + 30 data bytes: one UDP datagram of cflib's udp driver */

enum sitl_msg_type {
  SITL_TICK = 0x01,
  SITL_RADIO = 0x02,
  SITL_LINK = 0x03,
  SITL_TX = 0x81,
  SITL_DONE = 0x82,
};

struct __attribute__((packed)) sitl_tick {
  uint8_t type;
  uint64_t local_us;
  float gyro_dps[3]; /* body frame (x forward, y left, z up), deg/s, as the IMU driver delivers */
  float acc_g[3];    /* specific force, body frame, g */
  float vbat_v;      /* the battery's voltage at the board */
};

struct __attribute__((packed)) sitl_radio {
  uint8_t type;
  uint64_t local_us;
  uint8_t len;
  uint8_t crtp[SITL_CRTP_MAX];
};

struct __attribute__((packed)) sitl_link {
  uint8_t type;
  uint8_t downlink_ok; /* 0: the radio takes no packet to send (no acknowledgements to ride on) */
};

struct __attribute__((packed)) sitl_tx {
  uint8_t type;
  uint8_t len;
  uint8_t crtp[SITL_CRTP_MAX];
};

struct __attribute__((packed)) sitl_done {
  uint8_t type;
  uint64_t local_us;
  uint16_t motor_ratio[4]; /* what motorsSetRatio() set, M1..M4 (0..65535) */
  uint8_t app_mode;        /* the app's log variable hmq.mode (0xFF: not found) */
  float app_ref_pos[3];    /* hmqRef.x, y, z (m) */
  uint32_t app_t_ms;       /* hmq.t_ms: the module's structure time */
  uint8_t supervisor_info_lo, supervisor_info_hi; /* supervisor.info */
};

#endif /* SITL_WIRE_H */
