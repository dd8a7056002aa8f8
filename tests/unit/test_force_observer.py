"""The external-force observer (companion/core/force_observer.py): it recovers eq. 7's unmodelled
force on a point mass and on the core's quadrotor model, keeps to its bound and rate limit, holds
while frozen, starts again on reset; and how the flight step, the simulator and the settings use it."""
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
from companion.core.force_observer import ForceObserver, ForceObserverConfig, thrust_accel

REPO = Path(__file__).resolve().parents[2]
G = 9.80665
DT = 0.01


def _point_mass(obs, force, seconds, thrust=lambda t: (0.3 * math.sin(2.0 * t), -0.2, -G),
                frozen=lambda t: False, v0=(0.0, 0.0, 0.0)):
    """Fly a point mass v' = a_T + g e_z + d(t, v) (eq. 7 divided by m) with exact integration of
    each step's constant acceleration; the observer sees the velocity and the thrust acceleration
    that acted over the last step. Returns the estimates and the true forces, one row per step."""
    v = list(v0)
    a_prev = None
    est, true = [], []
    for k in range(int(round(seconds / DT))):
        t = k * DT
        d = force(t, v)
        if a_prev is not None:
            est.append(obs.update(*v, *a_prev, DT, frozen=frozen(t)))
        else:
            est.append(obs.update(*v, 0.0, 0.0, 0.0, DT))      # anchors only
        true.append(d)
        a = thrust(t)
        v = [v[0] + (a[0] + d[0]) * DT, v[1] + (a[1] + d[1]) * DT, v[2] + (a[2] + G + d[2]) * DT]
        a_prev = a
    return np.array(est), np.array(true)


def test_a_constant_force_is_recovered_to_1e_6_within_4_time_constants_of_settling():
    # GIVEN a constant wind-like force and a 1 Hz observer (time constant 0.16 s)
    obs = ForceObserver(1.0, 10.0, 100.0, vertical=True)
    force = (1.2, -0.7, 0.4)
    # WHEN it flies 5 s
    est, true = _point_mass(obs, lambda t, v: force, 5.0)
    # THEN the estimate is the force (first order: e^-2pi*5 is nothing)
    np.testing.assert_allclose(est[-1], force, atol=1e-6)
    assert obs.active and not obs.frozen


def test_a_velocity_proportional_drag_is_recovered_to_the_lag_of_a_first_order_filter():
    # GIVEN linear drag d = -K/m v (SIH's 1.0 N s/m on 1 kg) while the thrust turns the vehicle on
    # a circle at 0.5 rad/s (2.5 m/s: the drag turns with the velocity)
    k_m = 1.0
    w, r = 0.5, 5.0

    def thrust(t):
        # centripetal plus the drag's cancellation along the circle's velocity
        vx, vy = -r * w * math.sin(w * t), r * w * math.cos(w * t)
        ax, ay = -r * w * w * math.cos(w * t), -r * w * w * math.sin(w * t)
        return (ax + k_m * vx, ay + k_m * vy, -G)

    obs = ForceObserver(1.0, 10.0, 100.0, vertical=True)
    est, true = _point_mass(obs, lambda t, v: (-k_m * v[0], -k_m * v[1], -k_m * v[2]), 20.0,
                            thrust=thrust, v0=(0.0, r * w, 0.0))
    # THEN after settling the error is the first-order lag of a force turning at w: |d| w / (2 pi f_b)
    lag = 2.5 * w / (2.0 * math.pi * 1.0)
    err = np.linalg.norm(est[500:] - true[500:], axis=1)
    assert err.max() < 1.1 * lag                  # 0.20 m/s^2 of a 2.5 m/s^2 drag
    # and at 3 Hz a third of it
    obs3 = ForceObserver(3.0, 10.0, 100.0, vertical=True)
    est3, true3 = _point_mass(obs3, lambda t, v: (-k_m * v[0], -k_m * v[1], -k_m * v[2]), 20.0,
                              thrust=thrust, v0=(0.0, r * w, 0.0))
    assert np.linalg.norm(est3[500:] - true3[500:], axis=1).max() < 1.1 * lag / 3.0


def test_the_estimate_keeps_to_its_bound():
    # GIVEN a force of 10 m/s^2 and a bound of 3 m/s^2
    obs = ForceObserver(2.0, 3.0, 1000.0, vertical=True)
    est, _ = _point_mass(obs, lambda t, v: (8.0, 6.0, 0.0), 5.0)
    norms = np.linalg.norm(est, axis=1)
    # THEN its norm never exceeds the bound, and sits on it, in the force's direction
    assert norms.max() <= 3.0 + 1e-12
    np.testing.assert_allclose(est[-1], (2.4, 1.8, 0.0), atol=1e-9)


def test_the_estimate_moves_no_faster_than_its_rate_limit():
    # GIVEN a step of force 4 m/s^2 and a rate limit of 2 m/s^3
    obs = ForceObserver(5.0, 10.0, 2.0, vertical=True)
    est, _ = _point_mass(obs, lambda t, v: (0.0, 0.0, 0.0) if t < 1.0 else (4.0, 0.0, -3.0), 6.0)
    steps = np.linalg.norm(np.diff(est, axis=0), axis=1)
    # THEN no step moves it by more than 2 m/s^3 * dt, it needed 2.5 s for 5 m/s^2, and got there
    assert steps.max() <= 2.0 * DT + 1e-12
    assert np.linalg.norm(est[int(3.4 / DT)]) < 5.0 - 0.1
    np.testing.assert_allclose(est[-1], (4.0, 0.0, -3.0), atol=1e-3)


def test_frozen_it_holds_its_value_and_afterwards_does_not_jump_from_what_happened_meanwhile():
    # GIVEN a settled estimate of a 1 m/s^2 force, then 1 s frozen, the force 5 m/s^2 for most of it
    obs = ForceObserver(1.0, 10.0, 100.0, vertical=True)
    est, _ = _point_mass(obs, lambda t, v: (5.0, 0.0, 0.0) if 5.0 <= t < 5.9 else (1.0, 0.0, 0.0),
                         7.0, frozen=lambda t: 5.0 <= t < 6.0)
    held = est[int(5.0 / DT):int(6.0 / DT), 0]
    # THEN it holds its value while frozen (no update at all) ...
    assert np.all(held == held[0]) and abs(held[0] - 1.0) < 1e-6
    # ... and the first step after is one ordinary step (the velocity the 5 m/s^2 gave is not an
    # innovation: the prediction was re-anchored on each frozen step)
    assert abs(est[int(6.0 / DT), 0] - 1.0) < 1e-6


def test_reset_forgets_and_the_first_update_after_only_anchors():
    obs = ForceObserver(1.0, 10.0, 100.0, vertical=True)
    _point_mass(obs, lambda t, v: (1.0, 2.0, 3.0), 3.0)
    assert obs.active and np.linalg.norm(obs.estimate) > 3.0
    obs.reset()
    assert obs.estimate == (0.0, 0.0, 0.0) and not obs.active
    # a velocity far from anything is not an innovation on the first step
    assert obs.update(50.0, -20.0, 3.0, 0.0, 0.0, -G, DT) == (0.0, 0.0, 0.0)
    assert not obs.active


def test_a_non_finite_input_resets_instead_of_poisoning_the_estimate():
    obs = ForceObserver(1.0, 10.0, 100.0, vertical=True)
    _point_mass(obs, lambda t, v: (1.0, 0.0, 0.0), 2.0)
    assert obs.update(math.nan, 0.0, 0.0, 0.0, 0.0, -G, DT) == (0.0, 0.0, 0.0)
    assert not obs.active


def test_without_the_vertical_axis_the_down_estimate_stays_zero():
    obs = ForceObserver(1.0, 10.0, 100.0, vertical=False)
    est, _ = _point_mass(obs, lambda t, v: (0.5, 0.5, 2.0), 5.0)
    assert np.all(est[:, 2] == 0.0)
    np.testing.assert_allclose(est[-1, :2], (0.5, 0.5), atol=1e-6)


@pytest.mark.parametrize("kw", [dict(bandwidth_hz=0.0), dict(bandwidth_hz=math.nan),
                                dict(limit_m_s2=-1.0), dict(rate_limit_m_s3=0.0),
                                dict(bandwidth_hz=True)])
def test_bad_parameters_are_refused(kw):
    args = dict(bandwidth_hz=1.0, limit_m_s2=4.0, rate_limit_m_s3=20.0) | kw
    with pytest.raises(ParameterError):
        ForceObserver(**args)
    with pytest.raises(ParameterError):
        ForceObserverConfig(**args)


def test_thrust_accel_is_the_thrust_along_minus_body_z():
    # level, at hover thrust: g up; rolled 30 deg right: the thrust tilts to +y (east)
    np.testing.assert_allclose(thrust_accel(0.4, 0.4, G, 1.0, 0.0, 0.0, 0.0), (0.0, 0.0, -G), atol=1e-12)
    c, s = math.cos(math.radians(15.0)), math.sin(math.radians(15.0))
    ax, ay, az = thrust_accel(0.8, 0.4, G, 2 * c, 2 * s, 0.0, 0.0)     # not unit: normalised
    assert ax == pytest.approx(0.0, abs=1e-12)
    assert ay == pytest.approx(2 * G * 0.5) and az == pytest.approx(-2 * G * math.cos(math.radians(30)))


# ------------------------------------------------------------------------------------------------
# the core's quadrotor model (companion.core.simulate)
# ------------------------------------------------------------------------------------------------

def _sim(vehicle: str, observer):
    from companion import scenario as sc
    from companion.core import simulate as sim

    s = sc.load_scenario("spiral", vehicle, "z410-fopid-splane", "none")
    return s, sim.simulate(s.vehicle, s.trajectory, s.gains["position"], s.gains["attitude"],
                           s.disturbance_spec, 16.0, rate_pos_hz=s.rate_pos_hz,
                           rate_att_hz=s.rate_att_hz, loop=s.gains["loop"], force_observer=observer)


def test_on_the_core_model_it_recovers_the_drag_and_the_spiral_tracks_better():
    # GIVEN the SIH vehicle (linear drag 1.0 N s/m) on the spiral, with and without the observer
    s, off = _sim("sih", None)
    _, on = _sim("sih", ForceObserverConfig(bandwidth_hz=1.0, vertical=True))
    # THEN off, nothing is estimated; on, the estimate is the model's drag -K v / m within the
    # first-order lag (2.5 m/s^2 turning at 0.5 rad/s, 1 Hz: 0.2 m/s^2) once the spiral runs
    assert np.isnan(off.force_obs).all()
    drag = -np.asarray(s.vehicle.drag_linear) * on.v / s.vehicle.mass_kg
    late = on.t > 6.0
    err = np.linalg.norm(on.force_obs[late] - drag[late], axis=1)
    assert err.max() < 0.25 and np.abs(on.force_obs[late, 2] - drag[late, 2]).max() < 0.02
    # and the spiral's IAE is less than half of what it was
    assert on.metrics.iae_total < 0.5 * off.metrics.iae_total


def test_the_simulator_without_an_observer_is_what_it_was():
    # the paper's reproduction is run without it: off, the same numbers as with no argument
    from companion import scenario as sc

    s = sc.load_scenario("spiral", "z410", "z410-fopid-splane", "none")
    a = sc.run_scenario(s, duration_s=3.0)
    _, b = _sim("z410", None)
    np.testing.assert_array_equal(a.p, b.p[:len(a.p)])


# ------------------------------------------------------------------------------------------------
# the flight step
# ------------------------------------------------------------------------------------------------

def _step(observer):
    from companion.core import controllers
    from companion.core.position_loop import PositionLoop
    from companion.service import setpoint as sp
    from companion.service.step import ControlStep

    ctl = controllers.build({"type": "pid", "kp": 1.0, "ki": 0.0, "kd": 1.0,
                             "output_limit": 20.0}, DT, 3)
    loop = PositionLoop(ctl, 1.4, G, math.radians(35.0), 0.08 * 1.4 * G / 0.4, 0.9 * 1.4 * G / 0.4)
    return ControlStep(loop, 1.4, G, sp.Limits(math.radians(35.0), 0.08, 0.9),
                       force_observer=observer)


_SAMPLES = iter(range(1, 10 ** 9))


def _snap(v=(0.0, 0.0, 0.0)):
    """A new telemetry sample (its own position_count) at rest, level, moving at ``v``."""
    from companion.service.telemetry import Snapshot
    return Snapshot(p=np.zeros(3), v=np.array(v, float), position_rx_s=0.0,
                    q=np.array([1.0, 0.0, 0.0, 0.0]), omega=np.zeros(3), attitude_rx_s=0.0, acc_up=0.0,
                    position_count=next(_SAMPLES))


def _ref():
    from companion.service.step import Reference
    return Reference((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, 0.0)


def test_the_step_learns_and_feeds_only_while_the_autopilot_flies_its_thrust():
    from companion.service.step import OBSERVER_ACTIVE, OBSERVER_OFF

    step = _step(ForceObserver(1.0, 4.0, 100.0, vertical=False))
    plain = _step(None)
    # GIVEN a vehicle drifting east faster each step (a 1 m/s^2 push the thrust does not explain)
    vy = 0.0
    for k in range(300):
        _, info = step.compute(_snap((0.0, vy, 0.0)), _ref(), 0.4, DT, observe=True)
        vy += 1.0 * DT
    # THEN the estimate is the push, fed forward against it (the wanted acceleration leans west)
    assert info.observer_state == OBSERVER_ACTIVE
    assert info.force_f[1] == pytest.approx(1.0, abs=0.05) and info.force_f[2] == 0.0
    _, base = plain.compute(_snap((0.0, vy, 0.0)), _ref(), 0.4, DT)
    assert info.command.accel_f[1] == pytest.approx(base.command.accel_f[1] - info.force_f[1], abs=0.05)
    # WHEN the autopilot does not fly the step's thrust (prestream, HOLD): nothing fed, reset
    _, info = step.compute(_snap((0.0, vy, 0.0)), _ref(), 0.4, DT, observe=False)
    assert info.force_f == (0.0, 0.0, 0.0) and info.observer_state == OBSERVER_OFF
    # and a level setpoint (stale telemetry, a failed step) starts it again too
    for _ in range(50):
        step.compute(_snap((0.0, vy, 0.0)), _ref(), 0.4, DT, observe=True)
        vy += DT
    step.level(0.0, 0.4)
    _, info = step.compute(_snap((0.0, vy, 0.0)), _ref(), 0.4, DT, observe=True)
    assert info.force_f == (0.0, 0.0, 0.0) and info.observer_state == OBSERVER_OFF


def test_the_step_freezes_the_observer_after_a_saturated_step():
    from companion.service.step import OBSERVER_FROZEN

    step = _step(ForceObserver(1.0, 4.0, 100.0))
    for _ in range(5):
        step.compute(_snap(), _ref(), 0.4, DT, observe=True)
    # GIVEN a reference 100 m away (the PID's output and the tilt saturate)
    from companion.service.step import Reference
    far = Reference((100.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, 0.0)
    _, info = step.compute(_snap(), far, 0.4, DT, observe=True)
    assert info.command.saturated
    before = info.force_f
    # THEN on the next step it holds (the thrust sent was limited: the residual is not a force)
    _, info = step.compute(_snap((3.0, 0.0, 0.0)), far, 0.4, DT, observe=True)
    assert info.observer_state == OBSERVER_FROZEN and info.force_f == before


def test_the_flight_log_has_the_observer_columns_only_when_the_flight_has_one():
    from companion.service import recorder as rec

    plain = rec.header(rec.columns(("p",)))
    with_obs = rec.header(rec.columns(("p",), force_observer=True))
    assert with_obs[:len(plain)] == plain
    assert with_obs[len(plain):] == ["force_obs_x_m_s2", "force_obs_y_m_s2", "force_obs_z_m_s2",
                                     "force_obs_state"]


# ------------------------------------------------------------------------------------------------
# settings: outer_loop.force_observer in configs/companion.yaml, and --force-observer
# ------------------------------------------------------------------------------------------------

def _settings_file(tmp_path, mutate):
    data = yaml.safe_load((REPO / "configs" / "companion.yaml").read_text())
    mutate(data["outer_loop"]["force_observer"])
    p = tmp_path / "s.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


def test_the_shipped_settings_have_the_observer_section_and_it_builds():
    from companion.service import settings as st

    data = st.load()
    fo = data["outer_loop"]["force_observer"]
    assert set(fo) == {"enabled", "bandwidth_hz", "limit_m_s2", "rate_limit_m_s3", "vertical"}
    cfg = st.force_observer(data, "on")
    assert isinstance(cfg, ForceObserverConfig) and cfg.bandwidth_hz == fo["bandwidth_hz"]
    assert st.force_observer(data, "off") is None
    assert (st.force_observer(data) is None) == (not fo["enabled"])


@pytest.mark.parametrize("mutate,key", [
    (lambda d: d.update(gain=3.0), "outer_loop.force_observer.gain"),                 # unknown
    (lambda d: d.update(bandwidth_hz="fast"), "outer_loop.force_observer.bandwidth_hz"),   # type
    (lambda d: d.update(bandwidth_hz=0.0), "outer_loop.force_observer.bandwidth_hz"),      # range
    (lambda d: d.update(limit_m_s2=50.0), "outer_loop.force_observer.limit_m_s2"),
    (lambda d: d.update(rate_limit_m_s3=-1.0), "outer_loop.force_observer.rate_limit_m_s3"),
    (lambda d: d.update(enabled="yes"), "outer_loop.force_observer.enabled"),
    (lambda d: d.update(vertical=1), "outer_loop.force_observer.vertical"),
])
def test_a_wrong_observer_key_is_refused_naming_it(tmp_path, mutate, key):
    from companion.service import settings as st

    with pytest.raises(ConfigError) as e:
        st.load(_settings_file(tmp_path, mutate))
    assert key in str(e.value)


def test_a_missing_observer_key_takes_its_default_and_an_empty_section_is_all_defaults(tmp_path):
    from companion.service import settings as st

    data = st.load(_settings_file(tmp_path, lambda d: d.pop("bandwidth_hz")))
    assert data["outer_loop"]["force_observer"]["bandwidth_hz"] == 3.0


def test_fly_exits_2_with_one_line_for_a_wrong_observer_key(tmp_path):
    path = _settings_file(tmp_path, lambda d: d.update(limit_m_s2=-2.0))
    env = dict(os.environ, PYTHONPATH=str(REPO))
    r = subprocess.run([sys.executable, "-m", "companion", "fly", "--config", str(path),
                        "--connect", "udpin://127.0.0.1:9"], cwd=str(REPO), env=env,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert str(path) in r.stderr and "outer_loop.force_observer.limit_m_s2" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_the_command_line_flag_beats_the_file():
    import argparse

    from companion.service import cli_fly

    sub = argparse.ArgumentParser().add_subparsers()
    parser = cli_fly.add_parser(sub)
    for flag, want in (("on", True), ("off", False)):
        args = parser.parse_args(["--force-observer", flag, "--log-dir", os.devnull])
        pr = cli_fly.prepare(args)
        assert (pr.cfg.force_observer is not None) is want


def test_a_velocity_sample_that_repeats_is_not_a_force_the_next_one_fuses_the_whole_interval():
    # GIVEN a settled estimate of a constant force
    obs = ForceObserver(1.0, 10.0, 100.0, vertical=True)
    est, _ = _point_mass(obs, lambda t, v: (1.0, -0.5, 0.2), 5.0)
    settled = obs.estimate
    # WHEN the telemetry stalls for 0.4 s (the same velocity, not fresh) while the thrust acts
    v = [0.3, -0.1, 0.0]
    obs.reset()
    obs.update(*v, 0.0, 0.0, -G, DT)
    obs.dx, obs.dy, obs.dz = settled
    a = (0.5, 0.0, -G - 0.5)
    for _ in range(40):
        assert obs.update(*v, *a, DT, fresh=False) == settled
    # THEN the sample after the gap is exactly what thrust plus force made of the velocity: no
    # innovation, the estimate stays
    d = settled
    v2 = [v[0] + 0.4 * (a[0] + d[0]), v[1] + 0.4 * (a[1] + d[1]), v[2] + 0.4 * (a[2] + G + d[2])]
    np.testing.assert_allclose(obs.update(*v2, *a, 1e-9, fresh=True), settled, atol=1e-6)


def test_the_core_defaults_are_the_settings_defaults():
    from companion.schema import validate
    from companion.service import settings as st

    schema = st.SCHEMA["outer_loop"]["force_observer"]
    defaults = validate({}, schema, "defaults")
    defaults.pop("enabled")
    assert ForceObserverConfig().as_dict() == defaults


def test_after_a_gap_longer_than_max_gap_the_sample_only_re_anchors():
    # GIVEN a settled estimate, then 0.3 s without a fresh velocity sample (a stalled stream)
    obs = ForceObserver(3.0, 10.0, 100.0, vertical=True)
    _point_mass(obs, lambda t, v: (1.0, 0.0, 0.0), 3.0)
    settled = obs.estimate
    for _ in range(30):
        obs.update(0.0, 0.0, 0.0, 0.0, 0.0, -G, DT, fresh=False)
    # WHEN the next sample says something the thrust and the force cannot explain
    # THEN it is not fused (only anchored), and the one after a normal interval is
    assert obs.update(5.0, 5.0, 5.0, 0.0, 0.0, -G, DT) == settled
    assert obs.update(5.0 + 3.0 * DT, 5.0, 5.0, 0.0, 0.0, -G, DT)[0] > settled[0] + 0.1


def test_the_step_runs_the_observer_and_the_lag_compensation_together():
    """Both outer-loop options on in one step (built apart, merged in the step): the observer still
    recovers the push and the lag compensation's lead is still tau * jerk, each in its log values."""
    from companion.core.lag_compensation import LagCompensation
    from companion.service.step import OBSERVER_ACTIVE, Reference

    both = _step(ForceObserver(1.0, 4.0, 100.0, vertical=False))
    both.lag = LagCompensation(0.25, predict=False, lead=True)
    ref = Reference((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, 0.0, (0.0, 2.0, 0.0))
    vy = 0.0
    for _ in range(300):
        _, info = both.compute(_snap((0.0, vy, 0.0)), ref, 0.4, DT, 0.0, observe=True)
        vy += 1.0 * DT
    assert info.observer_state == OBSERVER_ACTIVE
    assert info.force_f[1] == pytest.approx(1.0, abs=0.05)
    horizon_s, tau_s, lead_x, lead_y, lead_z = info.lag
    assert tau_s == 0.25 and lead_y == pytest.approx(0.25 * 2.0)
