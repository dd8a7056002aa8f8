"""The service's one clock: monotonic time, wall time and sleep, injected (no equation of the paper).

Everything in the flight service that needs the time asks a :class:`Clock`; nothing reads
``time.monotonic()``, ``time.perf_counter()`` or ``loop.time()`` directly. Two implementations:

- :class:`LoopClock`, the real one: the running asyncio loop's ``loop.time()`` (which is
  ``time.monotonic()`` on the default loop), ``asyncio.sleep`` and ``time.time()``;
- the same :class:`LoopClock` on a :class:`VirtualTimeLoop`: an asyncio event loop whose time is
  virtual. When nothing is ready to run, the loop does not wait: it jumps its clock to the next
  timer that is due. Tests of the service loop and ``companion replay`` run on it, so that a 40 s
  flight takes as long as its computation, and the same input gives the same output bit for bit.

A link (:mod:`companion.service.link`) stamps each message with ``clock.now()`` (or, in replay,
with its recorded arrival time on the same virtual clock). A link that stamps on another thread
(MAVSDK's callback threads) takes :func:`stamper`: the same clock, callable from any thread.

Two real-time readings are not the clock and never steer anything: :func:`perf_s` measures how
long computation took (``compute_s``, the send latency in the flight log and ``companion bench``),
and :func:`monotonic_s` times work off the event loop (the log writer thread's flushes).
"""
from __future__ import annotations

import asyncio
import selectors
import time
from typing import Callable, Protocol


class Clock(Protocol):
    def now(self) -> float:
        """Monotonic seconds (the loop's clock)."""

    def wall(self) -> float:
        """Seconds since the Unix epoch (for log stamps only, never for control)."""

    async def sleep(self, delay_s: float) -> None:
        """Sleep ``delay_s`` on this clock."""


class LoopClock:
    """The running event loop's clock: real on an ordinary loop, virtual on a VirtualTimeLoop."""

    def __init__(self, wall_offset_s: float | None = None):
        # wall time follows the loop's clock from an offset fixed at the first call, so that a
        # virtual flight gets wall stamps that move with it (and a real one gets time.time())
        self._wall_offset_s = wall_offset_s

    def now(self) -> float:
        return asyncio.get_running_loop().time()

    def wall(self) -> float:
        loop = asyncio.get_running_loop()
        if not isinstance(loop, VirtualTimeLoop):
            return time.time()
        if self._wall_offset_s is None:
            self._wall_offset_s = time.time() - loop.time()
        return self._wall_offset_s + loop.time()

    async def sleep(self, delay_s: float) -> None:
        await asyncio.sleep(delay_s)


def stamper(clock: Clock) -> Callable[[], float]:
    """A function that any thread may call and that reads the same time as ``clock.now()``.

    Call it on the event loop's thread (it captures the running loop). For a :class:`LoopClock` it
    is the loop's own ``time``: on the default loop that is ``time.monotonic()`` (a pure call, safe
    from any thread), on a :class:`VirtualTimeLoop` it reads the virtual time. Another clock (one a
    replay brings) is called as it is.
    """
    if isinstance(clock, LoopClock):
        return asyncio.get_running_loop().time
    return clock.now


def perf_s() -> float:
    """Real seconds of a high-resolution counter, to measure computation; never for control."""
    return time.perf_counter()


def monotonic_s() -> float:
    """Real monotonic seconds, for timing work off the event loop (threads); never for control."""
    return time.monotonic()


class _VirtualSelector(selectors.BaseSelector):
    """Wraps the real selector: a wait of ``timeout`` becomes a poll plus a jump of the clock."""

    def __init__(self, real: selectors.BaseSelector, loop: "VirtualTimeLoop"):
        self._real = real
        self._loop = loop

    def register(self, fileobj, events, data=None):
        return self._real.register(fileobj, events, data)

    def unregister(self, fileobj):
        return self._real.unregister(fileobj)

    def modify(self, fileobj, events, data=None):
        return self._real.modify(fileobj, events, data)

    def select(self, timeout=None):
        if timeout is None:
            # nothing scheduled: only I/O or another thread can wake the loop; wait for it for real
            return self._real.select(None)
        ready = self._real.select(0)
        if ready or timeout <= 0:
            return ready
        self._loop.advance(timeout)
        return []

    def close(self):
        self._real.close()

    def get_map(self):
        return self._real.get_map()

    def get_key(self, fileobj):
        return self._real.get_key(fileobj)


class VirtualTimeLoop(asyncio.SelectorEventLoop):
    """An asyncio loop on virtual time, starting at ``start_s``.

    Timers fire in the order and at the virtual times they were set for; the clock only moves when
    the loop would otherwise wait. Work done by other threads (executors) takes no virtual time,
    so code under it must not wait on threads while timers are pending.
    """

    def __init__(self, start_s: float = 0.0):
        super().__init__()
        self._vt = float(start_s)
        self._selector = _VirtualSelector(self._selector, self)
        self._clock_resolution = 1e-9

    def time(self) -> float:
        return self._vt

    def advance(self, dt_s: float) -> None:
        if dt_s > 0:
            self._vt += dt_s

    def advance_to(self, t_s: float) -> None:
        """Move the clock forward to ``t_s`` (never back)."""
        if t_s > self._vt:
            self._vt = t_s


def run_virtual(coro, start_s: float = 0.0):
    """Run ``coro`` to completion on a fresh :class:`VirtualTimeLoop`; returns its result."""
    loop = VirtualTimeLoop(start_s)
    try:
        asyncio.set_event_loop(loop)
        return loop.run_until_complete(coro)
    finally:
        asyncio.set_event_loop(None)
        loop.run_until_complete(loop.shutdown_asyncgens())
        loop.close()
