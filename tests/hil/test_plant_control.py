"""The plant's onboard PX4-like cascade (hil/px4_control.py) on its own: the attitude P on the
canonical error quaternion (PX4's antipodal test), the position loop's hover thrust, NaN fields of
a setpoint, the thrust map, and the rate loop + mixer at hover.
"""
from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from companion.config import load_vehicle
from companion.core import quaternion as quat
from companion.core.mixer import Mixer
from hil.params import PX4_PARAMS, ParamTable
from hil.px4_control import AttitudeControl, Cascade, Gains, PositionControl

NAN = float("nan")


@pytest.fixture
def table():
    t = ParamTable(PX4_PARAMS, bytewise=True)
    t.set("MPC_THR_HOVER", 0.381)
    return t


@pytest.mark.parametrize("roll,pitch,yaw", [(0.3, -0.2, 2.9), (0.0, 0.0, math.pi - 0.01), (1.0, 0.5, -2.0)])
def test_attitude_control_gives_the_same_rates_for_q_and_minus_q(table, roll, pitch, yaw):
    # PX4's AttitudeControl test flips the sign of the quaternions on purpose to catch unwinding
    att = AttitudeControl(Gains.from_params(table))
    q = quat.from_euler(0.1, 0.05, 0.2)
    q_d = quat.from_euler(roll, pitch, yaw)
    ref = att.update(q, q_d, NAN)
    for sq, sd in itertools.product((1.0, -1.0), repeat=2):
        assert np.allclose(att.update(sq * q, sd * q_d, NAN), ref, atol=1e-12)


def test_attitude_control_is_zero_at_the_setpoint_and_limited_to_the_rate_maxima(table):
    gains = Gains.from_params(table)
    att = AttitudeControl(gains)
    q = quat.from_euler(0.2, -0.1, 1.0)
    assert np.allclose(att.update(q, q, NAN), 0.0, atol=1e-12)
    far = att.update(quat.from_euler(0, 0, 0), quat.from_euler(0, 0, 3.0), NAN)
    assert np.all(np.abs(far) <= gains.rate_max + 1e-12)
    assert far[2] == pytest.approx(gains.rate_max[2])          # a big yaw error saturates yaw rate


def test_yaw_rate_feed_forward_is_about_the_earth_vertical(table):
    att = AttitudeControl(Gains.from_params(table))
    q = quat.from_euler(0.0, 0.0, 0.7)
    assert np.allclose(att.update(q, q, 0.5), [0.0, 0.0, 0.5], atol=1e-12)


def test_the_position_loop_hovers_at_mpc_thr_hover_level(table):
    pc = PositionControl(Gains.from_params(table))
    p = np.array([1.0, 2.0, -3.0])
    thr = pc.update(p, np.zeros(3), np.full(3, NAN), p, np.zeros(3), np.zeros(3), 0.01, landed=False)
    assert np.allclose(thr, [0.0, 0.0, -0.381], atol=1e-9)


def test_nan_fields_are_not_given_and_a_velocity_setpoint_alone_is_flown(table):
    pc = PositionControl(Gains.from_params(table))
    thr = pc.update(np.full(3, NAN), np.array([1.0, 0.0, 0.0]), np.full(3, NAN), np.zeros(3), np.zeros(3),
                    np.zeros(3), 0.01, landed=False)
    # north acceleration asked for: the thrust vector (NED) points north and up
    assert thr[0] > 0.0 and abs(thr[1]) < 1e-12 and np.isfinite(thr).all()


def test_the_tilt_is_limited_to_mpc_tiltmax_air(table):
    gains = Gains.from_params(table)
    pc = PositionControl(gains)
    thr = pc.update(np.array([100.0, 0.0, 0.0]), np.zeros(3), np.full(3, NAN), np.zeros(3), np.zeros(3),
                    np.zeros(3), 0.01, landed=False)
    tilt = math.acos(-thr[2] / np.linalg.norm(thr))
    assert tilt <= gains.tilt_max_rad + 1e-6


def test_rate_loop_and_mixer_at_hover_give_the_hover_rotor_speed(table):
    vehicle = load_vehicle("z410")
    cas = Cascade(table, vehicle, Mixer(vehicle))
    cas.set_attitude(np.array([1.0, 0.0, 0.0, 0.0]), vehicle.hover_thrust_norm)
    cas.attitude_step(np.array([1.0, 0.0, 0.0, 0.0]))
    speeds = cas.rate_step((0.0, 0.0, 0.0), 0.002, landed=False, max_thrust_n=vehicle.max_thrust_n)
    assert np.allclose(speeds, vehicle.hover_rotor_speed_rad_s, rtol=1e-9)


def test_changed_gains_are_picked_up_on_refresh(table):
    vehicle = load_vehicle("z410")
    cas = Cascade(table, vehicle, Mixer(vehicle))
    table.set("MC_ROLL_P", 4.0)
    cas.refresh_gains()
    assert cas.att.gains.att_p[0] == 4.0 and cas.pos.gains is cas.gains


def test_with_full_yaw_weight_the_rate_setpoint_is_p_times_the_cores_error_vector(table):
    # the float fast path agrees with companion.core.quaternion's eq. 20 (PX4 form)
    table.set("MC_YAW_WEIGHT", 1.0)
    gains = Gains.from_params(table)
    att = AttitudeControl(gains)
    rng = np.random.default_rng(3)
    for _ in range(50):
        q = quat.qnormalize(rng.normal(size=4))
        q_d = quat.qnormalize(q + 0.2 * rng.normal(size=4))
        expected = np.clip(gains.att_p * quat.error_vector(q_d, q), -gains.rate_max, gains.rate_max)
        assert np.allclose(att.update(q, q_d, NAN), expected, atol=1e-9)


# -- PX4's ControlMath geometry, ported into hil/ (not the companion's own) ----------------------
from hil.px4_control import bodyz_to_attitude_px4, limit_tilt_px4  # noqa: E402


@pytest.mark.parametrize("bz,yaw", [((0.0, 0.0, 1.0), 0.0), ((0.0, 0.0, 1.0), 2.5), ((0.3, -0.2, 0.9), 0.7),
                                    ((-0.5, 0.4, 0.3), -2.9), ((0.1, 0.2, -0.9), 1.0)])
def test_bodyz_to_attitude_puts_body_z_on_the_vector_and_the_nose_on_the_yaw(bz, yaw):
    q = bodyz_to_attitude_px4(*bz, yaw)
    assert np.linalg.norm(q) == pytest.approx(1.0)
    r = quat.to_rotation_matrix(q)
    assert np.allclose(r[:, 2], np.array(bz) / np.linalg.norm(bz), atol=1e-12)
    # body x lies in the vertical plane of the yaw direction (y_C is orthogonal to it)
    assert abs(r[:, 0] @ np.array([-math.sin(yaw), math.cos(yaw), 0.0])) < 1e-12
    # the nose to the front, upside down too (PX4 flips body x when body z points up)
    assert r[:, 0] @ np.array([math.cos(yaw), math.sin(yaw), 0.0]) > 0.0


def test_bodyz_to_attitude_of_a_level_body_z_is_the_yaw_rotation_and_zero_is_level():
    q = bodyz_to_attitude_px4(0.0, 0.0, 1.0, 0.8)
    assert abs(float(np.dot(q, quat.from_euler(0.0, 0.0, 0.8)))) == pytest.approx(1.0)
    q0 = bodyz_to_attitude_px4(0.0, 0.0, 0.0, 0.0)
    assert np.allclose(np.abs(q0), [1.0, 0.0, 0.0, 0.0])


def test_limit_tilt_clips_the_angle_keeps_the_direction_and_tilts_straight_up_towards_x():
    lim = math.radians(35.0)
    inside = (0.2, -0.1, math.sqrt(1 - 0.05))
    assert np.allclose(limit_tilt_px4(*inside, lim), inside, atol=1e-12)
    far = np.array([0.8, 0.6, 0.0])
    out = np.array(limit_tilt_px4(*far, lim))
    assert math.acos(out[2]) == pytest.approx(lim)
    assert out[1] / out[0] == pytest.approx(0.75)
    # PX4: no horizontal part to keep -> the rejection is +x
    up = np.array(limit_tilt_px4(0.0, 0.0, -1.0, lim))
    assert np.allclose(up, [math.sin(lim), 0.0, math.cos(lim)], atol=1e-12)


# -- PX4's control allocation on the rotor geometry (hil/px4_allocation.py) ----------------------
from hil.px4_allocation import ControlAllocation, normalised_mix  # noqa: E402


def test_the_normalised_mix_of_a_quad_x_is_pxs_0707_roll_pitch_and_unit_yaw_and_thrust():
    mix = normalised_mix(load_vehicle("sih"))
    assert np.allclose(np.abs(mix[:, 0]), math.sqrt(0.5)) and np.allclose(np.abs(mix[:, 1]), math.sqrt(0.5))
    assert np.allclose(np.abs(mix[:, 2]), 1.0) and np.allclose(mix[:, 3], 1.0)
    # and it inverts the geometry: a unit roll torque from the mix gives a pure roll torque
    from companion.core.mixer import Mixer
    v = load_vehicle("sih")
    u = 0.5 + 0.1 * mix[:, 0]
    _, tau = Mixer(v).forces(u * v.rotor_max_rad_s)
    assert tau[0] == pytest.approx(0.2 * 5.0 * 4 * 0.1 * math.sqrt(0.5))      # + roll, SIH's lever
    assert abs(tau[1]) < 1e-12 and abs(tau[2]) < 1e-12


def test_allocation_keeps_the_commands_in_range_and_gives_roll_priority_over_yaw():
    a = ControlAllocation(load_vehicle("sih"))
    for roll, pitch, yaw, thrust in itertools.product((-1.0, 0.0, 0.6), (0.0, 0.8), (-1.0, 0.0, 1.0), (0.1, 0.5, 0.95)):
        u = a.allocate(roll, pitch, yaw, thrust)
        assert all(0.0 <= x <= 1.0 for x in u)
    mix = a.mix
    # a roll torque that fits is given in full even with a large yaw request: yaw is cut first
    u = np.array(a.allocate(0.3, 0.0, 1.0, 0.5))
    got = np.linalg.lstsq(mix, u, rcond=None)[0]
    assert got[0] == pytest.approx(0.3, abs=1e-6) and 0.0 < got[2] < 1.0
    # airmode off: thrust is never raised to make room (a saturating roll at low thrust is cut)
    u = np.array(a.allocate(1.0, 0.0, 0.0, 0.2))
    got = np.linalg.lstsq(mix, u, rcond=None)[0]
    assert got[3] <= 0.2 + 1e-9 and got[0] < 1.0


def test_the_sih_cascade_hovers_on_the_geometry_allocation():
    from hil.plant import Plant
    from hil.scenario import load_scenario
    plant = Plant(load_scenario("px4-sih"))
    assert plant.cascade.allocation is not None
    from pymavlink.dialects.v20 import common as mavlink
    gcs = mavlink.MAVLink(None, srcSystem=1, srcComponent=195)
    for cmd, params in ((400, (1, 0, 0, 0, 0, 0, 0)), (22, (0, 0, 0, 0, NAN, NAN, NAN))):
        plant.feed(gcs.command_long_encode(1, 1, cmd, 0, *params).pack(gcs))
        plant.step(10)
    plant.run_for(15.0)
    s = plant.state()
    assert plant.autopilot.mode_name() == "Hold"
    assert abs(s.p[2] + 2.5) < 0.8 and np.linalg.norm(s.v) < 0.3 and np.linalg.norm(s.omega) < 0.2
