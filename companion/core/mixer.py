"""Rotor mixing: the paper's eq. 8 (squared rotor speeds -> u1 thrust, u2..u4 body torques) and
its inverse with rotor-speed limits.

Eq. 8 as printed, "+" layout::

    [u1]   [  b    b    b    b ] [w1^2]
    [u2] = [  0  -lb    0   lb ] [w2^2]
    [u3]   [-lb    0   lb    0 ] [w3^2]
    [u4]   [  d   -d    d   -d ] [w4^2]

u1 is the collective thrust (N, along body -z), u2, u3, u4 the roll, pitch, yaw torques (N m) in
the FRD body frame. The arm length is inside u2 and u3 (the notes: it must not be multiplied in
again). Read in FRD, the printed matrix puts the rotors at (x forward, y right)::

    "+" (eq. 8):  1 rear (-l, 0)  CCW    2 right (0, +l) CW    3 front (+l, 0) CCW   4 left (0, -l) CW

("CCW" seen from above; a CCW rotor's reaction torque on the body is +z in FRD, i.e. +d w^2.)
The "x" layout follows PX4's quad_x numbering, rotors at 45 degrees, ``a = l / sqrt(2)``::

    "x" (PX4):    1 front-right (+a, +a) CCW   2 rear-left (-a, -a) CCW
                  3 front-left (+a, -a) CW     4 rear-right (-a, +a) CW

so for "x": u1 = b sum w^2, u2 = a b (-w1^2 + w2^2 + w3^2 - w4^2),
u3 = a b (w1^2 - w2^2 + w3^2 - w4^2), u4 = d (w1^2 + w2^2 - w3^2 - w4^2).

Both matrices are built from the same geometry rule (thrust b w^2 upward at (x_i, y_i):
tau_x = -y_i T_i, tau_y = x_i T_i, tau_z = s_i d w_i^2); tests check the "+" one equals eq. 8.

With ``thrust_model: linear`` (vehicle.py) the same matrix multiplies ``w_max w_i`` instead of
``w_i^2`` (thrust linear in the motor command ``w_i / w_max``); the limits and the inverse follow.

Inverse mixing (:meth:`Mixer.rotor_speeds`) solves eq. 8 for the squared speeds and, when they do
not fit in ``[w_min^2, w_max^2]``, gives priority roll/pitch > thrust > yaw (PX4's multicopter
mixer with airmode off): roll/pitch torques are kept (scaled down only if even they alone do not
fit), the collective is shifted to fit them, and the yaw torque is reduced last, so thrust has
priority over yaw. Squared speeds are finally clipped to the limits.
"""
from __future__ import annotations

import math

import numpy as np

from companion.core.vehicle import VehicleParams

# (x, y in units of the arm length, spin s: +1 CCW seen from above -> +z reaction torque)
_GEOMETRY = {
    "+": ((-1.0, 0.0, 1.0), (0.0, 1.0, -1.0), (1.0, 0.0, 1.0), (0.0, -1.0, -1.0)),
    "x": tuple((sx * math.sqrt(0.5), sy * math.sqrt(0.5), s) for sx, sy, s in
               ((1.0, 1.0, 1.0), (-1.0, -1.0, 1.0), (1.0, -1.0, -1.0), (-1.0, 1.0, -1.0))),
}


def allocation_matrix(params: VehicleParams) -> np.ndarray:
    """The 4 x 4 matrix M of eq. 8: [u1, u2, u3, u4] = M [w1^2, w2^2, w3^2, w4^2]."""
    b, d, l = params.thrust_coeff, params.torque_coeff, params.arm_m
    m = np.zeros((4, 4))
    for i, (x, y, s) in enumerate(_GEOMETRY[params.layout]):
        m[0, i] = b
        m[1, i] = -y * l * b
        m[2, i] = x * l * b
        m[3, i] = s * d
    return m


class Mixer:
    """Eq. 8 both ways for one vehicle (layout, b, d, l, rotor limits)."""

    def __init__(self, params: VehicleParams):
        self.params = params
        self.matrix = allocation_matrix(params)
        self.inverse = np.linalg.inv(self.matrix)
        self._m = tuple(tuple(float(v) for v in row) for row in self.matrix)
        inv = self.inverse
        # columns of the inverse: squared-speed change per unit thrust / torque
        self._col_t = tuple(float(inv[i, 0]) for i in range(4))
        self._col_rp = tuple((float(inv[i, 1]), float(inv[i, 2])) for i in range(4))
        self._col_y = tuple(float(inv[i, 3]) for i in range(4))
        self._linear = params.linear_thrust
        self._wmax = params.rotor_max_rad_s
        self._lo = params.rotor_effect(params.rotor_min_rad_s)
        self._hi = params.rotor_effect(params.rotor_max_rad_s)
        self.last_saturated = False

    # -- squared speeds -> forces --------------------------------------------------------------
    def forces(self, rotor_speeds) -> tuple[float, np.ndarray]:
        """Eq. 8: ``(thrust_n, torque_nm (3,))`` of four rotor speeds (rad/s)."""
        w = np.asarray(rotor_speeds, dtype=float)
        if w.shape != (4,):
            raise ValueError(f"rotor_speeds has shape (4,), got {w.shape}")
        u = self.matrix @ (self._wmax * w if self._linear else w * w)
        return float(u[0]), u[1:].copy()

    # -- forces -> rotor speeds ----------------------------------------------------------------
    def rotor_speeds(self, thrust_n: float, torque_nm) -> np.ndarray:
        """Eq. 8 inverted: rotor speeds (4,) rad/s for a collective thrust (N) and body torque (N m).

        Saturation: roll/pitch > thrust > yaw, squared speeds clipped to [w_min^2, w_max^2];
        ``last_saturated`` tells whether the request had to be changed.
        """
        t = np.asarray(torque_nm, dtype=float)
        if t.shape != (3,):
            raise ValueError(f"torque_nm has shape (3,), got {t.shape}")
        return np.array(self.rotor_speeds_f(float(thrust_n), float(t[0]), float(t[1]), float(t[2])))

    def rotor_speeds_f(self, thrust_n: float, tau_x: float, tau_y: float, tau_z: float
                       ) -> tuple[float, float, float, float]:
        """Fast path of :meth:`rotor_speeds` on plain floats (for the simulator's inner loop)."""
        if not (math.isfinite(thrust_n) and math.isfinite(tau_x) and math.isfinite(tau_y)
                and math.isfinite(tau_z)):
            raise ValueError("rotor_speeds: thrust and torques must be finite, got "
                             f"{thrust_n!r}, {[tau_x, tau_y, tau_z]!r}")
        lo, hi = self._lo, self._hi
        ct, cy = self._col_t, self._col_y
        rp = [cr * tau_x + cp * tau_y for cr, cp in self._col_rp]
        yaw = [c * tau_z for c in cy]
        saturated = False
        # 1) roll/pitch must fit in the range on their own; scale them down if not
        spread = max(rp) - min(rp)
        if spread > hi - lo:
            k = (hi - lo) / spread
            rp = [k * v for v in rp]
            saturated = True
        # 2) the collective, shifted so that roll/pitch fit (roll/pitch over thrust)
        base = [ct[i] * thrust_n + rp[i] for i in range(4)]
        top, bottom = max(base), min(base)
        shift = 0.0
        if top > hi:
            shift = hi - top
        elif bottom < lo:
            shift = lo - bottom
        if shift != 0.0:
            base = [v + shift for v in base]
            saturated = True
        # 3) yaw last: the largest fraction of the yaw torque that fits (thrust over yaw)
        k = 1.0
        for i in range(4):
            y = yaw[i]
            if y > 0.0:
                room = (hi - base[i]) / y
            elif y < 0.0:
                room = (lo - base[i]) / y
            else:
                continue
            if room < k:
                k = room
        if k < 1.0:
            k = max(0.0, k)
            saturated = True
        out = []
        wmax = self._wmax if self._linear else 0.0
        for i in range(4):
            s = base[i] + k * yaw[i]
            s = lo if s < lo else (hi if s > hi else s)
            out.append(s / wmax if wmax else math.sqrt(s))
        self.last_saturated = saturated
        return out[0], out[1], out[2], out[3]
