# The plant's `default` scenario as it was when the committed test flights were flown (before the
# plant had an estimator): the truth is what the autopilot reports. `--into-plant` of those flights
# uses it, so that their own plant is fed their own setpoints.
notes: "Z410 on PX4, still air, ideal link, telemetry is the truth"
vehicle: z410
autopilot: px4
seed: 0
home: {lat_deg: 47.397742, lon_deg: 8.545594, alt_m: 488.0}
estimator: {enabled: false}
