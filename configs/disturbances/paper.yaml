# The paper's disturbance (section 4.3 and section 2): white noise on the position and attitude
# control inputs from 15 s to 20 s, and a random square-wave wind. The paper gives no magnitudes;
# these are chosen to be visible in the tracking-error plots yet flyable by both vehicles:
#  - position noise 2 m/s^2 per axis, one draw per position step (100 Hz), added to the wanted
#    acceleration: about 0.2 g of jitter, the vehicle moves by a few centimetres;
#  - attitude noise 1 rad/s^2 per axis, one draw per attitude step (500 Hz), added to the attitude
#    controller's output: for the paper's vehicle (I = 1.25-2.5 kg m^2) that is 1.25-2.5 N m, about
#    a fifth of its 4.7 rad/s^2 of roll/pitch authority at half thrust, so its attitude visibly
#    shakes; 4 rad/s^2 threw the first paper vehicle (T/W 4.08, 3.2 rad/s^2) off eq. 21's spiral
#    in trial runs with a plain PID (errors > 100 m). On the yaw axis 1 rad/s^2 is about three
#    times the paper vehicle's 0.35 rad/s^2 of yaw authority: its heading, which it cannot hold on
#    eq. 21 anyway, drifts further while the noise lasts (the attitude loop corrects the thrust
#    axis first). A Z410 (I ~ 0.012) shrugs it off:
#    there the wind shows;
#  - square-wave wind 1-3 N, sign flipping every 2-5 s, in a horizontal direction drawn from the
#    seed, over the whole run: 0.5-1.5 m/s^2 on the 2 kg paper vehicle, up to 2.1 m/s^2 (12 deg of
#    tilt) on a 1.4 kg Z410.
notes: "paper: noise 15-20 s on both control inputs + modest random square-wave wind"
control_noise:
  t_start_s: 15.0
  t_end_s: 20.0
  sigma_pos_m_s2: 2.0
  sigma_att_rad_s2: 1.0
square_wind:
  amplitude_n: [1.0, 3.0]
  period_s: [2.0, 5.0]
  direction_ned: null
  t_start_s: 0.0
  t_end_s: null
