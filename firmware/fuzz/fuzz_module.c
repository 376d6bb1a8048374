/*
 * libFuzzer target: the module runtime, driven the way a host, a board and an
 * attacker would, with its invariants checked after every packet and step.
 *
 * An input starts with a byte that picks where it begins: a module just
 * initialised, or one of the snapshots the preludes build (configured and
 * synchronised, armed, flying: fuzz_preludes.inc, written by make_seeds.py with
 * the host's own encoders), so that a short input reaches the deep modes and
 * the fuzzer spends its time there. Then a sequence of operations
 * [op u8][operands]:
 *   0 PACKET  [len u8][len bytes]         one raw packet (anything at all)
 *   1 UPLOAD  [kind u8][len u16][bytes]   a whole upload, CRC fixed by the harness, so
 *                                         mutations reach the decoded configuration and program
 *   2 STEPS   [n u8][gyro 3 x i16][acc 3 x i16]  n % 8 + 1 control steps with those sensors
 *                                         (0.01 rad/s and 0.01 m/s^2 units: up to +-327)
 *   3 JUMP    [delta i32]                 the local clock jumps (backwards too)
 *   4 GAINS   [sizeof(struct hmq_gains) bytes]   raw bits: NaN, huge, negative
 *   5 LIMITS  [sizeof(struct hmq_limits) bytes]
 *   6 MOTORS  [u8]                        the platform allows the motors or not
 *   7 BEACONS [n u8][skew i16][flags u8]  n % 8 + 1 beacons 10 ms apart (and an RTT), host time
 *                                         = local - offset + skew: how a host reaches sync
 *   8 POSE    [x y z i16 mm][quat u32][age u16 (10 us)]  a mocap packet stamped in the
 *                                         module's own structure time minus age
 *   9 START   [delta i32 us]              START at the module's structure time plus delta
 * Operations are short (HMQ_FUZZ_OP_MAX steps or beacons at most) so that one
 * execution is quick; longer runs are sequences of them, and the preludes.
 * Invariants (a trap on violation):
 *   - every output finite and in [0, 1]; zero unless the mode runs the motors;
 *   - FLYING or LANDING only with a synchronised clock and a fresh pose;
 *   - EMERGENCY is left only by an accepted DISARM packet;
 *   - the module's own time never runs backwards; while armed or flying, neither
 *     does structure time;
 *   - gains and limits always within their ranges; the mode and phase valid.
 */
#include <stddef.h>
#include <stdint.h>
#include <string.h>

#include "hmq_control.h"
#include "hmq_error.h"
#include "hmq_module.h"
#include "hmq_module_priv.h"
#include "hmq_modes.h"
#include "hmq_proto.h"

#define CHECK(cond) \
  do {              \
    if (!(cond)) __builtin_trap(); \
  } while (0)

static struct hmq_module module;

struct cursor {
  const uint8_t *p;
  size_t n;
};

static uint8_t u8(struct cursor *c) {
  if (!c->n) return 0;
  c->n--;
  return *c->p++;
}
static uint16_t u16(struct cursor *c) { return (uint16_t)(u8(c) | (u8(c) << 8)); }
static uint32_t u32(struct cursor *c) { return (uint32_t)u16(c) | ((uint32_t)u16(c) << 16); }
static void bytes(struct cursor *c, void *out, size_t len) {
  memset(out, 0, len);
  size_t k = len < c->n ? len : c->n;
  memcpy(out, c->p, k);
  c->p += k;
  c->n -= k;
}

struct harness {
  uint64_t local;         /* the board's clock */
  uint64_t last_mono;
  uint64_t last_structure;
  bool was_busy;
  uint16_t seq;
};

static bool runs_motors(const struct hmq_module *m) {
  return m->mode == HMQ_MODE_FLYING || m->mode == HMQ_MODE_LANDING ||
         (m->mode == HMQ_MODE_FAILSAFE && m->failsafe_phase != HMQ_FAILSAFE_DOWN);
}

#define HMQ_FUZZ_OP_MAX 8u /* make_seeds.py's OP_MAX */

static void check_state(struct harness *h, bool after_step) {
  const struct hmq_module *m = &module;
  CHECK(m->mode <= HMQ_MODE_EMERGENCY);
  CHECK(m->failsafe_phase <= HMQ_FAILSAFE_DOWN);
  CHECK(hmq_gains_validate(&m->gains) == HMQ_OK);
  CHECK(hmq_limits_validate(&m->limits) == HMQ_OK); /* the limits in force are within range */
  CHECK(m->mono_us >= h->last_mono);
  h->last_mono = m->mono_us;
  /* the integrals: finite, and what each adds within its clamp (whatever the gains, inputs and clocks did) */
  CHECK(hmq_visfinite(m->pos_integral) && hmq_visfinite(m->att_integral));
  struct hmq_module_status st;
  hmq_module_get_status(m, &st);
  const float acc[3] = {st.integral_acc.x, st.integral_acc.y, st.integral_acc.z};
  const float alpha[3] = {st.integral_alpha.x, st.integral_alpha.y, st.integral_alpha.z};
  for (int k = 0; k < 3; k++) {
    CHECK(fabsf(acc[k]) <= HMQ_INTEGRAL_MAX_ACCEL);
    CHECK(fabsf(alpha[k]) <= HMQ_ATT_INTEGRAL_MAX_ALPHA);
  }
  if (!after_step) return; /* modes and times are judged where the board reads them: at each step */
  uint64_t now = hmq_structure_now(m);
  if (m->mode == HMQ_MODE_FLYING || m->mode == HMQ_MODE_LANDING) {
    CHECK(hmq_clock_synced(&m->clock));
    CHECK(hmq_mocap_age_us(m, now) <= m->limits.mocap_timeout_us);
    CHECK(hmq_configured(m) && m->has_program);
  }
  bool busy = hmq_mode_busy(m);
  if (busy && h->was_busy) CHECK(now >= h->last_structure);
  h->was_busy = busy;
  h->last_structure = now;
}

static void receive(struct harness *h, const uint8_t *pkt, size_t len) {
  uint8_t before = module.mode;
  int err = hmq_module_receive(&module, pkt, len, h->local);
  if (before == HMQ_MODE_EMERGENCY && module.mode != HMQ_MODE_EMERGENCY)
    CHECK(err == HMQ_OK && len >= 2 && pkt[1] == HMQ_MSG_DISARM);
  check_state(h, false);
  uint8_t out[HMQ_PROTO_MTU];
  while (hmq_module_pop_tx(&module, out) > 0) {
  }
  h->local += 300;
}

static void steps(struct harness *h, unsigned n, struct hmq_vec gyro, struct hmq_vec acc) {
  float f[HMQ_ROTORS_PER_MODULE];
  for (unsigned k = 0; k < n; k++) {
    uint8_t before = module.mode;
    h->local += 2000;
    hmq_module_step(&module, h->local, gyro, acc, f);
    if (before == HMQ_MODE_EMERGENCY) CHECK(module.mode == HMQ_MODE_EMERGENCY);
    for (int j = 0; j < HMQ_ROTORS_PER_MODULE; j++) {
      CHECK(f[j] >= 0.0f && f[j] <= 1.0f);
      if (!runs_motors(&module)) CHECK(f[j] == 0.0f);
    }
    check_state(h, true);
  }
  uint8_t out[HMQ_PROTO_MTU];
  while (hmq_module_pop_tx(&module, out) > 0) {
  }
}

static void upload(struct harness *h, uint8_t kind, const uint8_t *data, size_t len) {
  uint8_t p[HMQ_PROTO_MTU];
  uint32_t crc = hmq_crc32(0, data, len);
  p[0] = HMQ_PROTO_VERSION;
  p[1] = HMQ_MSG_UPLOAD_BEGIN;
  p[2] = kind;
  hmq_put_u16(p + 3, (uint16_t)len);
  hmq_put_u32(p + 5, crc);
  receive(h, p, 9);
  uint16_t seq = 0;
  for (size_t off = 0; off < len; off += HMQ_CHUNK_DATA, seq++) {
    size_t k = len - off < HMQ_CHUNK_DATA ? len - off : HMQ_CHUNK_DATA;
    p[1] = HMQ_MSG_UPLOAD_CHUNK;
    p[2] = kind;
    hmq_put_u16(p + 3, seq);
    memcpy(p + 5, data + off, k);
    receive(h, p, 5 + k);
  }
  p[1] = HMQ_MSG_UPLOAD_COMMIT;
  p[2] = kind;
  receive(h, p, 3);
}

static void beacons(struct harness *h, unsigned n, int16_t skew, uint8_t flags) {
  uint8_t p[HMQ_PROTO_MTU];
  for (unsigned k = 0; k < n; k++) {
    uint64_t host = h->local - 1000000u + (uint64_t)(int64_t)skew;
    p[0] = HMQ_PROTO_VERSION;
    p[1] = HMQ_MSG_SYNC_BEACON;
    hmq_put_u16(p + 2, h->seq++);
    hmq_put_u64(p + 4, host);
    p[12] = flags;
    receive(h, p, 13);
    if (k % 8 == 0) {
      p[1] = HMQ_MSG_SYNC_RTT;
      hmq_put_u16(p + 2, h->seq);
      hmq_put_u32(p + 4, 1500);
      receive(h, p, 8);
    }
    steps(h, 5, hmq_vzero(), hmq_mkvec(0.0f, 0.0f, 9.81f));
  }
}

static void pose(struct harness *h, struct cursor *c) {
  uint8_t p[HMQ_PROTO_MTU];
  uint16_t x = u16(c), y = u16(c), z = u16(c);
  uint32_t q = u32(c);
  uint32_t age = 10u * u16(c);
  uint64_t now = hmq_clock_synced(&module.clock) ? hmq_clock_host_time(&module.clock, h->local) : 0;
  p[0] = HMQ_PROTO_VERSION;
  p[1] = HMQ_MSG_MOCAP;
  hmq_put_u32(p + 2, (uint32_t)(now - age));
  hmq_put_u16(p + 6, x);
  hmq_put_u16(p + 8, y);
  hmq_put_u16(p + 10, z);
  hmq_put_u32(p + 12, q);
  receive(h, p, 16);
}

static void run_ops(struct harness *hp, struct cursor c) {
  struct harness h = *hp;
  static uint8_t buf[HMQ_UPLOAD_MAX];
  while (c.n) {
    switch (u8(&c) % 10) {
      case 0: {
        size_t len = u8(&c);
        if (len > c.n) len = c.n;
        receive(&h, c.p, len);
        c.p += len;
        c.n -= len;
        break;
      }
      case 1: {
        uint8_t kind = u8(&c);
        size_t len = u16(&c) % (HMQ_UPLOAD_MAX + 1);
        if (len > c.n) len = c.n;
        memcpy(buf, c.p, len);
        c.p += len;
        c.n -= len;
        upload(&h, kind, buf, len);
        break;
      }
      case 2: {
        unsigned n = u8(&c) % HMQ_FUZZ_OP_MAX + 1u;
        float v[6];
        for (int k = 0; k < 6; k++) v[k] = 0.01f * (float)(int16_t)u16(&c);
        steps(&h, n, hmq_mkvec(v[0], v[1], v[2]), hmq_mkvec(v[3], v[4], v[5]));
        break;
      }
      case 3:
        h.local += (uint64_t)(int64_t)(int32_t)u32(&c);
        break;
      case 4: {
        struct hmq_gains g;
        bytes(&c, &g, sizeof(g));
        hmq_module_set_gains(&module, &g);
        check_state(&h, false);
        break;
      }
      case 5: {
        struct hmq_limits l;
        bytes(&c, &l, sizeof(l));
        hmq_module_set_limits(&module, &l);
        check_state(&h, false);
        break;
      }
      case 6:
        hmq_module_set_motors_allowed(&module, u8(&c) & 1u);
        break;
      case 7: {
        unsigned n = u8(&c) % HMQ_FUZZ_OP_MAX + 1u;
        int16_t skew = (int16_t)u16(&c);
        beacons(&h, n, skew, u8(&c));
        break;
      }
      case 8:
        pose(&h, &c);
        break;
      default: {
        uint8_t p[HMQ_PROTO_MTU];
        uint64_t now = hmq_clock_synced(&module.clock) ? hmq_clock_host_time(&module.clock, h.local) : 0;
        p[0] = HMQ_PROTO_VERSION;
        p[1] = HMQ_MSG_START;
        hmq_put_u64(p + 2, now + (uint64_t)(int64_t)(int32_t)u32(&c));
        receive(&h, p, 10);
        break;
      }
    }
  }
  *hp = h;
}

#if __has_include("fuzz_preludes.inc")
#include "fuzz_preludes.inc" /* PRELUDES[], PRELUDE_LENGTHS[], PRELUDE_COUNT */
#else
#define PRELUDE_COUNT 0
static const uint8_t *const PRELUDES[1];
static const size_t PRELUDE_LENGTHS[1];
#endif

static struct hmq_module snapshot[PRELUDE_COUNT + 1];
static struct harness snapshot_h[PRELUDE_COUNT + 1];

static void build_snapshots(void) {
  hmq_module_init(&module);
  struct harness h = {.local = 5000000};
  snapshot[0] = module;
  snapshot_h[0] = h;
  for (int k = 0; k < PRELUDE_COUNT; k++) {
    hmq_module_init(&module);
    struct harness hk = {.local = 5000000};
    struct cursor c = {PRELUDES[k], PRELUDE_LENGTHS[k]};
    run_ops(&hk, c);
    snapshot[k + 1] = module;
    snapshot_h[k + 1] = hk;
  }
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size) {
  static bool built;
  if (!built) {
    build_snapshots();
    built = true;
  }
  if (size == 0) return 0;
  unsigned start = data[0] % (PRELUDE_COUNT + 1u);
  module = snapshot[start];
  struct harness h = snapshot_h[start];
  struct cursor c = {data + 1, size - 1};
  run_ops(&h, c);
  return 0;
}
