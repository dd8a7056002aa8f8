"""The inner loop of Fig. 2: error quaternion -> body torques (or body-rate commands).

Eq. 20 gives the attitude error as a quaternion. Torques act in the body frame, so the loop uses
the body-frame form ``q_e = q_a* (x) q_d`` (PX4 ``AttitudeControl``), canonicalised (w >= 0) so that
q and -q command the same (no unwinding), and as a vector ``e = 2 imag(q_e)``
(``quaternion.error_vector``; for small errors the rotation vector from the actual to the wanted
attitude). Optionally (``yaw_weight < 1``) the heading part is weighted down as PX4 does, so that a
vehicle with little yaw authority corrects its thrust axis first. With ``e_dot = omega_ff - omega`` the 3-channel controller (any of eqs. 15-18) gives a
wanted angular acceleration ``u`` (rad/s^2), and eq. 7's rotational law
``I w_dot = tau - w x (I w) - K_ang w`` is inverted for the torque:

    tau = I u + w x (I w)        (inertia-scaled, plus the gyroscopic term)

The second output form is a body-rate command, the PX4 attitude P law that the flight controller
runs before its rate loop: ``w_sp = clip(k_att e + omega_ff, -rate_max, rate_max)``.

Pure: math and numpy only; time comes in as ``dt_s``. The error is computed with plain floats (it
runs at the attitude rate) and is checked against ``quaternion.error_vector`` by the unit tests.
"""
from __future__ import annotations

import math

import numpy as np

from companion.core.errors import NonFiniteError, ParameterError

#: PX4's default MC_ROLL_P, MC_PITCH_P, MC_YAW_P (1/s): attitude error (rad) -> rate command (rad/s)
PX4_ATTITUDE_P = (6.5, 6.5, 2.8)


def _canonical_sign(w: float, x: float, y: float, z: float) -> float:
    """2 or -2: the sign that makes the first non-zero component positive (PX4's ``canonical()``),
    so that even a half-turn error (w = 0) is the same for q and -q."""
    for c in (w, x, y, z):
        if abs(c) > 1e-12:
            return 2.0 if c > 0.0 else -2.0
    return 2.0


def error_vector_fast(q_d, q) -> tuple[float, float, float]:
    """``2 imag(canonical(q* (x) q_d))`` with plain floats: ``quaternion.error_vector`` (PX4's
    canonical form, which agrees with it except at an exact half turn, where it also decides)."""
    dw, dx, dy, dz = q_d
    aw, ax, ay, az = q
    w = aw * dw + ax * dx + ay * dy + az * dz
    x = aw * dx - ax * dw - ay * dz + az * dy
    y = aw * dy + ax * dz - ay * dw - az * dx
    z = aw * dz - ax * dy + ay * dx - az * dw
    k = (2.0 if w > 0.0 else -2.0) if abs(w) > 1e-12 else _canonical_sign(w, x, y, z)
    return k * x, k * y, k * z


def error_vector_weighted(q_d, q, yaw_weight: float) -> tuple[float, float, float]:
    """PX4 ``AttitudeControl``'s error with roll/pitch priority: the wanted attitude is replaced
    by the "reduced" one that only tilts the thrust axis onto the wanted one, followed by the
    fraction ``yaw_weight`` of the remaining heading change; then ``2 imag(canonical(q* (x) q_d'))``.
    ``yaw_weight = 1`` is :func:`error_vector_fast` exactly.

    Worked in the body frame: with ``E = q* (x) q_d``, the reduced rotation is the shortest one
    from the body z axis to E's z axis, ``A = normalise(1 + z_z, -z_y, z_x, 0)``; the heading part
    ``M = A* (x) E`` is a rotation about z, of which ``Y = [cos(k acos M_w), 0, 0, sin(k asin M_z)]``
    is kept, and the error quaternion is ``A (x) Y`` (PX4's ``q* (x) qd_red (x) Y``; the unit tests
    check it against a line-by-line port of PX4's form).
    """
    dw, dx, dy, dz = q_d
    aw, ax, ay, az = q
    # E = q* (x) q_d
    ew = aw * dw + ax * dx + ay * dy + az * dz
    ex = aw * dx - ax * dw - ay * dz + az * dy
    ey = aw * dy + ax * dz - ay * dw - az * dx
    ez = aw * dz - ax * dy + ay * dx - az * dw
    if yaw_weight >= 1.0:
        k = (2.0 if ew > 0.0 else -2.0) if abs(ew) > 1e-12 else _canonical_sign(ew, ex, ey, ez)
        return k * ex, k * ey, k * ez
    n2 = ew * ew + ex * ex + ey * ey + ez * ez
    # z axis of E (third column of R(E)), for a unit E
    zx = 2.0 * (ew * ey + ex * ez) / n2
    zy = 2.0 * (ey * ez - ew * ex) / n2
    zz = (ew * ew - ex * ex - ey * ey + ez * ez) / n2
    c = 1.0 + zz
    if c < 2e-10:
        # thrust axes opposite: full attitude control (PX4's corner case)
        k = (2.0 if ew > 0.0 else -2.0) if abs(ew) > 1e-12 else _canonical_sign(ew, ex, ey, ez)
        return k * ex, k * ey, k * ez
    na = math.sqrt(c * c + zy * zy + zx * zx)
    rw, rx, ry = c / na, -zy / na, zx / na           # A = (rw, rx, ry, 0)
    # M = A* (x) E (a rotation about z)
    mw = rw * ew + rx * ex + ry * ey
    mz = rw * ez - rx * ey + ry * ex
    if mw < 0.0 or (abs(mw) <= 1e-12 and mz < 0.0):   # PX4 canonical (a half turn too)
        mw, mz = -mw, -mz
    mw = 1.0 if mw > 1.0 else mw
    mz = 1.0 if mz > 1.0 else (-1.0 if mz < -1.0 else mz)
    yw = math.cos(yaw_weight * math.acos(mw))
    yz = math.sin(yaw_weight * math.asin(mz))
    # error quaternion A (x) Y
    qw = rw * yw
    qx = rx * yw + ry * yz
    qy = ry * yw - rx * yz
    qz = rw * yz
    k = (2.0 if qw > 0.0 else -2.0) if abs(qw) > 1e-12 else _canonical_sign(qw, qx, qy, qz)
    return k * qx, k * qy, k * qz


def _floats(name: str, x, n: int) -> list[float]:
    vals = x.tolist() if isinstance(x, np.ndarray) else [float(c) for c in x]
    if len(vals) != n:
        raise ValueError(f"{name} must have {n} components, got {len(vals)}")
    if not math.isfinite(math.fsum(abs(c) for c in vals)):
        raise NonFiniteError(name, vals)
    return vals


class AttitudeLoop:
    """Fig. 2 inner loop around a 3-channel (roll, pitch, yaw body axes) controller.

    ``controller``: any object of the ``Controller`` shape (design.md) built for 3 channels whose
    output is an angular acceleration (rad/s^2). ``inertia``: principal moments (kg m^2, body
    FRD). ``rate_max_rad_s``: limits of the body-rate form. ``attitude_p``: gains (1/s) of the
    body-rate form (PX4's defaults). ``gyroscopic``: add ``w x (I w)`` to the torque.
    ``yaw_weight`` in (0, 1]: 1 is the plain canonical error of eq. 20; below 1, PX4's roll/pitch
    priority (MC_YAW_WEIGHT, PX4 default 0.4): the thrust axis is corrected first and only that
    fraction of the heading error is commanded at once (:func:`error_vector_weighted`); the
    yaw gains then act on the weighted error (PX4 divides MC_YAW_P by the weight).
    """

    def __init__(self, controller, inertia, rate_max_rad_s, attitude_p=PX4_ATTITUDE_P,
                 gyroscopic: bool = True, yaw_weight: float = 1.0):
        inertia = np.asarray(inertia, dtype=float)
        rate_max = np.asarray(rate_max_rad_s, dtype=float)
        kp = np.asarray(attitude_p, dtype=float)
        for name, a in (("inertia", inertia), ("rate_max_rad_s", rate_max), ("attitude_p", kp)):
            if a.shape != (3,) or not np.all(np.isfinite(a)) or np.any(a <= 0.0):
                raise ParameterError(name, "3 positive finite numbers", a.tolist())
        self.controller = controller
        self.inertia = inertia
        self.rate_max_rad_s = rate_max
        self.attitude_p = kp
        self.gyroscopic = bool(gyroscopic)
        if not (isinstance(yaw_weight, (int, float)) and 0.0 < yaw_weight <= 1.0):
            raise ParameterError("yaw_weight", "a number in (0, 1]", yaw_weight)
        self.yaw_weight = float(yaw_weight)
        self._ix, self._iy, self._iz = inertia.tolist()
        self._rmax = rate_max.tolist()
        self._kp = kp.tolist()
        lo, hi = controller.output_limits
        self._limits = (np.broadcast_to(np.asarray(lo, dtype=float), (3,)).tolist(),
                        np.broadcast_to(np.asarray(hi, dtype=float), (3,)).tolist())
        self._error = (0.0, 0.0, 0.0)     # last attitude error vector (rad)
        self.saturated = False            # last command hit a limit
        # the controller's plain-float 3-channel path, when it has one (same results as update)
        self._update3 = getattr(controller, "update3", None) \
            if getattr(controller, "channels", 3) == 3 else None

    def reset(self) -> None:
        self.controller.reset()
        self._error = (0.0, 0.0, 0.0)
        self.saturated = False

    @property
    def error(self) -> np.ndarray:
        """The last attitude error vector (rad, body axes)."""
        return np.array(self._error)

    @property
    def terms(self) -> dict[str, np.ndarray]:
        """The controller's last individual terms (rad/s^2 each, per body axis)."""
        return self.controller.terms

    def update_torque(self, q_d, q, omega, dt_s: float, omega_ff=None) -> np.ndarray:
        """Body torque (N m, FRD) driving ``q`` to ``q_d``; ``omega`` is the body rate (rad/s)."""
        qd = _floats("q_d", q_d, 4)
        qa = _floats("q", q, 4)
        w = _floats("omega", omega, 3)
        if not (math.isfinite(dt_s) and dt_s > 0.0):
            raise ValueError(f"dt_s must be positive and finite, got {dt_s!r}")
        ff = None if omega_ff is None else _floats("omega_ff", omega_ff, 3)
        return np.array(self.update_torque_f(qd, qa, w, dt_s, omega_ff=ff))

    def update_torque_f(self, q_d, q, omega, dt_s: float, noise=None, omega_ff=None
                        ) -> tuple[float, float, float]:
        """:meth:`update_torque` on plain float sequences (the simulator's fast path).

        ``noise`` (rad/s^2, optional) is added to the controller output before the inertia
        scaling (the paper's noise on the attitude control input). Non-finite values are refused
        by the controller.
        """
        wx, wy, wz = omega
        ex, ey, ez = error_vector_weighted(q_d, q, self.yaw_weight)
        if omega_ff is None:
            rx, ry, rz = -wx, -wy, -wz
        else:
            fx, fy, fz = omega_ff
            rx, ry, rz = fx - wx, fy - wy, fz - wz
        self._error = (ex, ey, ez)
        if self._update3 is not None:
            ux, uy, uz = self._update3(ex, ey, ez, rx, ry, rz, dt_s)
        else:
            u = self.controller.update(np.array(self._error), np.array([rx, ry, rz]), dt_s)
            ux, uy, uz = u.tolist() if isinstance(u, np.ndarray) else (float(c) for c in u)
        (lx, ly, lz), (hx_, hy_, hz_) = self._limits
        self.saturated = not (lx < ux < hx_ and ly < uy < hy_ and lz < uz < hz_)
        if noise is not None:
            nx, ny, nz = noise
            ux, uy, uz = ux + nx, uy + ny, uz + nz
        ix, iy, iz = self._ix, self._iy, self._iz
        tx, ty, tz = ix * ux, iy * uy, iz * uz
        if self.gyroscopic:
            # w x (I w)
            hx, hy, hz = ix * wx, iy * wy, iz * wz
            tx += wy * hz - wz * hy
            ty += wz * hx - wx * hz
            tz += wx * hy - wy * hx
        return tx, ty, tz

    def update_rates(self, q_d, q, dt_s: float, omega_ff=None) -> np.ndarray:
        """Body-rate command (rad/s, FRD): ``clip(k_att e + omega_ff, +-rate_max)`` (PX4's attitude P).

        ``dt_s`` is checked for the caller's sake; the P law itself has no memory.
        """
        return np.array(self.update_rates_f(q_d, q, dt_s, omega_ff))

    def update_rates_f(self, q_d, q, dt_s: float, omega_ff=None) -> tuple[float, float, float]:
        """:meth:`update_rates` as a tuple of 3 floats (no array: the flight's path)."""
        qd = _floats("q_d", q_d, 4)
        qa = _floats("q", q, 4)
        if not (math.isfinite(dt_s) and dt_s > 0.0):
            raise ValueError(f"dt_s must be positive and finite, got {dt_s!r}")
        e = error_vector_weighted(qd, qa, self.yaw_weight)
        ff = (0.0, 0.0, 0.0) if omega_ff is None else _floats("omega_ff", omega_ff, 3)
        out = []
        sat = False
        for ei, ki, fi, ri in zip(e, self._kp, ff, self._rmax):
            r = ki * ei + fi
            if r > ri:
                r, sat = ri, True
            elif r < -ri:
                r, sat = -ri, True
            out.append(r)
        self._error = tuple(e)
        self.saturated = sat
        return tuple(out)
