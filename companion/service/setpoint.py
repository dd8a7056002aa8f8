"""The last gate before the wire: SET_ATTITUDE_TARGET fields with hard tilt and thrust limits.

Fig. 2's outer loop hands over the wanted attitude quaternion q_d (body FRD -> NED, as MAVLink
and PX4 take it) and a collective thrust. Whatever the controller computed, this module

- refuses anything non-finite (:class:`UnsafeSetpoint`; the caller then sends a level hover
  setpoint and switches to HOLD - nothing non-finite ever goes out);
- limits the tilt of the thrust axis to ``tilt_max_rad`` by the smallest rotation that does it,
  and clips thrust to ``[thrust_min, thrust_max]``
  (normalised), independent of the controller's own limits: these are always on;
- builds the MAVLink fields, ``q`` sent unchanged (no Euler round trip).

type_mask (MAVLink ATTITUDE_TARGET_TYPEMASK): 1|2|4 ignore body rates (attitude mode, mask 7);
128 ignores the attitude (rate mode, with ``--inner-loop companion``). Pure.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.core import quaternion as quat
from companion.core.errors import NonFiniteError
from companion.service.fastinit import fast_frozen

TYPE_MASK_ATTITUDE = 1 | 2 | 4
TYPE_MASK_RATES = 128
_IDENTITY = (1.0, 0.0, 0.0, 0.0)


class UnsafeSetpoint(ValueError):
    """A setpoint that must not be sent (non-finite or not a rotation)."""


class NonFiniteSetpoint(UnsafeSetpoint, NonFiniteError):
    """A setpoint, or the telemetry it is made from, holding NaN or inf (the service's NON_FINITE
    failsafe picks it by this type)."""

    def __init__(self, message: str):
        NonFiniteError.__init__(self, "setpoint", None, message)


@dataclass(frozen=True)
class Limits:
    tilt_max_rad: float
    thrust_min_norm: float
    thrust_max_norm: float
    rate_max_rad_s: float = math.radians(220.0)


@fast_frozen
@dataclass(frozen=True)
class Setpoint:
    q: tuple                 # 4 floats, unit, w >= 0
    thrust_norm: float
    body_rates: tuple | None   # 3 floats, rad/s, in rate mode; None in attitude mode
    tilt_limited: bool
    thrust_limited: bool

    def fields(self, time_boot_ms: int) -> dict:
        """SET_ATTITUDE_TARGET fields as MavlinkDirect takes them (JSON-ready)."""
        q = self.q
        if self.body_rates is None:
            mask, roll, pitch, yaw = TYPE_MASK_ATTITUDE, 0.0, 0.0, 0.0
        else:
            rates = self.body_rates
            mask, roll, pitch, yaw = TYPE_MASK_RATES, float(rates[0]), float(rates[1]), float(rates[2])
        return {"time_boot_ms": int(time_boot_ms) & 0xFFFFFFFF, "type_mask": mask,
                "q": list(q) if type(q) is tuple else [float(x) for x in q],
                "body_roll_rate": roll, "body_pitch_rate": pitch, "body_yaw_rate": yaw,
                "thrust": float(self.thrust_norm), "thrust_body": [0.0, 0.0, 0.0]}


def bodyz_to_attitude(body_z_ned: np.ndarray, yaw: float) -> np.ndarray:
    """Quaternion whose body z axis is ``body_z_ned`` (unit, NED) and whose heading is ``yaw``.

    As PX4's ControlMath::bodyzToAttitude: x_c is the yaw direction in the horizontal plane,
    y_b = z_b x x_c, x_b = y_b x z_b.
    """
    z_b = body_z_ned / np.linalg.norm(body_z_ned)
    x_c = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    y_b = np.cross(z_b, x_c)
    n = np.linalg.norm(y_b)
    if n < 1e-6:   # thrust axis horizontal: cannot happen within a tilt limit < 90 deg
        y_b = np.array([-math.sin(yaw), math.cos(yaw), 0.0])
    else:
        y_b = y_b / n
    if z_b[2] < 0.0:   # upside down: keep PX4's convention of a right-handed frame
        y_b = -y_b
    x_b = np.cross(y_b, z_b)
    rot = np.column_stack([x_b, y_b, z_b])
    return quat.qcanonical(quat.from_rotation_matrix(rot))


def level(yaw: float) -> np.ndarray:
    """Level attitude with heading ``yaw``."""
    return quat.from_euler(0.0, 0.0, yaw)


def limit_tilt(q, tilt_max_rad: float) -> tuple[np.ndarray, bool]:
    """q with the thrust axis tilted at most ``tilt_max_rad`` from vertical.

    The correction is the smallest rotation that does it: about the earth-frame axis
    ``z_b x e_z`` by the excess tilt, applied on the left (``q_out = q_corr (x) q``), so the
    attitude changes by exactly the excess and no more (the heading moves only as much as the
    tilt change forces it to).
    """
    out, tilted = _limit_tilt_f(*unit4(q), tilt_max_rad)
    return np.array(out), tilted


def unit4(q) -> tuple[float, float, float, float]:
    """q / |q| as 4 floats (as :func:`companion.core.quaternion.qnormalize`)."""
    w, x, y, z = q.tolist() if type(q) is np.ndarray else q
    if not (type(w) is float and type(x) is float and type(y) is float and type(z) is float):
        w, x, y, z = float(w), float(x), float(y), float(z)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not math.isfinite(n) or n < 1e-12:
        raise ValueError(f"cannot normalise quaternion {[w, x, y, z]}")
    return w / n, x / n, y / n, z / n


def _canonical(w, x, y, z) -> tuple[float, float, float, float]:
    """The representative with w >= 0 (as :func:`companion.core.quaternion.qcanonical`)."""
    for c in (w, x, y, z):
        if c != 0.0:
            return (-w, -x, -y, -z) if c < 0.0 else (w, x, y, z)
    return w, x, y, z


def _limit_tilt_f(w, x, y, z, tilt_max_rad: float) -> tuple[tuple, bool]:
    """:func:`limit_tilt` on the 4 floats of a unit quaternion (no arrays)."""
    # the thrust axis z_b: the third column of R(q) (eq. 3)
    zx, zy, zz = 2 * (w * y + x * z), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)
    c = -1.0 if -1.0 > zz else zz                   # min(max(zz, -1.0), 1.0) without the calls
    tilt = math.acos(1.0 if 1.0 < c else c)
    if tilt <= tilt_max_rad + 1e-12:
        return (w, x, y, z), False
    ax, ay = zy, -zx                        # z_b x e_z (its z component is 0)
    n = math.sqrt(ax * ax + ay * ay)
    az = 0.0
    if n < 1e-9:        # upside down exactly: tilt about the body x axis as seen from earth
        ax, ay, az, n = 1 - 2 * (y * y + z * z), 2 * (w * z + x * y), 2 * (x * z - w * y), 1.0
    half = 0.5 * (tilt - tilt_max_rad)
    s = math.sin(half) / n
    cw, cx, cy, cz = math.cos(half), ax * s, ay * s, az * s      # the correction, axis-angle
    # q_corr (x) q, normalised and canonical
    return _canonical(*unit4((cw * w - cx * x - cy * y - cz * z,
                               cw * x + cx * w + cy * z - cz * y,
                               cw * y - cx * z + cy * w + cz * x,
                               cw * z + cx * y - cy * x + cz * w))), True


def _all_finite(*xs) -> bool:
    for x in xs:
        if type(x) is float:
            if not math.isfinite(x):
                return False
        elif type(x) is tuple:
            for c in x:
                if not math.isfinite(c):
                    return False
        elif not bool(np.all(np.isfinite(np.asarray(x, dtype=float)))):
            return False
    return True


def gate_attitude(q_d, limits: Limits) -> tuple[np.ndarray, bool]:
    """The wanted attitude as it may go out: finite, unit, canonical and within the hard tilt
    limit (:func:`limit_tilt`); also what the rate form (``--inner-loop companion``) steers to.
    Returns ``(q, tilt_limited)``; raises UnsafeSetpoint for a non-finite or zero quaternion."""
    q, tilted = gate_attitude_f(q_d, limits)
    return np.array(q), tilted


def gate_attitude_f(q_d, limits: Limits) -> tuple[tuple, bool]:
    """:func:`gate_attitude` with the quaternion as a tuple of 4 floats (the flight's path)."""
    if not _all_finite(q_d):
        raise NonFiniteSetpoint(f"non-finite attitude: q={q_d}")
    return _gate_finite(q_d, limits)


def _gate_finite(q_d, limits: Limits) -> tuple[tuple, bool]:
    """:func:`gate_attitude_f` for a ``q_d`` already checked finite."""
    try:
        q = _canonical(*unit4(q_d))
    except ValueError as exc:
        raise UnsafeSetpoint(str(exc)) from exc
    return _limit_tilt_f(*q, limits.tilt_max_rad)


def _finite_q_thrust(q_d, thrust_norm) -> bool:
    """A 4-tuple of floats and a float whose sum is finite (then each is): the flight's path,
    one test. False for anything else: :func:`_all_finite` then looks at each value."""
    if type(q_d) is not tuple or type(thrust_norm) is not float or len(q_d) != 4:
        return False
    w, x, y, z = q_d
    if not (type(w) is float and type(x) is float and type(y) is float and type(z) is float):
        return False
    return math.isfinite(w + x + y + z + thrust_norm)


def make_attitude_setpoint(q_d, thrust_norm: float, limits: Limits) -> Setpoint:
    """Checked attitude + thrust setpoint; raises UnsafeSetpoint for non-finite input."""
    if _finite_q_thrust(q_d, thrust_norm):     # the flight's path: 4 floats and a float, finite
        w, x, y, z = q_d
        n = math.sqrt(w * w + x * x + y * y + z * z)       # unit4's, on floats known finite
        if not 1e-12 <= n < math.inf:                       # (the squares may overflow)
            raise UnsafeSetpoint(f"cannot normalise quaternion {[w, x, y, z]}")
        w, x, y, z = w / n, x / n, y / n, z / n
        if not w > 0.0:                                     # (w > 0: canonical already)
            w, x, y, z = _canonical(w, x, y, z)
        q, tilted = _limit_tilt_f(w, x, y, z, limits.tilt_max_rad)
    elif _all_finite(q_d, thrust_norm):
        q, tilted = _gate_finite(q_d, limits)
    else:
        raise NonFiniteSetpoint(f"non-finite setpoint: q={q_d}, thrust={thrust_norm}")
    thr = float(thrust_norm)
    lo, hi = limits.thrust_min_norm, limits.thrust_max_norm
    clipped = lo if lo > thr else thr                       # min(max(thr, lo), hi), no calls
    if hi < clipped:
        clipped = hi
    return Setpoint(q, clipped, None, tilted, clipped != thr)


def make_rate_setpoint(rates, thrust_norm: float, limits: Limits, tilt_limited: bool = False
                       ) -> Setpoint:
    """Checked body-rate + thrust setpoint (``--inner-loop companion``). The rates must steer to
    an attitude that went through :func:`gate_attitude` (``tilt_limited``: it was tilted back)."""
    if not _all_finite(rates, thrust_norm):
        raise NonFiniteSetpoint(f"non-finite setpoint: rates={rates}, thrust={thrust_norm}")
    rmax = limits.rate_max_rad_s
    vals = rates.tolist() if type(rates) is np.ndarray else rates
    r = tuple(min(max(float(c), -rmax), rmax) for c in vals)
    thr = float(thrust_norm)
    clipped = min(max(thr, limits.thrust_min_norm), limits.thrust_max_norm)
    return Setpoint(_IDENTITY, clipped, r, bool(tilt_limited), clipped != thr)


# SET_POSITION_TARGET_LOCAL_NED: position, velocity, acceleration and yaw used; yaw rate ignored
POSITION_TARGET_MASK = 2048
MAV_FRAME_LOCAL_NED = 1


@dataclass(frozen=True)
class PositionTarget:
    """p, v, a, yaw for the autopilot's own position controller (``--setpoints position``, the
    baseline that ``companion bench fly`` compares the paper's controller with)."""

    p: np.ndarray
    v: np.ndarray
    a: np.ndarray
    yaw: float
    # the attitude-setpoint fields the flight log reads, not used here
    q: tuple = (math.nan,) * 4
    thrust_norm: float = math.nan
    body_rates: None = None
    tilt_limited: bool = False
    thrust_limited: bool = False

    def fields(self, time_boot_ms: int) -> dict:
        p, v, a = self.p, self.v, self.a
        return {"time_boot_ms": int(time_boot_ms) & 0xFFFFFFFF, "coordinate_frame": MAV_FRAME_LOCAL_NED,
                "type_mask": POSITION_TARGET_MASK,
                "x": float(p[0]), "y": float(p[1]), "z": float(p[2]),
                "vx": float(v[0]), "vy": float(v[1]), "vz": float(v[2]),
                "afx": float(a[0]), "afy": float(a[1]), "afz": float(a[2]),
                "yaw": float(self.yaw), "yaw_rate": 0.0}


def make_position_target(p, v, a, yaw: float) -> PositionTarget:
    if not _all_finite(p, v, a, yaw):
        raise NonFiniteSetpoint(f"non-finite position target: p={p}, v={v}, a={a}, yaw={yaw}")
    return PositionTarget(np.asarray(p, float).copy(), np.asarray(v, float).copy(),
                          np.asarray(a, float).copy(), float(yaw))
