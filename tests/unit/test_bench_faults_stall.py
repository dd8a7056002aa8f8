"""``companion bench faults``: how a row tells a stalled machine from its own fault (virtual
flight logs: a tlog of the telemetry received, stamped on the service's clock and the plant's)."""
import datetime as dt
import struct

import pytest
from pymavlink.dialects.v20 import common as mavlink

from companion import bench_faults

T0 = 1_800_000_000.0        # the UNIX time the flight's first message arrived


def _log(tmp_path, arrivals, t_fs_plant, detail="position is 0.312 s old (limit 0.3 s)"):
    """A flight log: LOCAL_POSITION_NED and ATTITUDE_QUATERNION at each (arrival wall offset,
    plant stamp) pair, and a stale-telemetry failsafe event at wall offset ``t_fs_plant``."""
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    with open(tmp_path / "flight.tlog", "wb") as f:
        for wall, plant in arrivals:
            ms = int(round(plant * 1000))
            for msg in (mavlink.MAVLink_local_position_ned_message(ms, 0, 0, -2, 0, 0, 0),
                        mavlink.MAVLink_attitude_quaternion_message(ms, 1, 0, 0, 0, 0, 0, 0)):
                f.write(struct.pack(">Q", int((T0 + wall) * 1e6)) + msg.pack(mav))
    utc = dt.datetime.fromtimestamp(T0 + t_fs_plant, dt.timezone.utc).isoformat(timespec="milliseconds")
    return [{"event": "failsafe", "failsafe": "stale_telemetry", "detail": detail, "utc": utc}]


def _row(tmp_path, events, stalled_at_failsafe=True):
    return {"failsafe": "stale_telemetry", "stalled_at_failsafe": stalled_at_failsafe,
            "stale_sample": bench_faults.stale_sample(tmp_path, events)}


GAP_2S = next(c for c in bench_faults.CASES if c.name == "telemetry gap 2 s")
LOSS_30 = next(c for c in bench_faults.CASES if c.name == "loss 30%")
LATENCY_100 = next(c for c in bench_faults.CASES if c.name == "latency 100 ms")


def _steady(t_from, t_to, offset=0.0):
    """50 Hz telemetry from plant time t_from to t_to, arriving ``offset`` s after its stamp."""
    n = int(round((t_to - t_from) / 0.02))
    return [(t_from + 0.02 * k + offset, t_from + 0.02 * k) for k in range(n)]


def test_a_gap_rows_own_silence_is_its_failsafe(tmp_path):
    # GIVEN telemetry up to the silence at 14.0 s (plant time), nothing for 2 s, then again
    arrivals = _steady(10.0, 14.0) + _steady(16.0, 17.0)
    events = _log(tmp_path, arrivals, 14.31)
    row = _row(tmp_path, events)
    # THEN the failsafe's last sample was stamped just before the gap: the gap came first
    assert row["stale_sample"]["last_plant_s"] == pytest.approx(13.98)
    assert not bench_faults.stalled_before_the_fault(GAP_2S, row)


def test_a_stall_before_a_gap_rows_silence_is_told_apart(tmp_path):
    # GIVEN the plant stood still for 0.5 s at 12.0 s of its time (its clock re-based: the next
    # stamp follows on), long before its silence at 14.0 s
    arrivals = _steady(10.0, 12.0) + _steady(12.0, 14.0, offset=0.5)
    events = _log(tmp_path, arrivals, 12.30)
    row = _row(tmp_path, events)
    # THEN the row says the machine stalled first
    assert row["stale_sample"]["last_plant_s"] == pytest.approx(11.98)
    assert bench_faults.stalled_before_the_fault(GAP_2S, row)


@pytest.mark.parametrize("case", [LOSS_30, LATENCY_100], ids=lambda c: c.name)
def test_a_wait_the_plants_stamps_do_not_show_is_a_stall(tmp_path, case):
    # GIVEN telemetry that arrives 1.0 s late after a sample (the plant, or MAVSDK's receiving
    # side, stood still), with the streams' ages not alike at the failsafe
    arrivals = _steady(10.0, 12.0) + _steady(12.0, 13.0, offset=1.0)
    events = _log(tmp_path, arrivals, 12.31)
    row = _row(tmp_path, events, stalled_at_failsafe=False)
    # THEN it is a stall, not the link's fault
    assert row["stale_sample"]["gap_s"] == pytest.approx(1.02, abs=1e-3)
    assert bench_faults.stalled_before_the_fault(case, row)


def test_telemetry_lost_on_the_link_is_not_a_stall(tmp_path):
    # GIVEN 0.4 s of samples lost on the link (the plant ran on: its stamps skip as long)
    arrivals = _steady(10.0, 12.0) + _steady(12.4, 13.0)
    events = _log(tmp_path, arrivals, 12.31)
    row = _row(tmp_path, events, stalled_at_failsafe=False)
    # THEN the row does not call it a stall: the loss case's failsafe stands as its outcome
    assert row["stale_sample"]["gap_s"] == pytest.approx(0.42, abs=1e-3)
    assert not bench_faults.stalled_before_the_fault(LOSS_30, row)


# ---------------------------------------------------------------------- the flight tests' re-run
def test_a_flight_test_is_flown_again_only_after_a_stall(tmp_path):
    from tests.hil.stall import again_after_a_stall, longest_stall_s
    stalled, lossy = tmp_path / "stalled", tmp_path / "lossy"
    for d, arrivals in ((stalled, _steady(10.0, 12.0) + _steady(12.0, 13.0, offset=0.5)),
                        (lossy, _steady(10.0, 12.0) + _steady(12.4, 13.0))):
        (d / "flights" / "f").mkdir(parents=True)
        _log(d / "flights" / "f", arrivals, 12.3)
    # GIVEN the flight logs of a plant that stood still 0.5 s, and of a link that lost 0.4 s
    assert longest_stall_s(stalled)[0] == pytest.approx(0.5, abs=1e-3)
    assert longest_stall_s(lossy)[0] == pytest.approx(0.0, abs=1e-3)
    calls = []

    def flight_test(tmp_path):
        calls.append(tmp_path)
        assert len(calls) > 1, "failed"

    # WHEN a test that fails once runs on each: THEN only the stalled one is flown again, in a
    # fresh directory, and a second failure would stand
    with pytest.warns(UserWarning, match="stalled the flight for 0.50 s"):
        again_after_a_stall(flight_test)(tmp_path=stalled)
    assert calls[0] == stalled and calls[1].parent == stalled and calls[1].name.startswith("again")
    assert len(calls) == 2
    calls.clear()
    with pytest.raises(AssertionError, match="failed"):
        again_after_a_stall(flight_test)(tmp_path=lossy)
    assert calls == [lossy]

    def always_fails(tmp_path):
        raise AssertionError("still wrong")

    with pytest.warns(UserWarning), pytest.raises(AssertionError, match="still wrong"):
        again_after_a_stall(always_fails)(tmp_path=stalled)


def test_a_flight_test_stalled_again_is_flown_again_up_to_the_retries_and_then_fails(tmp_path):
    from tests.hil.stall import RETRIES, again_after_a_stall
    calls = []

    def stalled_flight(tmp_path):
        # every flight's log shows the plant standing still 0.5 s; the check fails each time
        calls.append(tmp_path)
        (tmp_path / "flights" / "f").mkdir(parents=True)
        _log(tmp_path / "flights" / "f", _steady(10.0, 12.0) + _steady(12.0, 13.0, offset=0.5), 12.3)
        assert len(calls) > passes_after, "failed"

    # GIVEN a test that fails on its first two flights, each of them stalled: it passes on the third
    passes_after = 2
    with pytest.warns(UserWarning, match=r"stalled the flight for 0.50 s") as seen:
        again_after_a_stall(stalled_flight)(tmp_path=tmp_path / "a")
    assert len(calls) == 3 and len(set(calls)) == 3
    assert [str(w.message).split("(")[-1] for w in seen] == [f"{k} of {1 + RETRIES})" for k in (2, 3)]
    # GIVEN a test whose every flight stalls and fails: flown 1 + RETRIES times, the last failure stands
    calls.clear()
    passes_after = 99
    with pytest.warns(UserWarning), pytest.raises(AssertionError, match="failed"):
        again_after_a_stall(stalled_flight)(tmp_path=tmp_path / "b")
    assert RETRIES >= 2 and len(calls) == 1 + RETRIES


def test_a_retry_that_fails_without_a_stall_stands(tmp_path):
    from tests.hil.stall import again_after_a_stall
    calls = []

    def flight(tmp_path):
        # the first flight stalled; the second did not, and failed: no third flight
        calls.append(tmp_path)
        if len(calls) == 1:
            (tmp_path / "flights" / "f").mkdir(parents=True)
            _log(tmp_path / "flights" / "f", _steady(10.0, 12.0) + _steady(12.0, 13.0, offset=0.5), 12.3)
        raise AssertionError(f"wrong {len(calls)}")

    (tmp_path / "a").mkdir()
    with pytest.warns(UserWarning), pytest.raises(AssertionError, match="wrong 2"):
        again_after_a_stall(flight)(tmp_path=tmp_path / "a")
    assert len(calls) == 2
