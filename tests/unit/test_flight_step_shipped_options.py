"""The flight step with the shipped outer-loop options holds to the numbers it gave before it was
made cheaper, to 1e-12.

``tests/data/flight_step/shipped_options.npz`` holds, for ``z410-fopid-splane`` (the gain file's
copy beside it, as test_flight_step_reference.py uses) with both inner loops, each step's
SET_ATTITUDE_TARGET fields and flight-log row over a whole 3 s flight (hold, transition, tracking,
end hold) as :func:`companion.bench.flight_step_callable` replayed it with
``outer_loop="shipped"`` (force observer, lag compensation with the reference's jerk, velocity
blend, as configs/companion.yaml shipped them at 3ac9a6b), written by running 3ac9a6b's code,
before the step's options were optimised (issue 10). Today's step must give the same numbers.
If configs/companion.yaml's outer_loop settings change on purpose, regenerate the fixture from
the code before the change that is to be held to it.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from companion import bench

FIXTURE = Path(__file__).resolve().parents[1] / "data" / "flight_step" / "shipped_options.npz"
GAINS = FIXTURE.parent / "z410-fopid-splane.yaml"


def _flat(fields: dict) -> list[float]:
    return [fields["time_boot_ms"], fields["type_mask"], *fields["q"], fields["body_roll_rate"],
            fields["body_pitch_rate"], fields["body_yaw_rate"], fields["thrust"]]


@pytest.mark.parametrize("inner_loop", ["autopilot", "companion"])
def test_the_step_with_the_shipped_options_gives_the_fixtures_setpoints_and_log_rows(inner_loop):
    ref = np.load(FIXTURE)
    want_fields, want_rows = ref[f"{inner_loop}_fields"], ref[f"{inner_loop}_rows"]
    # GIVEN the whole flight step with the three outer-loop options replaying the same 3 s flight
    fn, info = bench.flight_step_callable(str(GAINS), inner_loop, flight_s=3.0, outer_loop="shipped")
    assert info["outer_loop"] == {"force_observer": True, "lag_compensation": True,
                                  "velocity_blend": True}
    assert info["replayed_steps"] == len(want_rows)
    # WHEN each step is computed
    out = [fn() for _ in range(info["replayed_steps"])]
    fields = np.array([_flat(f) for f, _ in out], dtype=float)
    rows = np.array([[float(x) for x in r] for _, r in out], dtype=float)
    # THEN every field sent and every logged value is the fixture's (nan where it had nan)
    assert fields.shape == want_fields.shape and rows.shape == want_rows.shape
    np.testing.assert_allclose(fields, want_fields, rtol=0, atol=1e-12)
    np.testing.assert_allclose(rows, want_rows, rtol=0, atol=1e-12)
    # and the flight went through every phase that streams, the options acting: the lag's lead
    # and the observer's and blend's values are logged (finite) while tracking
    phases = set(rows[:, 3].astype(int).tolist())
    assert {1, 3, 4, 5} <= phases
    tracking = rows[rows[:, 3] == 4]
    assert np.isfinite(tracking[:, -9:]).all()
