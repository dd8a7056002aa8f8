# Issue 9's lossy link: a fifth of the packets lost in each direction and 50 ms latency each way
# (a long-range radio at its edge). The setpoint stream and the telemetry lose one packet in five;
# a command (arm, mode, stream rates) is sent again until acknowledged, as MAVSDK does (the
# lockstep harness does the same). Otherwise the default scenario (the EKF2-like estimate).
notes: "Z410 on PX4, 20 % loss and 50 ms latency both ways, EKF2-like position estimate"
vehicle: z410
autopilot: px4
seed: 4
estimator: {enabled: true}
link:
  loss_rate: 0.2
  latency_s: 0.05
  direction: both
