"""External-force observer: the unmodelled specific force of eq. 7, estimated per NED axis.

The paper's translational model (eq. 7) is ``m a = R(q) [0, 0, -u1] + m g e_z - K v``. The outer
loop of Fig. 2 (:mod:`companion.core.position_loop`) knows the thrust term and gravity but not the
drag ``-K v`` (SIH's linear drag is 1.0 N s/m, four times the z410 file's), a wind, or a wrong
mass / thrust scale: it can only make them out of tracking error. This module estimates the sum of
everything eq. 7's thrust and gravity do not explain, as a specific force (m/s^2, NED)

    d = v' - a_T - g e_z,      a_T = -(u1 / m) z_b = -(thrust_norm g / hover) R(q) e_z

and the loop feeds ``-d`` forward into the wanted acceleration (``a = a_ref + u - d``).

It is a first-order velocity-based disturbance observer: each step predicts the velocity from the
last measured one, the thrust acceleration applied over the step (the normalised thrust sent,
along the measured attitude's ``-z_b``), gravity and the estimate,

    v_pred = v_{k-1} + (a_T + g e_z + d) dt,     d += (alpha / dt) (v_k - v_pred),

(``a_T`` the thrust acceleration that acted over the step),

with ``alpha = 1 - exp(-2 pi f_b dt)``: the estimate follows the measured residual acceleration
through a first-order low-pass of bandwidth ``f_b`` (``bandwidth_hz``), and the velocity is never
differentiated on its own. The innovation is taken only when a new velocity sample arrives
(``fresh``), over the whole interval since the last one (the thrust of each step in it summed):
telemetry slower than the loop (50 Hz against 100 Hz) is not mistaken for a force; after a gap
longer than ``max_gap_s`` (:data:`MAX_GAP_S`, 0.1 s) the sample only re-anchors the prediction.

Limits: the estimate moves at most ``rate_limit_m_s3 * dt`` per step (per vector, not per axis)
and its norm is clipped to ``limit_m_s2``; with ``frozen=True`` (the loop's output saturates: the
compensation cannot be realised and the residual is not a force) it keeps its value and only
re-anchors the prediction to the new velocity. ``reset()`` forgets everything (a new phase). With
``vertical=False`` the down axis is left at zero (the hover-thrust estimator owns it). Pure:
math only, plain floats, time as ``dt_s``.
"""
from __future__ import annotations

import math

from companion.core.errors import ParameterError


def thrust_accel(thrust_norm: float, hover_norm: float, g: float, qw: float, qx: float, qy: float,
                 qz: float) -> tuple[float, float, float]:
    """The thrust's acceleration (m/s^2, NED): ``thrust_norm g / hover`` along ``-z_b`` of the
    attitude ``q`` (body -> NED, need not be unit: it is normalised here)."""
    n2 = qw * qw + qx * qx + qy * qy + qz * qz
    s = thrust_norm * g / hover_norm / n2
    # the third column of R(q) times |q|^2
    return (-s * 2.0 * (qx * qz + qw * qy), -s * 2.0 * (qy * qz - qw * qx),
            -s * (qw * qw - qx * qx - qy * qy + qz * qz))


#: a velocity sample later than this after the last one only re-anchors the prediction: over a gap
#: in the telemetry (a link or a process stalled) when the samples were measured is not known well
#: enough, nor whether the thrust of each step in it was flown, for the innovation to be a force
MAX_GAP_S = 0.1


class ForceObserver:
    """See the module docstring. ``bandwidth_hz`` > 0, ``limit_m_s2`` >= 0, ``rate_limit_m_s3`` > 0.

    ``update`` returns the estimate ``(dx, dy, dz)`` (m/s^2, NED); ``estimate``, ``frozen`` and
    ``active`` (it has fused at least one velocity pair since the last reset) say where it is.
    """

    __slots__ = ("bandwidth_hz", "limit_m_s2", "rate_limit_m_s3", "vertical", "g", "max_gap_s",
                 "dx", "dy", "dz", "frozen", "active", "_prev", "_alpha_dt")

    def __init__(self, bandwidth_hz: float, limit_m_s2: float, rate_limit_m_s3: float, *,
                 vertical: bool = True, g: float = 9.80665, max_gap_s: float = MAX_GAP_S):
        for name, val, lo in (("bandwidth_hz", bandwidth_hz, 0.0), ("limit_m_s2", limit_m_s2, None),
                              ("rate_limit_m_s3", rate_limit_m_s3, 0.0), ("g", g, 0.0)):
            if isinstance(val, bool) or not isinstance(val, (int, float)) or not math.isfinite(val):
                raise ParameterError(name, "a finite number", val)
            if lo is not None and not val > lo:
                raise ParameterError(name, f"a number > {lo:g}", val)
        if not limit_m_s2 >= 0.0:
            raise ParameterError("limit_m_s2", "a number >= 0", limit_m_s2)
        self.bandwidth_hz = float(bandwidth_hz)
        self.limit_m_s2 = float(limit_m_s2)
        self.rate_limit_m_s3 = float(rate_limit_m_s3)
        self.vertical = bool(vertical)
        self.g = float(g)
        self.max_gap_s = float(max_gap_s)
        self._alpha_dt = (math.nan, math.nan)        # (dt_s, alpha / dt_s), computed once per dt
        self.reset()

    def reset(self) -> None:
        """Estimate zero, no previous velocity (the next update only anchors the prediction)."""
        self.dx = self.dy = self.dz = 0.0
        self.frozen = False
        self.active = False
        # (velocity of the last sample, thrust velocity change and time since it)
        self._prev: tuple[float, float, float, float, float, float, float] | None = None

    @property
    def estimate(self) -> tuple[float, float, float]:
        return self.dx, self.dy, self.dz

    def update(self, vx: float, vy: float, vz: float, ax: float, ay: float, az: float,
               dt_s: float, frozen: bool = False, fresh: bool = True) -> tuple[float, float, float]:
        """One step: the velocity measured now (m/s, NED) and the thrust acceleration (m/s^2, NED,
        :func:`thrust_accel`) that acted over the last ``dt_s`` (the thrust sent then, along the
        attitude measured now). ``fresh``: the velocity is a new sample (False: the telemetry has
        not changed since the last step; the step's thrust is accumulated and the innovation is
        taken over the whole interval when the next sample comes, so a slow or stalled stream is
        not mistaken for a force). ``frozen``: keep the estimate (only re-anchor the prediction to
        this velocity). A non-finite input resets the observer (nothing is fused)."""
        # one finite sum when all is well (a non-finite sum: each value looked at)
        if not (math.isfinite(vx + vy + vz + ax + ay + az + dt_s) and dt_s > 0.0) and not (
                math.isfinite(vx) and math.isfinite(vy) and math.isfinite(vz) and math.isfinite(ax)
                and math.isfinite(ay) and math.isfinite(az) and math.isfinite(dt_s) and dt_s > 0.0):
            self.reset()
            return 0.0, 0.0, 0.0
        prev = self._prev
        self.frozen = bool(frozen)
        if prev is None:
            self._prev = (vx, vy, vz, 0.0, 0.0, 0.0, 0.0)
            return self.dx, self.dy, self.dz
        pvx, pvy, pvz, sx, sy, sz, span = prev
        # the velocity change the thrust and gravity explain since the last sample, and the time
        sx, sy, sz, span = sx + ax * dt_s, sy + ay * dt_s, sz + (az + self.g) * dt_s, span + dt_s
        if not fresh:
            self._prev = (pvx, pvy, pvz, sx, sy, sz, span)
            return self.dx, self.dy, self.dz
        self._prev = (vx, vy, vz, 0.0, 0.0, 0.0, 0.0)
        if frozen or span > self.max_gap_s:
            return self.dx, self.dy, self.dz
        dx, dy, dz = self.dx, self.dy, self.dz
        if self._alpha_dt[0] != span:
            self._alpha_dt = (span, -math.expm1(-2.0 * math.pi * self.bandwidth_hz * span) / span)
        gain = self._alpha_dt[1]
        # the innovation: measured velocity minus the one predicted over the interval
        ix = vx - (pvx + sx + dx * span)
        iy = vy - (pvy + sy + dy * span)
        iz = vz - (pvz + sz + dz * span) if self.vertical else 0.0
        sx, sy, sz = gain * ix, gain * iy, gain * iz
        # rate limit (on the step as a vector), then the bound on the norm
        smax = self.rate_limit_m_s3 * span
        sn2 = sx * sx + sy * sy + sz * sz
        if sn2 > smax * smax:
            k = smax / math.sqrt(sn2)
            sx, sy, sz = sx * k, sy * k, sz * k
        dx, dy, dz = dx + sx, dy + sy, dz + sz
        n2 = dx * dx + dy * dy + dz * dz
        lim = self.limit_m_s2
        if n2 > lim * lim:
            k = lim / math.sqrt(n2)
            dx, dy, dz = dx * k, dy * k, dz * k
        self.dx, self.dy, self.dz = dx, dy, dz
        self.active = True
        return dx, dy, dz


class ForceObserverConfig:
    """The observer's settings (``configs/companion.yaml``'s ``outer_loop.force_observer`` without
    ``enabled``): what :meth:`build` makes a fresh :class:`ForceObserver` of."""

    __slots__ = ("bandwidth_hz", "limit_m_s2", "rate_limit_m_s3", "vertical")

    def __init__(self, bandwidth_hz: float = 3.0, limit_m_s2: float = 4.0,
                 rate_limit_m_s3: float = 20.0, vertical: bool = False):
        ForceObserver(bandwidth_hz, limit_m_s2, rate_limit_m_s3)        # checks the values
        self.bandwidth_hz = float(bandwidth_hz)
        self.limit_m_s2 = float(limit_m_s2)
        self.rate_limit_m_s3 = float(rate_limit_m_s3)
        self.vertical = bool(vertical)

    def build(self, g: float) -> ForceObserver:
        return ForceObserver(self.bandwidth_hz, self.limit_m_s2, self.rate_limit_m_s3,
                             vertical=self.vertical, g=g)

    def as_dict(self) -> dict:
        return {k: getattr(self, k) for k in self.__slots__}

    def __repr__(self) -> str:
        return f"ForceObserverConfig({self.as_dict()})"
