"""What each flight state flies to, on the control grid (no equation of the paper).

- PRESTREAM / OFFBOARD_*, END_HOLD: a point at rest (where the vehicle was when the stream
  started, the trajectory's end, or where a failsafe or a signal found it);
- TRANSITION: the quintic from where the vehicle was to the trajectory's ``sample(0)``
  (:mod:`companion.service.transition`), timed from the grid step the phase began;
- TRACKING: the trajectory at grid time since tracking began, shifted to the take-off point
  (``origin: home``).

Time is the grid's: step ``k`` is ``k * step_s``; :meth:`FlightReference.due` says which event
(the end of the transition, the end of the trajectory) grid step ``k`` makes due.
"""
from __future__ import annotations

import math

import numpy as np

from companion.service.machine import Event, State
from companion.service.step import Reference
from companion.service.transition import QuinticTransition

_ZERO = (0.0, 0.0, 0.0)
# the states compared each step, looked up once (an Enum's class attribute goes through its
# metaclass's __getattr__ hook)
_TRANSITION, _TRACKING, _END_HOLD = State.TRANSITION, State.TRACKING, State.END_HOLD


class FlightReference:
    def __init__(self, trajectory, step_s: float, duration_s: float | None, origin: str):
        self.trajectory = trajectory
        self.step_s = step_s
        self.duration_s = trajectory.duration_s if duration_s is None else min(
            duration_s, trajectory.duration_s)
        self.origin = origin
        self.home = np.zeros(3)            # (a property: its floats kept beside it)
        self.hold_p = np.zeros(3)
        self.hold_yaw = 0.0
        self.transition: QuinticTransition | None = None
        self.phase_start_k = 0             # grid step the present phase began at
        self.track_start_k: int | None = None
        self.with_jerk = False             # Reference.j too (the lag compensation's lead)

    @property
    def home(self) -> np.ndarray:
        """The take-off point (NED, m) the trajectory is shifted to with ``origin: home``."""
        return self._home

    @home.setter
    def home(self, p) -> None:
        home = np.array(p, dtype=float)
        home.flags.writeable = False                        # set whole, so that the floats agree
        self._home, self._home_f = home, tuple(home.tolist())   # (the step reads the floats)

    def sample(self, t_s: float):
        """The trajectory at ``t_s``: (p, v, a, yaw) NED, shifted to the take-off point."""
        pt = self.trajectory.sample(t_s)
        p = np.asarray(pt.p, dtype=float)
        if self.origin == "home":
            p = p + self.home
        return p, np.asarray(pt.v, dtype=float), np.asarray(pt.a, dtype=float), float(pt.yaw)

    def sample_f(self, t_s: float):
        """:meth:`sample` as 3-tuples of floats (the flight's path: no arrays per step)."""
        fast = getattr(self.trajectory, "sample_f", None)
        if fast is not None:
            p, v, a, yaw, _ = fast(t_s)
        else:
            pt = self.trajectory.sample(t_s)
            p, v, a = (tuple(np.asarray(x, dtype=float).tolist()) for x in (pt.p, pt.v, pt.a))
            yaw = pt.yaw
        if self.origin == "home":
            h0, h1, h2 = self._home_f
            p = (p[0] + h0, p[1] + h1, p[2] + h2)
        return p, v, a, float(yaw)

    def jerk_f(self, t_s: float) -> tuple[float, float, float]:
        """The trajectory's jerk at ``t_s`` (its own ``jerk_f``, else a central difference of
        its acceleration over 1 ms)."""
        fast = getattr(self.trajectory, "jerk_f", None)
        if fast is not None:
            return fast(t_s)
        a1 = np.asarray(self.trajectory.sample(t_s + 5e-4).a, dtype=float)
        a0 = np.asarray(self.trajectory.sample(t_s - 5e-4).a, dtype=float)
        return tuple(((a1 - a0) / 1e-3).tolist())

    def hold(self, p, yaw: float) -> None:
        self.hold_p = np.array(p, dtype=float)
        self.hold_yaw = float(yaw)

    def hold_end(self) -> None:
        """Hold the trajectory's end point."""
        self.hold_p, _, _, self.hold_yaw = self.sample(self.duration_s)

    def traj_time(self, k: int) -> float:
        """Trajectory time of grid step ``k`` (nan before tracking starts)."""
        if self.track_start_k is None:
            return math.nan
        return (k - self.track_start_k) * self.step_s

    def due(self, state: State, k: int) -> Event | None:
        """The event that grid step ``k`` makes due in ``state``, if any."""
        if state is _TRANSITION and (k - self.phase_start_k) * self.step_s >= self.transition.duration_s:
            return Event.REACHED_START
        if state is _TRACKING and self.traj_time(k) >= self.duration_s:
            return Event.TRAJECTORY_DONE
        return None

    def at(self, state: State, k: int) -> Reference:
        """The reference of ``state`` at grid step ``k`` (after :meth:`due`'s event was fired)."""
        if state is _TRANSITION:
            t = (k - self.phase_start_k) * self.step_s
            (p, v, a, yaw), j = self.transition.sample_jerk_f(t)
            if not self.with_jerk:
                j = None
            return Reference(p, v, a, yaw, t - self.transition.duration_s, j)
        if state is _TRACKING:
            t = self.traj_time(k)
            both = getattr(self.trajectory, "sample_jerk_f", None) if self.with_jerk else None
            if both is None:
                p, v, a, yaw = self.sample_f(t)
                return Reference(p, v, a, yaw, t, self.jerk_f(t) if self.with_jerk else None)
            # the sample and its jerk in one (the same floats as sample_f and jerk_f)
            (p, v, a, yaw, _), j = both(t)
            if self.origin == "home":
                h0, h1, h2 = self._home_f
                p = (p[0] + h0, p[1] + h1, p[2] + h2)
            return Reference(p, v, a, float(yaw), t, j)
        if state is _END_HOLD:
            return Reference(self.hold_p, _ZERO, _ZERO, self.hold_yaw, self.traj_time(k))
        return Reference(self.hold_p, _ZERO, _ZERO, self.hold_yaw, math.nan)
