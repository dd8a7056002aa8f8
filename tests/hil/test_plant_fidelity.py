"""`companion fidelity` on the committed slice of the PX4 SITL reference (tests/data/px4-sih/, made
with `--make-slice` from ../shared/reference/px4-sih/): the plant's px4-sih scenario held to the
recorded flights with issue 14's thresholds (medians over 5 seeds), on fidelity's default scenario
px4-sih (EKF2's structure in its estimator; px4-sih-ekf2 before 2026-12-17):

- step test, open loop: rise time per attitude axis within 20 %, overshoot within 5 percentage
  points, vertical acceleration per thrust step within 20 %;
- estimate minus truth: std per axis within 30 %, correlation time within 50 %, under 3 % of the
  variance above 1 Hz;
- PX4's own position control on the spiral: total IAE within 25 %;
- the companion's closed-loop spiral (lockstep, at the recording's clock ratio): total IAE within
  20 %, horizontal within 20 %, vertical within 30 % (fidelity's own checks, each named).
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = [pytest.mark.hil, pytest.mark.timeout(2500)]

ROOT = Path(__file__).resolve().parents[2]
SLICE = ROOT / "tests" / "data" / "px4-sih"


@pytest.fixture(scope="module")
def fidelity():
    proc = subprocess.run([sys.executable, "-m", "companion", "fidelity", str(SLICE), "--parts",
                           "steps,estimator,native,spiral", "--seeds", "5", "--json"],
                          cwd=ROOT, capture_output=True, text=True, timeout=2400)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_the_step_test_replayed_open_loop_matches_px4_sitl(fidelity):
    s = fidelity["steps"]
    for axis in ("roll", "pitch", "yaw"):
        rec, got = s["recorded"][axis], s["plant"][axis]
        assert abs(got["rise_10_90_s"] - rec["rise_10_90_s"]) <= 0.2 * rec["rise_10_90_s"], (axis, got, rec)
        assert abs(got["overshoot_pct"] - rec["overshoot_pct"]) <= 5.0, (axis, got, rec)
    assert len(s["plant"]["thrust"]) == len(s["recorded"]["thrust"]) >= 8
    for got, rec in zip(s["plant"]["thrust"], s["recorded"]["thrust"]):
        assert abs(got - rec) <= 0.2 * abs(rec), (got, rec)


def test_the_estimate_wanders_like_ekf2_against_the_truth(fidelity):
    s = fidelity["estimator"]
    for a in ("x", "y", "z"):
        rec, got = s["recorded"][a], s["plant"][a]
        assert abs(got["std_m"] - rec["std_m"]) <= 0.3 * rec["std_m"], (a, got, rec)
        assert abs(got["correlation_time_s"] - rec["correlation_time_s"]) <= 0.5 * rec["correlation_time_s"]
        assert got["share_above_1hz"] < 0.03


def test_pxs_own_position_control_on_the_spiral_matches_within_25_percent(fidelity):
    s = fidelity["native"]
    assert s["recorded"]["total"] > 50.0                       # the slice holds the real flight
    assert abs(s["plant"]["total"] - s["recorded"]["total"]) <= 0.25 * s["recorded"]["total"]


def test_the_companions_spiral_matches_px4_sitl_within_the_issues_thresholds(fidelity):
    checks = fidelity["spiral"]["checks"]
    # the slice holds the recording's gains: those flew, not the shipped preset's
    assert fidelity["spiral"]["gains_source"] == "spiral-attitude.gains.yaml", fidelity["spiral"]
    assert fidelity["spiral"]["gains_flown"].endswith("spiral-attitude.gains.yaml")
    for name in ("total_iae_within_20pct", "horizontal_iae_within_20pct", "vertical_iae_within_30pct"):
        assert checks[name] is True, (name, fidelity["spiral"])


def test_a_missing_reference_is_one_line_and_status_2(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "companion", "fidelity", str(tmp_path / "nope")],
                          cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1 and "nope" in proc.stderr
    proc = subprocess.run([sys.executable, "-m", "companion", "fidelity", str(tmp_path), "--parts", "steps",
                           "--seeds", "1"], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "steps" in proc.stderr and "Traceback" not in proc.stderr
