"""Replay: the real flight service, driven by a recorded flight on a virtual clock.

No equation of the paper: the control law is the service's. What is here:

- :class:`ReplayLink`, a :class:`companion.service.link.VehicleLink` that never opens a
  connection: its streams play the recorded vehicle messages at their recorded arrival times
  (:mod:`companion.replay.recording`) on the loop's virtual clock; its commands answer as the
  recording shows (a COMMAND_ACK at its recorded time and result, a parameter with the value and
  at the moment ``events.jsonl`` logged it, a command the recording shows timing out times out);
  mode changes reach the service when the recorded heartbeats show them; a new HEARTBEAT
  subscriber starts with the latest heartbeat recorded before it subscribed, as
  :class:`companion.service.mavsdk_adapter.MavsdkLink` hands it the heartbeat it holds (a
  recording made before that link kept its heartbeat holds none before the first arm: the
  heartbeat MAVSDK discovered the vehicle by was not logged, and the replay hands the service a
  disarmed heartbeat with no mode in its place, at the recorded connection; see ``notes``); what
  the service sends is kept, not sent;
- :class:`ReplayTimeLoop`, a :class:`companion.service.clock.VirtualTimeLoop` that puts back the
  recording's own delays where the recording holds them and they change what the service does:
  a control step the recording logged runs when it ran (its ``late_s``; a step the recording
  skipped is skipped), and the sequencer's wait that ended in PRESTREAM ends when it ended (it
  fixes the first streaming step). Every other wait of the service takes its nominal length;
- :func:`replay` builds the service as ``companion fly`` does (settings, trajectory, vehicle and
  controller from ``meta.json`` unless overridden), runs it to the end of the recording and
  returns what it sent.

The same input gives the same output bit for bit: nothing reads the real clock (see the note on
``FlightService`` and the clock in docs/replay.md), nothing draws a random number.
"""
from __future__ import annotations

import asyncio
import contextlib
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from companion.replay.recording import Recording, Timed, Timeline, load_flight, timeline
from companion.service.clock import LoopClock, VirtualTimeLoop
from companion.service.link import CommandDenied, LinkError

MAV_CMD_NAV_LAND = 21
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_DO_REPOSITION = 192
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_RESULT_IN_PROGRESS = 5
HOVER_PARAMS = ("MPC_THR_HOVER", "MOT_THST_HOVER")   # read just before home is taken
_GRID_EPS_S = 1e-7
_ANCHOR_WINDOW_S = 0.15
_EARLY_S = 1e-6        # an answer comes this much before the event the service logged after it


class ReplayTimeLoop(VirtualTimeLoop):
    """A virtual-time loop whose control steps run at the recorded step times (see the module)."""

    def __init__(self, start_s: float, tl: Timeline):
        super().__init__(start_s)
        self.v0 = float(start_s)
        self.tl = tl
        self._rows = {int(k): float(t) for k, t in zip(tl.row_k, tl.row_tau)}
        self._k_first = int(tl.row_k[0]) if len(tl.row_k) else 0
        self._k_last = int(tl.row_k[-1]) if len(tl.row_k) else -1
        self._sorted_k = np.array(sorted(self._rows), dtype=np.int64)
        self._anchors = dict(tl.anchors)
        self._exact = 0
        self.retimed_steps = 0
        self.anchored: list[str] = []

    def call_exact(self, when: float, callback, *args):
        """A timer at exactly ``when`` (the link's recorded times), never retimed."""
        self._exact += 1
        try:
            return super().call_at(when, callback, *args)
        finally:
            self._exact -= 1

    def call_at(self, when, callback, *args, context=None):
        if not self._exact:
            when = self._retime(when)
        return super().call_at(when, callback, *args, context=context)

    def _retime(self, when: float) -> float:
        rel = when - self.v0
        step = self.tl.step_s
        k = int(round(rel / step))
        if abs(rel - k * step) < _GRID_EPS_S and self._k_first <= k <= self._k_last:
            tau = self._rows.get(k)
            if tau is None:          # the recording skipped step k: it ran as the next logged one
                i = int(np.searchsorted(self._sorted_k, k))
                tau = self._rows[int(self._sorted_k[i])]
            self.retimed_steps += 1
            # (a telemetry-locked flight's tick can have run before its grid time: late_s < 0)
            return max(self.time(), self.v0 + tau)
        if "prestream" in self._anchors and abs(rel - self._anchors["prestream"]) < _ANCHOR_WINDOW_S:
            task = asyncio.current_task(self)
            name = task.get_name() if task is not None else ""
            if "control" not in name and "stream" not in name:
                tau = self._anchors.pop("prestream")
                self.anchored.append(f"prestream {rel:.6f} -> {tau:.6f} ({name})")
                return max(self.time(), self.v0 + tau)
        return when


class ReplayLog:
    """What the service logs, kept in memory: events and CSV rows (with their virtual times)."""

    class _Events:
        def __init__(self, loop_time):
            self.items: list[tuple[float, str, dict]] = []
            self._t = loop_time

        def write(self, kind: str, **fields):
            rec = dict(fields)
            self.items.append((self._t(), kind, rec))
            return rec

    class _Csv:
        def __init__(self):
            self.rows: list[list] = []

        def write_row(self, row):
            self.rows.append(list(row))

    def __init__(self, loop_time):
        self.events = ReplayLog._Events(loop_time)
        self.csv = ReplayLog._Csv()
        self.dir = None


class ReplayLink:
    """A VehicleLink playing a recorded flight back (see the module docstring). Never connects."""

    def __init__(self, tl: Timeline, loop: ReplayTimeLoop):
        self.tl = tl
        self.loop = loop
        self.autopilot = "other"
        self.sent: list[tuple[float, dict]] = []          # (virtual time, SET_ATTITUDE_TARGET fields)
        self.sent_position: list[tuple[float, dict]] = []
        self.calls: list[tuple[float, str]] = []
        self._acks_used: set[int] = set()
        self._events_used: set[int] = set()
        self._closed = False
        self._connected_tau = math.nan
        self.notes: list[str] = []

    # -- time ---------------------------------------------------------------------------------
    def _v(self, tau: float) -> float:
        return self.loop.v0 + tau

    async def _until(self, t_virtual: float) -> None:
        if t_virtual <= self.loop.time():
            return
        fut = self.loop.create_future()
        self.loop.call_exact(t_virtual, lambda: fut.done() or fut.set_result(None))
        await fut

    def _tau_now(self) -> float:
        return self.loop.time() - self.loop.v0

    def _next_event(self, pred, after_tau: float):
        for i, (tau, e) in enumerate(self.tl.events):
            if i in self._events_used or tau < after_tau:
                continue
            if pred(e):
                self._events_used.add(i)
                return tau, e
        return None

    # -- connection ---------------------------------------------------------------------------
    async def connect(self, url: str, timeout_s: float) -> None:
        self.calls.append((self.loop.time(), "connect"))
        hit = self._next_event(lambda e: e.get("event") == "connected", -math.inf)
        if hit is None:
            raise LinkError("the recording shows no connection (no 'connected' event)")
        tau, e = hit
        self.autopilot = e.get("autopilot", "other")
        self._connected_tau = tau
        await self._until(self._v(tau - _EARLY_S))

    async def stream(self, message_name: str):
        msgs = self.tl.streams.get(message_name, [])
        now = self._tau_now()
        i = 0
        while i < len(msgs) and msgs[i].at <= now:
            i += 1
        if message_name == "HEARTBEAT":
            held = self._held_heartbeat(msgs[i - 1] if i > 0 else None, msgs)
            if held is not None:
                yield held
        for t in msgs[i:]:
            await self._until(self._v(t.at))
            yield self._v(t.tau), dict(t.msg.fields)
        await asyncio.Event().wait()          # the recording is over: silence

    def _held_heartbeat(self, last: Timed | None, msgs: list[Timed]):
        """What a new HEARTBEAT subscriber starts with, as MavsdkLink hands it: the latest
        heartbeat recorded before now; in a recording with none before the connection (MAVSDK's
        discovery heartbeat was not logged), a disarmed heartbeat with no mode at the connection."""
        if last is not None:
            return self._v(last.tau), dict(last.msg.fields)
        if not math.isfinite(self._connected_tau):      # not connected yet: nothing held
            return None
        like = dict(msgs[0].msg.fields) if msgs else {"type": 2, "autopilot": 0, "system_status": 3}
        like.update(base_mode=0, custom_mode=0)
        self.notes.append("the recording holds no heartbeat from before the connection (the link of "
                          "the time did not log the one MAVSDK discovered the vehicle by): the "
                          "service was handed a disarmed heartbeat with no mode at the connection")
        return self._v(self._connected_tau - _EARLY_S), like

    # -- sending ------------------------------------------------------------------------------
    def send_attitude_target(self, fields: dict) -> None:
        self.sent.append((self.loop.time(), dict(fields)))

    def send_position_target(self, fields: dict) -> None:
        self.sent_position.append((self.loop.time(), dict(fields)))

    # -- commands, answered as recorded ---------------------------------------------------------
    def _ack(self, commands: set[int], tau_from: float) -> Timed | None:
        best = None
        for i, t in enumerate(self.tl.acks):
            if i in self._acks_used or t.msg.fields.get("command") not in commands:
                continue
            if t.msg.fields.get("result") == MAV_RESULT_IN_PROGRESS:
                continue
            if t.tau < tau_from - 0.05:
                self._acks_used.add(i)          # an answer to an earlier command
                continue
            best = i
            break
        if best is None:
            return None
        self._acks_used.add(best)
        return self.tl.acks[best]

    async def _answer(self, what: str, commands: set[int], timeout_s: float) -> int:
        now = self._tau_now()
        self.calls.append((self.loop.time(), what))
        t = self._ack(commands, now)
        if t is not None and t.tau - now <= timeout_s + 0.05:
            when = max(t.tau, now)
            late = self.tl.anchors.get("offboard_answer")
            if MAV_CMD_DO_SET_MODE in commands and late is not None and when <= late < now + timeout_s \
                    and what.startswith("command"):
                # the sequence went on to the transition at the recorded moment (recording.py)
                del self.tl.anchors["offboard_answer"]
                when = late
            await self._until(self._v(when))
            return int(t.msg.fields.get("result", -1))
        # no answer recorded: fail when the recording shows the service gave up, else time out
        keys = [f"command {c}" for c in commands]
        hit = self._next_event(lambda e: e.get("event") == "warning"
                               and any(k in str(e.get("error", "")) for k in keys), now)
        if hit is not None and hit[0] - now <= timeout_s + 0.05:
            await self._until(self._v(hit[0] - _EARLY_S))
            raise LinkError(str(hit[1].get("error")))
        await self._until(self._v(now + timeout_s))
        raise LinkError(f"{what}: no answer within {timeout_s} s")

    async def command_long(self, command: int, params: tuple[float, ...] = (),
                           timeout_s: float = 5.0) -> int:
        return await self._answer(f"command {command}", {int(command)}, timeout_s)

    async def set_message_rate(self, message_id: int, rate_hz: float) -> int:
        return await self.command_long(511, (message_id, 1e6 / rate_hz if rate_hz > 0 else -1.0))

    async def _action(self, what: str, commands: set[int]) -> None:
        result = await self._answer(what, commands, 10.0)
        if result != 0:
            raise CommandDenied(what, f"MAV_RESULT {result}")

    async def arm(self) -> None:
        await self._action("arm", {MAV_CMD_COMPONENT_ARM_DISARM})

    async def takeoff(self, altitude_m: float) -> None:
        await self._action("takeoff", {MAV_CMD_NAV_TAKEOFF})

    async def land(self) -> None:
        await self._action("land", {MAV_CMD_NAV_LAND, MAV_CMD_DO_SET_MODE})

    async def hold(self) -> None:
        await self._action("hold", {MAV_CMD_DO_SET_MODE, MAV_CMD_DO_REPOSITION})

    async def disarm(self) -> None:
        await self._action("disarm", {MAV_CMD_COMPONENT_ARM_DISARM})

    async def _param(self, name: str, timeout_s: float):
        now = self._tau_now()
        self.calls.append((self.loop.time(), f"param {name}"))
        hit = self._next_event(lambda e: (e.get("event") == "param" and e.get("name") == name)
                               or (e.get("event") == "warning" and name in str(e.get("what", ""))
                                   and "cannot read" in str(e.get("what", ""))), now - 0.05)
        if hit is None:
            await self._until(self._v(now + timeout_s))
            raise LinkError(f"parameter {name}: not in the recording")
        tau, e = hit
        when = tau - _EARLY_S
        if e.get("event") == "param" and name in HOVER_PARAMS and "home" in self.tl.anchors:
            when = self.tl.anchors.pop("home")       # home is the position of that moment
        await self._until(self._v(max(when, now)))
        if e.get("event") == "warning":
            raise LinkError(str(e.get("error", f"parameter {name}: not read")))
        return e.get("value")

    async def get_param_float(self, name: str, timeout_s: float = 5.0) -> float:
        v = await self._param(name, timeout_s)
        return float(v) if v is not None else math.nan

    async def get_param_int(self, name: str, timeout_s: float = 5.0) -> int:
        return int(await self._param(name, timeout_s))

    def close(self) -> None:
        self._closed = True


# ------------------------------------------------------------------------------------------------
# building the service as companion fly does, from meta.json (or overrides)
# ------------------------------------------------------------------------------------------------

@dataclass
class Provenance:
    settings: str          # "meta.json" or the --config file
    controller: str
    controller_from: str   # "meta.json" or "--controller"
    gains_file: str
    trajectory: str
    vehicle: str

    def as_dict(self) -> dict:
        return {"settings": self.settings, "controller": self.controller,
                "controller_from": self.controller_from, "gains_file": self.gains_file,
                "trajectory": self.trajectory, "vehicle": self.vehicle}


class RecordedRoundTrip:
    """The link's round trip as the flight measured it, for the replayed steps: each step's
    ``link_rtt_s`` as flight.csv logged it (the row whose step ran last at or before ``now``; nan
    before the first). It stands in for the service's
    :class:`companion.core.link_delay.RoundTrip` (the recording has no TIMESYNC of ours to
    replay), so that the lag compensation predicts over the round trip it flew with."""

    def __init__(self, row_tau: np.ndarray, rtt_s: np.ndarray, v0: float):
        self._tau = np.asarray(row_tau, dtype=float) + v0
        self._rtt = np.asarray(rtt_s, dtype=float)
        self.requests = self.answers = self.ignored = 0

    def estimate(self, t_s: float) -> float:
        i = int(np.searchsorted(self._tau, t_s + 1e-6, side="right")) - 1
        return float(self._rtt[i]) if i >= 0 else math.nan


def _flown(meta: dict, option: str) -> str:
    """An outer-loop option's switch as the flight flew it: meta.json records each (its settings,
    or null when off) since the option exists; a flight without the key was flown without it
    (whatever the settings file given with ``--config`` says now)."""
    return "on" if meta.get(option) is not None else "off"


def build(rec: Recording, controller: str | None = None, config_file: str | None = None):
    """(settings, FlightSetup, loop_ctl, att_loop, term_names, Provenance); ConfigError: exit 2."""
    from companion import config
    from companion.config import ConfigError
    from companion.service import cli_fly
    from companion.service import settings as st

    meta = rec.meta
    if config_file is not None:
        data = st.load(Path(config_file))
        settings_from, file = str(config_file), str(config_file)
    else:
        data = meta["settings"]
        settings_from, file = f"{rec.dir / 'meta.json'}", str(rec.dir / "meta.json")
    ctl_name = controller or meta["controller"]
    # the gain file as flown, when the log has it (flights since it was recorded); else the
    # preset of that name in this checkout
    flown = rec.dir / cli_fly.GAINS_IN_LOG
    gains_ref = str(flown) if controller is None and flown.is_file() else ctl_name
    cfg = st.service_settings(data, connect_url="replay://" + str(rec.dir),
                              duration_s=meta.get("duration_s"), inner_loop=meta.get("inner_loop"),
                              rate_hz=None if config_file is not None else meta.get("control_rate_hz"),
                              file=file, force_observer_override=_flown(meta, "force_observer"),
                              velocity_blend_override=_flown(meta, "velocity_blend"),
                              delay_schedule_override=_flown(meta, "delay_schedule"))
    cfg.origin = data["origin"]
    # the steps run at their recorded times (ReplayTimeLoop), whichever loop mode made them (a
    # telemetry-locked flight's ticks, t_loop_s + late_s, are played on the timer's grid), and
    # whatever --config says
    cfg.loop_sync = "timer"
    cfg.setpoints = meta.get("setpoints") or "attitude"
    # the hover-thrust estimator as flown: flights recorded before meta.json named it flew the
    # first port's noise learning
    cfg.hover_noise = meta.get("hover_noise") or "fused"
    cfg.attempt_marker = None
    # the lag compensation as flown (replay built none before meta.json recorded it)
    if "lag_compensation" in data.get("outer_loop", {}):
        cfg.lag_compensation = st.lag_compensation(data, _flown(meta, "lag_compensation"), file)
    trajectory = config.load_trajectory(meta["trajectory"])
    vehicle = config.load_vehicle(meta["vehicle"])
    gains = cli_fly._gains_file_sections(gains_ref, cfg.control_rate_hz)
    setup = cli_fly.FlightSetup(file, data, meta["trajectory"], trajectory, ctl_name, gains,
                                meta["vehicle"], vehicle, cfg.connect_url, meta.get("scenario") or "")
    hover_guess = vehicle.hover_thrust_norm if cfg.hover_thrust_norm is None else cfg.hover_thrust_norm
    gains_file = config.resolve_preset("gains", gains_ref)
    try:
        loop_ctl, att_loop, term_names = cli_fly.build_loops(setup, cfg.step_s, cfg.limits,
                                                             min(max(hover_guess, 0.1), 0.9))
    except ValueError as exc:
        raise ConfigError(gains_file, "position", "gains the controller accepts", str(exc)) from None
    if cfg.inner_loop == "companion" and att_loop is None:
        raise ConfigError(gains_file, "attitude", "an attitude section (the flight was flown with "
                          "--inner-loop companion)", None, has_value=False)
    prov = Provenance(settings_from, ctl_name, "--controller" if controller else "meta.json",
                      str(gains_file), str(meta["trajectory"]), str(meta["vehicle"]))
    return cfg, setup, loop_ctl, att_loop, term_names, prov


# ------------------------------------------------------------------------------------------------
# the run
# ------------------------------------------------------------------------------------------------

@dataclass
class ReplayRun:
    rec: Recording
    tl: Timeline
    provenance: Provenance
    v0: float
    sent: list[tuple[float, dict]]       # (tau, fields) replayed SET_ATTITUDE_TARGET
    failsafes: list[dict]
    events: list[tuple[float, str, dict]]
    rows: list[list]
    columns: list[str]
    exit_code: int | None
    notes: list[str] = field(default_factory=list)


def replay(flight, controller: str | None = None, config_file: str | None = None,
           start_s: float | None = None) -> ReplayRun:
    """Replay ``flight`` (a folder, its tlog or a loaded Recording) through the flight service."""
    from companion.service.service import FlightService

    rec = flight if isinstance(flight, Recording) else load_flight(flight)
    tl = timeline(rec)
    cfg, setup, loop_ctl, att_loop, term_names, prov = build(rec, controller, config_file)
    if abs(cfg.step_s - tl.step_s) > 1e-12:
        from companion.config import ConfigError
        raise ConfigError(config_file or str(rec.dir / "meta.json"), "rates.control_hz",
                          f"the recording's control rate, {1 / tl.step_s:g} Hz (the steps must line up)",
                          cfg.control_rate_hz)
    # The virtual clock starts at a fixed round number, so that the same input gives the same
    # output bit for bit. The service reads every time from the injected clock, so the start is
    # arbitrary: its outputs depend on time differences and grid indices only.
    if start_s is None:
        start_s = 1.0e6
    v0 = float(start_s)
    loop = ReplayTimeLoop(v0, tl)
    link = ReplayLink(tl, loop)
    log = ReplayLog(loop.time)
    clock = LoopClock(wall_offset_s=0.0)
    service = FlightService(cfg, link, setup.trajectory, loop_ctl, setup.vehicle.mass_kg,
                            setup.vehicle.g, attitude_loop=att_loop, log=log, say=lambda text: None,
                            term_names=term_names, clock=clock)
    if "link_rtt_s" in rec.csv:          # measured in flight (logs from before: none, nan)
        service.link_rtt = RecordedRoundTrip(tl.row_tau, rec.csv["link_rtt_s"], v0)
    result_box: dict = {}

    async def main():
        task = asyncio.create_task(service.run(install_signals=False), name="replay-service")
        end = loop.create_future()
        loop.call_exact(v0 + tl.end_tau, lambda: end.done() or end.set_result(None))
        await asyncio.wait({task, end}, return_when=asyncio.FIRST_COMPLETED)
        if task.done():
            result_box["result"] = task.result()
        else:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task

    try:
        asyncio.set_event_loop(loop)
        loop.run_until_complete(main())
    finally:
        asyncio.set_event_loop(None)
        with contextlib.suppress(Exception):
            loop.run_until_complete(loop.shutdown_asyncgens())
        loop.close()
    res = result_box.get("result")
    notes = list(link.notes)
    if "prestream" in loop._anchors:
        notes.append("the sequencer's PRESTREAM moment was not found: streaming may start at "
                     "another step than recorded")
    return ReplayRun(rec, tl, prov, v0, [(t - v0, f) for t, f in link.sent],
                     list(service.failsafes), log.events.items, log.csv.rows,
                     FlightService.csv_columns_for(term_names, cfg),
                     res.exit_code if res else None, notes)
