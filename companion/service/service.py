"""The asyncio offboard service: connect, take off, fly the trajectory with Fig. 2's outer loop, land.

The control law is the paper's (Fig. 2's outer loop with the eq. 18 FOPID-S-plane, or any of eqs.
15-18, in :mod:`companion.core.position_loop`); this module is the real-time shell around it:

- one long-lived task per telemetry stream (LOCAL_POSITION_NED, ATTITUDE_QUATERNION, HEARTBEAT,
  EXTENDED_SYS_STATE, STATUSTEXT) writes a latest-value snapshot (:mod:`.telemetry`) stamped with
  its arrival time;
- the control loop (:mod:`.loops`) runs from connection to the end, one tick per slot of its
  grid on the injected clock (:mod:`.clock`): driven by the arrival of the driving telemetry
  message (``loop.sync: telemetry``, the default; the timer is its fallback deadline) or by a
  fixed-rate deadline (``timer``); missed slots are skipped and counted, the controller is always
  updated with ``dt_s = step_s``, and trajectory time is the grid time;
- each step takes the state's reference (:mod:`.reference`), runs the control step
  (:mod:`.step`: position loop, hover-thrust scaling, optional attitude loop, the hard gates) and
  sends the setpoint at once through the link's synchronous send (never behind a pending command);
- the loop itself pings the systemd watchdog, so a stalled loop gets the unit restarted;
- a sequencer task (:mod:`.sequence`) does the slow part (arm, take off, stream >= ``prestream_s``,
  OFFBOARD via DO_SET_MODE, transition, tracking, HOLD, LAND) with awaitable commands;
- failsafes (:mod:`.failsafe`) are checked by the loop and by the heartbeat task, and acted on by
  :mod:`.handling`; who may command the vehicle is :mod:`.ownership`'s to say.

Where the flight is, is the state of one :class:`~companion.service.machine.FlightMachine`; the
service keeps no flag beside it.
"""
from __future__ import annotations

import asyncio
import contextlib
import math
import signal
import traceback
from typing import Callable

from companion.core.link_delay import RoundTrip
from companion.core.errors import NonFiniteError
from companion.core import quaternion as quat
from companion.service import recorder as rec
from companion.service.clock import Clock, LoopClock, perf_s
from companion.service.failsafe import (Failsafe, Verdict, check_geofence, check_heartbeat,
                                        check_stale)
from companion.service.handling import FailsafeActions
from companion.service.hover_thrust import FirstOrderLowPass, HoverThrustEstimator
from companion.service.link import LinkError, VehicleLink
from companion.service.machine import (GEOFENCED, HOVER_FUSED, LEVEL, Event, FlightMachine, Phase,
                                       State)
from companion.service.marker import AttemptMarker, RefusedAttempt
from companion.service.model import (EXIT_ERROR, EXIT_FAILSAFE, EXIT_LINK_LOST, EXIT_OK,  # noqa: F401
                                     EXIT_PILOT, EXIT_REFUSED, FlightResult, RefusedArmed,
                                     ServiceSettings, StepStats)
from companion.service.modes import decode_heartbeat
from companion.service.ownership import NotOurs, Ownership  # noqa: F401  (re-exported)
from companion.service.reference import FlightReference
from companion.service.sdnotify import SdNotifier
from companion.service.loops import ControlLoop
from companion.service.sequence import Sequencer
from companion.service import setpoint as sp
from companion.service.step import ControlStep
from companion.service.telemetry import Snapshot, Telemetry  # noqa: F401  (re-exported)

__all__ = ["FlightService", "Phase", "ServiceSettings", "FlightResult", "NotOurs", "RefusedArmed",
           "RefusedAttempt", "EXIT_OK", "EXIT_ERROR", "EXIT_FAILSAFE", "EXIT_PILOT",
           "EXIT_LINK_LOST", "EXIT_REFUSED"]


class FlightService(Sequencer, FailsafeActions, ControlLoop):
    """One flight. ``run()`` returns a :class:`FlightResult`; it never raises for flight trouble.

    ``clock``: the one clock the service reads and sleeps on (default: the running loop's,
    :class:`~companion.service.clock.LoopClock`); its timeouts use the running loop's timers, so
    the clock must be that loop's (a real one, or a VirtualTimeLoop)."""

    def __init__(self, settings: ServiceSettings, link: VehicleLink, trajectory, position_loop,
                 mass_kg: float, g: float, *, attitude_loop=None, log=None,
                 notifier: SdNotifier | None = None, say: Callable[[str], None] | None = None,
                 term_names: tuple[str, ...] = (), clock: Clock | None = None):
        self.cfg = settings
        self.link = link
        self.clock = clock if clock is not None else LoopClock()
        self.loop_ctl = position_loop
        self.att_loop = attitude_loop
        self.mass_kg = float(mass_kg)
        self.g = float(g)
        self.log = log                    # companion.service.flightlog.FlightLog or None
        self.notifier = notifier or SdNotifier({})
        self.say = say or (lambda text: None)
        self.term_names = term_names
        lag = settings.lag_compensation
        self.control = ControlStep.from_settings(settings, position_loop, mass_kg, g, attitude_loop)
        self.telemetry = Telemetry(settings.hover_filter_tau_s)
        self.refs = FlightReference(trajectory, settings.step_s, settings.duration_s, settings.origin)
        self.refs.with_jerk = lag is not None
        self.machine = FlightMachine(listener=self._entered)
        self.owner = Ownership(getattr(link, "autopilot", "px4"))
        self.marker = AttemptMarker(settings.attempt_marker)
        self.recorder = rec.Recorder(log, term_names, self.say, lag=lag is not None,
                                     force_observer=self.control.observer is not None,
                                     schedule=self.control.schedule is not None,
                                     uplink_share=lag.uplink_share if lag is not None else 0.5)
        # the link's round trip (TIMESYNC, measured by the link when it can: start_timesync)
        self.link_rtt = RoundTrip()
        self._rtt_s = math.nan               # its estimate at the present step
        self.stats = StepStats()
        self.failsafes: list[dict] = []
        self.verdict: Verdict | None = None   # the failsafe being handled (the first one raised)
        self.exit_code: int | None = None
        self.reason = ""
        self.hover: HoverThrustEstimator | None = None
        self._thr_filter = FirstOrderLowPass(settings.hover_filter_tau_s)
        self._thr_lag = FirstOrderLowPass(max(settings.thrust_lag_s, 1e-6))
        self._grid_k = 0
        self._grid_t0: float | None = None  # clock.now() of grid step 0
        self._last_watchdog = -math.inf
        self._last_overrun_log = -math.inf
        self._track_rows = 0
        self._seen_position = self._seen_attitude = None  # telemetry counts the last send saw
        self._tick_s = math.nan              # clock.now() when the present tick woke
        self._wake: asyncio.Future | None = None  # set by the driving message (loop.sync telemetry)
        self._slot_phase = 0.0               # the telemetry-locked grid's phase (s)
        self._drive_handled_s = math.nan     # when the newest driving message's handler ran
        self._run_queue = None               # the loop thread's run-queue wait reader (stats)
        self._run_queue_s = math.nan
        self._tasks: list[asyncio.Task] = []
        self._waiters: list[tuple[Callable[[], bool], asyncio.Future]] = []
        self._telemetry_waiters: list[asyncio.Future] = []

    # ------------------------------------------------------------------ what the state says
    @property
    def phase(self) -> Phase:
        return self.machine.state.phase

    @property
    def snap(self) -> Snapshot:
        return self.telemetry.snap

    @property
    def home(self):
        return self.refs.home

    @staticmethod
    def csv_columns(term_names: tuple[str, ...], lag: bool = False,
                    force_observer: bool = False, schedule: bool = False) -> list[str]:
        return rec.header(rec.columns(term_names, lag, force_observer, schedule))

    @staticmethod
    def csv_columns_for(term_names: tuple[str, ...], settings) -> list[str]:
        """The flight log's header for a flight flown with ``settings`` (its outer-loop options
        decide the columns, as they decide the :class:`~companion.service.recorder.Recorder`'s):
        the one place the log's writers take it from."""
        return FlightService.csv_columns(term_names, settings.lag_compensation is not None,
                                         settings.force_observer is not None,
                                         settings.delay_schedule is not None)

    def _entered(self, old: State, event: Event, new: State) -> None:
        """After each transition of the machine: the entry actions, then wake who waits."""
        if new.phase != old.phase:
            self.event("phase", phase=new.phase.name, previous=old.phase.name)
            self.refs.phase_start_k = self._grid_k
            self.notifier.status(f"phase {new.phase.name}")
        if event is Event.REACHED_START:
            self.refs.track_start_k = self._grid_k
            self.say("tracking the trajectory")
        elif event is Event.TRAJECTORY_DONE:
            self.refs.hold_end()
        self._notify()

    def _released(self) -> bool:
        return self.machine.state is State.RELEASED

    async def _until(self, cond: Callable[[], bool], timeout_s: float | None = None) -> None:
        """Wait until ``cond()`` holds (checked after each transition and failsafe);
        asyncio.TimeoutError after ``timeout_s``."""
        if cond():
            return
        entry = (cond, asyncio.get_running_loop().create_future())
        self._waiters.append(entry)
        try:
            await (entry[1] if timeout_s is None else asyncio.wait_for(entry[1], timeout_s))
        finally:
            self._waiters.remove(entry)

    def _notify(self) -> None:
        for cond, fut in tuple(self._waiters):
            if not fut.done() and cond():
                fut.set_result(None)

    # ------------------------------------------------------------------ events and failsafes
    def event(self, kind: str, **fields) -> None:
        """Write an event; a failing event log (a full disk) is turned off, never raised."""
        self.recorder.event(kind, **fields)

    def _raise_failsafe(self, verdict: Verdict) -> None:
        """Record a failsafe (the first one decides what happens; later ones are logged)."""
        t = self._traj_time()
        record = {"failsafe": verdict.failsafe.value, "detail": verdict.detail,
                  "phase": self.phase.name, "t_s": round(t, 3) if math.isfinite(t) else None}
        self.failsafes.append(record)
        # the event line keeps the log's own clock stamp in t_s; the trajectory time is t_traj_s
        self.event("failsafe", **{k: v for k, v in record.items() if k != "t_s"},
                   t_traj_s=record["t_s"])
        self.say(f"FAILSAFE {verdict.failsafe.value}: {verdict.detail}")
        if self.verdict is None:
            self.verdict = verdict
            self._notify()

    def request_stop(self, signame: str) -> None:
        """Called from the signal handler (the first signal counts)."""
        if not any(f["failsafe"] == Failsafe.SIGNAL.value for f in self.failsafes):
            self.event("signal", signal=signame)
            self._raise_failsafe(Verdict(Failsafe.SIGNAL, signame))

    # ------------------------------------------------------------------ telemetry and modes
    async def _pump(self, name: str, handler: Callable[[float, dict], None]) -> None:
        """Each ``name`` message to ``handler``: handed over by the link straight from its
        callback when it can (``deliver``: no queue or task between; not for HEARTBEAT, which the
        link's stream starts with the one it holds), else read from its ``stream``."""
        def take(rx_s: float, fields: dict) -> None:
            try:
                handler(rx_s, fields)
            except Exception as exc:          # a malformed message must not kill the stream
                self.event("warning", what=f"{name} handler", error=repr(exc))
            if self._telemetry_waiters:       # a wait on what the telemetry says (_wait_for)
                for fut in self._telemetry_waiters:
                    if not fut.done():
                        fut.set_result(None)

        deliver = getattr(self.link, "deliver", None)
        if deliver is not None and name != "HEARTBEAT":
            await deliver(name, take)
            return
        async with contextlib.aclosing(self.link.stream(name)) as stream:
            async for rx_s, fields in stream:
                take(rx_s, fields)

    def _on_heartbeat(self, rx_s: float, f: dict) -> None:
        mode = decode_heartbeat(f.get("autopilot", 0), f.get("base_mode", 0), f.get("custom_mode", 0))
        s = self.snap
        prev = s.mode
        s.mode, s.heartbeat_rx_s = mode, rx_s
        if prev is None or prev.mode != mode.mode or prev.armed != mode.armed:
            self.event("mode", mode=mode.mode, armed=mode.armed, custom_mode=mode.custom_mode)
        hold_asked = self._mode_is("HOLD") and mode.mode in self.owner.pending   # before it is taken in
        # who has the vehicle: a mode the service did not set, or a disarm it did not ask for, is
        # the pilot (or the autopilot's own failsafe): stop at once, before anything else runs
        taken = self.owner.on_heartbeat(prev, mode, self.phase.name)
        if taken is not None:
            self._take_over(taken)
            return
        # then what the mode means for the flight: in its offboard mode, or left it for ours
        self.machine.fire(Event.OFFBOARD_SEEN if mode.offboard else Event.LEFT_OFFBOARD)
        if hold_asked:
            # before OFFBOARD there is no offboard mode to leave: the HOLD asked for is the hand-over
            self.machine.fire(Event.HOLD_SEEN)

    def _on_statustext(self, rx_s: float, f: dict) -> None:
        self.event("statustext", severity=f.get("severity"), text=f.get("text", ""))

    def _take_over(self, detail: str) -> None:
        """The pilot (or the autopilot) has the vehicle: no more setpoints, no more commands."""
        self.owner.take()
        self.event("takeover", detail=detail, phase=self.phase.name)
        self._raise_failsafe(Verdict(Failsafe.LEFT_OFFBOARD, detail))
        self.machine.fire(Event.TAKEOVER)

    def _mode_is(self, generic: str) -> bool:
        return self.snap.mode is not None and self.snap.mode.mode == self.owner.ap_mode(generic)

    def _hold_here(self) -> None:
        """Hold where the vehicle is now, if the state has a hold for it."""
        if self.machine.can(Event.HOLD_HERE):
            self.refs.hold(self.snap.p, self.snap.yaw())
            self.machine.fire(Event.HOLD_HERE)

    # ------------------------------------------------------------------ helpers
    def _traj_time(self) -> float:
        """Trajectory time on the control grid (nan before tracking starts)."""
        return self.refs.traj_time(self._grid_k)

    def _hover_norm(self) -> float:
        return self.hover.h if self.hover is not None else 0.5

    def _level_setpoint(self) -> sp.Setpoint:
        return self.control.level(self.refs.hold_yaw, self._hover_norm())[0]

    # ------------------------------------------------------------------ one control step
    def _control_step(self, now_s: float = math.nan):
        """The state's reference, and the control step on it. Raises on what must not be sent."""
        state = self.machine.state
        if state in LEVEL:
            return self.control.level(self.refs.hold_yaw, self._hover_norm())
        due = self.refs.due(state, self._grid_k)
        if due is not None:
            self.machine.fire(due)
        ref = self.refs.at(self.machine.state, self._grid_k)
        rx = self.snap.position_rx_s
        # the force observer learns only while the autopilot flies our thrust (as the hover
        # estimate does); a takeover or a failsafe stops the stream or levels (no observer)
        return self.control.compute(self.snap, ref, self._hover_norm(), self.cfg.step_s,
                                    now_s - rx if rx is not None else math.nan,
                                    observe=self.machine.state in HOVER_FUSED, rtt_s=self._rtt_s)

    def _update_hover(self, setp) -> None:
        """Fuse the vertical response (only while the autopilot flies our thrust)."""
        if self.hover is None or not self.cfg.hover_estimate or self.machine.state not in HOVER_FUSED:
            return
        s = self.snap
        if not (all(map(math.isfinite, s.q.tolist())) and math.isfinite(s.acc_up)) or \
                not isinstance(setp, sp.Setpoint):
            return
        r33 = float(quat.to_rotation_matrix(quat.qnormalize(s.q))[2, 2])
        thr_up = self._thr_lag.update(setp.thrust_norm * r33, self.cfg.step_s)
        thr_up = self._thr_filter.update(thr_up, self.cfg.step_s)
        self.hover.update(thr_up, s.acc_up, self.cfg.step_s)

    def _send(self, setp, t_made: float) -> float:
        fields = setp.fields(int(1000 * self.clock.now()))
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
        latency = perf_s() - t_made
        st = self.stats
        st.sends += 1
        st.send_latency_sum_s += latency
        st.send_latency_max_s = max(st.send_latency_max_s, latency)
        out_s = self.clock.now()
        st.tick_to_send.add(out_s - self._tick_s)
        self._telemetry_latency(out_s)
        return latency

    def _telemetry_latency(self, out_s: float) -> None:
        """Each telemetry message's arrival to the first setpoint made from it leaving (``out_s``,
        the send returned), on the service's clock; messages replaced unread are counted (from
        the first send on: before it nothing is streamed)."""
        s, st = self.snap, self.stats
        self._seen_position, unused = _first_use(st.position_to_setpoint, s.position_count,
                                                 s.position_rx_s, self._seen_position, out_s)
        st.position_unused += unused
        self._seen_attitude, unused = _first_use(st.attitude_to_setpoint, s.attitude_count,
                                                 s.attitude_rx_s, self._seen_attitude, out_s)
        st.attitude_unused += unused

    def _check_link(self, now_s: float) -> bool:
        """Heartbeat, staleness, geofence (only before the first failsafe); False: stream stopped."""
        cfg, s = self.cfg, self.snap
        v = check_heartbeat(now_s, s.heartbeat_rx_s, cfg.failsafe)
        if v is not None:
            self._raise_failsafe(v)
            self.machine.fire(Event.STOP)       # what PX4 expects: no setpoints -> its own failsafe
            return False
        v = check_stale(now_s, s.position_rx_s, s.attitude_rx_s, cfg.failsafe)
        if v is None and self.machine.state in GEOFENCED:
            v = check_geofence(s.p, self.refs.home, cfg.failsafe)
        if v is not None:
            self._raise_failsafe(v)
            if v.failsafe == Failsafe.STALE_TELEMETRY:
                self.refs.hold_yaw = s.yaw()
                self.machine.fire(Event.GO_LEVEL)
        return True

    def _step(self, now_s: float, late_s: float) -> None:
        """One tick of the fixed-rate loop."""
        t_start = perf_s()
        self._tick_s = now_s
        if now_s - self._last_watchdog >= self.cfg.watchdog_interval_s:   # the loop's own watchdog
            self.notifier.watchdog()
            self._last_watchdog = now_s
        if not self.machine.state.streaming:
            return
        if self.verdict is None and not self._check_link(now_s):
            return
        self._rtt_s = self.link_rtt.estimate(now_s)
        try:
            setp, info = self._control_step(now_s)
        except Exception as exc:          # non-finite values or a bug in a step: never send it
            kind = Failsafe.NON_FINITE if isinstance(exc, NonFiniteError) else Failsafe.LOOP_EXCEPTION
            if self.verdict is None:
                self.event("exception", error=repr(exc), traceback=traceback.format_exc(limit=6))
                self._raise_failsafe(Verdict(kind, str(exc)))
            if self.machine.state not in LEVEL:
                self.refs.hold_yaw = self.snap.yaw()
            self.machine.fire(Event.GO_LEVEL)
            setp, info = self.control.level(self.refs.hold_yaw, self._hover_norm())
        t_made = perf_s()
        latency = self._send(setp, t_made)
        self._update_hover(setp)
        compute = t_made - t_start
        self.stats.compute_max_s = max(self.stats.compute_max_s, compute)
        tracking = self.machine.state is State.TRACKING
        if tracking:
            self._track_rows += 1
        self.recorder.row(rec.Row(self._grid_k * self.cfg.step_s, int(self.phase), tracking,
                                  self.snap, setp, info, self._hover_norm(), now_s, late_s,
                                  compute, latency, self._rtt_s))

    # ------------------------------------------------------------------ run
    async def run(self, install_signals: bool = True) -> FlightResult:
        loop = asyncio.get_running_loop()
        if install_signals:
            for sig in (signal.SIGTERM, signal.SIGINT):
                loop.add_signal_handler(sig, self.request_stop, sig.name)
        ctl = asyncio.create_task(self._control_loop(), name="control-loop")
        seq = asyncio.create_task(self._sequence(), name="sequence")
        fs = asyncio.create_task(self._until(lambda: self.verdict is not None), name="failsafe-wait")
        code, landed = EXIT_ERROR, False
        try:
            done, _ = await asyncio.wait({seq, fs, ctl}, return_when=asyncio.FIRST_COMPLETED)
            if ctl in done:
                exc = ctl.exception()
                self.event("exception", where="control loop", error=repr(exc))
                self._raise_failsafe(Verdict(Failsafe.LOOP_EXCEPTION, f"control loop died: {exc!r}"))
            if seq in done and self.verdict is None:
                code, landed = self._sequence_ended(seq)
            if self.verdict is not None:
                if not seq.done():
                    seq.cancel()
                    with contextlib.suppress(asyncio.CancelledError, Exception):
                        await seq
                if ctl.done():
                    self.machine.fire(Event.STOP)     # no loop, so nothing can be streamed safely
                    ctl = asyncio.create_task(self._control_loop(), name="control-loop-2")
                code = await self._handle_failsafe()
                if self.verdict.failsafe == Failsafe.LOOP_EXCEPTION and code == EXIT_FAILSAFE:
                    code = EXIT_ERROR
        finally:
            self.machine.fire(Event.STOP)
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
        if self.owner.taken and code != EXIT_LINK_LOST:
            # whatever else was going on, the pilot (or the autopilot) has the vehicle now
            code = EXIT_PILOT
            taken = next((f["detail"] for f in self.failsafes if f["failsafe"] == "left_offboard"), "")
            self.reason = f"the pilot took over ({taken}); control stays with the pilot"
        if code == EXIT_OK and landed and not self.owner.taken:
            self._clear_attempt_marker()     # only a clean, landed end clears the operator gate
        self.exit_code = code
        tracked = self._track_rows * self.cfg.step_s
        stats = self.stats.as_dict()
        rt = self.link_rtt
        end = rt.estimate(self.clock.now())
        stats["timesync"] = {"requests": rt.requests, "answers": rt.answers, "ignored": rt.ignored,
                             "rtt_end_s": end if math.isfinite(end) else None}
        return FlightResult(code, self.reason or ("ok" if code == 0 else "error"), self.failsafes,
                            tracked, stats, self._hover_norm(),
                            completed=self.machine.happened(Event.TRAJECTORY_DONE))

    def _sequence_ended(self, seq: asyncio.Task) -> tuple[int, bool]:
        """The exit code (and whether it landed) of a sequence that ended before any failsafe."""
        exc = seq.exception()
        if exc is None:
            return seq.result()
        if isinstance(exc, (RefusedArmed, RefusedAttempt)):
            self.reason = str(exc)
            self.event("refused", reason=self.reason)
            self.say(f"refused: {exc}")
            return EXIT_REFUSED, False
        self.reason = f"{type(exc).__name__}: {exc}"
        self.event("error", error=self.reason, traceback="".join(traceback.format_exception(exc, limit=6)))
        self.say(f"error: {exc}")
        if self.machine.state.streaming or self.snap.armed():
            # an error while flying: the same as an exception in the loop
            self._raise_failsafe(Verdict(Failsafe.LOOP_EXCEPTION, self.reason))
        return EXIT_ERROR, False


def _first_use(hist, count: int, rx_s: float | None, seen: int | None, out_s: float):
    """A stream's newest message (the ``count``-th, stamped ``rx_s``) is read by a setpoint sent at
    ``out_s``: its latency into ``hist`` if no earlier setpoint read it (``seen``: the count the
    last one saw). Returns the new ``seen`` and how many messages came and went unread between."""
    if count == seen or rx_s is None:
        return seen, 0
    hist.add(out_s - rx_s)
    return count, (count - seen - 1 if seen is not None else 0)
