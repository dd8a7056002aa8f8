"""The MAVSDK 4 adapter: the only module of the project that imports ``mavsdk``.

No equation of the paper; this is the wire. How it keeps the control loop off MAVSDK's shared
executor (see ``docs/service.md`` and the MAVSDK notes):

- it uses the SYNCHRONOUS plugin classes under ``mavsdk.plugins`` built from the system as the
  async wrappers build them (``MavlinkDirect(system._system)``); the asyncio wrappers'
  ``run_in_executor(None, ...)`` is never used;
- setpoints go out with ``MavlinkDirect.send_message`` called directly from the loop: it only
  queues the packet (a few microseconds) and never waits on a pending command; no Offboard plugin,
  so no 20 Hz resend keeps a stalled loop's last setpoint alive;
- commands use the callback forms (``send_command_async``, ``Action.*_async``) whose result is
  handed to the loop with ``call_soon_threadsafe``; the few truly blocking calls (adding a
  connection, reading a parameter) run on short-lived daemon threads of this adapter (never on
  the default executor; daemon, so that a call MAVSDK never returns from cannot hold up exit);
- messages are read with ``MavlinkDirect.subscribe_message``; the callback (MAVSDK's thread)
  stamps the arrival time, decodes the JSON and hands the pair to the loop. A catch-all
  subscription and every send feed the flight log's tlog (``tap``);
- the link's round trip: TIMESYNC's, off the loop (:mod:`companion.service.timesync`);
- HEARTBEAT is read by one subscription of the link's own, made at discovery: ``connect`` returns
  once it holds the vehicle's heartbeat (the one after the heartbeat MAVSDK discovered the system
  by, which MAVSDK keeps to itself), and every new ``stream("HEARTBEAT")`` starts with the latest
  heartbeat held, so that no subscriber misses the vehicle's mode and armed state.
"""
from __future__ import annotations

import asyncio
import json
import queue
import threading
from typing import AsyncIterator, Callable

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.autopilot import Autopilot
from mavsdk.logging import LogLevel, log_subscribe, log_unsubscribe
from mavsdk.plugins.action import Action, ActionResult
from mavsdk.plugins.mavlink_direct import MavlinkDirect, MavlinkDirectResult, MavlinkMessage
from mavsdk.plugins.param import Param, ParamError

from companion.service import timesync
from companion.service.clock import Clock, LoopClock, perf_s, stamper
from companion.service.link import CommandDenied, LinkError

MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_RESULT_ACCEPTED = 0
MAV_RESULT_IN_PROGRESS = 5
#: writes of the take-off altitude (an idempotent parameter write) before its refusal stands
TAKEOFF_ALTITUDE_TRIES = 3
#: the results of a write whose echo may only have been lost (MAVSDK ActionResult names)
_RETRIED_WRITE_RESULTS = ("TIMEOUT", "PARAMETER_ERROR")

Tap = Callable[[str, int, int, "dict | str"], None]   # (name, system_id, component_id, fields or JSON)


def redirect_mavsdk_log(sink: Callable[[str, str], None]) -> None:
    """Send MAVSDK's C++ log to ``sink(level, text)`` instead of stdout (stdout stays clean for
    ``--json``)."""

    def handler(level: LogLevel, message: str, file, line) -> bool:
        try:
            sink(level.name.lower(), message)
        except Exception:
            pass
        return True

    log_subscribe(handler)


def restore_mavsdk_log() -> None:
    log_unsubscribe()


async def _decoded(queue: asyncio.Queue) -> AsyncIterator[tuple[float, dict]]:
    """``(rx_time_s, fields)`` from a queue of ``(rx_time_s, fields JSON)``; bad JSON skipped."""
    while True:
        rx, text = await queue.get()
        try:
            yield rx, json.loads(text)
        except ValueError:
            continue


class MavsdkLink:
    """A :class:`companion.service.link.VehicleLink` on MAVSDK 4 (system id 1, component 195)."""

    def __init__(self, tap: Tap | None = None, target_system: int = 1, target_component: int = 1,
                 clock: Clock | None = None):
        self.autopilot = "other"
        self.clock = clock if clock is not None else LoopClock()   # the service's: stamps arrivals
        self.target_system = target_system
        self.target_component = target_component
        self._tap = tap
        self._mavsdk: Mavsdk | None = None
        self._system = None
        self._direct: MavlinkDirect | None = None
        self._action: Action | None = None
        self._param: Param | None = None
        self._tap_handle = None
        self._hb_handle = None
        self._hb_lock = threading.Lock()
        self._hb_last: tuple[float, str] | None = None     # (rx_time_s, fields JSON)
        self._hb_subs: list[tuple[asyncio.AbstractEventLoop, asyncio.Queue]] = []
        self._closed = False
        self.send_errors = 0
        self._ts_task = self._ts_handle = None      # start_timesync's

    @staticmethod
    async def _blocking(fn, *args):
        """Run a blocking MAVSDK call on a daemon thread; await its result."""
        loop = asyncio.get_running_loop()
        fut = loop.create_future()

        def settle(ok, value):
            if not fut.done():
                (fut.set_result if ok else fut.set_exception)(value)

        def work():
            try:
                res = (True, fn(*args))
            except BaseException as exc:      # handed to the awaiting coroutine
                res = (False, exc)
            try:
                loop.call_soon_threadsafe(settle, *res)
            except RuntimeError:              # the loop is gone
                pass

        threading.Thread(target=work, name="companion-mavsdk-call", daemon=True).start()
        return await fut

    # -- connection ---------------------------------------------------------------------------
    async def connect(self, url: str, timeout_s: float) -> None:
        loop = asyncio.get_running_loop()
        cfg = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
        self._mavsdk = Mavsdk(cfg)
        raw = self._mavsdk._mavsdk        # the synchronous instance behind the async wrapper
        try:
            # bounded: a serial port that never answers the open must not hang the service
            await asyncio.wait_for(self._blocking(raw.add_any_connection_with_handle, url), timeout_s)
        except asyncio.TimeoutError:
            raise LinkError(f"cannot open {url}: no answer within {timeout_s:.0f} s") from None
        except Exception as exc:
            raise LinkError(f"cannot open {url}: {exc}") from None
        system = await self._mavsdk.first_autopilot(timeout_s=timeout_s)
        if system is None:
            raise LinkError(f"no autopilot heartbeat on {url} within {timeout_s:.0f} s")
        self._system = system._system      # the synchronous mavsdk.system.System
        self._direct = MavlinkDirect(self._system)
        self._action = Action(self._system)
        self._param = Param(self._system)
        ap = self._system.autopilot_type()
        self.autopilot = {Autopilot.PX4: "px4", Autopilot.ARDUPILOT: "ardupilot"}.get(ap, "other")
        if self._tap is not None:
            tap = self._tap

            def on_any(msg: MavlinkMessage, _ud) -> None:
                # the JSON is decoded on the tlog's own thread: as little Python as possible
                # runs on MAVSDK's threads (each holds the GIL the control loop needs)
                try:
                    tap(msg.message_name, msg.system_id, msg.component_id, msg.fields_json)
                except Exception:
                    pass

            self._tap_handle = self._direct.subscribe_message("", on_any)
        await self._hold_first_heartbeat(url, timeout_s)

    async def _hold_first_heartbeat(self, url: str, timeout_s: float) -> None:
        """Subscribe to the vehicle's HEARTBEAT for the link's life and wait (bounded) until one is
        held: a subscriber made after ``connect`` then starts from the vehicle's mode and armed
        state instead of waiting for the next heartbeat (1 Hz on PX4) or missing it."""
        loop = asyncio.get_running_loop()
        first = loop.create_future()
        now = stamper(self.clock)
        sysid, compid = self.target_system, self.target_component

        def on_heartbeat(msg: MavlinkMessage, _ud) -> None:
            rx = now()
            if msg.system_id != sysid or msg.component_id != compid:
                return
            item = (rx, msg.fields_json)
            with self._hb_lock:
                self._hb_last = item
                subs = list(self._hb_subs)
            for sub_loop, q in subs:
                try:
                    sub_loop.call_soon_threadsafe(q.put_nowait, item)
                except RuntimeError:      # that loop is closed
                    pass
            try:
                loop.call_soon_threadsafe(lambda: first.done() or first.set_result(None))
            except RuntimeError:
                pass

        self._hb_handle = self._direct.subscribe_message("HEARTBEAT", on_heartbeat)
        try:
            await asyncio.wait_for(first, timeout_s)
        except asyncio.TimeoutError:
            raise LinkError(f"no heartbeat from the autopilot on {url} within {timeout_s:.0f} s "
                            "after discovery") from None

    def _need(self, plugin):
        if plugin is None or self._closed:
            raise LinkError("not connected")
        return plugin

    # -- streams ------------------------------------------------------------------------------
    def _subscribe(self, message_name: str, sink: Callable[[float, str], None]):
        """MAVSDK's subscription to ``message_name`` from the target: each message is stamped on
        MAVSDK's thread (the service's clock) and ``sink(rx_time_s, fields JSON)`` runs on the
        calling loop's thread (one ``call_soon_threadsafe``). Returns the handle."""
        direct = self._need(self._direct)
        loop = asyncio.get_running_loop()
        sysid, compid = self.target_system, self.target_component
        now = stamper(self.clock)          # the service's clock, callable on MAVSDK's threads

        def on_message(msg: MavlinkMessage, _ud) -> None:
            rx = now()
            if msg.system_id != sysid or msg.component_id != compid:
                return
            try:
                loop.call_soon_threadsafe(sink, rx, msg.fields_json)
            except RuntimeError:      # the loop is closed: the flight is over
                pass

        return direct.subscribe_message(message_name, on_message)

    async def stream(self, message_name: str) -> AsyncIterator[tuple[float, dict]]:
        """Every ``message_name`` from the autopilot as ``(rx_time_s, fields)``; runs until closed."""
        direct = self._need(self._direct)
        loop = asyncio.get_running_loop()
        queue: asyncio.Queue = asyncio.Queue()
        if message_name == "HEARTBEAT" and self._hb_handle is not None:
            async for item in self._heartbeats(loop, queue):
                yield item
            return
        handle = self._subscribe(message_name, lambda rx, text: queue.put_nowait((rx, text)))
        try:
            async for item in _decoded(queue):
                yield item
        finally:
            if not self._closed:
                direct.unsubscribe_message(handle)

    async def deliver(self, message_name: str, handler: Callable[[float, dict], None]) -> None:
        """Every ``message_name`` but HEARTBEAT (which :meth:`stream` fans out from the link's
        own subscription) handed to ``handler(rx_time_s, fields)`` on the loop straight from
        MAVSDK's callback: one ``call_soon_threadsafe`` and the JSON, no queue and no task between
        (the control loop's driving message reaches its tick one loop iteration sooner, with one
        GIL hand-over fewer). Bad JSON is skipped; an exception of ``handler`` is the loop's. Runs
        until cancelled; nothing is handed over after that."""
        direct = self._need(self._direct)
        live = True

        def sink(rx: float, text: str) -> None:
            if not live:               # queued by MAVSDK's thread before the unsubscribe
                return
            try:
                fields = json.loads(text)
            except ValueError:
                return
            handler(rx, fields)

        handle = self._subscribe(message_name, sink)
        try:
            await asyncio.get_running_loop().create_future()
        finally:
            live = False
            if not self._closed:
                direct.unsubscribe_message(handle)

    async def _heartbeats(self, loop, queue: asyncio.Queue) -> AsyncIterator[tuple[float, dict]]:
        """The held heartbeat first, then every new one (the link's own subscription fans out)."""
        entry = (loop, queue)
        with self._hb_lock:       # no heartbeat lost or handed twice between the two
            if self._hb_last is not None:
                queue.put_nowait(self._hb_last)
            self._hb_subs.append(entry)
        try:
            async for item in _decoded(queue):
                yield item
        finally:
            with self._hb_lock:
                self._hb_subs.remove(entry)

    # -- sending ------------------------------------------------------------------------------
    def send_message(self, name: str, fields: dict) -> None:
        """Queue one message to the autopilot (synchronous, microseconds; never waits)."""
        direct = self._need(self._direct)
        msg = MavlinkMessage(message_name=name, target_system_id=self.target_system,
                             target_component_id=self.target_component,
                             fields_json=json.dumps(fields))
        try:
            direct.send_message(msg)
        except Exception as exc:
            self.send_errors += 1
            raise LinkError(f"{name} not sent: {exc}") from None
        if self._tap is not None:
            self._tap(name, 1, 195, dict(fields, target_system=self.target_system,
                                         target_component=self.target_component))

    def send_attitude_target(self, fields: dict) -> None:
        self.send_message("SET_ATTITUDE_TARGET", fields)

    def send_position_target(self, fields: dict) -> None:
        self.send_message("SET_POSITION_TARGET_LOCAL_NED", fields)

    async def command_long(self, command: int, params: tuple[float, ...] = (),
                           timeout_s: float = 5.0) -> int:
        """COMMAND_LONG with MAVSDK's retransmission; returns MAV_RESULT of the final ACK."""
        direct = self._need(self._direct)
        p = list(params) + [0.0] * (7 - len(params))
        fields = {"target_system": self.target_system, "target_component": self.target_component,
                  "command": int(command), "confirmation": 0,
                  **{f"param{i + 1}": float(v) for i, v in enumerate(p)}}
        loop = asyncio.get_running_loop()
        fut = loop.create_future()

        def done(result: MavlinkDirectResult, ack: MavlinkMessage, _ud) -> None:
            def settle():
                if not fut.done():
                    fut.set_result((result, ack))
            try:
                loop.call_soon_threadsafe(settle)
            except RuntimeError:
                pass

        if self._tap is not None:
            self._tap("COMMAND_LONG", 1, 195, fields)
        direct.send_command_async(MavlinkMessage(message_name="COMMAND_LONG",
                                                 target_system_id=self.target_system,
                                                 target_component_id=self.target_component,
                                                 fields_json=json.dumps(fields)), done)
        try:
            result, ack = await asyncio.wait_for(fut, timeout_s)
        except asyncio.TimeoutError:
            raise LinkError(f"command {command}: no answer within {timeout_s} s") from None
        if result != MavlinkDirectResult.SUCCESS:
            raise LinkError(f"command {command}: {result.name}")
        try:
            return int(json.loads(ack.fields_json).get("result", -1))
        except ValueError:
            return -1

    async def set_message_rate(self, message_id: int, rate_hz: float) -> int:
        interval_us = 1e6 / rate_hz if rate_hz > 0 else -1.0
        return await self.command_long(MAV_CMD_SET_MESSAGE_INTERVAL, (message_id, interval_us))

    async def _action_call(self, what: str, start: Callable, timeout_s: float) -> None:
        loop = asyncio.get_running_loop()
        fut = loop.create_future()

        def done(result: ActionResult, _ud) -> None:
            def settle():
                if not fut.done():
                    fut.set_result(result)
            try:
                loop.call_soon_threadsafe(settle)
            except RuntimeError:
                pass

        start(done)
        try:
            result = await asyncio.wait_for(fut, timeout_s)
        except asyncio.TimeoutError:
            raise LinkError(f"{what}: no answer within {timeout_s} s") from None
        if result != ActionResult.SUCCESS:
            raise CommandDenied(what, result.name)

    async def arm(self) -> None:
        await self._action_call("arm", self._need(self._action).arm_async, 10.0)

    async def takeoff(self, altitude_m: float) -> None:
        """Set the take-off altitude, then take off.

        Setting the altitude is a parameter write on PX4 (MIS_TAKEOFF_ALT), acknowledged by a
        PARAM_VALUE: on a lossy link MAVSDK's own retries and every echo can be lost while the
        write took. Writing the same value again is harmless, so a write that timed out
        (``TIMEOUT``, or ``PARAMETER_ERROR``, MAVSDK's name for a parameter write that got no echo)
        is tried up to :data:`TAKEOFF_ALTITUDE_TRIES` times; any other refusal, or the last
        attempt's, is raised. The take-off command itself is not repeated here (the sequence
        tells a lost acknowledgement from a refusal by what the vehicle does)."""
        action = self._need(self._action)
        for attempt in range(1, TAKEOFF_ALTITUDE_TRIES + 1):
            try:
                await self._action_call(
                    "set takeoff altitude",
                    lambda cb: action.set_takeoff_altitude_async(float(altitude_m), cb), 10.0)
                break
            except CommandDenied as exc:
                if exc.result not in _RETRIED_WRITE_RESULTS or attempt == TAKEOFF_ALTITUDE_TRIES:
                    raise
        await self._action_call("takeoff", action.takeoff_async, 10.0)

    async def land(self) -> None:
        await self._action_call("land", self._need(self._action).land_async, 10.0)

    async def hold(self) -> None:
        await self._action_call("hold", self._need(self._action).hold_async, 10.0)

    async def disarm(self) -> None:
        await self._action_call("disarm", self._need(self._action).disarm_async, 10.0)

    async def _param_get(self, getter: str, name: str, timeout_s: float):
        param = self._need(self._param)
        try:
            return await asyncio.wait_for(self._blocking(getattr(param, getter), name), timeout_s)
        except asyncio.TimeoutError:
            raise LinkError(f"parameter {name}: no answer within {timeout_s} s") from None
        except ParamError as exc:
            raise LinkError(f"parameter {name}: {exc.result.name}") from None

    async def get_param_float(self, name: str, timeout_s: float = 5.0) -> float:
        return float(await self._param_get("get_param_float", name, timeout_s))

    async def get_param_int(self, name: str, timeout_s: float = 5.0) -> int:
        return int(await self._param_get("get_param_int", name, timeout_s))

    # -- load for benchmarks and tests ------------------------------------------------------------
    def start_slow_requests(self, n: int, name: str = "CMP_NO_SUCH") -> "BusyExecutor":
        """Load for ``bench fly`` and the tests: a stand-in for asyncio's default executor (as many
        workers) busy with ``n`` blocking parameter reads of a name no autopilot has, the way the
        mavsdk.asyncio wrappers queue every request; each read holds a worker for MAVSDK's whole
        retry time (seconds). The control loop must not notice. Daemon threads: abandoned at exit."""
        param = self._need(self._param)
        busy = BusyExecutor()

        def read():
            try:
                param.get_param_float(name)
            except Exception:
                pass

        for _ in range(n):
            busy.submit(read)
        return busy

    async def send_attitude_target_via(self, busy: "BusyExecutor", fields: dict) -> float:
        """What ``MavlinkDirectAsync.send_message`` does, queued on ``busy`` (for contrast in
        ``bench fly``): the same send, behind whatever the executor is busy with. Returns seconds."""
        direct = self._need(self._direct)
        msg = MavlinkMessage(message_name="SET_ATTITUDE_TARGET", target_system_id=self.target_system,
                             target_component_id=self.target_component, fields_json=json.dumps(fields))
        loop = asyncio.get_running_loop()
        fut = loop.create_future()
        t0 = perf_s()

        def send():
            direct.send_message(msg)
            loop.call_soon_threadsafe(lambda: fut.done() or fut.set_result(perf_s() - t0))

        busy.submit(send)
        return await fut

    def start_timesync(self, estimator) -> None:
        """The link's round trip into ``estimator`` (a core.link_delay.RoundTrip) until closed."""
        if self._ts_task is None:
            self._ts_handle = self._subscribe("TIMESYNC", timesync.answers(estimator))
            self._ts_task = timesync.start(self.send_message, self.clock, estimator, lambda: self._closed)

    # -- teardown -----------------------------------------------------------------------------
    def close(self) -> None:
        """Stop every subscription and release MAVSDK (idempotent)."""
        if self._closed:
            return
        self._closed = True
        if self._ts_task is not None:
            self._ts_task.cancel()
        for handle in (self._tap_handle, self._hb_handle, self._ts_handle):
            if self._direct is not None and handle is not None:
                self._direct.unsubscribe_message(handle)
        if self._mavsdk is not None:
            self._mavsdk.destroy()


class BusyExecutor:
    """A FIFO of jobs on as many daemon workers as asyncio's default executor has
    (``min(32, cpu + 4)``); see :meth:`MavsdkLink.start_slow_requests`."""

    def __init__(self, workers: int | None = None):
        import os
        self.workers = workers or min(32, (os.cpu_count() or 1) + 4)
        self._q: queue.Queue = queue.Queue()
        self.done = 0
        for i in range(self.workers):
            threading.Thread(target=self._run, name=f"busy-{i}", daemon=True).start()

    def submit(self, fn) -> None:
        self._q.put(fn)

    @property
    def pending(self) -> int:
        return self._q.qsize()

    def _run(self) -> None:
        while True:
            fn = self._q.get()
            try:
                fn()
            except Exception:
                pass
            self.done += 1
