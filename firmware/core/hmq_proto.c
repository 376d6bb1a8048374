#include "hmq_proto.h"

uint32_t hmq_crc32(uint32_t crc, const uint8_t *data, size_t len) {
  /* bitwise: no 1 KB table in flash for a few hundred bytes per upload */
  crc = ~crc;
  for (size_t i = 0; i < len; i++) {
    crc ^= data[i];
    for (int k = 0; k < 8; k++) crc = (crc >> 1) ^ (0xEDB88320u & (0u - (crc & 1u)));
  }
  return ~crc;
}

#define HMQ_Q_SCALE 511.0f /* 10-bit signed magnitude range */
#define HMQ_SQRT1_2 0.70710678118654752f

uint32_t hmq_quat_pack(struct hmq_quat q) {
  q = hmq_qnormalize(q);
  float c[4] = {q.w, q.x, q.y, q.z};
  int largest = 0;
  for (int i = 1; i < 4; i++)
    if (fabsf(c[i]) > fabsf(c[largest])) largest = i;
  float sign = c[largest] < 0.0f ? -1.0f : 1.0f; /* q and -q are the same rotation */
  uint32_t packed = (uint32_t)largest;
  for (int i = 0; i < 4; i++) {
    if (i == largest) continue;
    float v = hmq_clampf(sign * c[i] / HMQ_SQRT1_2, -1.0f, 1.0f);
    int32_t n = (int32_t)lroundf(v * HMQ_Q_SCALE);
    packed = (packed << 10) | ((uint32_t)n & 0x3FFu);
  }
  return packed;
}

struct hmq_quat hmq_quat_unpack(uint32_t packed) {
  int largest = (int)(packed >> 30);
  float c[4];
  float sum = 0.0f;
  int shift = 20;
  for (int i = 0; i < 4; i++) {
    if (i == largest) continue;
    int32_t n = (int32_t)((packed >> shift) & 0x3FFu);
    if (n >= 512) n -= 1024; /* sign-extend 10 bits */
    c[i] = (float)n / HMQ_Q_SCALE * HMQ_SQRT1_2;
    sum += c[i] * c[i];
    shift -= 10;
  }
  c[largest] = sqrtf(fmaxf(0.0f, 1.0f - sum));
  return hmq_qnormalize(hmq_mkquat(c[0], c[1], c[2], c[3]));
}
