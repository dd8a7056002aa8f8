# companion fly: the flight service's settings (schema: companion/service/settings.py).
# Every key is checked on load: an unknown key, a missing one, a wrong type or an out-of-range
# value stops `companion fly` with exit status 2 and a message naming this file and the key.
connection:
  url: ""                   # empty: fly the bundled simulated vehicle; a Pi on TELEM2:
                            # serial:///dev/serial0:921600 (or udpin://0.0.0.0:14540 for SITL)
  timeout_s: 30.0           # wait this long for the autopilot's heartbeat
  plant_scenario: default   # bundled plant only: configs/scenarios/<name>.yaml
  plant_speed: 1.0          # bundled plant only: real-time factor (MAVSDK's timeouts are wall-clock)
vehicle: z410               # configs/vehicles/: mass and limits for the position loop
controller: z410-fopid-splane  # configs/gains/: the outer-loop controller (eq. 18 FOPID-S-plane, tuned for the Z410)
trajectory: spiral          # configs/trajectories/: default for --trajectory
origin: home                # trajectory coordinates relative to the take-off point
rates:
  control_hz: 100.0         # outer loop (20-250 Hz)
  position_hz: 50.0         # LOCAL_POSITION_NED asked of the autopilot (loop.drive position:
                            # asked at control_hz instead)
  attitude_hz: 100.0        # ATTITUDE_QUATERNION asked of the autopilot (loop.drive attitude:
                            # asked at control_hz instead)
loop:
  sync: telemetry           # telemetry: each tick driven by the driving message's arrival (the
                            # timer is its fallback deadline); timer: a fixed-rate deadline
  drive: position           # the driving stream, asked at control_hz: position | attitude
limits:                     # hard limits on every setpoint, whatever the controller says
  tilt_max_deg: 35.0
  thrust_min_norm: 0.08
  thrust_max_norm: 0.9
  rate_max_deg_s: 220.0     # --inner-loop companion only
flight:
  takeoff_altitude_m: 2.5
  takeoff_timeout_s: 30.0
  prestream_s: 1.2          # setpoints streamed before OFFBOARD is asked for (PX4 wants >= 1 s)
  offboard_confirm_s: 3.0
  transition_speed_m_s: 2.0 # the smooth flight from the take-off point to the trajectory's start
  transition_accel_m_s2: 1.5
  land_at_end: true
  land_timeout_s: 60.0
  on_signal: hold           # SIGTERM / SIGINT: hold | land
  inner_loop: autopilot     # autopilot: attitude + thrust; companion: body rates + thrust
  estimate_timeout_s: 60.0
hover_thrust:
  estimate: true            # correct the hover thrust online from the vertical response
  initial_norm: null        # null: read MPC_THR_HOVER (PX4) / MOT_THST_HOVER (ArduPilot)
  filter_tau_s: 0.1
  thrust_lag_s: 0.04
outer_loop:                 # options of the outer loop beyond the paper's law (docs/design.md)
  force_observer:           # eq. 7's unmodelled force (drag, wind, mass) estimated and fed forward
    enabled: true           # --force-observer on|off overrides (on since issue 9: README, docs/design.md)
    bandwidth_hz: 3.0       # 1 Hz lags a drag turning at 0.5 rad/s by 0.2 m/s^2, 3 Hz by 0.07
    limit_m_s2: 4.0         # largest estimate (norm)
    rate_limit_m_s3: 20.0   # fastest change of the estimate
    vertical: false         # false: the hover-thrust estimate alone corrects the vertical
  lag_compensation:         # the autopilot's attitude lag (companion/core/lag_compensation.py)
    enabled: true           # --lag-compensation on|off (on since issue 9: lead + age prediction)
    attitude_tau_s: 0.25    # first-order lag of the attitude response (PX4 SIH: 0.25-0.3 s)
    identify: false         # identify it on line from commanded against measured tilt
    predict: true           # predict p, v by the telemetry age + delay_s + horizon_tau * tau
    lead: true              # feed-forward a_ref + tau * jerk
    tau_min_s: 0.05         # identification bounds
    tau_max_s: 0.6
    identify_window_s: 10.0
    tau_rate: 0.05          # s per s
    min_excitation_deg: 1.0
    delay_s: 0.0            # the round trip beyond the measured age and the measured link's (unknown: 0)
    horizon_tau: 0.0         # 0: the state predicted over the telemetry age (+ delay_s) only
    accel_blend_s: 0.2      # measured acceleration below 1 / this, the lag model's above
    thrust_tau_s: 0.05      # vertical: the thrust's own lag (motors), not the attitude's
    rate_filter_s: 0.0      # low-pass on the velocity of the error rate (0: none)
    delay_predict: false    # predict over the commands in flight (age + delay: a Smith predictor)
    identify_delay: false   # identify delay_s on line (the round trip the age does not show)
    delay_max_s: 0.3        # its upper bound
    delay_rate: 0.05        # its fastest change, s per s
    link_rtt: measured      # measured: the link's round trip (TIMESYNC at 2 Hz) added to delay_s; off: delay_s alone
    uplink_share: 0.5       # the uplink's share of the round trip (0.5: a symmetric link, an assumption): the
                            # state is predicted by age + round trip, the reference by this share of it
  velocity_blend:           # the error rate made of the tracked position's own rate (companion/core/velocity_blend.py)
    enabled: true           # --velocity-blend on|off (on since issue 9)
    tau_s: 0.3              # below 1 / tau_s the position's rate, above it the telemetry velocity
    limit_m_s: 1.0          # largest correction (a position reset is a jump, not a rate)
  delay_schedule:           # the law's bandwidth time-scaled by the identified round trip (companion/core/delay_schedule.py)
    enabled: true           # --delay-schedule on|off (on since issue 9: lossy 8.34 -> 4.43 m s, README)
    crossover_hz: 0.66      # the gains' crossover behind the attitude lag (the whirl's frequency)
    delay_ref_s: 0.15       # the round trip the gains fly with as they are: k = 1 up to it
    k_min: 0.5              # lowest time scale
    k_rate: 1.0             # fastest change of k, per s
    vertical: false         # scale the down axis too (its rule with thrust_tau_s)
    attitude_tau_s: 0.25    # where the identification's lag-only fit starts
    thrust_tau_s: 0.05      # the thrust's own lag (motors)
    delay_max_s: 0.3        # the identified round trip's upper bound
    identify_window_s: 2.0  # short: the whirl is to be caught in its first seconds
    delay_rate: 0.5         # s per s
    min_excitation_deg: 1.0
failsafe:
  position_max_age_s: 0.3   # stale telemetry: older than this -> level at hover thrust, then HOLD
  attitude_max_age_s: 0.2
  heartbeat_timeout_s: 3.0  # heartbeat loss: stop streaming (PX4's offboard-loss failsafe acts) ...
  heartbeat_exit_s: 5.0     # ... and exit this long after
  stale_level_s: 0.5
  geofence_radius_m: 30.0   # breach -> HOLD
  geofence_alt_max_m: 30.0
  geofence_alt_min_m: 0.3
  ardupilot_guid_timeout_max_s: 1.0  # ArduPilot: refuse if GUID_TIMEOUT (stale setpoint kept) is longer
log:
  dir: logs/flights         # one directory per flight, named by its UTC start time
