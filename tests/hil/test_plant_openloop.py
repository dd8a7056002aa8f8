"""The open-loop lockstep driver (hil/openloop.py): a recorded setpoint stream into a fresh plant,
with its timing, deterministic; and its command line (``python -m hil openloop``)."""
from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from companion.core import quaternion as quat
from hil.openloop import InitialState, PlantResponse, SetpointStream, replay_open_loop
from hil.scenario import check_scenario

ROOT = Path(__file__).resolve().parents[2]


def _roll_step(t0: float = 100.0, n: int = 200, roll_rad: float = 0.17, thrust: float = 0.381):
    t = t0 + np.arange(n) * 0.02
    q = np.array([quat.from_euler(roll_rad if 1.0 <= ti - t0 < 2.0 else 0.0, 0.0, 0.0) for ti in t])
    return SetpointStream(t, np.full(n, 7), q, np.full(n, thrust), np.zeros((n, 3)))


def test_a_roll_step_is_followed_on_the_streams_clock_and_the_run_is_deterministic():
    s = _roll_step()
    init = InitialState([1.0, 2.0, -10.0])
    # the Z410 on the truth (the default scenario's estimate would tilt it by its ~1 deg error)
    ideal = check_scenario({"vehicle": "z410", "estimator": {"enabled": False}}, "<test>")
    a = replay_open_loop(s, init, ideal, sample_hz=50.0, tail_s=0.5)
    b = replay_open_loop(s, init, ideal, sample_hz=50.0, tail_s=0.5)
    assert a.setpoints_fed == len(s)
    assert a.t_s[0] == pytest.approx(100.0) and a.t_s[-1] == pytest.approx(s.t_s[-1] + 0.5, abs=0.021)
    assert set(a.mode) == {"Offboard"}
    assert np.allclose(a.p[0], [1.0, 2.0, -10.0])
    for k in ("p", "v", "q", "est_p"):
        assert np.array_equal(getattr(a, k), getattr(b, k))
    roll = np.array([quat.to_euler(q)[0] for q in a.q])
    during = (a.t_s >= 101.5) & (a.t_s < 102.0)
    before = a.t_s < 101.0
    assert np.all(np.abs(roll[during] - 0.17) < 0.03)       # the step is followed
    assert np.all(np.abs(roll[before]) < 0.01)                # not before it was sent
    assert a.p[-1, 1] > a.p[0, 1] + 0.5                       # a roll to the right moves east


def test_a_gap_in_the_stream_longer_than_the_offboard_timeout_trips_the_failsafe():
    s = _roll_step(n=100)
    t = s.t_s.copy()
    t[50:] += 2.0                                             # COM_OF_LOSS_T is 1 s by default
    gappy = SetpointStream(t, s.type_mask, s.q, s.thrust, s.body_rates)
    r = replay_open_loop(gappy, InitialState([0.0, 0.0, -10.0]), "default")
    assert r.mode[0] == "Offboard" and r.mode[-1] != "Offboard"


def test_bad_streams_are_refused_with_the_field_named():
    with pytest.raises(ValueError, match="t_s"):
        SetpointStream([1.0, 0.5], [7, 7], [[1, 0, 0, 0]] * 2, [0.5, 0.5], [[0, 0, 0]] * 2)
    with pytest.raises(ValueError, match="q"):
        SetpointStream([1.0], [7], [[1, 0, 0]], [0.5], [[0, 0, 0]])
    with pytest.raises(ValueError, match="q"):
        InitialState([0, 0, 0], q=[0, 0, 0, 0])


def test_the_command_line_round_trips_and_refuses_a_bad_file(tmp_path):
    s = _roll_step(n=60)
    d = s.to_json()
    d["initial"] = InitialState([0.0, 0.0, -5.0]).to_json()
    src = tmp_path / "stream.json"
    src.write_text(json.dumps(d))
    out = tmp_path / "out.json"
    proc = subprocess.run([sys.executable, "-m", "hil", "openloop", str(src), "--scenario", "default",
                           "--out", str(out)], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    r = PlantResponse.from_json(json.loads(out.read_text()))
    direct = replay_open_loop(s, InitialState([0.0, 0.0, -5.0]), "default")
    assert np.array_equal(r.p, direct.p) and r.setpoints_fed == 60
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    proc = subprocess.run([sys.executable, "-m", "hil", "openloop", str(bad)], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "bad.json" in proc.stderr and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    assert math.isfinite(r.p[-1, 2])


def test_a_position_stream_is_flown_by_the_plants_own_position_controller(tmp_path):
    from hil.openloop import PositionStream
    n = 400
    t = np.arange(n) * 0.02
    pos = np.column_stack([np.where(t > 0.5, 2.0, 0.0), np.zeros(n), np.full(n, -10.0)])
    nan = np.full((n, 3), np.nan)
    s = PositionStream(t, pos, nan, nan, np.zeros(n))
    r = replay_open_loop(s, InitialState([0.0, 0.0, -10.0]), "default", tail_s=0.5)
    assert set(r.mode) == {"Offboard"}
    assert abs(r.est_p[-1, 0] - 2.0) < 0.2 and abs(r.est_p[-1, 2] + 10.0) < 0.2
    d = s.to_json()
    back = PositionStream.from_json(json.loads(json.dumps(d)))
    assert np.array_equal(np.isnan(back.vel), np.isnan(s.vel)) and np.allclose(back.pos, s.pos)
