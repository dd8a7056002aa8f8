"""The flight's fast control step holds to the array implementation it replaced, to 1e-12.

``tests/data/flight_step/reference.npz`` holds, for ``z410-fopid-splane`` (the copy beside it, as the
gain file was then) with both inner loops,
each step's SET_ATTITUDE_TARGET fields and flight-log row over a whole 3 s flight (hold,
transition, tracking, end hold) as :func:`companion.bench.flight_step_callable` replayed it at
35f73f6, when ``companion/service/step.py``, ``setpoint.py`` and ``recorder.py`` computed on numpy
arrays (written by running that commit's code). The step of today, replaying the same flight,
must give the same numbers: same setpoints, same gates, same log.

``shipped_options.npz`` beside it holds the same for the step with the three outer-loop options
(force observer, lag compensation with the reference's jerk, velocity blend) as
configs/companion.yaml shipped them at 3ac9a6b, written by running 3ac9a6b's code before the
options' hot paths were made cheaper (issue 10); today's step must give its numbers too. (If the
shipped outer_loop settings change on purpose, regenerate it from the code before the change.)
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from companion import bench

REFERENCE = Path(__file__).resolve().parents[1] / "data" / "flight_step" / "reference.npz"
SHIPPED_OPTIONS = REFERENCE.parent / "shipped_options.npz"
#: the gain file the reference was computed with (configs/gains/z410-fopid-splane.yaml at 35f73f6;
#: the preset has been retuned since)
GAINS = REFERENCE.parent / "z410-fopid-splane.yaml"


def _flat(fields: dict) -> list[float]:
    return [fields["time_boot_ms"], fields["type_mask"], *fields["q"], fields["body_roll_rate"],
            fields["body_pitch_rate"], fields["body_yaw_rate"], fields["thrust"]]


def _replay(inner_loop: str, outer_loop: str, n_want: int):
    """``flight_step_callable``'s 3 s flight on the reference's gains, every step: its info, the
    fields and the rows as arrays (without the delay schedule and the link's round-trip columns,
    which the fixtures predate: no round trip is measured here, so the setpoints are the same)."""
    fn, info = bench.flight_step_callable(str(GAINS), inner_loop, flight_s=3.0, outer_loop=outer_loop,
                                          delay_schedule=False, link_columns=False)
    assert info["replayed_steps"] == n_want
    out = [fn() for _ in range(info["replayed_steps"])]
    fields = np.array([_flat(f) for f, _ in out], dtype=float)
    rows = np.array([[float(x) for x in r] for _, r in out], dtype=float)
    return info, fields, rows


@pytest.mark.parametrize("inner_loop", ["autopilot", "companion"])
def test_the_fast_flight_step_gives_the_array_implementations_setpoints_and_log_rows(inner_loop):
    ref = np.load(REFERENCE)
    want_fields, want_rows = ref[f"{inner_loop}_fields"], ref[f"{inner_loop}_rows"]
    # GIVEN the whole flight step replaying the same 3 s flight
    # (the outer-loop options off: the reference predates them)
    # WHEN each step is computed
    info, fields, rows = _replay(inner_loop, "off", len(want_rows))
    # THEN every field sent and every logged value is the reference's (nan where it had nan)
    assert fields.shape == want_fields.shape and rows.shape == want_rows.shape
    np.testing.assert_allclose(fields, want_fields, rtol=0, atol=1e-12)
    np.testing.assert_allclose(rows, want_rows, rtol=0, atol=1e-12)
    # and the flight went through every phase that streams
    phases = set(rows[:, 3].astype(int).tolist())
    assert {1, 3, 4, 5} <= phases


@pytest.mark.parametrize("inner_loop", ["autopilot", "companion"])
def test_the_step_with_the_shipped_options_gives_the_fixtures_setpoints_and_log_rows(inner_loop):
    ref = np.load(SHIPPED_OPTIONS)
    want_fields, want_rows = ref[f"{inner_loop}_fields"], ref[f"{inner_loop}_rows"]
    # GIVEN the whole flight step with the three outer-loop options replaying the same 3 s flight
    # WHEN each step is computed
    info, fields, rows = _replay(inner_loop, "shipped", len(want_rows))
    assert info["outer_loop"] == {"force_observer": True, "lag_compensation": True,
                                  "velocity_blend": True}
    # THEN every field sent and every logged value is the fixture's (nan where it had nan)
    assert fields.shape == want_fields.shape and rows.shape == want_rows.shape
    np.testing.assert_allclose(fields, want_fields, rtol=0, atol=1e-12)
    np.testing.assert_allclose(rows, want_rows, rtol=0, atol=1e-12)
    # and the flight went through every phase that streams, the options' logged values (the
    # lag's horizon, tau and lead, the observer's estimate and state: the last 9 columns) finite
    # while tracking
    assert {1, 3, 4, 5} <= set(rows[:, 3].astype(int).tolist())
    assert np.isfinite(rows[rows[:, 3] == 4][:, -9:]).all()


def _gate_with_arrays(q_d, tilt_max_rad):
    """The setpoint gate as it was written on numpy arrays (35f73f6): normalise, canonical, then
    the smallest rotation that brings the thrust axis back to the tilt limit."""
    from companion.core import quaternion as quat

    q = quat.qcanonical(quat.qnormalize(q_d))
    z_b = quat.to_rotation_matrix(q)[:, 2]
    tilt = math.acos(float(np.clip(z_b[2], -1.0, 1.0)))
    if tilt <= tilt_max_rad + 1e-12:
        return q, False
    axis = np.cross(z_b, np.array([0.0, 0.0, 1.0]))
    n = float(np.linalg.norm(axis))
    if n < 1e-9:
        axis, n = quat.to_rotation_matrix(q)[:, 0], 1.0
    corr = quat.from_axis_angle(axis / n, tilt - tilt_max_rad)
    return quat.qcanonical(quat.qnormalize(quat.qmul(corr, q))), True


def test_the_float_setpoint_gate_is_the_array_gate_on_tilted_and_upright_attitudes():
    # GIVEN attitudes of every tilt (most past the 35 deg limit, some upside down), unnormalised
    from companion.service import setpoint as sp

    rng = np.random.default_rng(10)
    qs = rng.normal(size=(2000, 4)) * rng.uniform(0.2, 3.0, size=(2000, 1))
    qs[:5] = [[1e-3, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0],
              [-1.0, 0.0, 0.0, 0.0], [0.5, -0.5, 0.5, -0.5]]
    limits = sp.Limits(math.radians(35.0), 0.08, 0.9)
    tilted = 0
    for q in qs:
        # WHEN gated on floats (the flight's path) and on arrays
        got, got_tilted = sp.gate_attitude_f(tuple(q.tolist()), limits)
        want, want_tilted = _gate_with_arrays(q, limits.tilt_max_rad)
        # THEN the same attitude, to 1e-12, and the same verdict
        assert got_tilted == want_tilted
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
        tilted += got_tilted
    assert tilted > 1000
