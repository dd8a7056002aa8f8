"""``companion replay FLIGHT --into-plant``: the recorded setpoints, open loop, into a fresh plant.

No equation of the paper: this measures the plant against a recorded vehicle. The recorded
SET_ATTITUDE_TARGET stream (its times on the grid clock of :mod:`companion.replay.recording`,
type_mask, quaternion, thrust, body rates) and the recorded state at the first setpoint (the
newest LOCAL_POSITION_NED and ATTITUDE_QUATERNION the service had then) go to the plant's
open-loop lockstep driver, ``python -m hil openloop`` (``hil/openloop.py``), as a separate process
through its JSON files (``companion/`` never imports ``hil/``). Its response, sampled at 50 Hz on
the same clock, is compared with the recorded telemetry (the plant's *estimate*, what the
telemetry carries, against the recorded telemetry):

- attitude error: the angle between the plant's and the recorded attitude at each sample (the
  recorded sample at or before it), RMS and 95th percentile;
- velocity and position divergence over short windows re-anchored to the recording: the stream
  is cut into consecutive windows of ``W`` s (``--window``, 1 s). In each, both motions start
  from the recording: ``dv = [v_plant(b) - v_plant(a)] - [v_rec(b) - v_rec(a)]`` and
  ``dp = [p_plant(b) - p_plant(a) - v_plant(a) W] - [p_rec(b) - p_rec(a) - v_rec(a) W]`` for the
  window ``[a, b]``, i.e. what the plant's response to that window's setpoints adds to the
  difference, with the position and velocity offsets gathered before the window removed.
  Open loop, the plant's position drifts from the recording without bound; these windows do not.
  The attitude is not re-anchored (it has its own figure above), and the drag's dependence on the
  velocity is the plant's own velocity's.
"""
from __future__ import annotations

import json
import math
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from companion.replay.compare import _rms, quat_angle
from companion.replay.recording import FlightError

ROOT = Path(__file__).resolve().parent.parent.parent


def _latest(stream, tau: float):
    best = None
    for t in stream:
        if t.at > tau:
            break
        best = t
    return best


def flown_span(tl) -> tuple[float, float]:
    """The part of the recording in which the vehicle flew the setpoints: from the start of the
    transition (the service had seen OFFBOARD) to the first of END_HOLD (HOLD is asked for at
    once), FAILSAFE_LEVEL or STOPPED; before it the autopilot held the vehicle itself."""
    start = next((t for t, e in tl.events if e.get("event") == "phase" and e.get("phase") == "TRANSITION"), None)
    if start is None:
        return math.inf, math.inf
    end = next((t for t, e in tl.events if t > start and e.get("event") == "phase"
                and e.get("phase") in ("END_HOLD", "FAILSAFE_LEVEL", "STOPPED")), math.inf)
    return start, end


def stream_json(rec, tl) -> dict:
    """The openloop driver's input: the recorded setpoints the vehicle flew (:func:`flown_span`)
    and the recorded state at the first of them."""
    a, b = flown_span(tl)
    sent = [t for t in tl.sent if a <= t.tau <= b]
    if len(sent) < 2:
        raise FlightError(f"{rec.tlog_path}: no setpoints recorded while the vehicle flew them "
                          "(no TRANSITION phase in events.jsonl)")
    t0 = sent[0].tau
    pos = _latest(tl.streams.get("LOCAL_POSITION_NED", []), t0)
    att = _latest(tl.streams.get("ATTITUDE_QUATERNION", []), t0)
    if pos is None or att is None:
        raise ValueError(f"{rec.tlog_path}: no position or attitude before the first setpoint")
    pf, af = pos.msg.fields, att.msg.fields
    d = {"t_s": [t.tau for t in sent],
         "type_mask": [int(t.msg.fields["type_mask"]) for t in sent],
         "q": [list(map(float, t.msg.fields["q"])) for t in sent],
         "thrust": [float(t.msg.fields["thrust"]) for t in sent],
         "body_rates": [[float(t.msg.fields[k]) for k in ("body_roll_rate", "body_pitch_rate", "body_yaw_rate")]
                        for t in sent],
         "initial": {"p_ned_m": [float(pf[k]) for k in ("x", "y", "z")],
                     "v_ned_m_s": [float(pf[k]) for k in ("vx", "vy", "vz")],
                     "q": [float(af[k]) for k in ("q1", "q2", "q3", "q4")],
                     "omega_rad_s": [float(af[k]) for k in ("rollspeed", "pitchspeed", "yawspeed")]}}
    return d


def default_scenario(rec) -> str:
    """The flight's own plant scenario; for a flight on another vehicle, PX4 SIH's (if shipped)."""
    meta = rec.meta
    if meta.get("simulated") and meta.get("scenario"):
        s = str(meta["scenario"])
        for base in (Path.cwd(), ROOT):
            if (base / s).is_file():
                return str((base / s).resolve())
        return s
    return "px4-sih" if (ROOT / "configs" / "scenarios" / "px4-sih.yaml").exists() else "default"


def run_plant(stream: dict, scenario: str, work: Path) -> dict:
    """``python -m hil openloop`` on ``stream``; returns its response (RuntimeError on failure)."""
    if not (ROOT / "hil" / "openloop.py").exists():
        raise RuntimeError("--into-plant needs the plant's open-loop driver (hil/openloop.py, "
                           "python -m hil openloop), which this checkout does not have")
    src = work / "stream.json"
    out = work / "plant_response.json"
    src.write_text(json.dumps(stream), encoding="utf-8")
    cmd = [sys.executable, "-m", "hil", "openloop", str(src), "--scenario", scenario, "--out", str(out)]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    if proc.returncode != 0:
        last = (proc.stderr.strip().splitlines() or [f"exit status {proc.returncode}"])[-1]
        raise PlantFailed(proc.returncode, last)
    return json.loads(out.read_text(encoding="utf-8"))


class PlantFailed(RuntimeError):
    def __init__(self, code: int, line: str):
        super().__init__(line)
        self.code = code


def _percentile(a, q):
    a = np.asarray(a, float)
    a = a[np.isfinite(a)]
    return float(np.percentile(a, q)) if a.size else None


def measure(tl, resp: dict, window_s: float) -> dict:
    """Compare the plant's response with the recorded telemetry (see the module docstring)."""
    t = np.asarray(resp["t_s"], float)
    est_p, est_v, est_q = (np.asarray(resp[k], float) for k in ("est_p", "est_v", "est_q"))
    t_end = min(tl.sent[-1].tau, flown_span(tl)[1])
    keep = t <= t_end + 1e-9
    t, est_p, est_v, est_q = t[keep], est_p[keep], est_v[keep], est_q[keep]
    pos = tl.streams.get("LOCAL_POSITION_NED", [])
    att = tl.streams.get("ATTITUDE_QUATERNION", [])
    pt = np.array([x.tau for x in pos])
    pp = np.array([[x.msg.fields[k] for k in ("x", "y", "z")] for x in pos], float)
    pv = np.array([[x.msg.fields[k] for k in ("vx", "vy", "vz")] for x in pos], float)
    rec_p = np.column_stack([np.interp(t, pt, pp[:, i]) for i in range(3)])
    rec_v = np.column_stack([np.interp(t, pt, pv[:, i]) for i in range(3)])
    at = np.array([x.tau for x in att])
    aq = np.array([[x.msg.fields[k] for k in ("q1", "q2", "q3", "q4")] for x in att], float)
    idx = np.clip(np.searchsorted(at, t, side="right") - 1, 0, len(at) - 1)
    ang = quat_angle(est_q, aq[idx])
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.02
    per = max(1, int(round(window_s / dt)))
    dps, dvs = [], []
    for a in range(0, len(t) - per, per):
        b = a + per
        w = t[b] - t[a]
        dv = (est_v[b] - est_v[a]) - (rec_v[b] - rec_v[a])
        dp = (est_p[b] - est_p[a] - est_v[a] * w) - (rec_p[b] - rec_p[a] - rec_v[a] * w)
        dps.append(float(np.linalg.norm(dp)))
        dvs.append(float(np.linalg.norm(dv)))
    return {"duration_s": float(t[-1] - t[0]) if len(t) else 0.0, "samples": int(len(t)),
            "attitude_error_rms_rad": _rms(ang), "attitude_error_p95_rad": _percentile(ang, 95),
            "attitude_error_max_rad": float(np.max(ang)) if len(ang) else None,
            "window_s": window_s, "windows": len(dps),
            "position_divergence_rms_m": _rms(dps), "position_divergence_p95_m": _percentile(dps, 95),
            "position_divergence_max_m": max(dps) if dps else None,
            "velocity_divergence_rms_m_s": _rms(dvs), "velocity_divergence_p95_m_s": _percentile(dvs, 95),
            "velocity_divergence_max_m_s": max(dvs) if dvs else None,
            "open_loop_position_error_end_m": float(np.linalg.norm(est_p[-1] - rec_p[-1])) if len(t) else None,
            "_series": (t, ang, est_p, rec_p)}


def _plot(series, out: Path, title: str) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t, ang, est_p, rec_p = series
    fig, axes = plt.subplots(4, 1, figsize=(10, 8), sharex=True)
    for i, c in enumerate("xyz"):
        axes[i].plot(t, rec_p[:, i], color="0.6", lw=1.6, label="recorded")
        axes[i].plot(t, est_p[:, i], color="C0", lw=0.8, label="plant, open loop")
        axes[i].set_ylabel(f"p_{c} (m)")
    axes[0].legend(loc="upper right")
    axes[3].plot(t, np.degrees(ang), lw=0.8)
    axes[3].set_ylabel("attitude error (deg)")
    axes[3].set_xlabel("control-loop clock (s)")
    fig.suptitle(title)
    fig.tight_layout()
    path = out / "into_plant.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def run(args) -> int:
    from companion.replay.recording import load_flight, timeline

    rec = load_flight(args.flight)
    tl = timeline(rec)
    scenario = args.scenario or default_scenario(rec)
    stream = stream_json(rec, tl)
    try:
        with tempfile.TemporaryDirectory(prefix="companion-replay-") as tmp:
            work = Path(args.out) if args.out else Path(tmp)
            work.mkdir(parents=True, exist_ok=True)
            resp = run_plant(stream, scenario, work)
    except PlantFailed as exc:
        print(f"companion replay --into-plant: the plant failed: {exc}", file=sys.stderr)
        return 2 if exc.code == 2 else 1
    except RuntimeError as exc:
        print(f"companion replay: {exc}", file=sys.stderr)
        return 1
    m = measure(tl, resp, args.window)
    series = m.pop("_series")
    result = {"log": str(rec.dir), "scenario": resp.get("scenario", scenario),
              "seed": resp.get("seed"), "setpoints_fed": resp.get("setpoints_fed"), **m}
    deg = math.degrees
    lines = [f"into the plant: {rec.dir}",
             f"scenario {result['scenario']} (seed {result['seed']}), {result['setpoints_fed']} "
             f"recorded setpoints fed open loop over {m['duration_s']:.2f} s",
             f"attitude error: RMS {deg(m['attitude_error_rms_rad']):.2f} deg, p95 "
             f"{deg(m['attitude_error_p95_rad']):.2f} deg, max {deg(m['attitude_error_max_rad']):.2f} deg",
             f"over {m['windows']} windows of {args.window:g} s re-anchored to the recording:",
             f"  velocity divergence RMS {m['velocity_divergence_rms_m_s']:.3f} m/s, p95 "
             f"{m['velocity_divergence_p95_m_s']:.3f} m/s, max {m['velocity_divergence_max_m_s']:.3f} m/s",
             f"  position divergence RMS {m['position_divergence_rms_m']:.3f} m, p95 "
             f"{m['position_divergence_p95_m']:.3f} m, max {m['position_divergence_max_m']:.3f} m",
             f"open-loop position error at the end (not re-anchored): "
             f"{m['open_loop_position_error_end_m']:.2f} m"] if m["windows"] else [
             f"into the plant: {rec.dir}: the stream is shorter than one {args.window:g} s window"]
    if args.out:
        out = Path(args.out)
        (out / "into_plant.json").write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
        title = f"{rec.dir.name} into {result['scenario']}"
        lines.append(f"figure: {_plot(series, out, title)}")
    print("\n".join(lines), file=sys.stderr if args.json else sys.stdout, flush=True)
    if args.json:
        print(json.dumps(result), flush=True)
    return 0
