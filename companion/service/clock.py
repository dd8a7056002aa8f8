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

The control loop sleeps to its deadlines with :meth:`LoopClock.sleep_until`. ``asyncio.sleep``
wakes up to a millisecond late (the selector's timeout is rounded up to whole milliseconds); on
Linux a real loop instead arms a ``timerfd`` at the absolute CLOCK_MONOTONIC deadline (the loop's
own clock) and waits for it to be readable, which wakes the loop on the deadline to the kernel's
timer slack (tens of microseconds), with no spinning. Elsewhere (or on a VirtualTimeLoop) it is
``asyncio.sleep`` of the delay.

Two real-time readings are not the clock and never steer anything: :func:`perf_s` measures how
long computation took (``compute_s``, the send latency in the flight log and ``companion bench``),
and :func:`monotonic_s` times work off the event loop (the log writer thread's flushes).
"""
from __future__ import annotations

import asyncio
import selectors
import sys
import time
import weakref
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

    @property
    def last_wake_s(self) -> float:
        """When the timer fd's last wake reached the loop (its reader ran), on this clock; nan
        without a timer fd. For the loop's timing figures only (the wake path's share)."""
        timer = getattr(self, "_timer", None)
        return timer.woke_s if timer is not None else float("nan")

    async def sleep_until(self, deadline_s: float) -> None:
        """Sleep until ``now() >= deadline_s`` (see the module's docstring: a timer fd on a real
        Linux loop, else ``asyncio.sleep`` of the delay)."""
        loop = asyncio.get_running_loop()
        timer = self._timer_for(loop)
        if timer is None or timer.busy:
            delay = deadline_s - loop.time()
            if delay > 0:
                await asyncio.sleep(delay)
            return
        await timer.wait(loop, deadline_s)

    async def wait_until(self, deadline_s: float, wake: "asyncio.Future") -> bool:
        """Wait until ``wake`` is done or ``now() >= deadline_s``, whichever is first; True when
        ``wake`` woke it. The telemetry-locked loop's wait: the driving message's handler sets
        ``wake`` (no task or queue between), the deadline is its fallback (the same timer fd as
        :meth:`sleep_until` on a real Linux loop, else a loop timer at the deadline)."""
        loop = asyncio.get_running_loop()
        if wake.done():
            return True
        timer = self._timer_for(loop)
        if timer is None or timer.busy:
            handle = loop.call_at(deadline_s, _settle, wake, False)
            try:
                return bool(await wake)
            finally:
                handle.cancel()
        return await timer.wait(loop, deadline_s, wake)

    def _timer_for(self, loop):
        timer = getattr(self, "_timer", None)
        if timer is not None and timer.loop_ref is loop:
            return timer
        if getattr(self, "_timer_failed", False) or isinstance(loop, VirtualTimeLoop) or \
                type(loop).time is not asyncio.BaseEventLoop.time:
            return None                        # not the monotonic clock a timer fd runs on
        if timer is not None:
            timer.close()
        try:
            self._timer = _DeadlineTimer(loop)
        except OSError:
            self._timer_failed = True
            return None
        return self._timer


class _DeadlineTimer:
    """One Linux ``timerfd`` (CLOCK_MONOTONIC, non-blocking), armed at absolute deadlines and
    waited for with ``loop.add_reader`` (through ctypes: ``os.timerfd_*`` is Python 3.13's)."""

    CLOCK_MONOTONIC, TFD_NONBLOCK, TFD_CLOEXEC, TFD_TIMER_ABSTIME = 1, 0o4000, 0o2000000, 1

    def __init__(self, loop):
        import ctypes
        import ctypes.util
        import os
        if not sys.platform.startswith("linux"):
            raise OSError("timerfd is Linux's")

        class Timespec(ctypes.Structure):
            _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]

        class Itimerspec(ctypes.Structure):
            _fields_ = [("it_interval", Timespec), ("it_value", Timespec)]

        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        fd = libc.timerfd_create(self.CLOCK_MONOTONIC, self.TFD_NONBLOCK | self.TFD_CLOEXEC)
        if fd < 0:
            raise OSError(ctypes.get_errno(), "timerfd_create failed")
        self._os, self._libc, self._ctypes = os, libc, ctypes
        self._spec = Itimerspec()
        self.fd = fd
        self.loop_ref = loop
        self.busy = False
        self.woke_s = float("nan")
        weakref.finalize(self, os.close, fd)

    def _arm(self, deadline_s: float) -> None:
        sec = int(deadline_s)
        nsec = int((deadline_s - sec) * 1e9)
        if nsec >= 1_000_000_000:
            sec, nsec = sec + 1, nsec - 1_000_000_000
        v = self._spec.it_value
        v.tv_sec, v.tv_nsec = sec, max(nsec, 1) if sec <= 0 else nsec   # 0, 0 would disarm it
        if self._libc.timerfd_settime(self.fd, self.TFD_TIMER_ABSTIME, self._ctypes.byref(self._spec),
                                      None) != 0:
            raise OSError(self._ctypes.get_errno(), "timerfd_settime failed")

    async def wait(self, loop, deadline_s: float, fut=None) -> bool:
        """Until the deadline, or until ``fut`` (made here when None) is done: True when ``fut``
        was set by someone else, False when the deadline came (``fut`` is then set to False)."""
        fut = loop.create_future() if fut is None else fut

        def readable():
            self.woke_s = loop.time()        # when the timer's wake reached the loop (bench)
            try:
                self._os.read(self.fd, 8)
            except BlockingIOError:          # woken spuriously: the deadline is not yet
                return
            if not fut.done():
                fut.set_result(False)

        self.busy = True
        try:
            self._arm(deadline_s)
            loop.add_reader(self.fd, readable)
            try:
                return bool(await fut)
            finally:
                loop.remove_reader(self.fd)
        finally:
            self.busy = False

    def close(self) -> None:
        pass                                  # the finalizer closes the fd


def _settle(fut: "asyncio.Future", value) -> None:
    if not fut.done():
        fut.set_result(value)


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


def run_queue_reader() -> Callable[[], float] | None:
    """A reader of the calling thread's run-queue wait so far (s): the kernel's count of the time
    it was runnable but waiting for a CPU (``/proc/thread-self/schedstat``, its second field; a
    ``pread`` of a few microseconds). None where there is none (not Linux, no schedstat). For the
    loop's timing figures only: how much of a late wake was the scheduler's."""
    import os
    try:
        fd = os.open("/proc/thread-self/schedstat", os.O_RDONLY | getattr(os, "O_CLOEXEC", 0))
    except (OSError, AttributeError):
        return None

    def read() -> float:
        try:
            return int(os.pread(fd, 96, 0).split()[1]) * 1e-9
        except (OSError, IndexError, ValueError):
            return float("nan")

    read.close = lambda: os.close(fd)                    # type: ignore[attr-defined]
    return read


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
