"""The link's round trip measured with TIMESYNC on the plant's clock (``python -m hil lockstep``):
the plant answers as PX4 and ArduPilot do, and on a slow link the lag compensation with the
measured round trip tracks closer in time than without it (issue 9's lossy-link line)."""
from __future__ import annotations

import json

import pytest
from pymavlink.dialects.v20 import common as mavlink

from hil.lockstep import main
from hil.plant import ARDUPILOT_TIMESYNC_S, Plant
from hil.scenario import load_scenario

pytestmark = pytest.mark.hil


def _timesyncs(plant: Plant, seconds: float) -> list:
    rx = mavlink.MAVLink(None)
    got = []
    for _ in range(int(round(seconds * plant.physics_hz))):
        plant.step(1)
        for pkt in plant.take_output():
            got += [m for m in rx.parse_buffer(pkt) or () if m.get_type() == "TIMESYNC"]
    return got


@pytest.mark.parametrize("scenario", ["default", "ardupilot"])
def test_the_plant_answers_a_timesync_request_as_its_autopilot_does(scenario):
    plant = Plant(load_scenario(scenario), seed=0)
    gcs = mavlink.MAVLink(None, srcSystem=1, srcComponent=195)
    try:
        plant.step(1234)
        t_req = plant.t_s
        # GIVEN a request of the companion's (tc1 0, ts1 its clock) and an answer to someone
        # else's (tc1 set: an autopilot does not answer an answer)
        plant.feed(gcs.timesync_encode(0, 123456789195).pack(gcs))
        plant.feed(gcs.timesync_encode(5, 42).pack(gcs))
        got = _timesyncs(plant, 0.05)
    finally:
        plant.close()
    # THEN one answer: ts1 echoed, tc1 the autopilot's clock in ns at microsecond resolution
    answers = [m for m in got if m.tc1 != 0]
    assert [m.ts1 for m in answers] == [123456789195]
    assert answers[0].tc1 % 1000 == 0 and answers[0].tc1 == pytest.approx(t_req * 1e9, abs=2e6)


@pytest.mark.parametrize("scenario,own", [("default", False), ("ardupilot", True)])
def test_only_the_ardupilot_personality_sends_timesync_requests_of_its_own(scenario, own):
    plant = Plant(load_scenario(scenario), seed=0)
    try:
        got = _timesyncs(plant, 2.5 * ARDUPILOT_TIMESYNC_S)
    finally:
        plant.close()
    requests = [m for m in got if m.tc1 == 0]
    if not own:
        assert requests == []
        return
    # ArduPilot: one every 10 s, ts1 its clock in ns plus its system id
    assert len(requests) == 2 and all(m.ts1 % 1000 == plant.system_id for m in requests)
    assert (requests[1].ts1 - requests[0].ts1) / 1e9 == pytest.approx(ARDUPILOT_TIMESYNC_S, abs=0.01)


def _run(capsys, *argv):
    rc = main(["--json", "--scenario", "lossy", "--trajectory", "spiral", "--seed", "0",
               "--duration", "12", *argv])
    out = capsys.readouterr().out.strip().splitlines()
    assert rc == 0, out[-3:]
    (run,) = json.loads(out[-1])["runs"]
    return run


def test_on_a_slow_link_the_measured_round_trip_puts_the_vehicle_on_time(capsys):
    # GIVEN issue 9's lossy link: 50 ms each way and a fifth of the packets lost, the telemetry
    # 5 ms more (--latency-ms); the lag compensation with and without the measured round trip
    measured = _run(capsys, "--link-rtt", "measured")
    without = _run(capsys, "--link-rtt", "off")
    # THEN TIMESYNC measured the round trip (50 + 50 + 5 ms, the plant's 1 ms steps), through the
    # loss (some pairs lost, an estimate at every step of the trajectory)
    for run in (measured, without):
        assert run["flew"]
        assert run["link_rtt_s"] == pytest.approx(0.105, abs=0.004)
        ts = run["timesync"]
        assert 0 < ts["answers"] < ts["requests"] and ts["steps_without"] == 0
    assert measured["link_rtt_measured"] and not without["link_rtt_measured"]
    # and with it the vehicle is on time: the error at the estimate's own time (and against the
    # autopilot's estimate at the step's instant) is well below the one without it
    assert measured["estimate_aligned"]["iae_total_m_s"] < 0.7 * without["estimate_aligned"]["iae_total_m_s"]
    assert measured["estimate_now"]["iae_total_m_s"] < 0.7 * without["estimate_now"]["iae_total_m_s"]
