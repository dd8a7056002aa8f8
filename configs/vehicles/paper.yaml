# The paper's vehicle -- ASSUMED. The paper's Table 1 did not survive extraction; its notation
# (K1..K6, b, d, l) matches a textbook parameter set that is widely reused, and that set is what
# this file holds (see ../../../shared/paper-notes.md). Its inertia is about 60 times a real 410 mm
# quadrotor's: use it to reproduce the paper in simulation, not to tune a real vehicle (z410.yaml).
#
# Eq. 21 asks for 50 m/s with 25 m/s^2 centripetal acceleration while climbing, from rest 102 m
# away: the specific force needed on the spiral alone is sqrt(25^2 + 9.8^2) = 26.9 m/s^2 at
# atan(25 / 9.8) = 68.6 deg of tilt. The textbook set gives no rotor limits (the paper's eq. 7/8
# model takes u1..u4 as they come), so b, d and the rotor limits below are CHOSEN, not the paper's,
# for a thrust-to-weight of 6.0: max thrust 4 b w_max^2 = 117.5 N against 19.6 N of weight, hover
# thrust 0.167. The loop settings follow one rule: the position controller's output limit
# (15 m/s^2 per axis, 21.2 m/s^2 horizontally) must be available on top of the spiral's 25 m/s^2.
# That needs a tilt limit of atan((25 + 21.2) / 9.8) = 78 deg (the gain files' tilt_max_deg).
# Holding altitude there with 90 % of the thrust needs T/W >= 1 / (0.9 cos 78 deg) = 5.34; 6.0
# leaves 12 % of vertical thrust to spare. On the spiral the rotors give 4.3 rad/s^2 of roll/pitch
# torque without cutting thrust. The first choice was T/W 4.08 with a 72 deg tilt limit: 2.1
# rad/s^2 there, against the paper disturbance's 1 rad/s^2 of attitude noise. That vehicle gives
# a Table-2 ratio of 0.70-0.83, this one 0.466, other assumptions 0.47-1.0: the result depends on
# this file more than on anything else (docs/tuning.md, "The assumed vehicle").
# The eq. 7/8 model has no motor dynamics, hence motor_tau_s = 0 and idle speed 0.
notes: "ASSUMED textbook parameter set (m, l, I, K1..K6, g); b, d, rotor limits chosen for T/W 6.0."
name: paper
mass_kg: 2.0                    # textbook set
g: 9.8                          # textbook set (the paper's units)
inertia: [1.25, 1.25, 2.5]      # Ix, Iy, Iz kg m^2, textbook set
arm_m: 0.2                      # l, textbook set
layout: "+"                     # eq. 8 as printed is a "+" mixer
thrust_coeff: 2.0e-5            # b N s^2: CHOSEN, 29.4 N per rotor at w_max
torque_coeff: 3.0e-7            # d N m s^2: CHOSEN, d / b = 0.015 m (typical torque/thrust ratio)
rotor_min_rad_s: 0.0            # ideal rotors (eq. 8 for any w >= 0)
rotor_max_rad_s: 1212.0         # CHOSEN with b: T/W = 117.5 / 19.6 = 6.0
motor_tau_s: 0.0                # eq. 7 has no motor lag
drag_linear: [0.01, 0.01, 0.01]     # K1, K2, K3 N s/m, textbook set
drag_angular: [0.012, 0.012, 0.012] # K4, K5, K6 N m s, textbook set
