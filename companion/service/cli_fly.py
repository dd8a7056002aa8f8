"""``companion fly``: fly a trajectory with the paper's controller on a real or simulated vehicle.

Builds the outer loop of Fig. 2 (``companion.core.position_loop`` around the eq. 15-18 controller
of a gain file) and hands it to the flight service (:mod:`companion.service.service`). With no
``--connect`` (and no ``connection.url`` in the settings) it starts the bundled MAVLink plant on
free loopback ports as a child process, says plainly that the vehicle is simulated, and stops it
with the flight.

Exit status: 0 flown (or stopped by SIGTERM/SIGINT); 1 an error (connection, a refused command,
an exception in the loop); 2 a configuration or usage mistake; 3 a failsafe ended the flight
(vehicle in HOLD); 4 the vehicle left OFFBOARD (the pilot or the autopilot took over); 5 the
autopilot's heartbeat was lost; 6 refused: the vehicle was already armed (e.g. this service was
restarted mid-flight by its watchdog: it does not take a vehicle it did not arm), or an earlier
flight attempt left its marker (see ``--attempt-marker``; ``--clear-attempt`` clears it).
"""
from __future__ import annotations

import argparse
import asyncio
import contextlib
import dataclasses
import json
import math
import signal
import sys
import time
from pathlib import Path

import numpy as np

from companion import config
from companion.config import ConfigError
from companion.service.clock import perf_s
from companion.service.model import GcPauses, process_usage, usage_now
from companion.service.marker import ATTEMPT_MARKER_NAME, attempt_marker_path
from companion.service.summary import flight_metrics, format_summary, nulls as _nulls

EXIT_CONFIG = 2


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "fly", help="fly a trajectory on a vehicle over MAVSDK (simulated unless --connect)",
        description="Offboard flight: connect, take off, fly a smooth transition and the "
                    "trajectory with the FOPID-S-plane outer loop streaming attitude quaternion + "
                    "thrust, then hold, land and disarm. Without --connect it flies the bundled "
                    "simulated vehicle.")
    p.add_argument("--trajectory", default=None, metavar="NAME|FILE",
                   help="configs/trajectories preset or a YAML path [companion.yaml: trajectory]")
    p.add_argument("--connect", default=None, metavar="URL",
                   help="autopilot address, e.g. serial:///dev/serial0:921600 or "
                        "udpin://0.0.0.0:14540 [companion.yaml: connection.url; empty: simulated]")
    p.add_argument("--config", default=None, metavar="FILE",
                   help="service settings [configs/companion.yaml]")
    p.add_argument("--controller", default=None, metavar="NAME|FILE",
                   help="gain file [companion.yaml: controller]")
    p.add_argument("--vehicle", default=None, metavar="NAME|FILE",
                   help="vehicle file [companion.yaml: vehicle]")
    p.add_argument("--log-dir", default=None, metavar="DIR",
                   help="flight log root; each flight gets DIR/<UTC start time>/ [companion.yaml: log.dir]")
    p.add_argument("--duration", type=_positive, default=None, metavar="S",
                   help="fly only the first S seconds of the trajectory")
    p.add_argument("--inner-loop", choices=("autopilot", "companion"), default=None,
                   help="autopilot: stream attitude + thrust; companion: run the paper's quaternion "
                        "attitude loop here and stream body rates + thrust")
    p.add_argument("--rate-hz", type=_rate, default=None, metavar="HZ",
                   help="control rate, 20-250 Hz [companion.yaml: rates.control_hz]")
    p.add_argument("--sync", choices=("telemetry", "timer"), default=None,
                   help="telemetry: each control tick driven by the driving message's arrival "
                        "(the timer its fallback); timer: a fixed-rate deadline "
                        "[companion.yaml: loop.sync]")
    p.add_argument("--setpoints", choices=("attitude", "position"), default="attitude",
                   help="attitude: the companion's controller flies (quaternion + thrust); "
                        "position: the autopilot's own position controller is given the "
                        "trajectory's p, v, a (the baseline of `companion bench fly`)")
    p.add_argument("--lag-compensation", choices=("on", "off"), default=None,
                   help="predict and lead the autopilot's attitude lag "
                        "[companion.yaml: outer_loop.lag_compensation.enabled]")
    p.add_argument("--scenario", default=None, metavar="NAME|FILE",
                   help="bundled plant's scenario [companion.yaml: connection.plant_scenario]")
    p.add_argument("--force-observer", choices=("on", "off"), default=None,
                   help="feed forward the estimated unmodelled force (drag, wind, mass) "
                        "[companion.yaml: outer_loop.force_observer.enabled]")
    p.add_argument("--velocity-blend", choices=("on", "off"), default=None,
                   help="make the error rate of the position's own rate below 1 / tau_s "
                        "[companion.yaml: outer_loop.velocity_blend.enabled]")
    p.add_argument("--delay-schedule", choices=("on", "off"), default=None,
                   help="time-scale the law's bandwidth by the link's identified round trip "
                        "[companion.yaml: outer_loop.delay_schedule.enabled]")
    p.add_argument("--json", action="store_true",
                   help="the last line of stdout is the summary as one JSON object")
    p.add_argument("--attempt-marker", default=None, metavar="FILE",
                   help="flight-attempt marker: written before arming, removed after a clean "
                        "landing; while it exists the service refuses to arm (exit 6) "
                        f"[$STATE_DIRECTORY/{ATTEMPT_MARKER_NAME} under systemd, else none]")
    p.add_argument("--clear-attempt", action="store_true",
                   help="remove the flight-attempt marker (after checking the vehicle) and exit")
    return p


def clear_attempt(args) -> int:
    path = Path(attempt_marker_path(args, for_clearing=True))
    try:
        text = path.read_text(errors="replace").strip()
        path.unlink()
    except FileNotFoundError:
        print(f"companion fly: no flight-attempt marker at {path}", file=sys.stderr)
        return 0
    except OSError as exc:
        print(f"companion fly: cannot remove {path}: {exc}", file=sys.stderr)
        return 1
    print(f"companion fly: flight-attempt marker {path} removed ({text})", file=sys.stderr)
    return 0


def _positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"a positive number of seconds, got {text!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"a positive number of seconds, got {text!r}")
    return v


def _rate(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"a rate in Hz between 20 and 250, got {text!r}") from None
    if not 20.0 <= v <= 250.0:
        raise argparse.ArgumentTypeError(f"a rate in Hz between 20 and 250, got {text!r}")
    return v


# ------------------------------------------------------------------------------------------------
# building the flight from files
# ------------------------------------------------------------------------------------------------

@dataclasses.dataclass
class FlightSetup:
    settings_file: str
    settings_data: dict
    trajectory_name: str
    trajectory: object
    controller_name: str
    gains: dict
    vehicle_name: str
    vehicle: object
    connect_url: str        # "" -> bundled plant
    scenario: str


#: the copy of the gain file flown, in each flight's log directory
GAINS_IN_LOG = "gains.yaml"


def _gains_file_sections(name: str, rate_hz: float) -> dict:
    """The gain file's checked sections (``position``, ``attitude``, ...) at the control rate."""
    return config.load_gains(name, rate_pos_hz=rate_hz, rate_att_hz=rate_hz)


_URL_FORMS = "udpin://HOST:PORT, udpout://HOST:PORT, tcpin://HOST:PORT, tcpout://HOST:PORT or " \
             "serial:///dev/NAME:BAUD (e.g. serial:///dev/serial0:921600)"


def check_url(url: str, where: str, key: str) -> str:
    """A MAVSDK connection address, checked before anything is opened (exit 2 when wrong)."""
    import re
    ok = (re.fullmatch(r"(udpin|udpout|udp|tcpin|tcpout)://[^:/\s]+:\d{1,5}", url) is not None
          or re.fullmatch(r"serial://(/[^:\s]+):\d+", url) is not None)
    if not ok:
        raise ConfigError(where, key, _URL_FORMS, url)
    return url


def load_setup(args) -> FlightSetup:
    from companion.service import settings as st

    settings_path = Path(args.config) if args.config else st.DEFAULT_PATH
    data = st.load(settings_path)
    traj_name = args.trajectory or data["trajectory"]
    ctl_name = args.controller or data["controller"]
    veh_name = args.vehicle or data["vehicle"]
    trajectory = config.load_trajectory(traj_name)
    vehicle = config.load_vehicle(veh_name)
    gains = _gains_file_sections(ctl_name, float(args.rate_hz or data["rates"]["control_hz"]))
    url = args.connect if args.connect is not None else data["connection"]["url"]
    if url:
        check_url(url, "--connect" if args.connect is not None else str(settings_path),
                  "connect" if args.connect is not None else "connection.url")
    scenario = args.scenario or data["connection"]["plant_scenario"]
    return FlightSetup(str(settings_path), data, traj_name, trajectory, ctl_name, gains, veh_name,
                       vehicle, url, scenario)


def build_loops(setup: FlightSetup, step_s: float, limits, hover_guess: float):
    """PositionLoop (+ AttitudeLoop for --inner-loop companion) and the controller's term names."""
    from companion.core import controllers
    from companion.core.attitude_loop import AttitudeLoop
    from companion.core.position_loop import PositionLoop

    veh = setup.vehicle
    spec = setup.gains["position"]
    ctl = controllers.build(spec, step_s, 3)
    probe = controllers.build(spec, step_s, 3)
    probe.update(np.zeros(3), np.zeros(3), step_s)
    term_names = tuple(probe.terms)
    weight = veh.mass_kg * veh.g
    scale_n = weight / hover_guess                 # newtons per unit of normalised thrust
    loop = PositionLoop(ctl, veh.mass_kg, veh.g, limits.tilt_max_rad,
                        limits.thrust_min_norm * scale_n, limits.thrust_max_norm * scale_n)
    att = None
    if "attitude" in setup.gains and setup.gains["attitude"] is not None:
        att_ctl = controllers.build(setup.gains["attitude"], step_s, 3)
        att = AttitudeLoop(att_ctl, veh.inertia, np.full(3, limits.rate_max_rad_s))
    return loop, att, term_names


# ------------------------------------------------------------------------------------------------
# run
# ------------------------------------------------------------------------------------------------

@dataclasses.dataclass
class Prepared:
    """A flight ready to go: what ``run`` builds before it touches the vehicle (tests may wrap
    ``loop_ctl`` to inject faults, or change ``cfg``)."""

    args: argparse.Namespace
    setup: FlightSetup
    cfg: object
    loop_ctl: object
    att_loop: object
    term_names: tuple
    log_root: Path


def prepare(args) -> Prepared:
    """Load and check every file, build the loops; ConfigError for a user's mistake (exit 2)."""
    from companion.service import settings as st

    setup = load_setup(args)
    data = setup.settings_data
    cfg = st.service_settings(data, connect_url=setup.connect_url or "udpin://127.0.0.1:0",
                              duration_s=args.duration, inner_loop=args.inner_loop,
                              rate_hz=args.rate_hz, file=setup.settings_file,
                              force_observer_override=getattr(args, "force_observer", None),
                              velocity_blend_override=getattr(args, "velocity_blend", None),
                              delay_schedule_override=getattr(args, "delay_schedule", None))
    cfg.origin = data["origin"]
    cfg.setpoints = getattr(args, "setpoints", "attitude") or "attitude"
    cfg.loop_sync = getattr(args, "sync", None) or cfg.loop_sync
    cfg.attempt_marker = attempt_marker_path(args)
    cfg.lag_compensation = st.lag_compensation(data, getattr(args, "lag_compensation", None),
                                               setup.settings_file)
    hover_guess = setup.vehicle.hover_thrust_norm if cfg.hover_thrust_norm is None else cfg.hover_thrust_norm
    gains_file = config.resolve_preset("gains", setup.controller_name)
    try:
        loop_ctl, att_loop, term_names = build_loops(setup, cfg.step_s, cfg.limits,
                                                     min(max(hover_guess, 0.1), 0.9))
    except ValueError as exc:
        raise ConfigError(gains_file, "position", "gains the controller accepts", str(exc)) from None
    if cfg.inner_loop == "companion" and att_loop is None:
        raise ConfigError(gains_file, "attitude",
                          "an attitude section (needed by --inner-loop companion)", None,
                          has_value=False)
    return Prepared(args, setup, cfg, loop_ctl, att_loop, term_names,
                    Path(args.log_dir or data["log"]["dir"]))


def run(args) -> int:
    """``companion fly``: returns the exit status (see the module docstring)."""
    if getattr(args, "clear_attempt", False):
        return clear_attempt(args)
    return execute(prepare(args))


def execute(pr: Prepared) -> int:
    """Fly a prepared flight, print the summary (a table, or JSON as the last stdout line)."""
    summary = fly_prepared(pr)
    if pr.args.json:
        print(json.dumps(summary, allow_nan=False))
    else:
        print(format_summary(summary))
    sys.stdout.flush()
    return summary["exit_code"]


class _Stopper:
    """SIGTERM / SIGINT for the whole of ``companion fly`` (plant start, flight, shutdown): a signal
    is recorded at any time and handed to the service while it runs; it never kills the process
    half-way through stopping the plant or closing the logs."""

    def __init__(self):
        self.signame: str | None = None
        self.target = None                 # (event loop, FlightService) while the flight runs
        self._old: dict = {}

    def install(self) -> None:
        for sig in (signal.SIGTERM, signal.SIGINT):
            self._old[sig] = signal.signal(sig, self._handler)

    def restore(self) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)
        self._old = {}

    def _handler(self, signum, _frame) -> None:
        name = signal.Signals(signum).name
        if self.signame is None:
            self.signame = name
        target = self.target
        if target is not None:
            loop, service = target
            with contextlib.suppress(RuntimeError):     # the loop has just closed
                loop.call_soon_threadsafe(service.request_stop, name)


def fly_prepared(pr: Prepared, hook=None, say=None, install_signals: bool = True) -> dict:
    """Log, bundled plant if simulated, the service, the summary (also written as summary.json).

    ``hook``: an optional ``async hook(service, link)`` run beside the flight (bench fly's load).
    ``install_signals``: SIGTERM / SIGINT handlers for the whole run (see :class:`_Stopper`).
    """
    stopper = _Stopper() if install_signals else None
    if stopper is not None:
        stopper.install()
    try:
        return _fly_prepared(pr, hook, say, stopper)
    finally:
        if stopper is not None:
            stopper.restore()


def _fly_prepared(pr: Prepared, hook, say, stopper) -> dict:
    from companion.service.flightlog import FlightLog
    from companion.service.plant_process import PlantProcess
    from companion.service.service import EXIT_ERROR, FlightService

    args, setup, cfg = pr.args, pr.setup, pr.cfg
    data = setup.settings_data
    simulated = not setup.connect_url
    say = say or _sayer()
    lag = cfg.lag_compensation
    log = FlightLog(pr.log_root, FlightService.csv_columns_for(pr.term_names, cfg))
    say(f"flight log: {log.dir}")
    # the gain file as flown (replay uses it: a retuned preset must not change an old flight)
    log.write_text(GAINS_IN_LOG, Path(config.resolve_preset("gains", setup.controller_name))
                   .read_text(encoding="utf-8"))
    plant = None
    started = time.time()
    observer = cfg.force_observer.as_dict() if cfg.force_observer else None    # on: its parameters
    blend = cfg.velocity_blend.as_dict() if cfg.velocity_blend else None
    lag_settings = ({k: v for k, v in data["outer_loop"]["lag_compensation"].items() if k != "enabled"}
                    if lag is not None else None)
    meta = {"trajectory": setup.trajectory_name, "controller": setup.controller_name,
            "vehicle": setup.vehicle_name, "settings_file": setup.settings_file,
            "settings": data, "simulated": simulated, "connect": setup.connect_url,
            "scenario": setup.scenario if simulated else None, "inner_loop": cfg.inner_loop,
            "setpoints": cfg.setpoints, "control_rate_hz": cfg.control_rate_hz,
            "loop_sync": cfg.loop_sync, "loop_drive": cfg.loop_drive,
            "force_observer": observer, "velocity_blend": blend, "lag_compensation": lag_settings,
            "delay_schedule": cfg.delay_schedule,
            "hover_noise": cfg.hover_noise, "duration_s": args.duration, "start_utc": log.dir.name,
            "python": sys.version.split()[0], "seed": None,
            "seed_note": "the service draws no random numbers; the bundled plant's seed is its "
                         "scenario's (plant_truth.csv, first row)"}
    result = None
    reason = ""
    usage0, perf0 = usage_now(), perf_s()
    try:
        if stopper is not None and stopper.signame:
            raise _StoppedEarly(f"stopped by {stopper.signame} before the flight")
        if simulated:
            say("NOTE: no --connect given: flying the bundled SIMULATED vehicle "
                f"(plant scenario {setup.scenario!r}), not a real one")
            plant = PlantProcess(setup.scenario, data["connection"]["plant_speed"],
                                 log_path=log.dir / "plant.log",
                                 extra_args=("--truth-csv", str(log.dir / "plant_truth.csv")))
            try:
                cfg.connect_url = plant.start()
            except RuntimeError as exc:
                say(f"error: {exc}")
                result = None
                raise _PlantFailed(str(exc)) from None
            meta["connect"] = cfg.connect_url
            meta["plant_pid"] = plant.proc.pid
        log.write_json("meta.json", meta)
        result = _fly(cfg, setup, pr.loop_ctl, pr.att_loop, pr.term_names, log, say, hook,
                      stopper)
    except (_PlantFailed, _StoppedEarly) as exc:
        log.write_json("meta.json", meta)
        reason = str(exc)
    finally:
        # one short shutdown after a signal (systemd's TimeoutStopSec, an operator's Ctrl-C)
        signalled = stopper is not None and stopper.signame is not None
        if plant is not None:
            plant.stop(grace_s=0.3 if signalled else 1.0, kill_wait_s=0.5 if signalled else 2.0)
            say("bundled plant stopped")
        log.close(tlog_timeout_s=0.3 if signalled else 1.0)
    process = process_usage(usage0, perf0)
    m = flight_metrics(log.csv.path) or _nulls()
    if result is None:
        code, failsafes, completed, hover, stats = EXIT_ERROR, [], False, None, {}
        if stopper is not None and stopper.signame and reason.startswith("stopped by"):
            code = 0
    else:
        code, failsafes, completed = result.exit_code, result.failsafes, result.completed
        hover, stats, reason = result.hover_thrust_norm, result.stats, result.reason
    summary = {"trajectory": setup.trajectory_name, "controller": setup.controller_name,
               "iae": m["iae"], "rms": m["rms"], "max": m["max"],
               # the held error's (above: reference now - newest estimate) and the aligned one's
               # (the reference at the estimate's own time - the estimate; None without ea_*)
               "aligned": m["aligned"],
               "failsafes": failsafes, "log_dir": str(log.dir),
               "exit_code": code, "reason": reason, "completed": completed,
               "tracked_s": m["tracked_s"],
               "trajectory_duration_s": float(args.duration or setup.trajectory.duration_s),
               "hover_thrust_norm": hover, "loop": stats, "simulated": simulated,
               "connect": cfg.connect_url, "vehicle": setup.vehicle_name,
               "inner_loop": cfg.inner_loop, "setpoints": cfg.setpoints,
               "loop_sync": cfg.loop_sync, "loop_drive": cfg.loop_drive,
               "lag_compensation": lag is not None, "lag_tau_s": lag.tau_s if lag else None,
               # the round trip D the last step's prediction used (delay_s + the measured link's,
               # or identified with identify_delay; per step it is the log's lag_delay_s)
               "lag_delay_s": lag.delay_used_s if lag else None,
               "force_observer": observer, "velocity_blend": blend,
               "delay_schedule": cfg.delay_schedule,
               "wall_s": round(time.time() - started, 2), "process": process}
    log.write_json("summary.json", summary)
    return summary


class _PlantFailed(Exception):
    pass


class _StoppedEarly(Exception):
    pass


def _sayer():
    def say(text: str) -> None:
        print(f"companion fly: {text}", file=sys.stderr, flush=True)
    return say


def _fly(cfg, setup, loop_ctl, att_loop, term_names, log, say, hook=None, stopper=None):
    from companion.service.clock import LoopClock
    from companion.service.mavsdk_adapter import MavsdkLink, redirect_mavsdk_log, restore_mavsdk_log
    from companion.service.sdnotify import SdNotifier
    from companion.service.service import FlightService

    redirect_mavsdk_log(lambda level, text: log.events.write("mavsdk", level=level, text=text))
    clock = LoopClock()          # the one clock: the link stamps arrivals on it, the service runs on it
    link = MavsdkLink(tap=lambda name, sysid, compid, fields: log.tlog.put(name, sysid, compid, fields),
                      clock=clock)
    service = FlightService(cfg, link, setup.trajectory, loop_ctl, setup.vehicle.mass_kg,
                            setup.vehicle.g, attitude_loop=att_loop, log=log, notifier=SdNotifier(),
                            say=say, term_names=term_names, clock=clock)

    async def main():
        side = asyncio.create_task(hook(service, link)) if hook is not None else None
        if stopper is not None:
            stopper.target = (asyncio.get_running_loop(), service)
            if stopper.signame:              # it came while the plant was starting
                service.request_stop(stopper.signame)
        try:
            return await service.run(install_signals=False)
        finally:
            if stopper is not None:
                stopper.target = None
            if side is not None:
                side.cancel()
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    await side
            link.close()

    # MAVSDK's callback threads take the GIL whenever a message arrives; a short switch interval
    # bounds how long the control loop can wait for it after a send released it (5 ms default)
    old_switch = sys.getswitchinterval()
    sys.setswitchinterval(0.0005)
    # a full collection of everything loaded so far (numpy, MAVSDK, pymavlink's dialect) took
    # milliseconds on the loop's thread: frozen, the flight's collections scan only its own objects
    gc_pauses = GcPauses().install(freeze=True)
    try:
        result = asyncio.run(main())
        result.stats["gc"] = gc_pauses.as_dict()
        return result
    finally:
        gc_pauses.remove()
        sys.setswitchinterval(old_switch)
        restore_mavsdk_log()
