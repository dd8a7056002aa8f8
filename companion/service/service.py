"""The asyncio offboard service: connect, take off, fly the trajectory with Fig. 2's outer loop, land.

The control law is the paper's (Fig. 2's outer loop with the eq. 18 FOPID-S-plane, or any of eqs.
15-18, in :mod:`companion.core.position_loop`); this module is the real-time shell around it:

- one long-lived task per telemetry stream (LOCAL_POSITION_NED, ATTITUDE_QUATERNION, HEARTBEAT,
  EXTENDED_SYS_STATE, STATUSTEXT) writes a latest-value snapshot stamped with its arrival time;
- the control loop runs from connection to the end on its own fixed-rate deadline
  (``loop.time()``): step ``k`` is due at ``t0 + k * step_s``; a late step is logged (overrun and
  jitter are measured), missed steps are skipped, and the controller is always updated with
  ``dt_s = step_s`` so the fractional operators stay on their fixed grid; trajectory time is the
  grid time;
- each step reads the snapshot, runs the position loop, turns the collective thrust into
  normalised thrust through the online hover-thrust estimate, passes the result through the hard
  tilt/thrust gate (:mod:`companion.service.setpoint`) and sends SET_ATTITUDE_TARGET at once
  through the link's synchronous send (never behind a pending command);
- the loop itself pings the systemd watchdog, so a stalled loop gets the unit restarted;
- a sequencer task does the slow part (arm, take off, stream >= ``prestream_s``, OFFBOARD via
  DO_SET_MODE, transition, tracking, HOLD, LAND) with awaitable commands;
- failsafes (:mod:`companion.service.failsafe`) are checked by the loop and by the heartbeat task.
"""
from __future__ import annotations

import asyncio
import contextlib
import json
import math
import os
import signal
import time
import traceback
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import Any, Callable

import numpy as np

from companion.core import quaternion as quat
from companion.service import setpoint as sp
from companion.service.failsafe import (Failsafe, FailsafeConfig, Verdict, check_finite,
                                        check_geofence, check_heartbeat, check_stale)
from companion.service.hover_thrust import FirstOrderLowPass, HoverThrustEstimator
from companion.service.link import CommandDenied, LinkError, VehicleLink
from companion.service.modes import MAV_CMD_DO_SET_MODE, ModeState, decode_heartbeat, set_mode_params
from companion.service.sdnotify import SdNotifier
from companion.service.transition import QuinticTransition

EXIT_OK = 0
EXIT_ERROR = 1
EXIT_FAILSAFE = 3
EXIT_PILOT = 4
EXIT_LINK_LOST = 5
EXIT_REFUSED = 6

MSG_ATTITUDE_QUATERNION = 31
MSG_LOCAL_POSITION_NED = 32

MAV_LANDED_STATE_ON_GROUND = 1
MAV_LANDED_STATE_IN_AIR = 2


class Phase(int, Enum):
    IDLE = 0
    PRESTREAM = 1        # streaming hold setpoints before OFFBOARD (>= prestream_s)
    OFFBOARD_ENTRY = 2   # DO_SET_MODE sent, waiting for the heartbeat to show OFFBOARD
    TRANSITION = 3       # quintic from where the vehicle is to the trajectory's start
    TRACKING = 4         # the trajectory
    END_HOLD = 5         # trajectory done: hold its end point until the autopilot holds
    FAILSAFE_LEVEL = 6   # level attitude at hover thrust while HOLD is asked for
    STOPPED = 7          # no more setpoints


STREAMING = {Phase.PRESTREAM, Phase.OFFBOARD_ENTRY, Phase.TRANSITION, Phase.TRACKING,
             Phase.END_HOLD, Phase.FAILSAFE_LEVEL}


@dataclass
class ServiceSettings:
    """Everything the service needs, SI inside (built from configs/companion.yaml by settings.py)."""

    connect_url: str
    connect_timeout_s: float
    control_rate_hz: float
    position_rate_hz: float
    attitude_rate_hz: float
    limits: sp.Limits
    failsafe: FailsafeConfig
    takeoff_altitude_m: float
    takeoff_timeout_s: float
    prestream_s: float
    offboard_confirm_s: float
    transition_speed_m_s: float
    transition_accel_m_s2: float
    land_at_end: bool
    land_timeout_s: float
    on_signal: str                   # "hold" | "land"
    inner_loop: str                  # "autopilot" | "companion"
    hover_estimate: bool
    hover_thrust_norm: float | None  # None: read MPC_THR_HOVER (PX4) / MOT_THST_HOVER (ArduPilot)
    hover_filter_tau_s: float
    thrust_lag_s: float
    estimate_timeout_s: float
    duration_s: float | None = None  # cut the trajectory short (tests, --duration)
    origin: str = "home"             # trajectory relative to the take-off point, or "local"
    setpoints: str = "attitude"      # "attitude" (ours) | "position" (the autopilot's own loop)
    transition_min_s: float = 2.0    # shortest transition to the trajectory's start
    settle_s: float = 1.0            # pause after the take-off and before landing
    watchdog_interval_s: float = 0.5
    signal_grace_s: float = 1.0      # SIGTERM: how long to wait for the autopilot to leave OFFBOARD
    # the flight-attempt marker (None: none kept). Written before arming and removed only after a
    # clean landing; while it exists the service refuses to arm (exit 6): the operator gate that
    # stops a restarted service from arming a vehicle on its own
    attempt_marker: str | None = None

    @property
    def step_s(self) -> float:
        return 1.0 / self.control_rate_hz


@dataclass
class Snapshot:
    """Newest telemetry, each with its arrival time (monotonic s; None before the first)."""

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


@dataclass
class StepStats:
    steps: int = 0
    missed: int = 0
    overruns: int = 0
    late_max_s: float = 0.0
    late_sum_s: float = 0.0
    compute_max_s: float = 0.0
    send_latency_max_s: float = 0.0
    send_latency_sum_s: float = 0.0
    sends: int = 0
    send_failures: int = 0

    def as_dict(self) -> dict:
        n = max(self.steps, 1)
        s = max(self.sends, 1)
        return {"steps": self.steps, "missed_steps": self.missed, "overruns": self.overruns,
                "late_max_ms": 1e3 * self.late_max_s, "late_mean_ms": 1e3 * self.late_sum_s / n,
                "compute_max_ms": 1e3 * self.compute_max_s,
                "send_latency_max_ms": 1e3 * self.send_latency_max_s,
                "send_latency_mean_ms": 1e3 * self.send_latency_sum_s / s,
                "sends": self.sends, "send_failures": self.send_failures}


@dataclass
class FlightResult:
    exit_code: int
    reason: str
    failsafes: list[dict]
    tracked_s: float
    stats: dict
    hover_thrust_norm: float
    completed: bool


class FlightService:
    """One flight. ``run()`` returns a :class:`FlightResult`; it never raises for flight trouble."""

    def __init__(self, settings: ServiceSettings, link: VehicleLink, trajectory, position_loop,
                 mass_kg: float, g: float, *, attitude_loop=None, log=None,
                 notifier: SdNotifier | None = None, say: Callable[[str], None] | None = None,
                 term_names: tuple[str, ...] = ()):
        self.cfg = settings
        self.link = link
        self.trajectory = trajectory
        self.loop_ctl = position_loop
        self.att_loop = attitude_loop
        self.mass_kg = float(mass_kg)
        self.g = float(g)
        self.log = log                    # companion.service.flightlog.FlightLog or None
        self.notifier = notifier or SdNotifier({})
        self.say = say or (lambda text: None)
        self.term_names = term_names
        self.snap = Snapshot()
        self.phase = Phase.IDLE
        self.stats = StepStats()
        self.failsafes: list[dict] = []
        self.verdict: Verdict | None = None
        self.exit_code: int | None = None
        self.reason = ""
        self.home = np.zeros(3)
        self.hover: HoverThrustEstimator | None = None
        self._thr_filter = FirstOrderLowPass(settings.hover_filter_tau_s)
        self._thr_lag = FirstOrderLowPass(max(settings.thrust_lag_s, 1e-6))
        self._acc_filter = FirstOrderLowPass(settings.hover_filter_tau_s)
        self._prev_vel: tuple[int, float] | None = None
        self._streaming = False
        self._phase_step = 0             # grid index where the current phase began
        self._grid_k = 0
        self._hold_p = np.zeros(3)
        self._hold_yaw = 0.0
        self._transition: QuinticTransition | None = None
        self._tracking_done = asyncio.Event()
        self._offboard_seen = asyncio.Event()
        self._left_offboard = asyncio.Event()
        self._stop = asyncio.Event()
        self._failsafe_event = asyncio.Event()
        self._last_watchdog = -math.inf
        self._last_overrun_log = -math.inf
        self._t_duration = trajectory.duration_s if settings.duration_s is None else min(
            settings.duration_s, trajectory.duration_s)
        self._last_cmd: dict[str, Any] = {}
        self._track_rows = 0
        self._in_offboard_ever = False
        self._signal_received: str | None = None
        self._armed_by_us = False
        self._arm_requested = False      # from here on, the vehicle is the service's until taken over
        self._taken_over = False
        self._our_modes: set[str] = set()      # modes the service set, or left the vehicle in
        self._pending_modes: set[str] = set()  # modes the service has just asked for
        self._disarm_expected = False
        self._landed_ok = False
        self._track_start_k: int | None = None
        self._tasks: list[asyncio.Task] = []
        self._seq_code = EXIT_OK
        self._marker_written = False
        self._grid_t0: float | None = None  # loop.time() of grid step 0
        self._events_off = False          # the event log failed once: not written any more
        self._csv_off = False             # flight.csv failed once: not written any more

    # ------------------------------------------------------------------ events and log
    def event(self, kind: str, **fields) -> None:
        """Write an event; a failing event log (a full disk) is turned off, never raised."""
        if self.log is None or self._events_off:
            return
        try:
            self.log.events.write(kind, **fields)
        except Exception as exc:
            self._events_off = True
            self.say(f"warning: the event log failed ({exc!r}); events are no longer written, "
                     "the flight goes on")

    def _raise_failsafe(self, verdict: Verdict) -> None:
        """Record a failsafe (the first one decides what happens; later ones are logged)."""
        t = self._traj_time()
        rec = {"failsafe": verdict.failsafe.value, "detail": verdict.detail,
               "phase": self.phase.name, "t_s": round(t, 3) if math.isfinite(t) else None}
        self.failsafes.append(rec)
        self.event("failsafe", **rec)
        self.say(f"FAILSAFE {verdict.failsafe.value}: {verdict.detail}")
        if self.verdict is None:
            self.verdict = verdict
            self._failsafe_event.set()

    # ------------------------------------------------------------------ telemetry tasks
    async def _pump(self, name: str, handler: Callable[[float, dict], None]) -> None:
        async with contextlib.aclosing(self.link.stream(name)) as stream:
            async for rx_s, fields in stream:
                try:
                    handler(rx_s, fields)
                except Exception as exc:      # a malformed message must not kill the stream
                    self.event("warning", what=f"{name} handler", error=repr(exc))

    def _on_position(self, rx_s: float, f: dict) -> None:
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

    def _on_attitude(self, rx_s: float, f: dict) -> None:
        s = self.snap
        s.q = np.array([f.get("q1", math.nan), f.get("q2", math.nan), f.get("q3", math.nan),
                        f.get("q4", math.nan)], dtype=float)
        s.omega = np.array([f.get("rollspeed", math.nan), f.get("pitchspeed", math.nan),
                            f.get("yawspeed", math.nan)], dtype=float)
        s.attitude_rx_s = rx_s
        s.attitude_count += 1

    def _on_heartbeat(self, rx_s: float, f: dict) -> None:
        mode = decode_heartbeat(f.get("autopilot", 0), f.get("base_mode", 0), f.get("custom_mode", 0))
        s = self.snap
        prev = s.mode
        s.mode, s.heartbeat_rx_s = mode, rx_s
        if prev is None or prev.mode != mode.mode or prev.armed != mode.armed:
            self.event("mode", mode=mode.mode, armed=mode.armed, custom_mode=mode.custom_mode)
        if self._arm_requested and not self._taken_over:
            # Who has the vehicle: once this service has asked to arm, the vehicle may only be in
            # a mode the service set (or the one it left it in). Any other mode, or a disarm the
            # service did not ask for, is the pilot (or the autopilot's own failsafe): stop at
            # once, before anything else runs, and never command the vehicle again.
            if mode.mode in self._pending_modes:
                self._our_modes = set(self._pending_modes)
                self._pending_modes = set()
            elif mode.armed and mode.mode not in self._our_modes:
                self._take_over(f"vehicle switched to {mode.mode} during {self.phase.name}")
                return
            if prev is not None and prev.armed and not mode.armed and not self._disarm_expected:
                self._take_over(f"vehicle disarmed during {self.phase.name}")
                return
        if mode.offboard:
            if not self._offboard_seen.is_set() and self.phase in STREAMING:
                self._offboard_seen.set()
                self._in_offboard_ever = True
        elif self._in_offboard_ever and self._streaming and not self._left_offboard.is_set():
            # the vehicle left OFFBOARD for a mode the service asked for (HOLD, LAND)
            self._streaming = False
            self._left_offboard.set()
            self._set_phase(Phase.STOPPED)

    def _take_over(self, detail: str) -> None:
        """The pilot (or the autopilot) has the vehicle: no more setpoints, no more commands."""
        self._taken_over = True
        self._streaming = False
        self._left_offboard.set()
        self.event("takeover", detail=detail, phase=self.phase.name)
        self._raise_failsafe(Verdict(Failsafe.LEFT_OFFBOARD, detail))
        self._set_phase(Phase.STOPPED)

    # ------------------------------------------------------------------ commands, guarded
    def _ap_mode(self, generic: str) -> str:
        """The heartbeat's name of one of the service's generic modes on this autopilot."""
        if self.link.autopilot == "ardupilot":
            return {"OFFBOARD": "GUIDED", "HOLD": "BRAKE"}.get(generic, generic)
        return generic

    def _mode_is(self, generic: str) -> bool:
        return self.snap.mode is not None and self.snap.mode.mode == self._ap_mode(generic)

    def _may_command(self) -> bool:
        """True while the vehicle is the service's: armed by it, not taken over, and in a mode the
        service set or left it in (or one it has just asked for)."""
        m = self.snap.mode
        return (self._arm_requested and not self._taken_over and m is not None
                and (m.mode in self._our_modes or m.mode in self._pending_modes))

    def _guard(self, what: str) -> None:
        if not self._may_command():
            m = self.snap.mode.mode if self.snap.mode is not None else "unknown"
            why = ("the pilot has the vehicle" if self._taken_over else
                   "the vehicle is not the service's" if not self._arm_requested else
                   f"the vehicle is in {m}, a mode the service did not set")
            self.event("command_withheld", command=what, why=why)
            raise NotOurs(f"{what} not sent: {why}")

    async def _cmd_hold(self) -> None:
        self._guard("HOLD")
        self._pending_modes = {self._ap_mode("HOLD")}
        await self.link.hold()
        self.event("command", command="HOLD")

    async def _cmd_land(self) -> None:
        self._guard("LAND")
        self._pending_modes = {self._ap_mode("LAND")}
        self._disarm_expected = True
        await self.link.land()
        self.event("command", command="LAND")

    async def _cmd_disarm(self) -> None:
        self._guard("disarm")
        self._disarm_expected = True
        await self.link.disarm()
        self.event("command", command="disarm")

    def _on_extended_state(self, rx_s: float, f: dict) -> None:
        self.snap.landed_state = int(f.get("landed_state", 0))
        self.snap.landed_rx_s = rx_s

    def _on_statustext(self, rx_s: float, f: dict) -> None:
        self.event("statustext", severity=f.get("severity"), text=f.get("text", ""))

    # ------------------------------------------------------------------ helpers
    def _set_phase(self, phase: Phase) -> None:
        if phase != self.phase:
            self.event("phase", phase=phase.name, previous=self.phase.name)
            self.phase = phase
            self._phase_step = self._grid_k
            self.notifier.status(f"phase {phase.name}")

    def _traj_time(self) -> float:
        """Trajectory time on the control grid (nan before tracking starts)."""
        if self._track_start_k is None:
            return math.nan
        return (self._grid_k - self._track_start_k) * self.cfg.step_s

    def _sample(self, t_s: float):
        """The trajectory at ``t_s``: (p, v, a, yaw) NED, shifted to the take-off point."""
        pt = self.trajectory.sample(t_s)
        p = np.asarray(pt.p, dtype=float)
        if self.cfg.origin == "home":
            p = p + self.home
        return p, np.asarray(pt.v, dtype=float), np.asarray(pt.a, dtype=float), float(pt.yaw)

    def _yaw_now(self) -> float:
        q = self.snap.q
        if 0.5 < math.hypot(*q) < 2.0:         # finite, and a rotation (not zero, denormal, huge)
            return float(quat.to_euler(quat.qnormalize(q))[2])
        return 0.0

    def _hover_norm(self) -> float:
        return self.hover.h if self.hover is not None else 0.5

    def _level_setpoint(self) -> sp.Setpoint:
        return sp.make_attitude_setpoint(sp.level(self._hold_yaw), self._hover_norm(), self.cfg.limits)

    # ------------------------------------------------------------------ one control step
    def _reference(self):
        """(p, v, a, yaw, yaw_rate) for the current phase, and the trajectory time."""
        cfg = self.cfg
        if self.phase in (Phase.PRESTREAM, Phase.OFFBOARD_ENTRY):
            z = np.zeros(3)
            return self._hold_p, z, z, self._hold_yaw, math.nan
        if self.phase == Phase.TRANSITION:
            t = (self._grid_k - self._phase_step) * cfg.step_s
            pt = self._transition.sample(t)
            if t >= self._transition.duration_s:
                self._track_start_k = self._grid_k
                self._set_phase(Phase.TRACKING)
                self.say("tracking the trajectory")
            else:
                return pt.p, pt.v, pt.a, pt.yaw, t - self._transition.duration_s
        if self.phase == Phase.TRACKING:
            t = (self._grid_k - self._track_start_k) * cfg.step_s
            if t >= self._t_duration:
                self._hold_p, _, _, self._hold_yaw = self._sample(self._t_duration)
                self._set_phase(Phase.END_HOLD)
                self._tracking_done.set()
            else:
                p, v, a, yaw = self._sample(t)
                return p, v, a, yaw, t
        # END_HOLD: a point at rest (the trajectory's end, or where a failsafe found the vehicle)
        z = np.zeros(3)
        return self._hold_p, z, z, self._hold_yaw, self._traj_time()

    def _control_step(self, now_s: float) -> tuple[sp.Setpoint, dict]:
        """Compute one setpoint. Raises UnsafeSetpoint / ValueError on non-finite values."""
        cfg, s = self.cfg, self.snap
        if self.phase == Phase.FAILSAFE_LEVEL:
            return self._level_setpoint(), {"t": math.nan}
        p_ref, v_ref, a_ref, yaw_ref, t = self._reference()
        bad = check_finite(position=s.p, velocity=s.v, attitude=s.q, angular_velocity=s.omega)
        if bad is None and not 0.5 < math.hypot(*s.q) < 2.0:     # zero, denormal, huge: no rotation
            bad = Verdict(Failsafe.NON_FINITE, f"non-finite attitude: |q| = {math.hypot(*s.q):.3g}")
        if bad is not None:
            raise sp.UnsafeSetpoint(bad.detail)
        if cfg.setpoints == "position":
            return sp.make_position_target(p_ref, v_ref, a_ref, yaw_ref), {
                "t": t, "p_ref": p_ref, "v_ref": v_ref, "a_ref": a_ref, "yaw_ref": yaw_ref}
        # the loop's thrust limits in newtons follow the live hover estimate, so that its clip (and
        # its vertical priority at the top) is the same as the normalised gate's
        scale_n = self.mass_kg * self.g / self._hover_norm()     # newtons per unit of thrust_norm
        self.loop_ctl.thrust_min_n = cfg.limits.thrust_min_norm * scale_n
        self.loop_ctl.thrust_max_n = cfg.limits.thrust_max_norm * scale_n
        cmd = self.loop_ctl.update(p_ref, v_ref, a_ref, yaw_ref, s.p, s.v, cfg.step_s)
        # |f| = thrust / m: the mass cancels in the normalised thrust
        thrust_norm = self._hover_norm() * cmd.thrust_n / (self.mass_kg * self.g)
        if cfg.inner_loop == "companion" and self.att_loop is not None:
            # the rates steer to the wanted attitude after the same hard tilt gate as the
            # attitude form, so that this path cannot command past the limit either
            q_gate, tilted = sp.gate_attitude(cmd.q_d, cfg.limits)
            rates = self.att_loop.update_rates(q_gate, quat.qnormalize(s.q), cfg.step_s)
            setp = sp.make_rate_setpoint(rates, thrust_norm, cfg.limits, tilt_limited=tilted)
        else:
            setp = sp.make_attitude_setpoint(cmd.q_d, thrust_norm, cfg.limits)
        info = {"t": t, "p_ref": p_ref, "v_ref": v_ref, "a_ref": a_ref, "yaw_ref": yaw_ref,
                "cmd": cmd, "q_d": cmd.q_d, "thrust_norm_raw": thrust_norm}
        return setp, info

    def _update_hover(self, setp: sp.Setpoint) -> None:
        """Fuse the vertical response (only while the autopilot flies our thrust)."""
        if self.hover is None or not self.cfg.hover_estimate:
            return
        if self.phase not in (Phase.TRANSITION, Phase.TRACKING, Phase.END_HOLD):
            return
        s = self.snap
        if not (np.all(np.isfinite(s.q)) and math.isfinite(s.acc_up)) or \
                not isinstance(setp, sp.Setpoint):
            return
        r33 = float(quat.to_rotation_matrix(quat.qnormalize(s.q))[2, 2])
        thr_up = self._thr_lag.update(setp.thrust_norm * r33, self.cfg.step_s)
        thr_up = self._thr_filter.update(thr_up, self.cfg.step_s)
        self.hover.update(thr_up, s.acc_up, self.cfg.step_s)

    def _send(self, setp, t_made: float) -> float:
        fields = setp.fields(int(1000 * time.monotonic()))
        try:
            if isinstance(setp, sp.PositionTarget):
                self.link.send_position_target(fields)
            else:
                self.link.send_attitude_target(fields)
        except LinkError as exc:
            self.stats.send_failures += 1
            if self.stats.send_failures in (1, 10, 100) or self.stats.send_failures % 1000 == 0:
                self.event("warning", what="setpoint not sent", error=str(exc),
                           count=self.stats.send_failures)
            return math.nan
        latency = time.perf_counter() - t_made
        self.stats.sends += 1
        self.stats.send_latency_sum_s += latency
        self.stats.send_latency_max_s = max(self.stats.send_latency_max_s, latency)
        return latency

    def _step(self, now_s: float, late_s: float) -> None:
        """One tick of the fixed-rate loop."""
        t_start = time.perf_counter()
        cfg, s = self.cfg, self.snap
        # watchdog from the loop itself
        if now_s - self._last_watchdog >= cfg.watchdog_interval_s:
            self.notifier.watchdog()
            self._last_watchdog = now_s
        if not self._streaming:
            return
        if self.phase not in STREAMING:
            self._streaming = False
            return
        # heartbeat, staleness, geofence: any of them ends the normal flight
        if self.verdict is None:
            v = check_heartbeat(now_s, s.heartbeat_rx_s, cfg.failsafe)
            if v is not None:
                self._streaming = False        # what PX4 expects: no setpoints -> its own failsafe
                self._raise_failsafe(v)
                self._set_phase(Phase.STOPPED)
                return
            v = check_stale(now_s, s.position_rx_s, s.attitude_rx_s, cfg.failsafe)
            if v is None and self.phase in (Phase.TRANSITION, Phase.TRACKING, Phase.END_HOLD):
                v = check_geofence(s.p, self.home, cfg.failsafe)
            if v is not None:
                self._raise_failsafe(v)
                if v.failsafe == Failsafe.STALE_TELEMETRY:
                    self._hold_yaw = self._yaw_now()
                    self._set_phase(Phase.FAILSAFE_LEVEL)
        info: dict = {"t": math.nan}
        try:
            setp, info = self._control_step(now_s)
        except Exception as exc:          # non-finite values or a bug in a step: never send it
            is_value = isinstance(exc, (sp.UnsafeSetpoint, ValueError, FloatingPointError))
            kind = Failsafe.NON_FINITE if is_value and "finite" in str(exc) else Failsafe.LOOP_EXCEPTION
            if self.verdict is None:
                self.event("exception", error=repr(exc), traceback=traceback.format_exc(limit=6))
                self._raise_failsafe(Verdict(kind, str(exc)))
            self._hold_yaw = self._yaw_now() if self.phase != Phase.FAILSAFE_LEVEL else self._hold_yaw
            self._set_phase(Phase.FAILSAFE_LEVEL)
            setp = self._level_setpoint()
        t_made = time.perf_counter()
        latency = self._send(setp, t_made)
        self._update_hover(setp)
        compute = t_made - t_start
        self.stats.compute_max_s = max(self.stats.compute_max_s, compute)
        if self.phase == Phase.TRACKING:
            self._track_rows += 1
        if not self._csv_off:
            try:
                self._log_row(now_s, late_s, setp, info, compute, latency)
            except Exception as exc:          # e.g. ENOSPC: logging never stops the loop
                self._csv_off = True
                self.event("warning", what="flight.csv failed; no more rows are written",
                           error=repr(exc))
                self.say(f"warning: flight.csv failed ({exc!r}); no more rows, the flight goes on")

    # ------------------------------------------------------------------ CSV row
    def _log_row(self, now_s, late_s, setp: sp.Setpoint, info: dict, compute_s, latency_s) -> None:
        if self.log is None:
            return
        s = self.snap
        nan3 = (math.nan,) * 3
        cmd = info.get("cmd")
        p_ref = info.get("p_ref", nan3)
        e = np.asarray(p_ref, float) - s.p
        terms = []
        for name in self.term_names:
            val = cmd.terms.get(name) if cmd is not None else None
            terms.extend(np.asarray(val, float).tolist() if val is not None else nan3)
        rates = setp.body_rates if setp.body_rates is not None else nan3
        t_phase = info.get("t", math.nan)
        t_track = t_phase if self.phase == Phase.TRACKING else math.nan
        row = [t_track, t_phase, self._grid_k * self.cfg.step_s, int(self.phase),
               *p_ref, *info.get("v_ref", nan3), *info.get("a_ref", nan3), info.get("yaw_ref", math.nan),
               *s.p, *s.v, *s.q, *s.omega,
               *setp.q, setp.thrust_norm, cmd.thrust_n if cmd is not None else math.nan,
               *rates, *e, *(cmd.accel if cmd is not None else nan3), *terms,
               self._hover_norm(), s.acc_up,
               (now_s - s.position_rx_s) if s.position_rx_s is not None else math.nan,
               (now_s - s.attitude_rx_s) if s.attitude_rx_s is not None else math.nan,
               late_s, compute_s, latency_s, int(setp.tilt_limited), int(setp.thrust_limited),
               int(bool(cmd.saturated)) if cmd is not None else 0]
        self.log.csv.write_row(row)

    @staticmethod
    def csv_columns(term_names: tuple[str, ...]) -> list[str]:
        ax = ("x", "y", "z")
        qx = ("w", "x", "y", "z")
        # t_s: trajectory time while tracking (nan otherwise, so that `companion report` and the
        # metrics see the tracking part only); t_phase_s: time in the phase's own reference
        # (negative during the transition); t_loop_s: control-grid time since the loop started
        cols = ["t_s", "t_phase_s", "t_loop_s", "phase"]
        cols += [f"p_ref_{a}_m" for a in ax] + [f"v_ref_{a}_m_s" for a in ax]
        cols += [f"a_ref_{a}_m_s2" for a in ax] + ["yaw_ref_rad"]
        cols += [f"p_{a}_m" for a in ax] + [f"v_{a}_m_s" for a in ax]
        cols += [f"q_{c}" for c in qx] + [f"omega_{a}_rad_s" for a in ax]
        cols += [f"q_d_{c}" for c in qx] + ["thrust_norm", "thrust_n"]
        cols += [f"rate_cmd_{a}_rad_s" for a in ax]
        cols += [f"e_{a}_m" for a in ax] + [f"accel_cmd_{a}_m_s2" for a in ax]
        for n in term_names:
            cols += [f"term_{n}_{a}_m_s2" for a in ax]
        cols += ["hover_thrust_norm", "acc_up_m_s2", "position_age_s", "attitude_age_s",
                 "late_s", "compute_s", "send_latency_s", "tilt_limited", "thrust_limited", "saturated"]
        return cols

    # ------------------------------------------------------------------ the loop
    async def _control_loop(self) -> None:
        loop = asyncio.get_running_loop()
        step = self.cfg.step_s
        if self._grid_t0 is None:
            self._grid_t0 = loop.time()
            k = 0
        else:
            # a restarted loop (control-loop-2) continues the same grid, so that t_loop_s and the
            # phase timing stay right: the first step is the next one due
            k = max(self._grid_k + 1, int(math.ceil((loop.time() - self._grid_t0) / step)))
        t0 = self._grid_t0
        while not self._stop.is_set():
            due = t0 + k * step
            delay = due - loop.time()
            if delay > 0:
                await asyncio.sleep(delay)
            now = loop.time()
            late = now - due
            if late > step:                   # missed whole steps: skip them, keep the grid
                skipped = int(late // step)
                k += skipped
                self.stats.missed += skipped
                self.stats.overruns += 1
                if now - self._last_overrun_log > 1.0:
                    self.event("overrun", late_ms=round(1e3 * late, 2), skipped=skipped,
                               phase=self.phase.name)
                    self._last_overrun_log = now
                due = t0 + k * step
                late = now - due
            self._grid_k = k
            self.stats.steps += 1
            self.stats.late_sum_s += late
            self.stats.late_max_s = max(self.stats.late_max_s, late)
            self._step(now, late)
            k += 1

    # ------------------------------------------------------------------ the sequence
    async def _wait_for(self, what: str, cond: Callable[[], bool], timeout_s: float,
                        poll_s: float = 0.05) -> None:
        loop = asyncio.get_running_loop()
        end = loop.time() + timeout_s
        while not cond():
            if loop.time() > end:
                raise LinkError(f"timed out after {timeout_s:.0f} s waiting for {what}")
            await asyncio.sleep(poll_s)

    def _estimate_ok(self) -> bool:
        s = self.snap
        now = time.monotonic()
        return (s.position_rx_s is not None and now - s.position_rx_s < self.cfg.failsafe.position_max_age_s * 5
                and s.attitude_rx_s is not None and now - s.attitude_rx_s < 1.0
                and bool(np.all(np.isfinite(s.p))) and bool(np.all(np.isfinite(s.v)))
                and bool(np.all(np.isfinite(s.q))) and s.position_count >= 10)

    async def _read_hover_thrust(self) -> float:
        cfg = self.cfg
        if cfg.hover_thrust_norm is not None:
            return cfg.hover_thrust_norm
        name = "MOT_THST_HOVER" if self.link.autopilot == "ardupilot" else "MPC_THR_HOVER"
        try:
            value = await self.link.get_param_float(name, timeout_s=5.0)
        except LinkError as exc:
            self.event("warning", what=f"cannot read {name}", error=str(exc))
            self.say(f"warning: cannot read {name} ({exc}); starting from 0.5")
            return 0.5
        if not (math.isfinite(value) and 0.05 <= value <= 0.95):
            self.event("warning", what=f"{name} = {value} out of range, using 0.5")
            return 0.5
        self.event("param", name=name, value=value)
        return float(value)

    async def _check_ardupilot(self) -> None:
        """GUID_OPTIONS bit 3 makes ``thrust`` mean thrust; without it ArduCopter reads a climb rate."""
        try:
            opts = await self.link.get_param_int("GUID_OPTIONS", timeout_s=5.0)
        except LinkError as exc:
            raise LinkError(f"ArduPilot: cannot read GUID_OPTIONS ({exc})") from None
        self.event("param", name="GUID_OPTIONS", value=opts)
        if not opts & 8:
            raise LinkError(f"ArduPilot: GUID_OPTIONS = {opts} reads SET_ATTITUDE_TARGET thrust as a "
                            "climb rate; set bit 3 (GUID_OPTIONS |= 8) so that thrust means thrust")
        # ArduCopter keeps flying the last SET_ATTITUDE_TARGET for GUID_TIMEOUT after setpoints
        # stop (a stalled loop, a lost link): bound how long a stale setpoint can fly
        limit = self.cfg.failsafe.ardupilot_guid_timeout_max_s
        try:
            timeout = await self.link.get_param_float("GUID_TIMEOUT", timeout_s=5.0)
        except LinkError as exc:
            raise LinkError(f"ArduPilot: cannot read GUID_TIMEOUT ({exc})") from None
        self.event("param", name="GUID_TIMEOUT", value=timeout)
        if not (math.isfinite(timeout) and timeout <= limit + 1e-6):
            raise LinkError(f"ArduPilot: GUID_TIMEOUT = {timeout} s keeps flying a stale setpoint that "
                            f"long after setpoints stop; set GUID_TIMEOUT to {limit:g} s or less "
                            "(failsafe.ardupilot_guid_timeout_max_s)")

    async def _set_mode(self, mode: str) -> int:
        """DO_SET_MODE, only while the vehicle is the service's (else NotOurs, nothing sent)."""
        self._guard(f"DO_SET_MODE {mode}")
        armed = bool(self.snap.mode and self.snap.mode.armed)
        p1, p2, p3 = set_mode_params(self.link.autopilot, mode, armed)
        self._pending_modes = {self._ap_mode(mode)}
        result = await self.link.command_long(MAV_CMD_DO_SET_MODE, (p1, p2, p3), timeout_s=3.0)
        self.event("command", command="DO_SET_MODE", mode=mode, result=result)
        if result != 0:
            self._pending_modes = set()
        return result

    async def _sequence(self) -> None:
        cfg = self.cfg
        link = self.link
        self.say(f"connecting to {cfg.connect_url}")
        await link.connect(cfg.connect_url, cfg.connect_timeout_s)
        # a cancellation can be lost inside MAVSDK's connect: a stop asked for meanwhile (SIGTERM)
        # must still stop the sequence before anything is armed
        self._check_abort()
        self.event("connected", url=cfg.connect_url, autopilot=link.autopilot)
        self.say(f"autopilot found ({link.autopilot})")
        for name, handler in (("HEARTBEAT", self._on_heartbeat),
                              ("LOCAL_POSITION_NED", self._on_position),
                              ("ATTITUDE_QUATERNION", self._on_attitude),
                              ("EXTENDED_SYS_STATE", self._on_extended_state),
                              ("STATUSTEXT", self._on_statustext)):
            self._tasks.append(asyncio.create_task(self._pump(name, handler), name=f"stream-{name}"))
        for msg_id, rate in ((MSG_LOCAL_POSITION_NED, cfg.position_rate_hz),
                             (MSG_ATTITUDE_QUATERNION, cfg.attitude_rate_hz)):
            try:
                res = await link.set_message_rate(msg_id, rate)
                self.event("command", command="SET_MESSAGE_INTERVAL", message_id=msg_id,
                           rate_hz=rate, result=res)
            except LinkError as exc:
                self.event("warning", what="SET_MESSAGE_INTERVAL", message_id=msg_id, error=str(exc))
        self.notifier.ready(f"connected to {link.autopilot}")
        self.say("waiting for a position estimate")
        await self._wait_for("a position estimate and a heartbeat", lambda: self._estimate_ok() and
                             self.snap.mode is not None, cfg.estimate_timeout_s)
        if link.autopilot == "ardupilot":
            await self._check_ardupilot()
        hover0 = await self._read_hover_thrust()
        self.hover = HoverThrustEstimator(min(max(hover0, 0.1), 0.9), g=self.g)
        self.event("hover_thrust", initial=hover0, estimate=cfg.hover_estimate)
        self.home = self.snap.p.copy()
        self.event("home", p=self.home)
        if self.snap.mode is not None and self.snap.mode.armed:
            # e.g. this service was restarted by its watchdog mid-flight: the autopilot (its
            # offboard-loss failsafe) or the pilot has the vehicle now, and keeps it
            raise RefusedArmed(f"the vehicle is already armed ({self.snap.mode.mode}): not taking "
                               "control of a vehicle this service did not arm")
        self._check_abort()             # last look before the vehicle is armed
        self._write_attempt_marker()
        self._our_modes = {self.snap.mode.mode} if self.snap.mode is not None else set()
        self._arm_requested = True
        self.say("arming")
        await link.arm()
        self._armed_by_us = True
        self._check_abort()
        self.say(f"taking off to {cfg.takeoff_altitude_m:.1f} m")
        # PX4 climbs in TAKEOFF and then holds; ArduCopter takes off in GUIDED
        takeoff_modes = {"GUIDED"} if link.autopilot == "ardupilot" else {"TAKEOFF", "HOLD"}
        self._pending_modes = set(takeoff_modes)
        await link.takeoff(cfg.takeoff_altitude_m)
        self._check_abort()
        target_z = self.home[2] - cfg.takeoff_altitude_m
        await self._wait_for("the take-off altitude",
                             lambda: self.snap.p[2] < target_z + 0.3 and abs(self.snap.v[2]) < 0.3,
                             cfg.takeoff_timeout_s)
        # in the air: from now on only the take-off's modes are the service's (not the pre-arm
        # one); the heartbeat (1 Hz on PX4) may still be on its way
        with contextlib.suppress(LinkError):
            await self._wait_for("the take-off's mode", lambda: self._taken_over or (
                self.snap.mode is not None and self.snap.mode.mode in takeoff_modes), 2.5)
        self._check_taken()
        self._our_modes = set(takeoff_modes)
        self._pending_modes = set()
        if not (self.snap.mode is not None and self.snap.mode.mode in takeoff_modes):
            self._take_over(f"vehicle in {self.snap.mode.mode if self.snap.mode else 'unknown'} "
                            "after the take-off, not in the mode the take-off leaves it in")
            raise _Aborted()
        await asyncio.sleep(cfg.settle_s / 2)
        # stream first, then ask for OFFBOARD
        self._hold_p = self.snap.p.copy()
        self._hold_yaw = self._yaw_now()
        self.loop_ctl.reset()
        if self.att_loop is not None:
            self.att_loop.reset()
        self._set_phase(Phase.PRESTREAM)
        self._streaming = True
        self.say(f"streaming setpoints for {cfg.prestream_s:.1f} s before OFFBOARD")
        await asyncio.sleep(cfg.prestream_s)
        self._check_abort()
        # the vehicle must still be in the mode the take-off left it in (else the pilot has it)
        if not (self.snap.mode is not None and self.snap.mode.mode in self._our_modes):
            self._take_over(f"vehicle in {self.snap.mode.mode if self.snap.mode else 'unknown'} "
                            "before OFFBOARD, not in the mode the take-off left it in")
            raise _Aborted()
        self._set_phase(Phase.OFFBOARD_ENTRY)
        result = await self._set_mode("OFFBOARD")
        if result != 0:
            raise CommandDenied("OFFBOARD", f"MAV_RESULT {result}")
        try:
            await asyncio.wait_for(self._offboard_seen.wait(), cfg.offboard_confirm_s)
        except asyncio.TimeoutError:
            raise LinkError(f"the heartbeat did not show OFFBOARD within {cfg.offboard_confirm_s} s") from None
        self._in_offboard_ever = True
        self._check_abort()
        self.say("OFFBOARD: flying to the trajectory's start")
        p0, v0, a0, yaw0 = self._sample(0.0)
        s = self.snap
        dur = QuinticTransition.duration_for(s.p, s.v, p0, v0, cfg.transition_speed_m_s,
                                             cfg.transition_accel_m_s2, cfg.transition_min_s)
        self._transition = QuinticTransition(s.p, np.zeros(3), np.zeros(3), self._yaw_now(),
                                             p0, v0, a0, yaw0, dur)
        self.event("transition", duration_s=dur, start=p0)
        self._set_phase(Phase.TRANSITION)
        await self._tracking_done.wait()
        self._check_abort()
        self.say("trajectory done: hold")
        self._seq_code = await self._finish()

    def _check_abort(self) -> None:
        if self.verdict is not None:
            raise _Aborted()

    async def _command_or_warn(self, what: str, command) -> None:
        """Send one end-of-flight command: a vehicle the pilot has taken aborts the finish; a link
        error is logged as a warning and the finish goes on (it then waits for the result)."""
        try:
            await command()
        except NotOurs:
            raise _Aborted() from None
        except LinkError as exc:
            self.event("warning", what=what, error=str(exc))

    async def _finish(self) -> int:
        """End of a normal flight: HOLD; LAND only once the heartbeat shows that HOLD; disarm only
        on the ground. Returns the exit code; never commands a vehicle the pilot has taken."""
        cfg = self.cfg
        hold = self._ap_mode("HOLD")
        await self._command_or_warn("hold", self._cmd_hold)
        try:
            await self._wait_for(f"the heartbeat to show {hold}",
                                 lambda: self._taken_over or self._mode_is("HOLD"), 3.0)
        except LinkError as exc:
            self._streaming = False
            self._set_phase(Phase.STOPPED)
            m = self.snap.mode.mode if self.snap.mode else "unknown"
            self.reason = f"trajectory flown; {hold} not confirmed ({exc}); vehicle in {m}, not landed"
            self.event("warning", what="hold not confirmed", mode=m)
            return EXIT_ERROR
        self._streaming = False
        self._set_phase(Phase.STOPPED)
        self._check_taken()
        self.event("hold")
        if not cfg.land_at_end:
            self.reason = "trajectory flown; vehicle left in HOLD"
            return EXIT_OK
        await asyncio.sleep(cfg.settle_s)
        self._check_taken()
        if not self._mode_is("HOLD"):
            self._take_over(f"vehicle in {self.snap.mode.mode if self.snap.mode else 'unknown'} "
                            f"instead of the {hold} the service asked for")
            raise _Aborted()
        self.say("landing")
        try:
            await self._cmd_land()
        except NotOurs:
            raise _Aborted() from None
        try:
            await self._wait_for("touchdown and disarm",
                                 lambda: self._taken_over or (self.snap.mode is not None
                                                              and not self.snap.mode.armed),
                                 cfg.land_timeout_s, poll_s=0.1)
        except LinkError:
            self._check_taken()
            if self.snap.landed_state != MAV_LANDED_STATE_ON_GROUND:
                self.reason = (f"trajectory flown; no touchdown within {cfg.land_timeout_s:.0f} s: "
                               "vehicle left in LAND, not disarmed")
                self.event("warning", what="no touchdown", landed_state=self.snap.landed_state)
                return EXIT_ERROR
            self.event("warning", what="on the ground but not disarmed; disarming")
            await self._command_or_warn("disarm", self._cmd_disarm)
        self._check_taken()
        disarmed = bool(self.snap.mode and not self.snap.mode.armed)
        self._landed_ok = disarmed
        self.reason = "trajectory flown, landed" + ("" if disarmed else " (disarm not confirmed)")
        self.event("landed", disarmed=disarmed)
        return EXIT_OK if disarmed else EXIT_ERROR

    # ------------------------------------------------------------------ the flight-attempt marker
    def _write_attempt_marker(self) -> None:
        """Refuse (RefusedAttempt) if an earlier attempt left its marker; else write ours, durably,
        before the arm command goes out (no marker written: no arm)."""
        path = self.cfg.attempt_marker
        if not path:
            return
        marker = Path(path)
        if marker.exists():
            try:
                before = marker.read_text(errors="replace").strip()
            except OSError as exc:
                before = f"unreadable: {exc}"
            raise RefusedAttempt(
                f"an earlier flight attempt did not end with a clean landing ({marker}: {before}); "
                "check the vehicle, then clear it with `companion fly --clear-attempt` (or delete "
                "the file) before the service may arm again")
        info = {"pid": os.getpid(), "utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                "log_dir": str(self.log.dir) if self.log is not None and hasattr(self.log, "dir") else None}
        try:
            marker.parent.mkdir(parents=True, exist_ok=True)
            with open(marker, "w") as fh:
                fh.write(json.dumps(info) + "\n")
                fh.flush()
                os.fsync(fh.fileno())
        except OSError as exc:
            raise LinkError(f"cannot write the flight-attempt marker {marker} ({exc}): not arming") from None
        self._marker_written = True
        self.event("attempt_marker", path=str(marker), written=True)

    def _clear_attempt_marker(self) -> None:
        if not self._marker_written:
            return
        try:
            Path(self.cfg.attempt_marker).unlink()
            self.event("attempt_marker", path=self.cfg.attempt_marker, written=False)
        except OSError as exc:
            self.event("warning", what="cannot remove the flight-attempt marker", error=str(exc))

    def _check_taken(self) -> None:
        if self._taken_over:
            raise _Aborted()

    # ------------------------------------------------------------------ failsafe handling
    async def _handle_failsafe(self) -> int:
        """Act on ``self.verdict``; returns the exit code."""
        v = self.verdict
        cfg = self.cfg
        kind = v.failsafe
        if kind == Failsafe.LEFT_OFFBOARD:
            self._streaming = False
            self.reason = f"the vehicle left OFFBOARD ({v.detail}); control stays with the pilot"
            self.say(self.reason)
            return EXIT_PILOT
        if kind == Failsafe.HEARTBEAT_LOST:
            self._streaming = False
            self.say("heartbeat lost: setpoints stopped so that the autopilot's offboard-loss failsafe "
                     f"takes over; exiting in {cfg.failsafe.heartbeat_exit_s:.0f} s")
            await asyncio.sleep(cfg.failsafe.heartbeat_exit_s)
            back = self.snap.heartbeat_rx_s is not None and \
                time.monotonic() - self.snap.heartbeat_rx_s < cfg.failsafe.heartbeat_timeout_s
            self.event("heartbeat_exit", link_back=back,
                       mode=self.snap.mode.mode if self.snap.mode else None)
            self.reason = "heartbeat lost" + (" (link back; vehicle left to the autopilot)" if back else "")
            return EXIT_LINK_LOST
        if kind == Failsafe.SIGNAL:
            return await self._signal_stop()
        # stale telemetry, geofence, non-finite, exception: HOLD while streaming something safe
        if self._in_offboard_ever or self.phase in STREAMING:
            if kind != Failsafe.STALE_TELEMETRY and self.phase != Phase.FAILSAFE_LEVEL:
                # keep the position loop on a hold of where the vehicle is (geofence) ...
                if kind == Failsafe.GEOFENCE:
                    self._hold_p = self.snap.p.copy()
                    self._hold_yaw = self._yaw_now()
                    self._set_phase(Phase.END_HOLD)
            if kind == Failsafe.STALE_TELEMETRY and not self._left_offboard.is_set():
                # level at hover thrust first (the vehicle cannot be steered blind) ...
                with contextlib.suppress(asyncio.TimeoutError):
                    await asyncio.wait_for(self._left_offboard.wait(), cfg.failsafe.stale_level_s)
            # ... then HOLD, streaming the safe setpoint until the autopilot has taken over
            if not self._left_offboard.is_set():
                try:
                    await asyncio.wait_for(self._ask_hold(), 3.0)
                except (LinkError, asyncio.TimeoutError) as exc:
                    self.event("warning", what="HOLD not confirmed", error=str(exc))
            self._streaming = False
            self._set_phase(Phase.STOPPED)
        elif self.snap.mode is not None and self.snap.mode.armed:
            with contextlib.suppress(LinkError, asyncio.TimeoutError):
                await asyncio.wait_for(self._set_mode("HOLD"), 3.0)
        self.reason = f"failsafe {kind.value}: {v.detail}; vehicle in HOLD"
        return EXIT_FAILSAFE

    async def _ask_hold(self) -> None:
        res = await self._set_mode("HOLD")
        if res != 0:
            raise LinkError(f"HOLD refused (MAV_RESULT {res})")
        await asyncio.wait_for(self._left_offboard.wait(), 2.0)

    async def _signal_stop(self) -> int:
        """SIGTERM / SIGINT: HOLD (or LAND), bounded; logs are flushed by the caller.

        Once the service has asked to arm, the vehicle counts as flying: on the ground it is
        disarmed, in the air it is held (or landed). Nothing is sent to a vehicle the pilot has
        taken, or that the service did not arm."""
        cfg = self.cfg
        mode = "LAND" if cfg.on_signal == "land" else "HOLD"
        deadline = time.monotonic() + cfg.signal_grace_s
        if self._arm_requested and not self._taken_over and not (self.snap.mode and self.snap.mode.armed):
            # the arm command may still be on its way: look for it briefly
            with contextlib.suppress(LinkError):
                await self._wait_for("the arm", lambda: bool(self.snap.mode and self.snap.mode.armed),
                                     min(0.3, cfg.signal_grace_s), poll_s=0.02)
        armed = bool(self.snap.mode and self.snap.mode.armed)
        ours = self._arm_requested and not self._taken_over and armed
        on_ground = ours and not self._streaming and self.snap.landed_state == MAV_LANDED_STATE_ON_GROUND
        action = "disarm" if on_ground else mode if ours else "stopping"
        self.say(f"{self._signal_received}: {action}")
        if ours:
            if self._streaming and self.phase != Phase.FAILSAFE_LEVEL:
                # hold where we are while the mode change is on its way
                self._hold_p = self.snap.p.copy()
                self._hold_yaw = self._yaw_now()
                if self.phase in (Phase.TRANSITION, Phase.TRACKING):
                    self._set_phase(Phase.END_HOLD)
            try:
                if on_ground:
                    await asyncio.wait_for(self._cmd_disarm(), cfg.signal_grace_s)
                else:
                    await asyncio.wait_for(self._set_mode(mode), cfg.signal_grace_s)
                    if self._in_offboard_ever:
                        await asyncio.wait_for(self._left_offboard.wait(),
                                               max(deadline - time.monotonic(), 0.05))
            except (LinkError, asyncio.TimeoutError) as exc:
                self.event("warning", what=f"{action} on signal not confirmed", error=str(exc))
        self._streaming = False
        self._set_phase(Phase.STOPPED)
        self.reason = f"stopped by {self._signal_received}" + (
            "; disarmed on the ground" if on_ground else f"; vehicle in {mode}" if ours else "")
        return EXIT_OK

    def request_stop(self, signame: str) -> None:
        """Called from the signal handler."""
        if self._signal_received is None:
            self._signal_received = signame
            self.event("signal", signal=signame)
            self._raise_failsafe(Verdict(Failsafe.SIGNAL, signame))

    # ------------------------------------------------------------------ run
    async def run(self, install_signals: bool = True) -> FlightResult:
        loop = asyncio.get_running_loop()
        if install_signals:
            for sig in (signal.SIGTERM, signal.SIGINT):
                loop.add_signal_handler(sig, self.request_stop, sig.name)
        ctl = asyncio.create_task(self._control_loop(), name="control-loop")
        seq = asyncio.create_task(self._sequence(), name="sequence")
        fs = asyncio.create_task(self._failsafe_event.wait(), name="failsafe-wait")
        code = EXIT_ERROR
        try:
            done, _ = await asyncio.wait({seq, fs, ctl}, return_when=asyncio.FIRST_COMPLETED)
            if ctl in done:
                exc = ctl.exception()
                self.event("exception", where="control loop", error=repr(exc))
                self._raise_failsafe(Verdict(Failsafe.LOOP_EXCEPTION, f"control loop died: {exc!r}"))
            if seq in done and self.verdict is None:
                exc = seq.exception()
                if exc is None:
                    code = self._seq_code
                elif isinstance(exc, (RefusedArmed, RefusedAttempt)):
                    self.reason = str(exc)
                    self.event("refused", reason=self.reason)
                    self.say(f"refused: {exc}")
                    code = EXIT_REFUSED
                else:
                    self.reason = f"{type(exc).__name__}: {exc}"
                    self.event("error", error=self.reason,
                               traceback="".join(traceback.format_exception(exc, limit=6)))
                    self.say(f"error: {exc}")
                    code = EXIT_ERROR
                    if self._streaming or (self.snap.mode is not None and self.snap.mode.armed):
                        # an error while flying: the same as an exception in the loop
                        self._raise_failsafe(Verdict(Failsafe.LOOP_EXCEPTION, self.reason))
            if self.verdict is not None:
                if not seq.done():
                    seq.cancel()
                    with contextlib.suppress(asyncio.CancelledError, Exception):
                        await seq
                if ctl.done() and self._streaming:
                    self._streaming = False     # no loop, so nothing can be streamed safely
                if ctl.done():
                    ctl = asyncio.create_task(self._control_loop(), name="control-loop-2")
                code = await self._handle_failsafe()
                if self.verdict.failsafe == Failsafe.LOOP_EXCEPTION and code == EXIT_FAILSAFE:
                    code = EXIT_ERROR
        finally:
            self._streaming = False
            self._stop.set()
            for t in (seq, fs, ctl, *self._tasks):
                if not t.done():
                    t.cancel()
            for t in (seq, fs, ctl, *self._tasks):
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    await t
            if install_signals:
                for sig in (signal.SIGTERM, signal.SIGINT):
                    loop.remove_signal_handler(sig)
            self.notifier.stopping()
        if self._taken_over and code != EXIT_LINK_LOST:
            # whatever else was going on, the pilot (or the autopilot) has the vehicle now
            code = EXIT_PILOT
            taken = next((f["detail"] for f in self.failsafes if f["failsafe"] == "left_offboard"), "")
            self.reason = f"the pilot took over ({taken}); control stays with the pilot"
        if code == EXIT_OK and self._landed_ok and not self._taken_over:
            self._clear_attempt_marker()     # only a clean, landed end clears the operator gate
        self.exit_code = code
        tracked = self._track_rows * self.cfg.step_s
        return FlightResult(code, self.reason or ("ok" if code == 0 else "error"), self.failsafes,
                            tracked, self.stats.as_dict(), self._hover_norm(),
                            completed=self._tracking_done.is_set())


class NotOurs(LinkError):
    """A command was withheld: the vehicle is not (or no longer) the service's to command."""


class RefusedArmed(LinkError):
    """The vehicle was armed before the service started: it does not take control."""


class RefusedAttempt(LinkError):
    """An earlier flight attempt left its marker: the service does not arm until it is cleared."""


class _Aborted(Exception):
    """The sequence stops because a failsafe was raised."""
