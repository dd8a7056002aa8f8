"""The outer loop of Fig. 2: position error -> wanted acceleration -> collective thrust + wanted attitude.

The paper's Fig. 2 is a dual loop. Its outer part runs one controller per axis (x, y, z) on the
position error; this module turns the controllers' output into what the inner loop and the motors
need, the way PX4's ``PositionControl`` does:

1. ``u = C(e, e_dot)`` with ``e = p_ref - p`` and ``e_dot = v_ref - v`` (NED, 3 channels; the
   controller is any of eqs. 15-18 built by ``controllers.build``).
2. Wanted acceleration ``a = a_ref + u`` (the reference acceleration as feed-forward, switchable).
3. Wanted specific force ``f = a - g e_z`` (NED, ``e_z`` points down); the thrust acts along
   ``-z_b``, so the wanted body z axis is ``z_b = -f / |f|`` (eq. 7: ``m a = R(q) [0, 0, -u1] + m g
   e_z - K v``).
4. ``z_b`` is limited to ``tilt_max`` from the vertical (PX4 ``ControlMath::limitTilt``).
5. Collective thrust projected as PX4 does: the vertical component is kept,
   ``T = m (-f_z) / cos(tilt)``, which equals ``m |f|`` whenever the tilt is not limited, and which
   keeps the altitude when it is (the projection ``m (-f . z_b)`` would climb while tilt-limited).
   ``thrust_projection="planned"`` (PX4, default) uses the tilt of the wanted attitude;
   ``"current"`` uses the tilt of the vehicle's attitude ``q`` now (floored at ``tilt_max``), so
   that the vertical share is right while a slow attitude loop is still turning: with the paper's
   vehicle (I = 1.25 kg m^2, 3-5 rad/s^2 of roll authority) a 75 degree tilt takes about a
   second, and PX4's form would spend it climbing at full thrust.
6. ``T`` is clipped to ``[thrust_min, thrust_max]``. At the upper limit the vertical component has
   priority (PX4 ``PositionControl``: the horizontal share is what is left of ``thrust_max``), so
   the tilt is reduced rather than the altitude given up.
7. ``q_d`` from ``z_b`` and the wanted yaw (PX4 ``ControlMath::bodyzToAttitude``).

The loop knows nothing of a vehicle model: it is given a mass, ``g`` and limits, and returns the
thrust in newtons (the flight service turns it into normalised thrust).

Pure: numpy and math only; time comes in as ``dt_s``.
"""
from __future__ import annotations

import math

import numpy as np

from companion.core import quaternion as quat
from companion.core.errors import NonFiniteError, ParameterError

_EPS = 1e-9

#: "planned": PX4's projection on the wanted attitude; "current": on the vehicle's current attitude
THRUST_PROJECTIONS = ("planned", "current")


def _array_property(name: str, doc: str) -> property:
    """A :class:`PositionCommand` array made from its ``<name>_f`` tuple when first read; assigning
    an array sets both."""
    def get(self) -> np.ndarray:
        return self._array(name, getattr(self, f"{name}_f"))

    def put(self, value) -> None:
        self._set(name, value)

    return property(get, put, doc=doc)


class PositionCommand:
    """What the outer loop asks for after one update.

    ``accel``: wanted acceleration (NED, m/s^2, feed-forward included) before the tilt and thrust
    limits; ``thrust_n``: collective thrust (N) along ``-z_b``; ``q_d``: wanted attitude (body ->
    NED, canonical); ``terms``: the controller's individual terms (m/s^2 each, per axis);
    ``saturated``: any limit was active (controller output, tilt or thrust).

    The loop builds it from plain floats (``accel_f``, ``q_d_f``, ``body_z_f``: tuples;
    ``terms_f``: a sequence of floats per term) and makes no array per step: ``accel``, ``q_d``,
    ``body_z`` and ``terms`` are arrays made when first read (assigning one sets both forms).
    """

    __slots__ = ("accel_f", "thrust_n", "q_d_f", "terms_f", "saturated", "tilt_limited",
                 "thrust_limited", "control_limited", "body_z_f", "_arrays")

    def __init__(self, accel_f, thrust_n: float, q_d_f, terms_f, saturated: bool,
                 tilt_limited: bool = False, thrust_limited: bool = False,
                 control_limited: bool = False, body_z_f=(0.0, 0.0, 1.0)):
        self.accel_f = accel_f
        self.thrust_n = thrust_n
        self.q_d_f = q_d_f
        self.terms_f = terms_f
        self.saturated = saturated
        self.tilt_limited = tilt_limited
        self.thrust_limited = thrust_limited
        self.control_limited = control_limited
        self.body_z_f = body_z_f
        self._arrays: dict | None = None       # the arrays made so far (made when first read)

    def _made(self) -> dict:
        if self._arrays is None:
            self._arrays = {}
        return self._arrays

    def _array(self, name: str, values) -> np.ndarray:
        made = self._made()
        a = made.get(name)
        if a is None:
            a = made[name] = np.array(values, dtype=float)
        return a

    def _set(self, name: str, value) -> None:
        a = np.asarray(value, dtype=float)
        self._made()[name] = a
        setattr(self, f"{name}_f", tuple(a.tolist()))

    accel = _array_property("accel", "wanted acceleration (3,), m/s^2 NED")
    q_d = _array_property("q_d", "wanted attitude (4,), body -> NED")
    body_z = _array_property("body_z", "wanted body z axis (3,), NED")

    @property
    def terms(self) -> dict[str, np.ndarray]:
        made = self._made()
        t = made.get("terms")
        if t is None:
            t = made["terms"] = {k: np.array(v, dtype=float) for k, v in self.terms_f.items()}
        return t

    @terms.setter
    def terms(self, value) -> None:
        self.terms_f = {k: np.asarray(v, dtype=float).tolist() for k, v in value.items()}
        self._made().pop("terms", None)

    def __repr__(self) -> str:
        return (f"PositionCommand(accel={list(self.accel_f)}, thrust_n={self.thrust_n!r}, "
                f"q_d={list(self.q_d_f)}, saturated={self.saturated!r})")


def limit_tilt(bz_x: float, bz_y: float, bz_z: float, tilt_max_rad: float) -> tuple[float, float, float, bool]:
    """Unit body z axis limited to ``tilt_max_rad`` from the NED down axis (PX4 ``limitTilt``).

    Returns the limited axis and whether the limit acted. Where the axis has no horizontal
    component to tilt towards (it points straight up: the wanted acceleration is a fall faster
    than g), the result is level rather than PX4's arbitrary tilt towards +x.
    """
    cos_tilt = bz_z if bz_z < 1.0 else 1.0           # max(-1.0, min(1.0, bz_z)) without the calls
    if not cos_tilt > -1.0:
        cos_tilt = -1.0
    if math.acos(cos_tilt) <= tilt_max_rad:
        return bz_x, bz_y, bz_z, False
    h = math.hypot(bz_x, bz_y)
    if h < _EPS:
        return 0.0, 0.0, 1.0, True
    s = math.sin(tilt_max_rad) / h
    return bz_x * s, bz_y * s, math.cos(tilt_max_rad), True


def bodyz_to_attitude(bz_x: float, bz_y: float, bz_z: float, yaw_rad: float) -> np.ndarray:
    """PX4 ``ControlMath::bodyzToAttitude``: the attitude whose body z axis is the given unit vector
    and whose heading is ``yaw_rad`` (the body x axis lies in the plane of z_b and the yaw direction)."""
    return np.array(_bodyz_to_attitude_f(bz_x, bz_y, bz_z, yaw_rad))


def _bodyz_to_attitude_f(bz_x: float, bz_y: float, bz_z: float, yaw_rad: float
                         ) -> tuple[float, float, float, float]:
    """:func:`bodyz_to_attitude` as a tuple of floats (the loop's path: no array)."""
    n = math.sqrt(bz_x * bz_x + bz_y * bz_y + bz_z * bz_z)
    if n < _EPS:
        bz_x, bz_y, bz_z = 0.0, 0.0, 1.0
    else:
        bz_x, bz_y, bz_z = bz_x / n, bz_y / n, bz_z / n
    # y_c: the yaw direction rotated by +90 deg in the horizontal plane
    yc_x, yc_y = -math.sin(yaw_rad), math.cos(yaw_rad)
    # body x = y_c x body z
    bx_x = yc_y * bz_z
    bx_y = -yc_x * bz_z
    bx_z = yc_x * bz_y - yc_y * bz_x
    if bz_z < 0.0:  # keep the nose to the front while upside down (PX4)
        bx_x, bx_y, bx_z = -bx_x, -bx_y, -bx_z
    if abs(bz_z) < 1e-6:  # thrust in the horizontal plane: yaw is undefined, PX4 points x down
        bx_x, bx_y, bx_z = 0.0, 0.0, 1.0
    nx = math.sqrt(bx_x * bx_x + bx_y * bx_y + bx_z * bx_z)
    bx_x, bx_y, bx_z = bx_x / nx, bx_y / nx, bx_z / nx
    # body y = body z x body x
    by_x = bz_y * bx_z - bz_z * bx_y
    by_y = bz_z * bx_x - bz_x * bx_z
    by_z = bz_x * bx_y - bz_y * bx_x
    return _quat_from_columns(bx_x, bx_y, bx_z, by_x, by_y, by_z, bz_x, bz_y, bz_z)


def _quat_from_columns(m00, m10, m20, m01, m11, m21, m02, m12, m22
                       ) -> tuple[float, float, float, float]:
    """``quaternion.from_rotation_matrix`` (Shepperd, canonical) on the matrix columns as floats."""
    tr = m00 + m11 + m22
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        w, x, y, z = 0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s
    elif m00 > m11 and m00 > m22:
        s = 2.0 * math.sqrt(1.0 + m00 - m11 - m22)
        w, x, y, z = (m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s
    elif m11 > m22:
        s = 2.0 * math.sqrt(1.0 + m11 - m00 - m22)
        w, x, y, z = (m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s
    else:
        s = 2.0 * math.sqrt(1.0 + m22 - m00 - m11)
        w, x, y, z = (m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if w < 0.0:
        n = -n
    return w / n, x / n, y / n, z / n


def _vec3(name: str, x) -> np.ndarray:
    if type(x) is np.ndarray and x.shape == (3,) and x.dtype == np.float64:
        a = x                       # the common case, checked without new arrays
    else:
        a = np.asarray(x, dtype=float)
        if a.shape != (3,):
            raise ValueError(f"{name} must have shape (3,), got {a.shape}")
    c0, c1, c2 = a.tolist()
    if not (math.isfinite(c0) and math.isfinite(c1) and math.isfinite(c2)):
        raise NonFiniteError(name, [c0, c1, c2])
    return a


def _floats3(name: str, x) -> tuple[float, float, float]:
    vals = x.tolist() if type(x) is np.ndarray else x
    try:
        c0, c1, c2 = vals
        if not (type(c0) is float and type(c1) is float and type(c2) is float):
            c0, c1, c2 = float(c0), float(c1), float(c2)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must have 3 components, got {x!r}") from None
    if not (math.isfinite(c0) and math.isfinite(c1) and math.isfinite(c2)):
        raise NonFiniteError(name, [c0, c1, c2])
    return c0, c1, c2


_SEQUENCES = (tuple, list)
_NAMES15 = ("p_ref", "v_ref", "a_ref", "p", "v")


def _floats15(p_ref, v_ref, a_ref, p, v) -> tuple:
    """:func:`_floats3` of the five 3-vectors of an update, as 15 floats. On the flight's path
    they are tuples or lists of floats: checked at once (3 each, and a finite float sum: no
    non-number, nan or inf); anything else, or a sum that overflows, goes component by component
    through :func:`_floats3` (which converts, and names what is wrong)."""
    if (type(p_ref) in _SEQUENCES and type(v_ref) in _SEQUENCES and type(a_ref) in _SEQUENCES
            and type(p) in _SEQUENCES and type(v) in _SEQUENCES):
        vals = (*p_ref, *v_ref, *a_ref, *p, *v)
        if len(vals) == 15 and len(p_ref) == len(v_ref) == len(a_ref) == len(p) == 3:
            try:
                s = sum(vals)
            except TypeError:
                s = None
            if type(s) is float and math.isfinite(s):
                return vals
    return tuple(c for name, x in zip(_NAMES15, (p_ref, v_ref, a_ref, p, v))
                 for c in _floats3(name, x))


def _floats4(name: str, x) -> tuple[float, float, float, float]:
    vals = x.tolist() if type(x) is np.ndarray else x
    try:
        c0, c1, c2, c3 = (float(c) for c in vals)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must have 4 components, got {x!r}") from None
    if not (math.isfinite(c0) and math.isfinite(c1) and math.isfinite(c2) and math.isfinite(c3)):
        raise NonFiniteError(name, [c0, c1, c2, c3])
    return c0, c1, c2, c3


class PositionLoop:
    """Fig. 2 outer loop around a 3-channel (x, y, z NED) controller.

    ``controller``: any object of the ``Controller`` shape (design.md) built for 3 channels whose
    output is an acceleration in m/s^2. ``tilt_max_rad`` in (0, pi/2); thrusts in newtons with
    ``0 <= thrust_min_n < thrust_max_n``.
    """

    def __init__(self, controller, mass_kg: float, g: float, tilt_max_rad: float,
                 thrust_min_n: float, thrust_max_n: float, feedforward: bool = True,
                 thrust_projection: str = "planned"):
        for name, val in (("mass_kg", mass_kg), ("g", g), ("tilt_max_rad", tilt_max_rad),
                          ("thrust_min_n", thrust_min_n), ("thrust_max_n", thrust_max_n)):
            if not isinstance(val, (int, float)) or not math.isfinite(val):
                raise ParameterError(name, "a finite number", val)
        for name, val in (("mass_kg", mass_kg), ("g", g)):
            if val <= 0.0:
                raise ParameterError(name, "a number > 0", val)
        if not 0.0 < tilt_max_rad < 0.5 * math.pi:
            raise ParameterError("tilt_max_rad", "a number in (0, pi/2)", tilt_max_rad)
        if not 0.0 <= thrust_min_n:
            raise ParameterError("thrust_min_n", "a number >= 0", thrust_min_n)
        if not thrust_min_n < thrust_max_n:
            raise ParameterError("thrust_max_n", f"a number > thrust_min_n ({thrust_min_n:g} N)",
                                 thrust_max_n)
        if mass_kg * g >= thrust_max_n:
            raise ParameterError("thrust_max_n", f"a thrust (N) that holds the weight {mass_kg * g:.3f} N",
                                 thrust_max_n)
        self.controller = controller
        self.mass_kg = float(mass_kg)
        self.g = float(g)
        self.tilt_max_rad = float(tilt_max_rad)
        self.thrust_min_n = float(thrust_min_n)
        self.thrust_max_n = float(thrust_max_n)
        self.feedforward = bool(feedforward)
        if thrust_projection not in THRUST_PROJECTIONS:
            raise ParameterError("thrust_projection", f"one of {THRUST_PROJECTIONS}", thrust_projection)
        self.thrust_projection = thrust_projection

    @property
    def hover_thrust_n(self) -> float:
        return self.mass_kg * self.g

    def set_thrust_limits(self, thrust_min_n: float, thrust_max_n: float) -> None:
        """A new clip of the collective thrust (N), ``0 <= thrust_min_n < thrust_max_n``, finite.

        The flight service sets it each step from its normalised gate limits at the live
        hover-thrust estimate, so that this clip and the gate's are the same thrust."""
        lo, hi = float(thrust_min_n), float(thrust_max_n)
        if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 <= lo < hi):
            raise ValueError(f"need finite 0 <= thrust_min_n < thrust_max_n, got {thrust_min_n}, {thrust_max_n}")
        self.thrust_min_n, self.thrust_max_n = lo, hi

    def reset(self) -> None:
        self.controller.reset()

    def update(self, p_ref, v_ref, a_ref, yaw_ref: float, p, v, dt_s: float,
               accel_offset=None, q=None) -> PositionCommand:
        """One outer-loop step. ``accel_offset`` (m/s^2, NED, optional) is added to the controller
        output before the limits: the simulator injects the paper's control-input noise there.
        ``q``: the current attitude (needed with ``thrust_projection="current"``, else unused)."""
        try:        # the flight's path: five 3-sequences of floats, checked by one finite sum
            rx, ry, rz = p_ref
            vx, vy, vz = v_ref
            fx, fy, fz = a_ref
            px, py, pz = p
            wx, wy, wz = v
            s = rx + ry + rz + vx + vy + vz + fx + fy + fz + px + py + pz + wx + wy + wz
        except (TypeError, ValueError):
            s = None
        if type(s) is not float or not math.isfinite(s):    # anything else: converted, or named
            (rx, ry, rz, vx, vy, vz, fx, fy, fz, px, py, pz,
             wx, wy, wz) = _floats15(p_ref, v_ref, a_ref, p, v)
        if not math.isfinite(yaw_ref):
            raise NonFiniteError("yaw_ref", yaw_ref)
        if not (math.isfinite(dt_s) and dt_s > 0.0):
            raise ValueError(f"dt_s must be positive and finite, got {dt_s!r}")

        d = self.__dict__
        if "_update3" not in d:
            self._cache_controller()
        update3 = d["_update3"]
        if update3 is not None:
            ux, uy, uz = update3(rx - px, ry - py, rz - pz, vx - wx, vy - wy, vz - wz, dt_s)
        else:
            u = self.controller.update(np.array([rx - px, ry - py, rz - pz]),
                                       np.array([vx - wx, vy - wy, vz - wz]), dt_s)
            ux, uy, uz = np.asarray(u, dtype=float).tolist()
        lx, ly, lz, hx, hy, hz = d["_lim_cache"]
        control_limited = not (lx < ux < hx and ly < uy < hy and lz < uz < hz)
        if accel_offset is not None:
            if type(accel_offset) is tuple and len(accel_offset) == 3:    # the flight's path
                ox, oy, oz = accel_offset
                if not (type(ox) is float and type(oy) is float and type(oz) is float
                        and math.isfinite(ox + oy + oz)):
                    ox, oy, oz = _floats3("accel_offset", accel_offset)
            else:
                ox, oy, oz = _floats3("accel_offset", accel_offset)
            ux, uy, uz = ux + ox, uy + oy, uz + oz
        if self.feedforward:
            ux, uy, uz = ux + fx, uy + fy, uz + fz
        terms = getattr(self.controller, "terms_f", None)   # the last terms as floats, if it has them
        if terms is None:
            terms = dict(self.controller.terms)
        cos_now = None
        if self.thrust_projection == "current":
            if q is None:
                raise ValueError("q (the current attitude) is needed with thrust_projection 'current'")
            qw, qx, qy, qz = _floats4("q", q)
            n2 = qw * qw + qx * qx + qy * qy + qz * qz
            if not n2 > 1e-12:
                raise ValueError(f"q must be a non-zero quaternion, got {[qw, qx, qy, qz]}")
            cos_now = (qw * qw - qx * qx - qy * qy + qz * qz) / n2
        return self._command(ux, uy, uz, float(yaw_ref), (ux, uy, uz), control_limited, terms,
                             cos_now)

    def _cache_controller(self) -> None:
        """What :meth:`update` reads of the controller each step, looked up once: its plain-float
        3-channel ``update3`` if it has one (same results; else None) and its output limits as
        6 floats (they are fixed)."""
        c = self.controller
        d = self.__dict__
        d["_update3"] = getattr(c, "update3", None) if getattr(c, "channels", 3) == 3 else None
        lo, hi = self._limits()
        d["_lim_cache"] = (*lo, *hi)

    def _limits(self):
        """The controller's output limits as two 3-lists of floats."""
        lo, hi = self.controller.output_limits
        return (np.broadcast_to(np.asarray(lo, dtype=float), (3,)).tolist(),
                np.broadcast_to(np.asarray(hi, dtype=float), (3,)).tolist())

    def command_from_accel(self, accel, yaw_ref: float) -> PositionCommand:
        """Thrust and attitude for a wanted acceleration (steps 3-7 alone; no controller update)."""
        a = _vec3("accel", accel)
        if not math.isfinite(yaw_ref):
            raise NonFiniteError("yaw_ref", yaw_ref)
        ax, ay, az = a.tolist()
        return self._command(ax, ay, az, float(yaw_ref), (ax, ay, az), False, {})

    def _command(self, ax, ay, az, yaw, accel, control_limited, terms, cos_now=None) -> PositionCommand:
        m = self.mass_kg
        # specific force f = a - g e_z; body z = -f / |f|
        fx, fy, fz = ax, ay, az - self.g
        fn = math.sqrt(fx * fx + fy * fy + fz * fz)
        if fn < _EPS:
            bzx, bzy, bzz = 0.0, 0.0, 1.0
        else:
            bzx, bzy, bzz = -fx / fn, -fy / fn, -fz / fn
        bzx, bzy, bzz, tilt_limited = limit_tilt(bzx, bzy, bzz, self.tilt_max_rad)

        up = -fz  # wanted upward specific force (m/s^2)
        thrust_limited = False
        if up <= 0.0:
            thrust = self.thrust_min_n
            thrust_limited = True
        else:
            if cos_now is None:
                thrust = m * up / bzz
            else:
                thrust = m * up / max(cos_now, math.cos(self.tilt_max_rad))
            if thrust > self.thrust_max_n:
                thrust_limited = True
                t_up = m * up
                if t_up >= self.thrust_max_n:
                    # not even the vertical share fits: all of it goes up
                    bzx, bzy, bzz = 0.0, 0.0, 1.0
                    tilt_limited = tilt_limited or math.hypot(fx, fy) > _EPS
                else:
                    # vertical priority: the horizontal share is what is left of thrust_max
                    t_h = math.sqrt(self.thrust_max_n ** 2 - t_up * t_up)
                    h = math.hypot(bzx, bzy)
                    if h > _EPS:
                        bzx, bzy = bzx / h * t_h / self.thrust_max_n, bzy / h * t_h / self.thrust_max_n
                    bzz = t_up / self.thrust_max_n
                thrust = self.thrust_max_n
            elif thrust < self.thrust_min_n:
                thrust = self.thrust_min_n
                thrust_limited = True

        # (the thrust is a float, the flags bools: limit_tilt's, these and the caller's)
        return PositionCommand(
            accel, thrust, _bodyz_to_attitude_f(bzx, bzy, bzz, yaw), terms,
            tilt_limited or thrust_limited or control_limited, tilt_limited, thrust_limited,
            control_limited, (bzx, bzy, bzz))
