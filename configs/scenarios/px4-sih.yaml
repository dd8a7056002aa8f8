# The px4-sih reference's twin, with EKF2's structure in the estimator (until 2026-12-17 this file
# was px4-sih-ekf2; the simpler correction-loop estimator is px4-sih-loop, everything else alike):
# the velocity error EKF2 has and its position does not share is what drives the recorded
# vertical error, so this is the estimator companion fidelity meets the recording with.
# PX4 SITL with its SIH quadrotor, as in the recorded reference flights (../shared/reference/px4-sih/:
# PX4-Autopilot a70a5583931d, airframe 10040 sihsim_quadx, parameters reset, COM_OBL_RC_ACT = 5).
# The vehicle is SIH's (configs/vehicles/sih.yaml); the parameters below are the reference's where
# they differ from the plant's PX4 defaults (hil/params.py), every value from its params.txt.
# MPC_THR_HOVER is left to the plant (the vehicle's true 0.490): PX4 runs its hover-thrust
# estimator (MPC_USE_HTE 1), which converges there within seconds of takeoff.
notes: "PX4 SITL SIH quadx (the px4-sih reference): SIH vehicle, the airframe's gains, EKF2's structure in the estimator"
vehicle: sih
autopilot: px4
seed: 0
home: {lat_deg: 47.397743, lon_deg: 8.545594, alt_m: 489.4}   # SIH_LOC_LAT0 / LON0 / H0
# EKF2's estimate between SIH's truth and everything that reads the position (hil/estimator.py),
# with EKF2's structure: the prediction integrates SIH's accelerometer (white noise 0.5 / 1.7 /
# 1.4 m/s^2 per 250 Hz sample, sih.cpp) rotated by the estimated attitude, whose error (EKF2
# against SIH in the reference, in the air: 0.90 / 0.94 / 2.84 deg std, correlation 2.35 / 2.17 /
# 5.44 s) turns the specific force into a velocity error; SIH's GPS (sensor_gps_sim: 8 Hz, white
# 0.2 m position, 0.06 / 0.077 / 0.158 m/s velocity, no drift) is fused for position and velocity.
estimator:
  enabled: true
  fusion: ekf2
  gps_rate_hz: 8.0
  gps_noise_m: 0.2
  gps_drift_m: [0.0, 0.0]
  gps_vel_noise_m_s: [0.06, 0.077, 0.158]
  accel_noise_m_s2: [0.5, 1.7, 1.4]
  imu_rate_hz: 250.0
  attitude_drift_deg: [0.90, 0.94, 2.84]
  attitude_drift_tau_s: [2.35, 2.17, 5.44]
  # EKF2's heading on SIH is biased in every reference flight (+2.1 to +5.4 deg mean in the air)
  attitude_bias_deg: [0.0, 0.0, 2.7]
# PX4's control allocation on SIH's rotor geometry (motor commands, PX4's desaturation) and the
# rate loop's filtering: IMU_GYRO_CUTOFF 40, IMU_DGYRO_CUTOFF 20, MC_YAW_TQ_CUTOFF 2 Hz.
px4: {allocation: geometry, gyro_cutoff_hz: 40.0, dgyro_cutoff_hz: 20.0, yaw_torque_cutoff_hz: 2.0}
params:
  MC_ROLL_P: 4.0             # this airframe's, not PX4's generic 6.5
  MC_PITCH_P: 4.0
  MC_YAW_P: 2.8
  MC_YAW_WEIGHT: 0.4
  MC_ROLLRATE_P: 0.15
  MC_ROLLRATE_I: 0.2
  MC_ROLLRATE_D: 0.003
  MC_PITCHRATE_P: 0.15
  MC_PITCHRATE_I: 0.2
  MC_PITCHRATE_D: 0.003
  MC_YAWRATE_P: 0.2
  MC_YAWRATE_I: 0.1
  MC_YAWRATE_D: 0.0
  MC_ROLLRATE_MAX: 220.0
  MC_PITCHRATE_MAX: 220.0
  MC_YAWRATE_MAX: 200.0
  MPC_TILTMAX_AIR: 45.0
  MPC_THR_MIN: 0.12
  COM_OF_LOSS_T: 1.0
  COM_OBL_RC_ACT: 5          # the only parameter changed from PX4's defaults (no RC in SITL)
