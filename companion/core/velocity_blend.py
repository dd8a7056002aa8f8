"""Velocity blend: the error rate of eq. 18 made of the rate of the position the loop tracks.

The outer law (eqs. 15-18, :mod:`companion.core.position_loop`) acts on the position error ``e =
p_ref - p`` and its rate ``e' = v_ref - v``, with ``p`` and ``v`` the autopilot's estimate. An
estimator does not keep its velocity the derivative of its position: each GPS or baro sample
corrects both by different gains (PX4's EKF2 on the px4-sih reference: ``dp/dt - v`` has a
standard deviation of 0.17 / 0.25 / 0.10 m/s x / y / z even averaged over 1 s, and its velocity
errs against the truth by 0.19 / 0.28 / 0.13 m/s while its position errs by 0.12 / 0.19 / 0.18 m).
The estimate's position then moves by an amount its velocity does not show: the proportional and
integral terms see that motion as error, the rate terms (the derivative and the S-plane term) do
not, and resist the very correction the position asks for. The loop tracks such a position
disturbance ``w`` with the error ``(s^2 + k_d s) / (s^2 + k_d s + k_p) w`` (a PD on a double
integrator); with the rate of the tracked position in ``e'`` it is ``s^2 / (...) w``, smaller by
``k_d / s`` at low frequency.

This module gives the loop that rate: a complementary blend, the telemetry velocity above
``1 / tau_s`` and the position's own rate below,

    v_b = v + r,     r = F (dp/dt - v),     F = 1 / (1 + tau_s s)

computed on the position samples (``fresh``: a new LOCAL_POSITION_NED): the residual over the
interval since the last sample, ``(p_k - p_{k-1}) / T - (v_k + v_{k-1}) / 2`` (the velocity's
trapezoid), low-passed with ``alpha = 1 - exp(-T / tau_s)``. Where the estimate is consistent
(the ArduPilot personality, a vehicle whose velocity integrates to its position) ``r`` is zero
and the loop is the paper's. ``|r|`` is bounded by ``limit_m_s``; a sample whose residual is
over :data:`JUMP_M_S` (a position reset of the estimator: a jump, not a rate) or that comes more
than ``max_gap_s`` after the last only re-anchors.
The force observer (:mod:`companion.core.force_observer`) keeps the telemetry velocity: ``r`` is
no force. Pure: math only, plain floats, time as ``dt_s``.
"""
from __future__ import annotations

import math

from companion.core.errors import ParameterError

#: a position sample later than this after the last one only re-anchors the residual
MAX_GAP_S = 0.1
#: a sample whose residual rate is larger than this (m/s, its norm) is a jump, not a rate: an
#: estimator's reset, or the first real sample after a made-up one; it only re-anchors. A GPS
#: correction is far below it (EKF2's at 0.2 m of innovation and 10 Hz moves the position by
#: about 1.5 cm per sample, 0.7 m/s over a 50 Hz telemetry interval)
JUMP_M_S = 5.0


class VelocityBlend:
    """See the module docstring. ``tau_s`` > 0, ``limit_m_s`` >= 0. ``update`` returns the
    blended velocity; ``residual`` is the last ``r`` (m/s NED, the flight log's)."""

    __slots__ = ("tau_s", "limit_m_s", "max_gap_s", "rx", "ry", "rz", "_prev", "_alpha")

    def __init__(self, tau_s: float, limit_m_s: float = 1.0, max_gap_s: float = MAX_GAP_S):
        for name, val in (("tau_s", tau_s), ("limit_m_s", limit_m_s), ("max_gap_s", max_gap_s)):
            if isinstance(val, bool) or not isinstance(val, (int, float)) or not math.isfinite(val):
                raise ParameterError(name, "a finite number", val)
        if not tau_s > 0.0:
            raise ParameterError("tau_s", "a number > 0", tau_s)
        if not limit_m_s >= 0.0:
            raise ParameterError("limit_m_s", "a number >= 0", limit_m_s)
        self.tau_s = float(tau_s)
        self.limit_m_s = float(limit_m_s)
        self.max_gap_s = float(max_gap_s)
        self._alpha = (math.nan, math.nan)          # (span, alpha) computed once per span
        self.reset()

    def reset(self) -> None:
        """No residual, no previous sample (the next one only anchors)."""
        self.rx = self.ry = self.rz = 0.0
        # (position, velocity of the last sample, time since it)
        self._prev: tuple | None = None

    @property
    def residual(self) -> tuple[float, float, float]:
        return self.rx, self.ry, self.rz

    def update(self, p, v, dt_s: float, fresh: bool = True) -> tuple[float, float, float]:
        """The blended velocity for the position ``p`` and velocity ``v`` (3 floats each, NED) of
        the telemetry now; ``fresh``: they are a new sample (else the step only counts ``dt_s``).
        A non-finite input resets (the telemetry velocity goes through as it is)."""
        px, py, pz = p
        vx, vy, vz = v
        # one finite sum when all is well (a non-finite sum: each value looked at)
        if not (math.isfinite(px + py + pz + vx + vy + vz + dt_s) and dt_s > 0.0) and not (
                math.isfinite(px) and math.isfinite(py) and math.isfinite(pz) and math.isfinite(vx)
                and math.isfinite(vy) and math.isfinite(vz) and math.isfinite(dt_s) and dt_s > 0.0):
            self.reset()
            return vx, vy, vz
        prev = self._prev
        if prev is None:
            self._prev = (px, py, pz, vx, vy, vz, 0.0)
            return vx + self.rx, vy + self.ry, vz + self.rz
        span = prev[6] + dt_s
        if not fresh:
            self._prev = prev[:6] + (span,)
            return vx + self.rx, vy + self.ry, vz + self.rz
        self._prev = (px, py, pz, vx, vy, vz, 0.0)
        if span <= self.max_gap_s:
            if self._alpha[0] != span:
                self._alpha = (span, -math.expm1(-span / self.tau_s))
            a = self._alpha[1]
            qx, qy, qz, ux, uy, uz, _ = prev
            ex = (px - qx) / span - 0.5 * (vx + ux)
            ey = (py - qy) / span - 0.5 * (vy + uy)
            ez = (pz - qz) / span - 0.5 * (vz + uz)
            if ex * ex + ey * ey + ez * ez > JUMP_M_S * JUMP_M_S:
                return vx + self.rx, vy + self.ry, vz + self.rz
            rx = self.rx + a * (ex - self.rx)
            ry = self.ry + a * (ey - self.ry)
            rz = self.rz + a * (ez - self.rz)
            n2 = rx * rx + ry * ry + rz * rz
            lim = self.limit_m_s
            if n2 > lim * lim:
                k = lim / math.sqrt(n2)
                rx, ry, rz = rx * k, ry * k, rz * k
            self.rx, self.ry, self.rz = rx, ry, rz
        return vx + self.rx, vy + self.ry, vz + self.rz


class VelocityBlendConfig:
    """``outer_loop.velocity_blend`` without ``enabled``: what :meth:`build` makes a fresh
    :class:`VelocityBlend` of."""

    __slots__ = ("tau_s", "limit_m_s")

    def __init__(self, tau_s: float = 0.3, limit_m_s: float = 1.0):
        VelocityBlend(tau_s, limit_m_s)                 # checks the values
        self.tau_s = float(tau_s)
        self.limit_m_s = float(limit_m_s)

    def build(self) -> VelocityBlend:
        return VelocityBlend(self.tau_s, self.limit_m_s)

    def as_dict(self) -> dict:
        return {k: getattr(self, k) for k in self.__slots__}

    def __repr__(self) -> str:
        return f"VelocityBlendConfig({self.as_dict()})"
