"""The plant's clock against the companion's (issue 14): ``python -m hil lockstep --clock-ratio`` and
``companion fidelity``'s measurement of the recorded ratio (PX4 SITL ran 0.968 of the companion's
clock in the reference's spiral)."""
from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

from companion import fidelity
from hil.lockstep import main
from tests.hil.test_plant_lockstep import REPO, run


def test_a_slow_plant_clock_lags_the_companion_s_trajectory_more(capsys):
    # the companion as companion fidelity flies it against the recording (none of the outer-loop
    # options, as when this was written: the velocity blend puts 24 % of 6 s of z error above 1 Hz)
    args = ("--scenario", "px4-sih", "--trajectory", "spiral", "--duration", "6", "--seed", "1",
            "--force-observer", "off", "--lag-compensation", "off", "--velocity-blend", "off")
    same = run(capsys, *args)
    slow = run(capsys, *args, "--clock-ratio", "0.9")
    assert same["clock_ratio"] == 1.0 and slow["clock_ratio"] == 0.9
    a, b = same["runs"][0], slow["runs"][0]
    assert a["flew"] and b["flew"]
    # the trajectory is the companion's: the same length; the vehicle answers 10 % slower, so it
    # falls further behind it
    assert slow["duration_s"] == same["duration_s"]
    assert b["estimate"]["iae_total_m_s"] > 1.1 * a["estimate"]["iae_total_m_s"]
    for r in (a, b):
        assert len(r["estimate"]["share_above_1hz"]) == 3
        # a slow error (6 s here: under 20 % above 1 Hz; the whole spiral's, under 3 %, is
        # companion fidelity's check), not white noise (40-95 %)
        assert all(0.0 <= s < 0.2 for s in r["estimate"]["share_above_1hz"]), r["estimate"]
        q = r["attitude_error_deg"]
        assert 0.0 < q["p50"] <= q["rotation_p50"] <= q["rotation_p95"] < 20.0


@pytest.mark.parametrize("ratio", ["0", "nan", "11"])
def test_a_clock_ratio_out_of_range_exits_2_with_one_line(capsys, ratio):
    assert main(["--trajectory", "hover", "--duration", "1", "--clock-ratio", ratio]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--clock-ratio" in err[0]


def _reference(tmp_path: Path, ratio: float, offset_s: float) -> Path:
    """A reference folder with a flight.csv whose estimate rows are PX4's samples, PX4's clock
    running at ``ratio`` of the companion's."""
    ref = tmp_path / "ref"
    (ref / "spiral-attitude.flight").mkdir(parents=True)
    t_loop = np.arange(0.0, 20.0, 0.01)
    rng = np.random.default_rng(0)
    p = rng.normal(size=(len(t_loop), 3)).astype(np.float32)
    # PX4's samples: the companion saw each one 0-8 ms after PX4 stamped it
    t_px4 = ratio * t_loop + offset_s - rng.uniform(0.0, 0.008, len(t_loop))
    np.savez(ref / "spiral-attitude.topics.npz", **{"vehicle_local_position/t": t_px4,
             "vehicle_local_position/x": p[:, 0], "vehicle_local_position/y": p[:, 1],
             "vehicle_local_position/z": p[:, 2]})
    with open(ref / "spiral-attitude.flight" / "flight.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t_s", "t_loop_s", "phase", "p_x_m", "p_y_m", "p_z_m"])
        for i, t in enumerate(t_loop):
            w.writerow([t - 1.0, t, "4.0" if t >= 1.0 else "3.0", *(repr(float(v)) for v in p[i])])
    return ref


def test_the_recorded_clock_ratio_is_measured_from_the_flight_log_against_px4_s_samples(tmp_path):
    ref = _reference(tmp_path, 0.95, 7.0)
    got = fidelity.clock_ratio(ref)
    assert got["px4_s_per_companion_s"] == pytest.approx(0.95, abs=2e-4)
    assert got["samples"] == 1900                       # the tracking rows only
    # without the flight log: the slice's file, else 1
    (ref / "spiral-attitude.flight" / "flight.csv").unlink()
    assert fidelity.clock_ratio(ref)["px4_s_per_companion_s"] == 1.0
    (ref / fidelity.CLOCK_FILE).write_text(json.dumps({"px4_s_per_companion_s": 0.9, "samples": 5}))
    assert fidelity.clock_ratio(ref)["px4_s_per_companion_s"] == 0.9


def test_the_committed_slice_holds_the_reference_s_clock_ratio():
    got = fidelity.clock_ratio(REPO / "tests" / "data" / "px4-sih")
    assert got["samples"] > 3000 and 0.95 < got["px4_s_per_companion_s"] < 0.98
    assert math.isfinite(got["px4_s_per_companion_s"])
