"""``companion replay``: a recorded flight through the flight service again, or into the plant.

``companion replay FLIGHT [--controller NAME] [--config FILE] [--out DIR] [--json]`` replays the
recorded telemetry through the real flight service (:mod:`companion.replay.replay`) and compares
the setpoints it would send with the recorded ones (:mod:`companion.replay.compare`).
``companion replay FLIGHT --into-plant [--scenario S]`` feeds the recorded setpoint stream open
loop into a fresh plant and compares its response with the recorded telemetry
(:mod:`companion.replay.into_plant`). docs/replay.md says how both work.

Exit status: 0 replayed (whatever it found); 2 the flight cannot be read (a truncated, corrupt or
non-tlog file, a folder without a flight: one line naming the file, and for a tlog the byte
offset where it breaks), or a configuration mistake; 1 anything else that went wrong.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys

EXIT_BAD_INPUT = 2


def build_parser() -> argparse.ArgumentParser:
    from companion.cliargs import positive as _positive      # the command line's own check of a positive number

    p = argparse.ArgumentParser(
        prog="companion replay",
        description="Replay a recorded flight (a flight-log folder of companion fly, or its "
                    "flight.tlog): its telemetry, on its recorded arrival times on a virtual clock, "
                    "drives the flight service again, and the setpoints it sends are compared with "
                    "the recorded ones. Never opens a link to a vehicle. With --into-plant: the "
                    "recorded setpoints, open loop, into a fresh plant.")
    p.add_argument("flight", metavar="FLIGHT", help="flight-log folder or its flight.tlog")
    p.add_argument("--controller", default=None, metavar="NAME|FILE",
                   help="gain file to replay with [the one meta.json names]")
    p.add_argument("--config", default=None, metavar="FILE",
                   help="service settings to replay with [the ones meta.json holds]")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="write the figures (recorded against replayed) and replay.json here")
    p.add_argument("--json", action="store_true",
                   help="the last line of stdout is the result as one JSON object")
    p.add_argument("--threshold-rad", type=_positive, default=1e-3, metavar="RAD",
                   help="quaternion angle that counts as a divergence [%(default)s]")
    p.add_argument("--threshold-thrust", type=_positive, default=1e-3, metavar="X",
                   help="thrust difference that counts as a divergence [%(default)s]")
    p.add_argument("--threshold-rate", type=_positive, default=1e-2, metavar="RAD_S",
                   help="body-rate difference that counts as a divergence [%(default)s]")
    p.add_argument("--into-plant", action="store_true",
                   help="feed the recorded setpoints open loop into a fresh plant instead")
    p.add_argument("--scenario", default=None, metavar="NAME|FILE",
                   help="plant scenario for --into-plant [the flight's own; px4-sih for a flight "
                        "on another vehicle]")
    p.add_argument("--window", type=_positive, default=1.0, metavar="S",
                   help="--into-plant: length of the re-anchored divergence windows [%(default)s s]")
    return p


def _fmt(x, unit: str = "", digits: int = 3) -> str:
    return "-" if x is None else f"{x:.{digits}e}{unit}"


def result_json(run, cmp) -> dict:
    """The ``--json`` object (exactly the keys docs/replay.md lists)."""
    return {"log": str(run.rec.dir), "setpoints": cmp.n,
            "max_quat_angle_rad": cmp.max_quat_angle_rad, "max_thrust_diff": cmp.max_thrust_diff,
            "max_rate_diff_rad_s": cmp.max_rate_diff_rad_s,
            "first_divergence_s": cmp.first_divergence_s, "failsafes": run.failsafes,
            "config": run.provenance.as_dict()}


def format_text(run, cmp) -> str:
    prov = run.provenance
    lines = [f"replay of {run.rec.dir}",
             f"settings: {prov.settings}" + (" (the flight's own)" if prov.settings.endswith("meta.json")
                                              else " (--config)"),
             f"controller: {prov.controller} ({prov.gains_file}; from {prov.controller_from})",
             f"trajectory {prov.trajectory}, vehicle {prov.vehicle}",
             f"setpoints compared: {cmp.n} (recorded {cmp.n_recorded}, replayed {cmp.n_replayed})",
             f"{'':22s}{'max':>12s}{'RMS':>12s}",
             f"{'quaternion angle rad':22s}{_fmt(cmp.max_quat_angle_rad):>12s}{_fmt(cmp.rms_quat_angle_rad):>12s}",
             f"{'thrust':22s}{_fmt(cmp.max_thrust_diff):>12s}{_fmt(cmp.rms_thrust_diff):>12s}",
             f"{'body rates rad/s':22s}" + (f"{_fmt(cmp.max_rate_diff_rad_s):>12s}{_fmt(cmp.rms_rate_diff_rad_s):>12s}"
                                           if cmp.max_rate_diff_rad_s is not None else "    not sent")]
    th = cmp.thresholds
    if cmp.first_divergence_s is None:
        lines.append(f"no divergence (thresholds {th.quat_angle_rad:g} rad, thrust {th.thrust:g}, "
                     f"{th.rate_rad_s:g} rad/s)")
    else:
        i = cmp.first_divergence_index
        lines.append(f"first divergence at t_loop {cmp.first_divergence_s:.2f} s (setpoint {i + 1}: "
                     f"{cmp.angle_rad[i]:.3e} rad, thrust {cmp.thrust_diff[i]:.3e})")
    lines.append("failsafes in the replay: " + (", ".join(
        f"{f['failsafe']} ({f['phase']})" for f in run.failsafes) or "none"))
    lines.extend(f"note: {n}" for n in run.notes)
    return "\n".join(lines)


def main(argv: list[str]) -> int:
    from companion.config import ConfigError
    from companion.replay.recording import FlightError
    from companion.replay.tlog import TlogError

    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:
        return int(e.code) if isinstance(e.code, int) else EXIT_BAD_INPUT
    try:
        if args.into_plant:
            from companion.replay import into_plant
            return into_plant.run(args)
        return _replay(args)
    except (TlogError, FlightError, ConfigError) as exc:
        print(str(exc), file=sys.stderr)
        return EXIT_BAD_INPUT
    except Exception as exc:        # a bug: one line, not a traceback, and a non-zero status
        print(f"companion replay: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1


def _replay(args) -> int:
    from companion.replay import compare as cp
    from companion.replay.recording import load_flight
    from companion.replay.replay import replay

    rec = load_flight(args.flight)
    run = replay(rec, controller=args.controller, config_file=args.config)
    recorded = [(t.tau, t.msg.fields) for t in run.tl.sent]
    th = cp.Thresholds(args.threshold_rad, args.threshold_thrust, args.threshold_rate)
    cmp = cp.compare(recorded, run.sent, run.tl.step_s, th)
    text = format_text(run, cmp)
    result = result_json(run, cmp)
    if args.out:
        from pathlib import Path
        out = Path(args.out)
        files = cp.plot(cmp, out, title=f"replay of {rec.dir.name} ({run.provenance.controller})")
        full = dict(result, rms_quat_angle_rad=cmp.rms_quat_angle_rad, rms_thrust_diff=cmp.rms_thrust_diff,
                    rms_rate_diff_rad_s=cmp.rms_rate_diff_rad_s, recorded=cmp.n_recorded,
                    replayed=cmp.n_replayed, thresholds=dataclasses.asdict(th),
                    notes=run.notes)
        (out / "replay.json").write_text(json.dumps(full, indent=2) + "\n", encoding="utf-8")
        text += "\nfigures: " + ", ".join(str(f) for f in files)
    print(text, file=sys.stderr if args.json else sys.stdout, flush=True)
    if args.json:
        print(json.dumps(result), flush=True)
    return 0
