"""The flight service's data: its settings (SI), its loop statistics, its result and exit codes.

No equation of the paper. :func:`companion.service.settings.service_settings` builds
:class:`ServiceSettings` from configs/companion.yaml.
"""
from __future__ import annotations

import contextlib
import math
import resource
from array import array
from dataclasses import dataclass, field

from companion.service import setpoint as sp
from companion.service.clock import perf_s
from companion.service.failsafe import FailsafeConfig
from companion.service.link import LinkError

EXIT_OK = 0
EXIT_ERROR = 1
EXIT_FAILSAFE = 3
EXIT_PILOT = 4
EXIT_LINK_LOST = 5
EXIT_REFUSED = 6

MSG_ATTITUDE_QUATERNION = 31
MSG_LOCAL_POSITION_NED = 32

MAV_LANDED_STATE_ON_GROUND = 1
MAV_LANDED_STATE_IN_AIR = 2


@dataclass
class ServiceSettings:
    """Everything the service needs, SI inside (built from configs/companion.yaml by settings.py)."""

    connect_url: str
    connect_timeout_s: float
    control_rate_hz: float
    position_rate_hz: float
    attitude_rate_hz: float
    limits: sp.Limits
    failsafe: FailsafeConfig
    takeoff_altitude_m: float
    takeoff_timeout_s: float
    prestream_s: float
    offboard_confirm_s: float
    transition_speed_m_s: float
    transition_accel_m_s2: float
    land_at_end: bool
    land_timeout_s: float
    on_signal: str                   # "hold" | "land"
    inner_loop: str                  # "autopilot" | "companion"
    hover_estimate: bool
    hover_thrust_norm: float | None  # None: read MPC_THR_HOVER (PX4) / MOT_THST_HOVER (ArduPilot)
    hover_filter_tau_s: float
    thrust_lag_s: float
    estimate_timeout_s: float
    duration_s: float | None = None  # cut the trajectory short (tests, --duration)
    # loop.sync: "telemetry" (each tick driven by the driving message's arrival, the timer its
    # fallback) | "timer" (a fixed-rate deadline); loop.drive: which stream drives it
    loop_sync: str = "timer"
    loop_drive: str = "position"     # "position" (LOCAL_POSITION_NED) | "attitude"
    origin: str = "home"             # trajectory relative to the take-off point, or "local"
    setpoints: str = "attitude"      # "attitude" (ours) | "position" (the autopilot's own loop)
    transition_min_s: float = 2.0    # shortest transition to the trajectory's start
    settle_s: float = 1.0            # pause after the take-off and before landing
    watchdog_interval_s: float = 0.5
    signal_grace_s: float = 1.0      # SIGTERM: how long to wait for the autopilot to leave OFFBOARD
    # the flight-attempt marker (None: none kept). Written before arming and removed only after a
    # clean landing; while it exists the service refuses to arm (exit 6): the operator gate that
    # stops a restarted service from arming a vehicle on its own
    attempt_marker: str | None = None
    # outer_loop.lag_compensation: a companion.core.lag_compensation.LagCompensation, or None (off)
    lag_compensation: object | None = None
    # outer_loop.force_observer (companion.core.force_observer.ForceObserverConfig); None: off
    force_observer: object | None = None
    # outer_loop.velocity_blend (companion.core.velocity_blend.VelocityBlendConfig); None: off
    velocity_blend: object | None = None
    # outer_loop.delay_schedule: DelaySchedule's keyword arguments (companion.core.delay_schedule);
    # None: off
    delay_schedule: dict | None = None
    # the hover-thrust estimator's noise learning (companion.service.hover_thrust.NOISE_LEARNING):
    # "residual" flies; replay sets "fused" for a flight recorded before the key (as it flew)
    hover_noise: str = "residual"

    @property
    def step_s(self) -> float:
        return 1.0 / self.control_rate_hz


class Histogram:
    """Durations (s) in 10 us bins up to ``top_s`` (one bin beyond), with the exact maximum: the
    median and p99 to 10 us in constant memory, one add per sample on the loop (plain floats)."""

    BIN_S = 1e-5

    def __init__(self, top_s: float = 0.2):
        self._top = int(top_s / self.BIN_S)
        self.bins = array("l", bytes(8 * (self._top + 1)))
        self.n = 0
        self.max_s = 0.0

    def add(self, x_s: float) -> None:
        i = int(x_s * 1e5)                  # 1 / BIN_S
        self.bins[0 if i < 0 else (i if i < self._top else self._top)] += 1
        self.n += 1
        if x_s > self.max_s:
            self.max_s = x_s

    def merged(self, other: "Histogram") -> "Histogram":
        out = Histogram(self._top * self.BIN_S)
        out.bins = array("l", (a + b for a, b in zip(self.bins, other.bins)))
        out.n, out.max_s = self.n + other.n, max(self.max_s, other.max_s)
        return out

    def quantile_s(self, q: float) -> float | None:
        """The ``q`` quantile (nearest rank), as the middle of its bin; None when empty."""
        if self.n == 0:
            return None
        rank = max(1, math.ceil(round(q * self.n, 6)))
        seen = 0
        for i, c in enumerate(self.bins):
            seen += c
            if seen >= rank:
                return min((i + 0.5) * self.BIN_S, self.max_s)
        return self.max_s

    def summary_ms(self) -> dict:
        """n, p50, p99 and max in milliseconds (None when empty)."""
        def ms(x):
            return None if x is None else 1e3 * x
        return {"n": self.n, "p50": ms(self.quantile_s(0.5)), "p99": ms(self.quantile_s(0.99)),
                "max": ms(self.max_s if self.n else None)}


@dataclass
class StepStats:
    steps: int = 0
    missed: int = 0
    overruns: int = 0
    late_max_s: float = 0.0
    late_sum_s: float = 0.0
    compute_max_s: float = 0.0
    send_latency_max_s: float = 0.0
    send_latency_sum_s: float = 0.0
    sends: int = 0
    send_failures: int = 0
    # the loop's timing: how late each tick woke, and |period - step| between consecutive ticks
    late: Histogram = field(default_factory=Histogram)
    period_error: Histogram = field(default_factory=Histogram)
    # |(t_k - t_k-1) - (trigger_k - trigger_k-1)|: the period jitter the loop adds to its triggers'
    # (timer: the grid's deadlines, so the same as period_error; telemetry: the driving messages')
    schedule_error: Histogram = field(default_factory=Histogram)
    # where a tick's time goes, measured on the loop (bench fly's components): a timer tick's
    # deadline to its timer fd's reader running (kernel wake, the GIL, the loop's other work) and
    # on to the tick; a driving message's arrival (MAVSDK's thread) to its handler on the loop
    # (the thread hop, the queue, the JSON) and on to the tick
    deadline_to_wake: Histogram = field(default_factory=Histogram)
    wake_to_tick: Histogram = field(default_factory=Histogram)
    arrival_to_handler: Histogram = field(default_factory=Histogram)
    handler_to_tick: Histogram = field(default_factory=Histogram)
    # the loop thread's run-queue wait (runnable, waiting for a CPU) from one tick to the next:
    # the scheduler's share of a late wake (the rest of it: the GIL, the loop's other work)
    run_queue: Histogram = field(default_factory=Histogram)
    driven_ticks: int = 0             # loop.sync telemetry: ticks a driving message woke
    fallback_ticks: int = 0           # ... and ticks its fallback deadline woke
    # telemetry to setpoint: from a message's arrival (the link's stamp) to the first setpoint
    # computed from it handed to the link; messages replaced before any step read them
    position_to_setpoint: Histogram = field(default_factory=Histogram)
    attitude_to_setpoint: Histogram = field(default_factory=Histogram)
    tick_to_send: Histogram = field(default_factory=Histogram)   # the tick's own part of it
    position_unused: int = 0
    attitude_unused: int = 0

    def as_dict(self) -> dict:
        n = max(self.steps, 1)
        s = max(self.sends, 1)
        return {"steps": self.steps, "missed_steps": self.missed, "overruns": self.overruns,
                "late_max_ms": 1e3 * self.late_max_s, "late_mean_ms": 1e3 * self.late_sum_s / n,
                "compute_max_ms": 1e3 * self.compute_max_s,
                "send_latency_max_ms": 1e3 * self.send_latency_max_s,
                "send_latency_mean_ms": 1e3 * self.send_latency_sum_s / s,
                "sends": self.sends, "send_failures": self.send_failures,
                "late_ms": self.late.summary_ms(),
                "period_jitter_ms": self.period_error.summary_ms(),
                "schedule_jitter_ms": self.schedule_error.summary_ms(),
                "driven_ticks": self.driven_ticks, "fallback_ticks": self.fallback_ticks,
                "components_ms": {"deadline_to_wake": self.deadline_to_wake.summary_ms(),
                                  "wake_to_tick": self.wake_to_tick.summary_ms(),
                                  "arrival_to_handler": self.arrival_to_handler.summary_ms(),
                                  "handler_to_tick": self.handler_to_tick.summary_ms(),
                                  "run_queue_per_tick": self.run_queue.summary_ms()},
                "telemetry_to_setpoint_ms": {
                    "all": self.position_to_setpoint.merged(self.attitude_to_setpoint).summary_ms(),
                    "position": self.position_to_setpoint.summary_ms(),
                    "attitude": self.attitude_to_setpoint.summary_ms(),
                    "tick_to_send": self.tick_to_send.summary_ms(),
                    "position_unused": self.position_unused,
                    "attitude_unused": self.attitude_unused}}


@dataclass
class FlightResult:
    exit_code: int
    reason: str
    failsafes: list[dict]
    tracked_s: float
    stats: dict
    hover_thrust_norm: float
    completed: bool


class RefusedArmed(LinkError):
    """The vehicle was armed before the service started: it does not take control."""


class GcPauses:
    """The garbage collector's pauses in this process (``gc.callbacks``): how many per generation
    and how long (a Histogram), for the flight's summary. ``freeze`` first moves every object
    alive now (modules, configs, MAVSDK, numpy) into the permanent generation, so that a full
    collection during the flight scans only what the flight made."""

    def __init__(self):
        self.pauses = Histogram()
        self.by_generation = [0, 0, 0]
        self._t0 = math.nan
        self.frozen = 0

    def _callback(self, phase: str, info: dict) -> None:
        if phase == "start":
            self._t0 = perf_s()
        elif math.isfinite(self._t0):
            self.pauses.add(perf_s() - self._t0)
            self.by_generation[min(int(info.get("generation", 0)), 2)] += 1
            self._t0 = math.nan

    def install(self, freeze: bool = True) -> "GcPauses":
        import gc
        if freeze:
            gc.collect()
            gc.freeze()
            self.frozen = gc.get_freeze_count()
        gc.callbacks.append(self._callback)
        return self

    def remove(self) -> None:
        import gc
        with contextlib.suppress(ValueError):
            gc.callbacks.remove(self._callback)

    def as_dict(self) -> dict:
        return {"pauses_ms": self.pauses.summary_ms(), "by_generation": list(self.by_generation),
                "frozen_objects": self.frozen}


def usage_now():
    """This process's resource usage now (for :func:`process_usage`)."""
    return resource.getrusage(resource.RUSAGE_SELF)


def process_usage(usage0, perf0: float) -> dict:
    """This process's CPU time (every thread: the loop, MAVSDK's, the log writers) since
    ``usage0`` over the wall time since ``perf0`` (1.0: one core busy), and its peak resident
    memory; the bundled plant's CPU (a child, stopped and waited for by now) beside it."""
    u, c = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    wall = perf_s() - perf0
    cpu = (u.ru_utime - usage0.ru_utime) + (u.ru_stime - usage0.ru_stime)
    return {"cpu_s": round(cpu, 3), "wall_s": round(wall, 3),
            "cpu_share": round(cpu / wall, 4) if wall > 0 else None,
            "rss_peak_mb": round(u.ru_maxrss / 1024.0, 1),          # kB on Linux
            "children_cpu_s": round(c.ru_utime + c.ru_stime, 3)}
