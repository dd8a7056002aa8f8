"""``companion bench fly``: the flight service measured on the bundled plant.

1. Tracking: the companion's total IAE (eq. 22) on ``spiral`` against the plant's own PX4-like
   position controller given the trajectory's position, velocity and acceleration
   (``--setpoints position``), along the same trajectory and transition; the ratio is reported
   (below 1: the companion tracks better). ``--repeat N`` flies each N times (median).
2. Latency: during the companion's flight, blocking MAVSDK requests (parameter reads no
   autopilot answers) fill an executor like asyncio's default one; the service's own sends are
   timed from the moment the step made the setpoint until the send returned, with and without the
   load, and the same send queued on the loaded executor (as ``mavsdk.asyncio`` would queue it) is
   timed for contrast.
3. The loop: steps, missed steps, lateness.
4. Timing (:func:`timing_flights`): ``companion fly`` itself, a process of its own, flies the
   spiral at 100 Hz and at 250 Hz (``--rate-hz``), in each loop mode (``--sync telemetry``, the
   default, then ``timer``); its summary (``loop``, ``process``) gives the loop's schedule jitter
   (``|(t_k - t_(k-1)) - (s_k - s_(k-1))|``, ``s`` the tick's trigger: its deadline on the timer,
   the driving message's arrival when locked to the telemetry: what the loop adds), the period
   spread (``|t_k - t_(k-1) - step|``, which in the telemetry mode is the stream's own), wake
   lateness, the components of a tick's delay (a timer's wake, a message's hop to the loop and
   on to the tick) and the garbage collector's pauses,
   the telemetry-to-setpoint latency per message (from its arrival stamp, taken on MAVSDK's
   callback thread on the service's clock, to the send of the first setpoint computed from it
   returning; p50 / p99 / max), how much of that is the tick itself (wake to send), its CPU share
   (all its threads, CPU time over wall time) and its peak resident memory. The service records
   these as plain floats into fixed histograms (:class:`companion.service.model.Histogram`), one
   add per tick and per message: nothing that changes what is flown.
5. The MAVSDK calls on the loop's path: during the companion's loaded flight, every call on the
   link's MAVSDK objects (and every ``MavlinkMessage`` built) made inside a control tick is
   counted and timed (:func:`watch_mavsdk_calls`).

Real time (MAVSDK's timeouts are wall-clock): each spiral flight takes about a minute.
"""
from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import platform
import statistics
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

import numpy as np

from companion import report


def _machine() -> dict:
    cpu = platform.processor() or ""
    try:
        info = {}
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if ":" in line:
                k, v = line.split(":", 1)
                info.setdefault(k.strip().lower(), v.strip())
        # x86: "model name"; a Raspberry Pi: "Model" (the board) or "Hardware"
        cpu = info.get("model name") or info.get("model") or info.get("hardware") or cpu
    except OSError:
        pass
    import os
    return {"cpu": cpu, "cores": os.cpu_count(), "python": sys.version.split()[0],
            "machine": platform.machine()}


def _fly_args(trajectory: str, setpoints: str, duration, log_dir: str) -> argparse.Namespace:
    return argparse.Namespace(trajectory=trajectory, connect=None, config=None, controller=None,
                              vehicle=None, log_dir=log_dir, duration=duration, inner_loop=None,
                              rate_hz=None, scenario=None, setpoints=setpoints, json=True,
                              command="fly")


def _latency_stats(flight_dir: str, t_window=None) -> dict:
    cols = report.read_csv(Path(flight_dir) / "flight.csv")
    trk = cols["phase"] == 4
    lat = cols["send_latency_s"][trk]
    t = cols["t_s"][trk]
    ok = np.isfinite(lat)
    lat, t = lat[ok], t[ok]
    out = {}
    for name, sel in (("all", np.ones(len(lat), bool)),
                      ("loaded", (t >= t_window[0]) & (t <= t_window[1]) if t_window else None)):
        if sel is None or not sel.any():
            continue
        x = lat[sel] * 1e3
        out[name] = {"n": int(x.size), "median_ms": float(np.median(x)),
                     "p90_ms": float(np.percentile(x, 90)), "p99_ms": float(np.percentile(x, 99)),
                     "max_ms": float(x.max())}
    late = cols["late_s"][trk] * 1e3
    out["late_ms"] = {"median": float(np.median(late)), "p99": float(np.percentile(late, 99)),
                      "max": float(late.max())}
    return out


RATES_HZ = (100.0, 250.0)


SYNCS = ("telemetry", "timer")


def timing_flight(rate_hz: float, root: str, duration_s: float | None = None,
                  timeout_s: float = 600.0, sync: str = "telemetry") -> dict:
    """``companion fly --trajectory spiral --rate-hz R --sync S --json`` as its own process (the
    bundled plant): its loop timing, telemetry-to-setpoint latency, CPU share and peak memory."""
    log_dir = Path(root) / f"timing-{sync}-{rate_hz:g}hz"
    cmd = [sys.executable, "-m", "companion", "fly", "--trajectory", "spiral", "--rate-hz",
           f"{rate_hz:g}", "--sync", sync, "--json", "--log-dir", str(log_dir)]
    if duration_s:
        cmd += ["--duration", f"{duration_s:g}"]
    repo = Path(__file__).resolve().parents[2]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, cwd=repo)
    lines = proc.stdout.strip().splitlines()
    try:
        s = json.loads(lines[-1])
    except (IndexError, json.JSONDecodeError):
        return {"rate_hz": rate_hz, "sync": sync, "exit_code": proc.returncode,
                "error": f"no summary: {proc.stderr.strip()[-300:]}"}
    return timing_from_summary(rate_hz, sync, s)


def timing_from_summary(rate_hz: float, sync: str, s: dict) -> dict:
    """A timing flight's figures from ``companion fly --json``'s summary ``s``."""
    loop = s.get("loop") or {}
    return {"rate_hz": rate_hz, "sync": sync, "exit_code": s["exit_code"], "reason": s["reason"],
            "completed": s["completed"], "log_dir": s["log_dir"], "steps": loop.get("steps"),
            "missed_steps": loop.get("missed_steps"),
            "period_jitter_ms": loop.get("period_jitter_ms"),
            "schedule_jitter_ms": loop.get("schedule_jitter_ms"), "late_ms": loop.get("late_ms"),
            "driven_ticks": loop.get("driven_ticks"), "fallback_ticks": loop.get("fallback_ticks"),
            "components_ms": loop.get("components_ms"), "gc": loop.get("gc"),
            "telemetry_to_setpoint_ms": loop.get("telemetry_to_setpoint_ms"),
            "process": s.get("process")}


def timing_flights(root: str, duration_s: float | None = None, say=lambda t: None) -> list[dict]:
    """Both loop modes at each rate (the default, telemetry, first)."""
    out = []
    for sync in SYNCS:
        for rate in RATES_HZ:
            say(f"timing flight at {rate:g} Hz, loop.sync {sync} (companion fly, its own process)")
            out.append(timing_flight(rate, root, duration_s, sync=sync))
    return out


def watch_mavsdk_calls(svc, link) -> tuple[dict, "asyncio.Task"]:
    """Count and time, per name, every call on the link's MAVSDK objects (MavlinkDirect, Action,
    Param) and every ``MavlinkMessage`` built while the service is inside a control tick
    (``_step``). Returns the table (filled as the flight goes) and the task that installs the
    watch once the link is connected. Only for ``bench fly``: it adds a wrapper call per call."""
    from companion.service import mavsdk_adapter as ad
    from companion.service.clock import perf_s

    calls: dict = {}
    inside = [None]                 # the loop thread's id while it runs a tick

    def note(name, dt):
        c = calls.setdefault(name, {"n": 0, "total_ms": 0.0, "max_ms": 0.0})
        c["n"] += 1
        c["total_ms"] += 1e3 * dt
        c["max_ms"] = max(c["max_ms"], 1e3 * dt)

    def timed(name, fn):
        def call(*a, **k):
            if inside[0] != threading.get_ident():
                return fn(*a, **k)
            t0 = perf_s()
            try:
                return fn(*a, **k)
            finally:
                note(name, perf_s() - t0)
        return call

    class Watched:
        def __init__(self, name, target):
            self._name, self._target = name, target

        def __getattr__(self, attr):
            v = getattr(self._target, attr)
            return timed(f"{self._name}.{attr}", v) if callable(v) else v

    step = svc._step

    def tick(now_s, late_s):
        inside[0] = threading.get_ident()
        try:
            step(now_s, late_s)
        finally:
            inside[0] = None

    svc._step = tick
    real_message = ad.MavlinkMessage

    async def install():
        try:
            while link._direct is None:
                await asyncio.sleep(0.01)
            for attr, name in (("_direct", "MavlinkDirect"), ("_action", "Action"), ("_param", "Param")):
                setattr(link, attr, Watched(name, getattr(link, attr)))
            ad.MavlinkMessage = timed("MavlinkMessage", real_message)
            await asyncio.Event().wait()             # until the flight ends (cancelled)
        finally:
            ad.MavlinkMessage = real_message

    return calls, install


def run(args) -> int:
    """Entry point for ``companion bench fly``; returns the exit status."""
    from companion.service import cli_fly

    repeat = max(1, int(getattr(args, "repeat", 1) or 1))
    duration = getattr(args, "duration", None)
    as_json = bool(getattr(args, "json", False))
    root = tempfile.mkdtemp(prefix="companion-bench-fly-")

    def say(text):
        print(f"bench fly: {text}", file=sys.stderr, flush=True)

    load_info: dict = {}

    mavsdk_calls: dict = {}

    async def load(svc, link):
        calls, install = watch_mavsdk_calls(svc, link)
        mavsdk_calls["calls"] = calls
        watch = asyncio.create_task(install())
        try:
            await _load(svc, link)
            await asyncio.Event().wait()
        finally:
            watch.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await watch

    async def _load(svc, link):
        # once tracking runs for 5 s: fill the stand-in default executor with slow requests
        while svc.phase.name != "TRACKING" or svc._traj_time() < 5.0:
            await asyncio.sleep(0.05)
        busy = link.start_slow_requests(busy_requests)
        load_info["t_start_s"] = svc._traj_time()
        await asyncio.sleep(0.2)
        load_info["pending"] = busy.workers + busy.pending - busy.done
        load_info["wrapper_send_s"] = await link.send_attitude_target_via(
            busy, svc._level_setpoint().fields(0))
        load_info["t_end_s"] = svc._traj_time()

    import os
    busy_requests = min(32, (os.cpu_count() or 1) + 4) + 2
    results = {"attitude": [], "position": []}
    latency = None
    failed = None
    for i in range(repeat):
        for mode in ("attitude", "position"):
            say(f"flight {i + 1}/{repeat}: {'companion controller' if mode == 'attitude' else 'autopilot position controller'}")
            pr = cli_fly.prepare(_fly_args("spiral", mode, duration, root))
            hook = load if (mode == "attitude" and i == 0) else None
            s = cli_fly.fly_prepared(pr, hook=hook, say=lambda t: None)
            if hook is not None and s["exit_code"] == 0:
                window = (load_info.get("t_start_s", 0.0), load_info.get("t_end_s", 1e9))
                latency = _latency_stats(s["log_dir"], window)
            if s["exit_code"] != 0 or s["iae"]["total"] is None:
                failed = f"{mode} flight: exit {s['exit_code']} ({s['reason']}); log {s['log_dir']}"
                say(f"flight failed: {failed}")
                break
            results[mode].append(s)
        if failed:
            break
    # the timing flights fly whatever became of the others (a loaded machine fails a flight now
    # and then: its timing figures are still the loop's)
    timing = timing_flights(root, duration, say)
    comp = statistics.median(r["iae"]["total"] for r in results["attitude"]) if results["attitude"] else None
    base = statistics.median(r["iae"]["total"] for r in results["position"]) if results["position"] else None
    first = (results["attitude"] or [{}])[0]
    out = {
        "trajectory": "spiral", "controller": first.get("controller"),
        "tracking_failed": failed,
        "companion_iae_total": comp, "autopilot_position_iae_total": base,
        "ratio_companion_over_autopilot": comp / base if comp is not None and base else None,
        "companion_iae": first.get("iae"),
        "autopilot_iae": (results["position"] or [{}])[0].get("iae"),
        "repeat": repeat, "duration_s": first.get("trajectory_duration_s"),
        "latency": latency,
        "load": {"slow_requests": busy_requests, "pending_when_measured": load_info.get("pending"),
                 "wrapper_send_ms": 1e3 * load_info["wrapper_send_s"]
                 if "wrapper_send_s" in load_info else None},
        "loop": first.get("loop"), "timing": timing,
        "mavsdk_calls_in_tick": mavsdk_calls.get("calls"),
        "machine": _machine(), "load_average": _loadavg(), "log_root": root,
    }
    if as_json:
        print(json.dumps(out, allow_nan=False))
    else:
        if failed:
            print(f"tracking comparison: not flown to the end ({failed})")
        else:
            print(f"spiral, total IAE (eq. 22): companion {comp:.3f} m s, autopilot's position "
                  f"controller {base:.3f} m s, ratio {out['ratio_companion_over_autopilot']:.3f}")
        if latency:
            a, l = latency.get("all"), latency.get("loaded")
            print(f"setpoint send latency: median {a['median_ms']:.3f} ms, p99 {a['p99_ms']:.3f} ms, "
                  f"max {a['max_ms']:.3f} ms")
            if l:
                print(f"  with {busy_requests} slow requests pending: median {l['median_ms']:.3f} ms, "
                      f"p99 {l['p99_ms']:.3f} ms, max {l['max_ms']:.3f} ms")
            if out["load"]["wrapper_send_ms"] is not None:
                print(f"  the same send through the loaded executor (mavsdk.asyncio style): "
                      f"{out['load']['wrapper_send_ms']:.1f} ms")
        lp = out["loop"]
        if lp:
            print(f"loop: {lp['steps']} steps, {lp['missed_steps']} missed, late max "
                  f"{lp['late_max_ms']:.2f} ms")
        for name, c in sorted((out["mavsdk_calls_in_tick"] or {}).items()):
            print(f"  MAVSDK call in the tick: {name}: {c['n']} calls, mean "
                  f"{c['total_ms'] / max(c['n'], 1) * 1e3:.1f} us, max {c['max_ms']:.3f} ms")
        print(format_timing(timing))
        print(f"machine: {out['machine']['cpu']} ({out['machine']['cores']} cores), load average "
              f"{out['load_average']}, logs {root}")
    return 1 if failed else 0


def _loadavg():
    try:
        return [float(x) for x in Path("/proc/loadavg").read_text().split()[:3]]
    except (OSError, ValueError):
        return None


def format_timing(timing: list[dict]) -> str:
    def f(d, key):
        v = (d or {}).get(key)
        return "null" if v is None else f"{v:.3f}"

    lines = []
    for t in timing:
        sync = t.get("sync", "timer")
        if "error" in t:
            lines.append(f"{t['rate_hz']:g} Hz, {sync}: {t['error']}")
            continue
        j, lat, pr = t["period_jitter_ms"], (t["telemetry_to_setpoint_ms"] or {}), t["process"] or {}
        sj = t.get("schedule_jitter_ms")
        lines.append(f"{t['rate_hz']:g} Hz, loop.sync {sync} (exit {t['exit_code']}, {t['steps']} "
                     f"ticks, {t['missed_steps']} missed, {t.get('driven_ticks')} driven, "
                     f"{t.get('fallback_ticks')} on the fallback): schedule jitter p50 "
                     f"{f(sj, 'p50')} / p99 {f(sj, 'p99')} ms; period spread p50 {f(j, 'p50')} / "
                     f"p99 {f(j, 'p99')} / max {f(j, 'max')} ms; late p99 {f(t['late_ms'], 'p99')} ms")
        for name in ("position", "attitude", "all"):
            a = lat.get(name)
            lines.append(f"  {name} telemetry to setpoint ({(a or {}).get('n')} messages): p50 "
                         f"{f(a, 'p50')} / p99 {f(a, 'p99')} / max {f(a, 'max')} ms")
        comp = t.get("components_ms") or {}
        lines.append("  of it: " + ", ".join(f"{k.replace('_', ' ')} p50 {f(v, 'p50')} / p99 "
                                             f"{f(v, 'p99')} ms" for k, v in comp.items()
                                             if (v or {}).get("n")) +
                     f"; the tick (wake to send) p99 {f(lat.get('tick_to_send'), 'p99')} ms")
        gc = (t.get("gc") or {}).get("pauses_ms") or {}
        lines.append(f"  GC: {gc.get('n')} pauses, max {f(gc, 'max')} ms")
        lines.append(f"  companion fly: CPU {100 * (pr.get('cpu_share') or 0):.1f} % of a core, "
                     f"peak RSS {pr.get('rss_peak_mb')} MB")
    return "\n".join(lines)
