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
