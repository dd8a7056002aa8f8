"""The plant's EKF2-like position estimate (hil/estimator.py): a slow wander of the reference's
size and character between the truth and what the autopilot flies on and reports, seeded; off,
the estimate is the truth; the truth CSV keeps the truth."""
from __future__ import annotations

import csv
import math

import numpy as np
import pytest

from companion.fidelity_stats import correlation_time_s, share_above_hz
from hil.plant import Plant
from hil.scenario import check_scenario, load_scenario
from pymavlink.dialects.v20 import common as mavlink

# the px4-sih reference's estimate-minus-truth (spiral-attitude): std and correlation time per axis
REF_STD_M = (0.107, 0.196, 0.304)
REF_TAU_S = (4.8, 4.16, 7.98)


def _hover(scenario: dict, seconds: float, seed: int = 0, truth_csv=None):
    plant = Plant(scenario, seed=seed, truth_csv=truth_csv)
    gcs = mavlink.MAVLink(None, srcSystem=1, srcComponent=195)
    for cmd, params in ((400, (1, 0, 0, 0, 0, 0, 0)), (22, (0, 0, 0, 0, float("nan"), float("nan"), float("nan")))):
        plant.feed(gcs.command_long_encode(1, 1, cmd, 0, *params).pack(gcs))
        plant.step(10)
    rows = []
    for _ in range(int(seconds / 0.02)):
        plant.run_for(0.02)
        plant.take_output()
        sent_p = plant.telemetry._measured()[0]              # the position telemetry carries
        rows.append((plant.t_s, *plant.x[0:3], *sent_p))
    plant.close()
    return plant, np.array(rows)


def _estimator_errors(scenario: dict, steps: list[int], seed: int = 0) -> np.ndarray:
    """The position error the plant's own estimator adds to the telemetry, at each of ``steps``
    (physics step counts, rising): the Estimator the plant builds (its config, its seed), advanced
    at the plant's control ticks (``t_s`` = steps x dt, every ``ctrl_div`` steps, as
    ``Plant._control_tick`` does) without the physics. Its ``loop`` fusion (px4-sih-loop's) reads only
    the time, never the vehicle's state: a flying plant adds this same sequence, which
    ``test_the_plants_estimate_error_is_its_estimator_run_on_its_control_ticks`` checks."""
    plant = Plant(scenario, seed=seed)
    est, div, dt = plant.estimator, plant._ctrl_div, plant.dt_s
    assert est.enabled and not est.ekf2
    out, k = [], 0
    for n in steps:
        while k + div <= n:
            k += div
            est.update(k * dt, plant.ctrl_dt_s)
        out.append(list(est.error_p))
    plant.close()
    return np.array(out)


def test_the_plants_estimate_error_is_its_estimator_run_on_its_control_ticks():
    # GIVEN a px4-sih-loop plant that arms, takes off and hovers (the physics, the cascade, telemetry)
    sc = load_scenario("px4-sih-loop")
    plant = Plant(sc, seed=2)
    gcs = mavlink.MAVLink(None, srcSystem=1, srcComponent=195)
    for cmd, params in ((400, (1, 0, 0, 0, 0, 0, 0)), (22, (0, 0, 0, 0, float("nan"), float("nan"), float("nan")))):
        plant.feed(gcs.command_long_encode(1, 1, cmd, 0, *params).pack(gcs))
        plant.step(10)
    steps, flown, sent = [], [], []
    for _ in range(int(15.0 / 0.02)):
        plant.run_for(0.02)
        plant.take_output()
        steps.append(plant.steps)
        flown.append(list(plant.estimator.error_p))
        sent.append(np.asarray(plant.telemetry._measured()[0]) - np.asarray(plant.x[0:3]))
    plant.close()
    # THEN its estimate's error (what telemetry adds to the truth) is, bit for bit, the sequence
    # of its estimator advanced alone on the same control ticks: the statistics below may be taken
    # from the estimator alone, at a fraction of the cost of 1 kHz physics
    assert np.array_equal(np.array(flown), _estimator_errors(sc, steps, seed=2))
    assert np.allclose(np.array(sent), np.array(flown), atol=1e-9)
    assert np.abs(np.array(flown)).max() > 0.02


def test_the_estimate_wanders_like_ekf2s_in_size_and_character():
    # GIVEN the px4-sih-loop scenario WHEN it hovers for 70 s, over 5 seeds (the plant's estimate
    # error, sampled at 50 Hz after the 20 steps of arm and take-off, as _hover samples it)
    sc = load_scenario("px4-sih-loop")
    per_row = round(0.02 / Plant(sc).dt_s)
    steps = [20 + per_row * (r + 1) for r in range(int(70.0 / 0.02))]
    t = np.array(steps) * Plant(sc).dt_s
    stats = []
    for seed in range(5):
        err = _estimator_errors(sc, steps, seed=seed)[t > 10.0]
        stats.append([[err[:, i].std(), correlation_time_s(err[:, i], 0.02), share_above_hz(err[:, i], 0.02)]
                      for i in range(3)])
    med = np.median(np.array(stats), axis=0)
    for i in range(3):
        std, tau, share = med[i]
        # THEN std within 30 % and correlation time within 50 % of the reference's, a slow wander
        assert abs(std - REF_STD_M[i]) <= 0.3 * REF_STD_M[i], (i, std)
        assert abs(tau - REF_TAU_S[i]) <= 0.5 * REF_TAU_S[i], (i, tau)
        assert share < 0.03, (i, share)


def test_the_estimate_is_what_telemetry_sends_and_the_truth_csv_keeps_the_truth(tmp_path):
    path = tmp_path / "truth.csv"
    plant, a = _hover(load_scenario("px4-sih-loop"), 15.0, truth_csv=str(path))
    assert np.abs(a[:, 4:7] - a[:, 1:4]).max() > 0.02                 # the estimate is not the truth
    # what the companion is sent is the onboard estimate: truth plus the estimator's error
    assert np.allclose(a[-1, 4:7], np.array(plant.x[0:3]) + np.array(plant.estimator.error_p), atol=1e-12)
    assert np.abs(plant.est_p - a[-1, 4:7]).max() < 0.01              # the cascade's, 4 ms older
    with open(path) as f:
        rows = list(csv.DictReader(f))
    states = [r for r in rows if r["kind"] == "state"]
    t = np.array([float(r["t_s"]) for r in states])
    z = np.array([float(r["p_d"]) for r in states])
    # the CSV's z at the sampled times is the truth, not the estimate
    z_truth = np.interp(t, a[:, 0], a[:, 3])
    z_est = np.interp(t, a[:, 0], a[:, 6])
    late = t > 5.0
    assert np.abs(z[late] - z_truth[late]).max() < 0.01
    assert np.abs(z[late] - z_est[late]).max() > 0.02
    assert '"estimator": true' in rows[0]["detail"]


def test_the_estimate_is_seeded_and_off_is_the_truth():
    sc = load_scenario("px4-sih-loop")
    _, a = _hover(sc, 5.0, seed=3)
    _, b = _hover(sc, 5.0, seed=3)
    assert np.array_equal(a, b)
    _, c = _hover(sc, 5.0, seed=4)
    assert not np.array_equal(a[:, 4:7], c[:, 4:7])
    off = check_scenario({"vehicle": "sih", "estimator": {"enabled": False}}, "<test>")
    _, d = _hover(off, 5.0)
    assert np.array_equal(d[:, 1:4], d[:, 4:7])


def test_a_bad_estimator_key_is_refused_with_the_key_named():
    from companion.config import ConfigError
    with pytest.raises(ConfigError) as info:
        check_scenario({"estimator": {"gps_rate_hz": 0.0}}, "<test>")
    assert "estimator.gps_rate_hz" in info.value.key


def test_the_attitude_estimate_wanders_by_about_a_degree_and_telemetry_carries_it():
    # GIVEN px4-sih-loop (EKF2 against SIH in the reference: ~1 deg roll / pitch, a few deg of heading)
    from companion.core import quaternion as quat
    plant = Plant(load_scenario("px4-sih-loop"), seed=1)
    gcs = mavlink.MAVLink(None, srcSystem=1, srcComponent=195)
    for cmd, params in ((400, (1, 0, 0, 0, 0, 0, 0)), (22, (0, 0, 0, 0, float("nan"), float("nan"), float("nan")))):
        plant.feed(gcs.command_long_encode(1, 1, cmd, 0, *params).pack(gcs))
        plant.step(10)
    errs = []
    for _ in range(1500):
        plant.run_for(0.04)
        plant.take_output()
        q_true = np.array(plant.x[6:10])
        q_sent = np.array(plant.telemetry._measured()[2])
        axis, angle = quat.to_axis_angle(quat.qcanonical(quat.qmul(quat.qconj(q_true), q_sent)))
        errs.append(np.degrees(np.asarray(axis) * angle))
    e = np.array(errs)[250:]
    std = e.std(axis=0)
    # THEN roll / pitch wander by about 1 deg and yaw by a few, never by white noise alone
    assert 0.4 < std[0] < 2.0 and 0.4 < std[1] < 2.0 and 1.0 < std[2] < 6.0, std
    assert all(correlation_time_s(e[:, i], 0.04) > 1.0 for i in range(3))
    # AND the onboard controller flies on it (plant.est_q feeds the attitude loop), not on the truth
    q_est = np.asarray(plant.est_q)
    assert abs(float(q_est @ q_sent)) > math.cos(math.radians(0.25))
    assert abs(float(q_est @ q_true)) < abs(float(q_est @ q_sent))


# ------------------------------------------------------------------------- EKF2's structure (ekf2)
# the reference's EKF2 against SIH in the air (spiral-attitude.ulg): velocity error std per axis,
# and EKF2's own covariance (estimator_states, medians in OFFBOARD): velocity and position variance
REF_VEL_STD_M_S = (0.166, 0.269, 0.162)
EKF2_VAR_VV = (0.0094, 0.0097, 0.0072)
EKF2_VAR_PP = (0.042, 0.042, 0.087)


def _estimator_at_hover(overrides: dict, seconds: float = 120.0, seed: int = 0):
    """The px4-sih estimator alone, the vehicle hovering level: errors every 20 ms after 10 s."""
    from hil.estimator import Estimator
    cfg = {**load_scenario("px4-sih")["estimator"], **overrides}
    est = Estimator(cfg, np.random.default_rng(seed))
    dt, rows = 0.004, []
    for k in range(int(seconds / dt)):
        est.update((k + 1) * dt, dt, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))
        if k % 5 == 4 and (k + 1) * dt > 10.0:
            rows.append((*est.error_p, *est.error_v))
    return est, np.array(rows)


def test_ekf2_the_velocity_estimate_errs_slowly_as_ekf2s_does():
    # GIVEN px4-sih's estimator WHEN the vehicle hovers, over 3 seeds
    stds, taus, shares = [], [], []
    for seed in range(3):
        _, a = _estimator_at_hover({}, seconds=90.0, seed=seed)
        v = a[:, 3:6]
        stds.append(v.std(axis=0))
        taus.append([correlation_time_s(v[:, i], 0.02) for i in range(3)])
        shares.append([share_above_hz(v[:, i], 0.02) for i in range(3)])
    std, tau, share = (np.median(np.array(x), axis=0) for x in (stds, taus, shares))
    for i in range(3):
        # THEN the velocity sent errs by a tenth of a metre per second or more, within a factor
        # of two of the reference's, slowly (seconds, little above 1 Hz): no white noise
        assert REF_VEL_STD_M_S[i] / 2 <= std[i] <= REF_VEL_STD_M_S[i] * 1.5, (i, std)
        assert tau[i] > 1.0 and share[i] < 0.06, (i, tau, share)
    # AND the old fixed loop (fusion: loop) leaves the velocity nearly true
    _, b = _estimator_at_hover({"fusion": "loop"}, seconds=60.0)
    assert b[:, 3:6].std(axis=0).max() < 0.07


def test_ekf2_the_velocity_error_comes_from_the_attitude_error_and_the_accelerometer():
    # GIVEN a perfect attitude estimate and a noiseless accelerometer: only GPS noise is left
    quiet = {"attitude_drift_deg": [0.0, 0.0, 0.0], "accel_noise_m_s2": [0.0, 0.0, 0.0]}
    _, a = _estimator_at_hover(quiet, seconds=60.0)
    assert a[:, 3:6].std(axis=0).max() < 0.04
    # WHEN only the attitude estimate errs THEN the tilt error times g is a horizontal velocity error
    _, b = _estimator_at_hover({"accel_noise_m_s2": [0.0, 0.0, 0.0]}, seconds=60.0)
    sb = b[:, 3:6].std(axis=0)
    assert sb[0] > 0.08 and sb[1] > 0.08 and sb[2] < 0.04, sb
    # WHEN only the accelerometer is noisy THEN SIH's larger body-y / z noise shows on those axes
    _, c = _estimator_at_hover({"attitude_drift_deg": [0.0, 0.0, 0.0]}, seconds=60.0)
    sc = c[:, 3:6].std(axis=0)
    assert sc[1] > 2 * sc[0] and sc[2] > 2 * sc[0], sc


def test_ekf2_the_tilt_correction_bounds_the_wander():
    # GIVEN the same seed WHEN EKF2's tilt correction from the velocity innovation is off
    _, on = _estimator_at_hover({}, seconds=90.0, seed=2)
    _, off = _estimator_at_hover({"ekf_tilt_gain_rad_s_m": 0.0}, seconds=90.0, seed=2)
    # THEN the horizontal position wanders further without it
    assert off[:, 0:2].std(axis=0).mean() > 1.1 * on[:, 0:2].std(axis=0).mean()


def test_ekf2_the_filter_covariance_is_ekf2s():
    # GIVEN the px4-sih estimator WHEN it has run half a minute THEN each axis's velocity variance,
    # and the horizontal position variance, are within 30 % of what EKF2 logged in the reference
    # (the gains follow from them; vertically only the baro is fused, GPS height is not, so the
    # position variance is larger than EKF2's)
    est, _ = _estimator_at_hover({}, seconds=30.0)
    for i in range(3):
        pp, _, vv = est._cov[i]
        assert abs(vv - EKF2_VAR_VV[i]) <= 0.3 * EKF2_VAR_VV[i], (i, vv)
        if i < 2:
            assert abs(pp - EKF2_VAR_PP[i]) <= 0.3 * EKF2_VAR_PP[i], (i, pp)
        else:
            assert pp > EKF2_VAR_PP[i], pp


def test_ekf2_starts_converged_without_a_velocity_jump():
    # GIVEN the px4-sih estimator (EKF2 has run since boot when the vehicle takes off)
    from hil.estimator import Estimator
    cfg = load_scenario("px4-sih")["estimator"]
    est = Estimator(cfg, np.random.default_rng(0))
    start = [list(c) for c in est._cov]
    after, _ = _estimator_at_hover({}, seconds=30.0)
    # THEN its covariance starts where half a minute of the sensors holds it
    np.testing.assert_allclose(start, after._cov, rtol=0.05)
    # AND the velocity it reports moves no faster in its first second than later on (a start at
    # an unconverged covariance jumped it by ~0.1 m/s in 20 ms: 5-7 m/s^2 to whatever
    # differentiates it, the companion's hover-thrust estimate)
    for seed in range(3):
        est = Estimator(cfg, np.random.default_rng(seed))
        dt, v = 0.004, []
        for k in range(int(20.0 / dt)):
            est.update((k + 1) * dt, dt, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))
            if k % 5 == 4:
                v.append(list(est.error_v))
        step = np.abs(np.diff(np.array(v), axis=0)).max(axis=1)
        assert step[:50].max() <= 1.5 * step[250:].max(), (seed, step[:50].max(), step[250:].max())


def test_ekf2_is_seeded():
    _, a = _estimator_at_hover({}, seconds=15.0, seed=5)
    _, b = _estimator_at_hover({}, seconds=15.0, seed=5)
    _, c = _estimator_at_hover({}, seconds=15.0, seed=6)
    assert np.array_equal(a, b) and not np.array_equal(a, c)


def test_the_heading_estimate_is_biased_as_ekf2s_on_sih():
    # GIVEN px4-sih-loop (EKF2's heading on SIH: +2.1 to +5.4 deg off in the reference's four flights)
    from companion.core import quaternion as quat
    from hil.estimator import Estimator
    cfg = load_scenario("px4-sih-loop")["estimator"]
    est = Estimator(cfg, np.random.default_rng(0))
    yaws = []
    for k in range(int(60.0 / 0.004)):
        est.update((k + 1) * 0.004, 0.004)
        if k % 25 == 0:
            yaws.append(math.degrees(quat.yaw_of(np.array(est.attitude((1.0, 0.0, 0.0, 0.0))))))
    # THEN the estimated heading of a vehicle pointing north sits 2.7 deg east of it on average
    assert 1.5 < float(np.mean(yaws)) < 4.0, np.mean(yaws)
    # AND without the bias it wanders about zero
    est0 = Estimator({**cfg, "attitude_bias_deg": [0.0, 0.0, 0.0]}, np.random.default_rng(0))
    yaws0 = []
    for k in range(int(60.0 / 0.004)):
        est0.update((k + 1) * 0.004, 0.004)
        if k % 25 == 0:
            yaws0.append(math.degrees(quat.yaw_of(np.array(est0.attitude((1.0, 0.0, 0.0, 0.0))))))
    assert abs(float(np.mean(yaws)) - float(np.mean(yaws0)) - 2.7) < 0.05
