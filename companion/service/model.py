"""The flight service's data: its settings (SI), its loop statistics, its result and exit codes.

No equation of the paper. :func:`companion.service.settings.service_settings` builds
:class:`ServiceSettings` from configs/companion.yaml.
"""
from __future__ import annotations

from dataclasses import dataclass

from companion.service import setpoint as sp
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
    # outer_loop.force_observer (companion.core.force_observer.ForceObserverConfig); None: off
    force_observer: object | None = None

    @property
    def step_s(self) -> float:
        return 1.0 / self.control_rate_hz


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

    def as_dict(self) -> dict:
        n = max(self.steps, 1)
        s = max(self.sends, 1)
        return {"steps": self.steps, "missed_steps": self.missed, "overruns": self.overruns,
                "late_max_ms": 1e3 * self.late_max_s, "late_mean_ms": 1e3 * self.late_sum_s / n,
                "compute_max_ms": 1e3 * self.compute_max_s,
                "send_latency_max_ms": 1e3 * self.send_latency_max_s,
                "send_latency_mean_ms": 1e3 * self.send_latency_sum_s / s,
                "sends": self.sends, "send_failures": self.send_failures}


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
