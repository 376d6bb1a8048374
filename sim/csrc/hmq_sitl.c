#include "hmq_sitl.h"

#include <errno.h>
#include <poll.h>
#include <string.h>
#include <sys/socket.h>

#include "sitl_wire.h"

#define RAD_TO_DEG 57.29577951308232
#define GRAVITY 9.81 /* the app turns g back into m/s^2 with 9.81 */
#define LOG_EVERY_TICKS 2 /* the step log at 500 Hz, as hmq_world_run's */
#define APP_CHANNEL(hdr) (((hdr) >> 4) == 0x0D && ((hdr) & 0x3) == 2)

unsigned long hmq_sitl_sizeof(void) { return (unsigned long)sizeof(struct hmq_sitl); }

void hmq_sitl_init(struct hmq_sitl *s, int n, const int *fds, uint64_t now_us) {
  memset(s, 0, sizeof(*s));
  s->n_modules = n;
  for (int i = 0; i < n; i++) {
    s->fd[i] = fds[i];
    s->vbat[i] = 8.4f;
    s->app_mode[i] = 0xFF;
  }
  s->answer_timeout_ms = 10000;
  s->next_tick_us = now_us;
  s->failed_module = -1;
}

static int fail(struct hmq_sitl *s, int module, int error) {
  s->failed_module = module;
  s->error = error;
  return -1;
}

static uint32_t jitter(struct hmq_world *w, uint32_t max_us) {
  return max_us ? (uint32_t)(hmq_world_uniform(w) * (double)(max_us + 1)) : 0;
}

/*
 * App-channel packets take the world's radio (latency, jitter, loss), in order; the firmware's other CRTP
 * services (parameters, logs, link, supervisor) go straight through, in order too, as the bridge's emulated
 * endpoints answer them: the radio model is the app channel's, where the clock and the flight feel it.
 */
static void enqueue(struct hmq_sitl *s, struct hmq_world *w, struct hmq_sitl_packet *pool, uint32_t *n, uint64_t *last,
                    int module, const uint8_t *crtp, size_t len, uint64_t now_us) {
  s->sent++;
  if (len == 0 || len > HMQ_SITL_CRTP_MAX) return;
  bool app = APP_CHANNEL(crtp[0]);
  if (app && w->radio.link[module].loss > 0.0 && hmq_world_uniform(w) < w->radio.link[module].loss) {
    s->lost++;
    return;
  }
  if (*n == HMQ_SITL_QUEUE) {
    s->overflow++;
    return;
  }
  uint64_t at = now_us;
  uint64_t *order = &last[2 * module + (app ? 1 : 0)];
  if (app) at += w->radio.link[module].latency_us + jitter(w, w->radio.link[module].jitter_us);
  if (at < *order) at = *order;
  *order = at;
  struct hmq_sitl_packet *p = &pool[(*n)++];
  p->at_us = at;
  p->module = (uint8_t)module;
  p->len = (uint8_t)len;
  memcpy(p->data, crtp, len);
}

void hmq_sitl_send(struct hmq_sitl *s, struct hmq_world *w, int module, const uint8_t *crtp, size_t len, uint64_t now_us) {
  if (module < 0 || module >= s->n_modules) return;
  enqueue(s, w, s->down, &s->n_down, s->down_last_us, module, crtp, len, now_us);
}

static int earliest(const struct hmq_sitl_packet *pool, uint32_t n, int module) {
  int best = -1;
  for (uint32_t k = 0; k < n; k++)
    if ((module < 0 || pool[k].module == module) && (best < 0 || pool[k].at_us < pool[best].at_us)) best = (int)k;
  return best;
}

static void take(struct hmq_sitl_packet *pool, uint32_t *n, int k) {
  memmove(&pool[k], &pool[k + 1], (*n - (uint32_t)k - 1) * sizeof(pool[0])); /* keeps the order of equal times */
  (*n)--;
}

uint64_t hmq_sitl_next_up_us(const struct hmq_sitl *s) {
  int k = earliest(s->up, s->n_up, -1);
  return k < 0 ? UINT64_MAX : s->up[k].at_us;
}

size_t hmq_sitl_host_pop(struct hmq_sitl *s, uint64_t now_us, uint8_t *out, int *module) {
  int k = earliest(s->up, s->n_up, -1);
  if (k < 0 || s->up[k].at_us > now_us) return 0;
  size_t len = s->up[k].len;
  memcpy(out, s->up[k].data, len);
  *module = s->up[k].module;
  take(s->up, &s->n_up, k);
  return len;
}

static int send_to(struct hmq_sitl *s, int i, const void *msg, size_t len) {
  while (send(s->fd[i], msg, len, MSG_NOSIGNAL) < 0) {
    if (errno == EINTR) continue;
    return fail(s, i, HMQ_SITL_ERR_DIED);
  }
  return 0;
}

/* read module i's messages up to its DONE; what it sends leaves for the host at host time now_us */
static int await_done(struct hmq_sitl *s, struct hmq_world *w, int i, uint64_t now_us) {
  for (;;) {
    struct pollfd pfd = {s->fd[i], POLLIN, 0};
    int r = poll(&pfd, 1, s->answer_timeout_ms);
    if (r < 0 && errno == EINTR) continue;
    if (r == 0) return fail(s, i, HMQ_SITL_ERR_HUNG);
    union {
      uint8_t type;
      struct sitl_tx tx;
      struct sitl_done done;
      uint8_t raw[64];
    } m;
    ssize_t n = recv(s->fd[i], &m, sizeof(m), 0);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) return fail(s, i, HMQ_SITL_ERR_DIED);
    if (m.type == SITL_TX && n >= 2 && m.tx.len >= 1 && m.tx.len <= HMQ_SITL_CRTP_MAX && n == 2 + m.tx.len) {
      enqueue(s, w, s->up, &s->n_up, s->up_last_us, i, m.tx.crtp, m.tx.len, now_us);
      continue;
    }
    if (m.type == SITL_DONE && (size_t)n == sizeof(m.done)) {
      memcpy(s->ratio[i], m.done.motor_ratio, sizeof(s->ratio[i]));
      s->app_mode[i] = m.done.app_mode;
      memcpy(s->app_ref[i], m.done.app_ref_pos, sizeof(s->app_ref[i]));
      s->app_t_ms[i] = m.done.app_t_ms;
      s->supervisor_info[i] = (uint16_t)(m.done.supervisor_info_lo | m.done.supervisor_info_hi << 8);
      return 0;
    }
    return fail(s, i, HMQ_SITL_ERR_PROTOCOL);
  }
}

static int deliver(struct hmq_sitl *s, struct hmq_world *w, int k) {
  struct hmq_sitl_packet p = s->down[k];
  take(s->down, &s->n_down, k);
  if (p.at_us > w->now_us) w->now_us = p.at_us;
  struct sitl_radio m;
  memset(&m, 0, sizeof(m));
  m.type = SITL_RADIO;
  m.local_us = hmq_world_local_us(w, p.module, p.at_us);
  m.len = p.len;
  memcpy(m.crtp, p.data, p.len);
  if (send_to(s, p.module, &m, sizeof(m))) return -1;
  return await_done(s, w, p.module, p.at_us);
}

static int tick(struct hmq_sitl *s, struct hmq_world *w) {
  uint64_t t = s->next_tick_us;
  w->now_us = t;
  for (int i = 0; i < s->n_modules; i++) {
    double gyro[3], acc[3];
    hmq_world_sense_module(w, i, gyro, acc);
    struct sitl_tick m;
    m.type = SITL_TICK;
    m.local_us = hmq_world_local_us(w, i, t);
    for (int k = 0; k < 3; k++) {
      m.gyro_dps[k] = (float)(gyro[k] * RAD_TO_DEG);
      m.acc_g[k] = (float)(acc[k] / GRAVITY);
    }
    m.vbat_v = s->vbat[i];
    if (send_to(s, i, &m, sizeof(m))) return -1;
  }
  for (int i = 0; i < s->n_modules; i++) /* every firmware works on its tick at once */
    if (await_done(s, w, i, t)) return -1;
  float u[HMQ_MAX_ROTORS];
  double command[HMQ_MAX_ROTORS]; /* the log's commanded thrust (N): u through the curve the module was configured with */
  for (int c = 0; c < w->n_rotors; c++) {
    u[c] = (float)s->ratio[c / 4][c % 4] / 65535.0f;
    const double *k = w->act[c / 4].cfg_curve[c % 4];
    command[c] = k[0] + (double)u[c] * (k[1] + (double)u[c] * k[2]);
  }
  hmq_world_physics(w, u, HMQ_SITL_TICK_US * 1e-6);
  s->next_tick_us = t + HMQ_SITL_TICK_US;
  w->now_us = s->next_tick_us;
  w->next_step_us = s->next_tick_us;
  if (++s->ticks % LOG_EVERY_TICKS == 0) hmq_world_log_step(w, s->next_tick_us, command, s->app_mode[0], s->app_ref[0]);
  return 0;
}

int hmq_sitl_run(struct hmq_sitl *s, struct hmq_world *w, uint64_t until_us) {
  int ticks = 0;
  for (;;) {
    uint64_t up = hmq_sitl_next_up_us(s);
    if (up <= until_us && up <= s->next_tick_us) {
      if (up > w->now_us) w->now_us = up;
      return ticks; /* a packet for the host: the caller sends it when it is due */
    }
    int k = earliest(s->down, s->n_down, -1);
    if (k >= 0 && s->down[k].at_us <= until_us && s->down[k].at_us < s->next_tick_us) {
      if (deliver(s, w, k)) return -1;
      continue;
    }
    if (s->next_tick_us > until_us) break;
    if (tick(s, w)) return -1;
    ticks++;
  }
  if (until_us > w->now_us) w->now_us = until_us;
  return ticks;
}

int hmq_sitl_link(struct hmq_sitl *s, struct hmq_world *w, int module, bool downlink_ok) {
  if (module < 0 || module >= s->n_modules) return -1;
  struct sitl_link m = {SITL_LINK, downlink_ok ? 1 : 0};
  if (send_to(s, module, &m, sizeof(m))) return -1;
  return await_done(s, w, module, w->now_us);
}
