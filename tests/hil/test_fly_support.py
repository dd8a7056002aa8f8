"""Helpers shared by the flight tests (tests/hil/test_fly_*.py); this module holds no tests.

Flights run the real MAVSDK 4 against the plant (``tests/hil/conftest.py``'s ``plant_factory``,
its own process) over loopback UDP on free ports, in real time.
"""
from __future__ import annotations

import argparse
import asyncio
import csv
import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import yaml

from tests.hil.conftest import merge

REPO = Path(__file__).resolve().parents[2]
SETTINGS = REPO / "configs" / "companion.yaml"



# The telemetry age limits these flights use, unless a test checks the stale-telemetry failsafe
# itself (``shipped_staleness=True``: the shipped 0.3 s / 0.2 s). Why they differ: the plant and
# the service share the test machine, and on a loaded one the plant or MAVSDK's receiving thread
# is descheduled for 0.2-0.5 s (measured: consecutive samples, 10 ms apart in the plant's time,
# arriving 0.47 s apart), which the shipped limits rightly call stale telemetry; a real
# autopilot has a processor of its own. 1 s stays well under the 3 s heartbeat limit and under
# every silence the failsafe tests make, so each of them still ends in its own failsafe.
LOADED_MACHINE_STALENESS = {"failsafe": {"position_max_age_s": 1.0, "attitude_max_age_s": 1.0}}


def settings_file(tmp_path: Path, overrides: dict | None = None, name: str = "companion.yaml",
                  shipped_staleness: bool = False) -> Path:
    """configs/companion.yaml with ``overrides`` merged in, the log under tmp_path; the telemetry
    age limits of LOADED_MACHINE_STALENESS unless ``shipped_staleness``."""
    data = yaml.safe_load(SETTINGS.read_text())
    data = merge(data, {"log": {"dir": str(tmp_path / "flights")}})
    if not shipped_staleness:
        data = merge(data, LOADED_MACHINE_STALENESS)
    # COMPANION_TEST_CONTROLLER flies the tests with another gain file (preset name or path)
    if os.environ.get("COMPANION_TEST_CONTROLLER"):
        data["controller"] = os.environ["COMPANION_TEST_CONTROLLER"]
    if overrides:
        data = merge(data, overrides)
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def fly_args(settings: Path, **kw) -> argparse.Namespace:
    base = dict(trajectory=None, connect=None, config=str(settings), controller=None, vehicle=None,
                log_dir=None, duration=None, inner_loop=None, rate_hz=None, scenario=None,
                setpoints="attitude", json=True, command="fly")
    base.update(kw)
    return argparse.Namespace(**base)


def run_cli(args: list[str], timeout_s: float, env: dict | None = None) -> subprocess.CompletedProcess:
    e = dict(os.environ)
    e["PYTHONPATH"] = str(REPO)
    if env:
        e.update(env)
    # its own session: Linux shares the CPU between sessions (autogroups) before nice values
    # count, so a flight's process gets a share of its own beside the suite's workers
    return subprocess.run([sys.executable, "-m", "companion", *args], cwd=str(REPO), env=e,
                          capture_output=True, text=True, timeout=timeout_s, start_new_session=True)


def last_json(stdout: str) -> dict:
    return json.loads(stdout.strip().splitlines()[-1])


def only_flight_dir(root: Path) -> Path:
    dirs = [d for d in Path(root).iterdir() if d.is_dir()]
    assert len(dirs) == 1, dirs
    return dirs[0]


def events(flight_dir: Path) -> list[dict]:
    return [json.loads(line) for line in (flight_dir / "events.jsonl").read_text().splitlines() if line]


def truth_rows(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _value(text: str):
    if text.startswith("["):
        return [float(x) for x in text[1:-1].split(",") if x]
    try:
        return float(text)
    except ValueError:
        return text


def truth_setpoints(path: Path, name: str = "SET_ATTITUDE_TARGET") -> list[tuple[float, dict]]:
    """(plant time, fields) of every setpoint the plant received (detail: ``k=v k=[a,b] ...``)."""
    out = []
    for r in truth_rows(path):
        if r["kind"] == "setpoint" and r["name"] == name:
            fields = {k: _value(v) for k, v in re.findall(r"(\w+)=(\[[^\]]*\]|\S+)",
                                                          r["detail"] or "")}  # "": a cut last line
            out.append((float(r["t_s"]), fields))
    return out


def truth_modes(path: Path) -> list[tuple[float, str]]:
    """(plant time, mode) at every change of the plant's mode, from its state rows."""
    out, last = [], None
    for r in truth_rows(path):
        if r["kind"] == "state" and r["mode"] != last:
            last = r["mode"]
            out.append((float(r["t_s"]), last))
    return out


def fly_in_process(prepared, hook=None):
    """Fly a prepared flight (companion.service.cli_fly.prepare) in this process, with an optional
    ``async hook(service, link)`` run beside it; returns (FlightResult, FlightLog dir, service)."""
    from companion.service.flightlog import FlightLog
    from companion.service.mavsdk_adapter import MavsdkLink, redirect_mavsdk_log, restore_mavsdk_log
    from companion.service.service import FlightService

    pr = prepared
    log = FlightLog(pr.log_root, FlightService.csv_columns_for(pr.term_names, pr.cfg))
    redirect_mavsdk_log(lambda level, text: log.events.write("mavsdk", level=level, text=text))
    link = MavsdkLink(tap=lambda n, s, c, f: log.tlog.put(n, s, c, f))
    svc = FlightService(pr.cfg, link, pr.setup.trajectory, pr.loop_ctl, pr.setup.vehicle.mass_kg,
                        pr.setup.vehicle.g, attitude_loop=pr.att_loop, log=log,
                        say=lambda t: print("fly:", t, file=sys.stderr), term_names=pr.term_names)

    async def main():
        side = asyncio.create_task(hook(svc, link)) if hook else None
        try:
            return await svc.run(install_signals=False)
        finally:
            if side is not None:
                side.cancel()
                try:
                    await side
                except (asyncio.CancelledError, Exception):
                    pass
            link.close()

    old = sys.getswitchinterval()
    sys.setswitchinterval(0.0005)
    try:
        result = asyncio.run(main())
    finally:
        sys.setswitchinterval(old)
        restore_mavsdk_log()
        log.close()
    return result, log.dir, svc


def finite(fields: dict) -> bool:
    vals = list(fields.get("q", [])) + [fields.get("thrust", 0.0), fields.get("body_roll_rate", 0.0),
                                        fields.get("body_pitch_rate", 0.0), fields.get("body_yaw_rate", 0.0)]
    return all(isinstance(v, (int, float)) and math.isfinite(v) for v in vals)
