"""Benchmarks: how long the paper's 40 s scenario takes to simulate, what one control step costs,
and on what machine.

``companion bench sim`` runs the paper scenario (``spiral-paper`` on the ``paper`` vehicle with the
``fopid-splane`` gains and the ``paper`` disturbance) ``repeat`` times and reports the median, the
minimum and the maximum wall time with the machine it ran on. ``bench plant`` relays
``python -m hil bench --json --repeats N`` (the plant is a separate process: this module never imports
``hil``); ``bench fly`` is the flight service's (``companion.service.bench_fly.run``).

``bench step`` (:func:`bench_step`) times, for each shipped gain file (and inner loop it can fly),
the whole flight control step as ``companion fly`` runs it each tick (:func:`flight_step_callable`:
the service's own ControlStep, FlightReference and log-row building, the send left out), and,
as a separate figure, one position-loop step alone (``PositionLoop.update``: the controller of
eqs. 15-18 and the thrust and attitude of Fig. 2), both replayed over the states of a simulated
flight, and each fractional operator's step against its memory length (GL, eq. 14) or filter
order (Oustaloup). :func:`time_calls` times any zero-argument callable. ``companion bench`` alone
(:func:`bench_summary`) prints the issue's summary object.

Timing lives here and only here: tests never assert on speed (a shared machine is noisy).
"""
from __future__ import annotations

import contextlib
import gc
import io
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

PAPER_SCENARIO = {"trajectory": "spiral-paper", "vehicle": "paper", "controller": "fopid-splane",
                  "disturbance": "paper"}


def cpu_model(cpuinfo: str | None = None) -> str:
    """The CPU model from /proc/cpuinfo (x86 "model name"; a Raspberry Pi's "Model" line)."""
    if cpuinfo is None:
        try:
            cpuinfo = Path("/proc/cpuinfo").read_text(encoding="utf-8", errors="replace")
        except OSError:
            cpuinfo = ""
    found: dict[str, str] = {}
    for line in cpuinfo.splitlines():
        key, sep, value = line.partition(":")
        if sep:
            found.setdefault(key.strip().lower(), value.strip())
    for key in ("model name", "model", "hardware", "cpu model", "processor"):
        value = found.get(key, "")
        # x86's "model" is a number and "processor" an index: not a name
        if value and not value.isdigit():
            return value
    return platform.processor() or platform.machine() or "unknown"


def machine_info() -> dict:
    """CPU model, core count, Python and numpy versions, OS, for a benchmark record."""
    import numpy

    try:
        usable = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        usable = os.cpu_count() or 0
    return {
        "cpu": cpu_model(),
        "cores": os.cpu_count() or 0,
        "cores_usable": usable,
        "machine": platform.machine(),
        "python": platform.python_version(),
        "numpy": numpy.__version__,
        "os": f"{platform.system()} {platform.release()}",
    }


def time_repeated(fn: Callable[[], object], repeat: int) -> dict:
    """Call ``fn`` ``repeat`` times; wall times (s): median, min, max and each run."""
    if repeat < 1:
        raise ValueError(f"repeat: at least 1, got {repeat}")
    walls = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        walls.append(time.perf_counter() - t0)
    return {"repeat": repeat, "median_s": statistics.median(walls), "min_s": min(walls),
            "max_s": max(walls), "runs_s": walls}


def bench_sim(repeat: int = 3, duration_s: float | None = None, seed: int = 0) -> dict:
    """Time the paper scenario (fopid-splane) ``repeat`` times. ``duration_s`` None: the full 40 s."""
    from companion import scenario as sc

    scenario = sc.load_scenario(PAPER_SCENARIO["trajectory"], PAPER_SCENARIO["vehicle"],
                                PAPER_SCENARIO["controller"], PAPER_SCENARIO["disturbance"])
    sim_s = scenario.duration_s if duration_s is None else float(duration_s)
    timing = time_repeated(lambda: sc.run_scenario(scenario, duration_s=sim_s, seed=seed), repeat)
    return {"bench": "sim", "scenario": dict(PAPER_SCENARIO), "sim_s": sim_s, "seed": seed,
            **timing, "realtime_factor": sim_s / timing["median_s"] if timing["median_s"] > 0
            else float("inf"), "machine": machine_info()}


def bench_plant(repeat: int, timeout_s: float = 600.0) -> dict:
    """Run ``python -m hil bench --json --repeats N`` and return the JSON object it prints (the
    whole of stdout, or else its last line)."""
    cmd = [sys.executable, "-m", "hil", "bench", "--json", "--repeats", str(repeat)]
    shown = " ".join(cmd[1:])
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s)
    if proc.returncode != 0:
        raise RuntimeError(f"{shown} exited with status {proc.returncode}: "
                           f"{proc.stderr.strip()[-500:]}")
    text = proc.stdout.strip()
    if not text:
        raise RuntimeError(f"{shown} printed nothing")
    try:
        result = json.loads(text)
    except json.JSONDecodeError:
        last = text.splitlines()[-1]
        try:
            result = json.loads(last)
        except json.JSONDecodeError:
            raise RuntimeError(f"{shown}: no JSON object in its output: {last[:200]}") from None
    if not isinstance(result, dict):
        raise RuntimeError(f"{shown}: a JSON object expected, got {type(result).__name__}")
    result.setdefault("bench", "plant")
    result.setdefault("machine", machine_info())
    return result


def format_sim(result: dict) -> str:
    """A human-readable summary of :func:`bench_sim`'s result."""
    m = result["machine"]
    return "\n".join([
        f"sim bench: {result['scenario']['trajectory']} / {result['scenario']['vehicle']} / "
        f"{result['scenario']['controller']} / {result['scenario']['disturbance']}, "
        f"{result['sim_s']:g} s simulated, {result['repeat']} runs",
        f"  wall time median {result['median_s']:.3f} s  (min {result['min_s']:.3f} s, "
        f"max {result['max_s']:.3f} s), {result['realtime_factor']:.1f}x real time",
        f"  machine: {m['cpu']}, {m['cores']} cores ({m['cores_usable']} usable), "
        f"{m['machine']}, Python {m['python']}, numpy {m['numpy']}",
    ])


# ------------------------------------------------------------------------------------------------
# bench step: one control step, and the fractional operators
# ------------------------------------------------------------------------------------------------

def time_calls(fn: Callable[[], object], n: int, warmup: int = 100,
               between: Callable[[], object] | None = None, freeze_gc: bool = False) -> dict:
    """Call ``fn`` ``warmup`` times untimed, then ``n`` times, each timed on its own
    (``time.perf_counter``); the per-call cost in microseconds: median, p99, max, mean and ``n``.

    Any zero-argument callable: a position-loop step, an operator's step, or the whole flight step.
    The timer's own cost (about 0.1 us here) is included. ``between``: called untimed after each
    call (what another thread does in the process being imitated); ``freeze_gc``: every object
    alive before the timing moved to the collector's permanent generation, as ``companion fly``
    does before its flight (:class:`companion.service.model.GcPauses`), and let go after (unless
    the process had frozen its objects before: ``gc.unfreeze`` cannot tell the two freezes apart,
    so the caller's stays, with the objects made since).
    """
    if n < 1:
        raise ValueError(f"n: at least 1, got {n}")
    for _ in range(warmup):
        fn()
        if between is not None:
            between()
    thaw = freeze_gc and gc.get_freeze_count() == 0
    if freeze_gc:
        gc.collect()
        gc.freeze()
    clock = time.perf_counter
    us = []
    try:
        for _ in range(n):
            t0 = clock()
            fn()
            us.append((clock() - t0) * 1e6)
            if between is not None:
                between()
    finally:
        if thaw:
            gc.unfreeze()
    return stats_us(us)


def time_flight_step(fn, n: int) -> dict:
    """:func:`time_calls` for a :func:`flight_step_callable` as ``companion fly`` runs it: the
    collector frozen as the service freezes it, and each queued log row taken off the queue
    between the steps, untimed (the row writer thread's part: off the step)."""
    return time_calls(fn, n, between=getattr(fn, "writer", None), freeze_gc=True)


def stats_us(us: list[float]) -> dict:
    """Median, p99 (nearest rank), max and mean of a list of microseconds."""
    s = sorted(us)
    return {"n": len(s), "median_us": statistics.median(s),
            "p99_us": s[min(len(s) - 1, math.ceil(0.99 * len(s)) - 1)], "max_us": s[-1],
            "mean_us": statistics.fmean(s)}


def shipped_controllers() -> list[str]:
    """The gain presets in ``configs/gains`` (names), sorted."""
    from companion import config

    return sorted(p.stem for p in Path(config.CONFIG_DIR, "gains").glob("*.yaml"))


def default_flight_controller() -> str | None:
    """The ``controller`` of ``configs/companion.yaml`` (what ``companion fly`` flies), if set."""
    from companion import config

    try:
        import yaml

        data = yaml.safe_load(Path(config.CONFIG_DIR, "companion.yaml").read_text(encoding="utf-8"))
        name = data.get("controller") if isinstance(data, dict) else None
    except (OSError, ImportError, ValueError):
        return None
    return name if isinstance(name, str) else None


def _vehicle_for(controller: str) -> tuple[str, str]:
    """(vehicle, trajectory) presets a gain file is designed for: ``z410-*`` gains fly the z410 on
    ``spiral``, the others the paper's vehicle on ``spiral-paper`` (configs/gains/*.yaml say so)."""
    return ("z410", "spiral") if controller.startswith("z410") else ("paper", "spiral-paper")


def position_step_callable(controller: str, flight_s: float = 10.0):
    """A zero-argument callable doing one ``PositionLoop.update`` per call, for ``controller``
    (a gain preset or file), replaying in a ring the states of a simulated flight of ``flight_s``
    seconds (still air) on the vehicle it is designed for. Returns ``(fn, info)``."""
    from companion import scenario as sc
    from companion.core import controllers
    from companion.core.position_loop import PositionLoop
    from companion.core.simulate import LoopSettings

    vehicle, trajectory = _vehicle_for(Path(controller).stem)
    scen = sc.load_scenario(trajectory, vehicle, controller, "none")
    res = sc.run_scenario(scen, duration_s=min(flight_s, scen.duration_s), seed=0)
    gains = scen.gains
    step_s = 1.0 / scen.rate_pos_hz
    lim = LoopSettings.from_mapping(gains["loop"], scen.vehicle)

    def make_loop():
        return PositionLoop(controllers.build(gains["position"], step_s, 3), scen.vehicle.mass_kg,
                            scen.vehicle.g, lim.tilt_max_rad, lim.thrust_min_n, lim.thrust_max_n,
                            feedforward=lim.feedforward, thrust_projection=lim.thrust_projection)

    rows = [(res.p_ref[k], res.v_ref[k], res.a_ref[k], float(res.yaw_ref[k]), res.p[k], res.v[k],
             res.q[k]) for k in range(len(res.t))]
    state = {"k": 0, "loop": make_loop()}

    def step():
        k = state["k"]
        if k == len(rows):                 # the flight is over: again from the start, reset
            k = 0
            state["loop"].reset()
        pr, vr, ar, yaw, p, v, q = rows[k]
        state["k"] = k + 1
        return state["loop"].update(pr, vr, ar, yaw, p, v, step_s, q=q)

    info = {"controller": scen.controller_name, "type": gains["position"]["type"],
            "vehicle": vehicle, "trajectory": trajectory, "rate_hz": scen.rate_pos_hz,
            "replayed_steps": len(rows)}
    return step, info


def flight_step_callable(controller: str, inner_loop: str = "autopilot", flight_s: float = 10.0,
                         log_row: str = "values", outer_loop: str = "shipped",
                         delay_schedule: bool = True, link_columns: bool = True):
    """A zero-argument callable doing one whole flight control step per call, as ``companion fly``
    runs it each tick (the send left out): the phase's reference
    (:class:`~companion.service.reference.FlightReference`, with its due events), the
    :class:`~companion.service.step.ControlStep` (telemetry gate, position loop, hover-thrust
    scaling, ``inner_loop="companion"``'s attitude loop, setpoint gates), the SET_ATTITUDE_TARGET
    fields and the flight log's row (:func:`companion.service.recorder.row_values`). The loops and
    settings are ``companion fly --controller NAME --inner-loop ...``'s (configs/companion.yaml).

    The snapshots replayed in a ring are a simulated flight of ``flight_s`` seconds of the
    trajectory (still air) on the vehicle the gains are designed for, after the service's hold
    (``prestream_s``) and transition, with an end hold of 0.5 s. Returns ``(fn, info)``.

    ``log_row="values"``: each call returns ``(fields, the row's values)``; ``"queued"``: what the
    tick does with a real flight log (:meth:`companion.service.recorder.Recorder.row`): the row's
    record with the telemetry frozen, put on a queue (its values are made on the writer thread).

    ``outer_loop="shipped"``: the outer-loop options (force observer, lag compensation, velocity
    blend) as companion.yaml ships them, each built as the service builds it, the observer learning
    as it does while tracking, and the delay schedule (companion.core.delay_schedule) with them
    where companion.yaml ships it (``delay_schedule=False`` leaves it out: the shipped-options
    fixture of tests/unit/test_flight_step_reference.py predates it, and over this open-loop
    replay, where the recorded attitude does not answer the commands, its bank finds a delay that
    is not there and moves ``k``; its cost per step is the same either way, so the bench times
    it: its banks step on one step in ``delay_schedule.BLOCK``); ``"off"``: none of them (the
    step the 1e-12 fixture holds)."""
    import queue
    import argparse

    import numpy as np

    from companion import scenario as sc
    from companion.service import cli_fly
    from companion.service import recorder as rec
    from companion.service.machine import HOVER_FUSED, State
    from companion.service.reference import FlightReference
    from companion.service.step import ControlStep
    from companion.service.telemetry import Snapshot
    from companion.service.transition import QuinticTransition

    sub = argparse.ArgumentParser().add_subparsers()
    args = cli_fly.add_parser(sub).parse_args(["--controller", controller, "--inner-loop", inner_loop,
                                               "--log-dir", os.devnull])
    pr = cli_fly.prepare(args)
    cfg, setup = pr.cfg, pr.setup
    vehicle, trajectory = _vehicle_for(Path(controller).stem)
    scen = sc.load_scenario(trajectory, vehicle, controller, "none")
    res = sc.run_scenario(scen, duration_s=min(flight_s, scen.duration_s), seed=0)
    t_sim = np.asarray(res.t, dtype=float)

    def snap_at(t_s: float) -> Snapshot:
        k = min(int(np.searchsorted(t_sim, t_s)), len(t_sim) - 1)
        return Snapshot(p=np.array(res.p[k], float), v=np.array(res.v[k], float), position_rx_s=0.0,
                        q=np.array(res.q[k], float), omega=np.array(res.omega[k], float),
                        attitude_rx_s=0.0, acc_up=0.0)

    if outer_loop not in ("shipped", "off"):
        raise ValueError(f"outer_loop: 'shipped' or 'off', not {outer_loop!r}")
    shipped = outer_loop == "shipped"
    g = setup.vehicle.g
    control = ControlStep.from_settings(cfg, pr.loop_ctl, setup.vehicle.mass_kg, g, pr.att_loop,
                                        outer_loop=shipped, delay_schedule=delay_schedule)
    lag, observer, blend = control.lag, control.observer, control.blend
    refs = FlightReference(setup.trajectory, cfg.step_s, min(flight_s, setup.trajectory.duration_s),
                           cfg.origin)
    refs.with_jerk = lag is not None
    # (the delay schedule's three columns are not in the row: the shipped-options fixture of
    # tests/unit/test_flight_step_reference.py predates them; at k = 1, as over this short
    # flight, its setpoints are the step's without it to the bit)
    cols = rec.columns(pr.term_names, lag is not None, observer is not None)
    if not link_columns:        # the row as it was before the link's round trip was measured
        cols = rec.ColumnList([c for c in cols if c.names[0] not in rec.LINK_COLUMNS])
    first = snap_at(0.0)
    refs.home = first.p.copy()
    p0, v0, a0, yaw0 = refs.sample(0.0)
    dur = QuinticTransition.duration_for(first.p, first.v, p0, v0, cfg.transition_speed_m_s,
                                         cfg.transition_accel_m_s2, cfg.transition_min_s)
    n_pre = int(round(cfg.prestream_s / cfg.step_s))
    n_end = int(round(0.5 / cfg.step_s))
    # the snapshots: at rest before tracking, then the simulated flight, then its last state
    snaps = [first] * (n_pre + int(math.ceil(dur / cfg.step_s)) + 1)
    snaps += [snap_at(k * cfg.step_s) for k in range(int(math.ceil(refs.duration_s / cfg.step_s)) + 1)]
    snaps += [snap_at(t_sim[-1])] * n_end
    hover = setup.vehicle.hover_thrust_norm
    after = {State.PRESTREAM: State.TRANSITION, State.TRANSITION: State.TRACKING,
             State.TRACKING: State.END_HOLD}
    st = {"k": 0, "state": State.PRESTREAM, "queue": queue.SimpleQueue()}
    values = (lambda r: rec.row_values(cols, r)) if log_row == "values" else None

    def start():
        control.reset()
        refs.hold(first.p, first.yaw())
        refs.transition = QuinticTransition(first.p, np.zeros(3), np.zeros(3), first.yaw(),
                                            p0, v0, a0, yaw0, dur)
        refs.phase_start_k, refs.track_start_k = 0, None
        st["k"], st["state"], st["queue"] = 0, State.PRESTREAM, queue.SimpleQueue()

    start()

    def step():
        k = st["k"]
        if k == len(snaps):                     # the flight is over: again from the start
            start()
            k = 0
        state = st["state"]
        if state is State.PRESTREAM and k == n_pre or refs.due(state, k) is not None:
            # what the service's machine and its entry actions do on these events
            state = st["state"] = after[state]
            refs.phase_start_k = k
            if state is State.TRACKING:
                refs.track_start_k = k
            elif state is State.END_HOLD:
                refs.hold_end()
        snap = snaps[k]
        # the telemetry 10 ms old (the plant's position stream at 100 Hz); the observer learns in
        # the phases the service lets it (HOVER_FUSED)
        setp, info = control.compute(snap, refs.at(state, k), hover, cfg.step_s, 0.01,
                                     observe=state in HOVER_FUSED)
        fields = setp.fields(10 * k)
        row = rec.Row(k * cfg.step_s, int(state.phase), state is State.TRACKING, snap, setp, info,
                      hover, 0.0, 0.0, 0.0, 0.0)
        st["k"] = k + 1
        if values is not None:
            return fields, values(row)
        row.snap = rec.FrozenSnapshot(snap)
        st["queue"].put((row, rec.row_values))
        return fields, row

    def writer():
        """The row writer thread's part of the queued rows (off the step: :func:`time_flight_step`
        calls it untimed): each taken off the queue, and let go. Returns how many."""
        q = st["queue"]
        n = 0
        while not q.empty():
            q.get_nowait()
            n += 1
        return n

    if values is None:
        step.writer = writer

    info = {"controller": setup.controller_name, "type": setup.gains["position"]["type"],
            "inner_loop": cfg.inner_loop, "vehicle": setup.vehicle_name,
            "trajectory": setup.trajectory_name, "rate_hz": 1.0 / cfg.step_s,
            "replayed_steps": len(snaps), "log_row": log_row,
            "outer_loop": {"force_observer": observer is not None, "lag_compensation": lag is not None,
                           "velocity_blend": blend is not None},
            "delay_schedule": control.schedule is not None}
    return step, info


GL_MEMORIES = (50, 100, 200, 400, 800)
OUSTALOUP_ORDERS = (2, 3, 5, 8)


def operator_steps(n: int) -> list[dict]:
    """The per-step cost of each fractional operator on 3 channels (the controllers' path: one
    sample of 3 floats in, 3 floats out) against its memory length (GL) or filter order
    (Oustaloup, ``2 n + 1`` sections), at 100 Hz, order -0.5 (GL) / 0.7 (Oustaloup)."""
    from companion.core import fractional as fr

    out = []
    x = [0.1, -0.2, 0.3]
    for m in GL_MEMORIES:
        op = fr.GrunwaldLetnikov(-0.5, 0.01, m, 3)
        out.append({"operator": "gl", "memory": m, **time_calls(lambda: op._push(x), n)})
    for order in OUSTALOUP_ORDERS:
        op = fr.Oustaloup(0.7, 0.01, (0.01, 100.0), order, 3)
        out.append({"operator": "oustaloup", "filter_order": order, "sections": 2 * order + 1,
                    **time_calls(lambda: op._push(x), n)})
    return out


FLIGHT_STEP_WHAT = ("the whole flight control step of companion fly (reference, telemetry gate, "
                    "position loop, hover scaling, inner loop, setpoint gates, "
                    "SET_ATTITUDE_TARGET fields, the log row's record queued for the writer "
                    "thread; the send left out)")


def _has_attitude(controller: str) -> bool:
    """The gain file has an ``attitude`` section (``--inner-loop companion`` can fly it)."""
    from companion import config

    try:
        import yaml

        data = yaml.safe_load(Path(config.resolve_preset("gains", controller)).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    return isinstance(data, dict) and data.get("attitude") is not None


def bench_step(controllers: list[str] | None = None, n: int = 5000, operators: bool = True) -> dict:
    """``companion bench step``: per-call cost of one position-loop step for each controller
    (default: every shipped gain file) and of each fractional operator; with the machine."""
    names = controllers or shipped_controllers()
    flight, steps = [], []
    for name in names:
        inner = ("autopilot", "companion") if _has_attitude(name) else ("autopilot",)
        for inner_loop in inner:
            fn, info = flight_step_callable(name, inner_loop, log_row="queued")
            flight.append({**info, **time_flight_step(fn, n)})
        fn, info = position_step_callable(name)
        steps.append({**info, **time_calls(fn, n)})
    out = {"bench": "step", "what": FLIGHT_STEP_WHAT, "calls": n, "flight_step": flight,
           "position_what": "PositionLoop.update alone: controller (eqs. 15-18), thrust and "
                            "attitude (Fig. 2)",
           "position_step": steps, "timer_us": time_calls(lambda: None, n)["median_us"],
           "machine": machine_info()}
    if operators:
        out["operators"] = operator_steps(n)
    return out


def format_step(r: dict) -> str:
    """A human-readable summary of :func:`bench_step`'s result."""
    m = r["machine"]
    lines = [f"step bench: {r['calls']} calls each, microseconds per call "
             f"(timer {r['timer_us']:.2f} us included)",
             f"flight step: {r['what']}",
             f"  {'controller':<20}{'inner loop':<14}{'median':>9}{'p99':>9}{'max':>9}"]
    for s in r.get("flight_step", []):
        lines.append(f"  {s['controller']:<20}{s['inner_loop']:<14}{s['median_us']:>9.1f}"
                     f"{s['p99_us']:>9.1f}{s['max_us']:>9.1f}")
    lines += [f"position loop only: {r.get('position_what', 'PositionLoop.update')}",
              f"  {'controller':<20}{'type':<14}{'median':>9}{'p99':>9}{'max':>9}"]
    for s in r["position_step"]:
        lines.append(f"  {s['controller']:<20}{s['type']:<14}{s['median_us']:>9.1f}"
                     f"{s['p99_us']:>9.1f}{s['max_us']:>9.1f}")
    for o in r.get("operators", []):
        what = f"gl memory {o['memory']}" if o["operator"] == "gl" else \
            f"oustaloup n={o['filter_order']} ({o['sections']} sections)"
        lines.append(f"  {what:<34}{o['median_us']:>9.1f}{o['p99_us']:>9.1f}{o['max_us']:>9.1f}")
    lines.append(f"  machine: {m['cpu']}, {m['cores']} cores ({m['cores_usable']} usable), "
                 f"{m['machine']}, Python {m['python']}, numpy {m['numpy']}")
    return "\n".join(lines)


# ------------------------------------------------------------------------------------------------
# companion bench: the summary object
# ------------------------------------------------------------------------------------------------

#: why a key of the summary is null
NOT_MEASURED: dict = {}

FLY_KEYS = ("loop_jitter_ms.p99_100hz", "loop_jitter_ms.p99_250hz", "latency_ms.p99", "rss_mb",
            "send_latency_ms")


def _fly_summary(repeat: int) -> tuple[dict | None, str | None]:
    """``companion bench fly --json`` run in this process (its flights are real time, about two
    minutes); returns (its JSON object, None) or (None, why not)."""
    import argparse
    import importlib
    import importlib.util

    name = "companion.service.bench_fly"
    if importlib.util.find_spec(name) is None:
        return None, f"needs {name}, which this installation does not have"
    buf = io.StringIO()
    args = argparse.Namespace(repeat=repeat, duration=None, json=True, seed=0)
    with contextlib.redirect_stdout(buf):
        status = importlib.import_module(name).run(args)
    lines = buf.getvalue().strip().splitlines()
    try:
        # a failed tracking flight (status 1) still reports the timing flights
        return json.loads(lines[-1]), None
    except (IndexError, json.JSONDecodeError):
        return None, f"bench fly exited with status {status} and printed no JSON object"


def bench_summary(quick: bool = False, controller: str | None = None) -> dict:
    """``companion bench [--quick] --json``: the issue's keys, measured here or null with the reason.

    ``control_step_us``: the whole flight control step (:func:`flight_step_callable`) for the
    flight's default controller, ``position_step_us`` its ``PositionLoop.update`` alone;
    ``sim_x_realtime``: the paper scenario; ``plant_x_realtime``: the plant in lockstep; from
    ``bench fly``'s timing flights (``companion fly`` as its own process at 100 and 250 Hz, in each
    loop mode): ``loop_jitter_ms.p99_100hz`` / ``.p99_250hz`` (the default mode's schedule
    jitter; ``period_p99_*`` its period spread, ``timer_p99_*`` the timer mode's period jitter),
    ``latency_ms`` (the driving message's arrival to its setpoint at 100 Hz; ``all``: every
    message, ``timer``: the timer mode's), ``rss_mb`` (its peak resident memory) and
    ``cpu_share``, and
    ``send_latency_ms`` from its loaded flight; ``--quick`` leaves the flights out (under a minute).
    """
    why = dict(NOT_MEASURED)
    name = controller or default_flight_controller() or "fopid-splane"
    fn, info = flight_step_callable(name, log_row="queued")
    step = time_flight_step(fn, 2000 if quick else 10000)
    pfn, pinfo = position_step_callable(name)
    pos = time_calls(pfn, 2000 if quick else 10000)
    sim = bench_sim(repeat=1 if quick else 3)
    try:
        plant = bench_plant(1 if quick else 3)
        plant_x = plant.get("lockstep_realtime_factor_median")
    except (RuntimeError, OSError, subprocess.SubprocessError) as e:
        plant_x = None
        why["plant_x_realtime"] = f"the plant's bench failed: {e}"
    jitter: dict = {"p99_100hz": None, "p99_250hz": None}
    latency = {"p50": None, "p99": None, "max": None}
    rss = send = cpu = fly_calls = None
    if quick:
        for k in FLY_KEYS:
            why[k] = "needs real-time flights (bench fly, about four minutes): left out by --quick"
    else:
        fly, fail = _fly_summary(1)
        if fly is None:
            for k in FLY_KEYS:
                why[k] = f"bench fly: {fail}"
        else:
            lat = fly.get("latency") or {}
            fly_calls = fly.get("mavsdk_calls_in_tick")
            send = {k: (lat.get("all") or {}).get(f"{k}_ms") for k in ("median", "p99", "max")}
            if send["median"] is None:
                send = None
                why["send_latency_ms"] = f"bench fly's loaded flight: {fly.get('tracking_failed')}"
            flights = [t for t in fly.get("timing") or [] if "error" not in t]
            by_rate = {t["rate_hz"]: t for t in flights if t.get("sync", "timer") == "telemetry"}
            timer = {t["rate_hz"]: t for t in flights if t.get("sync", "timer") == "timer"}
            for rate, hz in ((100.0, "100hz"), (250.0, "250hz")):
                t = by_rate.get(rate) or {}
                jitter[f"p99_{hz}"] = (t.get("schedule_jitter_ms") or {}).get("p99")
                jitter[f"period_p99_{hz}"] = (t.get("period_jitter_ms") or {}).get("p99")
                jitter[f"timer_p99_{hz}"] = ((timer.get(rate) or {}).get("period_jitter_ms")
                                             or {}).get("p99")
                if jitter[f"p99_{hz}"] is None:
                    why[f"loop_jitter_ms.p99_{hz}"] = f"the {rate:g} Hz timing flight gave no figure"
            t100 = by_rate.get(100.0) or {}
            tel = t100.get("telemetry_to_setpoint_ms") or {}
            drive = (tel.get("position") or {}) if t100 else {}
            latency = {k: drive.get(k) for k in ("p50", "p99", "max")}
            latency["all"] = {k: (tel.get("all") or {}).get(k) for k in ("p50", "p99", "max")}
            latency["timer"] = {k: (((timer.get(100.0) or {}).get("telemetry_to_setpoint_ms") or {})
                                    .get("all") or {}).get(k) for k in ("p50", "p99", "max")}
            if latency["p99"] is None:
                why["latency_ms.p99"] = "the 100 Hz timing flight gave no figure"
            proc = t100.get("process") or {}
            rss, cpu = proc.get("rss_peak_mb"), proc.get("cpu_share")
            if rss is None:
                why["rss_mb"] = "the 100 Hz timing flight gave no figure"
    return {
        "bench": "summary", "quick": quick,
        "control_step_us": {"median": step["median_us"], "p99": step["p99_us"],
                            "max": step["max_us"], "what": "the whole flight control step", **info},
        "position_step_us": {"median": pos["median_us"], "p99": pos["p99_us"], "max": pos["max_us"],
                             "what": "PositionLoop.update", **pinfo},
        "loop_jitter_ms": {**jitter, "what": "companion fly (spiral, bundled plant), p99, "
                                             "loop.sync telemetry (the default): the schedule "
                                             "jitter |(t_k - t_k-1) - (s_k - s_k-1)| against the "
                                             "ticks' triggers s (the driving messages' arrivals, "
                                             "or the fallback deadline); period_*: |t_k - t_k-1 "
                                             "- step| (the stream's own spread shows through); "
                                             "timer_*: |t_k - t_k-1 - step| with loop.sync timer"},
        "latency_ms": {**latency, "what": "a driving message's (LOCAL_POSITION_NED) arrival to "
                                          "the send of the first setpoint computed from it, per "
                                          "message, 100 Hz, loop.sync telemetry; all: every "
                                          "position and attitude message; timer: every message "
                                          "with loop.sync timer"},
        "send_latency_ms": send,
        "mavsdk_calls_in_tick": fly_calls,
        "rss_mb": rss,
        "cpu_share": cpu,
        "load_average": list(os.getloadavg()),
        "sim_x_realtime": sim["realtime_factor"],
        "plant_x_realtime": plant_x,
        "why": why,
        "machine": machine_info(),
    }


def format_summary(r: dict) -> str:
    """A human-readable summary of :func:`bench_summary`'s result."""
    def v(x, fmt):
        return "null" if x is None else format(x, fmt)

    c = r["control_step_us"]
    j = r["loop_jitter_ms"]
    lines = [f"control step ({c['what']}, {c['controller']}): median {c['median']:.1f} us, "
             f"p99 {c['p99']:.1f} us, max {c['max']:.1f} us",
             *([f"position loop only ({r['position_step_us']['what']}): median "
                f"{r['position_step_us']['median']:.1f} us, p99 {r['position_step_us']['p99']:.1f} us"]
               if r.get("position_step_us") else []),
             f"loop jitter p99 (schedule, loop.sync telemetry): 100 Hz "
             f"{v(j['p99_100hz'], '.3f')} ms, 250 Hz {v(j['p99_250hz'], '.3f')} ms; period "
             f"spread {v(j.get('period_p99_100hz'), '.3f')} / {v(j.get('period_p99_250hz'), '.3f')}"
             f" ms; loop.sync timer {v(j.get('timer_p99_100hz'), '.3f')} / "
             f"{v(j.get('timer_p99_250hz'), '.3f')} ms",
             f"telemetry-to-setpoint latency (the driving position) p50 "
             f"{v(r['latency_ms'].get('p50'), '.3f')} ms, p99 {v(r['latency_ms']['p99'], '.3f')} "
             f"ms; every message p99 {v((r['latency_ms'].get('all') or {}).get('p99'), '.3f')} "
             f"ms; loop.sync timer p99 "
             f"{v((r['latency_ms'].get('timer') or {}).get('p99'), '.3f')} ms",
             f"rss {v(r['rss_mb'], '.1f')} MB, CPU "
             f"{v(r.get('cpu_share'), '.3f')} of a core",
             f"simulator {r['sim_x_realtime']:.1f}x real time, plant "
             f"{v(r['plant_x_realtime'], '.1f')}x real time"]
    lines += [f"  {k}: {w}" for k, w in r["why"].items()]
    m = r["machine"]
    lines.append(f"  machine: {m['cpu']}, {m['cores']} cores ({m['cores_usable']} usable), "
                 f"{m['machine']}, Python {m['python']}, numpy {m['numpy']}; load average "
                 f"{r.get('load_average')}")
    return "\n".join(lines)
