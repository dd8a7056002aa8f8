"""The flight service's sequencer: the slow part of a flight, with awaitable commands.

No equation of the paper. Connect, wait for a position estimate, read the hover thrust (and on
ArduPilot check GUID_OPTIONS / GUID_TIMEOUT), write the flight-attempt marker, arm, take off,
stream hold setpoints for ``prestream_s``, ask for OFFBOARD, fly the transition and the trajectory
(the control loop does that: this task only fires the machine's events and waits), then HOLD,
LAND and disarm. Every command goes through the ownership guard (:mod:`.ownership`) first.

A mixin of :class:`companion.service.service.FlightService` (it shares the service's state).
"""
from __future__ import annotations

import asyncio
import contextlib
import math
from typing import Callable

import numpy as np

from companion.service.hover_thrust import HoverThrustEstimator
from companion.service.link import CommandDenied, LinkError
from companion.service.machine import IN_OFFBOARD, Event
from companion.service.model import (EXIT_ERROR, EXIT_OK, MAV_LANDED_STATE_ON_GROUND,
                                     MSG_ATTITUDE_QUATERNION, MSG_LOCAL_POSITION_NED, RefusedArmed)
from companion.service.modes import MAV_CMD_DO_SET_MODE, set_mode_params
from companion.service.ownership import NotOurs
from companion.service.transition import QuinticTransition


class _Aborted(Exception):
    """The sequence stops because a failsafe was raised (or the pilot has the vehicle)."""


class Sequencer:
    # ------------------------------------------------------------------ commands, guarded
    def _guard(self, what: str) -> None:
        try:
            self.owner.check(what, self.snap.mode)
        except NotOurs as exc:
            self.event("command_withheld", command=what, why=exc.why)
            raise

    async def _cmd_hold(self) -> None:
        self._guard("HOLD")
        self.owner.asked("HOLD")
        await self.link.hold()
        self.event("command", command="HOLD")

    async def _cmd_land(self) -> None:
        self._guard("LAND")
        self.owner.asked("LAND")
        self.owner.expect_disarm()
        await self.link.land()
        self.event("command", command="LAND")

    async def _cmd_disarm(self) -> None:
        self._guard("disarm")
        self.owner.expect_disarm()
        await self.link.disarm()
        self.event("command", command="disarm")

    async def _set_mode(self, mode: str) -> int:
        """DO_SET_MODE, only while the vehicle is the service's (else NotOurs, nothing sent)."""
        self._guard(f"DO_SET_MODE {mode}")
        p1, p2, p3 = set_mode_params(self.link.autopilot, mode, self.snap.armed())
        self.owner.asked(mode)
        result = await self.link.command_long(MAV_CMD_DO_SET_MODE, (p1, p2, p3), timeout_s=3.0)
        self.event("command", command="DO_SET_MODE", mode=mode, result=result)
        if result != 0:
            self.owner.refused()
        return result

    async def _command_or_warn(self, what: str, command) -> None:
        """Send one end-of-flight command: a vehicle the pilot has taken aborts the finish; a link
        error is logged as a warning and the finish goes on (it then waits for the result)."""
        try:
            await command()
        except NotOurs:
            raise _Aborted() from None
        except LinkError as exc:
            self.event("warning", what=what, error=str(exc))

    # ------------------------------------------------------------------ waiting
    async def _wait_for(self, what: str, cond: Callable[[], bool], timeout_s: float,
                        poll_s: float = 0.05, on_telemetry: bool = False) -> None:
        """Until ``cond()``, checked every ``poll_s`` (``on_telemetry``: and after each telemetry
        message, so that the wait ends at the message that made it true: the same one in a
        replay of the flight); LinkError after ``timeout_s``."""
        end = self.clock.now() + timeout_s
        while not cond():
            if self.clock.now() > end:
                raise LinkError(f"timed out after {timeout_s:.0f} s waiting for {what}")
            if not on_telemetry:
                await self.clock.sleep(poll_s)
                continue
            fut = asyncio.get_running_loop().create_future()
            self._telemetry_waiters.append(fut)
            try:
                await asyncio.wait_for(fut, poll_s)
            except asyncio.TimeoutError:
                pass
            finally:
                self._telemetry_waiters.remove(fut)

    def _check_abort(self) -> None:
        if self.verdict is not None:
            raise _Aborted()

    def _check_taken(self) -> None:
        if self.owner.taken:
            raise _Aborted()

    def _not_in(self, modes, when: str) -> bool:
        """Unless the heartbeat shows one of ``modes``, the pilot has the vehicle: take it as a
        takeover (True)."""
        if self.snap.mode is not None and self.snap.mode.mode in modes:
            return False
        self._take_over(f"vehicle in {self.snap.mode_name()} {when}")
        return True

    # ------------------------------------------------------------------ parameters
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

    # ------------------------------------------------------------------ the flight-attempt marker
    def _write_attempt_marker(self) -> None:
        log_dir = str(self.log.dir) if self.log is not None and hasattr(self.log, "dir") else None
        if self.marker.write(self.clock.wall(), log_dir):
            self.event("attempt_marker", path=str(self.marker.path), written=True)

    def _clear_attempt_marker(self) -> None:
        if not self.marker.written:
            return
        error = self.marker.clear()
        if error is None:
            self.event("attempt_marker", path=str(self.marker.path), written=False)
        else:
            self.event("warning", what="cannot remove the flight-attempt marker", error=error)

    # ------------------------------------------------------------------ the sequence
    async def _connect(self) -> None:
        cfg, link = self.cfg, self.link
        self.say(f"connecting to {cfg.connect_url}")
        await link.connect(cfg.connect_url, cfg.connect_timeout_s)
        # a cancellation can be lost inside MAVSDK's connect: a stop asked for meanwhile (SIGTERM)
        # must still stop the sequence before anything is armed
        self._check_abort()
        self.owner.autopilot = link.autopilot
        self.event("connected", url=cfg.connect_url, autopilot=link.autopilot)
        timesync = getattr(link, "start_timesync", None)
        if timesync is not None:         # the link's round trip (a link without it: none, nan)
            timesync(self.link_rtt)
        self.say(f"autopilot found ({link.autopilot})")
        tm = self.telemetry
        locked = cfg.loop_sync == "telemetry"
        position, attitude = tm.on_position, tm.on_attitude
        position_hz, attitude_hz = cfg.position_rate_hz, cfg.attitude_rate_hz
        if locked and cfg.loop_drive == "attitude":     # the driving stream, at the control rate
            attitude, attitude_hz = self._driving(attitude), cfg.control_rate_hz
        elif locked:
            position, position_hz = self._driving(position), cfg.control_rate_hz
        for name, handler in (("HEARTBEAT", self._on_heartbeat),
                              ("LOCAL_POSITION_NED", position),
                              ("ATTITUDE_QUATERNION", attitude),
                              ("EXTENDED_SYS_STATE", tm.on_extended_state),
                              ("STATUSTEXT", self._on_statustext)):
            self._tasks.append(asyncio.create_task(self._pump(name, handler), name=f"stream-{name}"))
        for msg_id, rate in ((MSG_LOCAL_POSITION_NED, position_hz),
                             (MSG_ATTITUDE_QUATERNION, attitude_hz)):
            try:
                res = await link.set_message_rate(msg_id, rate)
                self.event("command", command="SET_MESSAGE_INTERVAL", message_id=msg_id,
                           rate_hz=rate, result=res)
            except LinkError as exc:
                self.event("warning", what="SET_MESSAGE_INTERVAL", message_id=msg_id, error=str(exc))
        self.notifier.ready(f"connected to {link.autopilot}")

    async def _take_off(self) -> None:
        """Arm (the vehicle is the service's from the request on) and take off; settle."""
        cfg, link = self.cfg, self.link
        self._check_abort()             # last look before the vehicle is armed
        self._write_attempt_marker()
        self.owner.claim(self.snap.mode.mode if self.snap.mode is not None else None)
        self.say("arming")
        try:
            await link.arm()
        except CommandDenied as exc:
            await self._lost_ack(exc, "armed", self.snap.armed)
        self._check_abort()
        self.say(f"taking off to {cfg.takeoff_altitude_m:.1f} m")
        takeoff_modes = self.owner.takeoff_modes()
        self.owner.expect(takeoff_modes)
        z_home = self.snap.p[2]
        try:
            await link.takeoff(cfg.takeoff_altitude_m)
        except CommandDenied as exc:
            # as the arm's: on a lossy link every acknowledgement can be lost while the vehicle
            # took off (the heartbeat shows TAKEOFF, or it climbs)
            await self._lost_ack(exc, "taking off", lambda: (
                self.snap.mode is not None and self.snap.mode.mode == "TAKEOFF")
                or self.snap.p[2] < z_home - 0.3)
        self._check_abort()
        target_z = self.refs.home[2] - cfg.takeoff_altitude_m
        await self._wait_for("the take-off altitude",
                             lambda: self.snap.p[2] < target_z + 0.3 and abs(self.snap.v[2]) < 0.3,
                             cfg.takeoff_timeout_s)
        # in the air: from now on only the take-off's modes are the service's (not the pre-arm
        # one); the heartbeat (1 Hz on PX4) may still be on its way
        with contextlib.suppress(LinkError):
            await self._wait_for("the take-off's mode", lambda: self.owner.taken or (
                self.snap.mode is not None and self.snap.mode.mode in takeoff_modes), 2.5)
        self._check_taken()
        self.owner.settle(takeoff_modes)
        if self._not_in(takeoff_modes, "after the take-off, not in the mode the take-off leaves it in"):
            raise _Aborted()
        await self.clock.sleep(cfg.settle_s / 2)

    async def _lost_ack(self, exc: CommandDenied, state: str, seen: Callable[[], bool]) -> None:
        """A command that timed out unacknowledged (on a lossy link MAVSDK's retries and their
        COMMAND_ACKs can all be lost while the vehicle obeyed): go on if the vehicle's heartbeat
        shows ``state`` within 3 s, else re-raise. Any other refusal is re-raised at once."""
        if exc.result != "TIMEOUT":
            raise exc
        with contextlib.suppress(LinkError):
            await self._wait_for(f"the heartbeat to show the vehicle {state}", seen, 3.0)
        if not seen():
            raise exc
        self.event("warning", what=exc.what, error=str(exc),
                   detail=f"no acknowledgement; the heartbeat shows the vehicle {state}")

    async def _sequence(self) -> tuple[int, bool]:
        """The whole flight; returns (exit code, landed and disarmed)."""
        cfg = self.cfg
        await self._connect()
        self.say("waiting for a position estimate")
        # and for a heartbeat: arming before the service knows the vehicle's mode would take a
        # vehicle already armed (the check below) and claim it in no known mode (the links hand a
        # new subscriber the heartbeat they hold, so this costs no time after connect)
        await self._wait_for("a position estimate and a heartbeat", lambda: self.telemetry.estimate_ok(
            self.clock.now(), cfg.failsafe.position_max_age_s) and self.snap.mode is not None,
                             cfg.estimate_timeout_s, on_telemetry=True)
        if self.link.autopilot == "ardupilot":
            await self._check_ardupilot()
        hover0 = await self._read_hover_thrust()
        self.hover = HoverThrustEstimator(min(max(hover0, 0.1), 0.9), g=self.g, noise=cfg.hover_noise)
        self.event("hover_thrust", initial=hover0, estimate=cfg.hover_estimate)
        self.refs.home = self.snap.p.copy()
        self.event("home", p=self.refs.home)
        if self.snap.armed():
            # e.g. this service was restarted by its watchdog mid-flight: the autopilot (its
            # offboard-loss failsafe) or the pilot has the vehicle now, and keeps it
            raise RefusedArmed(f"the vehicle is already armed ({self.snap.mode.mode}): not taking "
                               "control of a vehicle this service did not arm")
        await self._take_off()
        # stream first, then ask for OFFBOARD
        self.refs.hold(self.snap.p, self.snap.yaw())
        self.control.reset()
        self.machine.fire(Event.START_STREAM)
        self.say(f"streaming setpoints for {cfg.prestream_s:.1f} s before OFFBOARD")
        await self.clock.sleep(cfg.prestream_s)
        self._check_abort()
        # the vehicle must still be in the mode the take-off left it in (else the pilot has it)
        if self._not_in(self.owner.our_modes, "before OFFBOARD, not in the mode the take-off left it in"):
            raise _Aborted()
        self.machine.fire(Event.ASK_OFFBOARD)
        try:
            result = await self._set_mode("OFFBOARD")
        except NotOurs:
            raise
        except LinkError as exc:
            if "TIMEOUT" not in str(exc) and "no answer" not in str(exc):
                raise
            # every acknowledgement lost (a lossy link): the heartbeat below says whether the
            # vehicle took OFFBOARD, within offboard_confirm_s as always
            self.event("warning", what="DO_SET_MODE OFFBOARD", error=str(exc),
                       detail="no acknowledgement; waiting for the heartbeat to show OFFBOARD")
            result = 0
        if result != 0:
            raise CommandDenied("OFFBOARD", f"MAV_RESULT {result}")
        try:
            await self._until(lambda: self.machine.state in IN_OFFBOARD, cfg.offboard_confirm_s)
        except asyncio.TimeoutError:
            raise LinkError(f"the heartbeat did not show OFFBOARD within {cfg.offboard_confirm_s} s") from None
        self._check_abort()
        self.say("OFFBOARD: flying to the trajectory's start")
        p0, v0, a0, yaw0 = self.refs.sample(0.0)
        s = self.snap
        dur = QuinticTransition.duration_for(s.p, s.v, p0, v0, cfg.transition_speed_m_s,
                                             cfg.transition_accel_m_s2, cfg.transition_min_s)
        self.refs.transition = QuinticTransition(s.p, np.zeros(3), np.zeros(3), s.yaw(),
                                                 p0, v0, a0, yaw0, dur)
        self.event("transition", duration_s=dur, start=p0)
        self.machine.fire(Event.BEGIN_TRANSITION)
        await self._until(lambda: self.machine.happened(Event.TRAJECTORY_DONE))
        self._check_abort()
        self.say("trajectory done: hold")
        return await self._finish()

    async def _finish(self) -> tuple[int, bool]:
        """End of a normal flight: HOLD; LAND only once the heartbeat shows that HOLD; disarm only
        on the ground. Returns (exit code, landed and disarmed); never commands a vehicle the
        pilot has taken."""
        cfg = self.cfg
        hold = self.owner.ap_mode("HOLD")
        await self._command_or_warn("hold", self._cmd_hold)
        try:
            await self._wait_for(f"the heartbeat to show {hold}",
                                 lambda: self.owner.taken or self._mode_is("HOLD"), 3.0)
        except LinkError as exc:
            self.machine.fire(Event.STOP)
            m = self.snap.mode_name()
            self.reason = f"trajectory flown; {hold} not confirmed ({exc}); vehicle in {m}, not landed"
            self.event("warning", what="hold not confirmed", mode=m)
            return EXIT_ERROR, False
        self.machine.fire(Event.STOP)
        self._check_taken()
        self.event("hold")
        if not cfg.land_at_end:
            self.reason = "trajectory flown; vehicle left in HOLD"
            return EXIT_OK, False
        await self.clock.sleep(cfg.settle_s)
        self._check_taken()
        if not self._mode_is("HOLD"):
            self._take_over(f"vehicle in {self.snap.mode_name()} instead of the {hold} the service asked for")
            raise _Aborted()
        self.say("landing")
        try:
            await self._cmd_land()
        except NotOurs:
            raise _Aborted() from None
        try:
            await self._wait_for("touchdown and disarm",
                                 lambda: self.owner.taken or (self.snap.mode is not None
                                                              and not self.snap.mode.armed),
                                 cfg.land_timeout_s, poll_s=0.1)
        except LinkError:
            self._check_taken()
            if self.snap.landed_state != MAV_LANDED_STATE_ON_GROUND:
                self.reason = (f"trajectory flown; no touchdown within {cfg.land_timeout_s:.0f} s: "
                               "vehicle left in LAND, not disarmed")
                self.event("warning", what="no touchdown", landed_state=self.snap.landed_state)
                return EXIT_ERROR, False
            self.event("warning", what="on the ground but not disarmed; disarming")
            await self._command_or_warn("disarm", self._cmd_disarm)
        self._check_taken()
        disarmed = bool(self.snap.mode and not self.snap.mode.armed)
        self.reason = "trajectory flown, landed" + ("" if disarmed else " (disarm not confirmed)")
        self.event("landed", disarmed=disarmed)
        return (EXIT_OK if disarmed else EXIT_ERROR), disarmed
