"""loop.sync telemetry: the control loop driven by the driving message's arrival, against a fake
PX4 on virtual time (companion.service.clock's VirtualTimeLoop), so that what follows what is
exact; no real-time figure is asserted (those are `companion bench fly`'s).

What must hold: a setpoint follows each driving message at once and is computed from it; the
controller stays on its fixed grid; at most one setpoint per slot, however fast or bursty the
stream; a stalled stream still gets ticks on the fallback deadline, so that the stale-telemetry
failsafe trips and the stream stops; the timer mode is the one a settings mapping without the key
(a flight recorded before it) gets, and a bad value exits 2 naming the key.
"""
import asyncio
import math
import random

import numpy as np
import pytest

from companion.config import ConfigError
from companion.service import settings as st
from companion.service.model import MSG_ATTITUDE_QUATERNION, MSG_LOCAL_POSITION_NED
from companion.service.service import EXIT_FAILSAFE, EXIT_OK, Phase
from tests.grid import assert_phase_covers_grid
from tests.unit.test_service_loop import (FakeLink, fly, make_service, now, on_virtual_time,
                                          once_tracking, record_sends, settings)


class StreamingLink(FakeLink):
    """The fake PX4 with its position stream at ``position_period_s`` (from ``phase_s``, each
    message ``jitter_s`` late at most, seeded), its attitude at ``attitude_period_s`` on its own
    phase, and the rates asked recorded."""

    def __init__(self, position_period_s=0.01, attitude_period_s=0.01, phase_s=0.0037,
                 jitter_s=0.0, seed=1):
        super().__init__()
        self.position_period_s = position_period_s
        self.attitude_period_s = attitude_period_s
        self.phase_s = phase_s
        self.jitter_s = jitter_s
        self.rng = random.Random(seed)
        self.rates = {}
        self.position_rx = []           # arrival times of LOCAL_POSITION_NED
        self.k = 0

    async def set_message_rate(self, message_id, rate_hz):
        self.rates[message_id] = rate_hz
        return 0

    def publish_position(self):
        self.position_rx.append(now())
        self.publish("LOCAL_POSITION_NED", {"time_boot_ms": int(1000 * now()), "x": self.p[0],
                                            "y": self.p[1], "z": self.p[2],
                                            "vx": 0.0, "vy": 0.0, "vz": 0.0})

    def publish_attitude(self):
        w, x, y, z = self.q
        self.publish("ATTITUDE_QUATERNION", {"time_boot_ms": int(1000 * now()), "q1": w, "q2": x,
                                             "q3": y, "q4": z, "rollspeed": 0.0,
                                             "pitchspeed": 0.0, "yawspeed": 0.0})

    extra_after = None                  # (t_s, delay_s): one extra position, delay_s after the first past t_s

    async def _positions(self):
        loop = asyncio.get_running_loop()
        t0, k = loop.time() + self.phase_s, 0
        while not self.closed:
            at = t0 + k * self.position_period_s + self.rng.uniform(0.0, self.jitter_s)
            await asyncio.sleep(max(0.0, at - loop.time()))
            if self.position_on:
                self.publish_position()
                if self.extra_after is not None and now() >= self.extra_after[0]:
                    await asyncio.sleep(self.extra_after[1])
                    self.publish_position()
                    self.extra_after = None
            k += 1

    async def _attitudes(self):
        loop = asyncio.get_running_loop()
        t0, k = loop.time(), 0
        while not self.closed:
            await asyncio.sleep(max(0.0, t0 + k * self.attitude_period_s - loop.time()))
            if self.position_on:
                self.publish_attitude()
            k += 1

    async def _feed(self):
        self.tasks += [asyncio.create_task(self._positions()), asyncio.create_task(self._attitudes())]
        k = 0
        while not self.closed:
            if self.heartbeat_on and k % 10 == 0:
                self.heartbeat()
            k += 1
            await asyncio.sleep(0.02)


def also_on_setpoint(link, fn):
    """Make ``link`` call ``fn(link, fields)`` at every setpoint sent, before any hook it has."""
    hook = link.on_setpoint

    def both(lk, fields):
        fn(lk, fields)
        if hook:
            hook(lk, fields)

    link.on_setpoint = both


def locked(**over):
    return settings(loop_sync="telemetry", loop_drive="position", **over)


@on_virtual_time
async def test_a_setpoint_follows_each_driving_message_at_once_computed_from_it():
    # GIVEN a vehicle streaming its position at the control rate, out of phase with any timer
    link = StreamingLink(jitter_s=0.002)
    svc, ctl = make_service(locked(), link)
    sends = record_sends(svc, link)
    seen = []                       # the position the step read at each send
    also_on_setpoint(link, lambda lk, f: seen.append((now(), svc.snap.position_rx_s,
                                                      svc.snap.position_count)))
    # WHEN the service flies a 1 s trajectory locked to the telemetry
    res = await fly(svc, link)
    assert res.exit_code == EXIT_OK, res.reason
    # THEN the driving stream was asked at the control rate, the other at its own
    assert link.rates[MSG_LOCAL_POSITION_NED] == 100.0 and link.rates[MSG_ATTITUDE_QUATERNION] == 50.0
    # and while tracking, every setpoint went out at the instant its position arrived, each
    # position drove exactly one setpoint, none came from the fallback timer
    trk = [(t, rx, n) for (t, ph, _), (_, rx, n) in zip(sends, seen) if ph == Phase.TRACKING]
    assert len(trk) >= 95
    assert all(t == rx for t, rx, _ in trk)
    counts = [n for _, _, n in trk]
    assert counts == list(range(counts[0], counts[0] + len(counts)))
    rx_in = [t for t in link.position_rx if trk[0][0] <= t <= trk[-1][0]]
    assert rx_in == [t for t, _, _ in trk]
    assert res.stats["driven_ticks"] > res.stats["fallback_ticks"]
    lat = res.stats["telemetry_to_setpoint_ms"]["position"]
    assert lat["max"] == 0.0 and lat["n"] >= len(trk)
    # the controller on its fixed grid, the whole trajectory tracked, step by step
    assert set(ctl.dts) == {0.01}
    k_trk = [k for _, ph, k in sends if ph == Phase.TRACKING]
    k_next = next(k for _, ph, k in sends if ph == Phase.END_HOLD)
    assert_phase_covers_grid(k_trk, k_next, 100, res.stats["missed_steps"])
    assert res.completed and res.tracked_s == pytest.approx(1.0, abs=1e-9)


@on_virtual_time
async def test_a_stream_faster_than_the_loop_gets_at_most_one_setpoint_per_slot():
    # GIVEN a vehicle that streams its position four times as fast as asked (a burst, or an
    # autopilot that ignores the rate asked)
    link = StreamingLink(position_period_s=0.0025)
    svc, _ = make_service(locked(), link)
    sends = record_sends(svc, link)
    res = await fly(svc, link)
    assert res.exit_code == EXIT_OK, res.reason
    # THEN there is one setpoint per slot of the grid at most, the rate over the flight is the
    # control rate at most, three setpoints span two slots less the phase's and windows' play,
    # and the trajectory kept the clock's time
    k = np.array([k for _, _, k in sends])
    assert np.all(np.diff(k) >= 1)
    t = np.array([t for t, _ in link.sent])
    assert len(t) <= (t[-1] - t[0]) / 0.01 + 2
    play = 2 * (svc.HALF_WINDOW + svc.PHASE_RANGE)
    assert np.min(t[2:] - t[:-2]) >= 0.01 * (2 - play) - 1e-9
    assert res.tracked_s == pytest.approx(1.0, abs=1e-9)
    assert res.stats["telemetry_to_setpoint_ms"]["position_unused"] > 0


@on_virtual_time
async def test_after_a_burst_the_loop_is_driven_by_each_message_again():
    # GIVEN a stream that once sends a second position 3 ms after one (two in one slot), on
    # virtual time an instant after the start of tracking
    link = StreamingLink()
    svc, _ = make_service(locked(), link, duration_s=2.0)
    armed = once_tracking(svc, link, 0.0, lambda lk: setattr(lk, "extra_after", (now() + 0.2, 0.003)))
    sends = record_sends(svc, link)
    res = await fly(svc, link)
    assert res.exit_code == EXIT_OK, res.reason
    # THEN the extra message did not tick a slot of its own or shift the grid onto itself: a step
    # after it, every position drives its own setpoint at its arrival again
    later = [t for t, ph, _ in sends if ph == Phase.TRACKING and t > armed["t"] + 0.2 + 0.02]
    rx = set(link.position_rx)
    assert len(later) > 100 and all(t in rx for t in later)
    assert res.stats["telemetry_to_setpoint_ms"]["position"]["max"] <= 1e3 * 0.01


@on_virtual_time
async def test_a_stalled_stream_ticks_on_the_fallback_deadline_trips_the_stale_failsafe_and_stops():
    # GIVEN a vehicle whose telemetry stops half-way through the trajectory
    link = StreamingLink()
    svc, _ = make_service(locked(), link, duration_s=3.0)
    stopped = once_tracking(svc, link, 0.3, lambda lk: setattr(lk, "position_on", False))
    sends = record_sends(svc, link)
    res = await fly(svc, link)
    # THEN the loop went on ticking without it, on its fallback deadline once a step (never
    # faster, never stopping), until the stale-telemetry failsafe levelled the vehicle and HOLD
    assert res.exit_code == EXIT_FAILSAFE
    assert res.failsafes[0]["failsafe"] == "stale_telemetry"
    t_stop = stopped["t"]
    t_hold = min(t for t, c, p in link.commands if c == 176 and (int(p[1]), int(p[2])) == (4, 3))
    gap = [t for t, _, _ in sends if t_stop < t < t_hold]
    assert gap and gap[0] - t_stop <= 0.01 * (1 + svc.HALF_WINDOW) + 1e-9
    assert np.allclose(np.diff(gap), 0.01, rtol=0, atol=1e-9)
    assert res.stats["fallback_ticks"] >= len(gap)
    # the stale check tripped at the position's age limit (0.15 s here), one step late at most
    fs_t = res.failsafes[0]["t_s"]
    assert fs_t is not None
    level = [k for t, ph, k in sends if ph == Phase.FAILSAFE_LEVEL and t < t_hold]
    assert level and min(t for t, ph, _ in sends if ph == Phase.FAILSAFE_LEVEL) - link.position_rx[-1] \
        <= 0.15 + 0.01 * (1 + svc.HALF_WINDOW) + 1e-9
    assert_phase_covers_grid(level, None, level[-1] - level[0] + 1, res.stats["missed_steps"])
    # and once the vehicle holds, nothing more is streamed
    t_out = max(t for t, _ in link.sent)
    assert t_out <= t_hold + 0.3 + 0.02
    assert (4, 3) in link.modes_asked()


@on_virtual_time
async def test_attitude_can_drive_the_loop_instead():
    link = StreamingLink(position_period_s=0.02, attitude_period_s=0.01)
    svc, _ = make_service(settings(loop_sync="telemetry", loop_drive="attitude"), link)
    seen = []
    link.on_setpoint = lambda lk, f: seen.append((now(), svc.snap.attitude_rx_s))
    res = await fly(svc, link)
    assert res.exit_code == EXIT_OK, res.reason
    assert link.rates[MSG_ATTITUDE_QUATERNION] == 100.0 and link.rates[MSG_LOCAL_POSITION_NED] == 50.0
    # most setpoints went out as an attitude arrived (the rest: the fallback, before streaming)
    assert sum(t == rx for t, rx in seen) >= 0.9 * len(seen)


def _data(**loop):
    data = st.load()
    data["loop"].update(loop)
    return data


def test_the_loop_mode_is_checked_on_load_and_a_mapping_without_it_is_a_timer_flight(tmp_path):
    import yaml

    # the shipped default: locked to the position stream
    cfg = st.service_settings(st.load(), connect_url="x")
    assert (cfg.loop_sync, cfg.loop_drive) == ("telemetry", "position")
    # a mapping from before the key (a recorded flight's meta.json): the timer it flew on
    data = st.load()
    del data["loop"]
    cfg = st.service_settings(data, connect_url="x")
    assert (cfg.loop_sync, cfg.loop_drive) == ("timer", "position")
    # a bad value: ConfigError naming the file and the key
    raw = yaml.safe_load(st.DEFAULT_PATH.read_text())
    raw["loop"]["sync"] = "sometimes"
    bad = tmp_path / "companion.yaml"
    bad.write_text(yaml.safe_dump(raw))
    with pytest.raises(ConfigError) as err:
        st.load(bad)
    assert "loop.sync" in str(err.value) and str(bad) in str(err.value)
    assert math.isfinite(cfg.step_s)
