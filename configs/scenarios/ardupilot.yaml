# The same Z410 as an ArduCopter (4.7-dev-like) sees it: boots in STABILIZE, streams only
# HEARTBEAT until asked, GUIDED (4) takes SET_ATTITUDE_TARGET with thrust as a climb rate unless
# GUID_OPTIONS bit 3 is set (here it is: thrust is thrust). GUID_TIMEOUT is ArduCopter's 3 s by
# default; here it is 1 s, as the companion asks of a real ArduCopter (it refuses one above
# failsafe.ardupilot_guid_timeout_max_s = 1 s: a stale setpoint must not fly for 3 s).
notes: "Z410 on ArduCopter, GUID_OPTIONS 8 (thrust is thrust), GUID_TIMEOUT 1 s"
vehicle: z410
autopilot: ardupilot
seed: 10
params: {GUID_OPTIONS: 8, GUID_TIMEOUT: 1.0}
