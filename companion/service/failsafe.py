"""Failsafe checks of the flight service: what is wrong now, and what the service does about it.

No equation of the paper; these are the integrator's expectations listed in the paper notes (the
pilot always wins, no stale setpoints, hard limits, a watchdog on the loop itself). The checks
are pure (time comes in as arguments); the service acts on their verdicts:

======================  =========================================================================
failsafe                action
======================  =========================================================================
``stale_telemetry``     position or attitude older than its limit: send level attitude at hover
                        thrust for ``stale_level_s`` while asking for HOLD, then stop streaming
``left_offboard``       the vehicle left OFFBOARD (RC takeover, autopilot failsafe): stop
                        streaming at once, never switch back, exit non-zero
``geofence``            horizontal distance from home > radius, or height above home out of range:
                        HOLD
``non_finite``          a non-finite value in telemetry or in the controller: nothing non-finite
                        is sent (level hover instead), HOLD
``heartbeat_lost``      no HEARTBEAT for ``heartbeat_timeout_s``: stop streaming so that the
                        autopilot's own offboard-loss failsafe (PX4 COM_OF_LOSS_T ->
                        COM_OBL_RC_ACT) takes over, send no commands, exit after
                        ``heartbeat_exit_s``
``loop_exception``      an exception in the control step: level hover, HOLD
``signal``              SIGTERM / SIGINT: HOLD (or LAND), logs flushed, exit 0
======================  =========================================================================
Tilt and thrust limits are not failsafes: :mod:`companion.service.setpoint` applies them to every
setpoint.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

import numpy as np


class Failsafe(str, Enum):
    STALE_TELEMETRY = "stale_telemetry"
    LEFT_OFFBOARD = "left_offboard"
    GEOFENCE = "geofence"
    NON_FINITE = "non_finite"
    HEARTBEAT_LOST = "heartbeat_lost"
    LOOP_EXCEPTION = "loop_exception"
    SIGNAL = "signal"


@dataclass(frozen=True)
class FailsafeConfig:
    position_max_age_s: float
    attitude_max_age_s: float
    heartbeat_timeout_s: float
    heartbeat_exit_s: float
    stale_level_s: float
    geofence_radius_m: float
    geofence_alt_max_m: float      # height above home, m (up positive)
    geofence_alt_min_m: float      # lowest height above home while tracking (below -> breach)
    # ArduPilot: the longest GUID_TIMEOUT accepted (ArduCopter flies the last setpoint that long
    # after setpoints stop); a longer one is refused before arming
    ardupilot_guid_timeout_max_s: float = 1.0


@dataclass(frozen=True)
class Verdict:
    failsafe: Failsafe
    detail: str


def check_stale(now_s: float, position_rx_s: float | None, attitude_rx_s: float | None,
                cfg: FailsafeConfig) -> Verdict | None:
    """Position or attitude sample older than its limit (or never received)."""
    for name, rx, limit in (("position", position_rx_s, cfg.position_max_age_s),
                            ("attitude", attitude_rx_s, cfg.attitude_max_age_s)):
        if rx is None:
            return Verdict(Failsafe.STALE_TELEMETRY, f"no {name} received")
        age = now_s - rx
        if age > limit:
            return Verdict(Failsafe.STALE_TELEMETRY, f"{name} is {age:.3f} s old (limit {limit} s)")
    return None


def check_heartbeat(now_s: float, heartbeat_rx_s: float | None, cfg: FailsafeConfig) -> Verdict | None:
    if heartbeat_rx_s is None or now_s - heartbeat_rx_s > cfg.heartbeat_timeout_s:
        age = float("inf") if heartbeat_rx_s is None else now_s - heartbeat_rx_s
        return Verdict(Failsafe.HEARTBEAT_LOST, f"no HEARTBEAT for {age:.2f} s "
                                                f"(limit {cfg.heartbeat_timeout_s} s)")
    return None


def check_geofence(p_ned, home_ned, cfg: FailsafeConfig) -> Verdict | None:
    """Cylinder around home: radius, and height above home within [alt_min, alt_max]."""
    # plain floats (the loop checks this every tick before it sends: a few microseconds, against
    # tens for the same arithmetic on 3-element arrays); the same IEEE differences
    px, py, pz = p_ned.tolist() if type(p_ned) is np.ndarray else map(float, p_ned)
    hx, hy, hz = home_ned.tolist() if type(home_ned) is np.ndarray else map(float, home_ned)
    dx, dy, dz = px - hx, py - hy, pz - hz
    if not (math.isfinite(dx) and math.isfinite(dy) and math.isfinite(dz)):
        return None          # a non-finite position is check_finite's (non_finite), not a breach
    horizontal = math.hypot(dx, dy)
    height = -dz
    if horizontal > cfg.geofence_radius_m:
        return Verdict(Failsafe.GEOFENCE, f"{horizontal:.1f} m from home (radius "
                                          f"{cfg.geofence_radius_m} m)")
    if height > cfg.geofence_alt_max_m:
        return Verdict(Failsafe.GEOFENCE, f"{height:.1f} m above home (max {cfg.geofence_alt_max_m} m)")
    if height < cfg.geofence_alt_min_m:
        return Verdict(Failsafe.GEOFENCE, f"{height:.1f} m above home (min {cfg.geofence_alt_min_m} m)")
    return None


def check_finite(**values) -> Verdict | None:
    bad = [k for k, v in values.items() if not np.all(np.isfinite(np.asarray(v, dtype=float)))]
    if bad:
        return Verdict(Failsafe.NON_FINITE, "non-finite " + ", ".join(sorted(bad)))
    return None
