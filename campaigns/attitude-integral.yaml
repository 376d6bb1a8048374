# The optional attitude integral (kiR, docs/runtime.md) against a centre of mass that is not where the
# configuration puts it: the paper's three experiments with the integral on, the offset drawn as in
# robustness.yaml (its PD-law rows are the comparison). Run it: .venv/bin/hmodquad sweep campaigns/attitude-integral.yaml
name: attitude-integral
flights:
  - helix4
  - {experiment: rect5, pitch: -5}
  - rect6
duration: 10
runs: 60
imperfections: default
set:                                        # a fifth of roll and pitch's bound kR kw = 2100, a quarter of yaw's 400
  kiR_x: 400
  kiR_y: 400
  kiR_z: 100
vary:
  com_offset_m: {uniform: [0, 0.005]}       # the true centre of mass, this far, in a random direction
metrics: [pos_rmse_m, att_rmse_deg, pos_max_m, saturation_fraction]
design: one-at-a-time
worst: 5
