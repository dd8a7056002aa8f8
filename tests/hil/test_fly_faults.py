"""The spiral flown through the fault matrix of ``companion bench faults``: lossy, late, jittery,
duplicating and corrupting links, telemetry gaps, the plant killed, ``companion fly`` killed, the
pilot's switch in each phase. Real MAVSDK 4 against the plant (its own process) over loopback UDP
on free ports, real time; every case asserts its expected outcome (companion/service/
bench_faults.py's CASES, the table in docs/service.md)."""
import json

import numpy as np
import pytest

from companion import report
from companion import bench_faults
from tests.grid import assert_tracking_rows_cover_the_grid, grid_index
from tests.hil.stall import RETRIES, STALL_S, longest_stall_s
from tests.hil.test_fly_support import finite, truth_setpoints

pytestmark = pytest.mark.hil

# the ideal link is the reference row of the bench; test_fly_flight.py flies it already
CASES = [c for c in bench_faults.CASES if c.name != "ideal link"]


def _step_s(flight) -> float:
    return 1.0 / json.loads((flight / "meta.json").read_text())["control_rate_hz"]


def _plant_took_over(row) -> bool:
    """The vehicle left OFFBOARD for its own failsafe, or had already left it for the HOLD the
    service asked for at the trajectory's end (END_HOLD: the command got through, its
    acknowledgement and the heartbeats did not): either way it is not left in OFFBOARD without a
    stream."""
    return bench_faults.left_offboard(row["plant_events"])


def _fly(case, tmp_path):
    """Fly the case; again, in a fresh directory, while the machine stalled before the case's
    fault had its turn (bench_faults.stalled_before_the_fault: read from the plant's own clock
    stamps, not guessed): that flight did not test the case; and, as the flight tests' rule
    (tests/hil/stall.py), while the flight missed its expected outcome (the bench's own verdict)
    after its logs showed the machine standing it still (a spiral tracked late: seen, 1.18 m
    against the 1 m bound at load 30). At most 1 + RETRIES flights; the last one's row stands,
    and a flight that missed its outcome without a stall stands at once. Returns the row and
    its directory."""
    for attempt in range(1 + RETRIES):
        work = tmp_path / f"attempt{attempt}"
        row = bench_faults.fly_case(case, work)
        if row["stalled"]:
            continue
        if bench_faults.problems(case, row) and longest_stall_s(work)[0] > STALL_S:
            continue
        break
    return row, work


@pytest.mark.timeout(300)
@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_the_spiral_through_a_fault_ends_in_its_expected_outcome(case, tmp_path):
    # GIVEN the plant with the case's fault, WHEN the service flies the spiral through it
    row, tmp_path = _fly(case, tmp_path)
    # THEN every setpoint the plant received was finite (read from its own truth file) ...
    sps = truth_setpoints(tmp_path / "plant_truth.csv")
    assert all(finite(f) for _, f in sps if f)
    assert row["setpoints_out_of_gate"] == 0
    flight = tmp_path / "flights"
    flight = next(flight.iterdir())
    fs = row["failsafes"]
    # ... and the flight ended as the case says
    assert row["commands_after_takeover"] in (None, 0), row
    if row["stalled"]:
        # a loaded machine stalled the plant or MAVSDK first (both streams stopped at once, which
        # lost packets cannot do): the service did right (stale telemetry: level, HOLD), but the
        # case's fault did not get its turn
        assert row["exit_code"] in (bench_faults.EXIT_FAILSAFE, bench_faults.EXIT_PILOT), row
        assert bench_faults.problems(case, row) == []
        pytest.skip(f"{case.name}: the machine stalled before the fault, {1 + RETRIES} times: "
                    f"{row['failsafes']} in "
                    f"{row['failsafe_phase']} ({row['stale_sample']})")
    if case.or_heartbeat_lost and row["failsafe"] == "heartbeat_lost":
        # three 1 Hz heartbeats lost in a row: setpoints stopped, exit 5; once in OFFBOARD, the
        # plant's offboard-loss failsafe acts
        assert row["exit_code"] == 5, row
        if row["failsafe_phase"] in ("TRANSITION", "TRACKING", "END_HOLD"):
            assert _plant_took_over(row), row["plant_events"]
    elif case.max_error_m is not None:
        assert row["exit_code"] == 0 and fs == [] and row["completed"], row
        assert row["max_error_m"] < case.max_error_m, row
        cols = report.read_csv(flight / "flight.csv")
        step_s = _step_s(flight)
        assert_tracking_rows_cover_the_grid(cols, step_s, round(case.duration_s / step_s),
                                            row["missed_steps"])
    elif case.action == "kill_fly":
        # SIGKILL: no summary; the log keeps the rows up to the kill (3 s into tracking), on the
        # grid; the plant's offboard-loss failsafe takes the vehicle
        assert row["exit_code"] == bench_faults.KILLED
        assert _plant_took_over(row), row["plant_events"]
        assert 3.0 - 1.0 <= row["t_last_row_s"] <= 3.0 + 1.0, row
        # (a killed process leaves no loop stats: the rows' order and grid are checked)
        cols = report.read_csv(flight / "flight.csv")
        trk = cols["phase"] == 4
        k = grid_index(cols["t_loop_s"][trk], _step_s(flight))
        assert np.all(np.diff(k) >= 1)
        np.testing.assert_allclose(cols["t_s"][trk], (k - k[0]) * _step_s(flight), atol=1e-6)
        assert not (flight / "summary.json").exists()
    else:
        assert row["exit_code"] == case.expect_exit, row
        assert fs and fs[0] == case.expect_failsafe, row
        if case.expect_phase is not None:
            assert row["failsafe_phase"] == case.expect_phase, row
    if case.expect_exit == bench_faults.EXIT_PILOT and "silence_at_s" in case.link:
        assert _plant_took_over(row), row["plant_events"]       # the 2 s gap: PX4's failsafe
    # the bench's own verdict on the row agrees
    assert bench_faults.problems(case, row) == []
    assert row["holds"]
