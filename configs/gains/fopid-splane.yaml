# fopid-splane: gains for the 'paper' vehicle, written by companion tune
#   companion tune --vehicle paper --design frequency --evals 50 --write
# (docs/tuning.md). Attitude: the same integer PID in all three files, omega_a = 6.5 rad/s (PX4 MC_ROLL_P 6.5, motor lag 0 s); authority at half thrust [4.701, 4.701, 0.353] rad/s^2.
# Position: exactly the FOPID gains of fopid.yaml plus the S-plane term (eq. 18), k1, k2, ks found with the FOPID frozen.
# Training run (not the test scenario): {'trajectory': {'kind': 'spiral', 'frame': 'paper', 'center_m': [0.0, 0.0], 'radius_m': 90.0, 'omega_rad_s': -0.5, 'z0_m': 10.0, 'climb_rate_m_s': 4.0, 'phase_deg': 135.0, 'duration_s': 30.0, 'yaw': 'constant', 'yaw_deg': 0.0, 'start_m': [0.0, 0.0, 0.0]}, 'disturbance': 'paper', 'seed': 101}
# Training run (not the test scenario): {'trajectory': {'kind': 'spiral', 'frame': 'paper', 'center_m': [0.0, 0.0], 'radius_m': 110.0, 'omega_rad_s': 0.45, 'z0_m': 30.0, 'climb_rate_m_s': 2.0, 'phase_deg': -60.0, 'duration_s': 30.0, 'yaw': 'constant', 'yaw_deg': 0.0, 'start_m': [0.0, 0.0, 0.0]}, 'disturbance': 'paper', 'seed': 102}
# Criterion: ITAE summed over the training runs; training ITAE 11583.6 m s^2, IAE 2069.70 m s.
# Loop: eq. 21 needs atan(25 / 9.8) = 68.6 deg of tilt on the spiral; 78 deg leaves the position controller its output limit (15 m/s^2 per axis, 21.2 m/s^2 horizontally) on top of the spiral's 25 m/s^2: atan((25 + 21.2) / 9.8) = 78 deg. With T/W 6.0 and 90 % thrust the vehicle holds its altitude there with 12 % of vertical thrust to spare. Its inertia (1.25 kg m^2, about 4.7 rad/s^2 of roll authority) makes the attitude loop slow: the thrust is projected with the current tilt. PX4's yaw weight 0.4 (its yaw authority is 0.35 rad/s^2).
notes: 'companion tune --vehicle paper: fopid-splane (docs/tuning.md)'
position: {type: fopid-splane, kp: 0.1387, ki: 0.03607, kd: 1.313, lam: 1.23, mu: 0.737,
  operator: gl, memory: 200, derivative: rate, integral_limit: 5.0, output_limit: 15.0,
  k1: 0.2063, k2: 0.01344, ks: 13.16}
attitude:
  type: pid
  kp: 42.25
  ki: 5.492
  kd: 13.0
  integral_limit: [0.8462, 0.8462, 0.06346]
  output_limit: [4.231, 4.231, 0.3173]
loop:
  tilt_max_deg: 78.0
  thrust_min_norm: 0.05
  thrust_max_norm: 0.9
  rate_max_deg_s: [220.0, 220.0, 200.0]
  feedforward: true
  thrust_projection: current
  yaw_weight: 0.4
rates: {rate_pos_hz: 100.0, rate_att_hz: 500.0}
