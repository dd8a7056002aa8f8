# The plant's everyday scenario: a Z410 on PX4 at the PX4 SITL home (Zurich), still air, ideal
# link, and PX4's estimator: the position the autopilot flies on and reports wanders slowly about
# the truth as EKF2's does in PX4 SITL (hil/estimator.py; the values are the schema's, matched to
# the px4-sih reference: std ~0.1 / 0.2 / 0.3 m, correlation times of seconds). Every other
# scenario in this folder changes a few keys of this one.
notes: "Z410 on PX4, still air, ideal link, EKF2-like position estimate"
vehicle: z410
autopilot: px4
seed: 0
home: {lat_deg: 47.397742, lon_deg: 8.545594, alt_m: 488.0}
estimator: {enabled: true}     # the schema's defaults: GPS 10 Hz, baro 20 Hz, slow drift (hil/estimator.py)
