/*
 * hmq_delivery.h: how the host's motion-capture poses reach this module: how
 * many arrived and the oldest one's age on arrival. The STATUS packet carries
 * them (bytes 25..27, firmware/PROTOCOL.md), so the host sees a module whose
 * poses come late, or not at all, while the radio is busy (docs/radio.md).
 */
#ifndef HMQ_DELIVERY_H
#define HMQ_DELIVERY_H

#include <stdint.h>

struct hmq_delivery {
  uint32_t poses;         /* poses received and read (the clock synchronised), since boot */
  uint32_t age_max_us;    /* the oldest on arrival since the last report: structure time minus its stamp */
};

/* a pose arrived at structure time now_us, taken at taken_us (negative ages count as 0) */
void hmq_delivery_pose(struct hmq_delivery *d, uint64_t now_us, uint64_t taken_us);

/* the oldest age since the last call, then forgotten (each STATUS reports its own interval) */
uint32_t hmq_delivery_take_age_max(struct hmq_delivery *d);

#endif /* HMQ_DELIVERY_H */
