"""`companion fly` flown against the plant: the README's main job, SIGTERM mid-flight, and setpoint
latency with slow MAVSDK requests pending. Real MAVSDK 4, loopback UDP on free ports, real time.
(A wrong hover thrust, a sagging battery and the companion-side attitude loop are tracking
outcomes: tests/hil/test_lockstep_tracking.py flies them on the plant's clock.)"""
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from companion import report
from companion.service import cli_fly
from tests.grid import assert_tracking_rows_cover_the_grid, grid_index
from tests.hil.test_fly_support import (REPO, events, fly_args, fly_in_process, last_json,
                                        only_flight_dir, run_cli, settings_file, truth_modes)

pytestmark = pytest.mark.hil


def _plant_pids_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


@pytest.mark.timeout(180)
def test_companion_fly_spiral_flies_the_whole_40_s_simulated_spiral_lands_and_exits_zero(tmp_path):
    # GIVEN a fresh log directory and no --connect (the bundled simulated vehicle)
    s = settings_file(tmp_path)
    # WHEN the README's main job runs
    proc = run_cli(["fly", "--trajectory", "spiral", "--config", str(s), "--json"], timeout_s=170)
    # THEN it exits 0 and the last line of stdout is the summary
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = last_json(proc.stdout)
    for key in ("trajectory", "controller", "iae", "rms", "max", "failsafes", "log_dir"):
        assert key in out
    assert set(out["iae"]) == {"x", "y", "z", "total"}
    assert set(out["rms"]) == set(out["max"]) == {"x", "y", "z"}
    assert out["trajectory"] == "spiral" and out["failsafes"] == []
    assert out["completed"]
    assert out["iae"]["total"] == pytest.approx(sum(out["iae"][a] for a in "xyz"))
    assert max(out["max"].values()) < 1.5          # it followed the spiral, not just survived
    assert "SIMULATED" in proc.stderr
    # the log is complete: CSV at the control rate, events, tlog, summary
    d = tmp_path / "flights"
    flight = only_flight_dir(d)
    assert str(flight) == out["log_dir"]
    cols = report.read_csv(flight / "flight.csv")
    step_s = 1.0 / json.loads((flight / "meta.json").read_text())["control_rate_hz"]
    # every tracking step of the 40 s on the grid has its row, or was skipped and counted missed
    assert_tracking_rows_cover_the_grid(cols, step_s, round(40.0 / step_s),
                                        out["loop"]["missed_steps"])
    t_track = cols["t_s"][cols["phase"] == 4]
    assert out["tracked_s"] == pytest.approx(float(t_track[-1] - t_track[0]))
    assert json.loads((flight / "summary.json").read_text())["iae"] == out["iae"]
    # and the gain file flown, as it was (replay uses it)
    assert (flight / "gains.yaml").read_text() == (
        REPO / "configs" / "gains" / f"{out['controller']}.yaml").read_text()
    kinds = {e["event"] for e in events(flight)}
    assert {"connected", "mode", "phase", "landed"} <= kinds
    from pymavlink import mavutil
    m = mavutil.mavlink_connection(str(flight / "flight.tlog"))
    names = set()
    while (msg := m.recv_match()) is not None:
        names.add(msg.get_type())
    assert {"HEARTBEAT", "LOCAL_POSITION_NED", "ATTITUDE_QUATERNION", "SET_ATTITUDE_TARGET",
            "COMMAND_LONG"} <= names
    # the vehicle landed and disarmed, and the bundled plant is gone
    modes = truth_modes(flight / "plant_truth.csv")
    assert "Land" in [m for _, m in modes]
    meta = json.loads((flight / "meta.json").read_text())
    assert not _plant_pids_alive(meta["plant_pid"])
    # `companion report DIR` draws the same figures from the flight log
    rep = run_cli(["report", str(flight), "--out", str(tmp_path / "fig")], timeout_s=60)
    assert rep.returncode == 0, rep.stderr
    assert (tmp_path / "fig" / "fig04_path_3d.png").is_file()


def _start_fly_until(tmp_path, trajectory: str, marker: str, timeout_s: float) -> subprocess.Popen:
    """Start `companion fly --trajectory TRAJECTORY --json` on the bundled plant and read its
    stderr until a line contains ``marker`` (or the stream ends, or ``timeout_s`` passes)."""
    s = settings_file(tmp_path)
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.Popen([sys.executable, "-m", "companion", "fly", "--trajectory", trajectory,
                             "--config", str(s), "--json"], cwd=str(REPO), env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            line = proc.stderr.readline()
            if marker in line or not line:
                break
    except BaseException:
        proc.kill()
        raise
    return proc


@pytest.mark.timeout(120)
def test_sigterm_mid_flight_holds_exits_zero_within_2_s_and_leaves_a_complete_log(tmp_path):
    # GIVEN `companion fly` on the simulated vehicle, tracking the spiral
    proc = _start_fly_until(tmp_path, "spiral", "tracking the trajectory", 90)
    try:
        time.sleep(2.0)
        # WHEN it gets SIGTERM
        t0 = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=10)
        dt = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
    # THEN it exits 0 within 2 s with a complete log, the vehicle asked to HOLD, the plant stopped
    assert proc.returncode == 0, err[-2000:]
    assert dt < 2.0
    summary = last_json(out)
    flight = only_flight_dir(tmp_path / "flights")
    assert json.loads((flight / "summary.json").read_text())["exit_code"] == 0
    assert [f["failsafe"] for f in summary["failsafes"]] == ["signal"]
    ev = events(flight)
    assert any(e["event"] == "signal" and e["signal"] == "SIGTERM" for e in ev)
    assert any(e["event"] == "command" and e.get("mode") == "HOLD" for e in ev)
    cols = report.read_csv(flight / "flight.csv")
    # the tracking rows up to the signal (2 s after tracking began), on the grid
    step_s = 1.0 / json.loads((flight / "meta.json").read_text())["control_rate_hz"]
    assert_tracking_rows_cover_the_grid(cols, step_s, None, summary["loop"]["missed_steps"])
    assert float(np.nanmax(cols["t_s"][cols["phase"] == 4])) > 1.5
    assert (flight / "flight.tlog").stat().st_size > 10000
    meta = json.loads((flight / "meta.json").read_text())
    assert not _plant_pids_alive(meta["plant_pid"])


def test_sigterm_while_the_bundled_plant_starts_exits_zero_with_a_summary_and_no_plant_left(tmp_path):
    # GIVEN `companion fly` on the simulated vehicle, just starting its bundled plant
    proc = _start_fly_until(tmp_path, "hover", "SIMULATED", 60)
    try:
        # WHEN it gets SIGTERM before any flight
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
    # THEN it exits 0 with its summary, never armed, and leaves no plant running
    assert proc.returncode == 0, err[-2000:]
    summary = last_json(out)
    assert "SIGTERM" in summary["reason"]
    flight = only_flight_dir(tmp_path / "flights")
    assert not [e for e in events(flight) if e["event"] == "command" and e.get("command") == "arm"]
    assert "arming" not in err
    meta = json.loads((flight / "meta.json").read_text())
    if "plant_pid" in meta:
        assert not _plant_pids_alive(meta["plant_pid"])


def _runqueue_wait_s() -> float:
    """This thread's time spent runnable but waiting for a CPU, s (Linux schedstat; 0 elsewhere)."""
    try:
        with open("/proc/thread-self/schedstat") as f:
            return int(f.read().split()[1]) / 1e9
    except (OSError, IndexError, ValueError):
        return 0.0


def _machine_wait_s(waits, k_before: int, k_after: int) -> float:
    """The run-queue wait of the loop's thread between grid steps ``k_before`` and ``k_after``
    (from the last sample taken after step ``k_before`` or earlier to the first one after step
    ``k_after``), from ``waits`` [(last step run, wait so far)]."""
    before = [w for k, w in waits if k <= k_before]
    after = [w for k, w in waits if k >= k_after]
    return (after[0] - before[-1]) if before and after else 0.0


@pytest.mark.timeout(120)
def test_setpoints_go_out_at_once_while_slow_mavsdk_requests_are_pending(plant_factory, tmp_path):
    # GIVEN a flight during which blocking requests (parameter reads of a name no autopilot has,
    # each taking MAVSDK's full retry time) fill an executor like asyncio's default one
    plant = plant_factory()
    s = settings_file(tmp_path)
    pr = cli_fly.prepare(fly_args(s, connect=plant.address, trajectory="hover", duration=8.0))
    seen = {}
    waits = []          # (the last grid step run, this thread's run-queue wait so far, s)

    async def sample(svc):
        import asyncio
        while True:
            waits.append((svc._grid_k, _runqueue_wait_s()))
            await asyncio.sleep(0.005)

    async def load(svc, link):
        import asyncio
        sampler = asyncio.create_task(sample(svc))
        while svc.phase.name != "TRACKING":
            await asyncio.sleep(0.05)
        seen["k0"] = svc.stats.sends
        busy = link.start_slow_requests(8)
        await asyncio.sleep(0.2)
        seen["pending"] = busy.workers + busy.pending - busy.done
        # the same send through that executor, as mavsdk.asyncio does it, for contrast
        seen["wrapper_s"] = await link.send_attitude_target_via(busy, svc._level_setpoint().fields(0))
        await sampler               # until the flight ends (cancelled with this hook)

    # WHEN it flies
    result, flight, svc = fly_in_process(pr, hook=load)
    plant.stop()
    # THEN the service's own sends stayed prompt while the wrapper's send waited behind the load
    assert result.exit_code == 0, result.reason
    assert seen["pending"] > 0
    cols = report.read_csv(flight / "flight.csv")
    trk = cols["phase"] == 4
    lat = cols["send_latency_s"][trk]
    # the 8 s of tracking on the grid (skipped steps counted), each step's setpoint sent
    assert_tracking_rows_cover_the_grid(cols, pr.cfg.step_s, round(8.0 / pr.cfg.step_s),
                                        result.stats["missed_steps"])
    assert np.isfinite(lat).sum() >= len(lat) - result.stats["send_failures"]
    lat = lat[np.isfinite(lat)]
    assert float(np.median(lat)) < 0.005            # generous: a shared 2-core machine
    assert seen["wrapper_s"] > 10 * float(np.median(lat))
    # and the loop kept its rate (no gap of more than a few steps), but for the time the machine
    # kept the loop's thread from a CPU (runnable, not running: the kernel's count, not a guess;
    # a loop held by the pending requests, blocked or waiting for the GIL, is not runnable then)
    t_loop = cols["t_loop_s"][trk]
    k = grid_index(t_loop, pr.cfg.step_s)
    for i in np.flatnonzero(np.diff(t_loop) >= 0.1):
        gap_s = float(t_loop[i + 1] - t_loop[i])
        assert gap_s - _machine_wait_s(waits, int(k[i]), int(k[i + 1])) < 0.1, (gap_s, t_loop[i])
