"""Reference trajectories with analytic position, velocity and acceleration
(and jerk: ``jerk_f``) in NED: the paper's
eq. 21 spiral and friends (circle, figure-8, hover).

Eq. 21, in the paper's z-up earth frame::

    x_d = 100 cos(t/2),  y_d = 100 sin(t/2),  z_d = 20 + 5 t,   0 <= t <= 40 s

The paper's frame appears only here: parameters of a trajectory file may be given in it
(``frame: paper``) and are converted at once to NED by the proper rotation by pi about x,
``(x, y, z_up) -> (x, -y, -z_up)`` (so the spiral keeps its sense of turn seen from above).
With ``frame: ned`` (the default) positions are NED: x north, y east, z down (altitude = -z).

Every trajectory says where it starts (``sample(0.0).p``) so a flight can fly a smooth transition
to it, and samples at t beyond ``duration_s`` continue the same formula (the caller stops).

Trajectory-file keys (``build(spec)``; ``kind`` selects the rest; every key below is required
unless a default is given; unknown keys raise ``ParameterError``):

common to all kinds
    ``kind``          "spiral" | "circle" | "figure8" | "hover"
    ``frame``         "ned" | "paper" (default "ned"); the frame of position parameters
    ``duration_s``    number > 0, s
    ``yaw``           "constant" | "tangent" (default "constant"): constant heading ``yaw_deg``,
                      or heading along the horizontal velocity (``yaw_deg`` is then an offset
                      added to it; defined from the path's tangent, so also at a ramp's start)
    ``yaw_deg``       number in [-360, 360] (default 0), NED heading, degrees (clockwise from
                      north seen from above), in either frame
    ``start_m``       list of 3 numbers [x, y, z], m, in ``frame``, or null (default null): where
                      the vehicle is declared to start, at rest (eq. 21's run: the origin, 102 m
                      from the spiral's first point); null: at ``sample(0).p``. Exposed as the
                      attribute ``start_m`` (NED ndarray, or None)
    ``ramp_s``        number in [0, duration_s] (default 0), s (not for hover): the motion's
                      time runs through a smooth C2 ramp from standstill, so the trajectory starts
                      at rest and reaches its full speed at ``ramp_s`` (0: full speed at t = 0, as
                      eq. 21)

spiral (eq. 21: ``p = c + r [cos(th), sin(th)] , z = z0 + climb tau``, ``th = omega tau + phase``)
    ``center_m``        list of 2 numbers [x, y], m, in ``frame``
    ``radius_m``        number > 0, m
    ``omega_rad_s``     number != 0, rad/s, angular rate (sign = sense of turn in ``frame``)
    ``z0_m``            number, m, z at t = 0 in ``frame`` (paper: height up; ned: down)
    ``climb_rate_m_s``  number, m/s, dz/dt in ``frame`` (paper: up positive; ned: down positive)
    ``phase_deg``       number in [-360, 360] (default 0), degrees

circle (a spiral without climb)
    ``center_m``        list of 3 numbers [x, y, z], m, in ``frame``
    ``radius_m``, ``omega_rad_s``, ``phase_deg``   as for spiral

figure8 (lemniscate of Gerono: ``x = cx + ax sin(th)``, ``y = cy + ay sin(2 th)``,
``th = omega tau + phase``; crosses the centre at th = 0 and pi, period 2 pi / |omega|)
    ``center_m``        list of 3 numbers [x, y, z], m, in ``frame``
    ``amplitude_m``     list of 2 numbers [ax, ay], each > 0, m (half-length, half-width)
    ``omega_rad_s``, ``phase_deg``   as for spiral

hover
    ``position_m``      list of 3 numbers [x, y, z], m, in ``frame``
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping, Protocol

import numpy as np

from companion.core.errors import ParameterError

KINDS = ("spiral", "circle", "figure8", "hover")
FRAMES = ("ned", "paper")
YAW_MODES = ("constant", "tangent")

# paper (x, y, z-up) -> NED (x, -y, -z): a rotation by pi about x
_PAPER_TO_NED = (1.0, -1.0, -1.0)


@dataclass(frozen=True)
class TrajectoryPoint:
    """One reference sample: p, v, a (3,) NED (m, m/s, m/s^2); yaw rad; yaw_rate rad/s."""

    p: np.ndarray
    v: np.ndarray
    a: np.ndarray
    yaw: float
    yaw_rate: float


class Trajectory(Protocol):
    duration_s: float

    def sample(self, t_s: float) -> TrajectoryPoint: ...


# -- the smooth ramp of the motion's time ---------------------------------------------------------
def ramped_jerk_time(t_s: float, ramp_s: float) -> float:
    """d3tau/dt3 of :func:`ramped_time` (0 outside the ramp)."""
    if ramp_s <= 0.0 or t_s >= ramp_s or t_s <= 0.0:
        return 0.0
    return (6.0 - 12.0 * t_s / ramp_s) / (ramp_s * ramp_s)


def ramped_time(t_s: float, ramp_s: float) -> tuple[float, float, float]:
    """(tau, dtau/dt, d2tau/dt2): ``tau = t`` for ramp_s = 0; otherwise dtau/dt rises from 0 to 1
    over ``ramp_s`` as the smoothstep 3u^2 - 2u^3 (u = t / ramp_s), so tau is C2 and the motion
    starts at rest; after the ramp, tau = t - ramp_s / 2."""
    if ramp_s <= 0.0 or t_s >= ramp_s:
        return (t_s - 0.5 * ramp_s if ramp_s > 0.0 else t_s), 1.0, 0.0
    if t_s <= 0.0:
        return 0.0, 0.0, 0.0
    u = t_s / ramp_s
    return ramp_s * (u ** 3 - 0.5 * u ** 4), 3.0 * u * u - 2.0 * u ** 3, (6.0 * u - 6.0 * u * u) / ramp_s


class _Base:
    """Shared: frame conversion and yaw. Subclasses give ``_local(tau) -> (p, dp/dtau, d2p/dtau2)``
    as 3-tuples in ``frame``."""

    def __init__(self, duration_s: float, frame: str, yaw: str, yaw_deg: float, ramp_s: float):
        self.duration_s = float(duration_s)
        self.frame = frame
        self.yaw_mode = yaw
        self.yaw_deg = float(yaw_deg)
        self.ramp_s = float(ramp_s)
        self._sign = _PAPER_TO_NED if frame == "paper" else (1.0, 1.0, 1.0)
        self._yaw_constant = (_wrap(math.radians(self.yaw_deg)), 0.0)   # yaw "constant"'s
        self.start_m: np.ndarray | None = None   # declared vehicle start, NED (None: sample(0).p)

    def with_start(self, start_m) -> "_Base":
        """Declare where the vehicle starts (3 numbers in this trajectory's frame); returns self."""
        if start_m is not None:
            self.start_m = np.array([self._sign[i] * float(start_m[i]) + 0.0 for i in range(3)])
        return self

    def _local(self, tau: float):
        raise NotImplementedError

    def sample(self, t_s: float) -> TrajectoryPoint:
        pos, vel, acc, yaw, yaw_rate = self.sample_f(t_s)
        return TrajectoryPoint(np.array(pos), np.array(vel), np.array(acc), yaw, yaw_rate)

    def sample_f(self, t_s: float) -> tuple[tuple, tuple, tuple, float, float]:
        """:meth:`sample` as plain floats: (p, v, a) 3-tuples, yaw, yaw_rate (no arrays)."""
        t = float(t_s)
        if not math.isfinite(t):
            raise ValueError(f"sample: t_s must be finite, got {t_s!r}")
        tau, td, tdd = ramped_time(t, self.ramp_s)
        p, dp, ddp = self._local(tau)
        return self._scaled(p, dp, ddp, td, tdd)

    def _scaled(self, p, dp, ddp, td: float, tdd: float):
        """The local path's (p, dp/dtau, d2p/dtau2) in NED at dtau/dt ``td``, d2tau/dt2 ``tdd``:
        ``sample_f``'s (p, v, a, yaw, yaw_rate)."""
        s0, s1, s2 = self._sign
        pos = (s0 * p[0] + 0.0, s1 * p[1] + 0.0, s2 * p[2] + 0.0)     # + 0.0: no -0.0
        vel = (s0 * dp[0] * td + 0.0, s1 * dp[1] * td + 0.0, s2 * dp[2] * td + 0.0)
        acc = (s0 * (ddp[0] * td * td + dp[0] * tdd) + 0.0, s1 * (ddp[1] * td * td + dp[1] * tdd) + 0.0,
               s2 * (ddp[2] * td * td + dp[2] * tdd) + 0.0)
        if self.yaw_mode == "constant":
            yaw, yaw_rate = self._yaw_constant
        else:
            yaw, yaw_rate = self._yaw(s0 * dp[0], s1 * dp[1], s0 * ddp[0], s1 * ddp[1], td)
        return pos, vel, acc, yaw, yaw_rate

    def jerk_f(self, t_s: float) -> tuple[float, float, float]:
        """The reference's jerk (m/s^3, NED) at ``t_s``, analytic through the ramp (``tau`` the
        motion's time): ``d3p/dt3 = p3 tau1^3 + 3 p2 tau1 tau2 + p1 tau3`` (``pN``, ``tauN``: the
        N-th derivatives)."""
        t = float(t_s)
        if not math.isfinite(t):
            raise ValueError(f"jerk_f: t_s must be finite, got {t_s!r}")
        tau, td, tdd = ramped_time(t, self.ramp_s)
        d1, d2, d3 = self._local3(tau)
        return self._jerk(d1, d2, d3, t, td, tdd)

    def _jerk(self, d1, d2, d3, t: float, td: float, tdd: float) -> tuple[float, float, float]:
        """``jerk_f``'s sum from the local path's first three derivatives."""
        tddd = ramped_jerk_time(t, self.ramp_s)
        s0, s1, s2 = self._sign
        k3, k2 = td * td * td, 3.0 * td * tdd
        return (s0 * (d3[0] * k3 + d2[0] * k2 + d1[0] * tddd) + 0.0,
                s1 * (d3[1] * k3 + d2[1] * k2 + d1[1] * tddd) + 0.0,
                s2 * (d3[2] * k3 + d2[2] * k2 + d1[2] * tddd) + 0.0)

    def _local3(self, tau: float):
        """(dp/dtau, d2p/dtau2, d3p/dtau3) as 3-tuples in ``frame``."""
        raise NotImplementedError

    def _local_all(self, tau: float):
        """``_local(tau) + _local3(tau)``: the six 3-tuples (a subclass may share their sines)."""
        return self._local(tau) + self._local3(tau)

    def sample_jerk_f(self, t_s: float):
        """``(sample_f(t_s), jerk_f(t_s))`` computed once (the ramp's time and the path's sines
        shared): the same floats as the two calls."""
        t = float(t_s)
        if not math.isfinite(t):
            raise ValueError(f"sample: t_s must be finite, got {t_s!r}")
        tau, td, tdd = ramped_time(t, self.ramp_s)
        p, dp, ddp, d1, d2, d3 = self._local_all(tau)
        return self._scaled(p, dp, ddp, td, tdd), self._jerk(d1, d2, d3, t, td, tdd)

    def _yaw(self, tn: float, te: float, dtn: float, dte: float, td: float) -> tuple[float, float]:
        """Heading from the path's tangent (tn, te) = dp/dtau (NED north, east) and its derivative
        d2p/dtau2; the velocity is that tangent times dtau/dt >= 0, so the heading is the same and
        it stays defined when a ramp starts from rest (no jump at t = 0)."""
        if self.yaw_mode == "constant":
            return self._yaw_constant
        off = math.radians(self.yaw_deg)
        s2 = tn * tn + te * te
        if s2 <= 1e-18:                  # no horizontal motion (hover, purely vertical)
            return _wrap(off), 0.0
        return _wrap(math.atan2(te, tn) + off), td * (tn * dte - te * dtn) / s2


def _wrap(a: float) -> float:
    """Angle in (-pi, pi]."""
    w = math.remainder(a, 2.0 * math.pi)
    return math.pi if w == -math.pi else w


class Spiral(_Base):
    """Eq. 21 and its scaled versions: a circle of ``radius_m`` about ``center_m`` at
    ``omega_rad_s`` with z moving at ``climb_rate_m_s`` from ``z0_m``."""

    def __init__(self, center_m, radius_m: float, omega_rad_s: float, z0_m: float,
                 climb_rate_m_s: float, duration_s: float, phase_deg: float = 0.0,
                 frame: str = "ned", yaw: str = "constant", yaw_deg: float = 0.0,
                 ramp_s: float = 0.0):
        super().__init__(duration_s, frame, yaw, yaw_deg, ramp_s)
        self.center_m = (float(center_m[0]), float(center_m[1]))
        self.radius_m = float(radius_m)
        self.omega_rad_s = float(omega_rad_s)
        self.z0_m = float(z0_m)
        self.climb_rate_m_s = float(climb_rate_m_s)
        self.phase_rad = math.radians(phase_deg)

    def _local(self, tau: float):
        r, w = self.radius_m, self.omega_rad_s
        th = w * tau + self.phase_rad
        c, s = math.cos(th), math.sin(th)
        return ((self.center_m[0] + r * c, self.center_m[1] + r * s, self.z0_m + self.climb_rate_m_s * tau),
                (-r * w * s, r * w * c, self.climb_rate_m_s),
                (-r * w * w * c, -r * w * w * s, 0.0))

    def _local3(self, tau: float):
        r, w = self.radius_m, self.omega_rad_s
        th = w * tau + self.phase_rad
        c, s = math.cos(th), math.sin(th)
        return ((-r * w * s, r * w * c, self.climb_rate_m_s), (-r * w * w * c, -r * w * w * s, 0.0),
                (r * w ** 3 * s, -r * w ** 3 * c, 0.0))

    def _local_all(self, tau: float):
        k = self.__dict__.get("_k_all")
        if k is None:       # the products of the constants, made once (the same association)
            r, w = self.radius_m, self.omega_rad_s
            k = self._k_all = (r, w, -r * w, r * w, -r * w * w, r * w ** 3, -r * w ** 3)
        r, w, nrw, rw, nrww, rw3, nrw3 = k
        th = w * tau + self.phase_rad
        c, s = math.cos(th), math.sin(th)
        vr = self.climb_rate_m_s
        d1 = (nrw * s, rw * c, vr)
        d2 = (nrww * c, nrww * s, 0.0)
        return ((self.center_m[0] + r * c, self.center_m[1] + r * s, self.z0_m + vr * tau), d1, d2,
                d1, d2, (rw3 * s, nrw3 * c, 0.0))


class Figure8(_Base):
    """Lemniscate of Gerono: ``x = cx + ax sin(th)``, ``y = cy + ay sin(2 th)``, z constant."""

    def __init__(self, center_m, amplitude_m, omega_rad_s: float, duration_s: float,
                 phase_deg: float = 0.0, frame: str = "ned", yaw: str = "constant",
                 yaw_deg: float = 0.0, ramp_s: float = 0.0):
        super().__init__(duration_s, frame, yaw, yaw_deg, ramp_s)
        self.center_m = tuple(float(v) for v in center_m)
        self.amplitude_m = (float(amplitude_m[0]), float(amplitude_m[1]))
        self.omega_rad_s = float(omega_rad_s)
        self.phase_rad = math.radians(phase_deg)

    def _angles(self, tau: float):
        th = self.omega_rad_s * tau + self.phase_rad
        return math.sin(th), math.cos(th), math.sin(2.0 * th), math.cos(2.0 * th)

    def _local(self, tau: float):
        ax, ay = self.amplitude_m
        w = self.omega_rad_s
        s1, c1, s2, c2 = self._angles(tau)
        cx, cy, cz = self.center_m
        return ((cx + ax * s1, cy + ay * s2, cz),
                (ax * w * c1, 2.0 * ay * w * c2, 0.0),
                (-ax * w * w * s1, -4.0 * ay * w * w * s2, 0.0))

    def _local3(self, tau: float):
        ax, ay = self.amplitude_m
        w = self.omega_rad_s
        s1, c1, s2, c2 = self._angles(tau)
        return ((ax * w * c1, 2.0 * ay * w * c2, 0.0), (-ax * w * w * s1, -4.0 * ay * w * w * s2, 0.0),
                (-ax * w ** 3 * c1, -8.0 * ay * w ** 3 * c2, 0.0))

    def _local_all(self, tau: float):
        ax, ay = self.amplitude_m
        w = self.omega_rad_s
        s1, c1, s2, c2 = self._angles(tau)
        cx, cy, cz = self.center_m
        d1 = (ax * w * c1, 2.0 * ay * w * c2, 0.0)
        d2 = (-ax * w * w * s1, -4.0 * ay * w * w * s2, 0.0)
        return ((cx + ax * s1, cy + ay * s2, cz), d1, d2, d1, d2,
                (-ax * w ** 3 * c1, -8.0 * ay * w ** 3 * c2, 0.0))


class Hover(_Base):
    """Hold one position."""

    def __init__(self, position_m, duration_s: float, frame: str = "ned", yaw: str = "constant",
                 yaw_deg: float = 0.0):
        super().__init__(duration_s, frame, yaw, yaw_deg, 0.0)
        self.position_m = tuple(float(v) for v in position_m)

    def _local(self, tau: float):
        return self.position_m, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)

    def _local3(self, tau: float):
        return (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)


# -- build from a trajectory-file mapping ---------------------------------------------------------
_COMMON = {"kind", "frame", "duration_s", "yaw", "yaw_deg", "ramp_s", "start_m"}
_KEYS = {
    "spiral": ({"center_m", "radius_m", "omega_rad_s", "z0_m", "climb_rate_m_s", "duration_s"},
               {"phase_deg"}),
    "circle": ({"center_m", "radius_m", "omega_rad_s", "duration_s"}, {"phase_deg"}),
    "figure8": ({"center_m", "amplitude_m", "omega_rad_s", "duration_s"}, {"phase_deg"}),
    "hover": ({"position_m", "duration_s"}, set()),
}


def _num(spec: Mapping, key: str, default: Any = None, *, lo: float | None = None,
         hi: float | None = None, positive: bool = False, nonzero: bool = False) -> float:
    if key not in spec:
        if default is None:
            raise ParameterError(key, "required key is missing", None)
        return float(default)
    v = spec[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ParameterError(key, "a finite number", v)
    v = float(v)
    if positive and v <= 0.0:
        raise ParameterError(key, "a number > 0", v)
    if nonzero and v == 0.0:
        raise ParameterError(key, "a number other than 0", v)
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        raise ParameterError(key, f"a number in [{lo:g}, {hi:g}]", v)
    return v


def _vec(spec: Mapping, key: str, n: int, positive: bool = False) -> tuple[float, ...]:
    if key not in spec:
        raise ParameterError(key, "required key is missing", None)
    v = spec[key]
    if (not isinstance(v, (list, tuple)) or len(v) != n
            or any(isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x)
                   for x in v)):
        raise ParameterError(key, f"a list of {n} finite numbers", v)
    if positive and any(x <= 0 for x in v):
        raise ParameterError(key, f"a list of {n} numbers, each > 0", list(v))
    return tuple(float(x) for x in v)


def _choice(spec: Mapping, key: str, choices: tuple[str, ...], default: str | None) -> str:
    v = spec.get(key, default)
    if v is None:
        raise ParameterError(key, "required key is missing", None)
    if v not in choices:
        raise ParameterError(key, f"one of {', '.join(repr(c) for c in choices)}", v)
    return v


def build(spec: Mapping[str, Any]) -> Trajectory:
    """A trajectory from a trajectory-file mapping; keys, units and ranges in the module docstring.

    Raises :class:`~companion.core.errors.ParameterError` (its ``key``) on a missing, unknown or
    bad key.
    """
    traj = _build(spec)
    if spec.get("start_m") is not None:
        traj.with_start(_vec(spec, "start_m", 3))
    return traj


def _build(spec: Mapping[str, Any]):
    kind = _choice(spec, "kind", KINDS, None)
    required, optional = _KEYS[kind]
    allowed = _COMMON | required | optional
    if kind == "hover":
        allowed = allowed - {"ramp_s"}
    for k in spec:
        if k not in allowed:
            raise ParameterError(str(k), f"not a known key of a {kind!r} trajectory; allowed: "
                                         f"{', '.join(sorted(allowed))}", spec[k])
    frame = _choice(spec, "frame", FRAMES, "ned")
    yaw = _choice(spec, "yaw", YAW_MODES, "constant")
    duration = _num(spec, "duration_s", positive=True)
    yaw_deg = _num(spec, "yaw_deg", 0.0, lo=-360.0, hi=360.0)
    common = dict(frame=frame, yaw=yaw, yaw_deg=yaw_deg)
    if kind == "hover":
        return Hover(_vec(spec, "position_m", 3), duration, **common)
    ramp = _num(spec, "ramp_s", 0.0, lo=0.0, hi=duration)
    phase = _num(spec, "phase_deg", 0.0, lo=-360.0, hi=360.0)
    omega = _num(spec, "omega_rad_s", nonzero=True)
    common["ramp_s"] = ramp
    if kind == "spiral":
        return Spiral(_vec(spec, "center_m", 2), _num(spec, "radius_m", positive=True), omega,
                      _num(spec, "z0_m"), _num(spec, "climb_rate_m_s"), duration, phase, **common)
    if kind == "circle":
        c = _vec(spec, "center_m", 3)
        return Spiral(c[:2], _num(spec, "radius_m", positive=True), omega, c[2], 0.0, duration,
                      phase, **common)
    return Figure8(_vec(spec, "center_m", 3), _vec(spec, "amplitude_m", 2, positive=True), omega,
                   duration, phase, **common)
