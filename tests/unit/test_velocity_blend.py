"""The velocity blend (companion/core/velocity_blend.py): a consistent estimate passes as it is, a
position that moves without its velocity showing it gives the loop that rate, bounded, re-anchored
after a gap, reset on bad input; how the flight step and the settings use it."""
from __future__ import annotations

import math

import numpy as np
import pytest
import yaml

from companion.config import ConfigError
from companion.core.errors import ParameterError
from companion.core.velocity_blend import VelocityBlend, VelocityBlendConfig

DT = 0.01


def _fly(blend, p_of_t, v_of_t, seconds, every=2):
    """Samples every ``every`` steps (50 Hz telemetry in a 100 Hz loop); the blend's velocity per step."""
    out = []
    p, v = p_of_t(0.0), v_of_t(0.0)
    for k in range(int(round(seconds / DT))):
        fresh = k % every == 0
        if fresh:
            p, v = p_of_t(k * DT), v_of_t(k * DT)
        out.append(blend.update(p, v, DT, fresh=fresh))
    return out


def test_an_estimate_whose_velocity_integrates_to_its_position_passes_as_it_is():
    # GIVEN a vehicle at a constant acceleration whose velocity is its position's derivative
    a = (0.7, -1.2, 0.3)
    p = lambda t: tuple(1.0 + 2.0 * t + 0.5 * a[i] * t * t for i in range(3))
    v = lambda t: tuple(2.0 + a[i] * t for i in range(3))
    blend = VelocityBlend(0.3)
    out = _fly(blend, p, v, 5.0)
    # THEN the residual is zero (the velocity's trapezoid is exact there) and v goes through
    assert blend.residual == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)
    assert out[-1] == pytest.approx(v(4.98), abs=1e-9)


def test_a_position_that_moves_without_its_velocity_gives_the_loop_that_rate():
    # GIVEN an estimate whose position creeps north at 0.2 m/s (estimator corrections) while its
    # velocity says it is at rest
    blend = VelocityBlend(0.3)
    out = _fly(blend, lambda t: (0.2 * t, 0.0, 0.0), lambda t: (0.0, 0.0, 0.0), 3.0)
    # THEN after ten time constants the loop sees the creep as velocity, and nothing else
    assert out[-1] == pytest.approx((0.2, 0.0, 0.0), abs=1e-4)
    # and it got there as a first-order low-pass of tau_s: 63 % after one time constant
    k = int(round(0.3 / DT))
    assert 0.55 * 0.2 < out[k][0] < 0.72 * 0.2


def test_the_correction_keeps_to_its_limit_and_a_jump_is_no_rate_at_all():
    # GIVEN a creep faster than the limit: the correction stops at the limit
    blend = VelocityBlend(0.3, limit_m_s=0.5)
    out = _fly(blend, lambda t: (2.0 * t, 0.0, 0.0), lambda t: (0.0, 0.0, 0.0), 3.0)
    assert max(math.hypot(*o) for o in out) <= 0.5 + 1e-12
    assert out[-1][0] == pytest.approx(0.5, abs=1e-9)
    # GIVEN a position reset of the estimator: a 2 m jump in one sample (100 m/s over 20 ms)
    blend = VelocityBlend(0.3, limit_m_s=0.5)
    jump = lambda t: (2.0 if t >= 1.0 else 0.0, 0.0, 0.0)
    out = _fly(blend, jump, lambda t: (0.0, 0.0, 0.0), 3.0)
    # THEN it only re-anchors: no correction at any step
    assert max(math.hypot(*o) for o in out) == 0.0


def test_a_sample_after_a_gap_only_re_anchors_and_bad_input_resets():
    blend = VelocityBlend(0.3)
    _fly(blend, lambda t: (0.2 * t, 0.0, 0.0), lambda t: (0.0, 0.0, 0.0), 3.0)
    settled = blend.residual
    # GIVEN 0.3 s without a fresh sample, then one 5 m away: anchored, not a rate
    for _ in range(30):
        blend.update((0.6, 0.0, 0.0), (0.0, 0.0, 0.0), DT, fresh=False)
    blend.update((5.6, 0.0, 0.0), (0.0, 0.0, 0.0), DT, fresh=True)
    assert blend.residual == settled
    # a non-finite sample resets and passes the velocity as it is
    assert blend.update((math.nan, 0.0, 0.0), (1.0, 2.0, 3.0), DT) == (1.0, 2.0, 3.0)
    assert blend.residual == (0.0, 0.0, 0.0)


@pytest.mark.parametrize("kw", [dict(tau_s=0.0), dict(tau_s=-1.0), dict(tau_s=math.nan),
                                dict(tau_s=0.3, limit_m_s=-0.1), dict(tau_s=True)])
def test_bad_parameters_are_refused(kw):
    with pytest.raises(ParameterError):
        VelocityBlend(**kw)


def _step(blend):
    from companion.core import controllers
    from companion.core.position_loop import PositionLoop
    from companion.service import setpoint as sp
    from companion.service.step import ControlStep

    ctl = controllers.build({"type": "pid", "kp": 1.0, "ki": 0.0, "kd": 1.0, "output_limit": 20.0}, DT, 3)
    loop = PositionLoop(ctl, 1.4, 9.80665, math.radians(35.0), 0.08 * 1.4 * 9.80665 / 0.4,
                        0.9 * 1.4 * 9.80665 / 0.4)
    return ControlStep(loop, 1.4, 9.80665, sp.Limits(math.radians(35.0), 0.08, 0.9), velocity_blend=blend)


def _snap(p, v, count):
    from companion.service.telemetry import Snapshot
    return Snapshot(p=np.array(p, float), v=np.array(v, float), position_rx_s=0.0,
                    q=np.array([1.0, 0.0, 0.0, 0.0]), omega=np.zeros(3), attitude_rx_s=0.0,
                    acc_up=0.0, position_count=count)


def test_the_step_adds_the_residual_to_the_error_rate_and_resets_it_on_a_level_setpoint():
    from companion.service.step import Reference

    ref = Reference((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, 0.0)
    blended, plain = _step(VelocityBlend(0.3)), _step(None)
    # GIVEN a position creeping east at 0.3 m/s, its velocity saying rest
    for k in range(300):
        s = _snap((0.0, 0.003 * k, 0.0), (0.0, 0.0, 0.0), k // 2)
        _, info = blended.compute(s, ref, 0.4, DT)
        _, base = plain.compute(s, ref, 0.4, DT)
    # THEN the blended step logs the creep and its derivative term resists it (kd 1: -0.3 m/s^2)
    assert info.blend_r == pytest.approx((0.0, 0.3, 0.0), abs=1e-3)
    assert info.command.accel_f[1] == pytest.approx(base.command.accel_f[1] - 0.3, abs=2e-3)
    # a plain step logs nothing of it
    assert all(math.isnan(x) for x in base.blend_r)
    blended.level(0.0, 0.4)
    assert blended.blend.residual == (0.0, 0.0, 0.0)


def _settings_file(tmp_path, mutate):
    from pathlib import Path
    repo = Path(__file__).resolve().parents[2]
    data = yaml.safe_load((repo / "configs" / "companion.yaml").read_text())
    mutate(data["outer_loop"]["velocity_blend"])
    p = tmp_path / "s.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


def test_the_settings_build_it_the_flag_beats_the_file_and_old_settings_have_none():
    from companion.schema import validate
    from companion.service import settings as st

    data = st.load()
    vb = data["outer_loop"]["velocity_blend"]
    assert set(vb) == {"enabled", "tau_s", "limit_m_s"}
    assert st.velocity_blend(data, "on").as_dict() == {"tau_s": vb["tau_s"], "limit_m_s": vb["limit_m_s"]}
    assert st.velocity_blend(data, "off") is None
    assert (st.velocity_blend(data) is None) == (not vb["enabled"])
    # a flight's recorded settings from before the section existed: no blend
    old = {k: v for k, v in data.items() if k != "outer_loop"}
    assert st.velocity_blend(old) is None
    defaults = validate({}, st.SCHEMA["outer_loop"]["velocity_blend"], "defaults")
    defaults.pop("enabled")
    assert VelocityBlendConfig().as_dict() == defaults


@pytest.mark.parametrize("mutate,key", [
    (lambda d: d.update(gain=3.0), "outer_loop.velocity_blend.gain"),
    (lambda d: d.update(tau_s=0.0), "outer_loop.velocity_blend.tau_s"),
    (lambda d: d.update(limit_m_s="big"), "outer_loop.velocity_blend.limit_m_s"),
    (lambda d: d.update(enabled="yes"), "outer_loop.velocity_blend.enabled"),
])
def test_a_wrong_blend_key_is_refused_naming_it(tmp_path, mutate, key):
    from companion.service import settings as st

    with pytest.raises(ConfigError) as e:
        st.load(_settings_file(tmp_path, mutate))
    assert key in str(e.value)
