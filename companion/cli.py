"""The ``companion`` command: ``sim``, ``compare``, ``report``, ``bench``, ``plant`` and ``fly``.

- ``companion sim``: one closed-loop simulation (``companion.core.simulate``) of a trajectory, a
  vehicle, a controller (gain file) and a disturbance; prints eq. 22's IAE per axis, the RMS and the
  maximum error; with ``--out DIR`` writes ``log.csv`` (one row per control step), ``run.json``
  (the seed, the inputs, the metrics) and the Fig. 4-16 analogues.
- ``companion compare``: the same scenario and seed for several controllers; the Table 2 analogue
  and the ratio of the totals (last / first).
- ``companion report DIR``: redraws the figures from a log directory (a sim's or a flight's).
- ``companion bench [step|sim|plant|fly|all]``: timings (``companion/bench.py``).
- ``companion plant ...``: replaces this process with ``python -m hil ...`` (the plant is a
  separate program; nothing in ``companion`` imports ``hil``).
- ``companion fly ...``: the flight service's (``companion.service.cli_fly``), offered when that
  module exists and imported only when it is used, so ``companion sim`` never imports mavsdk.

Exit status: 0 success; 2 a user's mistake (bad option, bad or missing configuration file: one
message on stderr naming the file, the key and what is allowed, no traceback); 1 a run that failed
(e.g. the simulated vehicle diverged); 130 interrupted.
"""
from __future__ import annotations

import argparse
import importlib
import importlib.util
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from companion import config
from companion.config import ConfigError
from companion.cliargs import (PAPER_TABLE_2, jsonable, load_for_args as _load,  # noqa: F401
                               count as _count, positive as _positive, seed as _seed)
from companion.scenario import (PHYSICS_HZ_DEFAULT, Scenario, UsageError,  # noqa: F401
                                load_scenario, run_scenario)

AXES = ("x", "y", "z")
DEFAULTS = {"trajectory": "spiral-paper", "vehicle": "paper", "controller": "fopid-splane",
            "disturbance": "paper"}
COMPARE_DEFAULT = "fopid,fopid-splane"
#: the paper's Table 2 (its printed FOPID sum 222.72 is a typo for 332.72; paper-notes.md)
FLY_MODULE = "companion.service.cli_fly"
BENCH_FLY_MODULE = "companion.service.bench_fly"


# ------------------------------------------------------------------------------------------------
# Results: metrics, summary object, tables
# ------------------------------------------------------------------------------------------------

def _f(x) -> float:
    return float(x)


def metrics_of(t, p_ref, p, window_s=None) -> dict:
    """eq. 22 IAE per axis and total, RMS and max |error| per axis (companion.core.metrics),
    over the whole run or the samples in ``window_s``; rows with a non-finite value are left out."""
    from companion.core import metrics

    t, p_ref, p = np.asarray(t, float), np.asarray(p_ref, float), np.asarray(p, float)
    ok = np.isfinite(t) & np.isfinite(p_ref).all(axis=1) & np.isfinite(p).all(axis=1)
    if not ok.all():                # a flight log's rows before the first fix, or a cut row
        t, p_ref, p = t[ok], p_ref[ok], p[ok]
    m = metrics.tracking_metrics(t, p_ref, p, window_s)
    return {"iae": {**{a: _f(m.iae[k]) for k, a in enumerate(AXES)}, "total": _f(m.iae_total)},
            "rms": {a: _f(m.rms[k]) for k, a in enumerate(AXES)},
            "max": {a: _f(m.max_abs[k]) for k, a in enumerate(AXES)}}


def summary(scenario: Scenario, result, *, seed: int, wall_s: float) -> dict:
    """The JSON object of one run (``sim --json``; an item of ``compare --json``)."""
    t = result.t
    m = metrics_of(t, result.p_ref, result.p)
    out = {"trajectory": scenario.trajectory_name, "vehicle": scenario.vehicle_name,
           "controller": scenario.controller_name, "disturbance": scenario.disturbance_name,
           **m, "sim_s": _f(t[-1] - t[0]) if len(t) else 0.0, "wall_s": wall_s, "seed": seed}
    window = config.disturbance_window(scenario.disturbance_spec)
    if window is not None and np.count_nonzero((t >= window[0]) & (t <= window[1])) >= 2:
        w = metrics_of(t, result.p_ref, result.p, window)
        out["disturbance_window"] = {"t_s": list(window), "iae": w["iae"]}
    return out


def format_metrics_table(s: dict) -> str:
    lines = [f"{'axis':<6}{'IAE (m s)':>12}{'RMS (m)':>11}{'max (m)':>11}"]
    for a in AXES:
        lines.append(f"{a:<6}{s['iae'][a]:>12.3f}{s['rms'][a]:>11.3f}{s['max'][a]:>11.3f}")
    lines.append(f"{'total':<6}{s['iae']['total']:>12.3f}")
    return "\n".join(lines)


def format_compare_table(results: list[dict]) -> str:
    width = max([len("controller")] + [len(r["controller"]) for r in results]) + 2
    lines = ["IAE per axis, eq. 22 (m s); the paper's Table 2 analogue",
             f"{'controller':<{width}}{'Q_x':>11}{'Q_y':>11}{'Q_z':>11}{'sum':>11}"]
    for r in results:
        q = r["iae"]
        lines.append(f"{r['controller']:<{width}}{q['x']:>11.3f}{q['y']:>11.3f}{q['z']:>11.3f}"
                     f"{q['total']:>11.3f}")
    return "\n".join(lines)


# ------------------------------------------------------------------------------------------------
# Progress bar (stderr, only on a terminal, never in --json mode)
# ------------------------------------------------------------------------------------------------

class ProgressBar:
    """``progress(fraction)`` callback drawing ``[#####.....]  42 %`` on stderr."""

    def __init__(self, label: str, stream=None, width: int = 30):
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.width = width
        self._last = -1

    def __call__(self, fraction: float) -> None:
        pct = int(max(0.0, min(1.0, float(fraction))) * 100)
        if pct == self._last:
            return
        self._last = pct
        n = pct * self.width // 100
        self.stream.write(f"\r{self.label} [{'#' * n}{'.' * (self.width - n)}] {pct:3d} %")
        self.stream.flush()

    def close(self) -> None:
        if self._last >= 0:
            self.stream.write("\n")
            self.stream.flush()


def _progress_for(args, label: str):
    if getattr(args, "json", False) or not sys.stderr.isatty():
        return None
    return ProgressBar(label)


# ------------------------------------------------------------------------------------------------
# Writing a run directory
# ------------------------------------------------------------------------------------------------

def write_run(out_dir: Path, scenario: Scenario, result, s: dict | None, *, argv: list[str],
              seed: int, settings: dict, figures: bool = True,
              diverged: str | None = None) -> list[Path]:
    """``log.csv`` + ``run.json`` (+ the figures) of one run into ``out_dir``.

    ``run.json`` records everything needed to replay the run: the command, the seed (and the
    disturbance's per-section seeds), every input file's path and checked content, the rates, the
    metrics, the versions. Non-finite numbers are written as the strings "inf", "-inf", "nan".
    """
    from companion import report

    out_dir.mkdir(parents=True, exist_ok=True)
    cols = report.sim_columns(result)
    written = [report.write_csv(out_dir / report.LOG_NAME, cols)]
    window = config.disturbance_window(scenario.disturbance_spec)
    meta = {"kind": "sim", "label": scenario.controller_name, "seed": seed,
            "command": ["companion", *argv], "settings": settings, "inputs": scenario.inputs(),
            "disturbance": getattr(result, "disturbance", {}),
            "disturbance_window_s": list(window) if window else None,
            "off_grid_steps": getattr(result, "off_grid_steps", {}),
            "rows": int(len(result.t)), "versions": _versions()}
    if s is not None:
        meta["summary"] = s
    if diverged is not None:
        meta["diverged"] = diverged
    meta_path = out_dir / "run.json"
    meta_path.write_text(json.dumps(jsonable(meta), indent=2) + "\n", encoding="utf-8")
    written.append(meta_path)
    if figures and len(result.t) >= 2:
        run = report.run_from_columns(scenario.controller_name, cols)
        written += report.draw_figures(out_dir, [run], disturbance_s=window)
    return written





def _versions() -> dict:
    """Python and numpy versions and, when run from a git checkout, its commit."""
    import platform

    commit = None
    try:
        proc = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(__file__).resolve().parent,
                              capture_output=True, text=True, timeout=5)
        if proc.returncode == 0:
            commit = proc.stdout.strip()
    except (OSError, subprocess.SubprocessError):
        pass
    return {"git_commit": commit, "python": platform.python_version(), "numpy": np.__version__}


# ------------------------------------------------------------------------------------------------
# Subcommands
# ------------------------------------------------------------------------------------------------

def _settings(args) -> dict:
    out = {"duration_s": args.duration, "rate_pos_hz": args.rate_pos_hz,
           "rate_att_hz": args.rate_att_hz, "physics_hz": args.physics_hz}
    fo = _force_observer(args)
    if fo is not None:
        out["force_observer"] = fo.as_dict()
    return out


def _force_observer(args):
    """``sim --force-observer on``: the observer with configs/companion.yaml's parameters
    (``outer_loop.force_observer``); None (the paper's loop) otherwise, and always for compare."""
    if getattr(args, "force_observer", "off") != "on":
        return None
    from companion.service import settings as st
    return st.force_observer(st.load(), "on")


class Diverged(Exception):
    """A run stopped because the simulated vehicle diverged (exit status 1)."""

    def __init__(self, label: str, error: Exception, partial):
        self.label, self.error, self.partial = label, error, partial
        super().__init__(f"{label}: {error}")


def _simulate_one(args, scenario: Scenario, label: str):
    """Run one scenario with a progress bar on a terminal; (result, summary)."""
    from companion.core.simulate import SimulationDiverged

    bar = _progress_for(args, label)
    t0 = time.perf_counter()
    try:
        result = run_scenario(scenario, duration_s=args.duration, seed=args.seed, progress=bar,
                              force_observer=_force_observer(args))
    except SimulationDiverged as e:
        raise Diverged(scenario.controller_name, e, e.partial) from None
    finally:
        if bar is not None:
            bar.close()
    wall_s = time.perf_counter() - t0
    return result, summary(scenario, result, seed=args.seed, wall_s=wall_s)


def _report_divergence(args, argv, scenario: Scenario, e: Diverged, out_dir: Path | None) -> int:
    print(f"companion: {scenario.trajectory_name} / {scenario.vehicle_name} / {e}",
          file=sys.stderr)
    if out_dir is not None and e.partial is not None and len(e.partial.t) >= 1:
        write_run(out_dir, scenario, e.partial, None, argv=argv, seed=args.seed,
                  settings=_settings(args), diverged=str(e.error))
        print(f"companion: the run up to the divergence is in {out_dir}", file=sys.stderr)
    return 1


def cmd_sim(args, argv) -> int:
    scenario = _load(args, args.controller)
    out_dir = Path(args.out) if args.out is not None else None
    try:
        result, s = _simulate_one(args, scenario, f"sim {scenario.controller_name}")
    except Diverged as e:
        return _report_divergence(args, argv, scenario, e, out_dir)
    if out_dir is not None:
        write_run(out_dir, scenario, result, s, argv=argv, seed=args.seed,
                  settings=_settings(args))
    out = sys.stderr if args.json else sys.stdout
    print(f"{s['trajectory']} / {s['vehicle']} / {s['controller']} / {s['disturbance']}: "
          f"{s['sim_s']:.2f} s simulated in {s['wall_s']:.2f} s (seed {s['seed']})", file=out)
    print(format_metrics_table(s), file=out)
    if "disturbance_window" in s:
        w = s["disturbance_window"]
        print(f"IAE in the disturbance window {w['t_s'][0]:g}-{w['t_s'][1]:g} s: "
              f"{w['iae']['total']:.3f} m s", file=out)
    if out_dir is not None:
        print(f"log.csv, run.json and figures in {out_dir}", file=out)
    if args.json:
        print(json.dumps(jsonable(s)))
    return 0


def cmd_compare(args, argv) -> int:
    from companion import report

    if args.sweep is not None:                    # the same scenario over a set of vehicles
        from companion import sweep
        return sweep.run(args, argv)

    names = [c.strip() for c in args.controllers.split(",") if c.strip()]
    if len(names) < 2:
        raise UsageError(f"--controllers: at least two gain presets or files separated by commas, "
                         f"got {args.controllers!r}")
    scenarios = [_load(args, c) for c in names]
    labels = [sc.controller_name for sc in scenarios]
    if len(set(labels)) != len(labels):
        raise UsageError(f"--controllers: each controller once, got {args.controllers!r}")
    out_dir = Path(args.out) if args.out is not None else None
    out = sys.stderr if args.json else sys.stdout
    results, runs = [], []
    for sc in scenarios:
        try:
            result, s = _simulate_one(args, sc, f"compare {sc.controller_name}")
        except Diverged as e:
            return _report_divergence(args, argv, sc, e,
                                      out_dir / sc.controller_name if out_dir else None)
        results.append(s)
        if out_dir is not None:
            write_run(out_dir / sc.controller_name, sc, result, s, argv=argv, seed=args.seed,
                      settings=_settings(args), figures=False)
            runs.append(report.run_from_columns(sc.controller_name, report.sim_columns(result)))
    first, last = results[0]["iae"]["total"], results[-1]["iae"]["total"]
    ratio = last / first if first > 0 else math.inf
    sc0 = scenarios[0]
    print(f"{sc0.trajectory_name} / {sc0.vehicle_name} / {sc0.disturbance_name}, "
          f"{results[0]['sim_s']:.2f} s, seed {args.seed}", file=out)
    print(format_compare_table(results), file=out)
    print(f"ratio of the sums {labels[-1]} / {labels[0]}: {ratio:.3f}", file=out)
    if sc0.trajectory_name == "spiral-paper":
        print(PAPER_TABLE_2, file=out)
    if out_dir is not None:
        report.draw_figures(out_dir, runs,
                            disturbance_s=config.disturbance_window(sc0.disturbance_spec))
        print(f"a log per controller and the overlaid figures in {out_dir}", file=out)
    if args.json:
        print(json.dumps(jsonable({"results": results, "ratio_total": ratio, "seed": args.seed})))
    return 0


def _log_dirs(directory: Path) -> list[Path]:
    from companion import report

    if report.find_log(directory) is not None:
        return [directory]
    return sorted(p for p in directory.iterdir() if p.is_dir() and report.find_log(p) is not None)


def cmd_report(args, argv) -> int:
    """Redraw the figures (and print the metrics) from a log directory or a compare directory."""
    from companion import report

    directory = Path(args.directory)
    if not directory.is_dir():
        raise UsageError(f"{directory}: a directory holding {' or '.join(report.LOG_NAMES)} (or "
                         f"sub-directories that do), got no such directory")
    dirs = _log_dirs(directory)
    if not dirs:
        raise UsageError(f"{directory}: a directory holding {' or '.join(report.LOG_NAMES)} (or "
                         f"sub-directories that do), got none there")
    runs, window, rows = [], None, []
    for d in dirs:
        meta = {}
        if (d / "run.json").is_file():
            try:
                meta = json.loads((d / "run.json").read_text(encoding="utf-8"))
            except json.JSONDecodeError as e:
                raise UsageError(f"{d / 'run.json'}: valid JSON, got {e.msg} at line {e.lineno}") \
                    from None
        log = report.find_log(d)
        try:
            cols = report.read_csv(log)
            run = report.run_from_columns(str(meta.get("label") or d.name), cols)
        except (KeyError, ValueError) as e:
            raise UsageError(f"{log}: {e.args[0] if e.args else e}") from None
        if len(run.t) < 2:
            raise UsageError(f"{log}: at least two rows, got {len(run.t)}")
        runs.append(run)
        if window is None and "disturbance_window_s" in meta:
            window = meta["disturbance_window_s"]
        m = metrics_of(run.t, run.p_ref, run.p)
        rows.append({"controller": run.label, **m})
    if window is None:
        window = args.window if args.window is not None else (15.0, 20.0)
    out_dir = Path(args.out) if args.out else directory
    files = report.draw_figures(out_dir, runs, initial_s=args.initial,
                                disturbance_s=tuple(window) if window else None)
    if len(rows) == 1:
        print(format_metrics_table(rows[0]))
    else:
        print(format_compare_table(rows))
    print(f"{len(files)} figures in {out_dir}")
    return 0


def cmd_bench(args, argv) -> int:
    from companion import bench

    if args.what == "faults":        # the fault matrix (minutes, real time): its own table
        return importlib.import_module("companion.bench_faults").run(args)
    if args.what is None:               # companion bench [--quick]: the summary object
        r = bench.bench_summary(quick=args.quick, controller=args.controller)
        print(json.dumps(jsonable(r)) if args.json else bench.format_summary(r))
        return 0
    if args.what == "step":
        r = bench.bench_step([args.controller] if args.controller else None,
                             n=2000 if args.quick else 5000)
        print(json.dumps(jsonable(r)) if args.json else bench.format_step(r))
        return 0
    which = ["sim", "plant", "fly"] if args.what == "all" else [args.what]
    results = {}
    for w in which:
        if w == "sim":
            r = bench.bench_sim(repeat=args.repeat, duration_s=args.duration, seed=args.seed)
            if not args.json:
                print(bench.format_sim(r))
        elif w == "plant":
            try:
                r = bench.bench_plant(args.repeat)
            except (RuntimeError, OSError, subprocess.SubprocessError) as e:
                print(f"companion: bench plant: {e}", file=sys.stderr)
                return 1
            if not args.json:
                print("plant bench:", json.dumps(jsonable(r), indent=2))
        else:
            if importlib.util.find_spec(BENCH_FLY_MODULE) is None:
                why = f"needs {BENCH_FLY_MODULE}, which this installation does not have"
                if args.what != "all":
                    raise UsageError(f"bench fly: {why}")
                results[w] = {"bench": "fly", "skipped": why}
                if not args.json:
                    print(f"fly bench: skipped ({why})")
                continue
            mod = importlib.import_module(BENCH_FLY_MODULE)
            r = mod.run(args)
            if isinstance(r, int) and not isinstance(r, bool):
                # the service's bench printed its own report and returned an exit status
                if r != 0 or len(which) == 1:
                    return r
                r = {"bench": "fly", "status": r}
            elif not args.json:
                print("fly bench:", json.dumps(jsonable(r), indent=2))
        results[w] = r
    if args.json:
        obj = results[which[0]] if len(which) == 1 else {"results": results}
        print(json.dumps(jsonable(obj)))
    return 0


# ------------------------------------------------------------------------------------------------
# Parser
# ------------------------------------------------------------------------------------------------

def _window(text: str) -> tuple[float, float]:
    lo, sep, hi = text.partition(",")
    try:
        a, b = float(lo), float(hi)
    except ValueError:
        a = b = math.nan
    if not sep or not (0 <= a < b):
        raise argparse.ArgumentTypeError(f"START,END in seconds with 0 <= START < END, got {text!r}")
    return a, b


def _scenario_options(p: argparse.ArgumentParser, controllers: bool) -> None:
    p.add_argument("--trajectory", default=DEFAULTS["trajectory"],
                   help="trajectory preset (configs/trajectories) or YAML path "
                        "[%(default)s]")
    p.add_argument("--vehicle", default=DEFAULTS["vehicle"],
                   help="vehicle preset (configs/vehicles) or YAML path [%(default)s]")
    if controllers:
        p.add_argument("--controllers", default=COMPARE_DEFAULT,
                       help="gain presets (configs/gains) or YAML paths, comma-separated "
                            "[%(default)s]")
    else:
        p.add_argument("--controller", default=DEFAULTS["controller"],
                       help="gain preset (configs/gains) or YAML path [%(default)s]")
    p.add_argument("--disturbance", default=DEFAULTS["disturbance"],
                   help="disturbance preset (configs/disturbances) or YAML path [%(default)s]")
    p.add_argument("--duration", type=_positive, default=None, metavar="S",
                   help="simulated seconds [the trajectory's duration]")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="write log.csv, run.json and the figures here")
    p.add_argument("--seed", type=_seed, default=0, help="noise seed, recorded [%(default)s]")
    p.add_argument("--json", action="store_true",
                   help="the last line of stdout is one JSON object (tables go to stderr)")
    p.add_argument("--rate-pos-hz", type=_positive, default=None,
                   help="position loop rate [the gain file's, else simulate's default]")
    p.add_argument("--rate-att-hz", type=_positive, default=None,
                   help="attitude loop rate [the gain file's, else simulate's default]")
    p.add_argument("--physics-hz", type=_positive, default=None,
                   help="physics (RK4) rate [simulate's default]")


def _fly_available() -> bool:
    try:
        return importlib.util.find_spec(FLY_MODULE) is not None
    except ModuleNotFoundError:
        return False


def build_parser(load_fly: bool = False) -> argparse.ArgumentParser:
    """The argument parser. ``load_fly``: import the flight service's parser (``fly`` was asked
    for); otherwise ``fly`` is listed, when available, without importing anything of it."""
    parser = argparse.ArgumentParser(
        prog="companion",
        description="Offboard companion for PX4/ArduPilot quadrotors: quaternion fractional-order "
                    "S-plane trajectory tracking. Presets live in "
                    f"{config.CONFIG_DIR} (COMPANION_CONFIG_DIR overrides).")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    p = sub.add_parser("sim", help="simulate one controller on a trajectory",
                       description="Closed-loop simulation; prints IAE (eq. 22), RMS and max error.")
    _scenario_options(p, controllers=False)
    p.add_argument("--force-observer", choices=("on", "off"), default="off",
                   help="feed forward the external-force observer's estimate (not the paper's "
                        "loop; parameters: configs/companion.yaml outer_loop.force_observer) [off]")

    p = sub.add_parser("compare", help="the same scenario and seed for several controllers",
                       description="Table 2 analogue: IAE per axis for each controller and the "
                                   "ratio of the sums (last / first).")
    _scenario_options(p, controllers=True)
    from companion import sweep
    sweep.add_arguments(p)

    p = sub.add_parser("report", help="redraw the figures from a log directory",
                       description="Redraw Figs. 4-16 from DIR/log.csv (a sim's or a flight's) or "
                                   "from DIR/*/log.csv (a compare run, overlaid).")
    p.add_argument("directory", metavar="DIR")
    p.add_argument("--out", default=None, metavar="DIR", help="write the figures here [DIR]")
    p.add_argument("--initial", type=_positive, default=3.0, metavar="S",
                   help="length of the initial close-up [%(default)s s]")
    p.add_argument("--window", type=_window, default=None, metavar="START,END",
                   help="disturbance close-up when run.json does not say [15,20]")

    p = sub.add_parser("bench", help="time the control step, the simulator, the plant or a flight",
                       description="Median wall time of N runs, with the machine it ran on. "
                                   "Without WHAT: the summary (control step, simulator and plant "
                                   "speed, and with a flight loop jitter and memory).")
    p.add_argument("what", nargs="?", choices=("step", "sim", "plant", "fly", "faults", "all"), default=None)
    p.add_argument("--controller", default=None, metavar="NAME|FILE",
                   help="bench step / the summary: this gain preset or file only "
                        "[step: every shipped one; summary: companion.yaml's]")
    p.add_argument("--quick", action="store_true",
                   help="the summary without the real-time flights (under a minute)")
    p.add_argument("--repeat", type=_count, default=3, metavar="N", help="runs [%(default)s]")
    p.add_argument("--duration", type=_positive, default=None, metavar="S",
                   help="simulated seconds for bench sim [the full 40 s]")
    p.add_argument("--seed", type=_seed, default=0)
    p.add_argument("--json", action="store_true", help="the last line of stdout is JSON")

    sub.add_parser("plant", help="run the MAVLink software plant (python -m hil ...)",
                   add_help=False)
    sub.add_parser("tune", help="design the gain files of a vehicle (docs/tuning.md; "
                                "companion tune --help)", add_help=False)
    sub.add_parser("replay", help="replay a recorded flight through the service or into the "
                                  "plant (docs/replay.md; companion replay --help)", add_help=False)
    sub.add_parser("fidelity", help="the plant against recorded PX4 SITL flights "
                                    "(companion fidelity --help)", add_help=False)

    if load_fly:
        mod = importlib.import_module(FLY_MODULE)
        mod.add_parser(sub)
    elif _fly_available():
        sub.add_parser("fly", help="fly a trajectory on a vehicle over MAVSDK "
                                   "(companion fly --help)", add_help=False)
    return parser


def exec_plant(args: list[str]) -> int:
    """Replace this process with ``python -m hil ARGS`` (does not return on success)."""
    cmd = [sys.executable, "-m", "hil", *args]
    sys.stdout.flush()
    sys.stderr.flush()
    os.execv(sys.executable, cmd)
    return 1  # pragma: no cover - execv does not return


_COMMANDS = {"sim": cmd_sim, "compare": cmd_compare, "report": cmd_report, "bench": cmd_bench}


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``companion`` / ``python -m companion``; returns the exit status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "plant":
        return exec_plant(argv[1:])
    if argv and argv[0] == "replay":
        from companion.replay import cli as replay_cli  # loaded only when asked for
        return int(replay_cli.main(argv[1:]))
    if argv and argv[0] == "fidelity":
        from companion import fidelity  # pyulog and the plant replays: only loaded when asked for
        return int(fidelity.main(argv[1:]))
    if argv and argv[0] == "tune":
        from companion import tune  # the gain-design tool: only loaded when asked for
        try:
            return int(tune.main(argv[1:]))
        except ConfigError as e:
            print(str(e), file=sys.stderr)
            return 2
    try:
        wants_fly = bool(argv) and argv[0] == "fly"
        if wants_fly and not _fly_available():
            print(f"companion: fly needs {FLY_MODULE}, which this installation does not have",
                  file=sys.stderr)
            return 2
        parser = build_parser(load_fly=wants_fly)
        try:
            args = parser.parse_args(argv)
        except SystemExit as e:          # argparse: --help (0) or a usage error (2)
            return int(e.code) if isinstance(e.code, int) else 2
        if args.command == "fly":
            mod = importlib.import_module(FLY_MODULE)
            return int(mod.run(args))
        return _COMMANDS[args.command](args, argv)
    except ConfigError as e:
        print(str(e), file=sys.stderr)
        return 2
    except UsageError as e:
        print(f"companion: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("companion: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
