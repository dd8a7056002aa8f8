"""What the flight service does about the failsafe it is handling (no equation of the paper).

The checks are :mod:`.failsafe`'s; the first failsafe raised decides, and this acts on it (see the
table in docs/service.md): the pilot's takeover and a lost heartbeat stop the stream and send
nothing; a signal holds (or lands) bounded; anything else levels or holds while HOLD is asked
for, streaming until the autopilot has taken over. Every mode command goes through the ownership
guard. A mixin of :class:`companion.service.service.FlightService`.
"""
from __future__ import annotations

import asyncio
import contextlib

from companion.service.failsafe import Failsafe
from companion.service.link import LinkError
from companion.service.machine import IN_OFFBOARD, LEVEL, Event, State
from companion.service.model import (EXIT_FAILSAFE, EXIT_LINK_LOST, EXIT_OK, EXIT_PILOT,
                                     MAV_LANDED_STATE_ON_GROUND)


class FailsafeActions:
    async def _handle_failsafe(self) -> int:
        """Act on ``self.verdict``; returns the exit code."""
        v = self.verdict
        cfg = self.cfg
        kind = v.failsafe
        if kind == Failsafe.LEFT_OFFBOARD:
            self.machine.fire(Event.STOP)
            self.reason = f"the vehicle left OFFBOARD ({v.detail}); control stays with the pilot"
            self.say(self.reason)
            return EXIT_PILOT
        if kind == Failsafe.HEARTBEAT_LOST:
            self.machine.fire(Event.STOP)
            self.say("heartbeat lost: setpoints stopped so that the autopilot's offboard-loss failsafe "
                     f"takes over; exiting in {cfg.failsafe.heartbeat_exit_s:.0f} s")
            await self.clock.sleep(cfg.failsafe.heartbeat_exit_s)
            back = self.snap.heartbeat_rx_s is not None and \
                self.clock.now() - self.snap.heartbeat_rx_s < cfg.failsafe.heartbeat_timeout_s
            self.event("heartbeat_exit", link_back=back,
                       mode=self.snap.mode.mode if self.snap.mode else None)
            self.reason = "heartbeat lost" + (" (link back; vehicle left to the autopilot)" if back else "")
            return EXIT_LINK_LOST
        if kind == Failsafe.SIGNAL:
            return await self._signal_stop()
        # stale telemetry, geofence, non-finite, exception: HOLD while streaming something safe
        if self.machine.state is not State.IDLE:
            if kind == Failsafe.GEOFENCE and self.machine.state not in LEVEL:
                self._hold_here()        # keep the position loop on a hold of where the vehicle is
            if kind == Failsafe.STALE_TELEMETRY and not self._released():
                # level at hover thrust first (the vehicle cannot be steered blind) ...
                with contextlib.suppress(asyncio.TimeoutError):
                    await self._until(self._released, cfg.failsafe.stale_level_s)
            # ... then HOLD, streaming the safe setpoint until the autopilot has taken over
            if not self._released():
                try:
                    await asyncio.wait_for(self._ask_hold(), 3.0)
                except (LinkError, asyncio.TimeoutError) as exc:
                    self.event("warning", what="HOLD not confirmed", error=str(exc))
            self.machine.fire(Event.STOP)
        elif self.snap.armed():
            with contextlib.suppress(LinkError, asyncio.TimeoutError):
                await asyncio.wait_for(self._set_mode("HOLD"), 3.0)
        self.reason = f"failsafe {kind.value}: {v.detail}; vehicle in HOLD"
        return EXIT_FAILSAFE

    async def _ask_hold(self) -> None:
        res = await self._set_mode("HOLD")
        if res != 0:
            raise LinkError(f"HOLD refused (MAV_RESULT {res})")
        await self._until(self._released, 2.0)

    async def _signal_stop(self) -> int:
        """SIGTERM / SIGINT: HOLD (or LAND), bounded; logs are flushed by the caller.

        Once the service has asked to arm, the vehicle counts as flying: on the ground it is
        disarmed, in the air it is held (or landed). Nothing is sent to a vehicle the pilot has
        taken, or that the service did not arm."""
        cfg = self.cfg
        signame = self.verdict.detail
        mode = "LAND" if cfg.on_signal == "land" else "HOLD"
        deadline = self.clock.now() + cfg.signal_grace_s
        owner, snap = self.owner, self.snap
        if owner.claimed and not owner.taken and not snap.armed():
            # the arm command may still be on its way: look for it briefly
            with contextlib.suppress(LinkError):
                await self._wait_for("the arm", snap.armed, min(0.3, cfg.signal_grace_s), poll_s=0.02)
        ours = owner.claimed and not owner.taken and snap.armed()
        on_ground = ours and not self.machine.state.streaming and \
            snap.landed_state == MAV_LANDED_STATE_ON_GROUND
        action = "disarm" if on_ground else mode if ours else "stopping"
        self.say(f"{signame}: {action}")
        if ours:
            self._hold_here()              # hold where we are while the mode change is on its way
            try:
                if on_ground:
                    await asyncio.wait_for(self._cmd_disarm(), cfg.signal_grace_s)
                else:
                    await asyncio.wait_for(self._set_mode(mode), cfg.signal_grace_s)
                    if self.machine.state in IN_OFFBOARD:
                        await self._until(self._released, max(deadline - self.clock.now(), 0.05))
            except (LinkError, asyncio.TimeoutError) as exc:
                self.event("warning", what=f"{action} on signal not confirmed", error=str(exc))
        self.machine.fire(Event.STOP)
        self.reason = f"stopped by {signame}" + (
            "; disarmed on the ground" if on_ground else f"; vehicle in {mode}" if ours else "")
        return EXIT_OK
