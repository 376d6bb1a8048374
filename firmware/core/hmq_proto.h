/*
 * hmq_proto.h: the host <-> module wire protocol (see firmware/PROTOCOL.md).
 *
 * Every packet fits the Crazyflie app channel's 30-byte MTU, is little-endian,
 * and starts with [version, type]. One message per packet. Uploads (the
 * structure configuration, the trajectory program) are chunked with sequence
 * numbers and checked with a CRC-32 over the whole upload.
 *
 * This header is the definition; hmodquad/protocol.py is its Python twin and
 * the tests hold the two byte for byte.
 */
#ifndef HMQ_PROTO_H
#define HMQ_PROTO_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>
#include <string.h>

#include "hmq_math.h"

#define HMQ_PROTO_VERSION 1
#define HMQ_PROTO_MTU 30
#define HMQ_PROTO_HEADER 2
#define HMQ_CHUNK_DATA 25 /* bytes of upload data per chunk: 30 - header - kind - seq */

/* host -> module */
enum hmq_msg_host {
  HMQ_MSG_STATUS_REQUEST = 0x01, /* [] */
  HMQ_MSG_UPLOAD_BEGIN = 0x10,   /* kind u8, total_len u16, crc32 u32 */
  HMQ_MSG_UPLOAD_CHUNK = 0x11,   /* kind u8, seq u16, data[1..25] */
  HMQ_MSG_UPLOAD_COMMIT = 0x12,  /* kind u8 */
  HMQ_MSG_SYNC_BEACON = 0x20,    /* seq u16, host_us u64, flags u8 (no reply) */
  HMQ_MSG_SYNC_REQUEST = 0x21,   /* seq u16, host_us u64 */
  HMQ_MSG_SYNC_RTT = 0x22,       /* seq u16, rtt_us u32 (no reply) */
  HMQ_MSG_MOCAP = 0x30,          /* t_us u32, x y z i16 mm, quat u32 smallest three (no reply) */
  HMQ_MSG_ARM = 0x40,            /* [] */
  HMQ_MSG_START = 0x41,          /* start_us u64 (structure time) */
  HMQ_MSG_LAND = 0x42,           /* [] */
  HMQ_MSG_DISARM = 0x43,         /* [] */
  HMQ_MSG_EMERGENCY = 0x44,      /* [] */
  HMQ_MSG_ROTOR_FAILED = 0x50,   /* mask u32: bit 4 i + j, rotors the allocation leaves out (issue 13) */
  HMQ_MSG_MOCAP_BEACON = 0x60,   /* SYNC_BEACON's fields, then MOCAP's: seq u16, host_us u64, flags u8, t_us u32,
                                    x y z i16 mm, quat u32 (no reply; issue 14) */
};

/* module -> host */
enum hmq_msg_module {
  HMQ_MSG_ACK = 0x80,           /* for_type u8, code i8, mode u8 */
  HMQ_MSG_CHUNK_ACK = 0x81,     /* kind u8, seq u16, code i8 */
  HMQ_MSG_COMMIT_RESULT = 0x82, /* kind u8, code i8, rank u8, dof u8, module u8, digest u32 */
  HMQ_MSG_SYNC_REPLY = 0x83,    /* seq u16, host_us_lo u32, local_rx_us u64, turnaround_us u16, struct_rx_us u64 */
  HMQ_MSG_STATUS = 0x84,        /* see struct hmq_status_msg */
  HMQ_MSG_ROTOR_REPORT = 0x88,  /* module u8, rotors u8 (bit j: own M(j+1) found stopped), effectiveness u8 x 4 (%), t_ms u32 */
};

enum hmq_upload_kind { HMQ_UPLOAD_CONFIG = 1, HMQ_UPLOAD_PROGRAM = 2 };

/* SYNC_BEACON flags */
#define HMQ_BEACON_BROADCAST 1u /* sent to every module at once */

/* STATUS: 30 bytes; flags (byte 4) and the safety reason (byte 24, i8 hmq_error); 25..29 reserved */
#define HMQ_STATUS_BYTES 30
#define HMQ_STATUS_CONFIGURED 1u
#define HMQ_STATUS_PROGRAM 2u
#define HMQ_STATUS_SYNCED 4u
#define HMQ_STATUS_MOCAP_FRESH 8u
#define HMQ_STATUS_STARTED 16u
#define HMQ_STATUS_MOTORS_ALLOWED 32u

/* ---- little-endian fields ---- */

static inline void hmq_put_u16(uint8_t *p, uint16_t v) {
  p[0] = (uint8_t)v;
  p[1] = (uint8_t)(v >> 8);
}
static inline void hmq_put_u32(uint8_t *p, uint32_t v) {
  for (int i = 0; i < 4; i++) p[i] = (uint8_t)(v >> (8 * i));
}
static inline void hmq_put_u64(uint8_t *p, uint64_t v) {
  for (int i = 0; i < 8; i++) p[i] = (uint8_t)(v >> (8 * i));
}
static inline uint16_t hmq_get_u16(const uint8_t *p) { return (uint16_t)(p[0] | (p[1] << 8)); }
static inline uint32_t hmq_get_u32(const uint8_t *p) {
  uint32_t v = 0;
  for (int i = 3; i >= 0; i--) v = (v << 8) | p[i];
  return v;
}
static inline uint64_t hmq_get_u64(const uint8_t *p) {
  uint64_t v = 0;
  for (int i = 7; i >= 0; i--) v = (v << 8) | p[i];
  return v;
}
static inline void hmq_put_f32(uint8_t *p, float f) {
  uint32_t v;
  memcpy(&v, &f, 4);
  hmq_put_u32(p, v);
}
static inline float hmq_get_f32(const uint8_t *p) {
  uint32_t v = hmq_get_u32(p);
  float f;
  memcpy(&f, &v, 4);
  return f;
}

/* CRC-32 (IEEE 802.3, reflected, as zlib's crc32), continued from crc (start with 0) */
uint32_t hmq_crc32(uint32_t crc, const uint8_t *data, size_t len);

/*
 * "Smallest three" quaternion in 32 bits: 2 bits index of the largest
 * component (dropped, made positive), then the other three in order, each
 * 10 bits signed over [-1/sqrt(2), 1/sqrt(2)]. Rotation error below 0.3 deg
 * (tested), about 0.1 deg typical.
 */
uint32_t hmq_quat_pack(struct hmq_quat q);
struct hmq_quat hmq_quat_unpack(uint32_t packed);

#endif /* HMQ_PROTO_H */
