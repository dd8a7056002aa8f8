"""Unit tests of the flight service's pure parts: modes, setpoint gate, hover thrust, transition,
failsafe checks, sd_notify, flight log."""
import itertools
import json
import math
import socket
import sys
from pathlib import Path

import numpy as np
import pytest

from companion.core import quaternion as quat
from companion.service import setpoint as sp
from companion.service.failsafe import (Failsafe, FailsafeConfig, check_finite, check_geofence,
                                        check_heartbeat, check_stale)
from companion.service.flightlog import EventLog, FlightLog, TlogWriter, make_flight_dir
from companion.service.hover_thrust import HoverThrustEstimator
from companion.service.modes import decode_heartbeat, set_mode_params
from companion.service.sdnotify import SdNotifier
from companion.service.transition import QuinticTransition

LIMITS = sp.Limits(tilt_max_rad=math.radians(35.0), thrust_min_norm=0.08, thrust_max_norm=0.9)
FS = FailsafeConfig(position_max_age_s=0.3, attitude_max_age_s=0.2, heartbeat_timeout_s=3.0,
                    heartbeat_exit_s=5.0, stale_level_s=0.5, geofence_radius_m=30.0,
                    geofence_alt_max_m=30.0, geofence_alt_min_m=0.3)


# ------------------------------------------------------------------ modes
def test_px4_heartbeat_modes_decode_as_mavsdk_names_them():
    # GIVEN PX4 custom modes as the notes list them
    cases = {0x60000: "OFFBOARD", 0x3040000: "HOLD", 0x6040000: "LAND", 0x2040000: "TAKEOFF",
             0x30000: "POSCTL"}
    for custom, name in cases.items():
        # WHEN a heartbeat with the custom-mode bit carries it
        m = decode_heartbeat(12, 1 | 128, custom)
        # THEN the name, the armed bit and the autopilot come out
        assert (m.mode, m.armed, m.autopilot) == (name, True, "px4")
    assert decode_heartbeat(12, 1 | 128, 0x60000).offboard


def test_a_heartbeat_without_the_custom_mode_bit_is_never_offboard():
    # GIVEN base_mode without bit 0 WHEN decoded THEN the mode is unknown, not OFFBOARD
    assert not decode_heartbeat(12, 128, 0x60000).offboard


def test_ardupilot_guided_is_its_offboard_and_hold_maps_to_brake():
    assert decode_heartbeat(3, 1 | 128, 4).offboard
    assert set_mode_params("ardupilot", "OFFBOARD", True) == (1.0, 4.0, 0.0)
    assert set_mode_params("ardupilot", "HOLD", True) == (1.0, 17.0, 0.0)


def test_px4_offboard_request_sets_the_armed_bit_when_armed():
    assert set_mode_params("px4", "OFFBOARD", True) == (129.0, 6.0, 0.0)
    assert set_mode_params("px4", "OFFBOARD", False) == (1.0, 6.0, 0.0)
    assert set_mode_params("px4", "HOLD", True) == (129.0, 4.0, 3.0)


# ------------------------------------------------------------------ setpoint gate
def test_every_nan_inf_pattern_of_an_attitude_setpoint_is_refused():
    # GIVEN every pattern of finite / non-finite over q's 4 components and the thrust (PX4 style)
    good = [0.9, 0.1, 0.2, 0.3, 0.5]
    for bad_value in (math.nan, math.inf, -math.inf):
        for pattern in itertools.product((False, True), repeat=5):
            if not any(pattern):
                continue
            vals = [bad_value if b else g for b, g in zip(pattern, good)]
            # WHEN the gate is asked for a setpoint THEN it refuses (nothing non-finite goes out)
            with pytest.raises(sp.UnsafeSetpoint):
                sp.make_attitude_setpoint(vals[:4], vals[4], LIMITS)


def test_every_nan_inf_pattern_of_a_rate_setpoint_is_refused():
    good = [0.1, 0.2, 0.3, 0.5]
    for pattern in itertools.product((False, True), repeat=4):
        if not any(pattern):
            continue
        vals = [math.nan if b else g for b, g in zip(pattern, good)]
        with pytest.raises(sp.UnsafeSetpoint):
            sp.make_rate_setpoint(vals[:3], vals[3], LIMITS)


def test_the_tilt_limit_holds_for_any_wanted_attitude_by_the_smallest_correction():
    rng = np.random.default_rng(7)
    for _ in range(300):
        # GIVEN a random wanted attitude, possibly far beyond the limit (even upside down)
        roll, pitch = rng.uniform(-3.0, 3.0), rng.uniform(-1.5, 1.5)
        yaw = rng.uniform(-math.pi, math.pi)
        q = quat.from_euler(roll, pitch, yaw)
        tilt_in = math.acos(np.clip(quat.to_rotation_matrix(q)[2, 2], -1, 1))
        # WHEN it passes the gate
        s = sp.make_attitude_setpoint(q, 0.5, LIMITS)
        # THEN the thrust axis is within the limit and the setpoint is a unit quaternion, w >= 0
        tilt_out = math.acos(np.clip(quat.to_rotation_matrix(s.q)[2, 2], -1, 1))
        assert tilt_out <= math.radians(35.0) + 1e-6
        assert abs(np.linalg.norm(s.q) - 1.0) < 1e-9 and s.q[0] >= 0.0
        # AND the attitude moved by the excess tilt, no more
        moved = quat.to_axis_angle(quat.qmul(quat.qconj(q), s.q))[1]
        moved = min(moved, 2 * math.pi - moved)
        assert moved == pytest.approx(max(tilt_in - math.radians(35.0), 0.0), abs=1e-6)
        assert s.tilt_limited == (tilt_in > math.radians(35.0) + 1e-9)


def test_an_attitude_within_the_limit_goes_out_unchanged_and_q_and_minus_q_agree():
    q = quat.from_euler(0.1, -0.2, 2.0)
    a = sp.make_attitude_setpoint(q, 0.5, LIMITS)
    b = sp.make_attitude_setpoint(-q, 0.5, LIMITS)
    np.testing.assert_allclose(a.q, quat.qcanonical(q), atol=1e-12)
    np.testing.assert_allclose(a.q, b.q, atol=1e-12)
    assert not a.tilt_limited


def test_thrust_is_clipped_to_the_hard_limits():
    assert sp.make_attitude_setpoint(quat.IDENTITY, 1.7, LIMITS).thrust_norm == 0.9
    assert sp.make_attitude_setpoint(quat.IDENTITY, -0.3, LIMITS).thrust_norm == 0.08
    assert sp.make_rate_setpoint([0, 0, 0], 5.0, LIMITS).thrust_limited


def test_attitude_fields_carry_the_quaternion_unchanged_with_rates_ignored():
    q = quat.qcanonical(quat.from_euler(0.1, 0.05, -1.0))
    f = sp.make_attitude_setpoint(q, 0.42, LIMITS).fields(1234)
    assert f["type_mask"] == 7 and f["q"] == pytest.approx(list(q)) and f["thrust"] == 0.42
    r = sp.make_rate_setpoint([0.1, -0.2, 0.3], 0.5, LIMITS).fields(1)
    assert r["type_mask"] == 128 and r["body_yaw_rate"] == pytest.approx(0.3)
    json.dumps(f, allow_nan=False)


# ------------------------------------------------------------------ hover thrust
@pytest.mark.parametrize("h_true,h0", [(0.38, 0.5), (0.62, 0.5), (0.45, 0.3)])
def test_the_hover_thrust_estimate_converges_from_a_wrong_start(h_true, h0):
    # GIVEN a vehicle that really hovers at h_true but the autopilot reported h0
    g = 9.80665
    rng = np.random.default_rng(1)
    est = HoverThrustEstimator(h0, g=g)
    dt = 0.01
    # WHEN it flies 20 s of varying thrust and we measure its noisy vertical acceleration
    for k in range(2000):
        thrust = h_true * (1.0 + 0.2 * math.sin(0.7 * k * dt))
        acc_up = g * thrust / h_true - g + rng.normal(0.0, 0.3)
        est.update(thrust, acc_up, dt)
    # THEN the estimate is within 2 % of the truth
    assert est.h == pytest.approx(h_true, rel=0.02)


def _hover_flight(est, h_true, seconds, rng, dt=0.01, spike=None):
    """Feed ``seconds`` of varying thrust about h_true and its noisy upward acceleration; ``spike``
    (samples, m/s^2) is added to the first samples' acceleration (a take-off transient)."""
    g = est.g
    for k in range(int(round(seconds / dt))):
        thrust = h_true * (1.0 + 0.2 * math.sin(0.7 * k * dt))
        acc_up = g * thrust / h_true - g + rng.normal(0.0, 0.2)
        if spike is not None and k < spike[0]:
            acc_up += spike[1]
        est.update(thrust, acc_up, dt)


def test_the_hover_thrust_estimate_recovers_from_a_take_off_transient():
    # GIVEN the right hover thrust and a take-off whose first 5 samples read 6 m/s^2 too high
    # (a jump of the autopilot's velocity estimate; the plant's EKF2 gave one)
    rng = np.random.default_rng(2)
    est = HoverThrustEstimator(0.49)
    # WHEN it then flies 10 s of clean data
    _hover_flight(est, 0.49, 10.0, rng, spike=(5, 6.0))
    # THEN the estimate is back at the truth (it once fell to 0.3 and, its learnt noise too small
    # for any innovation to pass the gate, stayed there for the whole flight)
    assert est.h == pytest.approx(0.49, rel=0.02)


def test_the_first_ports_noise_learning_kept_for_replay_is_the_one_that_locked_out():
    # GIVEN the noise learning flights recorded before meta.json named it flew ("fused"), kept so
    # that they replay as flown (test_replay holds them bit for bit)
    rng = np.random.default_rng(2)
    est = HoverThrustEstimator(0.49, noise="fused")
    # WHEN it flies the same take-off transient
    _hover_flight(est, 0.49, 10.0, rng, spike=(5, 6.0))
    # THEN it shows the lock-out that "residual" fixed: still far from the truth after 10 s
    assert abs(est.h - 0.49) > 0.05
    with pytest.raises(ValueError, match="noise learning"):
        HoverThrustEstimator(0.49, noise="other")


def test_a_confident_but_wrong_hover_thrust_estimate_moves_again():
    # GIVEN an estimate that converged on 0.31 (a payload dropped, or a bad start)
    rng = np.random.default_rng(3)
    est = HoverThrustEstimator(0.31)
    _hover_flight(est, 0.31, 20.0, rng)
    assert est.h == pytest.approx(0.31, rel=0.02) and est.last.std < 0.01
    # WHEN the vehicle really hovers at 0.49 from now on
    _hover_flight(est, 0.49, 15.0, rng)
    # THEN the rejected innovations, all one way, reopen the estimate and it comes to the truth
    assert est.h == pytest.approx(0.49, rel=0.03)


def test_the_hover_thrust_estimate_ignores_non_finite_measurements():
    est = HoverThrustEstimator(0.5)
    st = est.update(0.5, math.nan, 0.01)
    assert not st.fused and est.h == 0.5


# ------------------------------------------------------------------ transition
def test_the_transition_matches_position_velocity_and_acceleration_at_both_ends():
    p0, p1 = np.array([0.0, 0.0, -2.5]), np.array([5.0, 0.0, -2.0])
    v1, a1 = np.array([0.0, 2.5, -0.25]), np.array([-1.25, 0.0, 0.0])
    T = QuinticTransition.duration_for(p0, np.zeros(3), p1, v1, 2.0, 1.5)
    tr = QuinticTransition(p0, np.zeros(3), np.zeros(3), 0.3, p1, v1, a1, 0.0, T)
    s0, s1 = tr.sample(0.0), tr.sample(T)
    np.testing.assert_allclose(s0.p, p0, atol=1e-9)
    np.testing.assert_allclose(s0.v, 0.0, atol=1e-9)
    np.testing.assert_allclose(s1.p, p1, atol=1e-9)
    np.testing.assert_allclose(s1.v, v1, atol=1e-9)
    np.testing.assert_allclose(s1.a, a1, atol=1e-9)
    assert s0.yaw == pytest.approx(0.3) and s1.yaw == pytest.approx(0.0, abs=1e-12)
    # and the peak speed is not far above the wanted one
    peak = max(np.linalg.norm(tr.sample(t).v) for t in np.linspace(0, T, 400))
    assert peak < 2.0 * 1.3 + np.linalg.norm(v1)


def test_the_transition_velocity_is_the_derivative_of_its_position():
    tr = QuinticTransition([0, 0, -1], [0, 0, 0], [0, 0, 0], 0.0, [3, 4, -5], [1, 0, 0], [0, 0, 0],
                           0.0, 6.0)
    for t in np.linspace(0.1, 5.9, 13):
        h = 1e-5
        fd = (tr.sample(t + h).p - tr.sample(t - h).p) / (2 * h)
        np.testing.assert_allclose(tr.sample(t).v, fd, atol=1e-6)


# ------------------------------------------------------------------ failsafe checks
def test_stale_telemetry_is_found_per_stream_and_before_the_first_sample():
    assert check_stale(10.0, 9.9, 9.95, FS) is None
    assert check_stale(10.0, 9.5, 9.95, FS).failsafe == Failsafe.STALE_TELEMETRY
    assert "attitude" in check_stale(10.0, 9.9, 9.7, FS).detail
    assert check_stale(10.0, None, 9.9, FS) is not None


def test_heartbeat_loss_is_declared_after_its_timeout():
    assert check_heartbeat(10.0, 8.0, FS) is None
    assert check_heartbeat(10.0, 6.9, FS).failsafe == Failsafe.HEARTBEAT_LOST


def test_the_geofence_is_a_cylinder_around_home():
    home = np.array([1.0, 1.0, 0.0])
    assert check_geofence([10.0, 10.0, -5.0], home, FS) is None
    assert "from home" in check_geofence([31.5, 1.0, -5.0], home, FS).detail
    assert "above home" in check_geofence([1.0, 1.0, -31.0], home, FS).detail
    assert check_geofence([1.0, 1.0, -0.1], home, FS) is not None


def test_a_non_finite_value_anywhere_is_named():
    v = check_finite(position=[0, 0, 0], attitude=[1, 0, 0, math.nan])
    assert v.failsafe == Failsafe.NON_FINITE and "attitude" in v.detail
    assert check_finite(position=[0, 0, 0]) is None


# ------------------------------------------------------------------ sd_notify
def test_sd_notify_sends_ready_and_watchdog_to_the_notify_socket(tmp_path):
    # GIVEN a unix datagram socket standing in for systemd
    path = str(tmp_path / "notify")
    srv = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    srv.bind(path)
    srv.settimeout(1.0)
    try:
        n = SdNotifier({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "4000000"})
        # WHEN the service says it is ready and pets the watchdog
        assert n.ready("flying") and n.watchdog()
        # THEN systemd receives exactly the protocol strings
        assert srv.recv(100) == b"READY=1\nSTATUS=flying"
        assert srv.recv(100) == b"WATCHDOG=1"
        assert n.watchdog_s == 4.0
        n.close()
    finally:
        srv.close()


def test_sd_notify_without_a_socket_does_nothing():
    n = SdNotifier({})
    assert not n.enabled and not n.ready() and not n.watchdog()


# ------------------------------------------------------------------ flight log
def test_flight_directories_are_named_by_utc_start_time_and_never_collide(tmp_path):
    import datetime as dt
    t = dt.datetime(2026, 5, 1, 12, 30, 5, 250000, tzinfo=dt.timezone.utc)
    a = make_flight_dir(tmp_path, t)
    b = make_flight_dir(tmp_path, t)
    assert a.name == "20260501T123005.250Z" and b.name == "20260501T123005.250Z-1"


def test_events_are_json_lines_flushed_as_written(tmp_path):
    ev = EventLog(tmp_path / "e.jsonl")
    ev.write("failsafe", failsafe="geofence", value=math.nan)
    # read back before close: already on disk
    rec = json.loads((tmp_path / "e.jsonl").read_text().splitlines()[0])
    assert rec["event"] == "failsafe" and rec["value"] is None
    ev.close()


def test_the_tlog_holds_timestamped_mavlink2_packets_pymavlink_can_read(tmp_path):
    from pymavlink import mavutil
    t = TlogWriter(tmp_path / "f.tlog")
    t.put("HEARTBEAT", 1, 1, {"type": 2, "autopilot": 12, "base_mode": 129,
                              "custom_mode": 0x60000, "system_status": 4, "mavlink_version": 3})
    t.put("SET_ATTITUDE_TARGET", 1, 195, {"time_boot_ms": 5, "type_mask": 7, "q": [1, 0, 0, 0],
                                          "thrust": 0.5, "target_system": 1, "target_component": 1})
    t.put("NO_SUCH_MESSAGE", 1, 1, {})
    t.close()
    assert (t.written, t.failed) == (2, 1)
    m = mavutil.mavlink_connection(str(tmp_path / "f.tlog"))
    a, b = m.recv_match(), m.recv_match()
    assert a.get_type() == "HEARTBEAT" and a.custom_mode == 0x60000
    assert b.get_type() == "SET_ATTITUDE_TARGET" and b.get_srcComponent() == 195
    assert abs(b._timestamp - __import__("time").time()) < 60


def test_a_flight_log_csv_is_readable_row_by_row_while_it_is_written(tmp_path):
    from companion import report
    log = FlightLog(tmp_path, ["t_s", "p_ref_x_m", "p_x_m"])
    log.csv.write_row([0.0, 1.0, 0.9])
    log.csv.write_row([0.01, 1.0, 0.95])
    cols = report.read_csv(log.csv.path)          # not closed yet
    assert len(cols["t_s"]) == 2
    log.close()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_the_bundled_plant_child_dies_with_a_killed_parent(tmp_path):
    # GIVEN a parent that starts a long-lived child the way PlantProcess starts the plant
    import os
    import signal
    import subprocess
    import time
    script = tmp_path / "parent.py"
    script.write_text(
        "import os, subprocess, sys, time\n"
        f"sys.path.insert(0, {str(Path(__file__).resolve().parents[2])!r})\n"
        "from companion.service.plant_process import die_with_parent\n"
        "p = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(30)'],\n"
        "                     start_new_session=True, preexec_fn=die_with_parent(os.getpid()))\n"
        "print(p.pid, flush=True)\n"
        "time.sleep(30)\n")
    parent = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True)
    child = int(parent.stdout.readline())
    # WHEN the parent is killed without a chance to stop its child
    parent.send_signal(signal.SIGKILL)
    parent.wait(10)
    # THEN the kernel kills the child too
    gone = False
    for _ in range(100):
        try:
            state = Path(f"/proc/{child}/stat").read_text().split(")")[-1].split()[0]
        except FileNotFoundError:
            gone = True
            break
        if state in ("Z", "X"):
            gone = True
            break
        time.sleep(0.05)
    if not gone:
        os.kill(child, signal.SIGKILL)
    assert gone, "the child outlived its killed parent"


def test_the_log_writer_thread_fsyncs_the_csv_and_the_events_about_once_a_second(tmp_path, monkeypatch):
    # GIVEN a flight log, and os.fsync recorded
    import time

    from companion.service import flightlog
    synced = []
    real = flightlog.os.fsync
    monkeypatch.setattr(flightlog.os, "fsync", lambda fd: (synced.append(fd), real(fd)))
    log = FlightLog(tmp_path, ["a", "b"])
    try:
        csv_fd, ev_fd = log.csv._file.fileno(), log.events._f.fileno()
        # WHEN rows and events are written
        log.csv.write_row([1.0, 2.0])
        log.events.write("x")
        t_end = time.monotonic() + 10.0
        while time.monotonic() < t_end and not {csv_fd, ev_fd} <= set(synced):
            time.sleep(0.05)
        # THEN the writer thread (not the caller) has fsynced both without waiting for close
        assert {csv_fd, ev_fd} <= set(synced)
    finally:
        log.close()


# ------------------------------------------------------------------ the control step and the log's columns
def _step_and_snapshot(setpoints="attitude", inner_loop="autopilot"):
    from companion.core import controllers
    from companion.core.attitude_loop import AttitudeLoop
    from companion.core.position_loop import PositionLoop
    from companion.service.step import ControlStep
    from companion.service.telemetry import Snapshot
    pid = controllers.build({"type": "pid", "kp": 1.0, "ki": 0.1, "kd": 1.5}, 0.01, 3)
    att = AttitudeLoop(controllers.build({"type": "pid", "kp": 40.0, "ki": 0.0, "kd": 12.0}, 0.01, 3),
                       (0.015, 0.015, 0.03), np.full(3, LIMITS.rate_max_rad_s))
    loop = PositionLoop(pid, 1.4, 9.81, math.radians(35), 1.0, 30.0)
    step = ControlStep(loop, 1.4, 9.81, LIMITS, setpoints=setpoints, inner_loop=inner_loop,
                       attitude_loop=att)
    snap = Snapshot(p=np.array([0.0, 0.0, -2.0]), v=np.zeros(3), q=quat.from_euler(0.05, 0.0, 0.3),
                    omega=np.zeros(3), position_rx_s=9.99, attitude_rx_s=9.98)
    return step, snap


@pytest.mark.parametrize("setpoints,inner_loop,level", [("attitude", "autopilot", False),
                                                        ("attitude", "companion", False),
                                                        ("position", "autopilot", False),
                                                        ("attitude", "autopilot", True)])
def test_every_row_has_one_value_per_column_whatever_the_step_made(setpoints, inner_loop, level):
    from companion.service import recorder as rec
    from companion.service.step import Reference
    # GIVEN the columns of a controller with three terms and one step's setpoint and values
    step, snap = _step_and_snapshot(setpoints, inner_loop)
    ref = Reference(np.array([1.0, 0.0, -2.5]), np.array([0.5, 0.0, 0.0]), np.zeros(3), 0.3, 1.25)
    setp, info = step.level(0.3, 0.45) if level else step.compute(snap, ref, 0.45, 0.01)
    cols = rec.columns(("p", "i", "d"))
    # WHEN the row is made
    row = rec.row_values(cols, rec.Row(1.5, 4, True, snap, setp, info, hover_norm=0.45, now_s=10.0,
                                           late_s=2e-4, compute_s=0.001, latency_s=1e-4))
    # THEN it has exactly the header's length, and its values are where the header says
    head = rec.header(cols)
    assert len(row) == len(head) and len(set(head)) == len(head)
    got = dict(zip(head, row))
    assert got["t_loop_s"] == 1.5 and got["phase"] == 4 and got["compute_s"] == 0.001
    assert got["position_age_s"] == pytest.approx(0.01) and got["hover_thrust_norm"] == 0.45
    q_d = [got[f"q_d_{c}"] for c in "wxyz"]
    if level:
        assert math.isnan(got["t_s"]) and math.isnan(got["p_ref_x_m"])
        np.testing.assert_allclose(q_d, setp.q)
    else:
        assert got["t_s"] == 1.25 and got["p_ref_x_m"] == 1.0 and got["e_z_m"] == pytest.approx(-0.5)
    if setpoints == "position":
        assert all(math.isnan(x) for x in q_d) and math.isnan(got["thrust_n"])
    elif inner_loop == "companion":
        # the rates' wanted attitude (tilt-gated), not the rate setpoint's placeholder identity
        assert not np.allclose(q_d, quat.IDENTITY)
        np.testing.assert_allclose(q_d, info.q_target)
        np.testing.assert_allclose(q_d, sp.gate_attitude(info.q_d, LIMITS)[0])
        assert got["rate_cmd_x_rad_s"] == setp.body_rates[0]
    elif not level:
        np.testing.assert_allclose(q_d, setp.q)
        assert got["term_p_x_m_s2"] == pytest.approx(info.command.terms["p"][0])


def test_a_column_that_gets_the_wrong_number_of_values_is_refused():
    from companion.service import recorder as rec
    bad = [rec.Column(("a_x", "a_y", "a_z"), lambda r: (1.0, 2.0))]
    with pytest.raises(ValueError, match="a_x: 2 values for 3 names"):
        rec.row_values(bad, None)


def test_the_step_refuses_non_finite_telemetry_by_type_and_a_zero_attitude_is_no_non_finite():
    from companion.core.errors import NonFiniteError
    from companion.service.step import Reference
    step, snap = _step_and_snapshot()
    ref = Reference(np.zeros(3), np.zeros(3), np.zeros(3), 0.0, math.nan)
    snap.v = np.array([0.0, math.inf, 0.0])
    with pytest.raises(NonFiniteError, match="velocity"):
        step.compute(snap, ref, 0.45, 0.01)
    # a quaternion that is not a rotation is unsafe, but not a non-finite value
    with pytest.raises(sp.UnsafeSetpoint) as err:
        sp.gate_attitude([0.0, 0.0, 0.0, 0.0], LIMITS)
    assert not isinstance(err.value, NonFiniteError)


def test_the_position_loop_takes_new_thrust_limits_only_through_its_checked_setter():
    step, _ = _step_and_snapshot()
    loop = step.position_loop
    loop.set_thrust_limits(2.0, 25.0)
    assert (loop.thrust_min_n, loop.thrust_max_n) == (2.0, 25.0)
    for lo, hi in ((5.0, 5.0), (-1.0, 10.0), (1.0, math.nan)):
        with pytest.raises(ValueError):
            loop.set_thrust_limits(lo, hi)
    assert (loop.thrust_min_n, loop.thrust_max_n) == (2.0, 25.0)
