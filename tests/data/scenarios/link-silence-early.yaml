# The link goes silent (both ways) at 17 s of plant time for 5 s: early enough to fall into a
# short (--duration 10) spiral, so that the committed failsafe test flight
# (tests/data/flights/failsafe-silence) stays small.
notes: "Z410 on PX4, full link silence 17-22 s"
vehicle: z410
seed: 5
link: {silence_at_s: 17.0, silence_duration_s: 5.0}
