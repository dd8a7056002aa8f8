"""The lag compensation of the outer loop (companion/core/lag_compensation.py): the identification
recovers a known first-order lag, the prediction is exact for a constant acceleration, the lead is
jerk * tau, its settings are checked like every other key, and the flight step and the simulator
use it only when it is on."""
from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from companion.config import ConfigError
from companion.core.errors import ParameterError
from companion.core.lag_compensation import (MAX_RTT_S, DelayIdentifier, LagCompensation, LagIdentifier,
                                             body_z_xy, horizon_gains, predict_state)

REPO = Path(__file__).resolve().parents[2]


def _tilted(bx: float, by: float) -> tuple:
    """A unit quaternion (yaw 0) whose body z axis has NED x, y components (bx, by)."""
    bz = math.sqrt(max(0.0, 1.0 - bx * bx - by * by))
    # rotation taking e_z to (bx, by, bz): axis e_z x b, angle acos(bz)
    ax, ay = -by, bx
    n = math.hypot(ax, ay)
    if n < 1e-12:
        return (1.0, 0.0, 0.0, 0.0)
    half = 0.5 * math.acos(bz)
    s = math.sin(half) / n
    return (math.cos(half), ax * s, ay * s, 0.0)


def _lagged_response(tau_s: float, dt: float, n: int, seed: int = 3, noise: float = 0.0):
    """A commanded tilt vector (sums of sines and steps, a few degrees) and its exact first-order
    response with time constant ``tau_s``, sampled at ``dt``."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * dt
    u = np.stack([0.08 * np.sin(0.9 * t) + 0.04 * np.sin(4.1 * t) + 0.05 * np.sign(np.sin(0.37 * t + 0.3)),
                  0.07 * np.cos(1.3 * t) + 0.04 * np.cos(3.3 * t) + 0.04 * np.sign(np.sin(0.23 * t))],
                 axis=1)
    y = np.zeros_like(u)
    a = -math.expm1(-dt / tau_s)
    for k in range(1, n):                      # y_k follows the command held since step k - 1
        y[k] = y[k - 1] + a * (u[k - 1] - y[k - 1])
    return u, y + noise * rng.normal(size=y.shape)


@pytest.mark.parametrize("true_tau", [0.12, 0.25, 0.4])
def test_the_identification_recovers_a_known_first_order_lag(true_tau):
    # GIVEN 60 s of a commanded tilt and the exact first-order response to it, a little noisy
    dt = 0.01
    u, y = _lagged_response(true_tau, dt, 6000, noise=0.002)
    ident = LagIdentifier(0.5, 0.05, 0.6, window_s=10.0, tau_rate=0.5, min_excitation_deg=1.0)
    # WHEN it is identified step by step (each step: the command in force, the measurement now)
    for k in range(1, len(u)):
        ident.update(tuple(u[k - 1]), tuple(y[k]), dt)
    # THEN the estimate is the true lag within 5 %, starting from the configured 0.5 s
    assert ident.identified
    assert ident.tau_s == pytest.approx(true_tau, rel=0.05)


def test_without_excitation_the_configured_lag_is_kept_and_the_estimate_is_bounded():
    dt = 0.01
    ident = LagIdentifier(0.3, 0.05, 0.6, window_s=5.0, tau_rate=1.0, min_excitation_deg=1.0)
    # a command that does not move (hover): nothing to identify
    for _ in range(3000):
        ident.update((0.001, 0.0), (0.001, 0.0), dt)
    assert not ident.identified and ident.tau_s == 0.3
    # a lag far beyond the upper bound: the estimate stops at the bound
    u, y = _lagged_response(2.0, dt, 4000)
    for k in range(1, len(u)):
        ident.update(tuple(u[k - 1]), tuple(y[k]), dt)
    assert ident.identified and ident.tau_s == 0.6


def test_the_identified_lag_moves_no_faster_than_its_rate_limit():
    dt = 0.01
    u, y = _lagged_response(0.1, dt, 1500)
    ident = LagIdentifier(0.5, 0.05, 0.6, window_s=5.0, tau_rate=0.02, min_excitation_deg=1.0)
    taus = []
    for k in range(1, len(u)):
        taus.append(ident.update(tuple(u[k - 1]), tuple(y[k]), dt))
    steps = np.abs(np.diff(taus))
    assert steps.max() <= 0.02 * dt + 1e-15
    assert taus[-1] < 0.5                     # it did move, at that rate


def test_the_lag_compensation_identifies_from_attitudes_through_the_body_z_axis():
    dt = 0.01
    u, y = _lagged_response(0.2, dt, 6000)
    lc = LagCompensation(0.4, identify=True, tau_rate=0.5)
    for k in range(1, len(u)):
        lc.commanded((0.0, 0.0, 0.0), _tilted(*u[k - 1]), dt)
        lc.observe(_tilted(*y[k]), dt)
    assert body_z_xy(_tilted(0.1, -0.05)) == pytest.approx((0.1, -0.05), abs=1e-12)
    assert lc.tau_s == pytest.approx(0.2, rel=0.05)
    lc.reset()
    assert lc.tau_s == 0.4                    # a new flight starts from the configured value


def test_the_prediction_is_exact_for_a_constant_acceleration():
    # the formula: G terms vanish with no command still to take effect
    p, v, a = (1.0, -2.0, -3.0), (2.5, 0.5, -0.2), (0.7, -1.2, 0.3)
    h = 0.37
    ph, vh = predict_state(p, v, a, (0.0, 0.0, 0.0), h, 0.25)
    assert ph == pytest.approx(tuple(p[i] + v[i] * h + 0.5 * a[i] * h * h for i in range(3)), abs=1e-12)
    assert vh == pytest.approx(tuple(v[i] + a[i] * h for i in range(3)), abs=1e-12)
    # the whole compensator, fed a vehicle that has flown this constant acceleration for 20 s
    # (commanded all along), predicts its state at the horizon (age + tau) to 1e-9
    dt, tau, tau_z, age = 0.01, 0.25, 0.05, 0.03
    lc = LagCompensation(tau, accel_blend_s=0.5, thrust_tau_s=tau_z)
    for k in range(2001):
        t = k * dt
        pk = tuple(p[i] + v[i] * t + 0.5 * a[i] * t * t for i in range(3))
        vk = tuple(v[i] + a[i] * t for i in range(3))
        got_p, got_v = lc.predict(pk, vk, age, dt)
        lc.commanded(a, (1.0, 0.0, 0.0, 0.0), dt)
    # the horizontal axes to the attitude's lag, the vertical one to the thrust's
    assert lc.horizon_s == pytest.approx(age + tau) and lc.horizon_z_s == pytest.approx(age + tau_z)
    th = (t + age + tau,) * 2 + (t + age + tau_z,)
    assert got_p == pytest.approx(tuple(p[i] + v[i] * th[i] + 0.5 * a[i] * th[i] ** 2 for i in range(3)), abs=1e-9)
    assert got_v == pytest.approx(tuple(v[i] + a[i] * th[i] for i in range(3)), abs=1e-9)


def test_the_prediction_follows_the_lag_model_of_a_command_step():
    # a step of the command from rest: v(h) = (a_c - a_m) G_1(h), with G_1 the lag's integral
    tau, h = 0.3, 0.4
    g1, g2 = horizon_gains(h, tau)
    # the closed forms, integrated numerically
    s = np.linspace(0.0, h, 200001)
    ramp = 1.0 - np.exp(-s / tau)
    assert g1 == pytest.approx(np.trapezoid(ramp, s), rel=1e-6)
    inner = np.concatenate([[0.0], np.cumsum(0.5 * (ramp[1:] + ramp[:-1]) * np.diff(s))])
    assert g2 == pytest.approx(np.trapezoid(inner, s), rel=1e-6)
    assert horizon_gains(1e-6, tau) == pytest.approx((1e-12 / (2 * tau), 1e-18 / (6 * tau)), rel=1e-3)


def test_the_lead_is_jerk_times_tau_and_the_reference_moves_to_the_horizon():
    jerk = (0.6, -0.3, 0.1)
    p, v, a = (5.0, 0.0, -2.0), (0.0, 2.5, -0.25), (-1.25, 0.0, 0.0)
    # lead alone: a_ref + tau j, p and v untouched
    # (horizontal: the attitude's tau; vertical: the thrust's)
    lc = LagCompensation(0.27, predict=False, lead=True, thrust_tau_s=0.04)
    rp, rv, ra = lc.reference(p, v, a, jerk)
    taus = (0.27, 0.27, 0.04)
    assert rp == p and rv == v
    assert ra == pytest.approx(tuple(a[i] + taus[i] * jerk[i] for i in range(3)), abs=1e-15)
    assert lc.lead_f == pytest.approx(tuple(taus[i] * jerk[i] for i in range(3)), abs=1e-15)
    # no lead: the feed-forward as it is
    assert LagCompensation(0.27, predict=False, lead=False).reference(p, v, a, jerk)[2] == a
    # with the prediction: the reference's Taylor series at the instant the state is predicted
    # to, which is the state's horizon (age + tau) after the sample and tau after the step: the
    # reference is the step's own, the sample 0.02 s older (the age is not counted twice)
    lc = LagCompensation(0.27, predict=True, lead=True)
    lc.predict(p, v, 0.02, 0.01)
    assert lc.horizon_s == pytest.approx(0.29) and lc.horizon_z_s == pytest.approx(0.07)
    hs = (lc.horizon_ref_s, lc.horizon_ref_s, lc.horizon_ref_z_s)
    assert hs[0] == pytest.approx(0.27) and hs[2] == pytest.approx(0.05)
    rp, rv, ra = lc.reference(p, v, a, jerk)
    assert rp == pytest.approx(tuple(p[i] + v[i] * hs[i] + a[i] * hs[i] ** 2 / 2 + jerk[i] * hs[i] ** 3 / 6
                                     for i in range(3)), abs=1e-12)
    assert rv == pytest.approx(tuple(v[i] + a[i] * hs[i] + jerk[i] * hs[i] ** 2 / 2 for i in range(3)), abs=1e-12)
    assert ra == pytest.approx(tuple(a[i] + jerk[i] * hs[i] for i in range(3)), abs=1e-12)


def test_the_trajectories_jerk_is_the_derivative_of_their_acceleration():
    from companion import config

    for name in ("spiral", "circle", "figure8", "hover", "spiral-paper"):
        traj = config.load_trajectory(name)
        for t in (0.3, 1.1, 1.9, 7.5, 23.0):           # in the ramp and after it
            d = 1e-4
            fd = (np.asarray(traj.sample(t + d).a) - np.asarray(traj.sample(t - d).a)) / (2 * d)
            assert np.asarray(traj.jerk_f(t)) == pytest.approx(fd, abs=1e-6), (name, t)


def test_the_transitions_jerk_is_the_derivative_of_its_acceleration():
    from companion.service.transition import QuinticTransition

    tr = QuinticTransition(np.zeros(3), np.zeros(3), np.zeros(3), 0.0, np.array([3.0, -1.0, -2.0]),
                           np.array([0.0, 1.0, 0.0]), np.array([-0.5, 0.0, 0.0]), 0.5, 4.0)
    for t in (0.1, 1.3, 2.9, 3.9):
        d = 1e-5
        fd = (np.asarray(tr.sample(t + d).a) - np.asarray(tr.sample(t - d).a)) / (2 * d)
        assert np.asarray(tr.jerk_f(t)) == pytest.approx(fd, abs=1e-5)
    assert tr.jerk_f(5.0) == (0.0, 0.0, 0.0)


def test_bad_parameters_are_refused():
    from companion.core.errors import ParameterError

    for kw in (dict(tau_s=0.0), dict(tau_s=0.9), dict(tau_s=0.2, tau_min_s=0.3),
               dict(tau_s=0.2, horizon_tau=-1.0), dict(tau_s=0.2, accel_blend_s=0.0),
               dict(tau_s=float("nan"))):
        tau = kw.pop("tau_s")
        with pytest.raises(ParameterError):
            LagCompensation(tau, **kw)


# -- in the flight step -----------------------------------------------------------------------

def _step(lag):
    from companion import config
    from companion.core import controllers
    from companion.core.position_loop import PositionLoop
    from companion.service import setpoint as sp
    from companion.service.step import ControlStep

    gains = config.load_gains("z410-fopid-splane", rate_pos_hz=100.0, rate_att_hz=100.0)
    veh = config.load_vehicle("z410")
    ctl = controllers.build(gains["position"], 0.01, 3)
    loop = PositionLoop(ctl, veh.mass_kg, veh.g, math.radians(35.0), 1.0, 40.0)
    return ControlStep(loop, veh.mass_kg, veh.g, sp.Limits(math.radians(35.0), 0.08, 0.9), lag=lag)


def _snap(p, v, q=(1.0, 0.0, 0.0, 0.0)):
    from companion.service.telemetry import Snapshot

    return Snapshot(p=np.array(p, float), v=np.array(v, float), position_rx_s=0.0,
                    q=np.array(q, float), omega=np.zeros(3), attitude_rx_s=0.0, acc_up=0.0)


def test_the_step_with_the_lead_alone_is_the_step_without_it_given_a_ref_plus_tau_jerk():
    from companion.service.step import Reference

    with_lag = _step(LagCompensation(0.3, predict=False, lead=True))
    without = _step(None)
    for k in range(50):
        t = 0.01 * k
        p = (5.0 * math.cos(0.5 * t), 5.0 * math.sin(0.5 * t), -2.0)
        v = (-2.5 * math.sin(0.5 * t), 2.5 * math.cos(0.5 * t), 0.0)
        a = (-1.25 * math.cos(0.5 * t), -1.25 * math.sin(0.5 * t), 0.0)
        j = (0.625 * math.sin(0.5 * t), -0.625 * math.cos(0.5 * t), 0.0)
        snap = _snap((p[0] + 0.1, p[1] - 0.05, p[2]), (v[0] * 0.9, v[1], 0.01))
        s1, i1 = with_lag.compute(snap, Reference(p, v, a, 0.0, t, j), 0.45, 0.01, 0.02)
        a_led = (a[0] + 0.3 * j[0], a[1] + 0.3 * j[1], a[2] + 0.05 * j[2])
        s2, _ = without.compute(snap, Reference(p, v, a_led, 0.0, t), 0.45, 0.01)
        assert s1.q == pytest.approx(s2.q, abs=1e-12) and s1.thrust_norm == pytest.approx(s2.thrust_norm, abs=1e-12)
        assert i1.lag[1] == 0.3 and i1.lag[2:] == pytest.approx((0.3 * j[0], 0.3 * j[1], 0.05 * j[2]), abs=1e-15)


def test_the_step_with_the_prediction_logs_its_horizon_and_the_recorder_has_the_columns():
    from companion.service import recorder as rec
    from companion.service.step import Reference

    step = _step(LagCompensation(0.25, predict=True, lead=True, delay_s=0.01))
    ref = Reference((0.0, 0.0, -2.0), (1.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, 1.0, (0.0, 0.0, 0.0))
    setp, info = step.compute(_snap((0.0, 0.0, -2.0), (1.0, 0.0, 0.0)), ref, 0.45, 0.01, 0.04)
    assert info.lag[0] == pytest.approx(0.04 + 0.01 + 0.25) and info.lag[1] == 0.25
    cols = rec.columns(("p", "i", "d", "s"), lag=True)
    names = rec.header(cols)
    assert names[-5:] == ["lag_horizon_s", "lag_tau_s", "lag_lead_x_m_s2", "lag_lead_y_m_s2",
                          "lag_lead_z_m_s2"]
    assert "lag_tau_s" not in rec.header(rec.columns(("p", "i", "d", "s")))
    row = rec.row_values(cols, rec.Row(0.0, 4, True, _snap((0.0, 0.0, -2.0), (1.0, 0.0, 0.0)),
                                       setp, info, 0.45, 0.0, 0.0, 0.0, 0.0))
    assert len(row) == len(names) and row[-4] == 0.25


def test_the_simulator_runs_with_the_lag_compensation_and_is_unchanged_without_it():
    from companion import scenario as sc

    s = sc.load_scenario("spiral", "z410", "z410-fopid-splane", "none")
    r0 = sc.run_scenario(s, duration_s=3.0)
    r_none = sc.run_scenario(s, duration_s=3.0, lag_compensation=None)
    assert r0.metrics.iae_total == r_none.metrics.iae_total and r0.lag_compensation == {}
    lc = LagCompensation(0.1, identify=True)
    r1 = sc.run_scenario(s, duration_s=3.0, lag_compensation=lc)
    assert np.isfinite(r1.metrics.iae_total) and r1.metrics.iae_total != r0.metrics.iae_total
    assert r1.lag_compensation["lag_horizon_s"] == pytest.approx(np.full(len(r1.t), 0.1))


# -- settings ---------------------------------------------------------------------------------

def _settings_file(tmp_path, mutate):
    data = yaml.safe_load((REPO / "configs" / "companion.yaml").read_text())
    mutate(data["outer_loop"]["lag_compensation"])
    p = tmp_path / "settings.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


def test_the_shipped_settings_build_it_only_when_switched_on(tmp_path):
    from companion.service import settings as st

    data = st.load()
    # shipped on since issue 9 (README, docs/design.md "Issue 9 closed"); a file saying off is off
    assert data["outer_loop"]["lag_compensation"]["enabled"] is True
    assert isinstance(st.lag_compensation(data), LagCompensation)
    assert st.lag_compensation(data, "off") is None
    off = st.load(_settings_file(tmp_path, lambda d: d.update(enabled=False)))
    assert st.lag_compensation(off) is None
    lc = st.lag_compensation(data, "on")
    assert isinstance(lc, LagCompensation)
    assert lc.tau_s == data["outer_loop"]["lag_compensation"]["attitude_tau_s"]
    on = st.load(_settings_file(tmp_path, lambda d: d.update(enabled=True, attitude_tau_s=0.3)))
    assert st.lag_compensation(on).tau_s == 0.3 and st.lag_compensation(on, "off") is None
    # an absent section is all defaults: off
    data = yaml.safe_load((REPO / "configs" / "companion.yaml").read_text())
    data.pop("outer_loop")
    p = tmp_path / "no-section.yaml"
    p.write_text(yaml.safe_dump(data))
    assert st.lag_compensation(st.load(p)) is None


@pytest.mark.parametrize("mutate,key", [
    (lambda d: d.update(attitude_tau=0.2), "outer_loop.lag_compensation.attitude_tau"),
    (lambda d: d.update(enabled="yes"), "outer_loop.lag_compensation.enabled"),
    (lambda d: d.update(attitude_tau_s=5.0), "outer_loop.lag_compensation.attitude_tau_s"),
    (lambda d: d.update(horizon_tau=-0.5), "outer_loop.lag_compensation.horizon_tau"),
    (lambda d: d.update(rate_filter_s="none"), "outer_loop.lag_compensation.rate_filter_s"),
    (lambda d: d.update(identify_delay="yes"), "outer_loop.lag_compensation.identify_delay"),
    (lambda d: d.update(delay_predict=0), "outer_loop.lag_compensation.delay_predict"),
    (lambda d: d.update(delay_max_s=2.0), "outer_loop.lag_compensation.delay_max_s"),
    (lambda d: d.update(delay_rate=-0.1), "outer_loop.lag_compensation.delay_rate"),
])
def test_a_wrong_key_is_refused_by_name(tmp_path, mutate, key):
    from companion.service import settings as st

    with pytest.raises(ConfigError) as e:
        st.load(_settings_file(tmp_path, mutate))
    assert e.value.key == key


def test_bounds_out_of_order_are_refused_when_it_is_on(tmp_path):
    from companion.service import settings as st

    data = st.load(_settings_file(tmp_path, lambda d: d.update(attitude_tau_s=0.9, tau_max_s=0.6)))
    with pytest.raises(ConfigError) as e:
        st.lag_compensation(data, "on")
    assert e.value.key == "outer_loop.lag_compensation.attitude_tau_s"
    assert st.lag_compensation(data, "off") is None
    data = st.load(_settings_file(tmp_path, lambda d: d.update(tau_min_s=0.5, tau_max_s=0.4)))
    with pytest.raises(ConfigError) as e:
        st.lag_compensation(data, "on")
    assert e.value.key == "outer_loop.lag_compensation.tau_min_s"
    # the identified delay starts inside its bound
    data = st.load(_settings_file(tmp_path, lambda d: d.update(identify_delay=True, delay_s=0.4,
                                                               delay_max_s=0.2)))
    with pytest.raises(ConfigError) as e:
        st.lag_compensation(data, "on")
    assert e.value.key == "outer_loop.lag_compensation.delay_s"


def test_the_measured_round_trip_and_its_split_come_from_the_settings(tmp_path):
    from companion.service import settings as st

    lc = st.lag_compensation(st.load(_settings_file(tmp_path, lambda d: d.update(
        link_rtt="measured", uplink_share=0.3))), "on")
    assert lc.measured_rtt and lc.uplink_share == 0.3
    lc = st.lag_compensation(st.load(_settings_file(tmp_path, lambda d: d.update(link_rtt="off"))), "on")
    assert not lc.measured_rtt
    # settings from before the keys (a flight's meta.json): not measured, the even split
    data = st.load(_settings_file(tmp_path, lambda d: d.update(link_rtt="off")))
    for key in ("link_rtt", "uplink_share"):
        del data["outer_loop"]["lag_compensation"][key]
    lc = st.lag_compensation(data, "on")
    assert not lc.measured_rtt and lc.uplink_share == 0.5


@pytest.mark.parametrize("mutate,key", [
    (lambda d: d.update(predict=1), "outer_loop.lag_compensation.predict"),
    (lambda d: d.update(tau_min_s=0.5, tau_max_s=0.4), "outer_loop.lag_compensation.tau_min_s"),
    (lambda d: d.update(link_rtt="sometimes"), "outer_loop.lag_compensation.link_rtt"),
    (lambda d: d.update(uplink_share=1.5), "outer_loop.lag_compensation.uplink_share"),
])
def test_companion_fly_exits_2_with_one_line_for_a_wrong_key(tmp_path, mutate, key):
    path = _settings_file(tmp_path, mutate)
    env = dict(os.environ, PYTHONPATH=str(REPO))
    r = subprocess.run([sys.executable, "-m", "companion", "fly", "--config", str(path),
                        "--lag-compensation", "on", "--connect", "udpin://127.0.0.1:9"],
                       cwd=str(REPO), env=env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and str(path) in lines[0] and key in lines[0]
    assert "Traceback" not in r.stderr


def test_the_flag_is_refused_with_a_value_other_than_on_or_off(tmp_path):
    env = dict(os.environ, PYTHONPATH=str(REPO))
    r = subprocess.run([sys.executable, "-m", "companion", "fly", "--lag-compensation", "maybe",
                        "--connect", "udpin://127.0.0.1:9"], cwd=str(REPO), env=env,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "--lag-compensation" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.parametrize("horizon_tau", [0.0, 1.0])
def test_a_vehicle_on_the_reference_seen_through_aged_telemetry_has_no_predicted_error(horizon_tau):
    # GIVEN a vehicle flying exactly on a constant-velocity reference, its telemetry 0.03 s old:
    # the sample is where the reference was 0.03 s before the step
    dt, age, v = 0.01, 0.03, (2.5, -1.0, 0.25)
    lc = LagCompensation(0.25, predict=True, lead=False, horizon_tau=horizon_tau)
    for k in range(300):
        t = k * dt
        sample = tuple(v[i] * (t - age) for i in range(3))
        pp, vv = lc.predict(sample, v, age, dt)
        rp, rv, _ = lc.reference(tuple(v[i] * t for i in range(3)), v, (0.0, 0.0, 0.0), None)
        lc.commanded((0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), dt)
    # THEN the error the controller is given is zero: state and reference at one instant (the
    # age counted once; counting it in the reference too made the error v * age, 7.5 cm here)
    assert rp == pytest.approx(pp, abs=1e-9) and rv == pytest.approx(vv, abs=1e-9)


def test_the_lead_is_delay_plus_tau_times_jerk_whatever_the_horizon():
    jerk = (0.6, -0.3, 0.1)
    p, v, a = (5.0, 0.0, -2.0), (0.0, 2.5, -0.25), (-1.25, 0.0, 0.0)
    for horizon_tau in (0.0, 0.5, 1.0):
        # (the whole delay the uplink's: the setpoint takes effect 0.02 s after it is sent)
        lc = LagCompensation(0.27, predict=True, lead=True, horizon_tau=horizon_tau, delay_s=0.02,
                             thrust_tau_s=0.04, uplink_share=1.0)
        lc.predict(p, v, 0.015, 0.01)
        ra = lc.reference(p, v, a, jerk)[2]
        lead = (0.29, 0.29, 0.06)
        assert ra == pytest.approx(tuple(a[i] + lead[i] * jerk[i] for i in range(3)), abs=1e-12)


@pytest.mark.parametrize("horizon_tau", [0.0, 1.0])
@pytest.mark.parametrize("d_up,d_down,delay_s", [(0.03, 0.05, 0.0), (0.05, 0.05, 0.02),
                                                 (0.0, 0.08, 0.0), (0.08, 0.0, 0.01)])
def test_on_a_link_the_state_and_the_reference_meet_when_the_setpoint_takes_effect(
        horizon_tau, d_up, d_down, delay_s):
    # GIVEN a vehicle flying exactly on a constant-velocity reference, its telemetry 0.02 s old
    # after it arrived and d_down older than that (the downlink), its setpoints taking effect d_up
    # after they are sent; the link's round trip measured as d_up + d_down less the delay_s that
    # the configuration adds, the split known
    dt, age, tau, v = 0.01, 0.02, 0.25, (2.5, -1.0, 0.25)
    rtt = d_up + d_down - delay_s
    lc = LagCompensation(tau, predict=True, lead=True, horizon_tau=horizon_tau, delay_s=delay_s,
                         uplink_share=d_up / (d_up + d_down), thrust_tau_s=0.05, measured_rtt=True)
    jerk = (0.4, 0.0, -0.2)
    for k in range(200):
        t = k * dt
        sample = tuple(v[i] * (t - age - d_down) for i in range(3))
        pp, vv = lc.predict(sample, v, age, dt, rtt)
        rp, rv, _ = lc.reference(tuple(v[i] * t for i in range(3)), v, (0.0, 0.0, 0.0), None)
        lc.commanded((0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), dt)
    # THEN both are at one instant, d_up (and horizon_tau tau) after the step: no error
    assert rp == pytest.approx(pp, abs=1e-9) and rv == pytest.approx(vv, abs=1e-9)
    ahead = (d_up + horizon_tau * tau, d_up + horizon_tau * tau, d_up + horizon_tau * 0.05)
    assert rp == pytest.approx(tuple(v[i] * (t + ahead[i]) for i in range(3)), abs=1e-9)
    assert lc.delay_used_s == pytest.approx(d_up + d_down) and lc.downlink_s == pytest.approx(d_down)
    # and the lead is the uplink's share and the lag, not the round trip
    ra = lc.reference(rp, rv, (0.0, 0.0, 0.0), jerk)[2]
    assert ra == pytest.approx(((d_up + tau) * 0.4, 0.0, -(d_up + 0.05) * 0.2), abs=1e-12)


def _settle(lc, rtt, n=400, dt=0.01):
    for _ in range(n):
        lc.predict((0.0,) * 3, (1.0, 0.0, 0.0), 0.0, dt, rtt)


def test_the_measured_round_trip_is_split_evenly_by_default_and_bounded():
    # (since 2026-12-18 the round trip in use approaches the measured one at RTT_RATE s per s
    # and holds when there is none; this test asserted the jump to it, and to delay_s on nan)
    lc = LagCompensation(0.2, horizon_tau=0.0, delay_s=0.01, measured_rtt=True)
    _settle(lc, 0.1)
    assert lc.delay_used_s == pytest.approx(0.11) and lc.downlink_s == pytest.approx(0.055)
    assert lc.horizon_s == pytest.approx(0.11) and lc.horizon_ref_s == pytest.approx(0.055)
    for nothing in (math.nan, -1.0, 0.0):          # no round trip measured: the last one held
        lc.predict((0.0,) * 3, (1.0, 0.0, 0.0), 0.0, 0.01, nothing)
        assert lc.delay_used_s == pytest.approx(0.11)
    _settle(lc, 7.0)                                 # a stalled answer: bounded
    assert lc.delay_used_s == pytest.approx(0.01 + MAX_RTT_S)
    fresh = LagCompensation(0.2, horizon_tau=0.0, delay_s=0.01, measured_rtt=True)
    fresh.predict((0.0,) * 3, (1.0, 0.0, 0.0), 0.0, 0.01, math.nan)   # none yet: delay_s alone
    assert fresh.delay_used_s == pytest.approx(0.01)


@pytest.mark.parametrize("then", [math.nan, 0.5, 0.0001])
def test_the_round_trip_in_use_never_jumps_so_neither_does_the_predicted_state(then):
    # GIVEN a vehicle at 3 m/s on a link measured at 0.3 s round trip, settled
    from companion.core.lag_compensation import RTT_RATE
    dt, v = 0.01, (3.0, 0.0, 0.0)
    lc = LagCompensation(0.25, horizon_tau=0.0, measured_rtt=True)
    for _ in range(400):
        lc.predict((0.0,) * 3, v, 0.02, dt, 0.3)
    assert lc.delay_used_s == pytest.approx(0.3)
    p0 = lc.predict((0.0,) * 3, v, 0.02, dt, 0.3)[0][0]
    # WHEN the estimate goes away (answers stopped) or moves at once to another value
    p1 = lc.predict((0.0,) * 3, v, 0.02, dt, then)[0][0]
    # THEN the round trip in use moves by at most RTT_RATE dt, and the predicted state by v that
    # (it moved by v d_down, 0.45 m, in one step before): where there is none it holds
    assert abs(lc.delay_used_s - 0.3) <= RTT_RATE * dt + 1e-12
    assert abs(p1 - p0) <= v[0] * RTT_RATE * dt + 1e-9
    if math.isnan(then):
        assert lc.delay_used_s == pytest.approx(0.3)


def test_with_delay_predict_the_history_reaches_the_longest_measured_round_trip():
    from companion.core.lag_compensation import MAX_AGE_S
    dt = 0.01
    lc = LagCompensation(0.25, delay_predict=True, measured_rtt=True)
    for _ in range(int((MAX_AGE_S + MAX_RTT_S) / dt) + 50):
        lc.commanded((1.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), dt)
    assert len(lc._hist) * dt >= MAX_AGE_S + MAX_RTT_S


    off = LagCompensation(0.2, horizon_tau=0.0, delay_s=0.01)    # not measured: unused
    off.predict((0.0,) * 3, (1.0, 0.0, 0.0), 0.0, 0.01, 0.1)
    assert off.delay_used_s == pytest.approx(0.01)
    ident = LagCompensation(0.2, identify_delay=True, delay_s=0.04, measured_rtt=True)
    ident.predict((0.0,) * 3, (1.0, 0.0, 0.0), 0.0, 0.01, 0.1)   # identified: the measured unused
    assert ident.delay_used_s == pytest.approx(0.04)
    with pytest.raises(ParameterError, match="uplink_share"):
        LagCompensation(0.2, uplink_share=1.5)


# ------------------------------------------------------------------------------------------------
# the delay in front of the lag (a link's round trip the telemetry age does not show)

def _delayed_response(delay_s: float, tau_s: float, dt: float, n: int, noise: float = 0.0):
    """The command of :func:`_lagged_response` and the first-order response to it delayed by
    ``delay_s`` (a whole number of steps)."""
    u, _ = _lagged_response(tau_s, dt, n)
    k_d = int(round(delay_s / dt))
    ud = np.concatenate([np.repeat(u[:1], k_d, axis=0), u[:len(u) - k_d]])
    y = np.zeros_like(u)
    y[0] = u[0]
    a = -math.expm1(-dt / tau_s)
    for k in range(1, n):
        y[k] = y[k - 1] + a * (ud[k - 1] - y[k - 1])
    rng = np.random.default_rng(5)
    return u, y + noise * rng.normal(size=y.shape)


@pytest.mark.parametrize("true_delay", [0.0, 0.05, 0.1, 0.17])
def test_the_delay_identification_recovers_a_known_delay(true_delay):
    # GIVEN 60 s of commanded tilt and the lagged response to it, delayed by a known round trip
    dt, tau = 0.01, 0.2
    u, y = _delayed_response(true_delay, tau, dt, 6000, noise=0.002)
    ident = DelayIdentifier(0.0, 0.3, window_s=10.0, delay_rate=0.5, min_excitation_deg=1.0)
    # WHEN it is identified step by step (the command sent last step, the tilt measured now)
    for k in range(1, len(u)):
        ident.update(tuple(u[k - 1]), tuple(y[k]), tau, dt)
    # THEN the estimate is the true delay within 10 ms, starting from 0
    assert ident.identified
    assert ident.delay_s == pytest.approx(true_delay, abs=0.01)


def test_the_delay_estimate_is_bounded_rate_limited_and_kept_without_excitation():
    dt, tau = 0.01, 0.2
    ident = DelayIdentifier(0.04, 0.15, window_s=5.0, delay_rate=0.02, min_excitation_deg=1.0)
    for _ in range(3000):                                 # hover: nothing to identify
        ident.update((0.001, 0.0), (0.001, 0.0), tau, dt)
    assert not ident.identified and ident.delay_s == 0.04
    u, y = _delayed_response(0.28, tau, dt, 4000)          # beyond the bound
    delays = [ident.update(tuple(u[k - 1]), tuple(y[k]), tau, dt) for k in range(1, len(u))]
    assert np.abs(np.diff(delays)).max() <= 0.02 * dt + 1e-15
    assert ident.identified and ident.delay_s == 0.15
    ident.reset()
    assert ident.delay_s == 0.04 and not ident.identified


def test_the_lag_compensation_identifies_the_delay_from_attitudes_and_uses_it():
    dt, tau = 0.01, 0.2
    u, y = _delayed_response(0.1, tau, dt, 6000)
    # (the whole delay taken as the uplink's: the lead is then the whole of it)
    lc = LagCompensation(tau, identify_delay=True, delay_rate=0.5, horizon_tau=0.0, uplink_share=1.0)
    for k in range(1, len(u)):
        lc.commanded((0.0, 0.0, 0.0), _tilted(*u[k - 1]), dt)
        lc.observe(_tilted(*y[k]), dt)
    assert lc.delay_now_s == pytest.approx(0.1, abs=0.01)
    lc.predict((0.0,) * 3, (0.0,) * 3, 0.02, dt)
    assert lc.horizon_s == pytest.approx(0.02 + lc.delay_now_s)      # horizon_tau 0: age + delay
    _, _, a = lc.reference((0.0,) * 3, (0.0,) * 3, (0.0,) * 3, (1.0, 0.0, 0.0))
    assert a[0] == pytest.approx(lc.delay_now_s + tau)               # the lead: (delay + tau) j
    lc.reset()
    assert lc.delay_now_s == 0.0


def test_the_rollout_predicts_the_vehicle_that_flies_the_commands_in_flight():
    # GIVEN a vehicle whose acceleration is the first-order response (tau) to the commands sent
    # ``delay`` earlier, seen through telemetry ``age`` old, under a constant unknown force
    dt, tau, delay, age = 0.01, 0.2, 0.1, 0.03
    force = (0.3, -0.2, 0.1)
    n = 1500
    t = np.arange(n) * dt
    cmd = np.stack([1.5 * np.sin(2.1 * t), np.sign(np.sin(0.8 * t)), 0.3 * np.cos(1.7 * t)], 1)
    k_d = int(round(delay / dt))
    a_mod = np.zeros((n, 3))
    al = -math.expm1(-dt / tau)
    alz = -math.expm1(-dt / 0.05)
    for k in range(1, n):          # the model's response to the commands up to step k - 1
        a_mod[k] = a_mod[k - 1] + np.array([al, al, alz]) * (cmd[k - 1] - a_mod[k - 1])
    acc = np.concatenate([np.zeros((k_d, 3)), a_mod[:n - k_d]]) + force  # the vehicle's
    v = np.concatenate([np.zeros((1, 3)), np.cumsum(acc[:-1] * dt, 0)])
    p = np.concatenate([np.zeros((1, 3)), np.cumsum(v[:-1] * dt + 0.5 * acc[:-1] * dt * dt, 0)])
    k_age = int(round(age / dt))
    lc = LagCompensation(tau, delay_predict=True, delay_s=delay, accel_blend_s=0.3, horizon_tau=0.0)
    off = LagCompensation(tau, delay_s=delay, accel_blend_s=0.3, horizon_tau=0.0)
    err_on, err_off = [], []
    for k in range(k_age + 1, n - k_d):
        seen = (tuple(p[k - k_age]), tuple(v[k - k_age]))
        # WHEN it predicts, the state is age old and the setpoint takes effect delay later
        got = lc.predict(*seen, age, dt)
        ref = off.predict(*seen, age, dt)
        lc.commanded(tuple(cmd[k]), (1.0, 0.0, 0.0, 0.0), dt)
        off.commanded(tuple(cmd[k]), (1.0, 0.0, 0.0, 0.0), dt)
        if k > 600:
            err_on.append(np.array(got[1]) - v[k + k_d])
            err_off.append(np.array(ref[1]) - v[k + k_d])
    # THEN its velocity is the one the vehicle will have, far closer than without the rollout
    rms_on = np.sqrt((np.array(err_on) ** 2).mean(0))
    rms_off = np.sqrt((np.array(err_off) ** 2).mean(0))
    assert (rms_on < 0.02).all() and (rms_on < 0.2 * rms_off).all()
