"""The autopilot's position estimate: what PX4's EKF2 makes of GPS and baro, between the truth and
everything that reads the vehicle's position (the onboard cascade and the telemetry).

Pure (numpy and math, time comes in as ``dt_s``), so both the plant (``hil/plant.py``, at its
250 Hz control tick) and the Monte-Carlo simulation (``companion.core.simulate``,
``estimator=...``, at the position-loop rate) run it: the tuning's set then ranks gains against
the same slow wander the plant's flights measure (docs/tuning.md). Its configuration is a plain
mapping of the keys of :data:`DEFAULTS` (the plant's scenario schema, ``hil/scenario.py``, takes
its defaults from there).

Not an equation of the paper. The plant is held to PX4 SITL (SIH + EKF2), whose local position
estimate wanders slowly about SIH's truth (the px4-sih reference: std 0.11 / 0.20 / 0.30 m x / y / z,
autocorrelation down to 1/e after 4.8 / 4.2 / 8.0 s, under 0.4 % of the variance above 1 Hz).
The companion tracks that estimate, so the wander is part of what it fights; white noise added to
the telemetry would reach the same size by the wrong mechanism (most of its variance above 1 Hz).

The sensors, per axis (north and east from GPS, down from the baro, EKF2_HGT_REF = baro): sampled
at their rates (GPS ``gps_rate_hz``, baro ``baro_rate_hz``), reading ``truth + drift + white``;
``drift`` is a first-order Gauss-Markov process (a slow random walk pulled back to zero) of standard
deviation ``*_drift_m`` and correlation time ``*_drift_tau_s``, the white noise has ``*_noise_m``.

Two fusions (``fusion``):

- ``loop``: a steady-state filter on (position, velocity) predicted with the true acceleration,
  corrected at each position sample with the gains of a second-order loop of natural frequency
  ``fusion_bandwidth_rad_s`` and damping 0.7 (the EKF's lag: a sensor step settles in ~2 s). The
  velocity estimate is then nearly the truth (a few cm/s).
- ``ekf2``: EKF2's structure. The prediction integrates the accelerometer rotated by the *estimated*
  attitude, so the attitude estimate's error ``d`` (below) turns the specific force ``f`` into a
  velocity error, ``(R d) x f`` per second, and the accelerometer's white noise
  (``accel_noise_m_s2``, body axes, per sample at ``imu_rate_hz``: SIH's 0.5 / 1.7 / 1.4 m/s^2 at
  250 Hz) integrates into it; GPS also measures the velocity (white noise ``gps_vel_noise_m_s``,
  SIH's GPS 0.06 / 0.077 / 0.158 m/s). Each axis is a Kalman filter on (position, velocity) with
  EKF2's measurement variances: GPS position ``max(EKF2_GPS_P_NOISE, eph)^2`` (``ekf_gps_pos_noise_m``
  0.9 m, SIH's eph), GPS velocity ``max(EKF2_GPS_V_NOISE, s_variance)^2`` (``ekf_gps_vel_noise_m_s``
  0.4 m/s, 1.5 times that vertically), baro ``EKF2_BARO_NOISE^2`` (``ekf_baro_noise_m`` 3.5 m), and a
  velocity process noise ``ekf_process_noise_m2_s3`` per axis: the density at which this two-state
  filter's covariance is the one EKF2 logs in the reference (``estimator_states``: velocity variance
  0.0095 / 0.0097 / 0.0072 m^2/s^2, position 0.042 / 0.042 / 0.087 m^2 against 6e-3 / 6e-3 / 2e-3
  here; EKF2_ACC_NOISE alone gives 1.2e-3, the rest is its attitude uncertainty). The velocity the
  companion is sent then errs nearly as PX4's does (reference: 0.17 / 0.27 / 0.16 m/s std,
  correlation times 3.4-3.8 s; here 0.15 / 0.16 / 0.15 at hover). Each GPS velocity innovation
  also levels the attitude estimate (EKF2's tilt correction, ``ekf_tilt_gain_rad_s_m``: the
  steady-state gain of a tilt / velocity / position filter with EKF2_GYR_NOISE and EKF2_ACC_NOISE).
  Used by the ``px4-sih`` scenario (``px4-sih-loop`` keeps ``loop``; docs/plant.md).

The filter keeps the error (e_p, e_v) and the plant reports ``truth + error``. Seeded: one generator
for every draw, from the plant's seed.

The attitude estimate errs too (EKF2 against SIH in the reference: about 1 deg in roll and pitch,
a few degrees of heading, wandering over seconds): a small body-frame rotation, one Gauss-Markov
process per axis (``attitude_drift_deg``, ``attitude_drift_tau_s``) about a constant bias
(``attitude_bias_deg``), so that the estimated attitude is ``q_true (x) exp(err / 2)``. EKF2's
heading on SIH is biased: +2.9, +2.4, +2.1 and +5.4 deg (mean in the air) in the reference's four
flights, so the px4-sih scenarios' yaw bias is their median, 2.7 deg; PX4 flies on the estimate, so the true
acceleration is turned by it, an error that rotates with the spiral and that no integrator
removes. (Roll and pitch biases, 0.4 / 0.7 deg, are left out: EKF2's accelerometer-bias states
absorb them.) The body rates are the gyro's, the truth.
"""
from __future__ import annotations

import math

import numpy as np

#: the configuration keys and their defaults (the plant's ``estimator`` section, hil/scenario.py:
#: off by default; ``enabled: true`` alone is the ``default`` scenario's loop estimator)
DEFAULTS: dict = {
    "enabled": False, "gps_rate_hz": 10.0, "gps_noise_m": 0.05, "gps_drift_m": [0.125, 0.22],
    "gps_drift_tau_s": 7.0, "baro_rate_hz": 20.0, "baro_noise_m": 0.1, "baro_drift_m": 0.45,
    "baro_drift_tau_s": 18.0, "fusion": "loop", "fusion_bandwidth_rad_s": 0.5,
    "gps_vel_noise_m_s": [0.06, 0.077, 0.158], "accel_noise_m_s2": [0.0, 0.0, 0.0],
    "imu_rate_hz": 250.0, "ekf_gps_pos_noise_m": 0.9, "ekf_gps_vel_noise_m_s": 0.4,
    "ekf_baro_noise_m": 3.5, "ekf_process_noise_m2_s3": [6e-3, 6e-3, 2e-3],
    "ekf_tilt_gain_rad_s_m": 0.00118, "attitude_drift_deg": [1.0, 1.0, 3.0],
    "attitude_bias_deg": [0.0, 0.0, 0.0], "attitude_drift_tau_s": [3.0, 3.0, 10.0],
}

_DAMPING = 0.7
_GRAVITY = 9.80665
_VERTICAL_VEL_SCALE = 1.5        # EKF2 fuses GNSS vertical velocity with 1.5 x the horizontal noise
_BLOCK = 4096                    # standard normals drawn at a time (one call per block, not per draw)


class Estimator:
    """Error state of the position estimate (3 axes NED): ``error_p`` m, ``error_v`` m/s."""

    def __init__(self, cfg: dict, rng: np.random.Generator):
        self.cfg = cfg
        self.enabled = bool(cfg["enabled"])
        self.ekf2 = cfg["fusion"] == "ekf2"
        self._rng = rng
        self.error_p = [0.0, 0.0, 0.0]
        self.error_v = [0.0, 0.0, 0.0]
        h = cfg["gps_drift_m"]
        self._drift_std = (float(h[0]), float(h[1]), float(cfg["baro_drift_m"]))
        self._drift_tau = (cfg["gps_drift_tau_s"], cfg["gps_drift_tau_s"], cfg["baro_drift_tau_s"])
        self._noise = (cfg["gps_noise_m"], cfg["gps_noise_m"], cfg["baro_noise_m"])
        self._period = (1.0 / cfg["gps_rate_hz"], 1.0 / cfg["gps_rate_hz"], 1.0 / cfg["baro_rate_hz"])
        self._acc_noise = tuple(float(v) for v in cfg["accel_noise_m_s2"])
        self._imu_dt = 1.0 / cfg["imu_rate_hz"]
        w = cfg["fusion_bandwidth_rad_s"]
        # per sample of rate f: k_p = 2 zeta w / f, k_v = w^2 / f (the continuous loop, discretised)
        self._kp = tuple(min(2.0 * _DAMPING * w * p, 1.0) for p in self._period)
        self._kv = tuple(w * w * p for p in self._period)
        # the drift starts at a draw from its stationary distribution (the EKF has run since boot)
        self._drift = [float(rng.normal(0.0, s)) if s > 0 else 0.0 for s in self._drift_std]
        self._next = [0.0, 0.0, 0.0]
        self._t = 0.0
        ad = cfg["attitude_drift_deg"]
        self._att_std = tuple(math.radians(float(v)) for v in ad)
        self._att_tau = tuple(float(v) for v in cfg["attitude_drift_tau_s"])
        self.error_att = [float(rng.normal(0.0, s)) if s > 0 else 0.0 for s in self._att_std]
        self._att_bias = tuple(math.radians(float(v)) for v in cfg["attitude_bias_deg"])
        self.error_q = _small_rotation(self._attitude_error())
        # start converged: the error at a draw near the drift
        self.error_p = list(self._drift)
        # ekf2: the measurement variances, the process noise, each axis's covariance (pp, pv, vv)
        gv = cfg["gps_vel_noise_m_s"]
        self._gps_vel_noise = (float(gv[0]), float(gv[1]), float(gv[2]))
        rv = cfg["ekf_gps_vel_noise_m_s"] ** 2
        self._r_pos = (cfg["ekf_gps_pos_noise_m"] ** 2, cfg["ekf_gps_pos_noise_m"] ** 2, cfg["ekf_baro_noise_m"] ** 2)
        self._r_vel = (rv, rv, rv * _VERTICAL_VEL_SCALE ** 2)
        self._q = tuple(float(v) for v in cfg["ekf_process_noise_m2_s3"])
        self._tilt_gain = float(cfg["ekf_tilt_gain_rad_s_m"])
        # the covariance starts where the sensors hold it (EKF2 has run since boot): a start at an
        # arbitrary 1 m^2 / 1 m^2/s^2 gave the first GPS velocity samples a gain near 1, a jump of
        # the velocity estimate at take-off that reads as a 5-7 m/s^2 acceleration
        self._cov = self._steady_covariance() if self.ekf2 else [[1.0, 0.0, 1.0] for _ in range(3)]
        self._cov_t = [0.0, 0.0, 0.0]
        self._next_gps_vel = 0.0
        self._v_true_prev = None
        self._z = rng.standard_normal(_BLOCK)
        self._zi = 0

    def _steady_covariance(self, span_s: float = 120.0) -> list[list[float]]:
        """Each axis's (pp, pv, vv) after ``span_s`` of the sensors' schedule (deterministic: the
        covariance does not depend on the measurements)."""
        out = []
        for i in (0, 1, 2):
            c = [1.0, 0.0, 1.0]
            period_p, period_v = self._period[i], self._period[0]
            t, tp, tv, q = 0.0, 0.0, 0.0, self._q[i]
            while t < span_s:
                t_next = min(tp, tv)
                dt = t_next - t
                pp, pv, vv = c
                c[:] = (pp + 2.0 * dt * pv + dt * dt * vv + q * dt ** 3 / 3.0,
                        pv + dt * vv + q * dt * dt / 2.0, vv + q * dt)
                t = t_next
                pp, pv, vv = c
                if tp <= t:
                    s = pp + self._r_pos[i]
                    c[:] = (pp - pp * pp / s, pv - pp * pv / s, vv - pv * pv / s)
                    tp += period_p
                    pp, pv, vv = c
                if tv <= t:
                    s = vv + self._r_vel[i]
                    c[:] = (pp - pv * pv / s, pv - pv * vv / s, vv - vv * vv / s)
                    tv += period_v
            out.append(c)
        return out

    def reset(self) -> None:
        """The estimate restarted at the truth plus the current drift (a fresh EKF at rest)."""
        self.error_p = list(self._drift)
        self.error_v = [0.0, 0.0, 0.0]
        self._v_true_prev = None

    def _normal(self) -> float:
        if self._zi >= _BLOCK:
            self._z = self._rng.standard_normal(_BLOCK)
            self._zi = 0
        z = self._z[self._zi]
        self._zi += 1
        return float(z)

    def update(self, t_s: float, dt_s: float, v_true=None, q_true=None) -> None:
        """Advance to plant time ``t_s`` (called at the control rate). ``ekf2`` needs the true
        velocity (NED, m/s) and attitude (body -> NED) to form the specific force."""
        if not self.enabled:
            return
        if self.ekf2:
            self._update_ekf2(t_s, dt_s, v_true, q_true)
            return
        ep, ev = self.error_p, self.error_v
        for i in (0, 1, 2):
            ep[i] += ev[i] * dt_s
            if t_s + 1e-9 < self._next[i]:
                continue
            period = self._period[i]
            self._next[i] = max(self._next[i] + period, t_s)
            r = self._drift_step(i, period) - ep[i]
            ep[i] += self._kp[i] * r
            ev[i] += self._kv[i] * r
        self._step_attitude(dt_s)
        self._t = t_s

    def _update_ekf2(self, t_s: float, dt_s: float, v_true, q_true) -> None:
        ep, ev = self.error_p, self.error_v
        # the true specific force (earth frame) from the true velocity's change over the tick
        if v_true is None or q_true is None:
            a_t = (0.0, 0.0, 0.0)
            r = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
        else:
            vp = self._v_true_prev
            a_t = (0.0, 0.0, 0.0) if vp is None else tuple((v_true[k] - vp[k]) / dt_s for k in (0, 1, 2))
            self._v_true_prev = (float(v_true[0]), float(v_true[1]), float(v_true[2]))
            r = _dcm(q_true)
        fx, fy, fz = a_t[0], a_t[1], a_t[2] - _GRAVITY
        # the attitude error (body frame) in the earth frame, crossed with the specific force
        d = self._attitude_error()
        dg = self.error_att
        dx = r[0][0] * d[0] + r[0][1] * d[1] + r[0][2] * d[2]
        dy = r[1][0] * d[0] + r[1][1] * d[1] + r[1][2] * d[2]
        dz = r[2][0] * d[0] + r[2][1] * d[1] + r[2][2] * d[2]
        acc = [dy * fz - dz * fy, dz * fx - dx * fz, dx * fy - dy * fx]
        # the accelerometer's white noise (body axes), its velocity increment over dt
        an = self._acc_noise
        if an[0] > 0 or an[1] > 0 or an[2] > 0:
            s = math.sqrt(self._imu_dt / dt_s)
            nb = (an[0] * s * self._normal(), an[1] * s * self._normal(), an[2] * s * self._normal())
            for k in (0, 1, 2):
                acc[k] += r[k][0] * nb[0] + r[k][1] * nb[1] + r[k][2] * nb[2]
        for i in (0, 1, 2):
            ep[i] += ev[i] * dt_s + 0.5 * acc[i] * dt_s * dt_s
            ev[i] += acc[i] * dt_s
        # position samples: GPS north / east, baro down
        for i in (0, 1, 2):
            if t_s + 1e-9 < self._next[i]:
                continue
            period = self._period[i]
            self._next[i] = max(self._next[i] + period, t_s)
            meas = self._drift_step(i, period)
            self._fuse(i, t_s, 0, meas, self._r_pos[i])
        # GPS velocity, with the GPS position
        if t_s + 1e-9 >= self._next_gps_vel:
            self._next_gps_vel = max(self._next_gps_vel + self._period[0], t_s)
            rv = [0.0, 0.0, 0.0]
            for i in (0, 1, 2):
                n = self._gps_vel_noise[i]
                rv[i] = self._fuse(i, t_s, 1, n * self._normal() if n > 0 else 0.0, self._r_vel[i])
            k = self._tilt_gain
            fn = math.sqrt(fx * fx + fy * fy + fz * fz)
            if k > 0 and fn > 1e-6:
                # the velocity innovation levels the attitude: d_earth += k (f / |f|) x innovation
                # moves the acceleration error (d x f) along the innovation (EKF2's tilt correction)
                ux, uy, uz = fx / fn, fy / fn, fz / fn
                ex, ey, ez = (k * (uy * rv[2] - uz * rv[1]), k * (uz * rv[0] - ux * rv[2]),
                              k * (ux * rv[1] - uy * rv[0]))
                for j in (0, 1, 2):             # into the body frame: R^T d_earth
                    dg[j] += r[0][j] * ex + r[1][j] * ey + r[2][j] * ez
        self._step_attitude(dt_s)
        self._t = t_s

    def _drift_step(self, i: int, period: float) -> float:
        std, tau = self._drift_std[i], self._drift_tau[i]
        if std > 0:
            phi = math.exp(-period / tau)
            self._drift[i] = phi * self._drift[i] + std * math.sqrt(1.0 - phi * phi) * self._normal()
        n = self._noise[i]
        return self._drift[i] + (n * self._normal() if n > 0 else 0.0)

    def _fuse(self, i: int, t_s: float, h: int, meas_err: float, r_var: float) -> float:
        """One scalar Kalman update of axis i's error (h 0: position, 1: velocity); the
        covariance is first predicted to t_s (constant-velocity model, white acceleration).
        Returns the innovation."""
        c = self._cov[i]
        dt = t_s - self._cov_t[i]
        if dt > 0:
            q = self._q[i]
            pp, pv, vv = c
            c[0] = pp + 2.0 * dt * pv + dt * dt * vv + q * dt ** 3 / 3.0
            c[1] = pv + dt * vv + q * dt * dt / 2.0
            c[2] = vv + q * dt
            self._cov_t[i] = t_s
        pp, pv, vv = c
        if h == 0:
            s = pp + r_var
            kp, kv = pp / s, pv / s
            innov = meas_err - self.error_p[i]
            c[0], c[1], c[2] = pp - kp * pp, pv - kp * pv, vv - kv * pv
        else:
            s = vv + r_var
            kp, kv = pv / s, vv / s
            innov = meas_err - self.error_v[i]
            c[0], c[1], c[2] = pp - kp * pv, pv - kp * vv, vv - kv * vv
        self.error_p[i] += kp * innov
        self.error_v[i] += kv * innov
        return innov

    def _step_attitude(self, dt_s: float) -> None:
        ea = self.error_att
        moved = False
        for i in (0, 1, 2):
            std = self._att_std[i]
            if std > 0:
                phi = math.exp(-dt_s / self._att_tau[i])
                ea[i] = phi * ea[i] + std * math.sqrt(1.0 - phi * phi) * self._normal()
                moved = True
        if moved or any(self._att_bias):
            self.error_q = _small_rotation(self._attitude_error())

    def _attitude_error(self) -> list[float]:
        """The attitude estimate's error (body frame, rad): its bias plus its wander."""
        b, e = self._att_bias, self.error_att
        return [b[0] + e[0], b[1] + e[1], b[2] + e[2]]

    def attitude(self, q) -> tuple[float, float, float, float]:
        """The estimated attitude of the true one: q (x) error_q (body-frame error)."""
        aw, ax, ay, az = q
        bw, bx, by, bz = self.error_q
        return (aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw)


def _dcm(q):
    """Rotation matrix (body -> NED) of a unit quaternion [w, x, y, z], as nested tuples."""
    w, x, y, z = float(q[0]), float(q[1]), float(q[2]), float(q[3])
    return ((1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
            (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
            (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)))


def _small_rotation(rv) -> tuple[float, float, float, float]:
    """The unit quaternion of a rotation vector (rad)."""
    a = math.sqrt(rv[0] * rv[0] + rv[1] * rv[1] + rv[2] * rv[2])
    if a < 1e-12:
        return (1.0, 0.5 * rv[0], 0.5 * rv[1], 0.5 * rv[2])
    s = math.sin(0.5 * a) / a
    return (math.cos(0.5 * a), s * rv[0], s * rv[1], s * rv[2])
