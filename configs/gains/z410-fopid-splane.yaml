# z410-fopid-splane: gains for the 'z410' vehicle, written by companion tune
# Written 2026-12-18 00:04 UTC by: companion tune --vehicle z410 --workers 2 --trials 50 --stage-trials pid=1,splane=40 --conditions 6 --effort-weight 0 --storage sqlite:///logs/tune3.sqlite3 --out logs/candidates --no-progress
# Shipped as the default 2026-12-18: on the held-out set (mc-seed 1001, 12 conditions, IAE against what the loop saw) z410-fopid-splane 2.346 against the gains shipped before 3.153 (0.744); on the plant (python -m hil lockstep --trajectory spiral --seeds 5, medians, IAE against the estimate) default 3.130 / px4-sih 5.533 / ardupilot 1.876 / windy 4.221 (largest deviation 0.226 m) against 3.291 / 6.493 / 1.970 / 4.708 (0.275 m). docs/tuning.md, 'A set that ranks as the plant does'. The study's SQLite file was the run's working file, not kept.
# Optimiser: Optuna 5.1.0, tpe sampler (seed 0, 4 trials in flight); study 'z410-splane-44b5764b10' in sqlite:///logs/tune3.sqlite3
# Budget: 40 trials x 6 Monte-Carlo conditions; best trial #38
# Trial #0 was the S-plane term shipped before this run, on this FOPID, cost 2.7436
# Monte-Carlo set: mc-seed 1, 6 conditions on the training runs, their full length; spread {"mass_factor": [0.8, 1.2], "drag_factor": [0.5, 2.0], "inertia_factor": [0.8, 1.25], "motor_tau_add_s": [0.0, 0.03], "rate_pos_hz": [100.0], "latency_s": [0.003, 0.008], "wind_n": [0.0, 1.0], "wind_start_s": [0.0, 10.0], "attitude_lag_s": [0.1, 0.3], "estimators": ["default", "px4-sih", "none"], "attitude_lag_by_estimator": {"default": [0.13, 0.177], "px4-sih": [0.213, 0.288], "none": [0.13, 0.177]}, "score": "seen"}
# Outer-loop options: shipped (configs/companion.yaml outer_loop): force observer, lag compensation simulated; the velocity blend, on in the service, on the conditions with an estimator
# Cost: mean over the set of IAE + 0 x integral |u|^2 dt = 2.4652 (IAE 2.4652 m s, effort 43.28 m^2/s^3, 0 diverged)
# (docs/tuning.md). Attitude: the same integer PID in all three files, omega_a = 6.25 rad/s (PX4 MC_ROLL_P 6.5, motor lag 0.04 s); authority at half thrust [225.03, 204.905, 12.097] rad/s^2.
# Position: exactly the FOPID gains of fopid.yaml plus the S-plane term (eq. 18), k1, k2, ks found with the FOPID frozen.
# Training run (not the test scenario): {'trajectory': {'kind': 'spiral', 'frame': 'paper', 'center_m': [0.0, 0.0], 'radius_m': 4.0, 'omega_rad_s': 0.6, 'z0_m': 2.5, 'climb_rate_m_s': 0.15, 'phase_deg': 45.0, 'duration_s': 30.0, 'yaw': 'constant', 'yaw_deg': 0.0, 'ramp_s': 2.0}, 'disturbance': 'none', 'seed': 103}
# Training run (not the test scenario): {'trajectory': {'kind': 'spiral', 'frame': 'paper', 'center_m': [0.0, 0.0], 'radius_m': 6.0, 'omega_rad_s': -0.45, 'z0_m': 3.0, 'climb_rate_m_s': 0.2, 'phase_deg': 200.0, 'duration_s': 30.0, 'yaw': 'constant', 'yaw_deg': 0.0, 'ramp_s': 2.0}, 'disturbance': 'none', 'seed': 104}
# Training run (not the test scenario): {'trajectory': {'kind': 'spiral', 'frame': 'paper', 'center_m': [0.0, 0.0], 'radius_m': 3.5, 'omega_rad_s': 0.55, 'z0_m': 3.5, 'climb_rate_m_s': 0.1, 'phase_deg': -100.0, 'duration_s': 30.0, 'yaw': 'constant', 'yaw_deg': 0.0, 'ramp_s': 2.0}, 'disturbance': 'gusts', 'seed': 105}
# Loop: PX4 defaults (MPC_THR_MIN 0.12, MC_*RATE_MAX, MC_YAW_WEIGHT 0.4, PX4's thrust projection); tilt 35 deg: T/W 2.62 keeps 2.1 g of vertical thrust there, and the 5 m spiral needs 7 deg.
notes: 'companion tune --vehicle z410: fopid-splane (docs/tuning.md)'
position: {type: fopid-splane, kp: 4.123, ki: 0.006965, kd: 3.143, lam: 1.16, mu: 1.09,
  operator: gl, memory: 200, derivative: rate, integral_limit: 5.0, output_limit: 8.0,
  k1: 0.8941, k2: 0.3564, ks: 7.136}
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
