"""Hostile telemetry thrown at the flight service's decoding and control step (hypothesis).

The service is built as ``companion fly`` builds it (configs/companion.yaml, the shipped
controller, both inner-loop forms) and put in the middle of tracking; each example then feeds it
a stream of good telemetry with hostile messages mixed in (NaN, inf, huge, denormal values in
every field it decodes, zero / denormal / huge / non-unit quaternions, timestamps going back, a
non-number where a number belongs) through its own stream handlers (``_pump``), and runs its
control step on a virtual clock (``now_s`` passed in, no real seconds). Every example checks:

- no handler and no step raises (a malformed message is dropped, the loop never dies);
- every setpoint sent is finite and inside the hard gate (unit quaternion, tilt <= tilt_max,
  thrust within [thrust_min, thrust_max], rates within rate_max);
- the right failsafe is raised, from what the decoded snapshot held at each step: a non-finite
  value or an attitude that is no rotation -> ``non_finite``; a finite position outside the
  geofence -> ``geofence``; a finite but absurd value (|x| > 1e3) may also poison the controller
  (``non_finite``); a good snapshot throughout -> no failsafe;
- hostile HEARTBEATs: a message that does not decode is dropped; one that decodes to a mode the
  service did not set (or a disarm) is the pilot's: ``left_offboard``, and nothing more is sent.
"""
import argparse
import asyncio
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, Phase as HPhase, given, settings
from hypothesis import strategies as st

from companion.core import quaternion as quat
from companion.service import cli_fly
from companion.service.failsafe import check_geofence
from companion.service.hover_thrust import HoverThrustEstimator
from companion.service.machine import Event, State
from companion.service.modes import decode_heartbeat
from companion.service.service import FlightService, Phase

# bounded and derandomized (the same examples on every run); no shrinking, so that a failure is
# reported at once with the example that failed
FUZZ = settings(max_examples=60, derandomize=True, deadline=None, database=None,
                phases=[HPhase.explicit, HPhase.generate],
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
STEP_S = 0.01
OFFBOARD_HB = {"type": 2, "autopilot": 12, "base_mode": 1 | 128, "custom_mode": 6 << 16,
               "system_status": 4}

_prepared = {}


def prepared(inner_loop: str):
    """``companion fly``'s own construction (settings, limits, controller), once per form."""
    if inner_loop not in _prepared:
        args = argparse.Namespace(trajectory="hover", connect=None, config=None, controller=None,
                                  vehicle=None, log_dir=None, duration=None, inner_loop=inner_loop,
                                  rate_hz=None, scenario=None, setpoints="attitude", json=True,
                                  command="fly")
        _prepared[inner_loop] = cli_fly.prepare(args)
    return _prepared[inner_loop]


class QueueLink:
    """Hands the service what the test queues, per stream, and records every setpoint sent."""

    autopilot = "px4"

    def __init__(self):
        self.queued = {}
        self.sent = []

    async def stream(self, name):
        items, self.queued[name] = self.queued.get(name, []), []
        for item in items:
            yield item

    def send_attitude_target(self, fields):
        self.sent.append(fields)

    def send_position_target(self, fields):
        self.sent.append(fields)


class EventSink:
    """A flight log that keeps the events (the CSV rows are thrown away)."""

    def __init__(self):
        self.kinds = []
        outer = self

        class Events:
            def write(self, kind, **fields):
                outer.kinds.append(kind)

        class Csv:
            def write_row(self, row):
                pass

        self.events, self.csv, self.dir = Events(), Csv(), None


def tracking_service(inner_loop: str):
    """A FlightService half-way into tracking ``hover`` at 2.5 m, with good telemetry so far.

    Brought there the way ``_sequence`` brings it, through the service's own state: the hover
    estimate and home are set, the vehicle is claimed (armed) and settled in its take-off modes,
    the stream starts, OFFBOARD is asked for and an OFFBOARD heartbeat confirms it (through the
    service's heartbeat handler), then the transition begins and ends: the machine is in
    TRACKING, tracking from grid step 0."""
    pr = prepared(inner_loop)
    link, log = QueueLink(), EventSink()
    svc = FlightService(pr.cfg, link, pr.setup.trajectory, pr.loop_ctl, pr.setup.vehicle.mass_kg,
                        pr.setup.vehicle.g, attitude_loop=pr.att_loop, log=log,
                        term_names=pr.term_names)
    svc.hover = HoverThrustEstimator(pr.setup.vehicle.hover_thrust_norm, g=pr.setup.vehicle.g)
    svc.refs.home = np.zeros(3)
    svc.owner.claim(None)                              # the arm request
    svc.owner.settle(svc.owner.takeoff_modes())        # in the air, in the take-off's mode
    svc.control.reset()                                # fresh controller memories
    svc.machine.fire(Event.START_STREAM)
    svc.machine.fire(Event.ASK_OFFBOARD)
    svc.owner.asked("OFFBOARD")                        # DO_SET_MODE OFFBOARD goes out
    svc._on_heartbeat(100.0 - STEP_S, dict(OFFBOARD_HB))  # shown: OFFBOARD_SEEN, ours from now on
    svc.machine.fire(Event.BEGIN_TRANSITION)
    svc.machine.fire(Event.REACHED_START)              # tracking starts at grid step 0
    assert svc.machine.state is State.TRACKING and svc.owner.our_modes == {"OFFBOARD"}
    assert svc._traj_time() == 0.0 and svc.verdict is None
    return svc, link, log


# ---------------------------------------------------------------------------------- strategies
SPECIAL = [math.nan, math.inf, -math.inf, 1e308, -1e308, 1.7976931348623157e308, 5e-324, -5e-324,
           1e-310, 0.0, -0.0, 1e19, -1e19, 4e9]
hostile = st.one_of(st.sampled_from(SPECIAL), st.floats(allow_nan=True, allow_infinity=True))
some_value = st.one_of(hostile, st.floats(-3.0, 3.0))
quaternion = st.one_of(
    st.just([0.0, 0.0, 0.0, 0.0]),
    st.tuples(st.sampled_from([5e-324, 1e-310, 1e-200, 1e200, 1e308, 0.3, 1.7, -1.0]),
              st.floats(-1.0, 1.0), st.floats(-1.0, 1.0), st.floats(-1.0, 1.0))
    .map(lambda t: [t[0] * x for x in quat.qnormalize([1.0 + abs(t[1]), t[1], t[2], t[3]])]),
    st.lists(some_value, min_size=4, max_size=4))
boot_ms = st.one_of(st.integers(-2**40, 2**40), st.sampled_from([math.nan, math.inf, 1e308, "x"]))


@st.composite
def position_msg(draw):
    f = {k: draw(some_value) for k in ("x", "y", "z", "vx", "vy", "vz")}
    f["time_boot_ms"] = draw(boot_ms)
    for k in draw(st.lists(st.sampled_from(list(f)), max_size=2, unique=True)):
        del f[k]                          # a field missing
    return "LOCAL_POSITION_NED", f


@st.composite
def attitude_msg(draw):
    q = draw(quaternion)
    f = {"q1": q[0], "q2": q[1], "q3": q[2], "q4": q[3], "time_boot_ms": draw(boot_ms)}
    f.update({k: draw(some_value) for k in ("rollspeed", "pitchspeed", "yawspeed")})
    return "ATTITUDE_QUATERNION", f


other_msg = st.one_of(
    st.builds(lambda s: ("EXTENDED_SYS_STATE", {"landed_state": s}),
              st.one_of(st.integers(-10, 300), hostile)),
    st.builds(lambda t, s: ("STATUSTEXT", {"text": t, "severity": s}), st.text(max_size=60),
              st.one_of(st.integers(-5, 300), hostile)))

# (step index, message, how far back its arrival is stamped, s; within the staleness limits)
injection = st.tuples(st.integers(0, 39), st.one_of(position_msg(), attitude_msg(), other_msg),
                      st.floats(0.0, 0.05))


# ---------------------------------------------------------------------------------- the checks
def good_telemetry(k: int, boot0: int = 10_000) -> list:
    ms = boot0 + 10 * k
    return [("LOCAL_POSITION_NED", {"time_boot_ms": ms, "x": 0.0, "y": 0.0, "z": -2.5, "vx": 0.0,
                                    "vy": 0.0, "vz": 0.0}),
            ("ATTITUDE_QUATERNION", {"time_boot_ms": ms, "q1": 1.0, "q2": 0.0, "q3": 0.0,
                                     "q4": 0.0, "rollspeed": 0.0, "pitchspeed": 0.0,
                                     "yawspeed": 0.0}),
            ("HEARTBEAT", dict(OFFBOARD_HB))]


def assert_in_gate(fields: dict, limits, inner_loop: str) -> None:
    vals = [*fields["q"], fields["thrust"], fields["body_roll_rate"], fields["body_pitch_rate"],
            fields["body_yaw_rate"]]
    assert all(isinstance(v, float) and math.isfinite(v) for v in vals), fields
    assert limits.thrust_min_norm <= fields["thrust"] <= limits.thrust_max_norm, fields
    q = np.array(fields["q"])
    assert abs(np.linalg.norm(q) - 1.0) < 1e-9, fields
    if inner_loop == "autopilot":
        tilt = math.acos(min(1.0, quat.to_rotation_matrix(q)[2, 2]))
        assert tilt <= limits.tilt_max_rad + 1e-9, fields
    else:
        rates = np.array(vals[5:])
        assert np.all(np.abs(rates) <= limits.rate_max_rad_s + 1e-12), fields


def snapshot_verdict(svc) -> tuple[str | None, bool]:
    """(the failsafe the snapshot calls for, whether it holds a finite but absurd value), in the
    service's order: a finite position outside the fence first (checked before the step), then
    anything non-finite, or an attitude that is no rotation (zero, denormal, huge)."""
    s = svc.snap
    vals = np.concatenate([s.p, s.v, s.q, s.omega])
    if np.all(np.isfinite(s.p)) and check_geofence(s.p, svc.home, svc.cfg.failsafe) is not None:
        return "geofence", False
    if not np.all(np.isfinite(vals)):
        return "non_finite", False
    if not 0.5 < math.hypot(*s.q) < 2.0:
        return "non_finite", False          # no rotation: cannot be normalised safely
    return None, bool(np.any(np.abs(vals) > 1e3))


def fly_steps(svc, link, injections, n_steps=60):
    """Good telemetry every step with the hostile messages mixed in; returns the failsafe each
    step's snapshot called for (and whether a value was absurd) up to the first one."""
    tm = svc.telemetry                    # the handlers ``_connect`` gives the stream tasks
    handlers = {"LOCAL_POSITION_NED": tm.on_position, "ATTITUDE_QUATERNION": tm.on_attitude,
                "HEARTBEAT": svc._on_heartbeat, "EXTENDED_SYS_STATE": tm.on_extended_state,
                "STATUSTEXT": svc._on_statustext}
    by_step = {}
    for k, msg, back_s in injections:
        by_step.setdefault(k, []).append((msg, back_s))
    expected, absurd = None, False

    async def run():
        nonlocal expected, absurd
        for k in range(n_steps):
            now = 100.0 + k * STEP_S
            msgs = [(m, 0.0) for m in good_telemetry(k)] + by_step.get(k, [])
            for (name, fields), back_s in msgs:
                link.queued[name] = [(now - back_s, fields)]
                await svc._pump(name, handlers[name])
            if expected is None and svc.verdict is None:
                expected, a = snapshot_verdict(svc)
                absurd = absurd or a
            svc._step(now, 0.0)           # one tick, on grid step k (as ``_control_loop`` does)
            svc._grid_k += 1

    asyncio.run(run())
    return expected, absurd


@pytest.mark.parametrize("inner_loop", ["autopilot", "companion"])
@FUZZ
@given(injections=st.lists(injection, min_size=1, max_size=6))
def test_hostile_telemetry_never_gets_a_bad_setpoint_out_and_raises_the_right_failsafe(
        inner_loop, injections):
    # GIVEN the service tracking with good telemetry, WHEN hostile messages come in among it
    svc, link, log = tracking_service(inner_loop)
    expected, absurd = fly_steps(svc, link, injections)
    # THEN nothing raised (fly_steps would have), every setpoint sent was finite and in the gate
    assert link.sent
    for f in link.sent:
        assert_in_gate(f, svc.cfg.limits, inner_loop)
    # and the failsafe is the one the decoded snapshot called for
    got = svc.failsafes[0]["failsafe"] if svc.failsafes else None
    if expected is None and absurd:
        assert got in (None, "non_finite"), svc.failsafes
    else:
        assert got == expected, (svc.failsafes, injections)
    assert "exception" not in log.kinds or got is not None


@FUZZ
@given(fields=st.fixed_dictionaries({
    "autopilot": st.one_of(st.integers(-5, 300), hostile),
    "base_mode": st.one_of(st.integers(-5, 2**16), hostile, st.just(1 | 128)),
    "custom_mode": st.one_of(st.integers(-2**33, 2**33), hostile, st.just(6 << 16))}),
    at=st.integers(0, 30))
def test_a_hostile_heartbeat_is_dropped_or_read_as_the_pilot_and_never_kills_the_loop(fields, at):
    # GIVEN the service tracking, WHEN one HEARTBEAT with random fields comes in
    svc, link, log = tracking_service("autopilot")
    fly_steps(svc, link, [(at, ("HEARTBEAT", fields), 0.0)], n_steps=at + 10)
    try:
        mode = decode_heartbeat(fields["autopilot"], fields["base_mode"], fields["custom_mode"])
    except Exception:
        mode = None                        # it cannot be decoded: dropped, as if never sent
    ours = mode is None or (mode.armed and mode.mode == "OFFBOARD")
    got = [f["failsafe"] for f in svc.failsafes]
    if ours:
        # THEN nothing changes: the flight goes on
        assert got == [] and svc.phase == Phase.TRACKING
        assert len(link.sent) == at + 10
    else:
        # THEN it is the pilot's vehicle: left_offboard, and nothing is sent after it
        assert got == ["left_offboard"] and svc.phase == Phase.STOPPED
        assert len(link.sent) == at
