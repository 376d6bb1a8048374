#include "hmq_presets.h"

#include <string.h>

#include "hmq_error.h"

const char *hmq_preset_name(int preset) {
  static const char *const names[HMQ_PRESETS] = {"helix4", "rect5", "rect6"};
  return (preset >= 0 && preset < HMQ_PRESETS) ? names[preset] : NULL;
}

/* an R-module with the default parameters at (x, y) */
static void rmodule(struct hmq_module_spec *m, float x, float y, float roll_deg, float pitch_deg) {
  memset(m, 0, sizeof(*m));
  hmq_module_params_default(&m->params);
  m->x = x;
  m->y = y;
  for (int j = 0; j < HMQ_ROTORS_PER_MODULE; j++) {
    m->tilt[j].roll = hmq_radians(roll_deg);
    m->tilt[j].pitch = hmq_radians(pitch_deg);
  }
}

int hmq_preset_structure(int preset, struct hmq_structure_spec *out) {
  if (!out) return HMQ_ERR_NULL;
  if (!hmq_preset_name(preset)) return HMQ_ERR_PRESET;
  memset(out, 0, sizeof(*out));
  const float side = 0.12f; /* m, the paper's module */
  switch (preset) {
    case HMQ_PRESET_HELIX4:
      out->n_modules = 1;
      rmodule(&out->modules[0], 0.0f, 0.0f, 0.0f, 10.0f);
      break;
    case HMQ_PRESET_RECT5:
      out->n_modules = 2;
      rmodule(&out->modules[0], 0.0f, 0.0f, 0.0f, 30.0f);
      rmodule(&out->modules[1], -side, 0.0f, 0.0f, -30.0f);
      break;
    default: /* HMQ_PRESET_RECT6 */
      out->n_modules = 4;
      /* pitch pair on one diagonal, roll pair on the other: their thrust
       * couples about z cancel (see the header) */
      rmodule(&out->modules[0], 0.0f, 0.0f, 0.0f, 30.0f);
      rmodule(&out->modules[1], -side, -side, 0.0f, -30.0f);
      rmodule(&out->modules[2], -side, 0.0f, 30.0f, 0.0f);
      rmodule(&out->modules[3], 0.0f, -side, -30.0f, 0.0f);
      break;
  }
  return HMQ_OK;
}

int hmq_preset_trajectory(int preset, float pitch, struct hmq_traj *out) {
  if (!out) return HMQ_ERR_NULL;
  if (!hmq_preset_name(preset)) return HMQ_ERR_PRESET;
  if (!isfinite(pitch)) return HMQ_ERR_NONFINITE;
  if (preset != HMQ_PRESET_RECT5 && pitch != 0.0f) return HMQ_ERR_TRAJ_PARAM;
  struct hmq_traj t;
  if (preset == HMQ_PRESET_HELIX4) {
    hmq_traj_default(&t, HMQ_TRAJ_HELIX);
    t.x = -0.5f;
    t.y = 0.0f;
    t.radius = 0.45f;
    t.z_min = 0.45f;
    t.z_max = 0.95f;
    t.period_z = 14.0f;
    t.period = 7.0f;
    t.yaw_rate = 2.0f * HMQ_PI / 14.0f;
  } else {
    hmq_traj_default(&t, HMQ_TRAJ_RECTANGLE);
    t.z = 1.0f;
    t.length = 0.8f;
    t.width = 0.6f;
    t.period = 20.0f;
    t.attitude = HMQ_ATT_PITCH;
    t.pitch = pitch;
    if (preset == HMQ_PRESET_RECT6) t.attitude |= HMQ_ATT_ROLL;
  }
  int err = hmq_traj_validate(&t, 0);
  if (err) return err;
  *out = t;
  return HMQ_OK;
}
