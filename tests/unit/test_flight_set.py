"""The autopilot's estimate in the simulator (simulate(estimator=..., velocity_blend=...)) and the
Z410's Monte-Carlo set that flies as the plant does (montecarlo.FLIGHT_SPREAD); docs/tuning.md,
"A set that ranks as the plant does"."""
from __future__ import annotations

import numpy as np
import pytest

from companion import config, montecarlo, tune
from companion.core import simulate as sim, trajectories
from companion.core.estimator import DEFAULTS, Estimator
from companion.core.velocity_blend import VelocityBlend


def _spiral(**kw):
    veh = config.load_vehicle(config.resolve_preset("vehicles", "z410"))
    traj = trajectories.build(config.load_trajectory_spec(config.resolve_preset("trajectories", "spiral")))
    g = config.load_gains("z410-fopid-splane")
    return sim.simulate(veh, traj, g["position"], g["attitude"], None, duration_s=kw.pop("duration_s", 12.0),
                        loop=g["loop"], **kw)


def test_the_plant_and_the_simulator_run_one_estimator():
    # the plant's module is the core's (one model, bit for bit the plant's)
    import hil.estimator
    import hil.plant

    assert hil.estimator.Estimator is Estimator and hil.plant.Estimator is Estimator
    # AND the plant's scenario schema takes its defaults from the core's DEFAULTS
    from hil.scenario import load_scenario

    est = load_scenario("default")["estimator"]
    assert {k: v for k, v in est.items() if k != "enabled"} == {k: v for k, v in DEFAULTS.items()
                                                               if k != "enabled"}


def test_the_position_loop_sees_the_estimate_and_the_blend_has_a_residual():
    # GIVEN the test spiral in still air, the default scenario's estimator (slow wander)
    cfg = montecarlo.estimator_config("default")
    residuals = []

    class Spy(VelocityBlend):
        def update(self, p, v, dt_s, fresh=True):
            out = super().update(p, v, dt_s, fresh)
            residuals.append((self.rx, self.ry, self.rz))
            return out

    blend = Spy(0.3, 1.0)
    r = _spiral(estimator=Estimator(cfg, np.random.default_rng(3)), velocity_blend=blend)
    plain = _spiral()
    # THEN the estimate recorded errs from the truth by decimetres (the wander), and the position
    # the loop saw is that estimate (no latency: the same instant)
    dev = np.linalg.norm(r.p_est - r.p, axis=1)
    assert 0.02 < float(np.median(dev)) < 1.0
    assert np.allclose(r.p_seen, r.p_est, atol=1e-12)
    # AND without an estimator nothing is recorded as one and the loop saw the truth
    assert plain.p_est.shape == (0, 3) and np.array_equal(plain.p_seen, plain.p)
    # AND the loop tracks the estimate: its error against the estimate is far below the wander's
    e_est = np.linalg.norm(r.p_ref - r.p_est, axis=1)[200:]
    assert float(np.median(e_est)) < 0.5 * float(np.median(dev[200:]))
    # AND the velocity blend has a residual to work on (the estimate's velocity is not its
    # position's rate): centimetres per second, where the simulator's truth gives ~1e-4 m/s
    res = np.linalg.norm(np.array(residuals), axis=1)
    assert float(np.percentile(res, 90)) > 0.005


def test_the_flight_set_flies_each_run_with_each_estimator_and_scores_what_the_loop_saw():
    veh = config.load_vehicle(config.resolve_preset("vehicles", "z410")).to_mapping()
    runs = tune.load_runs("z410")
    kinds = montecarlo.FLIGHT_SPREAD["estimators"]
    n = len(runs) * len(kinds)
    conds = montecarlo.draw_conditions(veh, runs, n, 5, spread=montecarlo.FLIGHT_SPREAD)
    # THEN every (run, estimator kind) pair is there once
    pairs = {(c["index"] % len(runs), c["draw"]["estimator"]) for c in conds}
    assert pairs == {(i, k) for i in range(len(runs)) for k in kinds}
    # AND a condition with an estimator carries the plant scenario's configuration and a seed
    sih = [c for c in conds if c["draw"]["estimator"] == "px4-sih"][0]
    assert sih["estimator"]["fusion"] == "ekf2" and sih["estimator"]["enabled"] is True
    assert sih["estimator_seed"] == sih["draw"]["estimator_seed"]
    assert all("estimator" not in c for c in conds if c["draw"]["estimator"] == "none")
    # AND each personality has its own attitude response
    for c in conds:
        lo, hi = montecarlo.FLIGHT_SPREAD["attitude_lag_by_estimator"][c["draw"]["estimator"]]
        assert lo <= c["attitude_lag_s"] == c["draw"]["attitude_lag_s"] <= hi
    # AND the latency is the plant's
    lo, hi = montecarlo.FLIGHT_SPREAD["latency_s"]
    assert all(lo <= c["latency_s"] <= hi for c in conds)
    # WHEN one is costed: its IAE is against the position the loop saw, the truth's recorded beside
    g = config.load_gains("z410-fopid-splane")
    c = dict(sih, duration_s=4.0)
    out = montecarlo.evaluate(c, g["position"], g["attitude"], g["loop"], 0.0)
    assert out["iae"] == out["iae_seen"] and out["iae_truth"] != out["iae_seen"]
    again = montecarlo.evaluate(c, g["position"], g["attitude"], g["loop"], 0.0)
    assert again["cost"] == out["cost"]          # seeded: the same estimate every time
    # AND without the score key (the other spreads) it is the truth's, as before
    truth_scored = {k: v for k, v in c.items() if k != "score"}
    plain = montecarlo.evaluate(truth_scored, g["position"], g["attitude"], g["loop"], 0.0)
    assert plain["iae"] == plain["iae_truth"]


@pytest.mark.parametrize("kind", ["default", "px4-sih"])
def test_the_estimator_configs_are_the_plant_scenarios(kind):
    from hil.scenario import load_scenario

    assert montecarlo.estimator_config(kind) == load_scenario(kind)["estimator"]
