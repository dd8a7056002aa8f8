# The shipped ardupilot scenario with GUID_TIMEOUT 1 s (the service refuses more than
# failsafe.ardupilot_guid_timeout_max_s = 1 s): the scenario the committed ArduPilot test flight
# (tests/data/flights/ardupilot-spiral) was flown against.
notes: "Z410 on ArduCopter, GUID_OPTIONS 8, GUID_TIMEOUT 1 s"
vehicle: z410
autopilot: ardupilot
seed: 10
params: {GUID_OPTIONS: 8, GUID_TIMEOUT: 1}
