"""companion/tune.py: the parts of the gain design that need no simulation (docs/tuning.md).

The searches over training runs take minutes and are run by ``companion tune``, not here; these
tests check the analytic steps that the shipped gain files rest on.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from companion import config, tune


def _paper():
    return config.load_vehicle(config.resolve_preset("vehicles", "paper"))


def test_the_authority_is_what_the_mixer_gives_at_half_thrust_without_saturating():
    # GIVEN the paper's "+" vehicle: arm 0.2 m, 29.4 N per rotor, inertia 1.25 / 1.25 / 2.5
    v = _paper()
    roll, pitch, yaw = tune.authority(v)
    # THEN roll and pitch: one rotor from half thrust to full, the opposite one to half as much
    # below, l * 2 * (T_max / 2) / I
    t_max = v.max_thrust_n / 4.0
    assert roll == pytest.approx(v.arm_m * t_max / v.inertia[0], rel=1e-3)
    assert pitch == pytest.approx(roll, rel=1e-9)
    # AND yaw is the much smaller drag-torque authority (d / b of the thrust change)
    assert 0.0 < yaw < 0.1 * roll


def test_the_attitude_design_places_the_poles_at_px4s_bandwidth_and_limits_the_output():
    spec, why = tune.attitude_design(_paper())
    wa = tune.OMEGA_ATT                              # no motor lag on the paper's vehicle
    assert spec["kp"] == pytest.approx(wa * wa, rel=1e-3)
    assert spec["kd"] == pytest.approx(2.0 * wa, rel=1e-3)
    alpha = tune.authority(_paper())
    assert spec["output_limit"] == pytest.approx([0.9 * a for a in alpha], rel=1e-3)
    assert "omega_a" in why


def test_the_frequency_design_meets_its_specs_and_is_what_the_paper_gain_files_hold():
    # GIVEN the shared attitude PID of the paper's vehicle
    att, _ = tune.attitude_design(_paper())
    log = []
    # WHEN the FOPID is designed in the frequency domain (crossover omega_a / 5, 60 deg margin,
    # flat phase, noise and disturbance bounds)
    kp, ki, kd, lam, mu = tune.frequency_design(att, 0.0, 100.0, True, log=log.append)
    # THEN the loop crosses over at omega_c with a 60 deg phase margin and a flat phase there
    wc = att["kd"] / 2.0 / 5.0
    A = tune.attitude_closed_loop(att, 0.0)

    def L(w):
        s = 1j * w
        return (kp + ki * s ** (-lam) + kd * s ** mu) * A(w) * np.exp(-s * 0.015) / (s * s)

    assert abs(L(wc)) == pytest.approx(1.0, abs=0.01)
    assert math.degrees(np.angle(L(wc)) + math.pi) == pytest.approx(60.0, abs=0.5)
    dw = wc * 1e-3
    slope = (np.unwrap([np.angle(L(wc - dw)), np.angle(L(wc + dw))])[1]
             - np.unwrap([np.angle(L(wc - dw)), np.angle(L(wc + dw))])[0]) / (2 * dw) * wc
    assert abs(slope) < 0.02
    # AND |T(10 wc)| and |S(wc / 10)| are at most -20 dB
    assert 20 * math.log10(abs(L(10 * wc) / (1 + L(10 * wc)))) <= -19.9
    assert 20 * math.log10(abs(1 / (1 + L(wc / 10)))) <= -19.9
    # AND the shipped fopid.yaml and fopid-splane.yaml hold exactly these gains
    for name in ("fopid", "fopid-splane"):
        pos = config.load_gains(name)["position"]
        assert (pos["kp"], pos["ki"], pos["kd"], pos["lam"], pos["mu"]) == pytest.approx(
            (kp, ki, kd, lam, mu), rel=2e-3), name


def test_the_integer_pid_of_the_same_specs_is_what_pid_yaml_holds():
    att, _ = tune.attitude_design(_paper())
    kp, ki, kd, lam, mu = tune.frequency_design(att, 0.0, 100.0, False, log=lambda *_: None)
    assert (lam, mu) == (1.0, 1.0)
    pos = config.load_gains("pid")["position"]
    assert (pos["kp"], pos["ki"], pos["kd"]) == pytest.approx((kp, ki, kd), rel=2e-3)


def test_itae_weighs_late_errors_more():
    t = np.linspace(0.0, 10.0, 1001)
    early = np.zeros((t.size, 3))
    late = np.zeros((t.size, 3))
    early[t < 1.0, 0] = 1.0
    late[t > 9.0, 0] = 1.0
    # the same IAE (1 m s each), but ITAE about 0.5 against 9.5 m s^2
    assert tune.itae(t, early) == pytest.approx(0.5, abs=0.06)
    assert tune.itae(t, late) == pytest.approx(9.5, abs=0.06)


# ------------------------------------------------------------------------------------------------
# The Monte-Carlo set and the search space (companion/montecarlo.py, tune.gain_space)
# ------------------------------------------------------------------------------------------------

def _conditions(n, seed, duration_s=None):
    return tune.mc_set("paper", n, seed, duration_s)[0]


def test_the_monte_carlo_set_is_seeded_and_drawn_inside_its_spread():
    from companion import montecarlo as mc

    a, b, c = _conditions(12, 1), _conditions(12, 1), _conditions(12, 2)
    # THEN the same mc-seed gives the same conditions, another seed others
    assert a == b
    assert [x["seed"] for x in a] != [x["seed"] for x in c]
    nominal = _paper()
    sp = mc.DEFAULT_SPREAD
    for cond in a:
        v = cond["vehicle"]
        # AND every draw is inside the spread around the vehicle file
        assert sp["mass_factor"][0] <= v["mass_kg"] / nominal.mass_kg <= sp["mass_factor"][1]
        assert sp["drag_factor"][0] <= v["drag_linear"][0] / nominal.drag_linear[0] <= sp["drag_factor"][1]
        assert v["inertia"][0] / nominal.inertia[0] == pytest.approx(
            v["inertia"][2] / nominal.inertia[2])          # one factor: still a rigid body
        assert 0.0 <= v["motor_tau_s"] - nominal.motor_tau_s <= sp["motor_tau_add_s"][1]
        assert cond["rate_pos_hz"] in sp["rate_pos_hz"]
        # AND the telemetry latency is drawn inside its spread and recorded with the draws
        assert sp["latency_s"][0] <= cond["latency_s"] <= sp["latency_s"][1]
        assert cond["draw"]["latency_s"] == cond["latency_s"]
        w = np.hypot(*cond["disturbance"]["constant_wind"]["force_n"][:2])
        assert sp["wind_n"][0] <= w <= sp["wind_n"][1]
        # AND the paper disturbance of the training run is kept under the added wind
        assert cond["disturbance"]["control_noise"]["sigma_pos_m_s2"] == 2.0
    assert len({x["latency_s"] for x in a}) == len(a)      # drawn, not one value
    # AND the conditions take the training runs in turn, never the test scenario
    assert [x["trajectory"] for x in a[:2]] == [t["trajectory"] for t in tune.TRAINING["paper"]]


def test_the_cost_is_the_iae_plus_the_weighted_effort_of_the_controller_output():
    from companion import montecarlo as mc

    cond = _conditions(1, 3, duration_s=2.0)[0]
    g = config.load_gains("fopid")
    r0 = mc.evaluate(cond, g["position"], g["attitude"], g["loop"], effort_weight=0.0)
    r1 = mc.evaluate(cond, g["position"], g["attitude"], g["loop"], effort_weight=0.5)
    assert r0["diverged"] is None and r0["iae"] > 0 and r0["effort"] > 0
    assert r0["cost"] == pytest.approx(r0["iae"])
    assert r1["cost"] == pytest.approx(r1["iae"] + 0.5 * r1["effort"])
    # AND a stiffer controller spends more effort on the same condition
    stiff = dict(g["position"], kp=10 * g["position"]["kp"], kd=3 * g["position"]["kd"])
    r2 = mc.evaluate(cond, stiff, g["attitude"], g["loop"], effort_weight=0.0)
    assert r2["effort"] > r0["effort"]


def test_the_search_bounds_keep_the_orders_in_0_2_and_the_gains_positive():
    att, _ = tune.attitude_design(_paper())
    space, x0 = tune.gain_space(att, True)
    by = {p.name: p for p in space}
    assert set(by) == {"kp", "ki", "kd", "lam", "mu"}
    for k in ("lam", "mu"):
        assert 0.0 < by[k].lo < by[k].hi < 2.0 and not by[k].log
    for k in ("kp", "ki", "kd"):
        assert 0.0 < by[k].lo < by[k].hi and by[k].log
    for name, v in x0.items():
        assert by[name].lo <= v <= by[name].hi, name
    pid_space, _ = tune.gain_space(att, False)
    assert [p.name for p in pid_space] == ["kp", "ki", "kd"]
    # the S-plane term: k1, k2 in (0.01, 100), ks in (2 %, 100 %) of the output limit
    fopid = config.load_gains("fopid")["position"]
    sp, sx0 = tune.splane_space(fopid, 15.0)
    assert [(p.name, p.lo, p.hi) for p in sp] == [("k1", 0.01, 100.0), ("k2", 0.01, 100.0),
                                                   ("ks", 0.3, 15.0)]
    assert all(p.lo <= sx0[p.name] <= p.hi for p in sp)


# ------------------------------------------------------------------------------------------------
# The outer-loop options the tuning simulates (--outer-loop; montecarlo.outer_loop_spec)
# ------------------------------------------------------------------------------------------------

def test_the_shipped_outer_loop_options_are_the_flight_services_and_reach_simulate(monkeypatch):
    from companion import montecarlo as mc
    from companion.core import simulate as sim
    from companion.core.force_observer import ForceObserverConfig
    from companion.core.lag_compensation import LagCompensation
    from companion.service import settings as st

    data = st.load()
    spec = mc.outer_loop_spec("shipped")
    # THEN the options are configs/companion.yaml's, as the flight service's loader reads them
    assert spec["settings"] == "configs/companion.yaml"
    assert spec["force_observer"] == st.force_observer(data).as_dict()
    want_lag = st.lag_compensation(data)
    built = mc.outer_loop_objects(spec)
    assert isinstance(built["force_observer"], ForceObserverConfig)
    assert isinstance(built["lag_compensation"], LagCompensation)
    assert vars(built["lag_compensation"]).keys() == vars(want_lag).keys()
    for k, v in vars(want_lag).items():
        if isinstance(v, (int, float, bool, str)):
            assert getattr(built["lag_compensation"], k) == v, k
    assert built["lag_compensation"].tau_s == data["outer_loop"]["lag_compensation"]["attitude_tau_s"]
    assert spec["velocity_blend"] is (st.velocity_blend(data) is not None)
    # AND "off" is the paper's loop: nothing passed
    assert mc.outer_loop_spec("off") is None and mc.outer_loop_objects(None) == {}
    with pytest.raises(ValueError):
        mc.outer_loop_spec("on")
    # WHEN one condition is costed with the options (a spy on simulate)
    seen = []
    real = sim.simulate

    def spy(*a, **kw):
        seen.append(kw)
        return real(*a, **kw)

    monkeypatch.setattr(sim, "simulate", spy)
    cond = tune.mc_set("z410", 1, 7, 3.0)[0][0]
    g = config.load_gains("z410-fopid-splane")
    on = mc.evaluate(cond, g["position"], g["attitude"], g["loop"], outer_loop=spec)
    off = mc.evaluate(cond, g["position"], g["attitude"], g["loop"])
    # THEN simulate got a fresh observer config and lag compensation with the shipped values
    assert seen[0]["force_observer"].as_dict() == spec["force_observer"]
    assert seen[0]["lag_compensation"].tau_s == want_lag.tau_s
    assert seen[0]["lag_compensation"].predict_on == want_lag.predict_on
    assert seen[0]["lag_compensation"].lead_on == want_lag.lead_on
    # AND none without them
    assert seen[1].get("force_observer") is None and seen[1].get("lag_compensation") is None
    # AND they change the cost (the loop that flies is another loop)
    assert on["diverged"] is None and off["diverged"] is None
    assert on["cost"] != off["cost"]
    # AND the cost is that of simulate run directly with the service's own objects
    monkeypatch.setattr(sim, "simulate", real)
    direct = mc.evaluate(cond, g["position"], g["attitude"], g["loop"], outer_loop=spec)
    assert direct["cost"] == on["cost"]


def test_the_z410_is_tuned_with_the_shipped_options_and_the_paper_vehicle_without(monkeypatch):
    # the vehicle's default (--outer-loop absent) and what the study's name depends on
    assert tune.OUTER_LOOP == {"paper": "off", "z410": "shipped"}
    ap = tune.build_parser()
    assert ap.parse_args(["--vehicle", "z410"]).outer_loop is None
    assert ap.parse_args(["--outer-loop", "off"]).outer_loop == "off"
    with pytest.raises(SystemExit):
        ap.parse_args(["--outer-loop", "on"])
    from companion import montecarlo as mc

    rec = tune._outer_loop_record(mc.outer_loop_spec("shipped"))
    assert rec["mode"] == "shipped" and rec["simulated"]["force_observer"] is not None
    assert "not simulated" in rec["velocity_blend"]
    assert tune._outer_loop_record(None) == {"mode": "off"}
    assert tune._outer_loop_line(None).startswith("off")
