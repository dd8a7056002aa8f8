"""A recorded flight, read back: its files and its timeline on the control grid.

No equation of the paper. A flight-log folder (:mod:`companion.service.flightlog`) holds what the
service saw and did: ``flight.tlog`` (every message both ways, stamped with the wall clock),
``flight.csv`` (one row per streaming control step: the step's grid time ``t_loop_s`` and how
late it ran ``late_s``, the snapshot it used and the age of its position and attitude samples),
``events.jsonl`` (phases, commands, parameters read, on the service's monotonic clock) and
``meta.json`` (the settings, trajectory, controller and vehicle names).

:func:`load_flight` reads them; :func:`timeline` puts everything on one clock: grid time ``tau``,
seconds since the control loop's step 0 (the loop's ``t0``):

- a streaming step ``k`` ran at ``tau = t_loop_s + late_s`` (exact, from the CSV);
- the position (attitude) sample the step used arrived at ``tau - position_age_s``: the tlog
  message with the same values is given that exact arrival time;
- every other message gets its tlog time plus one offset (the median over the matched samples),
  moved, where needed, so that no step sees a sample it did not see in the recording;
- events (monotonic) are put on the grid through the heartbeats that changed the mode (the
  ``mode`` events), whose tlog and event times are the same moment on the two clocks.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from companion.replay.tlog import TlogMessage, read_tlog


class FlightError(ValueError):
    """Not a flight that can be replayed: one line naming the file (exit status 2)."""


VEHICLE = (1, 1)       # the autopilot the service talks to (MavsdkLink's target)
COMPANION = (1, 195)   # the service's own messages in the tlog


@dataclass
class Recording:
    dir: Path
    tlog_path: Path
    messages: list[TlogMessage]
    meta: dict
    events: list[dict]
    csv: dict                               # column -> np.ndarray (companion.report.read_csv)

    @property
    def step_s(self) -> float:
        return 1.0 / float(self.meta.get("control_rate_hz") or
                           self.meta["settings"]["rates"]["control_hz"])


def _read_json(path: Path, what: str) -> dict:
    try:
        with open(path, encoding="utf-8") as f:
            data = json.load(f)
    except OSError as exc:
        raise FlightError(f"{path}: cannot read {what} ({exc.strerror or exc})") from None
    except ValueError as exc:
        raise FlightError(f"{path}: not JSON ({exc})") from None
    if not isinstance(data, dict):
        raise FlightError(f"{path}: {what} is not a JSON object")
    return data


def _read_events(path: Path) -> list[dict]:
    out = []
    try:
        with open(path, encoding="utf-8") as f:
            lines = f.read().splitlines()
    except OSError as exc:
        raise FlightError(f"{path}: cannot read the event log ({exc.strerror or exc})") from None
    for i, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
        except ValueError:
            if i == len(lines) - 1:      # a log cut mid-line: the last line may be partial
                break
            raise FlightError(f"{path}: line {i + 1} is not JSON") from None
        if isinstance(rec, dict):
            out.append(rec)
    return out


def load_flight(path) -> Recording:
    """Read a flight-log folder (or its ``flight.tlog``). FlightError / TlogError: exit 2."""
    from companion import report

    p = Path(path)
    if not p.exists():
        raise FlightError(f"{p}: no such file or folder")
    if p.is_dir():
        folder, tlog = p, p / "flight.tlog"
        if not tlog.exists():
            raise FlightError(f"{p}: not a flight-log folder (no flight.tlog in it)")
    else:
        folder, tlog = p.parent, p
    messages = read_tlog(tlog)
    for name in ("meta.json", "events.jsonl", "flight.csv"):
        if not (folder / name).exists():
            raise FlightError(f"{folder}: not a whole flight-log folder (no {name} next to {tlog.name})")
    meta = _read_json(folder / "meta.json", "the flight's meta data")
    for key in ("settings", "trajectory", "controller", "vehicle"):
        if key not in meta:
            raise FlightError(f"{folder / 'meta.json'}: no {key!r} (not a companion fly meta.json)")
    events = _read_events(folder / "events.jsonl")
    try:
        csv = report.read_csv(folder / "flight.csv")
    except (OSError, ValueError) as exc:
        raise FlightError(f"{folder / 'flight.csv'}: {exc}") from None
    for col in ("t_loop_s", "late_s", "position_age_s", "attitude_age_s", "phase"):
        if col not in csv:
            raise FlightError(f"{folder / 'flight.csv'}: no column {col!r} (not a companion fly log)")
    if not any(m.name == "SET_ATTITUDE_TARGET" and (m.sysid, m.compid) == COMPANION for m in messages) \
            or len(csv["t_loop_s"]) == 0:
        raise FlightError(f"{tlog}: no flight in it (no SET_ATTITUDE_TARGET sent, no control step "
                          "logged)")
    return Recording(folder, tlog, messages, meta, events, csv)


# ------------------------------------------------------------------------------------------------
# the timeline
# ------------------------------------------------------------------------------------------------

@dataclass
class Timed:
    tau: float            # arrival stamp on the grid clock (s since the loop's step 0)
    msg: TlogMessage
    deliver: float = math.nan   # when the service handled it (nan: at ``tau``)

    @property
    def at(self) -> float:
        return self.tau if math.isnan(self.deliver) else self.deliver


@dataclass
class Timeline:
    """Everything of a recording on the grid clock ``tau`` (see the module docstring)."""

    step_s: float
    row_k: np.ndarray                 # grid index of each CSV row
    row_tau: np.ndarray               # when each row's step ran
    streams: dict[str, list[Timed]]   # vehicle messages by name, in arrival order
    acks: list[Timed]                 # COMMAND_ACK from the vehicle
    sent: list[Timed]                 # SET_ATTITUDE_TARGET the service sent
    events: list[tuple[float, dict]]  # (tau, event)
    wall_offset_s: float              # tau = tlog time + wall_offset_s
    mono_t0_s: float                  # the loop's t0 on the recording's monotonic clock
    end_tau: float                    # the last recorded message
    anchors: dict[str, float] = field(default_factory=dict)   # sequencer moments (tau)
    matched: int = 0


def _key(values) -> tuple:
    return tuple(float(v) for v in values)


def _yaw(q) -> float:
    """The service's yaw of a sample (FlightService._yaw_now), so that it compares exactly."""
    from companion.core import quaternion as quat
    q = np.asarray(q, dtype=float)
    return float(quat.to_euler(quat.qnormalize(q))[2])


def timeline(rec: Recording) -> Timeline:
    from companion.service.modes import decode_heartbeat

    step = rec.step_s
    c = rec.csv
    row_k = np.rint(c["t_loop_s"] / step).astype(np.int64)
    row_tau = c["t_loop_s"] + c["late_s"]
    streams: dict[str, list[TlogMessage]] = {}
    acks, sent = [], []
    for m in rec.messages:
        src = (m.sysid, m.compid)
        if src == VEHICLE:
            if m.name == "COMMAND_ACK":
                acks.append(m)
            streams.setdefault(m.name, []).append(m)
        elif src == COMPANION and m.name == "SET_ATTITUDE_TARGET":
            sent.append(m)
    # coarse offset from the setpoints: row i was sent (and logged) right after its step's compute
    n = min(len(sent), len(row_tau))
    comp = np.nan_to_num(c.get("compute_s", np.zeros(len(row_tau))))
    coarse = float(np.median([row_tau[i] + comp[i] - sent[i].t_unix_s for i in range(n)]))
    # exact arrival of the samples the steps used
    exact: dict[str, dict[int, float]] = {"LOCAL_POSITION_NED": {}, "ATTITUDE_QUATERNION": {}}
    specs = {"LOCAL_POSITION_NED": (("p_x_m", "p_y_m", "p_z_m", "v_x_m_s", "v_y_m_s", "v_z_m_s"),
                                    ("x", "y", "z", "vx", "vy", "vz"), "position_age_s"),
             "ATTITUDE_QUATERNION": (("q_w", "q_x", "q_y", "q_z", "omega_x_rad_s", "omega_y_rad_s",
                                      "omega_z_rad_s"),
                                     ("q1", "q2", "q3", "q4", "rollspeed", "pitchspeed", "yawspeed"),
                                     "attitude_age_s")}
    offsets = []
    uses: dict[str, list] = {name: [] for name in specs}
    for name, (cols, fnames, age_col) in specs.items():
        msgs = streams.get(name, [])
        by_value: dict[tuple, list[int]] = {}
        for j, m in enumerate(msgs):
            by_value.setdefault(_key(m.fields[f] for f in fnames), []).append(j)
        vals = np.column_stack([c[col] for col in cols])
        ages = c[age_col]
        for i in range(len(row_tau)):
            if not np.isfinite(ages[i]):
                continue
            cand = by_value.get(_key(vals[i]))
            if not cand:
                continue
            t_rx = row_tau[i] - ages[i]
            j = min(cand, key=lambda jj: abs(msgs[jj].t_unix_s + coarse - t_rx))
            if abs(msgs[j].t_unix_s + coarse - t_rx) > 0.05:
                continue
            uses[name].append((float(row_tau[i]), j))
            if j not in exact[name]:
                exact[name][j] = float(t_rx)
                offsets.append(t_rx - msgs[j].t_unix_s)
    off = float(np.median(offsets)) if offsets else coarse
    timed: dict[str, list[Timed]] = {}
    for name, msgs in streams.items():
        ex = exact.get(name, {})
        taus = [ex.get(j, m.t_unix_s + off) for j, m in enumerate(msgs)]
        if ex:
            taus, deliver = _consistent(taus, ex, uses[name])
        else:
            taus = list(np.maximum.accumulate(np.array(taus))) if taus else []
            deliver = taus
        timed[name] = [Timed(float(t), m, float(d)) for t, m, d in zip(taus, msgs, deliver)]
    # the monotonic clock of the events: the heartbeats that changed the mode were logged ("mode"
    # events) as they were handled
    mode_events = [e for e in rec.events if e.get("event") == "mode" and isinstance(e.get("t_s"), (int, float))]
    hb = timed.get("HEARTBEAT", [])
    changes = []
    prev = None
    for t in hb:
        f = t.msg.fields
        md = decode_heartbeat(f.get("autopilot", 0), f.get("base_mode", 0), f.get("custom_mode", 0))
        if prev is None or md.mode != prev.mode or md.armed != prev.armed:
            changes.append(t.tau)
        prev = md
    mono_t0 = math.nan
    if mode_events and changes:
        # each mode event is one of the changes, written as it was handled: the offset that the
        # most events agree with (within 20 ms) is the monotonic time of the grid's step 0
        diffs = [[e["t_s"] - tc for tc in changes] for e in mode_events]
        best, best_n = math.nan, 0
        for d in sorted(x for row in diffs for x in row):
            k = sum(1 for row in diffs if any(abs(x - d) < 0.02 for x in row))
            if k > best_n:
                best, best_n = d, k
        mono_t0 = float(np.median([x for row in diffs for x in row if abs(x - best) < 0.02]))
    if not math.isfinite(mono_t0):
        # no mode change seen: line the PRESTREAM event up with the first row (less exact)
        ev = next((e for e in rec.events if e.get("event") == "phase" and e.get("phase") == "PRESTREAM"), None)
        mono_t0 = float(ev["t_s"]) - float(row_tau[0]) + 0.5 * step if ev else 0.0
    events = [(float(e["t_s"]) - mono_t0, e) for e in rec.events if isinstance(e.get("t_s"), (int, float))
              and not (e.get("event") == "failsafe" and "t_traj_s" not in e)]
    # (a failsafe line written before t_traj_s existed has the trajectory time in t_s: skipped)
    # the end of the recording: its last message either way (a tlog cut at a record boundary
    # ends the replay there, even where flight.csv and events.jsonl go on)
    end_tau = max([t[-1].at for t in timed.values() if t] + [rec.messages[-1].t_unix_s + off])
    tl = Timeline(step, row_k, row_tau, timed,
                  [Timed(m.t_unix_s + off, m) for m in acks], [Timed(m.t_unix_s + off, m) for m in sent],
                  events, off, mono_t0, float(end_tau), matched=sum(len(v) for v in exact.values()))
    tl.anchors = _anchors(tl, rec)
    return tl


def _consistent(taus, exact, uses):
    """Move unmatched samples so that every step sees exactly the sample it saw when recorded:
    sample j arrives after the last step that used an earlier one and before the first step that
    used it or a later one. ``uses``: (step time, index of the sample it used)."""
    n = len(taus)
    t = np.array(taus, dtype=float)
    lo = np.full(n, -np.inf)
    hi = np.full(n, np.inf)
    for rt, j in uses:
        if j + 1 < n:
            lo[j + 1:] = np.maximum(lo[j + 1:], rt)
        hi[:j + 1] = np.minimum(hi[:j + 1], rt)
    deliver = t.copy()
    for j in range(n):
        a, b = lo[j], hi[j]
        if j in exact:
            # stamped on arrival, but handled only after the last step that did not see it (the
            # step can run between a sample's arrival and its handling)
            if not deliver[j] > a:
                deliver[j] = a + 1e-7 if a + 1e-7 < b else 0.5 * (a + b)
            continue
        if not a < t[j] < b:
            if math.isfinite(a) and math.isfinite(b):
                t[j] = 0.5 * (a + b)
            elif math.isfinite(a):
                t[j] = max(t[j], a + 1e-6)
            elif math.isfinite(b):
                t[j] = min(t[j], b - 1e-6)
        deliver[j] = t[j]
    for j in range(1, n):          # keep the stream's order
        if t[j] < t[j - 1]:
            t[j] = t[j - 1]
        if deliver[j] < deliver[j - 1]:
            deliver[j] = deliver[j - 1]
    return list(t), list(deliver)


def _anchors(tl: Timeline, rec: Recording) -> dict[str, float]:
    """The sequencer's moments the setpoints depend on, on the grid clock, each moved into the
    interval that the recorded steps and samples allow:

    - ``prestream``: when PRESTREAM began (it fixes the first streaming step, the hold point and
      yaw, and when the controller was reset): after the step before the first row, before the
      first row's step, after the sample the hold point is and before the next one.
    """
    out = {}
    ev = next(((t, e) for t, e in tl.events if e.get("event") == "phase" and e.get("phase") == "PRESTREAM"), None)
    if ev is None or len(tl.row_tau) == 0:
        return out
    c = rec.csv
    first = int(np.argmax(c["phase"] == 1)) if np.any(c["phase"] == 1) else 0
    k_first = int(tl.row_k[first])
    lo = (k_first - 1) * tl.step_s + 1e-6
    hi = float(tl.row_tau[first]) - 1e-6
    hold = _key([c["p_ref_x_m"][first], c["p_ref_y_m"][first], c["p_ref_z_m"][first]])
    pos = tl.streams.get("LOCAL_POSITION_NED", [])
    cands = [i for i, t in enumerate(pos) if _key((t.msg.fields["x"], t.msg.fields["y"], t.msg.fields["z"])) == hold]
    if cands:
        # the candidate nearest the event
        i = min(cands, key=lambda i: abs(pos[i].tau - ev[0]))
        lo = max(lo, pos[i].at + 1e-7)
        if i + 1 < len(pos):
            hi = min(hi, pos[i + 1].at - 1e-7)
    yaw_ref = float(c["yaw_ref_rad"][first])
    att = tl.streams.get("ATTITUDE_QUATERNION", [])
    cands = [i for i, t in enumerate(att)
             if abs(_yaw([t.msg.fields[f] for f in ("q1", "q2", "q3", "q4")]) - yaw_ref) == 0.0]
    if cands:
        i = min(cands, key=lambda i: abs(att[i].tau - ev[0]))
        lo = max(lo, att[i].at + 1e-7)
        if i + 1 < len(att):
            hi = min(hi, att[i + 1].at - 1e-7)
    t = ev[0]
    if not lo < t < hi:
        t = 0.5 * (lo + hi) if hi > lo else lo
    out["prestream"] = float(t)
    _transition_anchor(tl, rec, out)
    _home_anchor(tl, out)
    return out


def _home_anchor(tl: Timeline, out: dict) -> None:
    """- ``home``: when the answer to the hover-thrust parameter came (the service takes the
      newest position as home at once after it): after the position sample the ``home`` event
      logged and before the next one (the event's mapped time alone is not exact enough for a
      stream at 100 Hz)."""
    ev = next(((t, e) for t, e in tl.events if e.get("event") == "home"), None)
    if ev is None or not isinstance(ev[1].get("p"), list):
        return
    home = _key(ev[1]["p"])
    pos = tl.streams.get("LOCAL_POSITION_NED", [])
    cands = [i for i, t in enumerate(pos)
             if _key((t.msg.fields["x"], t.msg.fields["y"], t.msg.fields["z"])) == home]
    if not cands:
        return
    i = min(cands, key=lambda i: abs(pos[i].at - ev[0]))
    lo = pos[i].at + 1e-7
    hi = pos[i + 1].at - 1e-7 if i + 1 < len(pos) else math.inf
    t = ev[0] - 1e-6
    out["home"] = float(min(max(t, lo), hi) if hi > lo else lo)


def _transition_anchor(tl: Timeline, rec: Recording, out: dict) -> None:
    """- ``transition``: when the sequence, having the answer to DO_SET_MODE OFFBOARD and a
      heartbeat that shows it, built the transition (from the position and velocity of that
      moment). Whichever of the two came last is delivered then: the heartbeat is moved in the
      stream, the answer is kept in ``offboard_answer``."""
    from companion.service.modes import decode_heartbeat

    c = rec.csv
    ev = next(((t, e) for t, e in tl.events if e.get("event") == "phase" and e.get("phase") == "TRANSITION"), None)
    entry = next((t for t, e in tl.events if e.get("event") == "phase" and e.get("phase") == "OFFBOARD_ENTRY"), None)
    cmd = next((t for t, e in tl.events if e.get("event") == "command" and e.get("command") == "DO_SET_MODE"
                and e.get("mode") == "OFFBOARD"), None)
    pre = out.get("prestream")
    if ev is None or entry is None or cmd is None or pre is None:
        return
    ph = c["phase"]
    if not (np.any(ph == 2) and np.any(ph == 3)):
        return
    last2 = int(np.nonzero(ph == 2)[0][-1])
    first3 = int(np.nonzero(ph == 3)[0][0])
    lo, hi = float(tl.row_tau[last2]) + 1e-6, float(tl.row_tau[first3]) - 1e-6
    # the transition starts from the position and yaw the service had then: the first TRANSITION
    # row's reference is still (to ~1e-7) that position and yaw, which picks the two samples
    p_ref = np.array([c[f"p_ref_{a}_m"][first3] for a in "xyz"])
    yaw_ref = float(c["yaw_ref_rad"][first3])
    for name, value in (("LOCAL_POSITION_NED",
                         lambda f: float(np.linalg.norm(np.array([f["x"], f["y"], f["z"]]) - p_ref))),
                        ("ATTITUDE_QUATERNION",
                         lambda f: abs(_yaw([f[k] for k in ("q1", "q2", "q3", "q4")]) - yaw_ref))):
        st = tl.streams.get(name, [])
        near = [i for i, x in enumerate(st) if abs(x.at - ev[0]) < 0.1]
        if not near:
            continue
        near.sort(key=lambda i: value(st[i].msg.fields))
        if len(near) > 1:
            best, second = value(st[near[0]].msg.fields), value(st[near[1]].msg.fields)
            if not (second > 10.0 * best and second - best > 1e-6):
                continue            # samples too alike to tell (a vehicle at rest): no constraint
        i = near[0]
        lo = max(lo, st[i].at + 1e-7)
        if i + 1 < len(st):
            hi = min(hi, st[i + 1].at - 1e-7)
    t = min(max(ev[0] - 1e-6, lo), hi) if hi > lo else 0.5 * (lo + hi)
    hbs = tl.streams.get("HEARTBEAT", [])
    h = None
    for x in hbs:
        if x.tau < pre:
            continue
        f = x.msg.fields
        if decode_heartbeat(f.get("autopilot", 0), f.get("base_mode", 0), f.get("custom_mode", 0)).offboard:
            h = x
            break
    if h is not None and h.at > cmd:
        if h.at < t:
            h.deliver = t
    else:
        out["offboard_answer"] = t
    out["transition"] = t
