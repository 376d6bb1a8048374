/*
 * libFuzzer target: the module runtime's packet handler and control step.
 *
 * An input is a sequence of records [len u8][len bytes: one packet][steps u8]:
 * each packet is handed to a fresh module at an advancing local clock, then
 * the module runs `steps` control steps (at 500 Hz) and its replies are
 * drained. Seeds (make_seeds.py) carry valid configuration and program uploads,
 * sync traffic and commands, so mutations reach every mode.
 */
#include <stddef.h>
#include <stdint.h>
#include <string.h>

#include "hmq_module.h"

static struct hmq_module module;

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size) {
  hmq_module_init(&module);
  uint64_t local = 1000000;
  size_t i = 0;
  uint8_t out[HMQ_PROTO_MTU];
  float forces[HMQ_ROTORS_PER_MODULE];
  struct hmq_vec gyro = {0.0f, 0.0f, 0.0f}, acc = {0.0f, 0.0f, 9.81f};
  while (i < size) {
    size_t len = data[i++];
    if (len > size - i) len = size - i;
    hmq_module_receive(&module, data + i, len, local);
    i += len;
    unsigned steps = i < size ? data[i++] : 1;
    for (unsigned k = 0; k < steps; k++) {
      local += 2000;
      hmq_module_step(&module, local, gyro, acc, forces);
      for (int j = 0; j < HMQ_ROTORS_PER_MODULE; j++)
        if (!(forces[j] >= 0.0f && forces[j] <= 1.0f)) __builtin_trap(); /* outputs stay normalised */
    }
    while (hmq_module_pop_tx(&module, out) > 0) {
    }
    local += 500;
  }
  return 0;
}
