"""What the flight service records about its own timing, and the log rows written off the loop:
the histograms' figures, the loop's deadline sleep, the row writer thread, and the per-message
telemetry-to-setpoint accounting (on virtual time: outcomes, never a real-time bound)."""
import asyncio
import errno
import math
import sys
import time

import pytest

from companion import report
from companion.service.clock import LoopClock, VirtualTimeLoop, run_virtual
from companion.service.flightlog import FlightLog
from companion.service.model import Histogram
from tests.unit.test_service_loop import FakeLink, fly, make_service, settings


def test_a_histogram_gives_the_median_p99_and_max_of_its_samples_to_its_bin():
    # GIVEN 1000 durations 0.1 ms, 0.2 ms, ... 100 ms (and one negative, counted in the first bin)
    h = Histogram(top_s=0.05)
    for i in range(1, 1001):
        h.add(i * 1e-4)
    h.add(-1e-6)
    # WHEN summarised THEN the nearest-rank figures, to the 10 us bin; beyond the top the max is exact
    s = h.summary_ms()
    assert s["n"] == 1001
    assert s["p50"] == pytest.approx(50.0, abs=0.11)
    assert s["max"] == pytest.approx(100.0)
    assert s["p99"] == pytest.approx(50.005, abs=1e-9)      # the top bin: 50 ms and beyond
    assert Histogram().summary_ms() == {"n": 0, "p50": None, "p99": None, "max": None}
    both = h.merged(h)
    assert both.n == 2002 and both.summary_ms()["p50"] == s["p50"]


def test_the_deadline_sleep_wakes_at_or_after_its_deadline_on_a_real_loop_and_exactly_on_virtual_time():
    clock = LoopClock()

    async def real():
        deadlines = [clock.now() + 0.002 * (k + 1) for k in range(20)]
        woke = []
        for d in deadlines:
            await clock.sleep_until(d)
            woke.append(clock.now())
        return deadlines, woke

    deadlines, woke = asyncio.run(real())
    assert all(w >= d for d, w in zip(deadlines, woke))
    if sys.platform.startswith("linux"):
        assert getattr(clock, "_timer", None) is not None       # the timer fd, not asyncio.sleep

    async def virtual():
        await clock.sleep_until(12.345)
        return clock.now()

    assert run_virtual(virtual(), start_s=10.0) == 12.345


def test_the_row_writer_thread_writes_every_queued_row_in_order_by_the_close(tmp_path):
    # GIVEN a flight log, and 500 records queued from this thread
    log = FlightLog(tmp_path, ["k", "k2"])
    for k in range(500):
        log.rows.put(k, lambda k: (k, k * k))
    # WHEN the log is closed (a normal stop)
    log.close()
    # THEN every row is in flight.csv, in order, none lost
    cols = report.read_csv(log.csv.path)
    assert cols["k"].tolist() == list(range(500)) and cols["k2"].tolist() == [k * k for k in range(500)]


def test_the_row_writer_thread_makes_each_row_as_it_comes_never_a_batch(tmp_path):
    # GIVEN a row writer over a CSV that records how many rows each write carries, and 40 records
    # queued at once (a batch is what a quarter second's flush made: milliseconds on the GIL)
    from companion.service.flightlog import RowWriter

    class Csv:
        def __init__(self):
            self.writes, self.flushes, self.rows = [], 0, []

        def write_rows(self, rows, flush=True):
            self.writes.append(len(rows))
            self.rows += rows

        def flush(self):
            self.flushes += 1

    csv = Csv()
    writer = RowWriter(csv)
    for k in range(40):
        writer.put(k, lambda k: (k,))
    # WHEN the thread has written them (waited for, not timed)
    deadline = time.monotonic() + 30.0
    while writer.written < 40 and time.monotonic() < deadline:
        time.sleep(0.01)
    writer.close()
    # THEN one row per write, in order, none lost
    assert csv.rows == [(k,) for k in range(40)]
    assert csv.writes == [1] * 40
    assert csv.flushes >= 1


def test_a_failing_row_writer_reports_once_and_drops_the_rest_without_raising(tmp_path):
    log = FlightLog(tmp_path, ["a"])
    errors = []
    log.rows.on_error = errors.append

    def full(_):
        raise OSError(errno.ENOSPC, "No space left on device")

    try:
        for _ in range(3):
            log.rows.put(None, full)
            log.rows.flush()
        log.rows.put(1, lambda a: (a,))
    finally:
        log.close()
    assert len(errors) == 1 and errors[0].errno == errno.ENOSPC
    assert log.rows.failed and log.rows.written == 0


def test_each_telemetry_message_is_counted_once_from_its_arrival_to_the_first_setpoint_made_from_it():
    # GIVEN the fake PX4 (telemetry at 50 Hz) and the service's loop at 100 Hz, on virtual time
    cfg = settings()
    link = FakeLink()
    svc, _ = make_service(cfg, link)

    async def go():
        return await fly(svc, link)

    loop = VirtualTimeLoop(0.0)
    try:
        asyncio.set_event_loop(loop)
        res = loop.run_until_complete(go())
    finally:
        asyncio.set_event_loop(None)
        loop.close()
    assert res.exit_code == 0, res.reason
    lat = res.stats["telemetry_to_setpoint_ms"]
    sends = res.stats["sends"]
    # THEN each message is taken once, by the next tick (within one control period; the first
    # setpoint of the stream takes a message up to one telemetry period old), none replaced
    # unread, one per two setpoints (50 Hz into 100 Hz)
    for name in ("position", "attitude"):
        assert lat[f"{name}_unused"] == 0
        assert abs(lat[name]["n"] - sends / 2) <= 2, (lat[name]["n"], sends)
        assert 0.0 <= lat[name]["p50"] <= 1e3 * cfg.step_s + 0.01       # (to the 10 us bin)
        assert lat[name]["max"] <= 1e3 * 0.02 + 1e-6
    assert lat["all"]["n"] == lat["position"]["n"] + lat["attitude"]["n"]
    # and the virtual loop wakes exactly on its grid
    assert res.stats["period_jitter_ms"]["p99"] < 1e-3 and res.stats["late_ms"]["max"] < 1e-6
    assert math.isfinite(lat["tick_to_send"]["p50"])


def test_the_fast_frozen_init_makes_the_same_frozen_dataclass_and_leaves_what_it_cannot_do():
    import dataclasses

    from companion.service.fastinit import fast_frozen

    @dataclasses.dataclass(frozen=True)
    class Plain:
        a: float
        b: tuple = (1.0,)
        c: object = None

    @fast_frozen
    @dataclasses.dataclass(frozen=True)
    class Fast:
        a: float
        b: tuple = (1.0,)
        c: object = None

    # GIVEN the same frozen dataclass with and without the fast init WHEN made alike
    for args, kw in (((2.0,), {}), ((2.0, (3.0,)), {"c": "x"}), ((), {"a": 1.0, "c": 4})):
        p, f = Plain(*args, **kw), Fast(*args, **kw)
        # THEN the same fields, values, equality and hash, and still frozen
        assert dataclasses.astuple(p) == dataclasses.astuple(f) and hash(p) == hash(Fast(*args, **kw))
        with pytest.raises(dataclasses.FrozenInstanceError):
            f.a = 0.0
    with pytest.raises(TypeError):
        Fast()                                      # a is required, as in the dataclass
    assert Fast.__init__ is not Plain.__init__

    @dataclasses.dataclass(frozen=True)
    class Factory:
        a: list = dataclasses.field(default_factory=list)

    init = Factory.__init__
    assert fast_frozen(Factory).__init__ is init and Factory().a == []


@pytest.mark.parametrize("inner_loop", ["autopilot", "companion"])
def test_a_queued_log_record_gives_later_the_row_it_would_have_given_at_once(inner_loop):
    # GIVEN the whole flight step over a 2 s flight, once making each row at once and once
    # queueing each step's record as the tick does (the writer thread makes the row later)
    from companion import bench
    from companion.service import recorder as rec

    at_once, _ = bench.flight_step_callable("z410-fopid-splane", inner_loop, flight_s=2.0)
    queued, info = bench.flight_step_callable("z410-fopid-splane", inner_loop, flight_s=2.0,
                                              log_row="queued")
    n = info["replayed_steps"]
    want = [at_once()[1] for _ in range(n)]
    records = [queued()[1] for _ in range(n)]
    # WHEN the rows are made from the records only after the whole flight was stepped
    opts = info["outer_loop"]             # the shipped options' columns too
    cols = rec.columns(_term_names(), opts["lag_compensation"], opts["force_observer"])
    got = [rec.row_values(cols, r) for r in records]
    # THEN they are the same rows, bit for bit: nothing a record holds was changed by the steps
    # after it
    import numpy as np
    np.testing.assert_array_equal(np.array(got, dtype=float), np.array(want, dtype=float))
    assert len(got) == n and all(type(r.snap) is rec.FrozenSnapshot for r in records)


def _term_names():
    import argparse
    import os

    from companion.service import cli_fly
    sub = argparse.ArgumentParser().add_subparsers()
    args = cli_fly.add_parser(sub).parse_args(["--controller", "z410-fopid-splane", "--log-dir",
                                               os.devnull])
    return cli_fly.prepare(args).term_names


def test_the_mavsdk_link_hands_each_message_to_its_handler_on_the_loop_in_order_and_none_after_the_end():
    # GIVEN a MavsdkLink over a stand-in for MAVSDK's MavlinkDirect, whose callbacks run on a
    # thread of its own (as MAVSDK's do), and a handler subscribed with deliver()
    import threading
    from types import SimpleNamespace

    from companion.service.mavsdk_adapter import MavsdkLink

    class Direct:
        def __init__(self):
            self.subs, self.unsubscribed = {}, []

        def subscribe_message(self, name, cb):
            self.subs[name] = cb
            return name

        def unsubscribe_message(self, handle):
            self.unsubscribed.append(handle)

    def msg(text, sysid=1):
        return SimpleNamespace(system_id=sysid, component_id=1, fields_json=text)

    async def go():
        link = MavsdkLink(clock=LoopClock())
        link._direct = direct = Direct()
        got, threads = [], []
        loop_thread = threading.get_ident()

        def handler(rx_s, fields):
            got.append((rx_s, fields["i"], threading.get_ident() == loop_thread))

        task = asyncio.create_task(link.deliver("LOCAL_POSITION_NED", handler))
        while "LOCAL_POSITION_NED" not in direct.subs:
            await asyncio.sleep(0)
        cb = direct.subs["LOCAL_POSITION_NED"]
        # WHEN MAVSDK's thread calls back 50 times, with bad JSON and another system's message
        def mavsdk():
            for i in range(50):
                cb(msg(f'{{"i": {i}}}'), None)
            cb(msg("not json"), None)
            cb(msg('{"i": 99}', sysid=7), None)
        t = threading.Thread(target=mavsdk)
        t.start()
        while t.is_alive() or len(got) < 50:
            await asyncio.sleep(0.001)
        # and once the subscriber is cancelled, one more comes (queued before the unsubscribe)
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
        cb(msg('{"i": 100}'), None)
        for _ in range(5):
            await asyncio.sleep(0)
        return got, direct.unsubscribed

    got, unsubscribed = asyncio.run(go())
    # THEN every message of the target, in order, on the loop's thread, stamped in order; the bad
    # JSON and the other system's skipped, none after the end, and MAVSDK unsubscribed
    assert [i for _, i, _ in got] == list(range(50))
    assert all(on_loop for _, _, on_loop in got)
    assert all(a <= b for (a, _, _), (b, _, _) in zip(got, got[1:]))
    assert unsubscribed == ["LOCAL_POSITION_NED"]


@pytest.mark.parametrize("bad", [False, True])
def test_a_link_that_delivers_to_handlers_flies_the_service_and_a_malformed_message_kills_no_stream(bad):
    # GIVEN the fake PX4, but handing every message but HEARTBEAT straight to the service's
    # handlers (as MavsdkLink.deliver does), and, in one case, one position message without a
    # field the handler needs in the middle of the tracking (a malformed message)
    class DeliveringLink(FakeLink):
        def __init__(self):
            super().__init__()
            self.handlers = {}
            self.n_position = 0

        def publish(self, name, fields):
            handler = self.handlers.get(name)
            if handler is None:
                return super().publish(name, fields)
            if name == "LOCAL_POSITION_NED":
                self.n_position += 1
                if bad and self.n_position == 100:
                    fields = {"x": "not a number"}
            asyncio.get_running_loop().call_soon(handler, asyncio.get_running_loop().time(),
                                                 dict(fields))

        async def deliver(self, name, handler):
            assert name != "HEARTBEAT"
            self.handlers[name] = handler
            try:
                await asyncio.get_running_loop().create_future()
            finally:
                del self.handlers[name]

    link = DeliveringLink()
    svc, _ = make_service(settings(), link)
    events = []
    svc.event = lambda kind, **f: events.append((kind, f))

    async def go():
        return await fly(svc, link)

    res = run_virtual(go())
    # THEN the flight completes on the delivered telemetry (the streams were the link's
    # deliver(), HEARTBEAT its stream()), and the malformed message is a warning, not a failsafe
    assert res.exit_code == 0, res.reason
    assert res.completed and not res.failsafes
    assert link.n_position > 100 and not link.handlers
    warned = [f for kind, f in events if kind == "warning" and "LOCAL_POSITION_NED" in f.get("what", "")]
    assert len(warned) == (1 if bad else 0)
