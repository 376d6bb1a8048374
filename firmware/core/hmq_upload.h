/*
 * hmq_upload.h: the byte formats of the two uploads (see firmware/PROTOCOL.md)
 * and the configuration digest.
 *
 * Configuration (kind 1):
 *   u8 format (1 or 2), u8 module index, u8 n_modules, then per module:
 *   f32 x, y, yaw; 4 x (f32 roll, pitch); f32 mass, size x, y, z, rotor_offset,
 *   max_thrust M1..M4, km_over_kf; u8 has_inertia; if 1: f32 Ixx Iyy Izz Ixy Ixz Iyz;
 *   format 2 only: u8 has_motor; if 1: f32 idle, then 4 x (f32 c0, c1, c2) (M1..M4).
 *   Format 1 is format 2 with has_motor = 0 everywhere (linear rotors); the host
 *   sends it when no module has a motor model, so older modules still take it.
 * Program (kind 2):
 *   u8 format (1), u8 n_segments, then per segment: f32 duration; u8 kind,
 *   u8 attitude mask; f32 x y z x0 y0 z0 radius period z_min z_max period_z
 *   length width corner ramp yaw yaw_rate pitch roll.
 * Angles in radians, SI units, little-endian IEEE-754 floats.
 */
#ifndef HMQ_UPLOAD_H
#define HMQ_UPLOAD_H

#include <stddef.h>
#include <stdint.h>

#include "hmq_config.h"
#include "hmq_program.h"
#include "hmq_structure.h"

#define HMQ_CONFIG_FORMAT_LINEAR 1 /* configuration without motor models */
#define HMQ_CONFIG_FORMAT 2        /* configuration with a has_motor byte per module */
#define HMQ_PROGRAM_FORMAT 1
#define HMQ_UPLOAD_FORMAT 1        /* format 1 of both uploads (kept for older callers) */
#define HMQ_CONFIG_MODULE_BYTES 85
#define HMQ_CONFIG_INERTIA_BYTES 24
#define HMQ_CONFIG_MOTOR_BYTES 53  /* has_motor, idle, 4 curves */
#define HMQ_PROGRAM_SEGMENT_BYTES 82
#define HMQ_UPLOAD_MAX \
  (3 + HMQ_MAX_MODULES * (HMQ_CONFIG_MODULE_BYTES + HMQ_CONFIG_INERTIA_BYTES + HMQ_CONFIG_MOTOR_BYTES))

#if 2 + HMQ_PROGRAM_MAX * HMQ_PROGRAM_SEGMENT_BYTES > HMQ_UPLOAD_MAX
#error "HMQ_UPLOAD_MAX must hold a full program"
#endif

int hmq_decode_config(const uint8_t *data, size_t len, struct hmq_structure_spec *spec, uint8_t *module_index);
int hmq_decode_program(const uint8_t *data, size_t len, struct hmq_program *program);

/*
 * CRC-32 over what a configuration computed (DOF, ranks, ^S R_F, mass,
 * inertia, A, B^+, and each rotor's motor curve, idle, max and min thrust),
 * each value rounded to 1e-5: equal on every module of a structure that
 * received the same upload.
 */
uint32_t hmq_config_digest(const struct hmq_config *c);

#endif /* HMQ_UPLOAD_H */
