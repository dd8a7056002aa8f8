"""The flight's fast control step holds to the array implementation it replaced, to 1e-12.

``tests/data/flight_step/reference.npz`` holds, for ``z410-fopid-splane`` with both inner loops,
each step's SET_ATTITUDE_TARGET fields and flight-log row over a whole 3 s flight (hold,
transition, tracking, end hold) as :func:`companion.bench.flight_step_callable` replayed it at
35f73f6, when ``companion/service/step.py``, ``setpoint.py`` and ``recorder.py`` computed on numpy
arrays (written by running that commit's code). The step of today, replaying the same flight,
must give the same numbers: same setpoints, same gates, same log.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from companion import bench

REFERENCE = Path(__file__).resolve().parents[1] / "data" / "flight_step" / "reference.npz"


def _flat(fields: dict) -> list[float]:
    return [fields["time_boot_ms"], fields["type_mask"], *fields["q"], fields["body_roll_rate"],
            fields["body_pitch_rate"], fields["body_yaw_rate"], fields["thrust"]]


@pytest.mark.parametrize("inner_loop", ["autopilot", "companion"])
def test_the_fast_flight_step_gives_the_array_implementations_setpoints_and_log_rows(inner_loop):
    ref = np.load(REFERENCE)
    want_fields, want_rows = ref[f"{inner_loop}_fields"], ref[f"{inner_loop}_rows"]
    # GIVEN the whole flight step replaying the same 3 s flight
    fn, info = bench.flight_step_callable("z410-fopid-splane", inner_loop, flight_s=3.0)
    assert info["replayed_steps"] == len(want_rows)
    # WHEN each step is computed
    out = [fn() for _ in range(info["replayed_steps"])]
    fields = np.array([_flat(f) for f, _ in out], dtype=float)
    rows = np.array([[float(x) for x in r] for _, r in out], dtype=float)
    # THEN every field sent and every logged value is the reference's (nan where it had nan)
    assert fields.shape == want_fields.shape and rows.shape == want_rows.shape
    np.testing.assert_allclose(fields, want_fields, rtol=0, atol=1e-12)
    np.testing.assert_allclose(rows, want_rows, rtol=0, atol=1e-12)
    # and the flight went through every phase that streams
    phases = set(rows[:, 3].astype(int).tolist())
    assert {1, 3, 4, 5} <= phases
