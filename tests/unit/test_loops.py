"""The two loops of Fig. 2: position_loop (outer) and attitude_loop (inner).

The loops are tested around a controller whose output the test sets (``ScriptedController``), so
the geometry of the loops is checked on its own; the controllers have their own tests.
"""
from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from companion.core import quaternion as quat
from companion.core.attitude_loop import AttitudeLoop, error_vector_fast, error_vector_weighted
from companion.core.position_loop import PositionLoop, bodyz_to_attitude

G = 9.81
MASS = 1.5
TILT = math.radians(35.0)
T_MIN, T_MAX = 1.0, 40.0
ZERO = np.zeros(3)


class ScriptedController:
    """A 3-channel controller of the design.md shape whose output is ``gain_e * e + gain_r * e_rate
    + bias``, clipped to its limits; it records what it was given."""

    def __init__(self, gain_e=0.0, gain_r=0.0, bias=(0.0, 0.0, 0.0), limits=(-100.0, 100.0)):
        self.step_s = 0.01
        self.gain_e, self.gain_r = gain_e, gain_r
        self.bias = np.asarray(bias, dtype=float)
        self.output_limits = limits
        self.off_grid_steps = 0
        self.calls: list[tuple[np.ndarray, np.ndarray, float]] = []
        self._terms: dict[str, np.ndarray] = {}

    def reset(self):
        self.calls.clear()

    def update(self, error, error_rate, dt_s):
        e, r = np.asarray(error, float), np.asarray(error_rate, float)
        self.calls.append((e.copy(), r.copy(), dt_s))
        self._terms = {"p": self.gain_e * e, "d": self.gain_r * r}
        return np.clip(self.gain_e * e + self.gain_r * r + self.bias, *self.output_limits)

    @property
    def terms(self):
        return self._terms


def outer(ctrl=None, **kw) -> PositionLoop:
    args = dict(mass_kg=MASS, g=G, tilt_max_rad=TILT, thrust_min_n=T_MIN, thrust_max_n=T_MAX)
    args.update(kw)
    return PositionLoop(ctrl or ScriptedController(), **args)


def realised_accel(cmd, g=G, mass=MASS) -> np.ndarray:
    """The acceleration the command gives a drag-free body: R(q_d) [0, 0, -T] / m + g e_z."""
    return quat.rotate(cmd.q_d, [0.0, 0.0, -cmd.thrust_n]) / mass + np.array([0.0, 0.0, g])


def tilt_of(q) -> float:
    return math.acos(max(-1.0, min(1.0, quat.to_rotation_matrix(q)[2, 2])))


unit_quaternions = st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4).filter(
    lambda c: sum(x * x for x in c) > 1e-3).map(lambda c: quat.qnormalize(c))


# ---------------------------------------------------------------------------------------------
# position loop
# ---------------------------------------------------------------------------------------------
def test_hover_at_the_reference_gives_a_level_attitude_and_the_hover_thrust():
    # GIVEN a vehicle at rest on its reference, heading north
    loop = outer()
    # WHEN the loop runs
    cmd = loop.update(ZERO, ZERO, ZERO, 0.0, ZERO, ZERO, 0.01)
    # THEN the wanted attitude is level and the thrust carries the weight
    np.testing.assert_allclose(cmd.q_d, quat.IDENTITY, atol=1e-12)
    assert cmd.thrust_n == pytest.approx(MASS * G)
    assert not cmd.saturated


def test_the_controller_sees_the_position_error_and_the_velocity_error():
    # GIVEN a reference ahead of the vehicle and moving
    ctrl = ScriptedController()
    loop = outer(ctrl)
    # WHEN the loop runs once
    loop.update(np.array([1.0, 2.0, -3.0]), np.array([0.5, 0.0, 0.0]), ZERO, 0.0,
                np.array([0.5, 0.0, -1.0]), np.array([0.0, 0.25, 0.0]), 0.01)
    # THEN the controller got e = p_ref - p and e_dot = v_ref - v, and the step
    e, r, dt = ctrl.calls[-1]
    np.testing.assert_allclose(e, [0.5, 2.0, -2.0])
    np.testing.assert_allclose(r, [0.5, -0.25, 0.0])
    assert dt == 0.01


@pytest.mark.parametrize("yaw_deg", [-179.0, -90.0, -30.0, 0.0, 45.0, 120.0, 180.0])
def test_the_wanted_yaw_is_the_heading_of_the_wanted_attitude(yaw_deg):
    # GIVEN a loop asked for a sideways and forward acceleration at some heading
    loop = outer(ScriptedController(bias=(1.5, -2.0, 0.5)))
    yaw = math.radians(yaw_deg)
    # WHEN it runs
    cmd = loop.update(ZERO, ZERO, ZERO, yaw, ZERO, ZERO, 0.01)
    # THEN q_d heads where it was asked to (angles compared on the circle)
    assert math.cos(quat.yaw_of(cmd.q_d) - yaw) == pytest.approx(1.0, abs=1e-9)


@settings(max_examples=300, deadline=None)
@given(a=st.lists(st.floats(-60.0, 60.0), min_size=3, max_size=3),
       yaw=st.floats(-math.pi, math.pi))
def test_the_tilt_never_exceeds_its_limit_and_the_thrust_stays_in_its_range(a, yaw):
    # GIVEN any wanted acceleration
    loop = outer(ScriptedController(bias=a, limits=(-1e3, 1e3)))
    # WHEN the loop turns it into thrust and attitude
    cmd = loop.update(ZERO, ZERO, ZERO, yaw, ZERO, ZERO, 0.01)
    # THEN the tilt is within the limit, the thrust within its range, q_d is a unit quaternion
    assert tilt_of(cmd.q_d) <= TILT + 1e-9
    assert T_MIN <= cmd.thrust_n <= T_MAX
    assert np.linalg.norm(cmd.q_d) == pytest.approx(1.0)
    assert cmd.q_d[0] >= 0.0
    # AND the body z axis of q_d is the one the loop reports
    np.testing.assert_allclose(quat.to_rotation_matrix(cmd.q_d)[:, 2], cmd.body_z, atol=1e-9)


@pytest.mark.parametrize("a", [(1.0, 0.0, 0.0), (0.0, -2.0, 0.0), (1.0, 1.0, -2.0), (-3.0, 0.5, 1.5),
                               (0.0, 0.0, -5.0), (0.0, 0.0, 4.0)])
def test_an_unlimited_command_realises_the_wanted_acceleration(a):
    # GIVEN a wanted acceleration well inside the tilt and thrust limits
    loop = outer(ScriptedController(bias=a))
    # WHEN the loop runs
    cmd = loop.update(ZERO, ZERO, ZERO, 0.3, ZERO, ZERO, 0.01)
    # THEN thrust along -z_b of q_d gives exactly that acceleration, and nothing is saturated
    np.testing.assert_allclose(realised_accel(cmd), a, atol=1e-9)
    assert not cmd.saturated


def test_a_tilt_limited_command_keeps_the_vertical_acceleration_and_the_direction():
    # GIVEN a horizontal acceleration of 2 g, far beyond a 35 degree tilt
    loop = outer(ScriptedController(bias=(2 * G, 2 * G, 0.0)))
    # WHEN the loop runs
    cmd = loop.update(ZERO, ZERO, ZERO, 0.0, ZERO, ZERO, 0.01)
    got = realised_accel(cmd)
    # THEN the tilt is at the limit, the altitude is held (PX4's projection), the direction kept
    assert tilt_of(cmd.q_d) == pytest.approx(TILT)
    assert got[2] == pytest.approx(0.0, abs=1e-9)
    assert got[0] == pytest.approx(got[1])
    assert math.hypot(got[0], got[1]) == pytest.approx(G * math.tan(TILT))
    assert cmd.saturated and cmd.tilt_limited and not cmd.thrust_limited


def test_at_the_thrust_limit_the_vertical_share_has_priority():
    # GIVEN a climb and a horizontal acceleration that together need more than the maximum thrust
    loop = outer(ScriptedController(bias=(20.0, 0.0, -12.0)), tilt_max_rad=math.radians(60.0))
    # WHEN the loop runs
    cmd = loop.update(ZERO, ZERO, ZERO, 0.0, ZERO, ZERO, 0.01)
    got = realised_accel(cmd)
    # THEN the thrust is at its maximum, the vertical acceleration is the one asked for,
    # and the horizontal one is what is left (less than asked, same sign)
    assert cmd.thrust_n == pytest.approx(T_MAX)
    assert got[2] == pytest.approx(-12.0)
    assert 0.0 < got[0] < 20.0
    assert cmd.saturated and cmd.thrust_limited


def test_a_wanted_fall_faster_than_gravity_gives_minimum_thrust_and_a_level_attitude():
    # GIVEN a downward acceleration beyond g
    loop = outer(ScriptedController(bias=(0.0, 0.0, 2 * G)))
    # WHEN the loop runs
    cmd = loop.update(ZERO, ZERO, ZERO, 0.7, ZERO, ZERO, 0.01)
    # THEN the vehicle stays level (no arbitrary tilt), keeps its heading, at minimum thrust
    assert tilt_of(cmd.q_d) == pytest.approx(0.0, abs=1e-9)
    assert quat.yaw_of(cmd.q_d) == pytest.approx(0.7)
    assert cmd.thrust_n == T_MIN
    assert cmd.saturated


def test_the_saturation_flag_reports_a_controller_at_its_output_limit():
    # GIVEN a controller whose output is clipped at +-2 m/s^2
    loop = outer(ScriptedController(gain_e=1.0, limits=(-2.0, 2.0)))
    # WHEN the error is small, then large
    small = loop.update(np.array([0.5, 0.0, 0.0]), ZERO, ZERO, 0.0, ZERO, ZERO, 0.01)
    large = loop.update(np.array([5.0, 0.0, 0.0]), ZERO, ZERO, 0.0, ZERO, ZERO, 0.01)
    # THEN only the large one is flagged, as a controller limit
    assert not small.saturated
    assert large.saturated and large.control_limited and not large.tilt_limited


def test_feed_forward_adds_the_reference_acceleration_and_can_be_switched_off():
    # GIVEN a reference accelerating east and a controller with no output of its own
    a_ref = np.array([0.0, 3.0, 0.0])
    with_ff, without_ff = outer(), outer(feedforward=False)
    # WHEN both loops run
    c1 = with_ff.update(ZERO, ZERO, a_ref, 0.0, ZERO, ZERO, 0.01)
    c2 = without_ff.update(ZERO, ZERO, a_ref, 0.0, ZERO, ZERO, 0.01)
    # THEN only the one with feed-forward asks for it
    np.testing.assert_allclose(realised_accel(c1), a_ref, atol=1e-9)
    np.testing.assert_allclose(realised_accel(c2), ZERO, atol=1e-9)


def test_the_control_noise_offset_is_added_to_the_controller_output():
    # GIVEN a controller with no output and an injected offset
    loop = outer()
    # WHEN the loop runs with an acceleration offset
    cmd = loop.update(ZERO, ZERO, ZERO, 0.0, ZERO, ZERO, 0.01, accel_offset=np.array([0.0, 0.0, -1.0]))
    # THEN the command realises it
    np.testing.assert_allclose(realised_accel(cmd), [0.0, 0.0, -1.0], atol=1e-9)


@pytest.mark.parametrize("which", ["p_ref", "v_ref", "a_ref", "p", "v"])
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_a_non_finite_input_is_refused(which, bad):
    # GIVEN a loop and one non-finite component in one input
    loop = outer()
    args = {k: np.zeros(3) for k in ("p_ref", "v_ref", "a_ref", "p", "v")}
    args[which][1] = bad
    # WHEN / THEN the update refuses it
    with pytest.raises(ValueError, match=which):
        loop.update(args["p_ref"], args["v_ref"], args["a_ref"], 0.0, args["p"], args["v"], 0.01)


def test_a_non_finite_yaw_or_step_is_refused():
    loop = outer()
    with pytest.raises(ValueError, match="yaw_ref"):
        loop.update(ZERO, ZERO, ZERO, math.nan, ZERO, ZERO, 0.01)
    with pytest.raises(ValueError, match="dt_s"):
        loop.update(ZERO, ZERO, ZERO, 0.0, ZERO, ZERO, 0.0)


@pytest.mark.parametrize("kw", [dict(mass_kg=0.0), dict(tilt_max_rad=math.radians(90.0)),
                                dict(tilt_max_rad=0.0), dict(thrust_min_n=50.0),
                                dict(thrust_max_n=MASS * G * 0.9), dict(g=math.nan)])
def test_impossible_limits_are_refused_at_construction(kw):
    with pytest.raises(ValueError):
        outer(**kw)


def test_bodyz_to_attitude_puts_the_body_z_axis_where_it_is_asked():
    # GIVEN a few tilted body z axes and yaws
    rng = np.random.default_rng(7)
    for _ in range(200):
        z = rng.normal(size=3)
        z[2] = abs(z[2]) + 0.1
        z /= np.linalg.norm(z)
        yaw = rng.uniform(-math.pi, math.pi)
        # WHEN the attitude is built
        q = bodyz_to_attitude(*z.tolist(), yaw)
        R = quat.to_rotation_matrix(q)
        # THEN its third column is z and its body x axis lies in the vertical plane of the yaw
        np.testing.assert_allclose(R[:, 2], z, atol=1e-9)
        np.testing.assert_allclose(q, quat.from_rotation_matrix(R), atol=1e-12)
        assert R[0, 0] * -math.sin(yaw) + R[1, 0] * math.cos(yaw) == pytest.approx(0.0, abs=1e-9)


# ---------------------------------------------------------------------------------------------
# attitude loop
# ---------------------------------------------------------------------------------------------
INERTIA = np.array([0.02, 0.025, 0.04])
RATE_MAX = np.array([3.5, 3.5, 3.0])


def inner(ctrl=None, **kw) -> AttitudeLoop:
    return AttitudeLoop(ctrl or ScriptedController(gain_e=40.0, gain_r=8.0), INERTIA, RATE_MAX, **kw)


@settings(max_examples=300, deadline=None)
@given(q_d=unit_quaternions, q=unit_quaternions)
def test_the_fast_error_vector_equals_quaternion_error_vector(q_d, q):
    # (except at an exact half turn, where PX4's canonical form also fixes the sign)
    assume(abs(quat.qmul(quat.qconj(q), q_d)[0]) > 1e-9)
    np.testing.assert_allclose(error_vector_fast(q_d, q), quat.error_vector(q_d, q), atol=1e-12)


def test_a_half_turn_error_commands_the_same_for_q_and_minus_q():
    # GIVEN an error of exactly half a turn (w = 0), where "w >= 0" does not pick a sign
    q_d, q = np.array([0.0, 0.0, 0.0, 1.0]), np.array([0.0, 0.0, 1.0, 0.0])
    # THEN PX4's canonical form (first non-zero component positive) decides the same for both
    assert error_vector_fast(q_d, q) == error_vector_fast(q_d, -q) == error_vector_fast(-q_d, q)


@settings(max_examples=200, deadline=None)
@given(q_d=unit_quaternions, q=unit_quaternions,
       omega=st.lists(st.floats(-5.0, 5.0), min_size=3, max_size=3))
def test_antipodal_quaternions_command_the_same_torque_and_rates(q_d, q, omega):
    # GIVEN a wanted and an actual attitude, each also given with flipped sign (PX4's test)
    results_t, results_r = [], []
    for sd, sa in itertools.product((1.0, -1.0), repeat=2):
        loop = inner()
        # WHEN the loop runs on each sign combination
        results_t.append(loop.update_torque(sd * q_d, sa * q, omega, 0.002))
        results_r.append(loop.update_rates(sd * q_d, sa * q, 0.002))
    # THEN all four commands are the same (no unwinding)
    for t, r in zip(results_t[1:], results_r[1:]):
        np.testing.assert_allclose(t, results_t[0], atol=1e-12)
        np.testing.assert_allclose(r, results_r[0], atol=1e-12)


def test_no_error_and_no_rotation_gives_no_torque():
    loop = inner()
    q = quat.from_euler(0.2, -0.1, 1.0)
    np.testing.assert_allclose(loop.update_torque(q, q, ZERO, 0.002), ZERO, atol=1e-15)


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_a_small_error_about_an_axis_gives_a_torque_towards_the_wanted_attitude(axis):
    # GIVEN the vehicle level and the wanted attitude rotated 0.1 rad about one body axis
    ctrl = ScriptedController(gain_e=10.0)
    loop = inner(ctrl, gyroscopic=False)
    rv = np.zeros(3)
    rv[axis] = 0.1
    # WHEN the loop runs
    tau = loop.update_torque(quat.from_rotation_vector(rv), quat.IDENTITY, ZERO, 0.002)
    # THEN the torque acts about that axis, positive, as inertia * gain * (2 sin(angle/2))
    expected = np.zeros(3)
    expected[axis] = INERTIA[axis] * 10.0 * 2.0 * math.sin(0.05)
    np.testing.assert_allclose(tau, expected, atol=1e-12)


def test_the_torque_is_inertia_times_the_controller_output_plus_the_gyroscopic_term():
    # GIVEN a controller with a fixed output and a spinning body
    ctrl = ScriptedController(bias=(1.0, -2.0, 0.5))
    omega = np.array([0.3, -0.7, 1.1])
    loop = inner(ctrl)
    # WHEN the loop runs with the attitude on target
    tau = loop.update_torque(quat.IDENTITY, quat.IDENTITY, omega, 0.002)
    # THEN tau = I u + w x (I w)
    expected = INERTIA * np.array([1.0, -2.0, 0.5]) + np.cross(omega, INERTIA * omega)
    np.testing.assert_allclose(tau, expected, atol=1e-12)
    # AND the controller got the rate error -omega
    np.testing.assert_allclose(ctrl.calls[-1][1], -omega)


def test_a_rate_feed_forward_enters_the_error_rate():
    ctrl = ScriptedController()
    loop = inner(ctrl)
    loop.update_torque(quat.IDENTITY, quat.IDENTITY, np.array([0.1, 0.0, 0.0]), 0.002,
                       omega_ff=np.array([0.5, 0.0, -0.2]))
    np.testing.assert_allclose(ctrl.calls[-1][1], [0.4, 0.0, -0.2])


def test_the_rate_form_is_the_attitude_p_law_and_respects_the_rate_limits():
    # GIVEN a small and a large roll error
    loop = inner(attitude_p=(6.5, 6.5, 2.8))
    small = loop.update_rates(quat.from_rotation_vector([0.1, 0.0, 0.0]), quat.IDENTITY, 0.002)
    assert not loop.saturated
    large = loop.update_rates(quat.from_rotation_vector([0.0, 0.0, 2.0]), quat.IDENTITY, 0.002)
    # THEN the small one is k e, the large one clipped at the yaw rate limit and flagged
    assert small[0] == pytest.approx(6.5 * 2 * math.sin(0.05))
    assert large[2] == pytest.approx(RATE_MAX[2])
    assert loop.saturated


def test_the_saturation_flag_reports_a_controller_at_its_limit():
    loop = inner(ScriptedController(gain_e=100.0, limits=(-5.0, 5.0)))
    loop.update_torque(quat.from_rotation_vector([0.01, 0.0, 0.0]), quat.IDENTITY, ZERO, 0.002)
    assert not loop.saturated
    loop.update_torque(quat.from_rotation_vector([0.5, 0.0, 0.0]), quat.IDENTITY, ZERO, 0.002)
    assert loop.saturated


@pytest.mark.parametrize("which", ["q_d", "q", "omega"])
def test_the_attitude_loop_refuses_non_finite_input(which):
    args = {"q_d": quat.IDENTITY.copy(), "q": quat.IDENTITY.copy(), "omega": np.zeros(3)}
    args[which][0] = math.nan
    with pytest.raises(ValueError, match=which):
        inner().update_torque(args["q_d"], args["q"], args["omega"], 0.002)


# -- PX4's roll/pitch priority (MC_YAW_WEIGHT) ------------------------------------------------------
def _px4_canonical_error(q_d, q):
    qe = quat.qmul(quat.qconj(q), q_d)
    for c in qe:
        if abs(c) > 1e-12:
            return 2.0 * np.sign(c) * qe[1:]
    return 2.0 * qe[1:]


def _half_turn_in_yaw(q_d, q) -> bool:
    """The heading error is (within 1e-9 of) half a turn: the sign is arbitrary there."""
    e = quat.qmul(quat.qconj(q), q_d)
    return abs(e[0]) < 1e-9 or abs(e[3]) > 1.0 - 1e-9 or abs(e[0] ** 2 + e[3] ** 2) < 1e-9


def _px4_takes_full_attitude(q_d, q) -> bool:
    """PX4's `fabsf(qd_red(1)) > 1 - 1e-5 || fabsf(qd_red(2)) > 1 - 1e-5` branch of the port below."""
    e_z = quat.to_rotation_matrix(q)[:, 2]
    e_z_d = quat.to_rotation_matrix(q_d)[:, 2]
    cr = np.cross(e_z, e_z_d)
    dt = float(e_z @ e_z_d)
    if np.linalg.norm(cr) < 1e-5 and dt < 0:
        return True
    qd_red = quat.qnormalize(np.array([dt + 1.0, *cr]))
    return abs(qd_red[1]) > 1 - 1e-5 or abs(qd_red[2]) > 1 - 1e-5


def _px4_weighted_error(q_d, q, yaw_w):
    """Line-by-line port of PX4 AttitudeControl::update (the reference for the fast form)."""
    e_z = quat.to_rotation_matrix(q)[:, 2]
    e_z_d = quat.to_rotation_matrix(q_d)[:, 2]
    cr = np.cross(e_z, e_z_d)
    dt = float(e_z @ e_z_d)
    if np.linalg.norm(cr) < 1e-5 and dt < 0:
        return _px4_canonical_error(q_d, q)       # opposite thrust axes: full attitude control
    qd_red = quat.qnormalize(np.array([dt + 1.0, *cr]))
    if abs(qd_red[1]) > 1 - 1e-5 or abs(qd_red[2]) > 1 - 1e-5:
        qd_red = np.asarray(q_d, float)
    else:
        qd_red = quat.qmul(qd_red, q)
    q_mix = quat.qmul(quat.qconj(qd_red), q_d)
    q_mix = q_mix * np.sign(next((c for c in q_mix if abs(c) > 1e-12), 1.0))   # PX4 canonical()
    w0 = min(1.0, max(-1.0, q_mix[0]))
    w3 = min(1.0, max(-1.0, q_mix[3]))
    qd = quat.qmul(qd_red, np.array([math.cos(yaw_w * math.acos(w0)), 0, 0, math.sin(yaw_w * math.asin(w3))]))
    return _px4_canonical_error(qd, q)


@settings(max_examples=300, deadline=None)
@given(q_d=unit_quaternions, q=unit_quaternions, w=st.floats(0.05, 1.0))
def test_the_weighted_error_matches_a_port_of_px4s_attitude_control(q_d, q, w):
    # (not where the thrust axes are within 0.1 deg of opposite: PX4 and the fast form each fall
    # back to full attitude control there, by slightly different tests)
    assume(not _half_turn_in_yaw(q_d, q))
    assume(quat.to_rotation_matrix(q)[:, 2] @ quat.to_rotation_matrix(q_d)[:, 2] > -math.cos(math.radians(0.1)))
    # nor PX4's own corner case (its reduced rotation within ~0.5 deg of a half turn about the
    # earth x or y axis: PX4 then uses the full attitude, a test made in the earth frame that the
    # body-frame fast form cannot reproduce; hypothesis found q_d ~ yaw 180, q = half turn about x+y)
    assume(not _px4_takes_full_attitude(q_d, q))
    np.testing.assert_allclose(error_vector_weighted(q_d, q, w), _px4_weighted_error(q_d, q, w), atol=1e-9)


def test_with_yaw_weight_the_tilt_is_corrected_in_full_and_the_heading_in_part():
    # GIVEN a level vehicle; one wanted attitude tilted 0.2 rad in roll, one turned 0.2 rad in yaw
    tilt = quat.from_rotation_vector([0.2, 0.0, 0.0])
    turn = quat.from_rotation_vector([0.0, 0.0, 0.2])
    # WHEN the error is weighted with 0.4
    e_tilt = np.array(error_vector_weighted(tilt, quat.IDENTITY, 0.4))
    e_turn = np.array(error_vector_weighted(turn, quat.IDENTITY, 0.4))
    # THEN the tilt error is the plain one, the heading error 0.4 of the angle
    np.testing.assert_allclose(e_tilt, quat.error_vector(tilt, quat.IDENTITY), atol=1e-12)
    np.testing.assert_allclose(e_turn, [0.0, 0.0, 2.0 * math.sin(0.04)], atol=1e-12)


@settings(max_examples=100, deadline=None)
@given(q_d=unit_quaternions, q=unit_quaternions)
def test_the_weighted_error_is_the_same_for_antipodal_quaternions(q_d, q):
    assume(not _half_turn_in_yaw(q_d, q))
    ref = error_vector_weighted(q_d, q, 0.4)
    for sd, sa in itertools.product((1.0, -1.0), repeat=2):
        np.testing.assert_allclose(error_vector_weighted(sd * q_d, sa * q, 0.4), ref, atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(st.floats(-math.pi, math.pi), st.floats(-1.2, 1.2), st.floats(-1.2, 1.2),
       st.lists(st.floats(-2.0, 2.0), min_size=3, max_size=3))
def test_the_simulators_rate_feed_forward_is_expressed_in_the_vehicles_own_body_axes(yaw, roll, pitch, w):
    # GIVEN a reference angular velocity in the earth frame and any vehicle attitude
    from companion.core.simulate import feedforward_body
    q = quat.from_euler(roll, pitch, yaw)
    # WHEN it is turned into the body-rate feed-forward of that attitude (no rate limit reached)
    body = np.array(feedforward_body(q, tuple(w), (10.0, 10.0, 10.0)))
    # THEN it is R(q)^T w: the same rotation, seen from the vehicle's axes, whatever its heading
    np.testing.assert_allclose(body, quat.rotate_inverse(q, w), atol=1e-12)


def test_the_simulators_rate_feed_forward_is_clipped_to_the_rate_limits():
    from companion.core.simulate import feedforward_body
    body = feedforward_body(quat.IDENTITY, (3.0, -3.0, 0.5), (1.0, 2.0, 0.2))
    assert body == (1.0, -2.0, 0.2)


def test_the_simulators_feed_forward_of_a_steady_turn_is_that_turn_in_the_vehicles_axes():
    # GIVEN a reference attitude tilted 60 deg whose thrust axis turns about the vertical at a
    # steady 0.5 rad/s (eq. 21's spiral seen from above), and a vehicle yawed 70 deg from it
    from companion.core import simulate as sim
    rate, dt, tilt = 0.5, 0.01, math.radians(60.0)
    q_ref = [quat.qmul(quat.from_axis_angle([0.0, 0.0, 1.0], rate * k * dt),
                       quat.from_axis_angle([1.0, 0.0, 0.0], tilt)) for k in (0, 1)]
    w_body = np.array(error_vector_fast(q_ref[1], q_ref[0])) / dt
    # WHEN the feed-forward is formed as the simulator does (reference axes -> earth -> vehicle)
    w_earth = sim._rotate_f(q_ref[0], *w_body)
    q_veh = quat.qmul(q_ref[0], quat.from_axis_angle([0.0, 0.0, 1.0], math.radians(70.0)))
    w_veh = np.array(sim.feedforward_body(q_veh, w_earth, (10.0, 10.0, 10.0)))
    # THEN in the earth frame it is the turn itself, 0.5 rad/s about the vertical
    np.testing.assert_allclose(w_earth, [0.0, 0.0, rate], atol=1e-6)
    # AND in the vehicle's axes it is that earth rate, not the reference's body rates
    np.testing.assert_allclose(w_veh, quat.rotate_inverse(q_veh, [0.0, 0.0, rate]), atol=1e-6)
    assert np.linalg.norm(w_veh - w_body) > 0.1


def test_a_position_command_keeps_floats_and_gives_arrays_and_takes_them_back():
    from companion.core.pid import PID
    # GIVEN a command from the loop
    loop = PositionLoop(PID(1.0, 0.1, 0.5, 0.01, 3), MASS, G, math.radians(35), 0.0, 4 * MASS * G)
    cmd = loop.update([1.0, 0.0, 0.0], [0.0] * 3, [0.0] * 3, 0.3, [0.0] * 3, [0.0] * 3, 0.01)
    # THEN its arrays are its floats, made once
    np.testing.assert_array_equal(cmd.q_d, cmd.q_d_f)
    assert cmd.q_d is cmd.q_d and set(cmd.terms) == {"p", "i", "d"}
    np.testing.assert_array_equal(cmd.accel, cmd.accel_f)
    # WHEN an array is assigned (as a caller corrupting a command does); THEN both forms follow
    cmd.q_d = np.array([math.nan, 0.0, 0.0, 0.0])
    assert math.isnan(cmd.q_d[0]) and math.isnan(cmd.q_d_f[0])
