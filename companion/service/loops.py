"""The flight service's control loop: one tick per slot of its grid, in one of two modes
(``loop.sync``); no equation of the paper (the tick's computation is :mod:`.step`'s).

- ``telemetry`` (the default): each tick is driven by the arrival of the driving message
  (``loop.drive``: LOCAL_POSITION_NED or ATTITUDE_QUATERNION, asked of the autopilot at the
  control rate): the stream's handler (:meth:`ControlLoop._driving`) wakes the loop, which
  computes and sends at once, so that a message waits for no timer. Slot ``k`` of the grid is the
  window ``t0 + k step + phase +- step / 2``; it ticks on the first driving message that arrives
  in it (at most one setpoint per slot, however fast or bursty the stream; one stamped a tenth of
  a step or more before the window opened does not tick it), or, with none, at the window's end
  on the timer (the fallback deadline: a stalled stream still gets one tick per step, whose
  stale-telemetry check trips the failsafe and stops the stream). The phase follows the stream's
  (a tenth of each message's offset from its slot's middle, at most 2 % of a step per tick; at
  once on the first message after a silence) within a quarter of a step, so that the messages
  sit inside their windows while the grid, and the trajectory's time, keep the clock's rate.
- ``timer``: step ``k`` is due at ``t0 + k * step_s`` on the clock's deadline sleep.

In both, a tick more than a step late against ``t0 + k step`` skips the whole slots it missed
(counted, logged once a second at most), the controller is always updated with ``dt_s = step_s``
so the fractional operators stay on their fixed grid, trajectory time is the grid time, and the
flight log's ``late_s`` is the tick's time against ``t0 + k step`` (so ``t_loop_s + late_s`` is
when it ran, which replay plays back). Measured (:class:`~companion.service.model.StepStats`):
lateness against the tick's own trigger (its deadline, or the driving message's arrival), the
schedule jitter (the period's against its triggers'), the period spread, and where a tick's delay
went (a timer's wake, a message's hop to the loop, the loop thread's run-queue wait).

A mixin of :class:`companion.service.service.FlightService` (it shares the service's state).
"""
from __future__ import annotations

import asyncio
import math
from typing import Callable

from companion.service.clock import VirtualTimeLoop, run_queue_reader


class ControlLoop:
    """The control loop of :class:`~companion.service.service.FlightService` (see the module)."""

    def _driving(self, handler: Callable[[float, dict], None]) -> Callable[[float, dict], None]:
        """``handler``, then wake the telemetry-locked loop waiting for this message (if any)."""
        def on_message(rx_s: float, f: dict) -> None:
            self._drive_handled_s = self.clock.now()
            try:
                handler(rx_s, f)
            finally:
                wake = self._wake
                if wake is not None and not wake.done():
                    wake.set_result(True)
        return on_message

    #: loop.sync telemetry: slot ``k`` is the window ``t0 + k step + phase +- HALF_WINDOW step``;
    #: the phase follows the driving messages' (PHASE_GAIN of each one's offset from its slot's
    #: middle, at most PHASE_SLEW of a step per tick), within +-PHASE_RANGE of a step
    HALF_WINDOW = 0.5
    EARLY_MARGIN = 0.1
    PHASE_RANGE = 0.25
    PHASE_GAIN = 0.1
    PHASE_SLEW = 0.02

    def _driving_sample(self) -> tuple[int, float | None]:
        """(how many driving messages have come, the newest one's arrival)."""
        s = self.snap
        if self.cfg.loop_drive == "attitude":
            return s.attitude_count, s.attitude_rx_s
        return s.position_count, s.position_rx_s

    def _account(self, k: int, now: float, late: float, prev: tuple) -> None:
        """The statistics of tick ``k`` at ``now``, ``late`` after its trigger (what it answered:
        its deadline, or the driving message's arrival); ``prev``: the previous tick's
        ``(k, now, trigger)``."""
        st = self.stats
        st.steps += 1
        st.late_sum_s += late
        st.late_max_s = max(st.late_max_s, late)
        st.late.add(late)
        prev_k, prev_now, prev_trigger = prev
        if k == prev_k + 1:               # the period since the last tick (none across a skip)
            st.period_error.add(abs(now - prev_now - self.cfg.step_s))
            # what the loop added to its trigger's period: the schedule's own jitter
            st.schedule_error.add(abs((now - prev_now) - (now - late - prev_trigger)))

    def _skip_missed(self, now: float, late: float) -> int:
        """``late`` more than a step: the slots missed are skipped (the grid and the trajectory
        keep real time), counted and, once a second at most, logged. Returns the slots skipped."""
        step = self.cfg.step_s
        if late <= step:
            return 0
        skipped = int(late // step)
        self.stats.missed += skipped
        self.stats.overruns += 1
        if now - self._last_overrun_log > 1.0:
            self.event("overrun", late_ms=round(1e3 * late, 2), skipped=skipped,
                       phase=self.phase.name)
            self._last_overrun_log = now
        return skipped

    async def _control_loop(self) -> None:
        # the loop thread's run-queue wait, read once a tick after the send (a real loop only)
        virtual = isinstance(asyncio.get_running_loop(), VirtualTimeLoop)
        self._run_queue = None if virtual else run_queue_reader()
        self._run_queue_s = self._run_queue() if self._run_queue is not None else math.nan
        try:
            if self.cfg.loop_sync == "telemetry":
                await self._telemetry_loop()
            else:
                await self._timer_loop()
        finally:
            if self._run_queue is not None:
                self._run_queue.close()

    def _after_tick(self) -> None:
        rq = self._run_queue
        if rq is not None:
            now = rq()
            self.stats.run_queue.add(now - self._run_queue_s)
            self._run_queue_s = now

    async def _telemetry_loop(self) -> None:
        """loop.sync telemetry (see the module's docstring): each slot ticks on the first driving
        message that arrives in its window, or at the window's end without one (the fallback
        deadline)."""
        clock, step = self.clock, self.cfg.step_s
        loop = asyncio.get_running_loop()
        k = self._first_slot()
        t0 = self._grid_t0
        seen, _ = self._driving_sample()
        prev = (-2, math.nan, math.nan)
        locked = False                         # the last tick was a driven one
        half, span = self.HALF_WINDOW * step, self.PHASE_RANGE * step
        slew = self.PHASE_SLEW * step
        sleep = getattr(clock, "sleep_until", None)
        wait_until = getattr(clock, "wait_until", None)
        while True:                            # until run() cancels it
            grid = t0 + k * step
            due = grid + self._slot_phase
            opens, closes = due - half, due + half
            if clock.now() < opens:            # at most one tick per slot: not before it opens
                if sleep is not None:
                    await sleep(opens)
                else:
                    await clock.sleep(opens - clock.now())
            count, rx = self._driving_sample()
            # a message that came well before the window opened does not tick it (a second
            # message in the last window, or a burst): waiting for the window's own keeps the
            # phase, and the fallback tick at the window's end uses it if none comes. One stamped
            # just before (EARLY_MARGIN: the stamp is taken on MAVSDK's thread, the loop may see
            # it later) ticks the window at once
            early = opens - self.EARLY_MARGIN * step
            fresh = count != seen and rx is not None and rx >= early
            waited = not fresh
            while not fresh and clock.now() < closes:
                self._wake = wake = loop.create_future()
                try:
                    if wait_until is not None:
                        await wait_until(closes, wake)
                    else:
                        await asyncio.wait_for(asyncio.shield(wake), closes - clock.now())
                except asyncio.TimeoutError:
                    pass
                finally:
                    self._wake = None
                count, rx = self._driving_sample()
                fresh = count != seen and rx is not None and rx >= early
            now = clock.now()
            st = self.stats
            if fresh:
                trigger = max(rx, opens)
                st.driven_ticks += 1
                # the grid's phase follows the stream's; the first after a silence: at once
                phase = self._slot_phase + max(-slew, min(slew, self.PHASE_GAIN * (rx - due))) \
                    if locked else rx - grid
                self._slot_phase = max(-span, min(span, phase))
                if waited:                     # the message woke the loop: where its time went
                    st.arrival_to_handler.add(self._drive_handled_s - rx)
                    st.handler_to_tick.add(now - self._drive_handled_s)
                locked = True
            else:
                trigger = closes               # the fallback: the grid keeps its phase
                st.fallback_ticks += 1
                locked = False
            seen = count
            # against the unshifted grid, as in the timer mode (|phase| + the half window stay
            # within a step): a tick more than a step late was held up, and skips the slots it
            # missed; t_loop_s + late_s in the flight log is when the tick ran (replay plays it)
            late = now - grid
            skipped = self._skip_missed(now, late)
            if skipped:
                k += skipped
                late = now - (t0 + k * step)
            self._grid_k = k
            self._account(k, now, now - trigger, prev)
            prev = (k, now, trigger)
            self._step(now, late)
            self._after_tick()
            k += 1

    def _first_slot(self) -> int:
        """The loop's first grid step: 0 at the first start; a restarted loop (control-loop-2)
        continues the same grid, so that t_loop_s and the phase timing stay right."""
        now = self.clock.now()
        if self._grid_t0 is None:
            self._grid_t0 = now
            return 0
        return max(self._grid_k + 1, int(math.ceil((now - self._grid_t0) / self.cfg.step_s)))

    async def _timer_loop(self) -> None:
        """loop.sync timer: step ``k`` at ``t0 + k * step_s`` on the clock's deadline sleep."""
        clock = self.clock
        step = self.cfg.step_s
        k = self._first_slot()
        t0 = self._grid_t0
        prev = (-2, math.nan, math.nan)
        # a clock that can wake on a deadline (LoopClock: a timer fd, not asyncio's millisecond
        # rounding) sleeps to it; another sleeps the delay
        sleep_until = getattr(clock, "sleep_until", None)
        while True:                           # until run() cancels it
            due = t0 + k * step
            delay = due - clock.now()
            if delay > 0:
                if sleep_until is not None:
                    await sleep_until(due)
                else:
                    await clock.sleep(delay)
            now = clock.now()
            late = now - due
            woke = getattr(clock, "last_wake_s", math.nan) if delay > 0 else math.nan
            if woke >= due:                   # the timer fd woke it: where the wake's time went
                self.stats.deadline_to_wake.add(woke - due)
                self.stats.wake_to_tick.add(now - woke)
            skipped = self._skip_missed(now, late)
            if skipped:                       # missed whole steps: skip them, keep the grid
                k += skipped
                due = t0 + k * step
                late = now - due
            self._grid_k = k
            self._account(k, now, late, prev)
            prev = (k, now, due)
            self._step(now, late)
            self._after_tick()
            k += 1
