"""``companion fidelity REFERENCE_DIR``: the plant held to recorded PX4 SITL flights (issue 14).

Not an equation of the paper. Each reference flight (``../shared/reference/px4-sih/``: PX4's own
ULogs, read with pyulog) gets its counterpart on the plant, side by side:

- ``steps``: the recorded attitude / thrust setpoint stream of ``steps.ulg`` (PX4's
  ``vehicle_attitude_setpoint`` in OFFBOARD), replayed open loop in lockstep into a fresh plant
  started at the recorded ground truth (``python -m hil openloop``, :mod:`hil.openloop`); per step
  the 10-90 % rise time and the overshoot of the attitude about the stepped axis, and the vertical
  acceleration 0.2-0.6 s after each thrust step, measured the same way on SIH's ground truth and on
  the plant's truth;
- ``estimator``: the estimate against the truth per axis (std, correlation time to 1/e, share of
  the variance above 1 Hz), from ``spiral-attitude.ulg`` (EKF2 against SIH) and from the plant's
  replays (its estimate against its truth);
- ``native``: PX4's own position control on the spiral: the recorded ``trajectory_setpoint``
  stream of ``spiral-px4-native.ulg`` (position, velocity, acceleration) replayed into the plant's
  position controller; IAE per axis of estimate minus setpoint over the spiral, both sides;
- ``spiral``: the companion's spiral flown closed loop on the plant (``python -m hil lockstep
  --trajectory spiral --scenario S``: the companion's control step against the plant on the
  plant's clock, so the machine's load cannot change the figures), the plant's clock at the
  recording's ratio of PX4's clock to the companion's (:func:`clock_ratio`: PX4 SITL ran 3 % slow
  in the recorded spiral): IAE per axis, the tracking error's share above 1 Hz,
  commanded-against-measured attitude percentiles, against the recorded ``spiral-attitude``
  figures. Flown with the gains the recording flew, not the shipped ones, where the reference
  shows them (:func:`spiral_gains`: ``--spiral-gains``, else the flight log's own ``gains.yaml``,
  which ``companion fly`` writes, else :data:`SPIRAL_GAINS` beside it); failing all three, the
  configured controller, and the result says so (``gains_flown``, ``gains_source``).

Medians over ``--seeds`` runs (the plant's seed is the run's index). The plant runs as
subprocesses: nothing here imports ``hil``. ``--json``: the last line of stdout is the whole
result; ``--out DIR``: the result as ``fidelity.json`` and one figure per part.

Thresholds (issue 14, "Done when"): rise time per attitude axis and vertical acceleration per
thrust step within 20 % (of the recording's median); overshoot within 5 percentage points (the
recorded overshoots are all within +-11 %, so 20 % of them means nothing); spiral total IAE within
20 % of the recording, horizontal within 20 %, vertical within 30 %; estimate-minus-truth std
within 30 %, correlation time within 50 %, the tracking error's share above 1 Hz at most 3 % per
axis; PX4's own position control total IAE within 25 %.
"""
from __future__ import annotations

import argparse
import io
import json
import lzma
import math
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from companion import fidelity_stats as fs

NAV_OFFBOARD = 14
AXES = ("x", "y", "z")
PARTS = ("steps", "estimator", "native", "spiral")


class FidelityError(Exception):
    """A reference folder or file that cannot be used (exit status 2, one line)."""


# ============================================================================ reading the reference
def read_ulog(path: Path, topics: list[str]) -> dict:
    """``{topic: {field: array}}`` with ``t`` (s since the log's start) for each topic found."""
    try:
        from pyulog import ULog
    except ImportError as e:                                         # pragma: no cover
        raise FidelityError(f"reading ULogs needs pyulog ({e})") from None
    path = Path(path)
    if not path.exists() and Path(str(path) + ".xz").exists():
        path = Path(str(path) + ".xz")
    sliced = path.with_suffix(".topics.npz") if path.suffix == ".ulg" else None
    if not path.exists() and sliced is not None and sliced.exists():
        return _read_slice(sliced, topics)
    if not path.exists():
        raise FidelityError(f"{path}: no such file")
    try:
        if path.suffix == ".xz":
            with lzma.open(path) as f:
                ulog = ULog(io.BytesIO(f.read()), topics)
        else:
            ulog = ULog(str(path), topics)
    except Exception as e:                                           # pyulog raises plain exceptions
        raise FidelityError(f"{path}: not a readable ULog ({type(e).__name__}: {e})") from None
    out: dict = {}
    for d in ulog.data_list:
        if d.multi_id != 0:
            continue
        data = {k: np.asarray(v) for k, v in d.data.items()}
        data["t"] = (data["timestamp"].astype(np.int64) - int(ulog.start_timestamp)) / 1e6
        out[d.name] = data
    missing = [t for t in topics if t not in out]
    if missing:
        raise FidelityError(f"{path}: the log has no {', '.join(missing)}")
    return out


# Topics (and fields) each part reads: what a committed slice of the reference keeps.
SLICE_TOPICS = {
    "steps.ulg": {"vehicle_attitude_setpoint": ("q_d[0]", "q_d[1]", "q_d[2]", "q_d[3]", "thrust_body[2]"),
                  "vehicle_attitude_groundtruth": ("q[0]", "q[1]", "q[2]", "q[3]"),
                  "vehicle_local_position_groundtruth": ("x", "y", "z", "vx", "vy", "vz"),
                  "vehicle_status": ("nav_state",)},
    "spiral-attitude.ulg": {"vehicle_local_position": ("x", "y", "z"),
                            "vehicle_local_position_groundtruth": ("x", "y", "z"),
                            "vehicle_status": ("nav_state",)},
    "spiral-px4-native.ulg": {"trajectory_setpoint": tuple(f"{n}[{i}]" for n in ("position", "velocity", "acceleration")
                                                           for i in range(3)) + ("yaw",),
                              "vehicle_local_position": ("x", "y", "z"),
                              "vehicle_local_position_groundtruth": ("x", "y", "z", "vx", "vy", "vz"),
                              "vehicle_attitude_groundtruth": ("q[0]", "q[1]", "q[2]", "q[3]"),
                              "vehicle_status": ("nav_state",)},
}


CLOCK_FILE = "spiral-attitude.clock.json"


def clock_ratio(ref_dir: Path) -> dict:
    """PX4's clock against the companion's in the recorded spiral (PX4 seconds per companion second).

    Each tracking row of the companion's ``flight.csv`` holds the last LOCAL_POSITION_NED it had,
    PX4's ``vehicle_local_position`` sample to the float32 bit; the row's ``t_loop_s`` is the
    companion's clock and the matched sample's timestamp PX4's, and the slope of the one against the
    other (least squares) is the ratio. A PX4 SITL that cannot keep up with real time runs below 1
    (the reference's spiral: 0.968). Read from ``spiral-attitude.clock.json`` (the slice) when the
    flight log is not there; 1.0 if neither is."""
    ref_dir = Path(ref_dir)
    csv_path = ref_dir / "spiral-attitude.flight" / "flight.csv"
    if not csv_path.exists():
        f = ref_dir / CLOCK_FILE
        if f.exists():
            try:
                return json.loads(f.read_text())
            except ValueError as e:
                raise FidelityError(f"{f}: not JSON ({e})") from None
        return {"px4_s_per_companion_s": 1.0, "samples": 0, "from": "not measured (no flight log)"}
    import csv
    lp = read_ulog(ref_dir / "spiral-attitude.ulg", ["vehicle_local_position"])["vehicle_local_position"]
    at = {(float(x), float(y), float(z)): float(t) for x, y, z, t in
          zip(lp["x"].astype(np.float32), lp["y"].astype(np.float32), lp["z"].astype(np.float32), lp["t"])}
    tc, tp = [], []
    with open(csv_path, newline="") as fh:
        for r in csv.DictReader(fh):
            if not _is_tracking(r):
                continue
            key = tuple(float(np.float32(float(r[k]))) for k in ("p_x_m", "p_y_m", "p_z_m"))
            if key in at:
                tc.append(float(r["t_loop_s"]))
                tp.append(at[key])
    if len(tc) < 100:
        raise FidelityError(f"{csv_path}: {len(tc)} tracking rows match the ULog's estimate (need 100)")
    slope = float(np.polyfit(np.array(tc), np.array(tp), 1)[0])
    return {"px4_s_per_companion_s": round(slope, 5), "samples": len(tc),
            "from": "spiral-attitude.flight/flight.csv t_loop_s against spiral-attitude.ulg vehicle_local_position"}


def write_slice(ref_dir: Path, out_dir: Path) -> list[Path]:
    """Keep only what the parts read of each ULog (``<name>.topics.npz``, float32 values, times
    in float64) and the JSON figures: a reference small enough to commit for the tests."""
    import shutil
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for name, topics in SLICE_TOPICS.items():
        log = read_ulog(Path(ref_dir) / name, list(topics))
        arrays = {}
        for topic, fields in topics.items():
            arrays[f"{topic}/t"] = log[topic]["t"].astype(np.float64)
            for f in fields:
                arrays[f"{topic}/{f}"] = log[topic][f].astype(np.float32)
        dst = out_dir / name.replace(".ulg", ".topics.npz")
        np.savez_compressed(dst, **arrays)
        written.append(dst)
    for name in ("reference.json", "spiral-attitude.json", "spiral-px4-native.json", "steps.json",
                 SPIRAL_GAINS):
        if (Path(ref_dir) / name).exists():
            shutil.copy(Path(ref_dir) / name, out_dir / name)
            written.append(out_dir / name)
    if (Path(ref_dir) / "spiral-attitude.flight" / "flight.csv").exists():
        (out_dir / CLOCK_FILE).write_text(json.dumps(clock_ratio(ref_dir), indent=1) + "\n")
        written.append(out_dir / CLOCK_FILE)
    return written


def _read_slice(path: Path, topics: list[str]) -> dict:
    try:
        z = np.load(path)
    except (OSError, ValueError) as e:
        raise FidelityError(f"{path}: not a readable slice ({e})") from None
    out: dict = {}
    for key in z.files:
        topic, field = key.split("/", 1)
        out.setdefault(topic, {})[field] = z[key]
    missing = [t for t in topics if t not in out]
    if missing:
        raise FidelityError(f"{path}: the slice has no {', '.join(missing)}")
    return out


def _vec(d: dict, name: str, n: int) -> np.ndarray:
    return np.column_stack([d[f"{name}[{i}]"].astype(float) for i in range(n)])


def _offboard_window(status: dict) -> tuple[float, float]:
    t, nav = status["t"], status["nav_state"].astype(int)
    on = np.nonzero(nav == NAV_OFFBOARD)[0]
    if len(on) == 0:
        raise FidelityError("the log never enters OFFBOARD")
    start = float(t[on[0]])
    after = np.nonzero((nav != NAV_OFFBOARD) & (t > start))[0]
    return start, float(t[after[0]]) if len(after) else float(t[-1])


def _euler(q: np.ndarray) -> np.ndarray:
    """ZYX Euler angles (roll, pitch, yaw) of quaternions (N, 4) [w, x, y, z]."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1, 1))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.column_stack([roll, pitch, yaw])


def _interp_rows(t_new, t, a):
    return np.column_stack([np.interp(t_new, t, a[:, i]) for i in range(a.shape[1])])


def _initial(truth_pos: dict, truth_att: dict, t0: float) -> dict:
    p = _interp_rows([t0], truth_pos["t"], _vec_xyz(truth_pos, "x", "y", "z"))[0]
    v = _interp_rows([t0], truth_pos["t"], _vec_xyz(truth_pos, "vx", "vy", "vz"))[0]
    i = int(np.argmin(np.abs(truth_att["t"] - t0)))
    q = _vec(truth_att, "q", 4)[i]
    return {"p_ned_m": p.tolist(), "v_ned_m_s": v.tolist(), "q": q.tolist(), "omega_rad_s": [0.0, 0.0, 0.0]}


def _vec_xyz(d: dict, *names) -> np.ndarray:
    return np.column_stack([d[n].astype(float) for n in names])


# =================================================================================== the plant side
def run_openloop(stream_json: dict, scenario: str, seed: int, tail_s: float = 0.0) -> dict:
    """``python -m hil openloop`` in a subprocess: the plant's response as a dict of arrays."""
    with tempfile.TemporaryDirectory() as tmp:
        src, out = Path(tmp) / "stream.json", Path(tmp) / "response.json"
        src.write_text(json.dumps(stream_json))
        cmd = [sys.executable, "-m", "hil", "openloop", str(src), "--scenario", scenario,
               "--seed", str(seed), "--tail", str(tail_s), "--out", str(out)]
        proc = subprocess.run(cmd, capture_output=True, text=True, cwd=_repo_root(), env=_env())
        if proc.returncode != 0:
            raise FidelityError(f"plant replay failed: {proc.stderr.strip().splitlines()[-1:]}")
        d = json.loads(out.read_text())
    return {k: (np.array(v, dtype=float) if isinstance(v, list) and k != "mode" else v) for k, v in d.items()}


def _repo_root() -> str:
    return str(Path(__file__).resolve().parents[1])


def _env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = _repo_root() + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


# ====================================================================================== the steps
def steps_reference(ref_dir: Path) -> dict:
    """The step test's setpoint stream, initial state and recorded truth, from steps.ulg."""
    log = read_ulog(ref_dir / "steps.ulg", ["vehicle_attitude_setpoint", "vehicle_attitude_groundtruth",
                                            "vehicle_local_position_groundtruth", "vehicle_status"])
    t_on, t_off = _offboard_window(log["vehicle_status"])
    sp = log["vehicle_attitude_setpoint"]
    m = (sp["t"] >= t_on) & (sp["t"] <= t_off)
    t = sp["t"][m]
    q = _vec(sp, "q_d", 4)[m]
    thrust = -sp["thrust_body[2]"].astype(float)[m]
    stream = {"t_s": t.tolist(), "type_mask": [7] * len(t), "q": q.tolist(),
              "thrust": np.clip(thrust, 0.0, 1.0).tolist(), "body_rates": [[0.0, 0.0, 0.0]] * len(t)}
    att, pos = log["vehicle_attitude_groundtruth"], log["vehicle_local_position_groundtruth"]
    stream["initial"] = _initial(pos, att, float(t[0]))
    return {"stream": stream, "truth_att": att, "truth_pos": pos, "t_on": t_on, "t_off": t_off}


def detect_steps(t: np.ndarray, q_sp: np.ndarray, thrust: np.ndarray) -> tuple[list, list]:
    """Attitude steps (axis, t, from, to in rad) and thrust steps (t, from, to) in a setpoint
    stream: a jump of more than 3 deg (0.04 thrust) between consecutive setpoints."""
    e = _euler(q_sp)
    att, thr = [], []
    for axis in range(3):
        a = np.unwrap(e[:, axis])
        jumps = np.nonzero(np.abs(np.diff(a)) > math.radians(3.0))[0]
        for j in jumps:
            att.append((("roll", "pitch", "yaw")[axis], float(t[j + 1]), float(a[j]), float(a[j + 1])))
    jumps = np.nonzero(np.abs(np.diff(thrust)) > 0.04)[0]
    for j in jumps:
        thr.append((float(t[j + 1]), float(thrust[j]), float(thrust[j + 1])))
    return sorted(att, key=lambda s: s[1]), thr


def step_figures(steps_att, steps_thr, t, q, vz, thrust_ok=None) -> dict:
    """Per step: rise and overshoot of the stepped axis, acc_up after a thrust step."""
    e = _euler(q)
    out_att = []
    times = sorted([s[1] for s in steps_att] + [s[0] for s in steps_thr])
    for axis_name, ts, a0, a1 in steps_att:
        axis = ("roll", "pitch", "yaw").index(axis_name)
        nxt = [x for x in times if x > ts + 1e-6]
        window = min((nxt[0] - ts) if nxt else 1.5, 1.5)
        y = np.unwrap(e[:, axis])
        # bring the response onto the setpoint's branch (yaw wraps)
        k = int(np.argmin(np.abs(t - ts)))
        y = y + 2 * math.pi * round((a0 - y[k]) / (2 * math.pi))
        mtr = fs.step_metrics(t, y, ts, a0, a1, window)
        out_att.append({"axis": axis_name, "t_s": ts, "from_deg": math.degrees(a0), "to_deg": math.degrees(a1),
                        **mtr})
    out_thr = []
    for ts, u0, u1 in steps_thr:
        v02, v06 = np.interp([ts + 0.2, ts + 0.6], t, vz)
        out_thr.append({"t_s": ts, "from": u0, "to": u1, "acc_up_m_s2": float(-(v06 - v02) / 0.4)})
    return {"attitude_steps": out_att, "thrust_steps": out_thr}


def _steps_summary(fig: dict) -> dict:
    """Medians per axis (10-25 deg roll/pitch steps, 45 deg yaw) and per thrust step."""
    out = {}
    for axis in ("roll", "pitch", "yaw"):
        sel = [s for s in fig["attitude_steps"] if s["axis"] == axis
               and abs(s["to_deg"] - s["from_deg"]) >= (30.0 if axis == "yaw" else 8.0)]
        rise = [s["rise_10_90_s"] for s in sel if math.isfinite(s["rise_10_90_s"])]
        over = [s["overshoot_pct"] for s in sel if math.isfinite(s["overshoot_pct"])]
        out[axis] = {"steps": len(sel), "rise_10_90_s": float(np.median(rise)) if rise else float("nan"),
                     "overshoot_pct": float(np.median(over)) if over else float("nan")}
    out["thrust"] = [s["acc_up_m_s2"] for s in fig["thrust_steps"]]
    return out


def part_steps(ref_dir: Path, scenario: str, seeds: int) -> dict:
    ref = steps_reference(ref_dir)
    st = ref["stream"]
    t = np.array(st["t_s"])
    att, thr = detect_steps(t, np.array(st["q"]), np.array(st["thrust"]))
    # the thrust steps that the schedule holds for 1 s at level attitude (not the landing)
    thr = [s for s in thr if 0.3 <= s[1] <= 0.75 and 0.3 <= s[2] <= 0.75]
    ta, tp = ref["truth_att"], ref["truth_pos"]
    rec_fig = step_figures(att, thr, ta["t"], _vec(ta, "q", 4), np.interp(ta["t"], tp["t"], tp["vz"].astype(float)))
    plant_runs, est_runs = [], []
    for seed in range(seeds):
        r = run_openloop(st, scenario, seed)
        plant_runs.append(_steps_summary(step_figures(att, thr, r["t_s"], r["q"], r["v"][:, 2])))
        est_runs.append(estimate_stats(r["t_s"], r["est_p"] - r["p"], r["t_s"][0] + 5.0))
        if seed == 0:
            first = r
    rec = _steps_summary(rec_fig)
    plant = {}
    for axis in ("roll", "pitch", "yaw"):
        plant[axis] = {k: float(np.nanmedian([p[axis][k] for p in plant_runs])) for k in ("rise_10_90_s", "overshoot_pct")}
    plant["thrust"] = np.median(np.array([p["thrust"] for p in plant_runs]), axis=0).tolist()
    checks = {}
    for axis in ("roll", "pitch", "yaw"):
        r0, r1 = rec[axis]["rise_10_90_s"], plant[axis]["rise_10_90_s"]
        checks[f"{axis}_rise_within_20pct"] = bool(abs(r1 - r0) <= 0.2 * r0)
        o0, o1 = rec[axis]["overshoot_pct"], plant[axis]["overshoot_pct"]
        checks[f"{axis}_overshoot_within_5pp"] = bool(abs(o1 - o0) <= 5.0)
    acc_ok = [abs(p - r) <= 0.2 * abs(r) for p, r in zip(plant["thrust"], rec["thrust"])]
    checks["thrust_acc_within_20pct"] = bool(acc_ok and all(acc_ok))
    return {"recorded": rec, "plant": plant, "checks": checks, "estimator_runs": est_runs,
            "_plot": {"rec_t": ta["t"], "rec_e": _euler(_vec(ta, "q", 4)), "plant_t": first["t_s"],
                      "plant_e": _euler(first["q"]), "sp_t": t, "sp_e": _euler(np.array(st["q"]))}}


# ================================================================================== the estimator
def estimate_stats(t: np.ndarray, err: np.ndarray, t_from: float, t_to: float | None = None) -> dict:
    """std, correlation time and share above 1 Hz per axis of an estimate-minus-truth series."""
    t1 = t[-1] if t_to is None else t_to
    grid, e = fs.resample(t, err, 0.02, t_from, t1)
    return {a: {"std_m": float(e[:, i].std()), "correlation_time_s": fs.correlation_time_s(e[:, i], 0.02),
                "share_above_1hz": fs.share_above_hz(e[:, i], 0.02)} for i, a in enumerate(AXES)}


def part_estimator(ref_dir: Path, plant_runs: list[dict]) -> dict:
    log = read_ulog(ref_dir / "spiral-attitude.ulg", ["vehicle_local_position", "vehicle_local_position_groundtruth",
                                                      "vehicle_status"])
    t_on, t_off = _offboard_window(log["vehicle_status"])
    est, tru = log["vehicle_local_position"], log["vehicle_local_position_groundtruth"]
    t = est["t"][(est["t"] >= t_on) & (est["t"] <= t_off)]
    e = _vec_xyz(est, "x", "y", "z")[(est["t"] >= t_on) & (est["t"] <= t_off)]
    tr = _interp_rows(t, tru["t"], _vec_xyz(tru, "x", "y", "z"))
    recomputed = estimate_stats(t, e - tr, t_on, t_off)
    # the targets are reference.json's figures (the whole flight in the air); this
    # module's own reading of the OFFBOARD window is reported beside them
    try:
        ref_fig = json.loads((ref_dir / "reference.json").read_text())["spiral-attitude"]["estimate_vs_truth"]
        rec = {a: {"std_m": ref_fig[a]["std_m"], "correlation_time_s": ref_fig[a]["correlation_time_s"],
                   "share_above_1hz": ref_fig[a]["share_above_1hz"]} for a in AXES}
    except (OSError, ValueError, KeyError):
        rec = recomputed
    plant = {a: {k: float(np.median([r[a][k] for r in plant_runs])) for k in rec[a]} for a in AXES}
    checks = {}
    for a in AXES:
        checks[f"{a}_std_within_30pct"] = bool(abs(plant[a]["std_m"] - rec[a]["std_m"]) <= 0.3 * rec[a]["std_m"])
        c0, c1 = rec[a]["correlation_time_s"], plant[a]["correlation_time_s"]
        checks[f"{a}_correlation_time_within_50pct"] = bool(abs(c1 - c0) <= 0.5 * c0)
    return {"recorded": rec, "recorded_offboard_window": recomputed, "plant": plant, "checks": checks}


# =========================================================================== PX4's position control
def part_native(ref_dir: Path, scenario: str, seeds: int) -> dict:
    log = read_ulog(ref_dir / "spiral-px4-native.ulg", ["trajectory_setpoint", "vehicle_local_position",
                                                        "vehicle_local_position_groundtruth",
                                                        "vehicle_attitude_groundtruth", "vehicle_status"])
    t_on, t_off = _offboard_window(log["vehicle_status"])
    sp = log["trajectory_setpoint"]
    m = (sp["t"] >= t_on) & (sp["t"] <= t_off)
    ts = sp["t"][m]
    pos, vel, acc = (_vec(sp, n, 3)[m] for n in ("position", "velocity", "acceleration"))
    yaw = sp["yaw"].astype(float)[m]
    # PX4 logged the 50 Hz stream at 5 Hz: interpolate it back (the spiral is smooth; where a field
    # is not given (NaN) it stays not given)
    grid = np.arange(ts[0], ts[-1], 0.02)

    def up(a):
        out = _interp_rows(grid, ts, np.nan_to_num(a))
        given = _interp_rows(grid, ts, np.isfinite(a).astype(float)) > 0.999
        return np.where(given, out, np.nan)
    P, V, A = up(pos), up(vel), up(acc)
    Y = up(yaw[:, None])[:, 0]
    spiral = np.isfinite(V).all(axis=1) & (np.linalg.norm(np.nan_to_num(V[:, :2]), axis=1) > 0.5)
    t_a, t_b = float(grid[spiral][0]), float(grid[spiral][-1])
    stream = {"kind": "position", "t_s": grid.tolist(), "yaw": [None if not math.isfinite(v) else v for v in Y]}
    for k, a in (("pos", P), ("vel", V), ("acc", A)):
        stream[k] = [[None if not math.isfinite(v) else v for v in row] for row in a.tolist()]
    stream["initial"] = _initial(log["vehicle_local_position_groundtruth"], log["vehicle_attitude_groundtruth"],
                                 float(grid[0]))
    est = log["vehicle_local_position"]
    mm = (est["t"] >= t_a) & (est["t"] <= t_b)
    rec = _tracking_iae(est["t"][mm], _vec_xyz(est, "x", "y", "z")[mm], grid, P)
    runs = []
    for seed in range(seeds):
        r = run_openloop(stream, scenario, seed)
        k = (r["t_s"] >= t_a) & (r["t_s"] <= t_b)
        runs.append(_tracking_iae(r["t_s"][k], r["est_p"][k], grid, P))
        if seed == 0:
            first = r
    plant = {k: float(np.median([r[k] for r in runs])) for k in rec}
    checks = {"total_iae_within_25pct": bool(abs(plant["total"] - rec["total"]) <= 0.25 * rec["total"])}
    return {"recorded": rec, "plant": plant, "checks": checks, "window_s": [t_a, t_b],
            "_plot": {"grid": grid, "P": P, "rec_t": est["t"], "rec_p": _vec_xyz(est, "x", "y", "z"),
                      "plant_t": first["t_s"], "plant_p": first["est_p"]}}


def _tracking_iae(t, p, grid, P) -> dict:
    ref = _interp_rows(t, grid, P)
    e = p - ref
    out = {a: fs.iae(t, e[:, i]) for i, a in enumerate(AXES)}
    out["total"] = out["x"] + out["y"] + out["z"]
    return out


# ======================================================================== the companion's spiral
#: the gain file the recorded spiral was flown with, beside it in a reference (its meta.json names
#: only the preset, z410-fopid-splane, whose gains were retuned on 2026-12-18): flown in its place
#: when present, else the companion's configured controller
SPIRAL_GAINS = "spiral-attitude.gains.yaml"


def spiral_gains(ref_dir: Path, explicit: str | None = None) -> tuple[Path | None, str]:
    """The gain file the recorded spiral flew and where it was found: ``explicit`` (the CLI's
    ``--spiral-gains``), the flight log's ``gains.yaml`` (``companion fly`` keeps the gain file as
    flown there; the recording of 2026-12-17 predates it), :data:`SPIRAL_GAINS` beside the
    recording; ``(None, why)`` when the reference shows none (the configured controller flies, and
    the recording's meta.json names only its preset, whose gains may have changed since)."""
    if explicit:
        path = Path(explicit)
        if not path.is_file():
            raise FidelityError(f"--spiral-gains {explicit}: no such file")
        return path, "--spiral-gains"
    for path, source in ((ref_dir / "spiral-attitude.flight" / "gains.yaml", "the flight log's gains.yaml"),
                         (ref_dir / SPIRAL_GAINS, SPIRAL_GAINS)):
        if path.is_file():
            return path, source
    return None, ("not in the reference (its meta.json names only a preset): the configured "
                  "controller flew, whose gains may not be the recording's")


def part_spiral(ref_dir: Path, scenario: str, seeds: int, out_dir: Path | None,
                fly_config: str | None = None, gains_file: str | None = None) -> dict:
    rec_json = ref_dir / "spiral-attitude.json"
    try:
        rec = json.loads(rec_json.read_text())
    except (OSError, ValueError) as e:
        raise FidelityError(f"{rec_json}: cannot read ({e})") from None
    ref_fig = json.loads((ref_dir / "reference.json").read_text()).get("spiral-attitude", {})
    clock = clock_ratio(ref_dir)
    cmd = [sys.executable, "-m", "hil", "lockstep", "--trajectory", "spiral", "--scenario", scenario,
           "--seeds", str(seeds), "--clock-ratio", str(clock["px4_s_per_companion_s"]), "--json"]
    if fly_config and not gains_file:       # the configuration's own controller, as before
        gains, gains_source = None, f"the controller of --fly-config {fly_config}"
    else:
        gains, gains_source = spiral_gains(ref_dir, gains_file)
    if gains is not None:       # the gains the recording flew (the shipped ones have changed since)
        cmd += ["--controller", str(gains.resolve())]
    if fly_config:
        cmd += ["--config", fly_config]
    else:
        # the companion as the recording flew it: it predates the outer-loop options (its
        # meta.json has no outer_loop section), so all of them are off whatever companion.yaml ships
        cmd += ["--force-observer", "off", "--lag-compensation", "off", "--velocity-blend", "off",
                "--delay-schedule", "off"]
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=_repo_root(), env=_env(), timeout=3600)
    lines = [ln for ln in proc.stdout.strip().splitlines() if ln.startswith("{")]
    if not lines:
        raise FidelityError(f"hil lockstep failed: {proc.stderr.strip()[-300:]}")
    out = json.loads(lines[-1])
    flown = {"gains_flown": str(gains) if gains is not None else out.get("controller"),
             "gains_source": gains_source}
    if out_dir:
        Path(out_dir).mkdir(parents=True, exist_ok=True)
        (Path(out_dir) / "spiral-lockstep.json").write_text(json.dumps(out, indent=1))
    runs = [_lockstep_figures(r) for r in out["runs"] if r["flew"]]
    failed = [{"seed": r["seed"], "reason": "not armed in offboard at the end"} for r in out["runs"] if not r["flew"]]
    if not runs:
        return {"recorded": {"iae": rec["iae"]}, "plant": None, "failed": failed, "checks": {},
                "clock_ratio": clock, **flown}
    med = {a: float(np.median([r["iae"][a] for r in runs])) for a in ("x", "y", "z", "total")}
    share = {a: float(np.median([r["share_above_1hz"][a] for r in runs])) for a in AXES}
    att = {k: float(np.median([r["attitude_error"][k] for r in runs])) for k in ("p50_deg", "p95_deg")}
    riae = rec["iae"]
    horiz_rec, horiz = riae["x"] + riae["y"], med["x"] + med["y"]
    checks = {"total_iae_within_20pct": bool(abs(med["total"] - riae["total"]) <= 0.2 * riae["total"]),
              "horizontal_iae_within_20pct": bool(abs(horiz - horiz_rec) <= 0.2 * horiz_rec),
              "vertical_iae_within_30pct": bool(abs(med["z"] - riae["z"]) <= 0.3 * riae["z"])}
    for a in AXES:
        checks[f"{a}_tracking_share_above_1hz_at_most_3pct"] = bool(share[a] <= 0.03)
    return {"recorded": {"iae": riae, "rms": rec.get("rms"), "attitude_error": ref_fig.get("attitude_error"),
                         "tracking_error": ref_fig.get("tracking_error")},
            "plant": {"iae": med, "share_above_1hz": share, "attitude_error": att,
                      "runs": [r["iae"] for r in runs]},
            "clock_ratio": clock, "failed": failed, "checks": checks, **flown}


def _lockstep_figures(run: dict) -> dict:
    """One ``hil lockstep`` run's figures in this part's terms (the attitude error is the whole
    rotation between commanded and measured, as the recorded figure is)."""
    e, q = run["estimate"], run["attitude_error_deg"]
    iae = dict(zip(AXES, e["iae_m_s"]))
    iae["total"] = e["iae_total_m_s"]
    return {"iae": iae, "share_above_1hz": dict(zip(AXES, e["share_above_1hz"])),
            "attitude_error": {"p50_deg": q["rotation_p50"], "p95_deg": q["rotation_p95"]}}


def _is_tracking(row: dict) -> bool:
    """Phase 4 (tracking) with a trajectory time (docs/service.md's flight.csv)."""
    try:
        return float(row["phase"]) == 4.0 and math.isfinite(float(row["t_s"]))
    except ValueError:
        return False


# ========================================================================================= the CLI
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="companion fidelity",
                                description="the plant side by side with recorded PX4 SITL flights")
    p.add_argument("reference", metavar="REFERENCE_DIR", help="e.g. ../shared/reference/px4-sih")
    # px4-sih: EKF2's structure in the estimator, whose velocity error (the part the position
    # does not share drives the recorded vertical error) px4-sih-loop's steady loop lacks
    # (docs/plant.md)
    p.add_argument("--scenario", default="px4-sih", help="plant scenario [%(default)s]")
    p.add_argument("--seeds", type=int, default=5, help="runs per part, medians reported [%(default)s]")
    p.add_argument("--parts", default=",".join(PARTS), help=f"comma list of {', '.join(PARTS)} [all]")
    p.add_argument("--out", default=None, metavar="DIR", help="fidelity.json and figures here")
    p.add_argument("--json", action="store_true", help="the last line of stdout is JSON")
    p.add_argument("--fly-config", default=None, metavar="FILE",
                   help="companion.yaml for the spiral (lockstep) flights [the shipped one, its outer-loop options off as in the recording]")
    p.add_argument("--spiral-gains", default=None, metavar="FILE",
                   help="the gain file the recorded spiral flew [the reference's, if it shows one]")
    p.add_argument("--make-slice", default=None, metavar="DIR",
                   help="write the parts' topics of the reference's ULogs to DIR (for tests) and stop")
    return p


def run(args) -> int:
    ref = Path(args.reference)
    if not ref.is_dir():
        print(f"{ref}: not a reference folder", file=sys.stderr)
        return 2
    if args.make_slice:
        try:
            for path in write_slice(ref, Path(args.make_slice)):
                print(f"wrote {path} ({path.stat().st_size / 1e6:.2f} MB)")
        except FidelityError as e:
            print(str(e), file=sys.stderr)
            return 2
        return 0
    parts = [x.strip() for x in args.parts.split(",") if x.strip()]
    bad = [x for x in parts if x not in PARTS]
    if bad or args.seeds < 1:
        print(f"--parts: a comma list of {', '.join(PARTS)}; --seeds >= 1 (got {args.parts!r}, {args.seeds})",
              file=sys.stderr)
        return 2
    out_dir = Path(args.out) if args.out else None
    result: dict = {"reference": str(ref), "scenario": args.scenario, "seeds": args.seeds}
    try:
        if "steps" in parts or "estimator" in parts:
            result["steps"] = part_steps(ref, args.scenario, args.seeds)
        if "estimator" in parts:
            result["estimator"] = part_estimator(ref, result["steps"].pop("estimator_runs"))
        elif "steps" in result:
            result["steps"].pop("estimator_runs", None)
        if "native" in parts:
            result["native"] = part_native(ref, args.scenario, args.seeds)
        if "spiral" in parts:
            result["spiral"] = part_spiral(ref, args.scenario, args.seeds, out_dir, args.fly_config,
                                           args.spiral_gains)
    except FidelityError as e:
        print(str(e), file=sys.stderr)
        return 2
    plots = {k: v.pop("_plot", None) for k, v in result.items() if isinstance(v, dict)}
    if "steps" in result and "steps" not in parts:
        del result["steps"]
    if out_dir:
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / "fidelity.json").write_text(json.dumps(result, indent=1, default=_jsonable))
        _figures(out_dir, plots)
    print(format_result(result))
    if args.json:
        print(json.dumps(result, default=_jsonable))
    return 0


def _jsonable(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o).__name__)


def format_result(r: dict) -> str:
    lines = [f"fidelity: plant scenario {r['scenario']} against {r['reference']}, medians over {r['seeds']} seed(s)"]

    def ok(b):
        return "ok " if b else "NO "
    if "steps" in r:
        s = r["steps"]
        lines.append("step test (open loop)        recorded        plant")
        for axis in ("roll", "pitch", "yaw"):
            a, b = s["recorded"][axis], s["plant"][axis]
            lines.append(f"  {axis:5s} rise 10-90 % (s)   {a['rise_10_90_s']:8.3f}   {b['rise_10_90_s']:8.3f}  "
                         f"{ok(s['checks'][axis + '_rise_within_20pct'])}")
            lines.append(f"  {axis:5s} overshoot (%)      {a['overshoot_pct']:8.1f}   {b['overshoot_pct']:8.1f}  "
                         f"{ok(s['checks'][axis + '_overshoot_within_5pp'])}")
        lines.append("  thrust steps, acc up (m/s^2): recorded " + " ".join(f"{v:+.2f}" for v in s["recorded"]["thrust"]))
        lines.append("                                plant    " + " ".join(f"{v:+.2f}" for v in s["plant"]["thrust"])
                     + f"  {ok(s['checks']['thrust_acc_within_20pct'])}")
    if "estimator" in r:
        s = r["estimator"]
        lines.append("estimate - truth              std (m)          corr. time (s)   >1 Hz share")
        for a in AXES:
            x, y = s["recorded"][a], s["plant"][a]
            lines.append(f"  {a}   recorded / plant     {x['std_m']:.3f} / {y['std_m']:.3f} "
                         f"{ok(s['checks'][a + '_std_within_30pct'])}  {x['correlation_time_s']:5.2f} / "
                         f"{y['correlation_time_s']:5.2f} {ok(s['checks'][a + '_correlation_time_within_50pct'])} "
                         f"{100 * x['share_above_1hz']:.2f} / {100 * y['share_above_1hz']:.2f} %")
    if "native" in r:
        s = r["native"]
        a, b = s["recorded"], s["plant"]
        lines.append(f"PX4 position control, spiral IAE x / y / z / total (m s): recorded "
                     f"{a['x']:.2f} / {a['y']:.2f} / {a['z']:.2f} / {a['total']:.2f}, plant "
                     f"{b['x']:.2f} / {b['y']:.2f} / {b['z']:.2f} / {b['total']:.2f}  "
                     f"{ok(s['checks']['total_iae_within_25pct'])}")
    if "spiral" in r and r["spiral"]["plant"] is None:
        lines.append("companion spiral: no flight completed: " + "; ".join(
            f"seed {f['seed']}: {f['reason']}" for f in r["spiral"]["failed"]))
    elif "spiral" in r:
        s = r["spiral"]
        if s["failed"]:
            lines.append(f"companion spiral: {len(s['failed'])} flight(s) did not complete and are left out")
        a, b = s["recorded"]["iae"], s["plant"]["iae"]
        lines.append(f"companion spiral (lockstep, the plant's clock at the recording's "
                     f"{s['clock_ratio']['px4_s_per_companion_s']:.4f} of the companion's):")
        lines.append(f"  gains flown: {s.get('gains_flown')} ({s.get('gains_source')})")
        lines.append(f"  IAE x / y / z / total (m s): recorded {a['x']:.2f} / {a['y']:.2f} / "
                     f"{a['z']:.2f} / {a['total']:.2f}, plant {b['x']:.2f} / {b['y']:.2f} / {b['z']:.2f} / "
                     f"{b['total']:.2f}")
        lines.append("  " + ", ".join(f"{k} {ok(v).strip()}" for k, v in s["checks"].items()))
        ae = s["plant"]["attitude_error"]
        lines.append(f"  attitude error p50 / p95 (deg): plant {ae['p50_deg']:.2f} / {ae['p95_deg']:.2f}"
                     + (f", recorded {s['recorded']['attitude_error']['p50_deg']} / "
                        f"{s['recorded']['attitude_error']['p95_deg']}" if s["recorded"].get("attitude_error") else ""))
    return "\n".join(lines)


def _figures(out_dir: Path, plots: dict) -> None:
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:                                              # pragma: no cover
        return
    p = plots.get("steps")
    if p:
        fig, axes = plt.subplots(3, 1, figsize=(11, 8), sharex=True)
        for i, name in enumerate(("roll", "pitch", "yaw")):
            axes[i].plot(p["sp_t"], np.degrees(p["sp_e"][:, i]), "k:", lw=0.8, label="setpoint")
            axes[i].plot(p["rec_t"], np.degrees(p["rec_e"][:, i]), lw=1.0, label="PX4 SITL (SIH truth)")
            axes[i].plot(p["plant_t"], np.degrees(p["plant_e"][:, i]), lw=1.0, label="plant (truth)")
            axes[i].set_ylabel(f"{name} (deg)")
        axes[0].legend(loc="upper right")
        axes[-1].set_xlabel("t (s, PX4 log time)")
        axes[0].set_xlim(p["sp_t"][0], p["sp_t"][-1])
        fig.tight_layout()
        fig.savefig(out_dir / "steps.png", dpi=110)
        plt.close(fig)
    p = plots.get("native")
    if p:
        fig, axes = plt.subplots(3, 1, figsize=(11, 8), sharex=True)
        for i, a in enumerate(AXES):
            axes[i].plot(p["grid"], p["P"][:, i], "k:", lw=0.8, label="setpoint")
            axes[i].plot(p["rec_t"], p["rec_p"][:, i], lw=1.0, label="PX4 SITL (estimate)")
            axes[i].plot(p["plant_t"], p["plant_p"][:, i], lw=1.0, label="plant (estimate)")
            axes[i].set_ylabel(f"{a} (m)")
        axes[0].legend(loc="upper right")
        axes[0].set_xlim(p["grid"][0], p["grid"][-1])
        fig.tight_layout()
        fig.savefig(out_dir / "native.png", dpi=110)
        plt.close(fig)


def main(argv: list[str]) -> int:
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as e:
        return int(e.code) if isinstance(e.code, int) else 2
    return run(args)
