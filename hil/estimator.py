"""The autopilot's position estimate: what PX4's EKF2 makes of GPS and baro, between the truth and
everything that reads the vehicle's position (the onboard cascade and the telemetry).

Not an equation of the paper. The plant is held to PX4 SITL (SIH + EKF2), whose local position
estimate wanders slowly about SIH's truth (the px4-sih reference: std 0.11 / 0.20 / 0.30 m x / y / z,
autocorrelation down to 1/e after 4.8 / 4.2 / 8.0 s, under 0.4 % of the variance above 1 Hz).
The companion tracks that estimate, so the wander is part of what it fights; white noise added to
the telemetry would reach the same size by the wrong mechanism (most of its variance above 1 Hz).

The model, per axis (north and east from GPS, down from the baro, EKF2_HGT_REF = baro):

- the sensor: sampled at its rate (GPS ``gps_rate_hz``, baro ``baro_rate_hz``), reading
  ``truth + drift + white``; ``drift`` is a first-order Gauss-Markov process (a slow random walk
  pulled back to zero) of standard deviation ``*_drift_m`` and correlation time ``*_drift_tau_s``,
  the white noise has ``*_noise_m``;
- the fusion: a steady-state Kalman filter on (position, velocity), predicted at the control rate
  with the true acceleration plus accelerometer noise (an ideal IMU apart from that: the error of
  the strapdown is small next to the GPS's), corrected at each sample by the innovation with the
  gains of a second-order loop of natural frequency ``fusion_bandwidth_rad_s`` and damping 0.7 per
  second of data. That is the EKF's lag: the estimate follows a sensor step with a ~2 s settling.

Because the prediction uses the true acceleration, the estimate's error evolves on its own: the
class keeps the error (e_p, e_v) and the plant reports ``truth + error``. Seeded: one generator
for every draw, from the plant's seed.

The attitude estimate errs too (EKF2 against SIH in the reference: about 1 deg in roll and pitch,
a few degrees of heading, wandering over seconds): a small body-frame rotation, one Gauss-Markov
process per axis (``attitude_drift_deg``, ``attitude_drift_tau_s``), so that the estimated attitude
is ``q_true (x) exp(err / 2)``. The body rates are the gyro's, the truth.
"""
from __future__ import annotations

import math

import numpy as np

_DAMPING = 0.7


class Estimator:
    """Error state of the position estimate (3 axes NED): ``error_p`` m, ``error_v`` m/s."""

    def __init__(self, cfg: dict, rng: np.random.Generator):
        self.cfg = cfg
        self.enabled = bool(cfg["enabled"])
        self._rng = rng
        self.error_p = [0.0, 0.0, 0.0]
        self.error_v = [0.0, 0.0, 0.0]
        h = cfg["gps_drift_m"]
        self._drift_std = (float(h[0]), float(h[1]), float(cfg["baro_drift_m"]))
        self._drift_tau = (cfg["gps_drift_tau_s"], cfg["gps_drift_tau_s"], cfg["baro_drift_tau_s"])
        self._noise = (cfg["gps_noise_m"], cfg["gps_noise_m"], cfg["baro_noise_m"])
        self._period = (1.0 / cfg["gps_rate_hz"], 1.0 / cfg["gps_rate_hz"], 1.0 / cfg["baro_rate_hz"])
        self._acc_noise = cfg["accel_noise_m_s2"]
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
        self.error_q = _small_rotation(self.error_att)
        # start converged: the error at a draw near the drift
        self.error_p = list(self._drift)

    def reset(self) -> None:
        """The estimate restarted at the truth plus the current drift (a fresh EKF at rest)."""
        self.error_p = list(self._drift)
        self.error_v = [0.0, 0.0, 0.0]

    def update(self, t_s: float, dt_s: float) -> None:
        """Advance to plant time ``t_s`` (called at the control rate)."""
        if not self.enabled:
            return
        rng = self._rng
        ep, ev = self.error_p, self.error_v
        an = self._acc_noise
        for i in (0, 1, 2):
            # prediction: the error integrates the accelerometer's noise
            a = float(rng.normal(0.0, an)) if an > 0 else 0.0
            ep[i] += ev[i] * dt_s + 0.5 * a * dt_s * dt_s
            ev[i] += a * dt_s
            if t_s + 1e-9 < self._next[i]:
                continue
            period = self._period[i]
            self._next[i] = max(self._next[i] + period, t_s)
            # the sensor's drift moves on by one sample period (exact Gauss-Markov step)
            std, tau = self._drift_std[i], self._drift_tau[i]
            if std > 0:
                phi = math.exp(-period / tau)
                self._drift[i] = phi * self._drift[i] + std * math.sqrt(1.0 - phi * phi) * float(rng.normal())
            meas_err = self._drift[i] + (float(rng.normal(0.0, self._noise[i])) if self._noise[i] > 0 else 0.0)
            r = meas_err - ep[i]
            ep[i] += self._kp[i] * r
            ev[i] += self._kv[i] * r
        ea = self.error_att
        moved = False
        for i in (0, 1, 2):
            std = self._att_std[i]
            if std > 0:
                phi = math.exp(-dt_s / self._att_tau[i])
                ea[i] = phi * ea[i] + std * math.sqrt(1.0 - phi * phi) * float(rng.normal())
                moved = True
        if moved:
            self.error_q = _small_rotation(ea)
        self._t = t_s

    def attitude(self, q) -> tuple[float, float, float, float]:
        """The estimated attitude of the true one: q (x) error_q (body-frame error)."""
        aw, ax, ay, az = q
        bw, bx, by, bz = self.error_q
        return (aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw)


def _small_rotation(rv) -> tuple[float, float, float, float]:
    """The unit quaternion of a rotation vector (rad)."""
    a = math.sqrt(rv[0] * rv[0] + rv[1] * rv[1] + rv[2] * rv[2])
    if a < 1e-12:
        return (1.0, 0.5 * rv[0], 0.5 * rv[1], 0.5 * rv[2])
    s = math.sin(0.5 * a) / a
    return (math.cos(0.5 * a), s * rv[0], s * rv[1], s * rv[2])
