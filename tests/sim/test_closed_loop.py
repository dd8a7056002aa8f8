"""The closed loop of Fig. 2 in simulation (companion.core.simulate), with the shipped gain files.

Fixed seeds; every run is at most the trajectory's 40 s of simulated time (about a second or two
of wall time each). Speed is not asserted here: ``companion bench sim`` measures it.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from companion import config
from companion.core import simulate as sim

pytestmark = pytest.mark.sim

Z410_CONTROLLERS = ("z410-pid", "z410-fopid", "z410-fopid-splane")


def load(trajectory: str, vehicle: str, gains: str, disturbance: str):
    traj = config.load_trajectory(config.resolve_preset("trajectories", trajectory))
    veh = config.load_vehicle(config.resolve_preset("vehicles", vehicle))
    g = config.load_gains(gains)
    dist = config.load_disturbance_spec(config.resolve_preset("disturbances", disturbance))
    return traj, veh, g, dist


def run(trajectory, vehicle, gains, disturbance, seed=0, **kw):
    traj, veh, g, dist = load(trajectory, vehicle, gains, disturbance)
    return sim.simulate(veh, traj, g["position"], g["attitude"], dist, seed=seed, loop=g["loop"],
                        rate_pos_hz=g["rates"]["rate_pos_hz"], rate_att_hz=g["rates"]["rate_att_hz"], **kw)


PAPER_SEEDS = (0, 1, 2)


@pytest.fixture(scope="module")
def paper_runs():
    return {(c, s): run("spiral-paper", "paper", c, "paper", seed=s)
            for c in ("fopid", "fopid-splane") for s in PAPER_SEEDS}


@pytest.mark.parametrize("disturbance, rms_bound_m", [("none", 0.3), ("paper", 0.75)])
@pytest.mark.parametrize("gains", Z410_CONTROLLERS)
def test_every_controller_flies_the_5_m_spiral_on_a_z410_with_bounded_error(gains, disturbance,
                                                                             rms_bound_m):
    # GIVEN a Z410, the 5 m spiral, in still air or in the paper's disturbance (noise 15-20 s on
    # both control inputs, a 1-3 N square-wave wind all along)
    # WHEN the controller flies the whole 40 s
    r = run("spiral", "z410", gains, disturbance, seed=3)
    # THEN after the first 5 s the 3-D error stays small, and it never runs away
    late = r.t >= 5.0
    e = np.linalg.norm(r.error[late], axis=1)
    rms = math.sqrt(float(np.mean(e * e)))
    assert rms < rms_bound_m, f"{gains} / {disturbance}: RMS error after 5 s is {rms:.3f} m"
    assert float(np.max(np.linalg.norm(r.error, axis=1))) < 2.0
    # AND the vehicle stayed within its tilt limit (plus a small overshoot of the inner loop)
    assert float(np.max(r.tilt_rad)) < r.loop.tilt_max_rad + math.radians(10.0)


def test_on_the_paper_scenario_fopid_splane_has_a_lower_total_iae_than_fopid(paper_runs):
    # GIVEN the paper's scenario (eq. 21 from rest at the origin, paper vehicle and disturbance)
    for seed in PAPER_SEEDS:
        fopid, fs = paper_runs[("fopid", seed)], paper_runs[("fopid-splane", seed)]
        # WHEN both controllers have flown it with the same noise seed
        # THEN the S-plane term lowers the total IAE of eq. 22 (Table 2's direction), on every seed
        assert fs.metrics.iae_total < fopid.metrics.iae_total, f"seed {seed}"
        # AND both flew the whole run without running away (no divergence hidden in a total):
        # never further from the reference than the 102 m they started from, plus half of it
        for r in (fopid, fs):
            assert len(r.t) == 4001
            assert float(np.max(np.linalg.norm(r.error, axis=1))) < 1.5 * math.hypot(100.0, 20.0)


def test_fopid_splane_uses_exactly_the_fopid_gains_plus_its_s_plane_term():
    # GIVEN the two paper gain files
    f = config.load_gains("fopid")
    s = config.load_gains("fopid-splane")
    # THEN the S-plane file is the FOPID file with the type changed and k1, k2, ks added
    extra = {k: v for k, v in s["position"].items() if k not in f["position"]}
    assert set(extra) == {"k1", "k2", "ks"}
    assert {k: v for k, v in s["position"].items() if k in f["position"] and k != "type"} == \
        {k: v for k, v in f["position"].items() if k != "type"}
    assert s["attitude"] == f["attitude"] and s["loop"] == f["loop"]


def test_a_run_is_reproducible_from_its_seed_and_records_it():
    # GIVEN the same scenario and seed twice, and once with another seed
    kw = dict(duration_s=18.0)
    a = run("spiral", "z410", "z410-fopid-splane", "paper", seed=11, **kw)
    b = run("spiral", "z410", "z410-fopid-splane", "paper", seed=11, **kw)
    c = run("spiral", "z410", "z410-fopid-splane", "paper", seed=12, **kw)
    # THEN the same seed gives the same run bit for bit, another seed another noise
    np.testing.assert_array_equal(a.p, b.p)
    assert a.seed == 11 and a.disturbance["seed"] == 11
    assert not np.array_equal(a.noise_pos, c.noise_pos)
    # AND the noise is only inside the paper's 15-20 s window
    outside = (a.t < 15.0) | (a.t >= 20.0)
    assert np.all(a.noise_pos[outside] == 0.0) and np.any(a.noise_pos[~outside] != 0.0)


def test_the_result_holds_arrays_at_the_position_rate_and_the_metrics_of_eq_22():
    # GIVEN a short run
    r = run("spiral", "z410", "z410-fopid", "none", duration_s=3.0)
    n = 301
    # THEN every array has one row per position step, t on the 100 Hz grid
    np.testing.assert_allclose(r.t, np.arange(n) / 100.0)
    for name, shape in (("p_ref", (n, 3)), ("v_ref", (n, 3)), ("a_ref", (n, 3)), ("p", (n, 3)),
                        ("v", (n, 3)), ("q", (n, 4)), ("omega", (n, 3)), ("q_d", (n, 4)),
                        ("thrust_n", (n,)), ("torque_nm", (n, 3)), ("rotors_rad_s", (n, 4)),
                        ("wind_n", (n, 3)), ("saturated", (n,))):
        assert getattr(r, name).shape == shape, name
    assert set(r.pos_terms) == {"p", "i", "d"} and r.pos_terms["p"].shape == (n, 3)
    # AND the metrics are eq. 22 of the recorded error (trapezoid)
    e = np.abs(r.p_ref - r.p)
    iae = np.sum(0.5 * (e[1:] + e[:-1]) * 0.01, axis=0)
    np.testing.assert_allclose(r.metrics.iae, iae, rtol=1e-9)
    assert r.metrics.iae_total == pytest.approx(float(np.sum(iae)))


def test_the_vehicle_starts_at_rest_at_the_declared_start():
    # GIVEN the paper's spiral, declared to start at the origin (102 m from its first point)
    r = run("spiral-paper", "paper", "fopid", "none", duration_s=0.5)
    # THEN the first row is the vehicle at rest at the origin, level
    np.testing.assert_allclose(r.p[0], [0.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(r.v[0], [0.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(r.p_ref[0], [100.0, 0.0, -20.0], atol=1e-9)


def test_progress_is_reported_in_order_up_to_one():
    seen = []
    run("spiral", "z410", "z410-pid", "none", duration_s=2.0, progress=seen.append)
    assert seen == sorted(seen) and seen[-1] == 1.0 and len(seen) >= 10


def test_a_diverging_vehicle_is_reported_with_the_time_and_the_run_so_far():
    # GIVEN absurd position gains on the Z410 (an undamped, far too stiff outer loop)
    traj, veh, g, dist = load("spiral", "z410", "z410-pid", "none")
    pos = {"type": "pid", "kp": 400.0, "ki": 0.0, "kd": 0.0}
    # WHEN it flies with a 3 m divergence limit
    with pytest.raises(sim.SimulationDiverged) as info:
        sim.simulate(veh, traj, pos, g["attitude"], dist, loop=g["loop"], diverge_error_m=3.0)
    # THEN the run stops with the time and the rows recorded so far, the last one inside the limit
    e = info.value
    assert 0.0 < e.t_s < traj.duration_s and "3 m" in str(e)
    assert e.partial is not None and e.partial.t[-1] < e.t_s
    assert float(np.linalg.norm(e.partial.error[-1])) < 3.0


def test_with_telemetry_latency_the_position_loop_acts_on_the_state_that_old():
    # GIVEN a PID Z410 on the 5 m spiral, once without latency, once with 20 ms (two position steps)
    traj, veh, g, dist = load("spiral", "z410", "z410-pid", "paper")
    kw = dict(loop=g["loop"], duration_s=4.0, seed=5)
    r0 = sim.simulate(veh, traj, g["position"], g["attitude"], dist, **kw)
    r0b = sim.simulate(veh, traj, g["position"], g["attitude"], dist, latency_s=0.0, **kw)
    r2 = sim.simulate(veh, traj, g["position"], g["attitude"], dist, latency_s=0.02, **kw)
    # THEN no latency is the simulator as it was: the same run, bit for bit
    np.testing.assert_array_equal(r0.p, r0b.p)
    np.testing.assert_array_equal(r0.pos_terms["p"], r0b.pos_terms["p"])
    assert r0.latency_s == 0.0 and r2.latency_s == pytest.approx(0.02)
    # AND with 20 ms the proportional term at step k is kp times the error to the position the
    # vehicle had two steps (20 ms) earlier; before that, to the start position
    kp = g["position"]["kp"]
    seen = np.vstack([r2.p[:1], r2.p[:1], r2.p[:-2]])
    np.testing.assert_allclose(r2.pos_terms["p"], kp * (r2.p_ref - seen), rtol=0, atol=1e-9)
    assert not np.allclose(r2.pos_terms["p"], kp * (r2.p_ref - r2.p), atol=1e-6)
    # AND the scores are of the true position
    e = np.abs(r2.p_ref - r2.p)
    np.testing.assert_allclose(r2.metrics.iae, np.sum(0.5 * (e[1:] + e[:-1]) * 0.01, axis=0),
                               rtol=1e-9)
    # AND a latency off the 1 ms physics grid is rounded onto it; a negative one is refused
    r = sim.simulate(veh, traj, g["position"], g["attitude"], dist, latency_s=0.0123,
                     **dict(kw, duration_s=0.2))
    assert r.latency_s == pytest.approx(0.012)
    with pytest.raises(ValueError, match="latency_s"):
        sim.simulate(veh, traj, g["position"], g["attitude"], dist, latency_s=-0.01, **kw)


def test_a_long_telemetry_latency_costs_tracking():
    # GIVEN the shipped FOPID-S-plane Z410 on the spiral in still air
    traj, veh, g, dist = load("spiral", "z410", "z410-fopid-splane", "none")
    kw = dict(loop=g["loop"], duration_s=15.0)
    iae = [sim.simulate(veh, traj, g["position"], g["attitude"], dist, latency_s=lat,
                        **kw).metrics.iae_total for lat in (0.0, 0.08, 0.15)]
    # THEN it tracks worse the older the state it acts on, from 80 ms on (below that, in still
    # air, a little delay can even lower the IAE: docs/tuning.md)
    assert iae[0] < iae[1] < iae[2]


def test_rates_that_are_not_integer_multiples_are_refused():
    traj, veh, g, dist = load("spiral", "z410", "z410-pid", "none")
    with pytest.raises(ValueError, match="integer multiple"):
        sim.simulate(veh, traj, g["position"], g["attitude"], dist, loop=g["loop"], rate_att_hz=450.0)
    with pytest.raises(ValueError, match="physics_hz"):
        sim.simulate(veh, traj, g["position"], g["attitude"], dist, loop=g["loop"], physics_hz=500.0)


def test_on_the_paper_spiral_the_thrust_axis_follows_the_wanted_one_while_the_heading_wanders():
    # GIVEN the paper's vehicle on eq. 21 in still air: its yaw authority (0.3 rad/s^2) is below
    # what a constant heading at 68 deg of tilt needs, so its heading wanders by tens of degrees
    r = run("spiral-paper", "paper", "fopid", "none", seed=0)
    late = r.t >= 12.0
    zq = np.stack([2 * (r.q[:, 1] * r.q[:, 3] + r.q[:, 0] * r.q[:, 2]),
                   2 * (r.q[:, 2] * r.q[:, 3] - r.q[:, 0] * r.q[:, 1]),
                   1 - 2 * (r.q[:, 1] ** 2 + r.q[:, 2] ** 2)], axis=1)
    qd = r.q_d
    zd = np.stack([2 * (qd[:, 1] * qd[:, 3] + qd[:, 0] * qd[:, 2]),
                   2 * (qd[:, 2] * qd[:, 3] - qd[:, 0] * qd[:, 1]),
                   1 - 2 * (qd[:, 1] ** 2 + qd[:, 2] ** 2)], axis=1)
    heading = np.degrees(np.arctan2(2 * (r.q[:, 0] * r.q[:, 3] + r.q[:, 1] * r.q[:, 2]),
                                    1 - 2 * (r.q[:, 2] ** 2 + r.q[:, 3] ** 2)))
    assert float(np.max(np.abs(heading[late]))) > 20.0, "the premise: the heading does wander"
    # WHEN the attitude loop tracks the wanted attitude (rate feed-forward included)
    tilt_err = np.degrees(np.arccos(np.clip(np.sum(zq * zd, axis=1), -1.0, 1.0)))
    # THEN the thrust axis stays on the wanted one: the feed-forward turns with the vehicle's own
    # axes (expressed in the reference's axes it pushed the tilt 5-25 deg off whenever the
    # heading was off)
    assert float(np.percentile(tilt_err[late], 95)) < 1.5
    assert float(np.max(tilt_err[late])) < 4.0
