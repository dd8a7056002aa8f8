"""``python -m hil`` (what ``companion plant`` execs): scenario checks with exit status 2, the
shipped scenarios, a paced-free run writing the truth CSV, and the benchmark's report.
"""
from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from companion.config import CONFIG_DIR, ConfigError
from hil.plant import Plant
from hil.scenario import load_scenario

REPO = Path(__file__).resolve().parents[2]


def _run(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.run([sys.executable, "-m", "hil", *args], cwd=str(REPO), env=env, capture_output=True,
                          text=True, timeout=timeout)


@pytest.mark.parametrize("text,key", [
    ("vehicle: z410\nwindd: 3\n", "windd"),
    ("link: {loss_rate: 1.5}\n", "link.loss_rate"),
    ("link: {latency_s: fast}\n", "link.latency_s"),
    ("params: {MPC_THR_HOVERR: 0.4}\n", "params.MPC_THR_HOVERR"),
    ("params: {MPC_THR_HOVER: 0.95}\n", "params.MPC_THR_HOVER"),
    ("telemetry_rates_hz: {ATTITUDE_QUATERNIONS: 50}\n", "telemetry_rates_hz.ATTITUDE_QUATERNIONS"),
    ("autopilot: inav\n", "autopilot"),
    ("rc_takeover: {at_s: 3, mode: land}\n", "rc_takeover.mode"),
])
def test_a_wrong_scenario_key_exits_2_naming_file_and_key_without_a_traceback(tmp_path, text, key):
    # GIVEN a scenario file with one mistake
    bad = tmp_path / "bad.yaml"
    bad.write_text(text)
    # WHEN the plant is started with it
    r = _run("--scenario", str(bad), "--duration", "0.1", "--lockstep")
    # THEN it exits 2 with one line naming the file and the key, and no traceback
    assert r.returncode == 2
    assert str(bad) in r.stderr and key in r.stderr
    assert "Traceback" not in r.stderr


def test_a_missing_scenario_and_a_bad_address_exit_2():
    r = _run("--scenario", "no-such-scenario", "--lockstep", "--duration", "0.1")
    assert r.returncode == 2 and "no-such-scenario" in r.stderr and "Traceback" not in r.stderr
    r = _run("--connect", "udp://127.0.0.1:47001", "--lockstep", "--duration", "0.1")
    assert r.returncode == 2 and "udpout://" in r.stderr and "Traceback" not in r.stderr


def test_every_shipped_scenario_loads_and_flies_a_second():
    names = sorted(p.stem for p in (CONFIG_DIR / "scenarios").glob("*.yaml"))
    assert "default" in names
    for name in names:
        plant = Plant(load_scenario(name))
        plant.run_for(1.0)
        assert plant.take_output(), name
        plant.close()


def test_a_lockstep_run_writes_the_truth_csv_with_its_seed(tmp_path):
    # GIVEN no companion listening WHEN the plant runs 2 s unpaced with a truth CSV
    out = tmp_path / "truth.csv"
    r = _run("--scenario", "windy", "--connect", "udpout://127.0.0.1:9", "--lockstep", "--duration", "2",
             "--truth-csv", str(out), "--seed", "42")
    # THEN it stops by itself, and the CSV has 2 s of 50 Hz state rows and the seed
    assert r.returncode == 0, r.stderr
    assert "plant ready" in r.stdout and "plant stopped" in r.stdout
    rows = list(csv.DictReader(out.open()))
    meta = json.loads(rows[0]["detail"])
    assert meta["seed"] == 42 and meta["disturbance"]["seed"] >= 0
    assert 95 <= sum(r["kind"] == "state" for r in rows) <= 105


def test_the_benchmark_reports_step_cost_and_lockstep_speed_as_json():
    r = _run("bench", "--json", "--repeats", "2", "--seconds", "0.5", timeout=120)
    assert r.returncode == 0, r.stderr
    result = json.loads(r.stdout)
    assert result["step_cost_us_median"] > 0
    # the figure itself goes in the report; its size is a speed, measured, never asserted (below
    # 1 on a loaded machine)
    assert result["lockstep_realtime_factor_median"] > 0.0
    assert result["machine"]["cpus"] >= 1 and result["physics_hz"] == 1000


def test_load_scenario_raises_config_error_for_a_bad_vehicle(tmp_path):
    bad = tmp_path / "v.yaml"
    bad.write_text("vehicle: no-such-vehicle\n")
    with pytest.raises(ConfigError):
        Plant(load_scenario(str(bad)))


def test_a_vehicle_without_the_torque_for_px4_gains_is_warned_about_on_stderr(tmp_path):
    # GIVEN the paper's textbook vehicle (60x a real quadrotor's inertia)
    sc = tmp_path / "paper.yaml"
    sc.write_text("vehicle: paper\n")
    r = _run("--scenario", str(sc), "--lockstep", "--duration", "0.2",
             "--connect", "udpout://127.0.0.1:9")
    # THEN the plant runs but says the rate loop will saturate
    assert r.returncode == 0
    assert "warning" in r.stderr and "paper" in r.stderr and "rad/s^2" in r.stderr
    r = _run("--lockstep", "--duration", "0.2", "--connect", "udpout://127.0.0.1:9")
    assert "warning" not in r.stderr                       # the Z410 has the authority

