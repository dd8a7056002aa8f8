"""Rigid-body quadrotor: the paper's eq. 7 as the notes correct it, in NED earth / FRD body, with
the rotor forces of eq. 8 (or, with ``thrust_model: linear``, thrust linear in the motor command
as PX4's SIH has it), first-order motor lag, linear drag, wind and a ground plane.

    m a     = R(q) [0, 0, -u1] + m g e_z - diag(K1, K2, K3) v + F_wind        (NED, eq. 7)
    I w_dot = tau - w x (I w) - diag(K4, K5, K6) w + tau_dist                   (FRD, eq. 7)
    q_dot   = 1/2 q (x) [0, w]                                                 (eq. 6)
    w_i_dot = (w_cmd_i - w_i) / motor_tau_s, w_cmd_i clipped to the rotor limits

(u1, tau) = eq. 8 of the rotor speeds (``mixer.allocation_matrix``). Integration: classic RK4 at
the physics step on (p, v, q, w); the rotor speeds are decoupled first-order lags and are taken
exactly (``w_i(t) = c + (w_i0 - c) exp(-t / tau)``, at the RK4 stage times), so any ``dt_s`` is
stable for them; the quaternion is renormalised after every step.

Ground: a plane at ``z = ground_z_m`` (NED, down positive; default 0). The vehicle never goes
below it (z <= ground_z_m). Touching it with the net force (thrust + gravity + wind) pushing down,
it rests: velocity and body rates zero, attitude levelled on its legs (yaw kept), ``on_ground``
True. It lifts off as soon as the thrust's vertical component exceeds the weight.

Performance: the inner loop runs on plain Python floats (``step_flat`` / ``step_n_flat`` on a flat
list, see ``pack`` / ``unpack``); :class:`QuadState` with numpy arrays is only the API boundary.
Measured on the shared 2-core development machine (CPython 3.11): about 9 us per step through
``step_n_flat``, 10-11 us through ``step_flat`` called once per step, about 20 us through
``step`` (QuadState in and out).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from companion.core.mixer import allocation_matrix
from companion.core.vehicle import VehicleParams

# flat state layout: 0-2 p, 3-5 v, 6-9 q (w, x, y, z), 10-12 omega, 13-16 rotors, 17 on_ground
FLAT_SIZE = 18


@dataclass
class QuadState:
    """Vehicle state: p, v (3,) NED m, m/s; q (4,) body -> NED; omega (3,) FRD rad/s;
    rotors (4,) rad/s; on_ground: resting on the ground plane."""

    p: np.ndarray = field(default_factory=lambda: np.zeros(3))
    v: np.ndarray = field(default_factory=lambda: np.zeros(3))
    q: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))
    omega: np.ndarray = field(default_factory=lambda: np.zeros(3))
    rotors: np.ndarray = field(default_factory=lambda: np.zeros(4))
    on_ground: bool = False

    def copy(self) -> "QuadState":
        return QuadState(self.p.copy(), self.v.copy(), self.q.copy(), self.omega.copy(),
                         self.rotors.copy(), self.on_ground)



class Quadrotor:
    """The model of one vehicle. Stateless apart from its parameters: ``step`` maps a state to the
    next one, so one instance can step several states."""

    def __init__(self, params: VehicleParams, ground_z_m: float | None = 0.0):
        self.params = params
        self.ground_z_m = None if ground_z_m is None else float(ground_z_m)
        m = allocation_matrix(params)
        self._mix = tuple(tuple(float(v) for v in row) for row in m)
        self._m = params.mass_kg
        self._g = params.g
        self._ix, self._iy, self._iz = (float(v) for v in params.inertia)
        self._k1, self._k2, self._k3 = (float(v) for v in params.drag_linear)
        self._k4, self._k5, self._k6 = (float(v) for v in params.drag_angular)
        self._wmin = params.rotor_min_rad_s
        self._wmax = params.rotor_max_rad_s
        self._tau = params.motor_tau_s
        self._build_fast_path()

    def _build_fast_path(self) -> None:
        """Constants and the two closures of the RK4 inner loop (plain floats)."""
        m_inv = 1.0 / self._m
        ix, iy, iz = self._ix, self._iy, self._iz
        self._m_inv = m_inv
        self._jx, self._jy, self._jz = 1.0 / ix, 1.0 / iy, 1.0 / iz
        # per squared rotor speed: specific thrust (1/m) and angular accelerations (1/I)
        (t1, t2, t3, t4), (x1, x2, x3, x4), (y1, y2, y3, y4), (z1, z2, z3, z4) = (
            tuple(v * f for v in row) for row, f in zip(self._mix, (m_inv, 1.0 / ix, 1.0 / iy, 1.0 / iz)))

        def stage(r1, r2, r3, r4, awx, awy, awz, bx, by, bz):
            s1, s2, s3, s4 = r1 * r1, r2 * r2, r3 * r3, r4 * r4
            return (t1 * s1 + t2 * s2 + t3 * s3 + t4 * s4, awx, awy, awz,
                    x1 * s1 + x2 * s2 + x3 * s3 + x4 * s4 + bx,
                    y1 * s1 + y2 * s2 + y3 * s3 + y4 * s4 + by,
                    z1 * s1 + z2 * s2 + z3 * s3 + z4 * s4 + bz)

        if self.params.linear_thrust:
            # thrust and torque linear in the command (vehicle.py): eq. 8's matrix on w_max w_i
            wm = self._wmax
            t1, t2, t3, t4, x1, x2, x3, x4, y1, y2, y3, y4, z1, z2, z3, z4 = (
                wm * v for v in (t1, t2, t3, t4, x1, x2, x3, x4, y1, y2, y3, y4, z1, z2, z3, z4))

            def stage(r1, r2, r3, r4, awx, awy, awz, bx, by, bz):   # noqa: F811 (the linear twin)
                return (t1 * r1 + t2 * r2 + t3 * r3 + t4 * r4, awx, awy, awz,
                        x1 * r1 + x2 * r2 + x3 * r3 + x4 * r4 + bx,
                        y1 * r1 + y2 * r2 + y3 * r3 + y4 * r4 + by,
                        z1 * r1 + z2 * r2 + z3 * r3 + z4 * r4 + bz)

        k1, k2, k3 = self._k1 * m_inv, self._k2 * m_inv, self._k3 * m_inv
        cx, cy, cz = (iy - iz) / ix, (iz - ix) / iy, (ix - iy) / iz
        k4, k5, k6 = self._k4 / ix, self._k5 / iy, self._k6 / iz

        def deriv(vx, vy, vz, qw, qx, qy, qz, p, q, r, F):
            t = F[0]
            return (
                -t * 2.0 * (qw * qy + qx * qz) - k1 * vx + F[1],
                -t * 2.0 * (qy * qz - qw * qx) - k2 * vy + F[2],
                -t * (1.0 - 2.0 * (qx * qx + qy * qy)) - k3 * vz + F[3],
                0.5 * (-qx * p - qy * q - qz * r),
                0.5 * (qw * p + qy * r - qz * q),
                0.5 * (qw * q - qx * r + qz * p),
                0.5 * (qw * r + qx * q - qy * p),
                F[4] + cx * q * r - k4 * p,
                F[5] + cy * r * p - k5 * q,
                F[6] + cz * p * q - k6 * r,
            )

        self._stage = stage
        self._deriv = deriv

    # -- state conversion ------------------------------------------------------------------------
    @staticmethod
    def pack(state: QuadState) -> list[float]:
        """QuadState -> flat list of FLAT_SIZE floats (the fast path's state)."""
        out = [float(v) for v in state.p] + [float(v) for v in state.v]
        out += [float(v) for v in state.q] + [float(v) for v in state.omega]
        out += [float(v) for v in state.rotors]
        out.append(1.0 if state.on_ground else 0.0)
        if len(out) != FLAT_SIZE:
            raise ValueError("a QuadState has p, v, omega (3,), q, rotors (4,)")
        return out

    @staticmethod
    def unpack(x) -> QuadState:
        """Flat list -> QuadState (new arrays)."""
        return QuadState(np.array(x[0:3], dtype=float), np.array(x[3:6], dtype=float),
                         np.array(x[6:10], dtype=float), np.array(x[10:13], dtype=float),
                         np.array(x[13:17], dtype=float), bool(x[17]))

    # -- convenience states ----------------------------------------------------------------------
    def hover_state(self, p=None, yaw: float = 0.0) -> QuadState:
        """Level, at rest at ``p`` (NED, default origin), rotors at the hover speed."""
        pos = np.zeros(3) if p is None else np.array(p, dtype=float)
        w = self.params.hover_rotor_speed_rad_s
        on_ground = self.ground_z_m is not None and pos[2] >= self.ground_z_m
        return QuadState(pos, np.zeros(3), np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]),
                         np.zeros(3), np.full(4, w), on_ground)

    def resting_state(self, north_m: float = 0.0, east_m: float = 0.0, yaw: float = 0.0) -> QuadState:
        """Disarmed on the ground plane (rotors stopped) at (north_m, east_m), heading ``yaw`` rad."""
        z = 0.0 if self.ground_z_m is None else self.ground_z_m
        return QuadState(np.array([north_m, east_m, z]), np.zeros(3),
                         np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]), np.zeros(3),
                         np.zeros(4), self.ground_z_m is not None)

    # -- forces ----------------------------------------------------------------------------------
    def _forces(self, r1: float, r2: float, r3: float, r4: float):
        e = self.params.rotor_effect
        s1, s2, s3, s4 = e(r1), e(r2), e(r3), e(r4)
        m0, m1, m2, m3 = self._mix
        return (m0[0] * s1 + m0[1] * s2 + m0[2] * s3 + m0[3] * s4,
                m1[0] * s1 + m1[1] * s2 + m1[2] * s3 + m1[3] * s4,
                m2[0] * s1 + m2[1] * s2 + m2[2] * s3 + m2[3] * s4,
                m3[0] * s1 + m3[1] * s2 + m3[2] * s3 + m3[3] * s4)

    def acceleration(self, state: QuadState, wind_force_n=None) -> np.ndarray:
        """NED acceleration (m/s^2) of ``state`` at its rotor speeds: eq. 7; zero when resting.

        An accelerometer reads ``R(q)^T (a - g e_z)``.
        """
        if state.on_ground:
            return np.zeros(3)
        fw = (0.0, 0.0, 0.0) if wind_force_n is None else tuple(float(v) for v in wind_force_n)
        t = self._forces(*(float(v) for v in state.rotors))[0]
        qw, qx, qy, qz = (float(v) for v in state.q)
        vx, vy, vz = (float(v) for v in state.v)
        m = self._m
        return np.array([
            (-t * 2.0 * (qw * qy + qx * qz) - self._k1 * vx + fw[0]) / m,
            (-t * 2.0 * (qy * qz - qw * qx) - self._k2 * vy + fw[1]) / m,
            (-t * (1.0 - 2.0 * (qx * qx + qy * qy)) - self._k3 * vz + fw[2]) / m + self._g,
        ])

    # -- stepping --------------------------------------------------------------------------------
    def step(self, state: QuadState, rotor_cmd_rad_s, dt_s: float, wind_force_n=None,
             torque_dist_nm=None) -> QuadState:
        """One RK4 step of ``dt_s`` with constant rotor command (4,) rad/s, wind force (3,) N NED
        and disturbance torque (3,) N m FRD. Returns a new state; raises ValueError on non-finite
        input."""
        c = [float(v) for v in rotor_cmd_rad_s]
        if len(c) != 4:
            raise ValueError(f"rotor_cmd_rad_s has 4 values, got {len(c)}")
        fw = (0.0, 0.0, 0.0) if wind_force_n is None else tuple(float(v) for v in wind_force_n)
        td = (0.0, 0.0, 0.0) if torque_dist_nm is None else tuple(float(v) for v in torque_dist_nm)
        x = self.step_flat(self.pack(state), c[0], c[1], c[2], c[3], float(dt_s),
                           fw[0], fw[1], fw[2], td[0], td[1], td[2])
        return self.unpack(x)

    def step_n(self, state: QuadState, rotor_cmd_rad_s, dt_s: float, n: int, wind_force_n=None,
               torque_dist_nm=None) -> QuadState:
        """``n`` steps of ``dt_s`` with the same command, wind and torque (see :meth:`step`)."""
        c = tuple(float(v) for v in rotor_cmd_rad_s)
        if len(c) != 4:
            raise ValueError(f"rotor_cmd_rad_s has 4 values, got {len(c)}")
        fw = (0.0, 0.0, 0.0) if wind_force_n is None else tuple(float(v) for v in wind_force_n)
        td = (0.0, 0.0, 0.0) if torque_dist_nm is None else tuple(float(v) for v in torque_dist_nm)
        return self.unpack(self.step_n_flat(self.pack(state), c, float(dt_s), int(n), fw, td))

    def step_n_flat(self, x: list, cmd, dt_s: float, n: int, wind_force_n=(0.0, 0.0, 0.0),
                    torque_dist_nm=(0.0, 0.0, 0.0)) -> list:
        """Fast path: ``n`` steps on a flat state (``pack``), cmd a 4-tuple of floats."""
        c1, c2, c3, c4 = cmd
        fx, fy, fz = wind_force_n
        tx, ty, tz = torque_dist_nm
        step = self.step_flat
        for _ in range(n):
            x = step(x, c1, c2, c3, c4, dt_s, fx, fy, fz, tx, ty, tz)
        return x

    def step_flat(self, x: list, c1: float, c2: float, c3: float, c4: float, dt_s: float,
                  fwx: float = 0.0, fwy: float = 0.0, fwz: float = 0.0,
                  tdx: float = 0.0, tdy: float = 0.0, tdz: float = 0.0) -> list:
        """Fast path: one RK4 step on a flat state list (FLAT_SIZE floats); returns a new list."""
        if not (dt_s > 0.0 and math.isfinite(c1 + c2 + c3 + c4 + fwx + fwy + fwz + tdx + tdy + tdz
                                             + dt_s)):
            raise ValueError("Quadrotor.step: rotor command, wind, torque and dt_s must be finite "
                             f"(dt_s > 0), got cmd {[c1, c2, c3, c4]}, wind {[fwx, fwy, fwz]}, "
                             f"torque {[tdx, tdy, tdz]}, dt_s {dt_s}")
        wmin, wmax = self._wmin, self._wmax
        c1 = wmin if c1 < wmin else (wmax if c1 > wmax else c1)
        c2 = wmin if c2 < wmin else (wmax if c2 > wmax else c2)
        c3 = wmin if c3 < wmin else (wmax if c3 > wmax else c3)
        c4 = wmin if c4 < wmin else (wmax if c4 > wmax else c4)
        r1, r2, r3, r4 = x[13], x[14], x[15], x[16]
        tau = self._tau
        if tau > 0.0:
            eh = math.exp(-0.5 * dt_s / tau)
            ef = eh * eh
            h1, h2, h3, h4 = (c1 + (r1 - c1) * eh, c2 + (r2 - c2) * eh,
                              c3 + (r3 - c3) * eh, c4 + (r4 - c4) * eh)
            e1, e2, e3, e4 = (c1 + (r1 - c1) * ef, c2 + (r2 - c2) * ef,
                              c3 + (r3 - c3) * ef, c4 + (r4 - c4) * ef)
        else:
            r1, r2, r3, r4 = h1, h2, h3, h4 = e1, e2, e3, e4 = c1, c2, c3, c4
        m_inv = self._m_inv
        awx, awy, awz = fwx * m_inv, fwy * m_inv, fwz * m_inv + self._g
        bx, by, bz = tdx * self._jx, tdy * self._jy, tdz * self._jz
        stage = self._stage
        F0 = stage(r1, r2, r3, r4, awx, awy, awz, bx, by, bz)
        Fh = stage(h1, h2, h3, h4, awx, awy, awz, bx, by, bz)
        F1 = stage(e1, e2, e3, e4, awx, awy, awz, bx, by, bz)
        deriv = self._deriv

        px, py, pz, vx, vy, vz, qw, qx, qy, qz, wp, wq, wr = x[:13]
        hh = 0.5 * dt_s
        a = deriv(vx, vy, vz, qw, qx, qy, qz, wp, wq, wr, F0)
        v2 = (vx + hh * a[0], vy + hh * a[1], vz + hh * a[2])
        b = deriv(v2[0], v2[1], v2[2], qw + hh * a[3], qx + hh * a[4], qy + hh * a[5],
                  qz + hh * a[6], wp + hh * a[7], wq + hh * a[8], wr + hh * a[9], Fh)
        v3 = (vx + hh * b[0], vy + hh * b[1], vz + hh * b[2])
        c = deriv(v3[0], v3[1], v3[2], qw + hh * b[3], qx + hh * b[4], qy + hh * b[5],
                  qz + hh * b[6], wp + hh * b[7], wq + hh * b[8], wr + hh * b[9], Fh)
        v4 = (vx + dt_s * c[0], vy + dt_s * c[1], vz + dt_s * c[2])
        d = deriv(v4[0], v4[1], v4[2], qw + dt_s * c[3], qx + dt_s * c[4], qy + dt_s * c[5],
                  qz + dt_s * c[6], wp + dt_s * c[7], wq + dt_s * c[8], wr + dt_s * c[9], F1)
        s6 = dt_s / 6.0
        # position: its derivative is the velocity at each stage
        px += s6 * (vx + 2.0 * v2[0] + 2.0 * v3[0] + v4[0])
        py += s6 * (vy + 2.0 * v2[1] + 2.0 * v3[1] + v4[1])
        pz += s6 * (vz + 2.0 * v2[2] + 2.0 * v3[2] + v4[2])
        vx += s6 * (a[0] + 2.0 * b[0] + 2.0 * c[0] + d[0])
        vy += s6 * (a[1] + 2.0 * b[1] + 2.0 * c[1] + d[1])
        vz += s6 * (a[2] + 2.0 * b[2] + 2.0 * c[2] + d[2])
        qw += s6 * (a[3] + 2.0 * b[3] + 2.0 * c[3] + d[3])
        qx += s6 * (a[4] + 2.0 * b[4] + 2.0 * c[4] + d[4])
        qy += s6 * (a[5] + 2.0 * b[5] + 2.0 * c[5] + d[5])
        qz += s6 * (a[6] + 2.0 * b[6] + 2.0 * c[6] + d[6])
        wp += s6 * (a[7] + 2.0 * b[7] + 2.0 * c[7] + d[7])
        wq += s6 * (a[8] + 2.0 * b[8] + 2.0 * c[8] + d[8])
        wr += s6 * (a[9] + 2.0 * b[9] + 2.0 * c[9] + d[9])
        n = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        qw, qx, qy, qz = qw / n, qx / n, qy / n, qz / n
        on_ground = 0.0
        gz = self.ground_z_m
        if gz is not None and pz >= gz:
            pz = gz
            if vz > 0.0:
                vz = 0.0
            # net vertical force at the end of the step (drag vanishes at rest)
            fz = (-F1[0] * (1.0 - 2.0 * (qx * qx + qy * qy)) + awz) * self._m
            if fz >= 0.0:
                # resting on the legs: stopped, levelled, heading kept
                vx = vy = vz = 0.0
                wp = wq = wr = 0.0
                yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
                qw, qx, qy, qz = math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw)
                on_ground = 1.0
        return [px, py, pz, vx, vy, vz, qw, qx, qy, qz, wp, wq, wr, e1, e2, e3, e4, on_ground]
