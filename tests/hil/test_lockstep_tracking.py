"""Tracking and estimator outcomes of the outer loop flown on the plant's clock
(``python -m hil lockstep``, hil/lockstep.py): a wrong hover thrust and a sagging battery, and the
companion-side attitude loop. What these check is what the controller and the hover-thrust
estimator make of the vehicle, not what the real-time service does (tests/hil/test_fly_*.py fly
that): on the plant's clock the result does not depend on how much CPU the machine gave the
flight. Each flight is the plant's own process-free model (its scenario's autopilot personality,
telemetry and setpoints as MAVLink) against the service's control step and hover estimator.
"""
from __future__ import annotations

import json

import numpy as np
import pytest
import yaml

from companion import report
from companion.config import load_vehicle, resolve_preset
from hil.lockstep import main
from tests.hil.conftest import merge
from tests.hil.test_fly_support import settings_file, truth_setpoints


def lockstep(capsys, tmp_path, *argv, overrides: dict | None = None):
    """Fly ``python -m hil lockstep`` on the default scenario with ``overrides`` laid on it and the
    test settings (tests/hil/test_fly_support.settings_file); returns (its run, the trajectory's
    rows as flight.csv names them, the plant's truth CSV)."""
    data = yaml.safe_load(resolve_preset("scenarios", "default").read_text()) or {}
    scenario = tmp_path / "scenario.yaml"
    scenario.write_text(yaml.safe_dump(merge(data, overrides or {}), sort_keys=False))
    rows, truth = tmp_path / "rows.csv", tmp_path / "truth.csv"
    rc = main(["--json", "--scenario", str(scenario), "--config", str(settings_file(tmp_path)),
               "--log-csv", str(rows), "--truth-csv", str(truth), *argv])
    out = capsys.readouterr().out.strip().splitlines()
    assert rc == 0, out[-3:]
    (run,) = json.loads(out[-1])["runs"]
    return run, report.read_csv(rows), truth


def _steady_z_error(cols, last_s=5.0):
    """The mean altitude error over the last ``last_s`` of the trajectory, and the hover-thrust
    estimate at its end (as test_fly_flight's flights read them from flight.csv)."""
    t = cols["t_s"]
    sel = t > t.max() - last_s
    return float(np.mean(cols["e_z_m"][sel])), float(cols["hover_thrust_norm"][-1])


def test_a_wrong_mpc_thr_hover_is_corrected_online_and_leaves_no_steady_altitude_error(
        capsys, tmp_path):
    # GIVEN an autopilot that reports MPC_THR_HOVER 0.5 for a vehicle that hovers at about 0.38
    true_hover = load_vehicle("z410").hover_thrust_norm
    # WHEN it hovers for 15 s
    run, cols, _ = lockstep(capsys, tmp_path, "--trajectory", "hover", "--duration", "15",
                            overrides={"params": {"MPC_THR_HOVER": 0.5}})
    # THEN the hover estimate came to the truth and the altitude error is gone
    assert run["flew"]
    mean_ez, hover = _steady_z_error(cols)
    assert hover == pytest.approx(true_hover, abs=0.03)
    assert abs(mean_ez) < 0.05


def test_a_sagging_battery_leaves_no_steady_altitude_error(capsys, tmp_path):
    # GIVEN a battery whose thrust falls 10 % per minute from the start
    sag = {"battery": {"sag": {"enabled": True, "start_s": 0.0, "thrust_loss_per_min": 0.10,
                               "max_loss": 0.25}}}
    # WHEN it hovers
    run, cols, _ = lockstep(capsys, tmp_path, "--trajectory", "hover", "--duration", "15",
                            overrides=sag)
    # THEN the estimate rose above the nominal hover thrust and the altitude held
    assert run["flew"]
    mean_ez, hover = _steady_z_error(cols)
    assert hover > load_vehicle("z410").hover_thrust_norm + 0.005
    assert abs(mean_ez) < 0.05


def test_inner_loop_companion_streams_body_rates_and_thrust_and_still_tracks(capsys, tmp_path):
    # GIVEN the paper's quaternion attitude loop run on the companion
    # WHEN it flies part of the spiral
    run, cols, truth = lockstep(capsys, tmp_path, "--trajectory", "spiral", "--duration", "8",
                                "--inner-loop", "companion")
    # THEN the vehicle got rate setpoints (type_mask 128) and followed the reference
    assert run["flew"]
    masks = {int(f["type_mask"]) for _, f in truth_setpoints(truth)}
    assert masks == {128}
    err = np.sqrt(cols["e_x_m"] ** 2 + cols["e_y_m"] ** 2 + cols["e_z_m"] ** 2)
    assert float(np.max(err)) < 1.5
