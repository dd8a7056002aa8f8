# PX4 SITL with its SIH quadrotor, as in the recorded reference flights (../shared/reference/px4-sih/:
# PX4-Autopilot a70a5583931d, airframe 10040 sihsim_quadx, parameters reset, COM_OBL_RC_ACT = 5).
# The vehicle is SIH's (configs/vehicles/sih.yaml); the parameters below are the reference's where
# they differ from the plant's PX4 defaults (hil/params.py), every value from its params.txt.
# MPC_THR_HOVER is left to the plant (the vehicle's true 0.490): PX4 runs its hover-thrust
# estimator (MPC_USE_HTE 1), which converges there within seconds of takeoff.
notes: "px4-sih with the correction-loop estimator (fusion loop) in place of EKF2's structure"
vehicle: sih
autopilot: px4
seed: 0
home: {lat_deg: 47.397743, lon_deg: 8.545594, alt_m: 489.4}   # SIH_LOC_LAT0 / LON0 / H0
# EKF2's estimate between SIH's truth and everything that reads the position (hil/estimator.py);
# the schema's defaults are matched to this reference's estimate-minus-truth. EKF2's heading on SIH
# is biased in every reference flight (+2.1 to +5.4 deg, mean in the air): 2.7 deg, their median.
# px4-sih is this scenario with EKF2's structure in the estimator (docs/plant.md); this one was
# px4-sih until 2026-12-17, its statistics matched to the reference's at hover.
estimator: {enabled: true, attitude_bias_deg: [0.0, 0.0, 2.7]}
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
