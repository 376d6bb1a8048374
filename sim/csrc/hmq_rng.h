/*
 * hmq_rng.h: the simulator's random numbers: xoshiro256** seeded by
 * splitmix64, uniform in [0, 1) and Box-Muller normals. Host code only.
 */
#ifndef HMQ_RNG_H
#define HMQ_RNG_H

#include <math.h>
#include <stdint.h>

static inline uint64_t hmq_rng_rotl(uint64_t x, int k) { return (x << k) | (x >> (64 - k)); }

static inline uint64_t hmq_rng_next(uint64_t s[4]) {
  uint64_t result = hmq_rng_rotl(s[1] * 5, 7) * 9, t = s[1] << 17;
  s[2] ^= s[0];
  s[3] ^= s[1];
  s[1] ^= s[2];
  s[0] ^= s[3];
  s[2] ^= t;
  s[3] = hmq_rng_rotl(s[3], 45);
  return result;
}

static inline void hmq_rng_seed(uint64_t s[4], uint64_t seed) {
  uint64_t z = seed + 0x9E3779B97F4A7C15ull;
  for (int i = 0; i < 4; i++) { /* splitmix64 */
    z += 0x9E3779B97F4A7C15ull;
    uint64_t x = z;
    x = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9ull;
    x = (x ^ (x >> 27)) * 0x94D049BB133111EBull;
    s[i] = x ^ (x >> 31);
  }
}

static inline double hmq_rng_uniform01(uint64_t s[4]) { return (double)(hmq_rng_next(s) >> 11) * 0x1.0p-53; }

static inline double hmq_rng_gaussian(uint64_t s[4]) {
  double u1 = hmq_rng_uniform01(s), u2 = hmq_rng_uniform01(s);
  return sqrt(-2.0 * log(u1 > 1e-300 ? u1 : 1e-300)) * cos(2.0 * M_PI * u2);
}

#endif /* HMQ_RNG_H */
