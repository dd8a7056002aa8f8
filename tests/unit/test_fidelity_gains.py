"""Which gains `companion fidelity`'s spiral part flies (companion.fidelity.spiral_gains): the
recording's, found where a reference can show them, and when it shows none the result says that
the configured controller flew instead."""
from __future__ import annotations

import pytest

from companion import fidelity as fid


def _ref(tmp_path, *, log_gains=False, beside=False):
    (tmp_path / "spiral-attitude.flight").mkdir()
    if log_gains:
        (tmp_path / "spiral-attitude.flight" / "gains.yaml").write_text("notes: the log's\n")
    if beside:
        (tmp_path / fid.SPIRAL_GAINS).write_text("notes: beside\n")
    return tmp_path


def test_a_reference_without_gains_names_no_file_and_says_why(tmp_path):
    path, why = fid.spiral_gains(_ref(tmp_path))
    assert path is None
    assert "configured" in why and "preset" in why


def test_the_file_beside_the_recording_is_found(tmp_path):
    path, why = fid.spiral_gains(_ref(tmp_path, beside=True))
    assert path == tmp_path / fid.SPIRAL_GAINS and why == fid.SPIRAL_GAINS


def test_the_flight_logs_own_gains_file_comes_before_the_one_beside_it(tmp_path):
    path, why = fid.spiral_gains(_ref(tmp_path, log_gains=True, beside=True))
    assert path == tmp_path / "spiral-attitude.flight" / "gains.yaml"
    assert "flight log" in why


def test_an_explicit_file_wins_and_a_missing_one_is_an_error(tmp_path):
    ref = _ref(tmp_path, log_gains=True)
    mine = tmp_path / "mine.yaml"
    mine.write_text("notes: mine\n")
    assert fid.spiral_gains(ref, str(mine)) == (mine, "--spiral-gains")
    with pytest.raises(fid.FidelityError, match="no such file"):
        fid.spiral_gains(ref, str(tmp_path / "nope.yaml"))


def test_the_text_report_names_the_gains_flown():
    r = {"reference": "R", "scenario": "px4-sih", "seeds": 1,
         "spiral": {"failed": [], "clock_ratio": {"px4_s_per_companion_s": 0.97},
                    "recorded": {"iae": {"x": 1.0, "y": 1.0, "z": 1.0, "total": 3.0}},
                    "plant": {"iae": {"x": 1.0, "y": 1.0, "z": 1.0, "total": 3.0},
                              "attitude_error": {"p50_deg": 1.0, "p95_deg": 2.0}},
                    "checks": {"total_iae_within_20pct": True},
                    "gains_flown": "z410-fopid-splane", "gains_source": "not in the reference"}}
    text = fid.format_result(r)
    assert "gains flown: z410-fopid-splane (not in the reference)" in text
