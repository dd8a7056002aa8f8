"""A smooth transition from where the vehicle is to where the trajectory starts.

Not an equation of the paper (its vehicle starts at rest on eq. 21's start point). A quintic
polynomial per axis matches position, velocity and acceleration at both ends (minimum jerk for
rest-to-rest), so the vehicle arrives on ``sample(0)`` of the trajectory with the trajectory's
own velocity and acceleration: no step in the reference when tracking starts. The duration is
chosen from the distance and the wanted peak speed and acceleration. Pure: no clocks.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class TransitionPoint:
    p: np.ndarray
    v: np.ndarray
    a: np.ndarray
    yaw: float
    yaw_rate: float


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


class QuinticTransition:
    def __init__(self, p0, v0, a0, yaw0: float, p1, v1, a1, yaw1: float, duration_s: float):
        if not duration_s > 0.0:
            raise ValueError("a transition needs a positive duration")
        self.duration_s = float(duration_s)
        t = self.duration_s
        p0, v0, a0 = (np.asarray(x, dtype=float) for x in (p0, v0, a0))
        p1, v1, a1 = (np.asarray(x, dtype=float) for x in (p1, v1, a1))
        # p(s) = c0 + c1 s + ... + c5 s^5 on s in [0, T]
        m = np.array([[t**3, t**4, t**5],
                      [3 * t**2, 4 * t**3, 5 * t**4],
                      [6 * t, 12 * t**2, 20 * t**3]])
        rhs = np.stack([p1 - (p0 + v0 * t + 0.5 * a0 * t * t),
                        v1 - (v0 + a0 * t),
                        a1 - a0])
        c345 = np.linalg.solve(m, rhs)                       # (3 coefficients, 3 axes)
        self._c = np.vstack([p0, v0, 0.5 * a0, c345])         # (6, 3)
        self.yaw0 = float(yaw0)
        self.dyaw = _wrap(float(yaw1) - float(yaw0))
        # per axis, c0..c5 and the products of the derivatives' integer factors with them
        # (2 c2, 3 c3, 4 c4, 6 c3, 12 c4, 24 c4), made once: the same floats as each step's
        self._axes_f = tuple((c0, c1, c2, c3, c4, c5, 2 * c2, 3 * c3, 4 * c4, 6 * c3, 12 * c4,
                              24 * c4) for c0, c1, c2, c3, c4, c5 in zip(*self._c.tolist()))

    @staticmethod
    def duration_for(p0, v0, p1, v1, v_max: float, a_max: float, min_s: float = 2.0) -> float:
        """A duration that keeps the quintic's peak speed and acceleration near the limits."""
        dist = float(np.linalg.norm(np.asarray(p1, float) - np.asarray(p0, float)))
        dv = float(np.linalg.norm(np.asarray(v1, float) - np.asarray(v0, float)))
        # rest-to-rest quintic: peak speed 1.875 d / T, peak acceleration 5.77 d / T^2
        t_v = 1.875 * dist / v_max
        t_a = math.sqrt(5.77 * dist / a_max)
        t_dv = 2.0 * dv / a_max
        return max(min_s, t_v, t_a, t_dv)

    def sample_jerk_f(self, t_s: float) -> tuple[tuple, tuple]:
        """``(sample_f(t_s), jerk_f(t_s))`` in one: :meth:`sample`'s p, v, a (3-tuples of floats)
        and yaw, and the jerk, without arrays (the flight's path): the same operations per axis,
        so the same numbers."""
        t = float(t_s)
        s = 0.0 if 0.0 > t else t                       # min(max(t, 0.0), duration) without the calls
        if self.duration_s < s:
            s = self.duration_s
        s5, s20, s60 = s * 5, s * 20, s * 60          # (the left-to-right products s * 5 * c5, ...)
        p, v, a, j = zip(*[(c0 + s * (c1 + s * (c2 + s * (c3 + s * (c4 + s * c5)))),
                            c1 + s * (c2x2 + s * (c3x3 + s * (c4x4 + s5 * c5))),
                            c2x2 + s * (c3x6 + s * (c4x12 + s20 * c5)),
                            c3x6 + s * (c4x24 + s60 * c5))
                           for c0, c1, c2, c3, c4, c5, c2x2, c3x3, c4x4, c3x6, c4x12, c4x24
                           in self._axes_f])
        u = s / self.duration_s
        yaw = _wrap(self.yaw0 + self.dyaw * (3 * u * u - 2 * u ** 3))
        if not 0.0 <= t <= self.duration_s:       # the jerk is 0 outside: the reference is held
            j = (0.0, 0.0, 0.0)
        return (p, v, a, yaw), j

    def sample_f(self, t_s: float) -> tuple[tuple, tuple, tuple, float]:
        """:meth:`sample`'s p, v, a (3-tuples of floats) and yaw, without arrays."""
        return self.sample_jerk_f(t_s)[0]

    def jerk_f(self, t_s: float) -> tuple[float, float, float]:
        """The quintic's jerk (m/s^3) at ``t_s`` (0 outside the transition: the reference is held)."""
        return self.sample_jerk_f(t_s)[1]

    def sample(self, t_s: float) -> TransitionPoint:
        s = min(max(float(t_s), 0.0), self.duration_s)
        c = self._c
        p = c[0] + s * (c[1] + s * (c[2] + s * (c[3] + s * (c[4] + s * c[5]))))
        v = c[1] + s * (2 * c[2] + s * (3 * c[3] + s * (4 * c[4] + s * 5 * c[5])))
        a = 2 * c[2] + s * (6 * c[3] + s * (12 * c[4] + s * 20 * c[5]))
        # yaw: smoothstep (3 s^2 - 2 s^3) over the same duration, the short way round
        u = s / self.duration_s
        yaw = _wrap(self.yaw0 + self.dyaw * (3 * u * u - 2 * u ** 3))
        yaw_rate = self.dyaw * (6 * u - 6 * u * u) / self.duration_s
        return TransitionPoint(p, v, a, yaw, yaw_rate)
