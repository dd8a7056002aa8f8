# PX4's SIH quadrotor (airframe 10040 sihsim_quadx), the vehicle of the recorded PX4 SITL flights in
# ../shared/reference/px4-sih/: every value is a SIH_* parameter of that log (params.txt) or follows
# from SIH's equations (PX4 src/modules/simulation/simulator_sih/sih.cpp):
#   T_B  = (0, 0, -SIH_T_MAX (u0 + u1 + u2 + u3))                      thrust linear in the command
#   Mt_B = (SIH_L_ROLL SIH_T_MAX (-u0 + u1 + u2 - u3),
#           SIH_L_PITCH SIH_T_MAX (u0 - u1 + u2 - u3),
#           SIH_Q_MAX (u0 + u1 - u2 - u3))                              PX4 quad_x rotor order
#   u_i += dt / SIH_T_TAU (u_sp_i - u_i)                               first-order motor lag
#   F_drag = -SIH_KDV v (earth frame), M_drag = -SIH_KDW w (body frame)
# SIH models no rotor speed: under thrust_model linear the "rotor speed" is the command scaled by
# rotor_max_rad_s, a nominal 1000 (vehicle.py), so b w_max^2 = SIH_T_MAX and d w_max^2 = SIH_Q_MAX.
# Derived: max thrust 20 N, hover thrust 9.80665 / 20 = 0.490, thrust-to-weight 2.04.
notes: "PX4 SIH quadx (SIH_* of the px4-sih reference); thrust linear in the motor command"
name: sih
mass_kg: 1.0                        # SIH_MASS
g: 9.80665                          # PX4 CONSTANTS_ONE_G
inertia: [0.025, 0.025, 0.030]      # SIH_IXX, SIH_IYY, SIH_IZZ (products of inertia 0)
# SIH_L_ROLL = SIH_L_PITCH = 0.2 m is each rotor's lever about the roll / pitch axis; in the "x"
# layout that lever is arm_m / sqrt(2), so arm_m = 0.2 sqrt(2).
arm_m: 0.28284271247461906
layout: "x"                         # rotors 0..3 at (+,+) (-,-) (+,-) (-,+), spins + + - -: PX4 quad_x
thrust_model: linear                # T_i = SIH_T_MAX u_i
rotor_max_rad_s: 1000.0             # nominal full-command "speed" (see above)
rotor_min_rad_s: 0.0                # SIH: u in [0, 1]
thrust_coeff: 5.0e-6                # SIH_T_MAX / 1000^2 = 5.0 N per rotor at full command
torque_coeff: 1.0e-7                # SIH_Q_MAX / 1000^2 = 0.1 N m per rotor at full command
motor_tau_s: 0.05                   # SIH_T_TAU
drag_linear: [1.0, 1.0, 1.0]        # SIH_KDV N s/m
drag_angular: [0.025, 0.025, 0.025] # SIH_KDW N m s
