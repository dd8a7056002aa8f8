"""``python -m hil lockstep``: closed-loop flights of the companion's control step against the plant
on the plant's clock (hil/lockstep.py). Short durations: each flight is a few simulated seconds."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hil.lockstep import main

REPO = Path(__file__).resolve().parents[2]


def run(capsys, *argv) -> dict:
    rc = main(["--json", *argv])
    out = capsys.readouterr().out.strip().splitlines()
    assert rc == 0, out
    return json.loads(out[-1])


def test_same_seed_gives_the_same_numbers_and_another_seed_other_ones(capsys):
    args = ("--scenario", "default", "--trajectory", "spiral", "--duration", "3")
    a = run(capsys, *args, "--seed", "3")
    b = run(capsys, *args, "--seed", "3")
    c = run(capsys, *args, "--seed", "4")
    assert a == b
    assert a["runs"][0]["seed"] == 3 and c["runs"][0]["seed"] == 4
    assert a["runs"][0]["estimate"] != c["runs"][0]["estimate"]      # the seed reaches the plant


@pytest.mark.parametrize("trajectory,duration", [("hover", "4"), ("spiral", "8")])
def test_a_short_flight_on_default_completes_with_bounded_error(capsys, trajectory, duration):
    r = run(capsys, "--scenario", "default", "--trajectory", trajectory, "--duration", duration,
            "--seed", "1")
    assert r["autopilot"] == "px4" and r["trajectory"] == trajectory
    assert r["duration_s"] == pytest.approx(float(duration)) and r["settle_s"] == 2.0
    (one,) = r["runs"]
    assert one["flew"] and one["mode_end"] == {"armed": True, "offboard": True}
    # the loop flies the estimate: within 0.1 m per axis on average; the truth is further off by
    # the estimate's own wander about it (default's estimator drifts, as EKF2 does)
    for against, mean_m, rms_m, max_m in (("estimate", 0.1, 0.3, 0.5), ("truth", 0.5, 1.0, 1.5)):
        m = one[against]
        assert 0.0 < m["iae_total_m_s"] < 3 * mean_m * float(duration), against
        assert m["rms_3d_m"] < rms_m and m["max_dev_m"] < max_m, against
        assert sum(m["iae_m_s"]) == pytest.approx(m["iae_total_m_s"], abs=1e-3)
    att = one["attitude_error_deg"]
    assert 0.0 < att["p50"] <= att["p95"] < 15.0


def test_ardupilot_flies_in_guided(capsys):
    r = run(capsys, "--scenario", "ardupilot", "--trajectory", "hover", "--duration", "3")
    assert r["autopilot"] == "ardupilot"
    assert r["runs"][0]["flew"] and r["runs"][0]["estimate"]["max_dev_m"] < 0.5


def test_the_options_are_reported_and_change_the_result(capsys):
    args = ("--scenario", "px4-sih", "--trajectory", "spiral", "--duration", "4", "--seed", "2")
    off = run(capsys, *args, "--force-observer", "off", "--lag-compensation", "off")
    fo = run(capsys, *args, "--force-observer", "on", "--lag-compensation", "off")
    lc = run(capsys, *args, "--force-observer", "off", "--lag-compensation", "on")
    assert (off["force_observer"], off["lag_compensation"]) == (False, False)
    assert (fo["force_observer"], fo["lag_compensation"]) == (True, False)
    assert (lc["force_observer"], lc["lag_compensation"]) == (False, True)
    iae = [r["runs"][0]["estimate"]["iae_total_m_s"] for r in (off, fo, lc)]
    assert len(set(iae)) == 3, iae


def test_seeds_give_one_run_each_and_their_medians(capsys):
    r = run(capsys, "--scenario", "default", "--trajectory", "hover", "--duration", "2", "--seeds", "3")
    assert [x["seed"] for x in r["runs"]] == [0, 1, 2]
    totals = sorted(x["estimate"]["iae_total_m_s"] for x in r["runs"])
    assert r["median"]["estimate"]["iae_total_m_s"] == totals[1]


@pytest.mark.parametrize("argv", [
    ["--scenario", "no-such-scenario"],
    ["--trajectory", "no-such-trajectory"],
    ["--controller", "no-such-gains"],
    ["--config", "/no/such/companion.yaml"],
    ["--seeds", "0"],
    ["--seeds", "2", "--seed", "1"],
    ["--force-observer", "maybe"],
    ["--duration", "-1"],
    ["--duration", "0.001"],
    ["--latency-ms", "nan"],
    ["--settle-s", "-1"],
    ["--rate-hz", "5"],
    ["--inner-loop", "both"],
    ["--log-csv", "/no/such/dir/rows.csv"],
    ["--truth-csv", "/no/such/dir/truth.csv"],
    ["--no-such-option"],
])
def test_bad_input_exits_2_with_one_line(capsys, argv):
    assert main(["--trajectory", "hover", "--duration", "1", *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "Traceback" not in err[0], err


def test_bad_scenario_file_exits_2_from_the_command_line(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("physics_hz: fast\n")
    p = subprocess.run([sys.executable, "-m", "hil", "lockstep", "--scenario", str(bad),
                        "--trajectory", "hover", "--duration", "1"],
                       cwd=REPO, capture_output=True, text=True, timeout=120)
    assert p.returncode == 2
    err = p.stderr.strip().splitlines()
    assert len(err) == 1 and "physics_hz" in err[0] and "Traceback" not in p.stderr


def test_the_velocity_blend_is_reported_and_changes_the_result(capsys):
    args = ("--scenario", "default", "--trajectory", "spiral", "--duration", "4", "--seed", "1")
    off = run(capsys, *args, "--velocity-blend", "off")
    on = run(capsys, *args, "--velocity-blend", "on")
    assert (off["velocity_blend"], on["velocity_blend"]) == (False, True)
    assert off["runs"][0]["estimate"] != on["runs"][0]["estimate"]


def test_on_a_lossy_link_the_commands_are_sent_again_until_the_vehicle_flies_offboard(capsys):
    # seed 0 of `lossy`: the first OFFBOARD request comes before any setpoint got through (refused)
    # and a stream-rate command's acknowledgement is lost: both are asked again, and it flies
    r = run(capsys, "--scenario", "lossy", "--trajectory", "spiral", "--duration", "3", "--seed", "0")
    one = r["runs"][0]
    assert one["flew"] and one["mode_end"] == {"armed": True, "offboard": True}
    assert one["command_retries"] >= 1
    # the metrics of the trajectory are there and against the estimate at the step's instant too
    assert 0.0 < one["estimate_now"]["iae_total_m_s"] and one["estimate_now"]["max_dev_m"] < 1.5


def test_the_rows_and_the_truth_files_hold_the_flight_the_json_reports(capsys, tmp_path):
    rows, truth = tmp_path / "rows.csv", tmp_path / "truth.csv"
    r = run(capsys, "--scenario", "default", "--trajectory", "spiral", "--duration", "3", "--seed", "1",
            "--log-csv", str(rows), "--truth-csv", str(truth))
    one = r["runs"][0]
    from companion import report
    cols = report.read_csv(rows)
    assert list(cols) == ["t_s", "e_x_m", "e_y_m", "e_z_m", "hover_thrust_norm"]
    # a row per control step of the trajectory (settling not among them), at the control rate
    assert len(cols["t_s"]) == round(3.0 * r["rate_hz"]) + 1 and cols["t_s"][0] == 0.0
    assert cols["t_s"][-1] == pytest.approx(r["duration_s"])
    # the errors are those the metrics were taken of (reference minus estimate)
    err = np.sqrt(cols["e_x_m"] ** 2 + cols["e_y_m"] ** 2 + cols["e_z_m"] ** 2)
    assert float(np.max(err)) == pytest.approx(one["estimate"]["max_dev_m"], abs=1e-4)
    assert cols["hover_thrust_norm"][-1] == pytest.approx(one["hover_thrust_end"], abs=1e-4)
    # the truth: every setpoint the plant took, the attitude kind (the autopilot's inner loop)
    from tests.hil.test_fly_support import truth_setpoints
    sps = truth_setpoints(truth)
    assert len(sps) >= len(cols["t_s"]) and {int(f["type_mask"]) for _, f in sps} == {7}
    # the companion's attitude loop: body rates
    run(capsys, "--scenario", "default", "--trajectory", "hover", "--duration", "1", "--seed", "1",
        "--inner-loop", "companion", "--truth-csv", str(truth))
    assert {int(f["type_mask"]) for _, f in truth_setpoints(truth)} == {128}


def test_with_seeds_each_flight_gets_its_own_rows_file(capsys, tmp_path):
    rows = tmp_path / "rows.csv"
    run(capsys, "--scenario", "default", "--trajectory", "hover", "--duration", "1", "--seeds", "2",
        "--log-csv", str(rows))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rows.seed0.csv", "rows.seed1.csv"]
