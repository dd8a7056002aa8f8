"""The flight's summary: eq. 22 tracking metrics over a flight CSV's tracking rows, and the text
``companion fly`` prints (the JSON summary is built in :mod:`companion.service.cli_fly`).

Two errors: ``iae`` / ``rms`` / ``max``, held: the reference at the step minus the newest estimate
(``p_ref - p``; the estimate is its age and the downlink older, so a vehicle running that much
ahead of the path looks better than it is); ``aligned`` (flights whose log has ``ea_*_m``): the
reference at the estimate's own time minus the estimate (its arrival less the downlink's share of
the measured round trip, ``link_rtt_s``)."""
from __future__ import annotations

from pathlib import Path

import numpy as np


AXES = ("x", "y", "z")


def flight_metrics(csv_path: Path) -> dict | None:
    """eq. 22 IAE per axis, RMS and max error over the tracking rows of a flight CSV."""
    from companion import report
    from companion.core import metrics

    cols = report.read_csv(csv_path)
    if "phase" not in cols or len(cols["phase"]) == 0:
        return None
    t = cols["t_s"]
    mask = np.isfinite(t) & (cols["phase"] == 4)
    p_ref = np.column_stack([cols[f"p_ref_{a}_m"] for a in AXES])[mask]
    p = np.column_stack([cols[f"p_{a}_m"] for a in AXES])[mask]
    ok = np.isfinite(p_ref).all(axis=1) & np.isfinite(p).all(axis=1)
    t, p_ref, p = t[mask][ok], p_ref[ok], p[ok]
    if len(t) < 2:
        return None
    m = metrics.tracking_metrics(t, p_ref, p)
    out = {**_blocks(m), "tracked_s": float(t[-1] - t[0])}
    out["aligned"] = None
    if all(f"ea_{a}_m" in cols for a in AXES):
        ea = np.column_stack([cols[f"ea_{a}_m"] for a in AXES])[mask][ok]
        good = np.isfinite(ea).all(axis=1)
        if good.sum() >= 2:
            out["aligned"] = _blocks(metrics.tracking_metrics(t[good], ea[good], np.zeros_like(ea[good])))
    return out


def _blocks(m) -> dict:
    return {"iae": {**{a: float(m.iae[i]) for i, a in enumerate(AXES)}, "total": float(m.iae_total)},
            "rms": {a: float(m.rms[i]) for i, a in enumerate(AXES)},
            "max": {a: float(m.max_abs[i]) for i, a in enumerate(AXES)}}


def nulls() -> dict:
    return {"iae": {"x": None, "y": None, "z": None, "total": None},
            "rms": {"x": None, "y": None, "z": None},
            "max": {"x": None, "y": None, "z": None}, "tracked_s": 0.0, "aligned": None}


def format_summary(s: dict) -> str:
    lines = [f"trajectory {s['trajectory']}  controller {s['controller']}  "
             f"{'SIMULATED vehicle' if s['simulated'] else 'vehicle ' + s['connect']}",
             f"exit {s['exit_code']}: {s['reason']}"]
    if s["iae"]["total"] is not None:
        lines.append(f"{'':8s}{'x':>10s}{'y':>10s}{'z':>10s}{'total':>10s}")
        blocks = [("held: reference now - newest estimate", s)]
        if s.get("aligned"):
            blocks.append(("aligned: reference at the estimate's own time - estimate", s["aligned"]))
        for name, b in blocks:
            lines.append(name)
            lines.append(f"{'IAE m s':8s}" + "".join(f"{b['iae'][a]:10.3f}" for a in AXES)
                         + f"{b['iae']['total']:10.3f}")
            lines.append(f"{'RMS m':8s}" + "".join(f"{b['rms'][a]:10.3f}" for a in AXES))
            lines.append(f"{'max m':8s}" + "".join(f"{b['max'][a]:10.3f}" for a in AXES))
        lines.append(f"tracked {s['tracked_s']:.1f} s of {s['trajectory_duration_s']:.1f} s; "
                     f"hover thrust {s['hover_thrust_norm']:.3f}")
    else:
        lines.append("no tracking rows: no metrics")
    lines.append("failsafes: " + (", ".join(f["failsafe"] for f in s["failsafes"]) or "none"))
    lines.append(f"log: {s['log_dir']}")
    return "\n".join(lines)
