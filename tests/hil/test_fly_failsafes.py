"""Each failsafe of the flight service flown against the plant (real MAVSDK 4, loopback UDP).

Faults the plant can make (RC takeover, link silence, heartbeat stop) come from its scenario;
faults it cannot make (a non-finite value inside the controller, an exception in the loop) are
injected by wrapping the position loop of an otherwise real flight. What the vehicle received is
read from the plant's ground-truth CSV (every setpoint, every mode change, in plant time).
"""
import math
import time

import numpy as np
import pytest

from companion.service import cli_fly
from companion.service.service import EXIT_FAILSAFE, EXIT_LINK_LOST, EXIT_PILOT
from tests.hil.test_fly_support import (events, finite, fly_args, fly_in_process, settings_file,
                                        truth_modes, truth_rows, truth_setpoints)

pytestmark = [pytest.mark.hil, pytest.mark.timeout(120)]

# A hover long enough that a fault timed from the plant's boot lands inside the offboard part of
# the flight on a slow machine too; every failsafe ends the flight early.
HOVER = dict(trajectory="hover")


def prepared(tmp_path, plant, overrides=None, shipped_staleness=False, **kw):
    s = settings_file(tmp_path, overrides, shipped_staleness=shipped_staleness)
    args = fly_args(s, connect=plant.address, **{**HOVER, **kw})
    return cli_fly.prepare(args)


def offboard_interval(modes):
    """(start, end) plant time of the first OFFBOARD spell."""
    start = next(t for t, m in modes if m == "Offboard")
    end = next((t for t, m in modes if t > start and m != "Offboard"), math.inf)
    return start, end


def test_an_rc_takeover_stops_the_stream_at_once_and_the_service_exits_non_zero(plant_factory, tmp_path):
    # GIVEN a pilot who switches the vehicle to HOLD 3 s after it entered OFFBOARD
    plant = plant_factory(overrides={"rc_takeover": {"at_s": 3.0, "reference": "offboard",
                                                     "mode": "hold"}})
    pr = prepared(tmp_path, plant)
    # WHEN the service flies
    result, log_dir, svc = fly_in_process(pr)
    plant.stop()
    # THEN it exits non-zero with the failsafe logged, never fighting the pilot
    assert result.exit_code == EXIT_PILOT, result.reason
    assert [f["failsafe"] for f in result.failsafes] == ["left_offboard"]
    modes = truth_modes(plant.truth_csv)
    t_on, t_off = offboard_interval(modes)
    assert t_off < math.inf
    # no OFFBOARD again after the takeover
    assert not [t for t, m in modes if t > t_off and m == "Offboard"]
    # setpoints stopped within one heartbeat period (1 s) plus a margin after the switch
    sps = [t for t, _ in truth_setpoints(plant.truth_csv)]
    assert max(sps) < t_off + 1.3
    # and no mode command was sent after the takeover
    ev = [e for e in events(log_dir) if e["event"] == "command" and e.get("command") == "DO_SET_MODE"]
    assert [e["mode"] for e in ev] == ["OFFBOARD"]


def test_stale_telemetry_levels_at_hover_thrust_then_asks_for_hold(plant_factory, tmp_path):
    # GIVEN a link that goes silent for 0.8 s (longer than the 0.3 s telemetry limit, shorter than
    # the 3 s heartbeat limit) in the middle of the flight
    plant = plant_factory(overrides={"link": {"silence_at_s": 13.0, "silence_duration_s": 0.8}})
    pr = prepared(tmp_path, plant, shipped_staleness=True)      # the failsafe under test, as shipped
    # WHEN the service flies
    result, log_dir, svc = fly_in_process(pr)
    plant.stop()
    # THEN the stale-telemetry failsafe fired and the vehicle ended in HOLD (not in OFFBOARD)
    assert result.exit_code == EXIT_FAILSAFE, result.reason
    assert result.failsafes[0]["failsafe"] == "stale_telemetry"
    modes = truth_modes(plant.truth_csv)
    t_on, t_off = offboard_interval(modes)
    assert modes[-1][1] == "Hold" and t_off < math.inf
    # the last setpoints before HOLD were level at the hover estimate
    last = [f for t, f in truth_setpoints(plant.truth_csv) if t_off - 0.3 < t <= t_off]
    assert last
    for f in last:
        w, x, y, z = f["q"]
        assert abs(x) < 1e-6 and abs(y) < 1e-6          # level: no roll, no pitch
        assert f["thrust"] == pytest.approx(result.hover_thrust_norm, abs=0.02)
    # and the plant kept the vehicle in the air
    assert all(f["thrust"] > 0.2 for _, f in truth_setpoints(plant.truth_csv))


def test_heartbeat_loss_stops_the_stream_so_px4s_offboard_loss_failsafe_takes_over(plant_factory, tmp_path):
    # GIVEN an autopilot whose heartbeat stops for good (telemetry goes on)
    plant = plant_factory(overrides={"link": {"heartbeat_stop_at_s": 13.0}})
    pr = prepared(tmp_path, plant, {"failsafe": {"heartbeat_exit_s": 2.0}})
    # WHEN the service flies
    t0 = time.monotonic()
    result, log_dir, svc = fly_in_process(pr)
    # THEN it exits with the link-lost status, having sent no mode command after the loss
    assert result.exit_code == EXIT_LINK_LOST, result.reason
    assert result.failsafes[0]["failsafe"] == "heartbeat_lost"
    time.sleep(1.5)                 # let the plant's COM_OF_LOSS_T (1 s) run out
    plant.stop()
    modes = truth_modes(plant.truth_csv)
    sps = [t for t, _ in truth_setpoints(plant.truth_csv)]
    t_on, t_off = offboard_interval(modes)
    # setpoints stopped 3 s after the last heartbeat (they come at 1 Hz, the last one up to 1 s
    # before 13 s); PX4 left OFFBOARD by itself afterwards
    assert 13.0 + 1.5 < max(sps) < 13.0 + 4.0
    assert max(sps) < t_off <= max(sps) + 1.6


def test_a_geofence_breach_asks_for_hold(plant_factory, tmp_path):
    # GIVEN a 3 m geofence and a spiral of radius 5 m
    plant = plant_factory()
    pr = prepared(tmp_path, plant, {"failsafe": {"geofence_radius_m": 3.0}}, trajectory="spiral")
    # WHEN the service flies towards the spiral's start
    result, log_dir, svc = fly_in_process(pr)
    plant.stop()
    # THEN it leaves the vehicle in HOLD near the fence
    assert result.exit_code == EXIT_FAILSAFE, result.reason
    assert result.failsafes[0]["failsafe"] == "geofence"
    modes = truth_modes(plant.truth_csv)
    assert modes[-1][1] == "Hold"


class _Corrupting:
    """Wraps a PositionLoop: from its ``at``-th update on, q_d holds a NaN (or it raises)."""

    def __init__(self, inner, at, mode):
        self.inner, self.at, self.mode, self.n = inner, at, mode, 0

    def reset(self):
        self.inner.reset()

    def set_thrust_limits(self, thrust_min_n, thrust_max_n):
        self.inner.set_thrust_limits(thrust_min_n, thrust_max_n)

    @property
    def thrust_min_n(self):           # (the step sets new limits only when they change)
        return self.inner.thrust_min_n

    @property
    def thrust_max_n(self):
        return self.inner.thrust_max_n

    def update(self, *a, **kw):
        self.n += 1
        cmd = self.inner.update(*a, **kw)
        if self.n >= self.at:
            if self.mode == "raise":
                raise RuntimeError("injected bug in the position loop")
            cmd.q_d = np.array([math.nan, 0.0, 0.0, 0.0])
        return cmd


@pytest.mark.parametrize("mode,failsafe,code", [("nan", "non_finite", EXIT_FAILSAFE),
                                                 ("raise", "loop_exception", 1)])
def test_a_non_finite_value_or_an_exception_in_the_loop_sends_nothing_bad_and_asks_for_hold(
        plant_factory, tmp_path, mode, failsafe, code):
    # GIVEN a position loop that goes bad 4 s into the offboard stream (400 steps at 100 Hz)
    plant = plant_factory()
    pr = prepared(tmp_path, plant)
    pr.loop_ctl = _Corrupting(pr.loop_ctl, at=400, mode=mode)
    # WHEN the service flies
    result, log_dir, svc = fly_in_process(pr)
    plant.stop()
    # THEN the failsafe is named, nothing non-finite reached the vehicle, and it holds
    assert result.exit_code == code, result.reason
    assert result.failsafes[0]["failsafe"] == failsafe
    sps = truth_setpoints(plant.truth_csv)
    assert sps and all(finite(f) for _, f in sps)
    assert truth_modes(plant.truth_csv)[-1][1] == "Hold"


def test_a_pilot_takeover_after_take_off_and_before_offboard_gets_no_offboard_and_exit_4(
        plant_factory, tmp_path):
    # GIVEN a pilot who switches to POSCTL shortly after the take-off, while the service is still
    # streaming before it asks for OFFBOARD (a long pre-stream keeps that window wide)
    plant = plant_factory(overrides={"rc_takeover": {"at_s": 9.0, "reference": "boot",
                                                     "mode": "position"}})
    pr = prepared(tmp_path, plant, overrides={"flight": {"prestream_s": 10.0}})
    # WHEN the service flies
    result, log_dir, svc = fly_in_process(pr)
    plant.stop()
    # THEN the takeover came after the arm (else this test's timing is off), the service never
    # asked for OFFBOARD nor sent any other command after it, and it exits 4
    rows = truth_rows(plant.truth_csv)
    t_arm = next(float(r["t_s"]) for r in rows if r["name"] == "arm" and r["detail"].startswith("armed"))
    t_rc = next(float(r["t_s"]) for r in rows if r["name"] == "rc_takeover")
    assert t_arm < t_rc, "the RC takeover fell before the arm: retime at_s"
    assert result.exit_code == EXIT_PILOT, result.reason
    assert "Offboard" not in [m for _, m in truth_modes(plant.truth_csv)]
    ev = events(log_dir)
    assert not [e for e in ev if e["event"] == "command" and e.get("command") in
                ("DO_SET_MODE", "HOLD", "LAND", "disarm")]
    assert max((t for t, _ in truth_setpoints(plant.truth_csv)), default=-1.0) < t_rc + 1.3
