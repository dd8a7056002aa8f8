"""The linear thrust model (``thrust_model: linear``, PX4 SIH) and the ``sih`` vehicle preset."""
import math

import numpy as np
import pytest

from companion.config import ConfigError, load_vehicle
from companion.core.mixer import Mixer
from companion.core.quadrotor import Quadrotor
from companion.core.vehicle import VehicleParams


def test_the_sih_preset_has_sihs_parameters():
    v = load_vehicle("sih")
    assert v.thrust_model == "linear" and v.mass_kg == 1.0
    assert v.inertia.tolist() == [0.025, 0.025, 0.030]
    assert v.max_thrust_n == pytest.approx(20.0)              # 4 x SIH_T_MAX
    assert v.hover_thrust_norm == pytest.approx(9.80665 / 20.0)
    assert v.drag_linear.tolist() == [1.0] * 3 and v.drag_angular.tolist() == [0.025] * 3
    assert v.motor_tau_s == 0.05


def test_thrust_and_torque_are_linear_in_the_command_with_sihs_signs():
    v = load_vehicle("sih")
    m = Mixer(v)
    wmax = v.rotor_max_rad_s
    t_half, _ = m.forces([0.5 * wmax] * 4)
    t_full, _ = m.forces([wmax] * 4)
    assert t_half == pytest.approx(10.0) and t_full == pytest.approx(20.0)   # linear, not squared
    # SIH: Mx = L T_MAX (-u0 + u1 + u2 - u3), My = L T_MAX (u0 - u1 + u2 - u3), Mz = Q_MAX (u0 + u1 - u2 - u3)
    for i, (sx, sy, sz) in enumerate(((-1, 1, 1), (1, -1, 1), (1, 1, -1), (-1, -1, -1))):
        u = np.zeros(4)
        u[i] = wmax
        _, tau = m.forces(u)
        assert tau == pytest.approx([sx * 0.2 * 5.0, sy * 0.2 * 5.0, sz * 0.1])


def test_the_inverse_mixer_and_the_model_hover_on_the_linear_map():
    v = load_vehicle("sih")
    m = Mixer(v)
    w = m.rotor_speeds(v.weight_n, np.array([0.01, -0.02, 0.003]))
    t, tau = m.forces(w)
    assert t == pytest.approx(v.weight_n) and tau == pytest.approx([0.01, -0.02, 0.003])
    q = Quadrotor(v)
    s = q.hover_state(p=[0.0, 0.0, -5.0])
    assert s.rotors[0] == pytest.approx(v.hover_thrust_norm * v.rotor_max_rad_s)
    s2 = q.step_n(s, s.rotors, 0.001, 2000)
    assert np.allclose(s2.p, [0.0, 0.0, -5.0], atol=1e-9) and np.allclose(s2.v, 0.0, atol=1e-9)


def test_the_default_model_is_unchanged_and_an_unknown_model_is_refused(tmp_path):
    z = load_vehicle("z410")
    assert z.thrust_model == "rotor_speed_squared" and "thrust_model" not in z.to_mapping()
    assert VehicleParams.from_mapping({**z.to_mapping(), "thrust_model": None}) == z
    assert z.hover_rotor_speed_rad_s == pytest.approx(math.sqrt(z.weight_n / (4 * z.thrust_coeff)))
    with pytest.raises(ValueError, match="^thrust_model"):
        VehicleParams.from_mapping({**z.to_mapping(), "thrust_model": "cubic"})
    text = (tmp_path / "v.yaml")
    src = load_vehicle("sih").to_mapping()
    src["thrust_model"] = "cubic"
    import yaml
    text.write_text(yaml.safe_dump(src))
    with pytest.raises(ConfigError) as info:
        load_vehicle(str(text))
    assert info.value.key == "thrust_model"
