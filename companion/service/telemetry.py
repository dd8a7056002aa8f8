"""The newest telemetry, as the control loop reads it (no equation of the paper).

One long-lived task per stream hands each message to a handler here; the handler writes the
newest value into :class:`Snapshot` with its arrival time (stamped by the link on the service's
clock). The loop reads the snapshot and never waits for a message. The upward acceleration that
the hover-thrust estimate fuses is differentiated from LOCAL_POSITION_NED's velocity on the
autopilot's own ``time_boot_ms`` and low-passed.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from companion.core import quaternion as quat
from companion.service.hover_thrust import FirstOrderLowPass
from companion.service.modes import ModeState


@dataclass
class Snapshot:
    """Newest telemetry, each with its arrival time (clock s; None before the first)."""

    p: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    v: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    position_rx_s: float | None = None
    position_boot_ms: int = 0
    q: np.ndarray = field(default_factory=lambda: np.array([np.nan] * 4))
    omega: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    attitude_rx_s: float | None = None
    mode: ModeState | None = None
    heartbeat_rx_s: float | None = None
    landed_state: int = 0
    landed_rx_s: float | None = None
    acc_up: float = math.nan          # filtered upward acceleration from LOCAL_POSITION_NED (m/s^2)
    position_count: int = 0
    attitude_count: int = 0

    def yaw(self) -> float:
        """The heading now (0 before a usable attitude)."""
        q = self.q
        if 0.5 < math.hypot(*q) < 2.0:         # finite, and a rotation (not zero, denormal, huge)
            return float(quat.to_euler(quat.qnormalize(q))[2])
        return 0.0

    def armed(self) -> bool:
        return bool(self.mode is not None and self.mode.armed)

    def mode_name(self) -> str:
        return self.mode.mode if self.mode is not None else "unknown"


class Telemetry:
    """The stream handlers that fill one :class:`Snapshot`."""

    def __init__(self, filter_tau_s: float):
        self.snap = Snapshot()
        self._acc_filter = FirstOrderLowPass(filter_tau_s)
        self._prev_vel: tuple[int, float] | None = None

    def on_position(self, rx_s: float, f: dict) -> None:
        p = np.array([f.get("x", math.nan), f.get("y", math.nan), f.get("z", math.nan)], dtype=float)
        v = np.array([f.get("vx", math.nan), f.get("vy", math.nan), f.get("vz", math.nan)], dtype=float)
        boot_ms = int(f.get("time_boot_ms", 0))
        s = self.snap
        if self._prev_vel is not None and np.isfinite(v[2]):
            prev_ms, prev_vz = self._prev_vel
            dt = (boot_ms - prev_ms) / 1000.0
            if 0.0 < dt < 0.5:
                acc_down = (v[2] - prev_vz) / dt
                s.acc_up = self._acc_filter.update(-acc_down, dt)
        if np.isfinite(v[2]):
            self._prev_vel = (boot_ms, float(v[2]))
        s.p, s.v, s.position_rx_s, s.position_boot_ms = p, v, rx_s, boot_ms
        s.position_count += 1

    def on_attitude(self, rx_s: float, f: dict) -> None:
        s = self.snap
        s.q = np.array([f.get("q1", math.nan), f.get("q2", math.nan), f.get("q3", math.nan),
                        f.get("q4", math.nan)], dtype=float)
        s.omega = np.array([f.get("rollspeed", math.nan), f.get("pitchspeed", math.nan),
                            f.get("yawspeed", math.nan)], dtype=float)
        s.attitude_rx_s = rx_s
        s.attitude_count += 1

    def on_extended_state(self, rx_s: float, f: dict) -> None:
        self.snap.landed_state = int(f.get("landed_state", 0))
        self.snap.landed_rx_s = rx_s

    def estimate_ok(self, now_s: float, position_max_age_s: float) -> bool:
        """A usable position estimate: fresh and finite position, velocity and attitude."""
        s = self.snap
        return (s.position_rx_s is not None and now_s - s.position_rx_s < position_max_age_s * 5
                and s.attitude_rx_s is not None and now_s - s.attitude_rx_s < 1.0
                and bool(np.all(np.isfinite(s.p))) and bool(np.all(np.isfinite(s.v)))
                and bool(np.all(np.isfinite(s.q))) and s.position_count >= 10)
