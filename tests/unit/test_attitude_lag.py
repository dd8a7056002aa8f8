"""The autopilot's attitude response in the simulator (simulate(attitude_lag_s=...)) and its draw in
the Z410's Monte-Carlo set (montecarlo.PLANT_SPREAD); docs/tuning.md, "The search"."""
from __future__ import annotations

import math

import numpy as np
import pytest

from companion import config, montecarlo
from companion.core import simulate as sim, trajectories
from companion.core.errors import ParameterError


def _roll(angle_rad: float):
    return (math.cos(angle_rad / 2.0), math.sin(angle_rad / 2.0), 0.0, 0.0)


def _angle(q) -> float:
    return 2.0 * math.atan2(math.sqrt(q[1] ** 2 + q[2] ** 2 + q[3] ** 2), q[0])


def _follow(q_d, tau_s, t_s, rate=3.84, dt_s=0.002):
    q = (1.0, 0.0, 0.0, 0.0)
    for _ in range(int(round(t_s / dt_s))):
        q, _w = sim._attitude_lag_step(q, q_d, tau_s, dt_s, rate, rate, rate)
    return q


def test_a_small_attitude_step_is_followed_as_a_first_order_lag():
    # GIVEN a 10 deg roll wanted from level, the lag 0.15 s (PX4's 1 / MC_ROLL_P)
    target = math.radians(10.0)
    for t_s in (0.15, 0.3, 0.6):
        # WHEN the filtered attitude follows it for t_s
        q = _follow(_roll(target), 0.15, t_s)
        # THEN it has come 1 - exp(-t / tau) of the way (to 1 % of the step), about the roll axis
        want = target * (1.0 - math.exp(-t_s / 0.15))
        assert _angle(q) == pytest.approx(want, rel=0.01)
        assert abs(q[2]) < 1e-12 and abs(q[3]) < 1e-12 and q[1] > 0


def test_a_large_attitude_step_turns_at_the_rate_limit():
    # GIVEN a 90 deg roll wanted and a rate limit of 1 rad/s
    q = _follow(_roll(math.pi / 2.0), 0.1, 0.5, rate=1.0)
    # THEN after 0.5 s it has turned 0.5 rad (the P law asks for far more than the limit)
    assert _angle(q) == pytest.approx(0.5, rel=1e-6)


def _spiral_run(**kw):
    veh = config.load_vehicle(config.resolve_preset("vehicles", "z410"))
    g = config.load_gains(config.resolve_preset("gains", "z410-pid"))
    traj = trajectories.build({"kind": "spiral", "frame": "paper", "center_m": [0.0, 0.0],
                               "radius_m": 4.0, "omega_rad_s": 0.6, "z0_m": 2.0,
                               "climb_rate_m_s": 0.1, "phase_deg": 0.0, "duration_s": 6.0,
                               "yaw": "constant", "yaw_deg": 0.0, "ramp_s": 2.0})
    return sim.simulate(veh, traj, g["position"], g["attitude"], None, loop=g["loop"], **kw)


def _tilt_error_deg(r) -> np.ndarray:
    def z(q):
        w, x, y, zz = q.T
        return np.stack([2 * (x * zz + w * y), 2 * (y * zz - w * x), 1 - 2 * (x * x + y * y)], 1)
    a, b = z(r.q_d), z(r.q)
    return np.degrees(np.arccos(np.clip((a * b).sum(1), -1.0, 1.0)))


def test_no_lag_is_the_simulator_as_it_was_and_a_lag_slows_the_attitude():
    base = _spiral_run()
    zero = _spiral_run(attitude_lag_s=0.0)
    # THEN 0 is the simulator without the option, bit for bit
    np.testing.assert_array_equal(base.p, zero.p)
    np.testing.assert_array_equal(base.q, zero.q)
    assert zero.attitude_lag_s == 0.0
    # AND with a lag the vehicle's thrust axis trails the wanted one, the more the longer the lag
    # (the simulator's own loop, no lag, is not the fastest: its feed-forward is the reference's
    # rate, not the setpoint's; docs/tuning.md)
    fast, slow = _spiral_run(attitude_lag_s=0.1), _spiral_run(attitude_lag_s=0.3)
    assert slow.attitude_lag_s == 0.3
    e1, e3 = (float(np.median(_tilt_error_deg(r)[100:])) for r in (fast, slow))
    assert 1.5 * e1 < e3


@pytest.mark.parametrize("bad", [-0.1, math.nan, 6.0, True, "0.1"])
def test_a_bad_attitude_lag_is_refused_by_name(bad):
    with pytest.raises(ParameterError, match="attitude_lag_s"):
        _spiral_run(attitude_lag_s=bad, duration_s=0.1)


def test_the_plant_spread_draws_the_lag_last_and_the_default_spread_is_unchanged():
    veh = config.load_vehicle(config.resolve_preset("vehicles", "z410")).to_mapping()
    runs = [({"kind": "hover", "position_m": [0.0, 0.0, -2.0], "duration_s": 2.0}, {})]
    plain = montecarlo.draw_conditions(veh, runs, 6, 7)
    plant = montecarlo.draw_conditions(veh, runs, 6, 7, spread=montecarlo.PLANT_SPREAD)
    lo, hi = montecarlo.PLANT_SPREAD["attitude_lag_s"]
    # THEN each plant condition has its lag, inside the spread, recorded with the draws
    assert all(lo <= c["attitude_lag_s"] <= hi and c["draw"]["attitude_lag_s"] == c["attitude_lag_s"]
               for c in plant)
    assert len({c["attitude_lag_s"] for c in plant}) == len(plant)
    # AND the default spread draws none (the paper vehicle's sets stay what they were)
    assert all("attitude_lag_s" not in c and "attitude_lag_s" not in c["draw"] for c in plain)
    # AND the first condition's other draws are the same (the lag is drawn last)
    first = dict(plant[0]["draw"])
    first.pop("attitude_lag_s")
    assert first == plain[0]["draw"] and plant[0]["seed"] == plain[0]["seed"]
