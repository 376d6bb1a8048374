#include "hmq_delivery.h"

void hmq_delivery_pose(struct hmq_delivery *d, uint64_t now_us, uint64_t taken_us) {
  uint64_t age = now_us > taken_us ? now_us - taken_us : 0;
  uint32_t a = age > UINT32_MAX ? UINT32_MAX : (uint32_t)age;
  d->poses++;
  if (a > d->age_max_us) d->age_max_us = a;
}

uint32_t hmq_delivery_take_age_max(struct hmq_delivery *d) {
  uint32_t a = d->age_max_us;
  d->age_max_us = 0;
  return a;
}
