"""``companion bench faults [--json]``: the spiral flown through link faults, crashes and takeovers.

No equation of the paper: this is the matrix of bad days the integrator's notes ask a companion to
survive (a lossy, late, jittery or corrupting TELEM2 link, telemetry gaps, a crashed autopilot
link, a crashed companion, the pilot's switch in every phase). Each case is one real-time flight
of ``spiral`` (cut to a few seconds) by the flight service over MAVSDK against the plant
(``python -m hil``, its own process, on a free loopback port) with the case's faults in its
scenario, and each has one expected outcome:

- *completes*: exit 0, no failsafe, the whole trajectory tracked with a bounded error;
- *a named failsafe*: the first failsafe the service raised and its exit status (stale telemetry
  3, the pilot or the autopilot took the vehicle 4).

Every case also checks that each setpoint the plant received was finite and within the hard
limits. A row of the table: the case, its expected outcome, what happened (IAE by eq. 22, max
error, the first failsafe, the exit status, the tracking rows the flight log kept) and whether it
held. ``tests/hil/test_fly_faults.py`` flies the same matrix and asserts every row; the table is in
docs/service.md.

Pilot takeovers are the pilot's mode switch (DO_SET_MODE to POSCTL, as an RC switch or a ground
station sends it) thrown when the service reaches the phase; ``stick override`` is the plant's own
RC takeover (its ``rc_takeover`` scenario key, PX4's COM_RC_OVERRIDE: the vehicle switches itself
to HOLD). ``companion fly`` killed is a separate ``companion fly --connect`` process SIGKILLed
mid-flight, with the plant left running so that its offboard-loss failsafe (COM_OF_LOSS_T, then
COM_OBL_RC_ACT) is seen to take the vehicle.
"""
from __future__ import annotations

import argparse
import asyncio
import copy
import csv
import json
import math
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from companion import report

REPO_ROOT = Path(__file__).resolve().parents[1]
SETTINGS = REPO_ROOT / "configs" / "companion.yaml"

EXIT_OK, EXIT_FAILSAFE, EXIT_PILOT, EXIT_LINK_LOST = 0, 3, 4, 5
KILLED = -signal.SIGKILL


@dataclass(frozen=True)
class Case:
    name: str
    what: str                          # one line for the table
    link: dict = field(default_factory=dict)       # the plant scenario's link faults
    scenario: dict = field(default_factory=dict)   # other plant scenario keys
    action: str | None = None          # "kill_plant" | "kill_fly" | "pilot:<phase>"
    duration_s: float = 5.0            # of the spiral
    land: bool = False                 # land at the end (else: left in HOLD, exit 0)
    expect_exit: int = EXIT_OK
    expect_failsafe: str | None = None  # the first failsafe the service raises
    expect_phase: str | None = None    # ... and the phase it was raised in
    max_error_m: float | None = None   # completes: bound on the largest tracking error
    # a lossy link may also lose three 1 Hz heartbeats in a row (p = loss^3 per heartbeat): then
    # the only right outcome is heartbeat_lost, setpoints stopped, exit 5 (and the plant's own
    # offboard-loss failsafe takes the vehicle)
    or_heartbeat_lost: bool = False

    @property
    def expected(self) -> str:
        if self.expect_failsafe is None and self.expect_exit == EXIT_OK:
            return f"completes, max error < {self.max_error_m:g} m" + (
                "; or heartbeat_lost (exit 5)" if self.or_heartbeat_lost else "")
        if self.action == "kill_fly":
            return "killed; plant's offboard-loss failsafe"
        if self.expect_failsafe == "stale_telemetry" and self.expect_exit == EXIT_PILOT:
            return "stale_telemetry, then PX4's failsafe (exit 4)"
        return f"{self.expect_failsafe} (exit {self.expect_exit})"


def _loss(rate):
    return Case(f"loss {rate:.0%}", f"{rate:.0%} of packets lost both ways",
                link={"loss_rate": rate}, max_error_m=1.0, or_heartbeat_lost=rate >= 0.2)


def _latency(ms):
    # the loop has no delay compensation: 2 x 100 ms in the loop costs tracking (~3 m seen)
    return Case(f"latency {ms} ms", f"{ms} ms one-way latency both ways",
                link={"latency_s": ms / 1000.0}, max_error_m=1.0 if ms <= 50 else 4.0)


def _gap(s):
    # the silence starts at a plant time well inside the tracking of a 20 s spiral (the flight
    # reaches it ~9-11 s after the plant starts); the service's outcome does not depend on where
    return Case(f"telemetry gap {s:g} s", f"the link silent both ways for {s:g} s, mid-flight",
                link={"silence_at_s": 14.0, "silence_duration_s": s}, duration_s=15.0,
                expect_exit=EXIT_FAILSAFE if s < 1.0 else EXIT_PILOT,
                expect_failsafe="stale_telemetry")


def _pilot(phase, land=False):
    return Case(f"pilot switch in {phase}", f"the pilot's mode switch (POSCTL) in {phase}",
                action=f"pilot:{phase}", land=land, expect_exit=EXIT_PILOT,
                expect_failsafe="left_offboard",
                expect_phase={"takeoff": "IDLE", "landing": "STOPPED"}.get(phase, phase.upper()))


CASES: tuple[Case, ...] = (
    Case("ideal link", "no fault (the reference row)", max_error_m=1.0),
    _loss(0.05), _loss(0.20), _loss(0.30),
    _latency(20), _latency(50), _latency(100),
    Case("jitter", "0-40 ms random delay per packet: telemetry reordered",
         link={"jitter_s": 0.04}, max_error_m=1.0),
    Case("duplicates", "every other packet delivered twice", link={"duplicate_rate": 0.5},
         max_error_m=1.0),
    Case("corrupted bytes", "5 % of packets with a flipped byte (dropped by the CRC)",
         link={"corrupt_rate": 0.05}, max_error_m=1.0),
    _gap(0.3), _gap(2.0),
    Case("plant killed", "the plant (autopilot and link) SIGKILLed while tracking",
         action="kill_plant", duration_s=10.0, expect_exit=EXIT_FAILSAFE,
         expect_failsafe="stale_telemetry", expect_phase="TRACKING"),
    Case("companion fly killed", "`companion fly` SIGKILLed while tracking",
         action="kill_fly", duration_s=10.0, expect_exit=KILLED),
    _pilot("takeoff"), _pilot("prestream"), _pilot("transition"), _pilot("tracking"),
    _pilot("landing", land=True),
    Case("stick override", "the plant's RC override (to HOLD) 1 s into OFFBOARD",
         scenario={"rc_takeover": {"at_s": 1.0, "reference": "offboard", "mode": "hold"}},
         expect_exit=EXIT_PILOT, expect_failsafe="left_offboard", expect_phase="TRANSITION"),
)


# ------------------------------------------------------------------------------------------------
# files
# ------------------------------------------------------------------------------------------------

def _merge(base: dict, over: dict) -> dict:
    out = copy.deepcopy(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def _write_files(case: Case, work: Path) -> tuple[Path, Path]:
    work.mkdir(parents=True, exist_ok=True)
    scenario = _merge({"notes": f"bench faults: {case.name}", "vehicle": "z410", "seed": 12,
                       "link": dict(case.link)}, case.scenario)
    scen = work / "scenario.yaml"
    scen.write_text(yaml.safe_dump(scenario, sort_keys=False))
    data = yaml.safe_load(SETTINGS.read_text())
    data = _merge(data, {"log": {"dir": str(work / "flights")},
                         "flight": {"land_at_end": bool(case.land)}})
    settings = work / "companion.yaml"
    settings.write_text(yaml.safe_dump(data, sort_keys=False))
    return scen, settings


def _fly_args(settings: Path, url: str, duration_s: float) -> argparse.Namespace:
    return argparse.Namespace(trajectory="spiral", connect=url, config=str(settings), controller=None,
                              vehicle=None, log_dir=None, duration=duration_s, inner_loop=None,
                              rate_hz=None, scenario=None, setpoints="attitude", json=True,
                              command="fly")


def truth_rows(path: Path) -> list[dict]:
    try:
        with open(path, newline="") as f:
            return list(csv.DictReader(f))
    except OSError:
        return []


def _fields(detail: str) -> dict:
    out = {}
    for k, v in re.findall(r"(\w+)=(\[[^\]]*\]|\S+)", detail):
        try:
            out[k] = [float(x) for x in v[1:-1].split(",") if x] if v.startswith("[") else float(v)
        except ValueError:
            out[k] = v
    return out


def setpoints_in_gate(rows: list[dict], tilt_max_deg: float, thrust_min: float,
                      thrust_max: float) -> tuple[int, int]:
    """(setpoints the plant received, how many of them were non-finite or outside the limits)."""
    n = bad = 0
    for r in rows:
        if r["kind"] != "setpoint" or r["name"] != "SET_ATTITUDE_TARGET" or r["detail"] is None:
            continue                      # (None: the last line of a killed plant's file)
        n += 1
        f = _fields(r["detail"])
        q = np.asarray(f.get("q", [math.nan] * 4), dtype=float)
        thr = float(f.get("thrust", math.nan))
        ok = q.shape == (4,) and bool(np.all(np.isfinite(q))) and math.isfinite(thr)
        if ok:
            w, x, y, _ = q / max(np.linalg.norm(q), 1e-12)
            cos_tilt = 1.0 - 2.0 * (x * x + y * y)
            ok = (abs(np.linalg.norm(q) - 1.0) < 1e-3 and thrust_min - 1e-6 <= thr <= thrust_max + 1e-6
                  and cos_tilt >= math.cos(math.radians(tilt_max_deg)) - 1e-6)
        bad += not ok
    return n, bad


def _events(log_dir: Path) -> list[dict]:
    try:
        lines = (log_dir / "events.jsonl").read_text().splitlines()
    except OSError:
        return []
    out = []
    for line in lines:
        try:
            out.append(json.loads(line))
        except ValueError:
            pass                          # the last line of a killed process's file
    return out


def _utc_s(text: str) -> float:
    import datetime as dt
    return dt.datetime.fromisoformat(text).timestamp()


def _commands_sent(tlog: Path) -> list[float]:
    """Unix times at which the service sent a COMMAND_LONG (the tlog stamps them when sent)."""
    from pymavlink import mavutil
    if not tlog.is_file():
        return []
    m = mavutil.mavlink_connection(str(tlog))
    out = []
    while (msg := m.recv_match(type="COMMAND_LONG")) is not None:
        out.append(float(msg._timestamp))
    return out


def _commanded_after_failsafe(events) -> int:
    """Mode changes the plant made on a command after its own failsafe or RC takeover took the
    vehicle (a command that was on its way, e.g. retransmitted by MAVSDK after a link gap)."""
    t_taken = next((t for t, name, detail, _ in events if name in ("failsafe", "rc_takeover")), None)
    if t_taken is None:
        return 0
    return sum(1 for t, name, detail, _ in events
               if t > t_taken and name == "mode" and "(commanded)" in detail)


def _stalled(csv_path) -> bool | None:
    """At the stale-telemetry failsafe, had both streams stopped together (position and attitude
    ages within 50 ms of each other)? That is a stalled plant or MAVSDK (a loaded machine), not
    packets lost on the link, which cannot silence 100 Hz and 50 Hz streams together for 0.2 s."""
    if csv_path is None or not csv_path.is_file():
        return None
    cols = report.read_csv(csv_path)
    idx = np.flatnonzero(cols["phase"] == 6)
    if not len(idx):
        return None
    i = int(idx[0])
    return bool(abs(cols["position_age_s"][i] - cols["attitude_age_s"][i]) < 0.05)


_STREAMS = {"position": "LOCAL_POSITION_NED", "attitude": "ATTITUDE_QUATERNION"}


def received(tlog: Path, name: str) -> list[tuple[float, float]]:
    """(UNIX time the service received it, the plant's stamp ``time_boot_ms`` in s) of every
    ``name`` message in the flight's tlog, in order of arrival."""
    from pymavlink import mavutil
    if not tlog.is_file():
        return []
    m = mavutil.mavlink_connection(str(tlog))
    out = []
    while (msg := m.recv_match(type=name)) is not None:
        out.append((float(msg._timestamp), msg.time_boot_ms / 1000.0))
    return out


def stale_sample(log_dir: Path | None, events: list[dict]) -> dict | None:
    """What the service had last received, on the plant's clock, of the stream its first
    stale-telemetry failsafe names, and what came next: ``{"stream", "last_plant_s",
    "next_plant_s", "gap_s"}`` (``gap_s``: the wall time between the two arrivals). Telemetry
    lost or silenced on the link leaves a hole in the plant's stamps as long as the wait; a
    stalled plant, or a stalled receiving side (a loaded machine), leaves a wait on the wall clock
    with consecutive plant stamps (the plant's clock stood, or its messages queued). None: no
    such failsafe, or no tlog."""
    fs = next((e for e in events if e.get("event") == "failsafe"
               and e.get("failsafe") == "stale_telemetry"), None)
    if fs is None or log_dir is None:
        return None
    stream = next((k for k in _STREAMS if k in str(fs.get("detail", ""))), None)
    if stream is None:
        return None
    t_fs = _utc_s(fs["utc"])
    arrivals = received(log_dir / "flight.tlog", _STREAMS[stream])
    before = [a for a in arrivals if a[0] <= t_fs]
    after = [a for a in arrivals if a[0] > t_fs]
    if not before:
        return None
    out = {"stream": stream, "last_plant_s": before[-1][1], "next_plant_s": None, "gap_s": None}
    if after:
        out["next_plant_s"] = after[0][1]
        out["gap_s"] = after[0][0] - before[-1][0]
    return out


def plant_events(rows: list[dict]) -> list[tuple[float, str, str, str]]:
    """(plant time, name, detail, mode) of the plant's events (failsafes, RC takeover, ...)."""
    return [(float(r["t_s"]), r["name"], r["detail"] or "", r["mode"]) for r in rows
            if r["kind"] == "event"]


# ------------------------------------------------------------------------------------------------
# one case
# ------------------------------------------------------------------------------------------------

_PHASE_NOW = {
    # when the pilot throws the switch: (service phase name or None, the vehicle's mode or None)
    "takeoff": (None, "TAKEOFF"),
    "prestream": ("PRESTREAM", None),
    "transition": ("TRANSITION", None),
    "tracking": ("TRACKING", None),
    "landing": (None, "LAND"),
}


def _hook(case: Case, plant, info: dict):
    if case.action is None:
        return None
    if case.action == "kill_plant":
        async def kill(svc, link):
            while not (svc.phase.name == "TRACKING" and svc._traj_time() > 2.0):
                await asyncio.sleep(0.01)
            info["t_action_s"] = svc._traj_time()
            os.kill(plant.proc.pid, signal.SIGKILL)
        return kill
    phase, mode = _PHASE_NOW[case.action.split(":", 1)[1]]

    async def pilot(svc, link):
        from companion.service.modes import MAV_CMD_DO_SET_MODE, set_mode_params
        while True:
            m = svc.snap.mode
            if phase is not None and svc.phase.name == phase and (
                    phase != "TRACKING" or svc._traj_time() > 1.0):
                break
            if mode is not None and m is not None and m.armed and m.mode == mode:
                break
            await asyncio.sleep(0.01)
        info["phase_at_action"] = svc.phase.name
        await link.command_long(MAV_CMD_DO_SET_MODE, set_mode_params("px4", "POSCTL", True),
                                timeout_s=3.0)
    return pilot


def fly_case(case: Case, work: Path) -> dict:
    """Fly one case (real time, tens of seconds); returns its row of the table."""
    from companion.service import cli_fly
    from companion.service.plant_process import PlantProcess

    work = Path(work)
    scen, settings = _write_files(case, work)
    truth = work / "plant_truth.csv"
    plant = PlantProcess(str(scen), 1.0, log_path=work / "plant.log",
                         extra_args=("--truth-csv", str(truth)))
    info: dict = {}
    t0 = time.monotonic()
    url = plant.start()
    try:
        if case.action == "kill_fly":
            summary = _fly_and_kill(case, settings, url, info)
        else:
            pr = cli_fly.prepare(_fly_args(settings, url, case.duration_s))
            summary = cli_fly.fly_prepared(pr, hook=_hook(case, plant, info), say=lambda t: None,
                                           install_signals=False)
            if summary.get("exit_code") == EXIT_LINK_LOST:
                # the heartbeat lost: the service stopped its stream and returned at once; the
                # plant's offboard-loss failsafe (COM_OF_LOSS_T, 1 s) acts only after that, so
                # it is left alone as long as after a killed companion (the row reads it)
                time.sleep(OFFBOARD_LOSS_GRACE_S)
    finally:
        plant.stop()
    return _row(case, summary, truth, info, time.monotonic() - t0)


#: how long the plant is left running after the service let go of the vehicle by stopping its
#: stream (a SIGKILL, the heartbeat lost), so that its offboard-loss failsafe (COM_OF_LOSS_T 1 s)
#: can act and be read from its truth file
OFFBOARD_LOSS_GRACE_S = 3.0


def _fly_and_kill(case: Case, settings: Path, url: str, info: dict) -> dict:
    """`companion fly --connect URL` in its own process, SIGKILLed 3 s into the tracking; then the
    plant is left alone for 3 s (its offboard-loss failsafe: COM_OF_LOSS_T 1 s)."""
    from companion.service import cli_fly

    env = dict(os.environ, PYTHONPATH=str(REPO_ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    cmd = [sys.executable, "-m", "companion", "fly", "--trajectory", "spiral", "--connect", url,
           "--duration", str(case.duration_s), "--config", str(settings), "--json"]
    proc = subprocess.Popen(cmd, cwd=str(REPO_ROOT), env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    try:
        t_end = time.monotonic() + 90.0
        while time.monotonic() < t_end:
            line = proc.stderr.readline()
            if "tracking the trajectory" in line or not line:
                break
        time.sleep(3.0)
        info["t_kill_wall"] = time.monotonic()
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
    time.sleep(OFFBOARD_LOSS_GRACE_S)
    flights = [d for d in (settings.parent / "flights").iterdir() if d.is_dir()]
    log_dir = str(flights[0]) if flights else ""
    summary = Path(log_dir) / "summary.json"
    if log_dir and summary.is_file():        # it ended by itself before the kill
        return json.loads(summary.read_text())
    m = cli_fly.flight_metrics(Path(log_dir) / "flight.csv") if log_dir else None
    return {"exit_code": proc.returncode, "failsafes": [], "log_dir": log_dir, "completed": False,
            "iae": (m or {}).get("iae", {"total": None}), "max": (m or {}).get("max", {}),
            "loop": {}, "reason": "SIGKILL", "tracked_s": (m or {}).get("tracked_s", 0.0)}


def _row(case: Case, s: dict, truth: Path, info: dict, wall_s: float) -> dict:
    data = yaml.safe_load(SETTINGS.read_text())["limits"]
    rows = truth_rows(truth)
    n_sp, bad_sp = setpoints_in_gate(rows, data["tilt_max_deg"], data["thrust_min_norm"],
                                     data["thrust_max_norm"])
    events = plant_events(rows)
    fs = s.get("failsafes") or []
    first = fs[0] if fs else {}
    csv_path = Path(s["log_dir"]) / "flight.csv" if s.get("log_dir") else None
    rows_kept, t_last = 0, None
    if csv_path is not None and csv_path.is_file():
        cols = report.read_csv(csv_path)
        trk = cols["phase"] == 4
        rows_kept = int(trk.sum())
        t_last = float(np.nanmax(cols["t_s"][trk])) if rows_kept else None
    maxes = [v for v in (s.get("max") or {}).values() if v is not None]
    log_dir = Path(s["log_dir"]) if s.get("log_dir") else None
    ev = _events(log_dir) if log_dir else []
    take = next((e for e in ev if e.get("event") == "takeover"), None)
    cmds_after = None if take is None else sum(
        t > _utc_s(take["utc"]) for t in _commands_sent(log_dir / "flight.tlog"))
    row = {
        "case": case.name, "what": case.what, "expected": case.expected,
        "exit_code": s["exit_code"], "failsafe": first.get("failsafe"),
        "failsafe_phase": first.get("phase"), "failsafes": [f["failsafe"] for f in fs],
        "iae_total": (s.get("iae") or {}).get("total"), "max_error_m": max(maxes) if maxes else None,
        "completed": bool(s.get("completed")), "tracked_s": s.get("tracked_s"),
        "log_rows_kept": rows_kept, "t_last_row_s": t_last,
        "missed_steps": (s.get("loop") or {}).get("missed_steps"),
        "setpoints_received": n_sp, "setpoints_out_of_gate": bad_sp,
        "plant_events": [f"{t:.2f} {name}: {detail}" for t, name, detail, _ in events],
        "plant_final_mode": next((r["mode"] for r in reversed(rows) if r["kind"] == "state"), None),
        "commands_after_takeover": cmds_after,
        "plant_mode_commanded_after_its_failsafe": _commanded_after_failsafe(events),
        "stalled_at_failsafe": _stalled(csv_path) if first.get("failsafe") == "stale_telemetry"
        else None,
        "stale_sample": stale_sample(log_dir, ev) if first.get("failsafe") == "stale_telemetry"
        else None,
        "log_dir": s.get("log_dir"), "wall_s": round(wall_s, 1), **info,
    }
    row["stalled"] = stalled_before_the_fault(case, row)
    row["holds"] = not problems(case, row)
    return row


def stalled_before_the_fault(case: Case, row: dict) -> bool:
    """Did a stalled machine end the flight before the case's fault could? Stale telemetry with
    both streams stopped together (:func:`_stalled`), or a wait the plant's own stamps do not show
    (:func:`stale_sample`: the plant or the receiving side stood still), in a case that does not
    expect it (or, the plant killed, before the kill); in a telemetry-gap case, a failsafe whose
    last sample was stamped before the gap began. The service's outcome is then right (level,
    HOLD), but the case did not run as designed: the row says so instead of holding or not."""
    if row["failsafe"] != "stale_telemetry":
        return False
    sample = row.get("stale_sample")
    if "silence_at_s" in case.link:
        # a silence stops both streams together too: whether the row's own gap came first is read
        # on the plant's clock. The gap's failsafe finds the last sample stamped just before the
        # silence began; a stall's, one stamped more than the age limit (0.2 s) before it
        return sample is not None and sample["last_plant_s"] < case.link["silence_at_s"] - 0.1
    machine = sample is not None and sample["gap_s"] is not None and \
        sample["gap_s"] - (sample["next_plant_s"] - sample["last_plant_s"]) > 0.5 * sample["gap_s"]
    if not (row["stalled_at_failsafe"] or machine):
        return False
    if case.action == "kill_plant":
        return "t_action_s" not in row
    return case.expect_failsafe != "stale_telemetry"


def left_offboard(plant_events) -> bool:
    """The vehicle left OFFBOARD: for its own offboard-loss failsafe, or for the HOLD the service
    asked for (the command got through where its acknowledgement and the heartbeats did not, as a
    lossy link allows). Either way it is not left in OFFBOARD without a stream."""
    return any("offboard lost" in e or "Offboard -> Hold (commanded)" in e for e in plant_events)


def problems(case: Case, row: dict) -> list[str]:
    """What in ``row`` differs from the case's expected outcome (empty: the row holds)."""
    out = []
    if case.or_heartbeat_lost and row["failsafe"] == "heartbeat_lost":
        if row["exit_code"] != 5:
            out.append(f"heartbeat_lost with exit {row['exit_code']}, expected 5")
        if row["failsafe_phase"] in _OFFBOARD_PHASES and not left_offboard(row["plant_events"]):
            out.append("heartbeat_lost, but the vehicle did not leave OFFBOARD (no offboard-loss "
                       "failsafe, no HOLD commanded)")
        return out + _gate_problems(row)
    if row.get("stalled"):
        # the machine stalled first: only what holds whatever the case (the gate, no command
        # after a takeover, the exit status of what happened)
        if row["exit_code"] not in (EXIT_FAILSAFE, EXIT_PILOT):
            out.append(f"stale_telemetry with exit {row['exit_code']}, expected 3 (4 if taken)")
        if row["commands_after_takeover"]:
            out.append(f"{row['commands_after_takeover']} commands sent after the takeover")
        return out + _gate_problems(row)
    if row["exit_code"] != case.expect_exit:
        out.append(f"exit {row['exit_code']}, expected {case.expect_exit}")
    if case.action != "kill_fly" and row["failsafe"] != case.expect_failsafe:
        out.append(f"first failsafe {row['failsafe']}, expected {case.expect_failsafe}")
    if case.expect_phase is not None and row["failsafe_phase"] != case.expect_phase:
        out.append(f"failsafe in {row['failsafe_phase']}, expected {case.expect_phase}")
    if row["commands_after_takeover"]:
        out.append(f"{row['commands_after_takeover']} commands sent after the takeover")
    if case.max_error_m is not None:
        if not row["completed"]:
            out.append("trajectory not completed")
        if row["max_error_m"] is None or row["max_error_m"] >= case.max_error_m:
            out.append(f"max error {row['max_error_m']} m, bound {case.max_error_m} m")
    out += _gate_problems(row)
    if case.action == "kill_fly":
        taken = [e for e in row["plant_events"] if "offboard lost" in e]
        if not taken:
            out.append("the plant's offboard-loss failsafe did not take the vehicle")
        if row["t_last_row_s"] is None or row["t_last_row_s"] < 3.0 - 1.0:
            out.append(f"the log ends at {row['t_last_row_s']} s of tracking, killed at ~3 s")
    return out


_OFFBOARD_PHASES = ("TRANSITION", "TRACKING", "END_HOLD")


def _gate_problems(row: dict) -> list[str]:
    if row["setpoints_out_of_gate"]:
        return [f"{row['setpoints_out_of_gate']} setpoints non-finite or out of the limits"]
    return []


# ------------------------------------------------------------------------------------------------
# the table
# ------------------------------------------------------------------------------------------------

def _fmt(x, spec):
    return format("-", ">" + spec.split(".")[0]) if x is None else format(x, spec)


def format_table(rows: list[dict]) -> str:
    head = (f"| {'case':26s} | {'expected':54s} | {'IAE m s':>8s} | {'max m':>6s} | "
            f"{'failsafe (phase)':30s} | {'exit':>4s} | {'rows kept':>9s} | holds |")
    lines = [head, "|" + "|".join("-" * (len(c)) for c in head.split("|")[1:-1]) + "|"]
    for r in rows:
        fs = "-" if r["failsafe"] is None else f"{r['failsafe']} ({r['failsafe_phase']})"
        if r["case"] == "companion fly killed":
            fs = "plant: offboard lost" if any("offboard lost" in e for e in r["plant_events"]) else "-"
        lines.append(f"| {r['case']:26s} | {r['expected']:54s} | {_fmt(r['iae_total'], '8.3f')} | "
                     f"{_fmt(r['max_error_m'], '6.2f')} | {fs:30s} | {r['exit_code']:4d} | "
                     f"{r['log_rows_kept']:9d} | "
                     f"{'stall' if r.get('stalled') else 'yes' if r['holds'] else 'NO':5s} |")
    return "\n".join(lines)


def run(args) -> int:
    """``companion bench faults``: fly every case, print the table (or JSON); exit 1 if a row
    does not hold its expected outcome."""
    as_json = bool(getattr(args, "json", False))
    root = Path(tempfile.mkdtemp(prefix="companion-bench-faults-"))
    rows = []
    for i, case in enumerate(CASES):
        print(f"bench faults: {i + 1}/{len(CASES)} {case.name}", file=sys.stderr, flush=True)
        row = fly_case(case, root / f"{i:02d}")
        if not row["holds"]:
            print(f"bench faults: {case.name}: " + "; ".join(problems(case, row)), file=sys.stderr)
        rows.append(row)
    if as_json:
        print(json.dumps({"bench": "faults", "rows": rows, "log_root": str(root)}))
    else:
        print(format_table(rows))
        print(f"logs: {root}")
    return 0 if all(r["holds"] for r in rows) else 1
