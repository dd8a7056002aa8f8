"""The flight service against a fake link: its sequence, its loop grid and each failsafe's action.

The fake stands in for MAVSDK + autopilot only to make these behaviours quick and exact to observe
(what was sent, and when); the same failsafes are flown against the real plant over MAVSDK in
tests/hil/test_fly_failsafes.py. Each flight runs on virtual time (companion.service.clock's
VirtualTimeLoop): the service's clock and the fake's stamps jump from timer to timer, so a flight
takes as long as its computation, and every time below is exact (the same run, bit for bit).
"""
import asyncio
import functools
import math
from dataclasses import dataclass

import numpy as np
import pytest

from companion.core import controllers
from companion.core.errors import NonFiniteError
from companion.core import quaternion as quat
from companion.core.position_loop import PositionLoop
from companion.service import setpoint as sp
from companion.service.clock import run_virtual
from companion.service.failsafe import FailsafeConfig
from companion.service.link import LinkError
from companion.service.machine import State
from companion.service.modes import PX4_MAIN_AUTO
from companion.service.service import (EXIT_FAILSAFE, EXIT_LINK_LOST, EXIT_OK, EXIT_PILOT,
                                       EXIT_REFUSED, FlightService, Phase, ServiceSettings)
from companion.service.step import ControlStep, Reference
from companion.service.telemetry import Snapshot
from tests.grid import assert_phase_covers_grid

OFFBOARD = 0x60000
POSCTL = 0x30000
HOLD = (PX4_MAIN_AUTO << 16) | (3 << 24)
LAND = (PX4_MAIN_AUTO << 16) | (6 << 24)


def now():
    """The flight's clock (the running loop's virtual time), as the service and the fake read it."""
    return asyncio.get_running_loop().time()


def on_virtual_time(test):
    """Run an async test (its flight) on a fresh VirtualTimeLoop."""
    @functools.wraps(test)
    def run(*args, **kwargs):
        return run_virtual(test(*args, **kwargs))
    return run


@dataclass(frozen=True)
class Point:
    p: np.ndarray
    v: np.ndarray
    a: np.ndarray
    yaw: float
    yaw_rate: float


class LineTrajectory:
    """1 m/s north from (0, 0, -2.5), for ``duration_s``."""

    def __init__(self, duration_s=1.0):
        self.duration_s = duration_s

    def sample(self, t):
        return Point(np.array([t, 0.0, -2.5]), np.array([1.0, 0.0, 0.0]), np.zeros(3), 0.0, 0.0)


class FakeLink:
    """A PX4 as the service sees it through the link: streams, modes, commands; a still vehicle."""

    autopilot = "px4"

    def __init__(self):
        self.subs = {}
        self.sent = []              # (clock time, fields)
        self.commands = []          # (clock time, command, params)
        self.custom_mode = POSCTL
        self.armed = False
        self.p = np.zeros(3)
        self.q = np.array([1.0, 0.0, 0.0, 0.0])
        self.position_on = True
        self.heartbeat_on = True
        self.tasks = []
        self.closed = False
        self.on_setpoint = None

    async def connect(self, url, timeout_s):
        self.tasks.append(asyncio.create_task(self._feed()))

    def publish(self, name, fields):
        for q in self.subs.get(name, []):
            q.put_nowait((now(), dict(fields)))

    def heartbeat(self):
        self.publish("HEARTBEAT", {"type": 2, "autopilot": 12, "custom_mode": self.custom_mode,
                                   "base_mode": 1 | (128 if self.armed else 0), "system_status": 4})

    async def _feed(self):
        k = 0
        while not self.closed:
            if self.position_on:
                self.publish("LOCAL_POSITION_NED", {"time_boot_ms": 20 * k, "x": self.p[0], "y": self.p[1],
                                                    "z": self.p[2], "vx": 0.0, "vy": 0.0, "vz": 0.0})
                w, x, y, z = self.q
                self.publish("ATTITUDE_QUATERNION", {"time_boot_ms": 20 * k, "q1": w, "q2": x, "q3": y,
                                                     "q4": z, "rollspeed": 0.0, "pitchspeed": 0.0,
                                                     "yawspeed": 0.0})
            if self.heartbeat_on and k % 10 == 0:
                self.heartbeat()
            k += 1
            await asyncio.sleep(0.02)

    async def stream(self, name):
        q = asyncio.Queue()
        self.subs.setdefault(name, []).append(q)
        try:
            while True:
                yield await q.get()
        finally:
            self.subs[name].remove(q)

    def send_attitude_target(self, fields):
        self.sent.append((now(), fields))
        if self.on_setpoint:
            self.on_setpoint(self, fields)

    async def command_long(self, command, params=(), timeout_s=5.0):
        self.commands.append((now(), command, tuple(params)))
        if command == 176:
            main, sub = int(params[1]), int(params[2])
            self.custom_mode = (main << 16) | (sub << 24)
            self.heartbeat()
        return 0

    async def set_message_rate(self, message_id, rate_hz):
        return 0

    async def get_param_float(self, name, timeout_s=5.0):
        if name == "MPC_THR_HOVER":
            return 0.42
        raise LinkError("no such parameter")

    async def get_param_int(self, name, timeout_s=5.0):
        raise LinkError("no such parameter")

    async def arm(self):
        self.armed = True
        self.heartbeat()

    async def takeoff(self, altitude_m):
        self.p = np.array([0.0, 0.0, -altitude_m])
        self.custom_mode = HOLD

    async def land(self):
        self.custom_mode = LAND
        self.p = np.zeros(3)
        self.armed = False
        self.heartbeat()

    async def hold(self):
        self.custom_mode = HOLD
        self.heartbeat()

    async def disarm(self):
        self.armed = False

    def close(self):
        self.closed = True
        for t in self.tasks:
            t.cancel()

    def modes_asked(self):
        return [(int(p[1]), int(p[2])) for _, c, p in self.commands if c == 176]


def settings(**over):
    fs = dict(position_max_age_s=0.15, attitude_max_age_s=0.15, heartbeat_timeout_s=0.6,
              heartbeat_exit_s=0.3, stale_level_s=0.3, geofence_radius_m=20.0,
              geofence_alt_max_m=20.0, geofence_alt_min_m=0.3)
    fs.update(over.pop("failsafe", {}))
    base = dict(connect_url="fake://", connect_timeout_s=1.0, control_rate_hz=100.0,
                position_rate_hz=50.0, attitude_rate_hz=50.0,
                limits=sp.Limits(math.radians(35), 0.08, 0.9), failsafe=FailsafeConfig(**fs),
                takeoff_altitude_m=2.5, takeoff_timeout_s=2.0, prestream_s=0.3,
                offboard_confirm_s=1.0, transition_speed_m_s=5.0, transition_accel_m_s2=5.0,
                land_at_end=True, land_timeout_s=2.0, on_signal="hold", inner_loop="autopilot",
                hover_estimate=True, hover_thrust_norm=None, hover_filter_tau_s=0.1,
                thrust_lag_s=0.04, estimate_timeout_s=2.0, origin="local", transition_min_s=0.3,
                settle_s=0.1)
    base.update(over)
    return ServiceSettings(**base)


class RecordingController:
    """A PID that records every dt_s it was given (the grid check)."""

    def __init__(self, step_s, fail_at=None, error=None):
        self.inner = controllers.build({"type": "pid", "kp": 1.0, "ki": 0.1, "kd": 1.5}, step_s, 3)
        self.step_s = step_s
        self.dts = []
        self.fail_at = fail_at
        self.error = error if error is not None else RuntimeError("a bug in the controller")
        self.output_limits = self.inner.output_limits

    def reset(self):
        self.inner.reset()

    def update(self, e, e_rate, dt_s):
        self.dts.append(dt_s)
        if self.fail_at is not None and len(self.dts) >= self.fail_at:
            raise self.error
        return self.inner.update(e, e_rate, dt_s)

    @property
    def terms(self):
        return self.inner.terms


def make_service(cfg, link, duration_s=1.0, fail_at=None):
    ctl = RecordingController(cfg.step_s, fail_at)
    loop = PositionLoop(ctl, 1.4, 9.81, math.radians(35), 1.0, 30.0)
    svc = FlightService(cfg, link, LineTrajectory(duration_s), loop, 1.4, 9.81, term_names=("p", "i", "d"))
    return svc, ctl


def once_tracking(svc, link, after_s, act):
    """Make ``link`` call ``act(link)`` once, from the first setpoint sent after ``after_s`` of
    tracking; returns a dict that then holds the clock time ``"t"`` just before the act."""
    done = {}

    def hook(lk, fields):
        if "t" not in done and svc.phase == Phase.TRACKING and svc._traj_time() > after_s:
            done["t"] = now()
            act(lk)

    link.on_setpoint = hook
    return done

def record_sends(svc, link):
    """Make ``link`` record (monotonic time, phase, grid step) at every setpoint sent, beside any
    hook it has; returns the list."""
    sends = []
    hook = link.on_setpoint

    def record(lk, fields):
        sends.append((now(), svc.phase, svc._grid_k))
        if hook:
            hook(lk, fields)

    link.on_setpoint = record
    return sends


async def fly(svc, link, timeout_s=15.0):
    try:
        return await asyncio.wait_for(svc.run(install_signals=False), timeout_s)
    finally:
        link.close()


def all_finite(fields):
    vals = [*fields["q"], fields["thrust"], fields["body_roll_rate"], fields["body_pitch_rate"],
            fields["body_yaw_rate"]]
    return all(math.isfinite(v) for v in vals)


@on_virtual_time
async def test_a_normal_flight_streams_before_offboard_tracks_holds_lands_and_exits_zero():
    # GIVEN a vehicle that does what it is asked
    link = FakeLink()
    svc, ctl = make_service(settings(), link)
    sends = record_sends(svc, link)
    # WHEN the service flies a 1 s trajectory
    res = await fly(svc, link)
    # THEN it exits 0 having tracked the whole trajectory on the grid (every step of it sent, or
    # skipped by the loop and counted), and the order was right
    assert res.exit_code == EXIT_OK, res.reason
    k_trk = [k for _, ph, k in sends if ph == Phase.TRACKING]
    k_next = next(k for _, ph, k in sends if ph == Phase.END_HOLD)
    skipped = assert_phase_covers_grid(k_trk, k_next, 100, res.stats["missed_steps"])
    assert res.completed and res.tracked_s == pytest.approx(len(k_trk) * 0.01)
    assert res.tracked_s + 0.01 * skipped >= 1.0 - 1e-9
    assert res.tracked_s == pytest.approx(1.0, abs=1e-9)   # exact on virtual time (nothing skipped)
    t_offboard = next(t for t, c, p in link.commands if c == 176 and int(p[1]) == 6)
    streamed_before = [t for t, _ in link.sent if t < t_offboard]
    assert streamed_before and t_offboard - streamed_before[0] == pytest.approx(0.3, abs=1e-9)
    assert link.modes_asked()[0] == (6, 0)
    # the hover thrust read from MPC_THR_HOVER is the start of the estimate
    assert svc.hover is not None and 0.1 <= svc.hover.h <= 0.9
    # every setpoint was finite and within the hard limits
    assert all(all_finite(f) and 0.08 <= f["thrust"] <= 0.9 for _, f in link.sent)


@on_virtual_time
async def test_the_controller_always_steps_on_its_fixed_grid():
    link = FakeLink()
    svc, ctl = make_service(settings(), link)
    await fly(svc, link)
    assert ctl.dts and set(ctl.dts) == {0.01}


@on_virtual_time
async def test_leaving_offboard_stops_the_stream_at_once_and_never_switches_back():
    # GIVEN a pilot who flips to POSCTL half-way through the trajectory
    link = FakeLink()
    svc, _ = make_service(settings(), link, duration_s=3.0)
    flipped = {}

    def pilot(lk, fields):
        if svc.phase == Phase.TRACKING and "t" not in flipped and svc._traj_time() > 0.5:
            lk.custom_mode = POSCTL
            flipped["t"] = now()
            lk.heartbeat()          # the heartbeat is on its way: the service sees it next

    link.on_setpoint = pilot
    # WHEN the service flies
    res = await fly(svc, link)
    # THEN it exits non-zero, logs the failsafe, sends nothing more and asks for no mode
    assert res.exit_code == EXIT_PILOT
    assert [f["failsafe"] for f in res.failsafes] == ["left_offboard"]
    t_hb = flipped["t"]
    after = [t for t, _ in link.sent if t > t_hb + 0.005]
    assert after == []
    assert all(t < t_hb for t, c, _ in link.commands if c == 176) or \
        [m for m in link.modes_asked()] == [(6, 0)]


@on_virtual_time
async def test_stale_position_levels_the_vehicle_at_hover_thrust_then_asks_for_hold():
    link = FakeLink()
    svc, _ = make_service(settings(), link, duration_s=3.0)
    once_tracking(svc, link, 0.3, lambda lk: setattr(lk, "position_on", False))
    sends = record_sends(svc, link)
    res = await fly(svc, link)
    assert res.exit_code == EXIT_FAILSAFE
    assert res.failsafes[0]["failsafe"] == "stale_telemetry"
    # level setpoints at the hover estimate were sent for stale_level_s, then HOLD was asked: at
    # every grid step from the failsafe to HOLD (but those the loop skipped and counted)
    t_hold = min(t for t, c, p in link.commands if c == 176 and (int(p[1]), int(p[2])) == (4, 3))
    k_level = [k for t, ph, k in sends if ph == Phase.FAILSAFE_LEVEL and t < t_hold]
    assert k_level, "no level setpoints before HOLD"
    assert_phase_covers_grid(k_level, None, k_level[-1] - k_level[0] + 1, res.stats["missed_steps"])
    assert (k_level[-1] - k_level[0] + 1) * 0.01 >= 0.25
    level = [f for t, f in link.sent if t >= t_hold - 0.25]
    for f in level:
        z_b = quat.to_rotation_matrix(np.array(f["q"]))[:, 2]
        assert z_b[2] == pytest.approx(1.0, abs=1e-9)
        assert f["thrust"] == pytest.approx(svc.hover.h, abs=1e-9)
    assert (4, 3) in link.modes_asked()


@on_virtual_time
async def test_a_non_finite_position_is_never_sent_on_and_hold_is_asked_for():
    link = FakeLink()
    svc, _ = make_service(settings(), link, duration_s=3.0)
    once_tracking(svc, link, 0.3, lambda lk: setattr(lk, "p", np.array([math.nan, 0.0, -2.5])))
    res = await fly(svc, link)
    assert res.exit_code == EXIT_FAILSAFE
    assert res.failsafes[0]["failsafe"] == "non_finite"
    assert all(all_finite(f) for _, f in link.sent)
    assert (4, 3) in link.modes_asked()


@on_virtual_time
async def test_an_exception_in_the_control_step_asks_for_hold_and_exits_with_an_error():
    link = FakeLink()
    cfg = settings()
    svc, _ = make_service(cfg, link, duration_s=3.0, fail_at=150)
    res = await fly(svc, link)
    assert res.exit_code == 1
    assert res.failsafes[0]["failsafe"] == "loop_exception"
    assert (4, 3) in link.modes_asked()
    assert all(all_finite(f) for _, f in link.sent)


@on_virtual_time
async def test_a_geofence_breach_asks_for_hold():
    link = FakeLink()
    svc, _ = make_service(settings(), link, duration_s=3.0)
    once_tracking(svc, link, 0.3, lambda lk: setattr(lk, "p", np.array([25.0, 0.0, -2.5])))
    res = await fly(svc, link)
    assert res.exit_code == EXIT_FAILSAFE
    assert res.failsafes[0]["failsafe"] == "geofence"
    assert (4, 3) in link.modes_asked()


@on_virtual_time
async def test_heartbeat_loss_stops_the_stream_sends_no_command_and_exits_after_the_set_time():
    link = FakeLink()
    svc, _ = make_service(settings(), link, duration_s=4.0)
    t_cut = once_tracking(svc, link, 0.2, lambda lk: setattr(lk, "heartbeat_on", False))
    t0 = now()
    res = await fly(svc, link)
    assert res.exit_code == EXIT_LINK_LOST
    assert res.failsafes[0]["failsafe"] == "heartbeat_lost"
    t_lost = t_cut["t"] + 0.6
    assert not [t for t, _ in link.sent if t > t_lost + 0.3]
    assert not [c for t, c, _ in link.commands if t > t_cut["t"]]


@on_virtual_time
async def test_a_stop_request_mid_flight_asks_for_hold_and_exits_zero_quickly():
    link = FakeLink()
    svc, _ = make_service(settings(), link, duration_s=5.0)
    asked = once_tracking(svc, link, 0.3, lambda lk: svc.request_stop("SIGTERM"))
    res = await fly(svc, link)
    t_end = now()
    assert res.exit_code == EXIT_OK and "SIGTERM" in res.reason
    assert (4, 3) in link.modes_asked()
    assert t_end - asked["t"] < 2.0


@on_virtual_time
async def test_a_vehicle_armed_before_the_service_started_is_not_taken_over():
    # GIVEN a vehicle already armed and flying (e.g. the service was restarted by its watchdog)
    link = FakeLink()
    link.armed = True
    link.custom_mode = HOLD
    svc, _ = make_service(settings(), link)
    # WHEN the service starts
    res = await fly(svc, link)
    # THEN it refuses, sends no setpoint and no command
    assert res.exit_code == EXIT_REFUSED and "already armed" in res.reason
    assert link.sent == [] and [c for _, c, _ in link.commands if c == 176] == []


class LateHeartbeatLink(FakeLink):
    """A link that hands a subscriber only the heartbeats sent after it subscribed (as MavsdkLink
    did before it held one): the vehicle's 1 Hz heartbeat went out at connect, before the
    service's subscription, and the next comes a second later; the position is there at once."""

    def __init__(self):
        super().__init__()
        self.heartbeat_on = False
        self.arms = []

    async def connect(self, url, timeout_s):
        await super().connect(url, timeout_s)
        self.heartbeat()                     # no subscriber yet: lost
        self.tasks.append(asyncio.create_task(self._beat()))

    async def _beat(self):
        while not self.closed:
            await asyncio.sleep(1.0)
            self.heartbeat()

    async def arm(self):
        self.arms.append(now())
        await super().arm()


@on_virtual_time
async def test_the_service_does_not_arm_before_it_has_seen_a_heartbeat():
    # GIVEN a vehicle the pilot is flying (armed, POSCTL) whose first heartbeat after connect went
    # out before the service subscribed, and a position estimate from the start
    link = LateHeartbeatLink()
    link.armed = True
    svc, _ = make_service(settings(), link)
    # WHEN the service starts
    res = await fly(svc, link)
    # THEN it waits for the vehicle's mode before arming: it sees the vehicle armed and refuses,
    # never arming it, sending no setpoint and no mode command
    assert res.exit_code == EXIT_REFUSED and "already armed" in res.reason
    assert link.arms == [] and link.sent == [] and link.modes_asked() == []


# ---------------------------------------------------------------------- the service never fights the pilot
TAKEOFF = (PX4_MAIN_AUTO << 16) | (2 << 24)
MAV_CMD_DO_SET_MODE = 176


class RecordingLink(FakeLink):
    """The fake PX4, recording every action (arm, take-off, HOLD, LAND, disarm) with its time."""

    def __init__(self):
        super().__init__()
        self.actions = []
        self.landed_state = 1

    def extended_state(self):
        self.publish("EXTENDED_SYS_STATE", {"vtol_state": 0, "landed_state": self.landed_state})

    async def arm(self):
        self.actions.append((now(), "arm"))
        await super().arm()

    async def takeoff(self, altitude_m):
        self.actions.append((now(), "takeoff"))
        self.landed_state = 2
        await super().takeoff(altitude_m)

    async def hold(self):
        self.actions.append((now(), "hold"))
        await super().hold()

    async def land(self):
        self.actions.append((now(), "land"))
        await super().land()

    async def disarm(self):
        self.actions.append((now(), "disarm"))
        await super().disarm()

    def pilot(self, custom_mode):
        """The pilot flips the mode switch; the heartbeat shows it."""
        self.custom_mode = custom_mode
        self.heartbeat()
        return now()

    def commands_176(self):
        return [p for _, c, p in self.commands if c == MAV_CMD_DO_SET_MODE]

    def after(self, t):
        """Mode commands and actions after ``t`` (arm/take-off excluded)."""
        cmds = [(c, p) for tc, c, p in self.commands if tc > t and c == MAV_CMD_DO_SET_MODE]
        acts = [a for ta, a in self.actions if ta > t]
        return cmds, acts


@on_virtual_time
async def test_a_pilot_takeover_before_offboard_gets_no_offboard_request_and_exit_4():
    # GIVEN a pilot who flips to POSCTL as soon as the service streams its first setpoint after
    # the take-off (before it asks for OFFBOARD)
    link = RecordingLink()
    svc, _ = make_service(settings(prestream_s=0.5), link)
    flipped = {}

    def pilot(lk, fields):
        if "t" not in flipped:
            flipped["t"] = lk.pilot(POSCTL)

    link.on_setpoint = pilot
    # WHEN the service flies
    res = await fly(svc, link)
    # THEN it never asks for OFFBOARD, sends no command at all after the takeover, stops
    # streaming, and exits 4
    assert res.exit_code == EXIT_PILOT, res.reason
    assert (6, 0) not in link.modes_asked()
    assert link.after(flipped["t"]) == ([], [])
    assert not [t for t, _ in link.sent if t > flipped["t"] + 0.005]
    assert not res.completed


@on_virtual_time
async def test_a_pilot_takeover_during_the_take_off_gets_no_hold_and_exit_4():
    # GIVEN a take-off that never reaches its altitude because the pilot takes over in the climb
    link = RecordingLink()
    svc, _ = make_service(settings(takeoff_timeout_s=1.0), link)
    flipped = {}

    async def climb_then_pilot(altitude_m):
        link.actions.append((now(), "takeoff"))
        link.custom_mode = TAKEOFF
        link.heartbeat()
        await asyncio.sleep(0.3)
        flipped["t"] = link.pilot(POSCTL)

    link.takeoff = climb_then_pilot
    # WHEN the service flies (and its take-off wait would time out)
    res = await fly(svc, link)
    # THEN the service sends no HOLD or any other command after the takeover, and exits 4
    assert res.exit_code == EXIT_PILOT, res.reason
    assert link.after(flipped["t"]) == ([], [])
    assert link.sent == []


@on_virtual_time
async def test_a_takeover_after_the_trajectory_gets_no_land_and_no_disarm_and_exit_4():
    # GIVEN a pilot who flips to POSCTL while the service holds the trajectory's end point,
    # and a HOLD the vehicle ignores (the pilot's switch wins)
    link = RecordingLink()
    svc, _ = make_service(settings(), link)
    flipped = {}

    def pilot(lk, fields):
        if svc.phase == Phase.END_HOLD and "t" not in flipped:
            flipped["t"] = lk.pilot(POSCTL)

    async def hold_ignored():
        link.actions.append((now(), "hold"))

    link.on_setpoint = pilot
    link.hold = hold_ignored
    # WHEN the service flies
    res = await fly(svc, link)
    # THEN no LAND, no disarm, no mode command after the takeover, and exit 4
    assert res.exit_code == EXIT_PILOT, res.reason
    cmds, acts = link.after(flipped["t"])
    assert cmds == [] and "land" not in acts and "disarm" not in acts
    assert link.armed


@on_virtual_time
async def test_land_is_sent_only_once_the_heartbeat_shows_the_hold_asked_for():
    # GIVEN a vehicle that accepts HOLD but whose heartbeat keeps showing OFFBOARD
    link = RecordingLink()
    svc, _ = make_service(settings(), link)

    async def hold_not_taken():
        link.actions.append((now(), "hold"))

    link.hold = hold_not_taken
    # WHEN the service finishes the trajectory
    res = await fly(svc, link)
    # THEN it does not land (nor disarm) and says so with a non-zero exit
    acts = [a for _, a in link.actions]
    assert "land" not in acts and "disarm" not in acts
    assert res.exit_code != EXIT_OK and "not landed" in res.reason


@on_virtual_time
async def test_no_disarm_is_sent_while_the_vehicle_is_not_on_the_ground():
    # GIVEN a LAND that never touches down (still in the air after land_timeout_s)
    link = RecordingLink()
    svc, _ = make_service(settings(land_timeout_s=0.5), link)

    async def land_slowly():
        link.actions.append((now(), "land"))
        link.custom_mode = LAND
        link.landed_state = 2
        link.extended_state()
        link.heartbeat()

    link.land = land_slowly
    # WHEN the landing times out
    res = await fly(svc, link)
    # THEN the service does not disarm a vehicle in the air; it leaves it in LAND, exit 1
    assert "disarm" not in [a for _, a in link.actions]
    assert res.exit_code == 1 and "LAND" in res.reason


@on_virtual_time
async def test_a_disarm_while_streaming_stops_the_stream_and_sends_no_command():
    # GIVEN a pilot who kills the motors mid-trajectory
    link = RecordingLink()
    svc, _ = make_service(settings(), link, duration_s=3.0)

    def kill(lk):
        lk.armed = False
        lk.heartbeat()

    killed = once_tracking(svc, link, 0.3, kill)
    # WHEN the service flies
    res = await fly(svc, link)
    # THEN it stops streaming at once, sends no command, and exits 4
    assert res.exit_code == EXIT_PILOT, res.reason
    assert not [t for t, _ in link.sent if t > killed["t"] + 0.005]
    assert link.after(killed["t"]) == ([], [])


@on_virtual_time
async def test_a_stop_after_a_pilot_takeover_sends_no_mode_command():
    # GIVEN a pilot who has taken the vehicle while a failsafe (stale telemetry) was being handled
    link = RecordingLink()
    svc, _ = make_service(settings(), link, duration_s=3.0)
    flipped = {}

    def stall_then_pilot(lk, fields):
        if svc.phase == Phase.TRACKING and svc._traj_time() > 0.3:
            lk.position_on = False
        if svc.phase == Phase.FAILSAFE_LEVEL and "t" not in flipped:
            flipped["t"] = lk.pilot(POSCTL)

    link.on_setpoint = stall_then_pilot
    # WHEN the service handles the failsafe
    res = await fly(svc, link)
    # THEN it sends no HOLD to the pilot's vehicle and exits 4
    assert res.exit_code == EXIT_PILOT, res.reason
    assert link.after(flipped["t"]) == ([], [])


@on_virtual_time
async def test_a_stop_during_the_arm_command_disarms_the_vehicle_on_the_ground():
    # GIVEN an arm command that takes a while, and a SIGTERM while it is on its way
    link = RecordingLink()
    svc, _ = make_service(settings(), link)

    def armed_now():
        link.armed = True
        link.heartbeat()

    async def slow_arm():
        link.actions.append((now(), "arm"))
        link.extended_state()
        svc.request_stop("SIGTERM")
        # the command is on its way (cancelling the wait does not recall it)
        asyncio.get_running_loop().call_later(0.1, armed_now)
        await asyncio.sleep(0.5)

    link.arm = slow_arm
    # WHEN the service stops
    res = await fly(svc, link)
    # THEN it disarms the vehicle it armed (on the ground), takes off never, and exits 0
    acts = [a for _, a in link.actions]
    assert "disarm" in acts and "takeoff" not in acts
    assert res.exit_code == EXIT_OK and "disarmed" in res.reason


# ---------------------------------------------------------------------- the flight-attempt marker
@on_virtual_time
async def test_the_attempt_marker_is_written_before_arming_and_removed_after_a_clean_landing(tmp_path):
    # GIVEN a service that keeps a flight-attempt marker
    marker = tmp_path / "state" / "flight-attempt"
    link = RecordingLink()
    svc, _ = make_service(settings(attempt_marker=str(marker)), link)
    seen = {}

    async def arm():
        seen["marker_at_arm"] = marker.exists()
        link.armed = True
        link.heartbeat()

    link.arm = arm
    # WHEN it flies and lands
    res = await fly(svc, link)
    # THEN the marker existed when the arm went out and is gone after the clean landing
    assert res.exit_code == EXIT_OK, res.reason
    assert seen["marker_at_arm"] is True
    assert not marker.exists()


@on_virtual_time
async def test_a_restarted_service_refuses_to_arm_until_the_operator_clears_the_marker(tmp_path):
    from argparse import Namespace

    from companion.service import cli_fly
    marker = tmp_path / "flight-attempt"
    # GIVEN a first attempt that ended in an error in the air (the marker stays) ...
    link = RecordingLink()
    svc, _ = make_service(settings(attempt_marker=str(marker)), link, duration_s=3.0, fail_at=150)
    res = await fly(svc, link)
    assert res.exit_code == 1 and marker.exists()
    # ... and a vehicle that the pilot (or COM_OBL_RC_ACT) has landed and disarmed since
    # WHEN the service is started again (as systemd's Restart= would)
    link2 = RecordingLink()
    svc2, _ = make_service(settings(attempt_marker=str(marker)), link2)
    res2 = await fly(svc2, link2)
    # THEN it refuses to arm (exit 6), sending nothing
    assert res2.exit_code == EXIT_REFUSED and "clear-attempt" in res2.reason
    assert link2.actions == [] and link2.sent == [] and link2.commands_176() == []
    # and once the operator clears the marker, it flies again
    assert cli_fly.clear_attempt(Namespace(attempt_marker=str(marker))) == 0
    assert not marker.exists()
    link3 = RecordingLink()
    svc3, _ = make_service(settings(attempt_marker=str(marker)), link3)
    res3 = await fly(svc3, link3)
    assert res3.exit_code == EXIT_OK, res3.reason


@on_virtual_time
async def test_the_position_loop_clips_thrust_at_the_gate_limits_of_the_live_hover_estimate():
    # GIVEN a position loop built from a vehicle file's hover guess (0.6) while the autopilot's
    # MPC_THR_HOVER (the live estimate's start) is 0.42, and a controller that wants full thrust
    link = RecordingLink()
    cfg = settings()
    ctl = RecordingController(cfg.step_s)
    weight = 1.4 * 9.81
    loop = PositionLoop(ctl, 1.4, 9.81, math.radians(35), 0.08 * weight / 0.6, 0.9 * weight / 0.6)
    svc = FlightService(cfg, link, LineTrajectory(1.0), loop, 1.4, 9.81, term_names=("p", "i", "d"))

    def climb_hard(lk, fields):
        if svc.phase == Phase.TRACKING:
            lk.p = np.array([svc._traj_time(), 0.0, 50.0])   # far below the reference

    link.on_setpoint = climb_hard
    # WHEN the service flies
    await fly(svc, link)
    # THEN the loop's limits in newtons are the gate's normalised limits at the live estimate,
    # so the loop's full thrust is the gate's full thrust (0.9), not 0.9 * 0.42 / 0.6
    h = svc.hover.h
    assert loop.thrust_max_n == pytest.approx(0.9 * weight / h, rel=0.02)
    assert loop.thrust_min_n == pytest.approx(0.08 * weight / h, rel=0.02)
    assert max(f["thrust"] for _, f in link.sent) == pytest.approx(0.9, abs=1e-6)


class ArduLink(RecordingLink):
    """The fake as an ArduCopter in LOITER with GUID_OPTIONS 8 and a chosen GUID_TIMEOUT."""

    autopilot = "ardupilot"

    def __init__(self, guid_timeout_s):
        super().__init__()
        self.custom_mode = 5
        self.guid_timeout_s = guid_timeout_s

    def heartbeat(self):
        self.publish("HEARTBEAT", {"type": 2, "autopilot": 3, "custom_mode": self.custom_mode,
                                   "base_mode": 1 | (128 if self.armed else 0), "system_status": 4})

    async def get_param_int(self, name, timeout_s=5.0):
        if name == "GUID_OPTIONS":
            return 8
        raise LinkError("no such parameter")

    async def get_param_float(self, name, timeout_s=5.0):
        if name == "GUID_TIMEOUT":
            return self.guid_timeout_s
        if name == "MOT_THST_HOVER":
            return 0.4
        raise LinkError("no such parameter")


@on_virtual_time
async def test_arducopter_keeping_a_stale_setpoint_longer_than_the_limit_is_refused_before_arming():
    # GIVEN an ArduCopter with the default GUID_TIMEOUT of 3 s (a stalled loop's last setpoint
    # would be flown for 3 s) and the default limit of 1 s
    link = ArduLink(3.0)
    svc, _ = make_service(settings(), link)
    # WHEN the service starts
    res = await fly(svc, link)
    # THEN it refuses before arming, saying what to set
    assert res.exit_code == 1 and "GUID_TIMEOUT" in res.reason and "1 s or less" in res.reason
    assert link.actions == [] and link.sent == []


class FullDiskLog:
    """A flight log whose disk fills up: rows and events fail with ENOSPC after a few writes."""

    def __init__(self, rows_ok=50, events_ok=5):
        import errno
        outer = self

        class Part:
            def __init__(self, ok):
                self.ok = ok
                self.n = 0

            def _write(self):
                self.n += 1
                if self.n > self.ok:
                    raise OSError(errno.ENOSPC, "No space left on device")

        class Csv(Part):
            def write_row(self, row):
                self._write()

        class Events(Part):
            def write(self, kind, **fields):
                self._write()

        self.csv = Csv(rows_ok)
        self.events = Events(events_ok)
        self.dir = None
        outer.said = []


@on_virtual_time
async def test_a_full_disk_turns_the_logs_off_and_the_flight_goes_on():
    # GIVEN a log whose rows and events fail with ENOSPC early in the flight
    link = RecordingLink()
    log = FullDiskLog()
    cfg = settings()
    ctl = RecordingController(cfg.step_s)
    loop = PositionLoop(ctl, 1.4, 9.81, math.radians(35), 1.0, 30.0)
    said = []
    svc = FlightService(cfg, link, LineTrajectory(1.0), loop, 1.4, 9.81, log=log, say=said.append,
                        term_names=("p", "i", "d"))
    # WHEN the service flies
    res = await fly(svc, link)
    # THEN the flight is flown and landed as usual, and the operator was told the logs stopped
    assert res.exit_code == EXIT_OK, res.reason
    assert res.completed
    assert any("flight.csv failed" in t for t in said) and any("event log failed" in t for t in said)


@on_virtual_time
async def test_a_connection_that_never_opens_is_given_up_after_the_connect_timeout(monkeypatch):
    # GIVEN a MAVSDK whose add_any_connection never returns (a serial port that hangs on open)
    import threading

    from companion.service import mavsdk_adapter
    release = threading.Event()

    class HangingCore:
        def add_any_connection_with_handle(self, url):
            release.wait(10.0)

    class HangingMavsdk:
        def __init__(self, cfg):
            self._mavsdk = HangingCore()

    monkeypatch.setattr(mavsdk_adapter, "Mavsdk", HangingMavsdk)
    link = mavsdk_adapter.MavsdkLink()
    # WHEN the service connects with a 0.3 s timeout
    try:
        with pytest.raises(LinkError, match="no answer"):
            await asyncio.wait_for(link.connect("serial:///dev/null:921600", 0.3), 5.0)
    finally:
        release.set()
    # THEN it gets a LinkError (exit 1 with a message), not a hang


@on_virtual_time
async def test_a_restarted_control_loop_continues_the_same_grid():
    # GIVEN a watchdog notifier that breaks once mid-flight (the control loop dies and the service
    # starts a second loop to hold) and that records the grid step at each call
    link = RecordingLink()
    svc, _ = make_service(settings(), link, duration_s=3.0)
    grid = []

    class Notifier:
        calls = 0

        def watchdog(self):
            self.calls += 1
            grid.append(svc._grid_k)
            if self.calls == 5:
                raise RuntimeError("a bug outside the control step")

        def ready(self, *a):
            pass

        def status(self, *a):
            pass

        def stopping(self):
            pass

    svc.notifier = Notifier()
    # WHEN the service flies
    await fly(svc, link)
    # THEN the grid step never goes back (t_loop_s and phase timing stay on one grid)
    assert any(f["failsafe"] == "loop_exception" for f in svc.failsafes)
    assert len(grid) > 6
    assert all(b > a for a, b in zip(grid, grid[1:])), grid


@on_virtual_time
async def test_a_stop_during_a_connect_that_swallows_the_cancellation_never_arms():
    # GIVEN a connect that does not honour cancellation (as MAVSDK's can), and a SIGTERM during it
    link = RecordingLink()
    svc, _ = make_service(settings(), link)
    feed_connect = link.connect

    async def stubborn_connect(url, timeout_s):
        svc.request_stop("SIGTERM")
        try:
            await asyncio.sleep(0.3)
        except asyncio.CancelledError:
            await asyncio.sleep(0.3)         # swallowed: the connect finishes anyway
        await feed_connect(url, timeout_s)

    link.connect = stubborn_connect
    # WHEN the service runs
    res = await fly(svc, link)
    # THEN it never arms, and exits 0 for the signal
    assert [a for _, a in link.actions] == []
    assert res.exit_code == EXIT_OK and "SIGTERM" in res.reason


@pytest.mark.parametrize("inner_loop", ["autopilot", "companion"])
def test_neither_setpoint_form_steers_past_the_hard_tilt_limit(inner_loop):
    # GIVEN a position loop that would tilt to 80 deg (its own limit) under a 35 deg hard limit,
    # a vehicle already at the hard limit, nose down towards a hold point 50 m north
    from companion.core.attitude_loop import AttitudeLoop

    cfg = settings(inner_loop=inner_loop)
    att = AttitudeLoop(controllers.build({"type": "pid", "kp": 40.0, "ki": 0.0, "kd": 12.0},
                                         cfg.step_s, 3),
                       (0.015, 0.015, 0.03), np.full(3, cfg.limits.rate_max_rad_s))
    loop = PositionLoop(RecordingController(cfg.step_s), 1.4, 9.81, math.radians(80), 1.0, 30.0)
    step = ControlStep(loop, 1.4, 9.81, cfg.limits, inner_loop=inner_loop, attitude_loop=att)
    tilt = cfg.limits.tilt_max_rad
    snap = Snapshot(p=np.array([0.0, 0.0, -2.5]), v=np.zeros(3), q=quat.from_euler(0.0, -tilt, 0.0),
                    omega=np.zeros(3))
    hold = Reference(np.array([50.0, 0.0, -2.5]), np.zeros(3), np.zeros(3), 0.0, math.nan)
    # WHEN one control step runs (the service's, holding that point, at the starting hover guess)
    setp, info = step.compute(snap, hold, 0.5, cfg.step_s)
    # THEN the loop wanted more tilt than the hard limit, and the setpoint says it was limited
    z = quat.to_rotation_matrix(info.q_d)[:, 2]
    assert math.degrees(math.acos(z[2])) > 50.0
    assert setp.tilt_limited
    if inner_loop == "autopilot":
        # the attitude sent is at the limit
        zs = quat.to_rotation_matrix(setp.q)[:, 2]
        assert math.acos(zs[2]) == pytest.approx(tilt, abs=1e-6)
    else:
        # the body rates hold the vehicle where it is (at the limit) instead of tilting it on
        # towards 80 deg at the rate limit
        assert np.all(np.abs(setp.body_rates) < 1e-6), setp.body_rates
    # and the attitude the log records as q_d is the one the setpoint steers to: at the limit
    # (with body rates too, not their placeholder identity)
    zt = quat.to_rotation_matrix(np.asarray(info.q_target))[:, 2]
    assert math.acos(zt[2]) == pytest.approx(tilt, abs=1e-6)


@pytest.mark.parametrize("error,kind,code", [
    (NonFiniteError("error", [math.nan, 0.0, 0.0]), "non_finite", EXIT_FAILSAFE),
    (ValueError("a finite-looking message from a bug"), "loop_exception", 1)])
@on_virtual_time
async def test_the_failsafe_kind_comes_from_the_exception_type_never_from_its_words(error, kind, code):
    # GIVEN a controller that raises mid-flight: a NonFiniteError, or a plain ValueError whose
    # message happens to say "finite"
    link = FakeLink()
    cfg = settings()
    ctl = RecordingController(cfg.step_s, fail_at=150, error=error)
    loop = PositionLoop(ctl, 1.4, 9.81, math.radians(35), 1.0, 30.0)
    svc = FlightService(cfg, link, LineTrajectory(3.0), loop, 1.4, 9.81)
    # WHEN the service flies
    res = await fly(svc, link)
    # THEN the type alone names the failsafe, and HOLD was asked for with nothing bad sent
    assert [f["failsafe"] for f in res.failsafes][:1] == [kind]
    assert res.exit_code == code
    assert (4, 3) in link.modes_asked() and all(all_finite(f) for _, f in link.sent)


class CapturedEvents:
    def __init__(self):
        self.items = []

    def write(self, kind, **fields):
        self.items.append((kind, fields))


class CapturedLog:
    """A flight log that keeps the events the service hands it (and drops the rows)."""

    def __init__(self):
        self.events = CapturedEvents()
        self.csv = type("Csv", (), {"write_row": lambda self, row: None})()
        self.dir = None


@on_virtual_time
async def test_a_failsafe_event_keeps_the_logs_clock_stamp_and_names_the_trajectory_time_apart():
    # GIVEN a flight whose events are captured as the service hands them to the event log
    link = FakeLink()
    cfg = settings()
    ctl = RecordingController(cfg.step_s)
    loop = PositionLoop(ctl, 1.4, 9.81, math.radians(35), 1.0, 30.0)
    log = CapturedLog()
    svc = FlightService(cfg, link, LineTrajectory(3.0), loop, 1.4, 9.81, log=log,
                        term_names=("p", "i", "d"))
    once_tracking(svc, link, 0.3, lambda lk: setattr(lk, "position_on", False))
    # WHEN a failsafe is raised mid-trajectory
    res = await fly(svc, link)
    # THEN its event line leaves t_s to the log's own clock stamp and carries t_traj_s
    assert res.failsafes[0]["failsafe"] == "stale_telemetry"
    lines = [f for kind, f in log.events.items if kind == "failsafe"]
    assert lines and all("t_s" not in f for f in lines)
    assert lines[0]["t_traj_s"] == res.failsafes[0]["t_s"] and lines[0]["t_traj_s"] > 0.3


# ---------------------------------------------------------------------- a lost acknowledgement
class LostAckLink(FakeLink):
    """A lossy link: the arm command's every COMMAND_ACK is lost (MAVSDK's retries time out,
    ``CommandDenied("arm", "TIMEOUT")``), whether or not the vehicle armed."""

    def __init__(self, obeys: bool):
        super().__init__()
        self.obeys = obeys

    async def arm(self):
        from companion.service.link import CommandDenied
        if self.obeys:
            await super().arm()
        raise CommandDenied("arm", "TIMEOUT")


@on_virtual_time
async def test_an_arm_whose_acknowledgement_was_lost_goes_on_once_the_heartbeat_shows_it_armed():
    # GIVEN a vehicle that arms but whose acknowledgement is lost (30 % loss on a lossy link)
    link = LostAckLink(obeys=True)
    svc, _ = make_service(settings(), link)
    # WHEN the service flies, THEN the heartbeat's armed flag stands for the lost ACK: it flies
    res = await fly(svc, link)
    assert res.exit_code == EXIT_OK, res.reason


@on_virtual_time
async def test_an_arm_that_timed_out_and_did_not_arm_still_stops_the_flight():
    # GIVEN a vehicle that neither arms nor acknowledges
    link = LostAckLink(obeys=False)
    svc, _ = make_service(settings(), link)
    # WHEN the service flies, THEN it does not go on: the arm failed, nothing is streamed
    res = await fly(svc, link)
    assert res.exit_code != EXIT_OK and "arm: TIMEOUT" in res.reason
    assert link.sent == []


# ---------------------------------------------------------------------- stale before OFFBOARD
@on_virtual_time
async def test_stale_telemetry_before_offboard_gets_its_hold_confirmed_and_the_stream_stops():
    # GIVEN a flight whose position stream stops while the service streams before OFFBOARD (the
    # vehicle still in the HOLD the take-off left it in)
    link = FakeLink()
    cfg = settings(prestream_s=1.0)
    ctl = RecordingController(cfg.step_s)
    loop = PositionLoop(ctl, 1.4, 9.81, math.radians(35), 1.0, 30.0)
    log = CapturedLog()
    svc = FlightService(cfg, link, LineTrajectory(3.0), loop, 1.4, 9.81, log=log,
                        term_names=("p", "i", "d"))

    def stall(lk, fields):
        if svc.phase == Phase.PRESTREAM:
            lk.position_on = False

    link.on_setpoint = stall
    # WHEN the service flies
    res = await fly(svc, link)
    # THEN the stale-telemetry failsafe levels, asks for HOLD, and the HOLD the heartbeat then
    # shows counts as the hand-over: no "HOLD not confirmed" warning, nothing streamed after it,
    # exit 3, and OFFBOARD was never asked for
    assert res.exit_code == EXIT_FAILSAFE, res.reason
    assert res.failsafes[0]["failsafe"] == "stale_telemetry" and res.failsafes[0]["phase"] == "PRESTREAM"
    assert (4, 3) in link.modes_asked() and (6, 0) not in link.modes_asked()
    warnings = [f for kind, f in log.events.items if kind == "warning"]
    assert not [w for w in warnings if "HOLD" in w.get("what", "")], warnings
    t_hold = min(t for t, c, p in link.commands if c == 176 and (int(p[1]), int(p[2])) == (4, 3))
    assert not [t for t, _ in link.sent if t > t_hold + 0.005]
    assert State.RELEASED in [new for _, _, new in svc.machine.history] and not res.completed


# ---------------------------------------------------------------------- lost acknowledgements
class LostTakeoffAckLink(FakeLink):
    """The take-off command's every COMMAND_ACK is lost, whether or not the vehicle took off."""

    def __init__(self, obeys: bool):
        super().__init__()
        self.obeys = obeys

    async def takeoff(self, altitude_m):
        from companion.service.link import CommandDenied
        if self.obeys:
            await super().takeoff(altitude_m)
        raise CommandDenied("takeoff", "TIMEOUT")


class LostOffboardAckLink(FakeLink):
    """DO_SET_MODE OFFBOARD's every COMMAND_ACK is lost (MAVSDK: TIMEOUT), obeyed or not."""

    def __init__(self, obeys: bool):
        super().__init__()
        self.obeys = obeys

    async def command_long(self, command, params=(), timeout_s=5.0):
        if command == 176 and int(params[1]) == 6:
            if self.obeys:
                await super().command_long(command, params, timeout_s)
            else:
                self.commands.append((now(), command, tuple(params)))
            raise LinkError("command 176: TIMEOUT")
        return await super().command_long(command, params, timeout_s)


@pytest.mark.parametrize("link_cls", [LostTakeoffAckLink, LostOffboardAckLink],
                         ids=["take-off", "offboard"])
@on_virtual_time
async def test_a_command_whose_acknowledgement_was_lost_goes_on_once_the_vehicle_shows_it_obeyed(link_cls):
    # GIVEN a vehicle that obeys a command whose every acknowledgement is lost (a lossy link)
    link = link_cls(obeys=True)
    svc, _ = make_service(settings(), link)
    # WHEN the service flies, THEN what the vehicle shows stands for the lost ACK: it flies
    res = await fly(svc, link)
    assert res.exit_code == EXIT_OK, res.reason
    assert res.completed


@pytest.mark.parametrize("link_cls,said", [(LostTakeoffAckLink, "takeoff: TIMEOUT"),
                                           (LostOffboardAckLink, "OFFBOARD")],
                         ids=["take-off", "offboard"])
@on_virtual_time
async def test_a_command_lost_with_its_acknowledgement_ends_the_flight_unflown(link_cls, said):
    # GIVEN a vehicle that neither obeys nor acknowledges
    link = link_cls(obeys=False)
    svc, _ = make_service(settings(), link)
    # WHEN the service flies, THEN it does not go on as if it had
    res = await fly(svc, link)
    assert res.exit_code != EXIT_OK and said in res.reason, res.reason
    assert not res.completed and link.custom_mode != OFFBOARD
    if link_cls is LostTakeoffAckLink:
        assert link.sent == []             # nothing streamed to a vehicle still on the ground
