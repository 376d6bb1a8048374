/*
 * hmq_abi.h: what a foreign-function binding (the Python ctypes layer) needs
 * to check that its struct layouts match this build of the core.
 */
#ifndef HMQ_ABI_H
#define HMQ_ABI_H

#include <stddef.h>

#define HMQ_ABI_VERSION 2

enum hmq_abi_struct {
  HMQ_ABI_STRUCTURE_SPEC = 0,
  HMQ_ABI_CONFIG = 1,
  HMQ_ABI_GAINS = 2,
  HMQ_ABI_STATE = 3,
  HMQ_ABI_REFERENCE = 4,
  HMQ_ABI_CONTROL_OUT = 5,
  HMQ_ABI_TRAJ = 6,
  HMQ_ABI_BALANCE = 7,
  HMQ_ABI_MODULE_SPEC = 8,
  HMQ_ABI_SVD = 9,
  HMQ_ABI_MODULE = 10,
  HMQ_ABI_MODULE_STATUS = 11,
  HMQ_ABI_LIMITS = 12,
  HMQ_ABI_PROGRAM = 13,
  HMQ_ABI_CLOCK = 14,
  HMQ_ABI_ALLOC_WORK = 15,
  HMQ_ABI_HOVER = 16,
};

int hmq_abi_version(void);
/* sizeof the given struct, 0 for an unknown one */
size_t hmq_abi_sizeof(int which);

#endif /* HMQ_ABI_H */
