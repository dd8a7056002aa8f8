"""Telemetry the plant streams, at PX4 SITL's rates on its onboard link, and the builders of each
message from the plant's state (with the scenario's sensor noise).

Not an equation of the paper; the attitude is sent as the unit quaternion of eqs. 3-5 (ATTITUDE_QUATERNION
q1..q4 = w, x, y, z, body FRD -> NED) and as its ZYX Euler angles (ATTITUDE, eq. 4).

Default rates (Hz): HEARTBEAT 1, ATTITUDE_QUATERNION 100, ATTITUDE 100, LOCAL_POSITION_NED 30,
ODOMETRY 30, GLOBAL_POSITION_INT 50, ATTITUDE_TARGET 10, SYS_STATUS 5, EXTENDED_SYS_STATE 5,
GPS_RAW_INT 5, ALTITUDE 10, VFR_HUD 4, BATTERY_STATUS 1, HOME_POSITION 0.5. SET_MESSAGE_INTERVAL
changes any of them (-1 off, 0 default) and REQUEST_MESSAGE sends one at once (also
AUTOPILOT_VERSION, which is never streamed).
"""
from __future__ import annotations

import math

import numpy as np

from companion.core import quaternion as quat
from pymavlink.dialects.v20 import common as mavlink

M = mavlink

DEFAULT_RATES_HZ: dict[int, float] = {
    M.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 100.0,
    M.MAVLINK_MSG_ID_ATTITUDE: 100.0,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 30.0,
    M.MAVLINK_MSG_ID_ODOMETRY: 30.0,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 50.0,
    M.MAVLINK_MSG_ID_ATTITUDE_TARGET: 10.0,
    M.MAVLINK_MSG_ID_SYS_STATUS: 5.0,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 5.0,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: 5.0,
    M.MAVLINK_MSG_ID_ALTITUDE: 10.0,
    M.MAVLINK_MSG_ID_VFR_HUD: 4.0,
    M.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
    M.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
}

# Sensors reported present, enabled and healthy (MAVSDK's health flags read these bits).
_SENSORS = (M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL | M.MAV_SYS_STATUS_SENSOR_3D_MAG
            | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE | M.MAV_SYS_STATUS_SENSOR_GPS
            | M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL | M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
            | M.MAV_SYS_STATUS_SENSOR_YAW_POSITION | M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
            | M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
            | M.MAV_SYS_STATUS_AHRS | M.MAV_SYS_STATUS_SENSOR_BATTERY)
_POSITION_SENSORS = M.MAV_SYS_STATUS_SENSOR_GPS | M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL

EARTH_RADIUS_M = 6371000.0

CAPABILITIES = (M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | M.MAV_PROTOCOL_CAPABILITY_FLIGHT_TERMINATION | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT)


class Telemetry:
    """Schedules and builds the streamed messages of one plant."""

    def __init__(self, plant, sensor_noise: dict, rng: np.random.Generator, rate_overrides: dict | None = None):
        self.plant = plant
        self._rng = rng
        self.noise = sensor_noise
        self._noisy = any(float(v) > 0 for v in sensor_noise.values())
        self._default = dict(DEFAULT_RATES_HZ)
        if rate_overrides:
            self._default.update(rate_overrides)
        self._interval_s: dict[int, float] = {}
        self._next_s: dict[int, float] = {}
        for msg_id, hz in self._default.items():
            self._set_rate(msg_id, hz)
        self._builders = {
            M.MAVLINK_MSG_ID_HEARTBEAT: self.heartbeat,
            M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: self.attitude_quaternion,
            M.MAVLINK_MSG_ID_ATTITUDE: self.attitude,
            M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self.local_position_ned,
            M.MAVLINK_MSG_ID_ODOMETRY: self.odometry,
            M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self.global_position_int,
            M.MAVLINK_MSG_ID_ATTITUDE_TARGET: self.attitude_target,
            M.MAVLINK_MSG_ID_SYS_STATUS: self.sys_status,
            M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self.extended_sys_state,
            M.MAVLINK_MSG_ID_GPS_RAW_INT: self.gps_raw_int,
            M.MAVLINK_MSG_ID_ALTITUDE: self.altitude,
            M.MAVLINK_MSG_ID_VFR_HUD: self.vfr_hud,
            M.MAVLINK_MSG_ID_BATTERY_STATUS: self.battery_status,
            M.MAVLINK_MSG_ID_HOME_POSITION: self.home_position,
            M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self.autopilot_version,
        }
        self._sample_t = -1.0
        self._sample: tuple | None = None

    # ------------------------------------------------------------------------------- scheduling
    def _set_rate(self, msg_id: int, hz: float) -> None:
        if hz <= 0:
            self._interval_s.pop(msg_id, None)
            self._next_s.pop(msg_id, None)
            self._next_any = self.plant.t_s
            return
        self._interval_s[msg_id] = 1.0 / hz
        self._next_s.setdefault(msg_id, self.plant.t_s)
        self._next_any = self.plant.t_s

    def streaming_ids(self) -> list[int]:
        return list(self._interval_s)

    def rate_hz(self, msg_id: int) -> float:
        iv = self._interval_s.get(msg_id)
        return 0.0 if iv is None else 1.0 / iv

    def can_build(self, msg_id: int) -> bool:
        return msg_id in self._builders

    def set_interval(self, msg_id: int, interval_us: float) -> tuple[bool, str]:
        """SET_MESSAGE_INTERVAL: -1 stop, 0 default, > 0 the interval in microseconds."""
        if msg_id not in self._builders or msg_id == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return False, f"SET_MESSAGE_INTERVAL: message {msg_id} cannot be streamed"
        if not math.isfinite(interval_us):
            return False, "SET_MESSAGE_INTERVAL: interval must be finite"
        if interval_us < 0:
            self._set_rate(msg_id, 0.0)
        elif interval_us == 0:
            self._set_rate(msg_id, self._default.get(msg_id, 0.0))
        else:
            hz = min(1e6 / interval_us, 500.0)
            self._interval_s.pop(msg_id, None)
            self._set_rate(msg_id, hz)
        return True, ""

    def send_interval(self, msg_id: int) -> None:
        iv = self._interval_s.get(msg_id)
        interval_us = -1 if iv is None else int(round(iv * 1e6))
        self.plant.send(self.plant.mav.message_interval_encode(msg_id, interval_us))

    def send_now(self, msg_id: int) -> None:
        self.plant.send(self._builders[msg_id]())

    def due(self, t_s: float) -> None:
        """Send every stream that is due at plant time t_s."""
        if t_s + 1e-9 < self._next_any:
            return
        nxt = self._next_s
        for msg_id, when in nxt.items():
            if t_s + 1e-9 >= when:
                iv = self._interval_s[msg_id]
                # keep the phase; skip missed slots instead of bursting after a stall
                when += iv
                if when < t_s:
                    when = t_s + iv
                nxt[msg_id] = when
                self.plant.send(self._builders[msg_id]())
        self._next_any = min(nxt.values()) if nxt else float("inf")

    # -------------------------------------------------------------------------------- sensors
    def _measured(self):
        """(p, v, q, omega) as the autopilot's estimator reports them; one noise draw per instant."""
        plant = self.plant
        t = plant.t_s
        if self._sample_t == t and self._sample is not None:
            return self._sample
        x = plant.x
        if plant.estimator.enabled:
            # the autopilot's estimate (hil/estimator.py): the truth plus its error now
            ep, ev = plant.estimator.error_p, plant.estimator.error_v
            p0 = (x[0] + ep[0], x[1] + ep[1], x[2] + ep[2])
            v0 = (x[3] + ev[0], x[4] + ev[1], x[5] + ev[2])
            q0 = plant.estimator.attitude(x[6:10])
        else:
            p0, v0, q0 = tuple(x[0:3]), tuple(x[3:6]), tuple(x[6:10])
        if not self._noisy:
            # plain tuples: every builder indexes them, and this runs ~300 times a second
            self._sample_t = t
            self._sample = (p0, v0, q0, tuple(x[10:13]))
            return self._sample
        p = np.array(p0)
        v = np.array(v0)
        q = np.array(q0)
        w = np.array(x[10:13])
        n = self.noise
        rng = self._rng
        if n["position_m"] > 0:
            p = p + rng.normal(0.0, n["position_m"], 3)
        if n["velocity_m_s"] > 0:
            v = v + rng.normal(0.0, n["velocity_m_s"], 3)
        if n["attitude_rad"] > 0:
            q = quat.qnormalize(quat.qmul(q, quat.from_rotation_vector(rng.normal(0.0, n["attitude_rad"], 3))))
        if n["gyro_rad_s"] > 0:
            w = w + rng.normal(0.0, n["gyro_rad_s"], 3)
        self._sample_t = t
        self._sample = (p, v, q, w)
        return self._sample

    @property
    def _ms(self) -> int:
        return int(self.plant.t_s * 1000.0) & 0xFFFFFFFF

    @property
    def _us(self) -> int:
        return int(self.plant.t_s * 1e6)

    # ------------------------------------------------------------------------------- builders
    def heartbeat(self):
        ap = self.plant.autopilot
        return self.plant.mav.heartbeat_encode(M.MAV_TYPE_QUADROTOR, ap.autopilot_type, ap.base_mode,
                                               ap.custom_mode, ap.system_status, 3)

    def attitude_quaternion(self):
        _, _, q, w = self._measured()
        return self.plant.mav.attitude_quaternion_encode(self._ms, q[0], q[1], q[2], q[3], w[0], w[1], w[2],
                                                         (0.0, 0.0, 0.0, 0.0))

    def attitude(self):
        _, _, q, w = self._measured()
        roll, pitch, yaw = quat.to_euler(q)
        return self.plant.mav.attitude_encode(self._ms, roll, pitch, yaw, w[0], w[1], w[2])

    def local_position_ned(self):
        p, v, _, _ = self._measured()
        return self.plant.mav.local_position_ned_encode(self._ms, p[0], p[1], p[2], v[0], v[1], v[2])

    def odometry(self):
        p, v, q, w = self._measured()
        v_body = quat.rotate_inverse(q, v)
        nan_cov = [float("nan")] + [0.0] * 20
        return self.plant.mav.odometry_encode(self._us, M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_FRD,
                                              p[0], p[1], p[2], list(q), v_body[0], v_body[1], v_body[2],
                                              w[0], w[1], w[2], nan_cov, nan_cov, 0,
                                              M.MAV_ESTIMATOR_TYPE_GPS_INS, 100)

    def global_position_int(self):
        p, v, q, _ = self._measured()
        plant = self.plant
        lat, lon, alt = plant.global_from_ned(p)
        rel = plant.home_ned[2] - p[2]
        hdg = int(round(math.degrees(quat.yaw_of(q)) % 360.0 * 100.0)) % 36000
        return plant.mav.global_position_int_encode(
            self._ms, int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000.0)),
            int(round(rel * 1000.0)), _i16(v[0] * 100.0), _i16(v[1] * 100.0), _i16(v[2] * 100.0), hdg)

    def attitude_target(self):
        cas = self.plant.cascade
        r = cas.rate_sp
        q = cas.q_d
        return self.plant.mav.attitude_target_encode(self._ms, 0, list(q), r[0], r[1], r[2],
                                                     min(max(cas.thrust_norm, 0.0), 1.0))

    def sys_status(self):
        plant = self.plant
        health = _SENSORS
        if not plant.position_valid():
            health &= ~_POSITION_SENSORS
        if plant.autopilot.arm_checks_pass():
            health |= M.MAV_SYS_STATUS_PREARM_CHECK
        present = _SENSORS | M.MAV_SYS_STATUS_PREARM_CHECK
        b = plant.battery
        return plant.mav.sys_status_encode(present, present, health, 250, int(b.voltage_v * 1000.0),
                                           int(b.current_a * 100.0), int(round(b.remaining * 100.0)),
                                           0, 0, 0, 0, 0, 0)

    def extended_sys_state(self):
        return self.plant.mav.extended_sys_state_encode(M.MAV_VTOL_STATE_UNDEFINED,
                                                        self.plant.autopilot.landed_state)

    def gps_raw_int(self):
        plant = self.plant
        p, v, _, _ = self._measured()
        lat, lon, alt = plant.global_from_ned(p)
        valid = plant.position_valid()
        fix = M.GPS_FIX_TYPE_3D_FIX if valid else M.GPS_FIX_TYPE_NO_FIX
        vel = int(round(math.hypot(v[0], v[1]) * 100.0))
        cog = int(round(math.degrees(math.atan2(v[1], v[0])) % 360.0 * 100.0)) if vel > 10 else 0
        return plant.mav.gps_raw_int_encode(self._us, fix, int(round(lat * 1e7)), int(round(lon * 1e7)),
                                            int(round(alt * 1000.0)), 80 if valid else 9999,
                                            120 if valid else 9999, min(vel, 65534), cog % 36000,
                                            12 if valid else 0)

    def altitude(self):
        p, _, _, _ = self._measured()
        plant = self.plant
        amsl = plant.home_alt_m + (plant.home_ned[2] - p[2])
        local = -p[2]
        rel = plant.home_ned[2] - p[2]
        clearance = -p[2]            # flat ground at z = 0
        return plant.mav.altitude_encode(self._us, local, amsl, local, rel, float("nan"), clearance)

    def vfr_hud(self):
        p, v, q, _ = self._measured()
        plant = self.plant
        gs = math.hypot(v[0], v[1])
        hdg = int(round(math.degrees(quat.yaw_of(q)) % 360.0)) % 360
        thr = int(round(min(max(plant.cascade.thrust_norm, 0.0), 1.0) * 100))
        return plant.mav.vfr_hud_encode(gs, gs, hdg, thr, plant.home_alt_m - p[2], -v[2])

    def battery_status(self):
        b = self.plant.battery
        cells = b.cells
        cell_mv = int(b.voltage_v / cells * 1000.0)
        voltages = [cell_mv if i < cells else 65535 for i in range(10)]
        return self.plant.mav.battery_status_encode(
            0, M.MAV_BATTERY_FUNCTION_ALL, M.MAV_BATTERY_TYPE_LIPO, 2500, voltages,
            int(b.current_a * 100.0), int(b.consumed_mah), -1, int(round(b.remaining * 100.0)), 0,
            M.MAV_BATTERY_CHARGE_STATE_OK if b.remaining > 0.2 else M.MAV_BATTERY_CHARGE_STATE_LOW)

    def home_position(self):
        plant = self.plant
        h = plant.home_ned
        return plant.mav.home_position_encode(int(round(plant.home_lat_deg * 1e7)),
                                              int(round(plant.home_lon_deg * 1e7)),
                                              int(round(plant.home_alt_m * 1000.0)), h[0], h[1], h[2],
                                              [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, self._us)

    def autopilot_version(self):
        plant = self.plant
        caps = CAPABILITIES | (M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE if plant.params.bytewise
                               else M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST)
        return plant.mav.autopilot_version_encode(caps, plant.autopilot.flight_sw_version, 0, 0, 0,
                                                  [0] * 8, [0] * 8, [0] * 8, 0x26AC, 0x0011,
                                                  plant.uid, [0] * 18)


def _i16(x: float) -> int:
    return int(max(-32767, min(32767, round(x))))
