"""The delay schedule (companion/core/delay_schedule.py): the rule keeps the phase the lag and the
delay take at crossover, k = 1 up to the reference delay; the valley identification tells a delay
from a lag of the same low-frequency delay; the schedule is bounded and rate-limited and leaves
the step as it is at k = 1; the settings build it, the flag beats the file, old settings have none;
the flight log has its columns."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from companion.config import ConfigError
from companion.core.delay_schedule import (DelaySchedule, ValleyIdentifier, crossover_rad_s,
                                           phase_lag, scale_for)
from companion.core.errors import ParameterError
from companion.core.lag_compensation import LagIdentifier

DT = 0.01
REPO = Path(__file__).resolve().parents[2]
W = 2.0 * math.pi * 0.74


def test_the_rule_is_one_up_to_the_reference_delay_and_keeps_the_phase_beyond_it():
    for d in (0.0, 0.05, 0.15):
        assert scale_for(W, 0.05, d, 0.15, 0.5) == 1.0
    ks = [scale_for(W, 0.05, d, 0.15, 0.3) for d in (0.16, 0.2, 0.25, 0.3)]
    assert all(a > b for a, b in zip(ks, ks[1:])) and ks[0] < 1.0       # more delay, slower
    for d, k in zip((0.16, 0.2, 0.25, 0.3), ks):
        # the phase at the scaled crossover is the reference delay's at the unscaled one
        assert phase_lag(k, W, 0.05, d) == pytest.approx(phase_lag(1.0, W, 0.05, 0.15), abs=1e-9)
    # 0.1 s more than the reference behind a 50 ms lag, at 0.74 Hz (4.65 rad/s): by hand,
    # atan(0.2325 k) + 1.1625 k = atan(0.2325) + 0.6975 = 0.926 at k = 0.665
    assert scale_for(W, 0.05, 0.25, 0.15, 0.5) == pytest.approx(0.665, abs=0.002)
    assert scale_for(W, 0.05, 1.0, 0.15, 0.5) == 0.5                      # bounded below


def test_the_configured_crossover_is_the_shipped_gains_one_behind_the_autopilots_lag():
    gains = yaml.safe_load((REPO / "configs" / "gains" / "z410-fopid-splane.yaml").read_text())["position"]
    settings = yaml.safe_load((REPO / "configs" / "companion.yaml").read_text())
    hz = settings["outer_loop"]["delay_schedule"]["crossover_hz"]
    # PX4's identified attitude lag on default, 0.16 s: the whirl's frequency on lossy (0.75 Hz)
    assert crossover_rad_s(gains, 0.16) / (2 * math.pi) == pytest.approx(hz, rel=0.02)
    # a lag lowers it; a pure double integrator with kp alone crosses at sqrt(kp)
    assert crossover_rad_s(gains, 0.3) < crossover_rad_s(gains, 0.16) < crossover_rad_s(gains, 0.0)
    assert crossover_rad_s({"kp": 4.0, "ki": 0.0, "kd": 0.0}) == pytest.approx(2.0, rel=1e-6)


def _response(delay_s, tau_s, seconds, seed=0):
    """The commanded tilt (a few sinusoids and a slow circle) and the response of
    ``e^{-D s} / (1 + tau s)`` to it, sampled at DT: two lists of 2-tuples."""
    rng = np.random.default_rng(seed)
    f = rng.uniform(0.2, 2.0, 6)
    ph = rng.uniform(0, 2 * np.pi, (6, 2))
    t = np.arange(int(seconds / DT)) * DT
    u = np.stack([0.12 * np.cos(0.5 * t) + sum(0.02 * np.sin(2 * np.pi * f[i] * t + ph[i, j]) for i in range(6))
                  for j in range(2)], 1)
    n = int(round(delay_s / DT))
    a = -math.expm1(-DT / tau_s)
    y = np.zeros_like(u)
    y[0] = u[0]
    for k in range(1, len(t)):
        y[k] = y[k - 1] + a * (u[max(k - 1 - n, 0)] - y[k - 1])
    return [tuple(x) for x in u], [tuple(x) for x in y]


@pytest.mark.parametrize("delay_s,tau_s", [(0.1, 0.06), (0.2, 0.05), (0.04, 0.25)])
def test_the_valley_tells_a_delay_from_a_lag(delay_s, tau_s):
    # GIVEN the commanded tilt u and the response y of a delay in front of a lag
    u, y = _response(delay_s, tau_s, 40.0)
    lag = LagIdentifier(0.25, 0.05, 0.6, 5.0, 0.05, 1.0)
    valley = ValleyIdentifier(0.15, 0.3, 5.0, 0.1, 1.0)
    for k in range(1, len(u)):
        # the command of the last step against the measurement now (the step's order)
        valley.update(u[k - 1], y[k], lag.update(u[k - 1], y[k], DT), DT)
    # THEN the lag-only fit finds about the sum (more: the delay turns the phase faster than a
    # lag) and the valley the split
    assert delay_s + tau_s - 0.02 < lag.tau_s < delay_s + tau_s + 0.06
    assert valley.identified
    assert valley.delay_s == pytest.approx(delay_s + DT, abs=0.03)     # (DT: the step's own)


def _commands(sched, delay_s, tau_s, seconds):
    """Drive a schedule with a response of delay_s, tau_s; the (delay, k) it had per step."""
    u, y = _response(delay_s, tau_s, seconds)
    out = []
    for k in range(1, len(u)):
        w = math.sqrt(max(0.0, 1.0 - u[k - 1][0] ** 2 - u[k - 1][1] ** 2))
        # a unit quaternion whose body z has the NED x, y components u (small tilts: exact enough)
        sched.commanded(_q_for(u[k - 1]))
        sched.observe(_q_for(y[k]), DT)
        out.append((sched.delay_s, *sched.update(DT)))
        assert w > 0.0
    return out


def _q_for(bz):
    """A unit quaternion (w, x, y, z) with body_z_xy(q) = bz (no yaw)."""
    bx, by = bz
    bzz = math.sqrt(1.0 - bx * bx - by * by)
    # rotation from e_z to (bx, by, bzz): axis e_z x b, angle acos(bzz)
    ax, ay = -by, bx
    s = math.hypot(ax, ay)
    if s < 1e-12:
        return (1.0, 0.0, 0.0, 0.0)
    ang = math.acos(bzz)
    h = math.sin(ang / 2) / s
    return (math.cos(ang / 2), ax * h, ay * h, 0.0)


def test_q_for_gives_the_body_z_it_is_asked_for():
    from companion.core.lag_compensation import body_z_xy
    assert body_z_xy(_q_for((0.1, -0.2))) == pytest.approx((0.1, -0.2), abs=1e-12)


def test_the_schedule_slows_the_loop_for_a_long_round_trip_bounded_and_rate_limited():
    sched = DelaySchedule(delay_ref_s=0.15, k_min=0.5, k_rate=0.3)
    out = _commands(sched, 0.2, 0.05, 30.0)
    ks = [k for _, k, _ in out]
    # THEN k falls to the rule's value for the identified round trip, no faster than k_rate
    assert max(abs(a - b) for a, b in zip(ks, ks[1:])) <= 0.3 * DT + 1e-12
    assert 0.5 <= min(ks) and ks[-1] < 0.85
    d_end = out[-1][0]
    assert d_end == pytest.approx(0.21, abs=0.03)
    assert ks[-1] == pytest.approx(scale_for(sched.omega_c, sched.identifier.tau_s, d_end, 0.15, 0.5),
                                   abs=1e-6)
    assert [kz for _, _, kz in out] == [1.0] * len(out)            # vertical off: k_z stays 1


def test_a_round_trip_within_the_reference_leaves_k_at_one_and_the_reference_as_it_is():
    sched = DelaySchedule(delay_ref_s=0.15)
    out = _commands(sched, 0.06, 0.15, 20.0)
    assert all(k == 1.0 and kz == 1.0 for _, k, kz in out)
    rp, rv = (1.0, 2.0, 3.0), (0.1, 0.2, 0.3)
    got = sched.apply(rp, rv, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert got[0] is rp and got[1] is rv


def test_apply_scales_the_error_by_k_squared_and_its_rate_by_k():
    sched = DelaySchedule()
    sched.k, sched.k_z = 0.8, 0.5
    p, v = (1.0, -2.0, 3.0), (0.5, 0.0, -0.5)
    rp, rv = sched.apply((2.0, -1.0, 5.0), (1.5, 1.0, 0.5), p, v)
    assert [a - b for a, b in zip(rp, p)] == pytest.approx([0.64, 0.64, 0.5])
    assert [a - b for a, b in zip(rv, v)] == pytest.approx([0.8, 0.8, 0.5])


def test_reset_starts_again_at_the_reference():
    sched = DelaySchedule(delay_ref_s=0.15)
    _commands(sched, 0.2, 0.05, 20.0)
    assert sched.k < 1.0
    sched.reset()
    assert (sched.k, sched.k_z, sched.delay_s) == (1.0, 1.0, 0.15)


@pytest.mark.parametrize("kw,name", [({"crossover_hz": 0.0}, "crossover_hz"), ({"k_min": 0.0}, "k_min"),
                                     ({"k_rate": -1.0}, "k_rate"), ({"delay_ref_s": 0.5}, "delay_ref_s"),
                                     ({"delay_max_s": float("nan")}, "delay_max_s")])
def test_bad_parameters_are_refused_by_name(kw, name):
    with pytest.raises(ParameterError, match=name):
        DelaySchedule(**kw)


def _step(schedule):
    from companion.core import controllers
    from companion.core.position_loop import PositionLoop
    from companion.service import setpoint as sp
    from companion.service.step import ControlStep

    ctl = controllers.build({"type": "pid", "kp": 1.0, "ki": 0.0, "kd": 1.0, "output_limit": 20.0}, DT, 3)
    loop = PositionLoop(ctl, 1.4, 9.80665, math.radians(35.0), 0.08 * 1.4 * 9.80665 / 0.4,
                        0.9 * 1.4 * 9.80665 / 0.4)
    return ControlStep(loop, 1.4, 9.80665, sp.Limits(math.radians(35.0), 0.08, 0.9),
                       delay_schedule=schedule)


def _snap(p, v):
    from companion.service.telemetry import Snapshot
    return Snapshot(p=np.array(p, float), v=np.array(v, float), position_rx_s=0.0,
                    q=np.array([1.0, 0.0, 0.0, 0.0]), omega=np.zeros(3), attitude_rx_s=0.0,
                    acc_up=0.0, position_count=0)


def test_the_step_flies_as_without_it_at_k_one_and_logs_it():
    from companion.service.step import Reference

    ref = Reference((0.3, -0.2, -1.0), (0.1, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, 0.0)
    s = _snap((0.0, 0.0, -1.1), (0.0, 0.05, 0.0))
    sched_step, plain = _step(DelaySchedule()), _step(None)
    a, info = sched_step.compute(s, ref, 0.4, DT)
    b, base = plain.compute(s, ref, 0.4, DT)
    assert a == b and info.command.accel_f == base.command.accel_f
    assert info.schedule == (0.15, 1.0, 1.0)
    assert all(math.isnan(x) for x in base.schedule)
    # at k = 0.5 (a round trip so long that the rule gives k_min) the PD law sees a quarter of
    # the error and half its rate
    sched_step.schedule.identifier.delay_s = 1.0
    sched_step.schedule.k = 0.5
    _, info = sched_step.compute(s, ref, 0.4, DT)
    _, base = plain.compute(s, ref, 0.4, DT)
    assert info.command.accel_f[0] == pytest.approx(0.25 * 0.3 + 0.5 * 0.1)
    assert base.command.accel_f[0] == pytest.approx(0.3 + 0.1)


def test_the_settings_build_it_the_flag_beats_the_file_and_old_settings_have_none():
    from companion.schema import validate
    from companion.service import settings as st

    data = st.load()
    ds = data["outer_loop"]["delay_schedule"]
    on = st.delay_schedule(data, "on")
    assert on == {k: v for k, v in ds.items() if k != "enabled"}
    DelaySchedule(**on)
    assert st.delay_schedule(data, "off") is None
    assert (st.delay_schedule(data) is None) == (not ds["enabled"])
    old = {k: v for k, v in data.items() if k != "outer_loop"}
    assert st.delay_schedule(old) is None
    assert st.delay_schedule(old, "on") is not None              # the flag on old settings: defaults
    defaults = validate({}, st.SCHEMA["outer_loop"]["delay_schedule"], "defaults")
    defaults.pop("enabled")
    import inspect
    assert {k: p.default for k, p in inspect.signature(DelaySchedule).parameters.items()} == defaults


@pytest.mark.parametrize("mutate,key", [
    (lambda d: d.update(gain=3.0), "outer_loop.delay_schedule.gain"),
    (lambda d: d.update(k_min=0.0), "outer_loop.delay_schedule.k_min"),
    (lambda d: d.update(crossover_hz="fast"), "outer_loop.delay_schedule.crossover_hz"),
    (lambda d: d.update(enabled="yes"), "outer_loop.delay_schedule.enabled"),
    (lambda d: d.update(delay_ref_s=0.4, delay_max_s=0.3), "outer_loop.delay_schedule.delay_ref_s"),
])
def test_a_bad_settings_file_names_the_key(tmp_path, mutate, key):
    from companion.service import settings as st

    data = yaml.safe_load((REPO / "configs" / "companion.yaml").read_text())
    mutate(data["outer_loop"]["delay_schedule"])
    p = tmp_path / "s.yaml"
    p.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError) as e:
        st.delay_schedule(st.load(p), "on", str(p))
    assert key in str(e.value)


def test_the_flight_log_has_its_columns_only_when_it_is_on():
    from companion.service import recorder as rec
    on = rec.header(rec.columns(("p",), schedule=True))
    off = rec.header(rec.columns(("p",)))
    assert on[-3:] == ["sched_delay_s", "sched_k", "sched_k_z"]
    assert not any(n.startswith("sched_") for n in off) and on[:len(off)] == off
