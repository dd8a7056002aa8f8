"""The plant's onboard flight controller: a PX4-like cascade position -> velocity -> attitude ->
rate -> mixer, with PX4's default-ish gains (read from the parameter table).

This is not the paper's controller: it is the autopilot's own cascade that the paper's companion
(Fig. 2, section 4.1: "Pixhawk running the attitude loop") sends its setpoints to. It follows PX4:

- ``PositionControl`` (mc_pos_control): ``v_sp = MPC_XY_P / MPC_Z_P * (p_sp - p) + v_ff``,
  constrained to the velocity limits; ``a_sp = P (v_sp - v) + integral - D v_dot + a_ff``;
  ``_accelerationControl``: body z from ``(-a_x, -a_y, g - a_z)``, tilt limited
  (MPC_TILTMAX_AIR), collective thrust ``(a_z hover / g - hover) / cos`` with ``hover`` =
  MPC_THR_HOVER (the autopilot's belief: a wrong value is compensated by the integrator, as on a
  real vehicle), vertical priority under MPC_THR_MAX, PX4's anti-windup. NaN fields of a setpoint
  are "not given" (PX4 trajectory_setpoint semantics).
- ``AttitudeControl`` (mc_att_control): tilt-priority reduced attitude with MC_YAW_WEIGHT, then
  ``rate_sp = P * 2 imag(canonical(q^-1 q_d))`` (the error quaternion in the body frame, the
  paper's eq. 20 in PX4's form) plus the yaw-rate feed-forward, limited to MC_*RATE_MAX.
- ``RateControl`` (mc_rate_control): PID on the body-rate error with the derivative on the
  measured rate, integrator limited, frozen on the ground. PX4's output is a normalised torque for
  its mixer; here it is mapped to angular acceleration with a fixed authority
  (:data:`TORQUE_AUTHORITY_RAD_S2`) and multiplied by the vehicle's inertia, so PX4's gains give
  the same closed-loop bandwidth on any vehicle file that has the torque for it, instead of being
  retuned per airframe; :func:`authority_warning` flags one that has not (the paper's textbook
  set, whose inertia is 60 times a real quadrotor's).
- Mixer: ``companion.core.mixer.Mixer`` (eq. 8 inverted, thrust priority over yaw).

Thrust: normalised collective thrust ``thrust_norm`` in [0, 1] is ``thrust_norm * max_thrust_n``
(times the battery's sag factor, see :mod:`hil.plant`), so hover sits at the vehicle's
``hover_thrust_norm`` (design.md's thrust map).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


# Normalised torque 1.0 -> angular acceleration (rad/s^2). With PX4's MC_ROLLRATE_P = 0.15 this
# is a rate-loop crossover near 15 rad/s, which is what PX4's defaults give an x500-size vehicle.
TORQUE_AUTHORITY_RAD_S2 = np.array([100.0, 100.0, 50.0])
_AUTH = tuple(float(v) for v in TORQUE_AUTHORITY_RAD_S2)
RATE_INTEGRATOR_LIMIT = 0.3          # PX4 MC_RR_INT_LIM (normalised torque)
THR_XY_MARGIN = 0.3                  # PX4 MPC_THR_XY_MARG
G = 9.80665                          # PX4 CONSTANTS_ONE_G (the controller's gravity)


# ----------------------------------------------------------------------------------------------
# PX4's position-control geometry (mc_pos_control/PositionControl/ControlMath.cpp), ported here so
# that the code playing PX4 shares none of its geometry with the companion it is checking.

_FLT_EPSILON = 1.1920929e-07


def limit_tilt_px4(bz_x: float, bz_y: float, bz_z: float, max_angle_rad: float) -> tuple[float, float, float]:
    """``ControlMath::limitTilt(body_unit, world_unit = (0, 0, 1), max_angle)``: the unit body z
    axis rotated towards NED down, in the plane it spans with it, until at most ``max_angle_rad``
    from it. PX4 rebuilds the vector in every case (cos(angle) down + sin(angle) along the
    horizontal rejection); a vector with no horizontal part (straight up or down) is tilted
    towards +x, as PX4 does (``rejection(0) = 1``)."""
    dot = bz_z
    angle = math.acos(min(max(dot, -1.0), 1.0))
    angle = min(angle, max_angle_rad)
    rx, ry, rz = bz_x, bz_y, bz_z - dot            # rejection = body - (body . world) world
    if rx * rx + ry * ry + rz * rz < _FLT_EPSILON:
        rx = 1.0
    n = math.sqrt(rx * rx + ry * ry + rz * rz)
    s, c = math.sin(angle) / n, math.cos(angle)
    return s * rx, s * ry, c + s * rz


def _quat_from_dcm(r) -> tuple[float, float, float, float]:
    """PX4 matrix ``Quaternion(const Dcm &R)``: the four-branch conversion on the largest of the
    trace and the diagonal (not made canonical; the attitude controller does that)."""
    t = r[0][0] + r[1][1] + r[2][2]
    if t > 0.0:
        t = math.sqrt(1.0 + t)
        w = 0.5 * t
        t = 0.5 / t
        return w, (r[2][1] - r[1][2]) * t, (r[0][2] - r[2][0]) * t, (r[1][0] - r[0][1]) * t
    if r[0][0] > r[1][1] and r[0][0] > r[2][2]:
        t = math.sqrt(1.0 + r[0][0] - r[1][1] - r[2][2])
        x = 0.5 * t
        t = 0.5 / t
        return (r[2][1] - r[1][2]) * t, x, (r[1][0] + r[0][1]) * t, (r[0][2] + r[2][0]) * t
    if r[1][1] > r[2][2]:
        t = math.sqrt(1.0 - r[0][0] + r[1][1] - r[2][2])
        y = 0.5 * t
        t = 0.5 / t
        return (r[0][2] - r[2][0]) * t, (r[1][0] + r[0][1]) * t, y, (r[2][1] + r[1][2]) * t
    t = math.sqrt(1.0 - r[0][0] - r[1][1] + r[2][2])
    z = 0.5 * t
    t = 0.5 / t
    return (r[1][0] - r[0][1]) * t, (r[0][2] + r[2][0]) * t, (r[2][1] + r[1][2]) * t, z


def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _unit(a):
    n = math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])
    return (a[0] / n, a[1] / n, a[2] / n)


def bodyz_to_attitude_px4(bz_x: float, bz_y: float, bz_z: float, yaw_sp: float) -> np.ndarray:
    """``ControlMath::bodyzToAttitude(body_z, yaw_sp)``: the attitude [w, x, y, z] whose body z
    axis is ``body_z`` (normalised; a zero vector counts as level) and whose body x axis is
    ``y_C x body_z`` with ``y_C = (-sin yaw, cos yaw, 0)`` (the yaw direction turned by +90 deg),
    flipped when upside down (nose kept to the front), and pointing down when the thrust lies in
    the horizontal plane; body y = body z x body x; R = [x y z] as columns."""
    body_z = (bz_x, bz_y, bz_z)
    if bz_x * bz_x + bz_y * bz_y + bz_z * bz_z < _FLT_EPSILON:
        body_z = (bz_x, bz_y, 1.0)
    body_z = _unit(body_z)
    y_c = (-math.sin(yaw_sp), math.cos(yaw_sp), 0.0)
    body_x = _cross(y_c, body_z)
    if body_z[2] < 0.0:
        body_x = (-body_x[0], -body_x[1], -body_x[2])
    if abs(body_z[2]) < 0.000001:
        body_x = (0.0, 0.0, 1.0)
    body_x = _unit(body_x)
    body_y = _cross(body_z, body_x)
    r = [[body_x[i], body_y[i], body_z[i]] for i in range(3)]
    return np.array(_quat_from_dcm(r))


def available_angular_accel_rad_s2(vehicle, allocation: np.ndarray) -> np.ndarray:
    """Angular acceleration (rad/s^2, per body axis) the rotors can give about hover: every rotor
    moved symmetrically by as much as it can both up and down from the hover speed.

    PX4's default gains, mapped through :data:`TORQUE_AUTHORITY_RAD_S2`, need about that authority
    (with margin) to fly without saturating; :func:`authority_warning` says when a vehicle lacks it.
    """
    w_h2 = vehicle.hover_rotor_speed_rad_s ** 2
    room = min(w_h2 - vehicle.rotor_min_rad_s ** 2, vehicle.rotor_max_rad_s ** 2 - w_h2)
    room = max(room, 0.0)
    torque = np.abs(allocation[1:, :]).sum(axis=1) * room
    return torque / np.asarray(vehicle.inertia, dtype=float)


def authority_warning(vehicle, allocation: np.ndarray) -> str:
    """A warning when the vehicle cannot give the angular acceleration PX4's gains ask for
    (e.g. the paper's textbook set, 60 times a real quadrotor's inertia), else ''."""
    avail = available_angular_accel_rad_s2(vehicle, allocation)
    need = 1.5 * TORQUE_AUTHORITY_RAD_S2
    short = [f"{axis} {avail[i]:.3g} rad/s^2" for i, axis in enumerate(("roll", "pitch"))
             if avail[i] < need[i]]
    if not short:
        return ""
    return (f"vehicle {vehicle.name}: available angular acceleration about hover is only "
            f"{', '.join(short)} where PX4's default gains here need about {need[0]:.0f}; the rate loop "
            f"will saturate and attitude manoeuvres may diverge (retune MC_*RATE_P / MC_*_P)")


@dataclass
class Gains:
    """The cascade's gains and limits, SI, converted once from the parameter table."""

    pos_p: np.ndarray
    vel_p: np.ndarray
    vel_i: np.ndarray
    vel_d: np.ndarray
    vel_max_xy: float
    vel_max_up: float
    vel_max_down: float
    tilt_max_rad: float
    thr_hover: float
    thr_min: float
    thr_max: float
    att_p: np.ndarray
    yaw_weight: float
    rate_p: list
    rate_i: list
    rate_d: list
    rate_max: np.ndarray

    @classmethod
    def from_params(cls, p) -> "Gains":
        d2r = math.pi / 180.0
        yaw_w = min(max(p["MC_YAW_WEIGHT"], 0.0), 1.0)
        # PX4 AttitudeControl::setProportionalGain: the yaw gain is divided by the yaw weight to
        # make up for the weight scaling the yaw error down
        yaw_p = p["MC_YAW_P"] / yaw_w if yaw_w > 1e-4 else p["MC_YAW_P"]
        return cls(
            pos_p=np.array([p["MPC_XY_P"], p["MPC_XY_P"], p["MPC_Z_P"]]),
            vel_p=np.array([p["MPC_XY_VEL_P_ACC"], p["MPC_XY_VEL_P_ACC"], p["MPC_Z_VEL_P_ACC"]]),
            vel_i=np.array([p["MPC_XY_VEL_I_ACC"], p["MPC_XY_VEL_I_ACC"], p["MPC_Z_VEL_I_ACC"]]),
            vel_d=np.array([p["MPC_XY_VEL_D_ACC"], p["MPC_XY_VEL_D_ACC"], p["MPC_Z_VEL_D_ACC"]]),
            vel_max_xy=p["MPC_XY_VEL_MAX"], vel_max_up=p["MPC_Z_VEL_MAX_UP"],
            vel_max_down=p["MPC_Z_VEL_MAX_DN"],
            tilt_max_rad=p["MPC_TILTMAX_AIR"] * d2r,
            thr_hover=p["MPC_THR_HOVER"], thr_min=p["MPC_THR_MIN"], thr_max=p["MPC_THR_MAX"],
            att_p=np.array([p["MC_ROLL_P"], p["MC_PITCH_P"], yaw_p]),
            yaw_weight=yaw_w,
            rate_p=[p["MC_ROLLRATE_P"], p["MC_PITCHRATE_P"], p["MC_YAWRATE_P"]],
            rate_i=[p["MC_ROLLRATE_I"], p["MC_PITCHRATE_I"], p["MC_YAWRATE_I"]],
            rate_d=[p["MC_ROLLRATE_D"], p["MC_PITCHRATE_D"], p["MC_YAWRATE_D"]],
            rate_max=np.array([p["MC_ROLLRATE_MAX"], p["MC_PITCHRATE_MAX"], p["MC_YAWRATE_MAX"]]) * d2r,
        )


class PositionControl:
    """PX4 ``PositionControl``: position/velocity/acceleration setpoint -> thrust vector."""

    def __init__(self, gains: Gains):
        self.gains = gains
        self.vel_int = np.zeros(3)
        self.vel_sp = np.zeros(3)
        self.acc_sp = np.zeros(3)
        self.acc_noise = np.zeros(3)     # the disturbance's white noise on this loop's output

    def reset(self) -> None:
        self.vel_int = np.zeros(3)

    def update(self, pos_sp, vel_sp_ff, acc_sp_ff, pos, vel, vel_dot, dt_s: float, landed: bool
               ) -> np.ndarray:
        """Return the normalised thrust vector (NED); NaN entries of a setpoint are not given."""
        g = self.gains
        # position -> velocity (PX4 _positionControl, _addIfNotNan)
        vel_from_pos = (pos_sp - pos) * g.pos_p
        v_sp = np.where(np.isfinite(vel_sp_ff),
                        np.where(np.isfinite(vel_from_pos), vel_sp_ff + vel_from_pos, vel_sp_ff),
                        vel_from_pos)
        vxy = math.hypot(v_sp[0], v_sp[1]) if np.isfinite(v_sp[:2]).all() else 0.0
        if vxy > g.vel_max_xy:
            v_sp[:2] *= g.vel_max_xy / vxy
        if math.isfinite(v_sp[2]):
            v_sp[2] = min(max(v_sp[2], -g.vel_max_up), g.vel_max_down)
        self.vel_sp = v_sp
        # velocity -> acceleration (PX4 _velocityControl)
        vel_error = v_sp - vel
        acc_from_vel = vel_error * g.vel_p + self.vel_int - vel_dot * g.vel_d
        acc = np.where(np.isfinite(acc_sp_ff),
                       np.where(np.isfinite(acc_from_vel), acc_sp_ff + acc_from_vel, acc_sp_ff),
                       acc_from_vel)
        acc = np.where(np.isfinite(acc), acc, 0.0) + self.acc_noise   # nothing given: no acceleration
        self.acc_sp = acc
        thr = self._acceleration_control(acc)
        # vertical anti-windup (PX4)
        ve = np.where(np.isfinite(vel_error), vel_error, 0.0)
        if (thr[2] >= -g.thr_min and ve[2] >= 0.0) or (thr[2] <= -g.thr_max and ve[2] <= 0.0):
            ve[2] = 0.0
        # saturation: vertical priority with a horizontal margin (PX4)
        thr_xy = math.hypot(thr[0], thr[1])
        thr_max2 = g.thr_max * g.thr_max
        allocated_xy = min(thr_xy, THR_XY_MARGIN)
        thr[2] = max(thr[2], -math.sqrt(max(thr_max2 - allocated_xy * allocated_xy, 0.0)))
        max_xy2 = thr_max2 - thr[2] * thr[2]
        max_xy = math.sqrt(max_xy2) if max_xy2 > 0.0 else 0.0
        if thr_xy > max_xy and thr_xy > 0.0:
            thr[0] *= max_xy / thr_xy
            thr[1] *= max_xy / thr_xy
        # horizontal tracking anti-windup (PX4)
        acc_xy_produced = thr[:2] * (G / g.thr_hover)
        arw_gain = 2.0 / g.vel_p[0]
        acc_xy = acc[:2]
        acc_limited = acc_xy_produced if float(acc_xy @ acc_xy) > float(acc_xy_produced @ acc_xy_produced) else acc_xy
        ve[:2] = ve[:2] - arw_gain * (acc_xy - acc_limited)
        if not landed:
            self.vel_int = self.vel_int + ve * g.vel_i * dt_s
            self.vel_int[2] = math.copysign(min(abs(self.vel_int[2]), G), self.vel_int[2])
        return thr

    def _acceleration_control(self, acc: np.ndarray) -> np.ndarray:
        g = self.gains
        z_specific_force = -G + acc[2]
        bz = np.array([-acc[0], -acc[1], -z_specific_force])
        n = float(np.linalg.norm(bz))
        bz = bz / n if n > 1e-9 else np.array([0.0, 0.0, 1.0])
        bx, by, bzz = limit_tilt_px4(bz[0], bz[1], bz[2], g.tilt_max_rad)
        bz = np.array([bx, by, bzz])
        thrust_ned_z = acc[2] * (g.thr_hover / G) - g.thr_hover
        cos_ned_body = max(bz[2], 1e-3)
        collective = min(thrust_ned_z / cos_ned_body, -g.thr_min)
        return bz * collective


def _qmul(a, b):
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw)


def _qconj(a):
    return (a[0], -a[1], -a[2], -a[3])


def _canonical(a):
    return a if a[0] >= 0.0 else (-a[0], -a[1], -a[2], -a[3])


def _body_z(q):
    """Third column of R(q): the body z axis in NED."""
    w, x, y, z = q
    return (2.0 * (w * y + x * z), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y))


def _quat_between(a, b):
    """The shortest rotation taking unit vector a to unit vector b (PX4 ``Quatf(src, dst)``)."""
    cx = a[1] * b[2] - a[2] * b[1]
    cy = a[2] * b[0] - a[0] * b[2]
    cz = a[0] * b[1] - a[1] * b[0]
    d = a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
    if d < -1.0 + 1e-6:
        # opposite: rotate by pi about any axis perpendicular to a
        px, py, pz = (0.0, a[2], -a[1]) if abs(a[0]) < 0.9 else (-a[2], 0.0, a[0])
        n = math.sqrt(px * px + py * py + pz * pz)
        return (0.0, px / n, py / n, pz / n)
    w = 1.0 + d
    n = math.sqrt(w * w + cx * cx + cy * cy + cz * cz)
    return (w / n, cx / n, cy / n, cz / n)


class AttitudeControl:
    """PX4 ``AttitudeControl::update``: attitude setpoint -> body-rate setpoint (plain floats)."""

    def __init__(self, gains: Gains):
        self.gains = gains

    def update(self, q, q_d, yawspeed_ff: float) -> np.ndarray:
        g = self.gains
        q = tuple(float(v) for v in q)
        q_d = tuple(float(v) for v in q_d)
        e_z = _body_z(q)
        e_z_d = _body_z(q_d)
        # reduced attitude: the shortest rotation taking the current thrust axis to the wanted one
        qd_red = _quat_between(e_z, e_z_d)
        if abs(qd_red[1]) > 1.0 - 1e-5 or abs(qd_red[2]) > 1.0 - 1e-5:
            qd_red = q_d                      # 180 degrees of tilt: use the full attitude
        else:
            qd_red = _qmul(qd_red, q)
        # mix the full and the reduced attitude with the yaw weight
        q_mix = _canonical(_qmul(_qconj(qd_red), q_d))
        w = min(max(q_mix[0], -1.0), 1.0)
        z = min(max(q_mix[3], -1.0), 1.0)
        q_mix = (math.cos(g.yaw_weight * math.acos(w)), 0.0, 0.0, math.sin(g.yaw_weight * math.asin(z)))
        q_target = _qmul(qd_red, q_mix)
        # error quaternion in the body frame, canonical (eq. 20 in PX4's form): no unwinding
        qe = _canonical(_qmul(_qconj(q), q_target))
        kp = g.att_p
        rx, ry, rz = 2.0 * qe[1] * kp[0], 2.0 * qe[2] * kp[1], 2.0 * qe[3] * kp[2]
        if math.isfinite(yawspeed_ff):
            # feed-forward yaw rate about the earth z axis, expressed in the body frame: R^T e_z
            # is the third row of R(q)
            w_, x_, y_, z_ = q
            rx += 2.0 * (x_ * z_ - w_ * y_) * yawspeed_ff
            ry += 2.0 * (w_ * x_ + y_ * z_) * yawspeed_ff
            rz += (1.0 - 2.0 * (x_ * x_ + y_ * y_)) * yawspeed_ff
        m = g.rate_max
        return np.array([min(max(rx, -m[0]), m[0]), min(max(ry, -m[1]), m[1]), min(max(rz, -m[2]), m[2])])


class _LowPass2p:
    """PX4 ``math::LowPassFilter2p`` (second-order Butterworth biquad) on three channels at once."""

    def __init__(self, sample_hz: float, cutoff_hz: float):
        fr = sample_hz / cutoff_hz
        ohm = math.tan(math.pi / fr)
        c = 1.0 + 2.0 * math.cos(math.pi / 4.0) * ohm + ohm * ohm
        self.b0 = ohm * ohm / c
        self.b1 = 2.0 * self.b0
        self.a1 = 2.0 * (ohm * ohm - 1.0) / c
        self.a2 = (1.0 - 2.0 * math.cos(math.pi / 4.0) * ohm + ohm * ohm) / c
        self.d = None                           # (d1, d2) per channel

    def apply(self, x0: float, x1: float, x2: float) -> tuple[float, float, float]:
        b0, b1, a1, a2 = self.b0, self.b1, self.a1, self.a2
        d = self.d
        if d is None:                           # PX4 reset(): start at the steady state of x
            k = 1.0 / (4.0 * b0)                # b0 + b1 + b2 = 4 b0
            d = [x0 * k, x0 * k, x1 * k, x1 * k, x2 * k, x2 * k]
        p1, p2, q1, q2, r1, r2 = d
        e0 = x0 - p1 * a1 - p2 * a2
        e1 = x1 - q1 * a1 - q2 * a2
        e2 = x2 - r1 * a1 - r2 * a2
        self.d = [e0, p1, e1, q1, e2, r1]
        return ((e0 + p2) * b0 + p1 * b1, (e1 + q2) * b0 + q1 * b1, (e2 + r2) * b0 + r1 * b1)


class RateControl:
    """PX4 ``RateControl``: body-rate PID (derivative on the measurement), normalised torque out.

    Optional input filtering as PX4's sensors/mc_rate_control do it (``filters``, Hz, 0 = off):
    the gyro low-passed at IMU_GYRO_CUTOFF (P and I), its derivative at IMU_DGYRO_CUTOFF (D, both
    second-order Butterworth), and the yaw torque through a first-order low pass at
    MC_YAW_TQ_CUTOFF."""

    def __init__(self, gains: Gains, filters: dict | None = None, rate_hz: float = 500.0):
        self.gains = gains
        self.integral = [0.0, 0.0, 0.0]
        self._last_rate = None
        self._filters = dict(filters or {})
        self._rate_hz = rate_hz
        self._make_filters()

    def _make_filters(self) -> None:
        f, hz = self._filters, self._rate_hz
        g = f.get("gyro_cutoff_hz", 0.0)
        d = f.get("dgyro_cutoff_hz", 0.0)
        y = f.get("yaw_torque_cutoff_hz", 0.0)
        self._gyro_lp = _LowPass2p(hz, g) if 0.0 < g < hz / 2 else None
        self._dgyro_lp = _LowPass2p(hz, d) if 0.0 < d < hz / 2 else None
        self._yaw_alpha = (1.0 - math.exp(-2.0 * math.pi * y / hz)) if y > 0.0 else None
        self._yaw_out = 0.0

    def reset(self) -> None:
        self.integral = [0.0, 0.0, 0.0]
        self._make_filters()

    def update(self, rate_sp, rate, dt_s: float, landed: bool) -> tuple[float, float, float]:
        g = self.gains
        raw = rate
        if self._gyro_lp is not None:
            rate = self._gyro_lp.apply(raw[0], raw[1], raw[2])
        # the derivative of the raw gyro, low-passed on its own (PX4's angular acceleration), or,
        # unfiltered, of the rate the P term sees
        src = raw if self._dgyro_lp is not None else rate
        last = self._last_rate if self._last_rate is not None else src
        self._last_rate = src
        deriv = ((src[0] - last[0]) / dt_s, (src[1] - last[1]) / dt_s, (src[2] - last[2]) / dt_s)
        if self._dgyro_lp is not None:
            deriv = self._dgyro_lp.apply(*deriv)
        kp, ki, kd = g.rate_p, g.rate_i, g.rate_d
        integ = self.integral
        out = [0.0, 0.0, 0.0]
        for i in (0, 1, 2):
            err = rate_sp[i] - rate[i]
            out[i] = kp[i] * err + integ[i] - kd[i] * deriv[i]
            if not landed:
                # PX4: integrate less as the error grows (i_factor), limit the integrator
                i_factor = 1.0 - (err * _I_FACTOR_SCALE) ** 2
                if i_factor > 0.0:
                    v = integ[i] + i_factor * ki[i] * err * dt_s
                    integ[i] = RATE_INTEGRATOR_LIMIT if v > RATE_INTEGRATOR_LIMIT else (
                        -RATE_INTEGRATOR_LIMIT if v < -RATE_INTEGRATOR_LIMIT else v)
        if self._yaw_alpha is not None:
            self._yaw_out += self._yaw_alpha * (out[2] - self._yaw_out)
            out[2] = self._yaw_out
        return out[0], out[1], out[2]


_I_FACTOR_SCALE = 1.0 / math.radians(400.0)


class Cascade:
    """Setpoint in, rotor speeds out. The autopilot chooses the level that it feeds:
    a position/velocity/acceleration setpoint, an attitude + thrust setpoint, or body rates + thrust.
    """

    def __init__(self, params_table, vehicle, mixer, px4: dict | None = None, rate_hz: float = 500.0):
        """``px4``: the scenario's ``px4`` block (``allocation``: ``torque_authority`` (default:
        normalised torque -> a fixed angular acceleration, :data:`TORQUE_AUTHORITY_RAD_S2`) or
        ``geometry`` (PX4's control allocation on the rotor geometry, :mod:`hil.px4_allocation`);
        the rate loop's filter cut-offs)."""
        px4 = dict(px4 or {})
        self.allocation = None
        if px4.get("allocation", "torque_authority") == "geometry":
            from hil.px4_allocation import ControlAllocation
            self.allocation = ControlAllocation(vehicle)
        self._filters = {k: px4.get(k, 0.0) for k in ("gyro_cutoff_hz", "dgyro_cutoff_hz", "yaw_torque_cutoff_hz")}
        self._rate_hz = rate_hz
        self.table = params_table
        self._version = -1
        self.vehicle = vehicle
        self.mixer = mixer
        self.inertia = np.array(vehicle.inertia, dtype=float)
        self._inertia_f = tuple(float(v) for v in self.inertia)
        self.gains = Gains.from_params(params_table)
        self.pos = PositionControl(self.gains)
        self.att = AttitudeControl(self.gains)
        self.rate = RateControl(self.gains, self._filters, rate_hz)
        self.refresh_gains()
        # current setpoints
        self.q_d = np.array([1.0, 0.0, 0.0, 0.0])
        self.thrust_norm = 0.0
        self.rate_sp = np.zeros(3)
        self.yawspeed_ff = float("nan")
        self.last_torque_norm = (0.0, 0.0, 0.0)
        self.level = "attitude"          # which setpoint the rate loop follows: "attitude" | "rates"

    def refresh_gains(self) -> None:
        if self.table.version != self._version:
            self.gains = Gains.from_params(self.table)
            self.pos.gains = self.att.gains = self.rate.gains = self.gains
            self._version = self.table.version

    def reset(self) -> None:
        self.pos.reset()
        self.rate.reset()

    # -- the three setpoint levels -------------------------------------------------------------
    def position_step(self, pos_sp, vel_sp, acc_sp, yaw_sp: float, yawspeed_sp: float,
                      pos, vel, vel_dot, yaw_now: float, dt_s: float, landed: bool) -> None:
        """Run the position/velocity loop; sets the attitude and thrust setpoints."""
        thr = self.pos.update(pos_sp, vel_sp, acc_sp, pos, vel, vel_dot, dt_s, landed)
        yaw = yaw_sp if math.isfinite(yaw_sp) else yaw_now
        n = float(np.linalg.norm(thr))
        bz = -thr / n if n > 1e-9 else np.array([0.0, 0.0, 1.0])
        self.q_d = bodyz_to_attitude_px4(bz[0], bz[1], bz[2], yaw)
        self.thrust_norm = n
        self.yawspeed_ff = yawspeed_sp
        self.level = "attitude"

    def set_attitude(self, q_d, thrust_norm: float, yawspeed_ff: float = float("nan")) -> None:
        self.q_d = np.asarray(q_d, dtype=float)
        self.thrust_norm = thrust_norm
        self.yawspeed_ff = yawspeed_ff
        self.level = "attitude"

    def attitude_step(self, q) -> None:
        self.rate_sp = self.att.update(q, self.q_d, self.yawspeed_ff)

    def set_rates(self, rate_sp, thrust_norm: float) -> None:
        self.rate_sp = np.clip(np.asarray(rate_sp, dtype=float), -self.gains.rate_max, self.gains.rate_max)
        self.thrust_norm = thrust_norm
        self.level = "rates"

    def rate_step(self, omega, dt_s: float, landed: bool, max_thrust_n: float
                  ) -> tuple[float, float, float, float]:
        """Rate PID + mixer: rotor speed command (4 floats, rad/s)."""
        u = self.rate.update(self.rate_sp, omega, dt_s, landed)
        self.last_torque_norm = u
        if self.allocation is not None:
            # PX4: motor commands from the normalised torque and thrust; thrust linear in the command
            c0, c1, c2, c3 = self.allocation.allocate(u[0], u[1], u[2], min(max(self.thrust_norm, 0.0), 1.0))
            v = self.vehicle
            wmax = v.rotor_max_rad_s
            factor = max_thrust_n / v.max_thrust_n          # the battery's sag
            # the rotor speed whose thrust is the command's fraction of the maximum (vehicle.py)
            if v.linear_thrust:
                k = wmax * factor
                return k * c0, k * c1, k * c2, k * c3
            sq = math.sqrt
            return wmax * sq(factor * c0), wmax * sq(factor * c1), wmax * sq(factor * c2), wmax * sq(factor * c3)
        ix, iy, iz = self._inertia_f
        a = _AUTH
        p, q, r = omega[0], omega[1], omega[2]
        # torque = I alpha + omega x I omega (the gyroscopic term is cancelled, as eq. 7 has it)
        tx = ix * a[0] * u[0] + (q * iz * r - r * iy * q)
        ty = iy * a[1] * u[1] + (r * ix * p - p * iz * r)
        tz = iz * a[2] * u[2] + (p * iy * q - q * ix * p)
        thrust_n = min(max(self.thrust_norm, 0.0), 1.0) * max_thrust_n
        return self.mixer.rotor_speeds_f(thrust_n, tx, ty, tz)
