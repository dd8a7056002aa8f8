# The gains the recorded spiral (spiral-attitude, PX4 SITL, 2026-12-17 10:47 UTC) was flown with:
# configs/gains/z410-fopid-splane.yaml as shipped from 85b969c to 0822abb (its meta.json names only
# the preset). companion fidelity's spiral part flies these (companion/fidelity.py SPIRAL_GAINS).
notes: 'companion tune --vehicle z410: fopid-splane (docs/tuning.md)'
position: {type: fopid-splane, kp: 0.9649, ki: 0.2275, kd: 3.26, lam: 0.795, mu: 0.715,
  operator: gl, memory: 200, derivative: rate, integral_limit: 5.0, output_limit: 8.0,
  k1: 2.066, k2: 1.636, ks: 4.309}
attitude:
  type: pid
  kp: 39.06
  ki: 4.883
  kd: 12.5
  integral_limit: [40.5, 36.88, 2.178]
  output_limit: [202.5, 184.4, 10.89]
loop:
  tilt_max_deg: 35.0
  thrust_min_norm: 0.12
  thrust_max_norm: 1.0
  rate_max_deg_s: [220.0, 220.0, 200.0]
  feedforward: true
  thrust_projection: planned
  yaw_weight: 0.4
rates: {rate_pos_hz: 100.0, rate_att_hz: 500.0}
