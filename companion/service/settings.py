"""``configs/companion.yaml``: the flight service's settings, their schema and their loader.

No equation of the paper. Units are in the key names (degrees, Hz and seconds at this boundary),
converted once here into :class:`companion.service.service.ServiceSettings` (SI inside). Every key
is checked by the shared config API: unknown key, missing key, wrong type, out of range ->
:class:`companion.config.ConfigError` naming the file, the key and what is allowed (the CLI exits
with status 2).
"""
from __future__ import annotations

import math
from pathlib import Path
from companion.config import CONFIG_DIR, Field, load_config
from companion.service import setpoint as sp
from companion.service.failsafe import FailsafeConfig

DEFAULT_PATH = CONFIG_DIR / "companion.yaml"

#: ``outer_loop.lag_compensation`` (companion.core.lag_compensation: the autopilot's attitude lag)
LAG_COMPENSATION: dict = {
    "enabled": Field(bool, default=False, doc="predict, lead and (optionally) identify the "
                                              "autopilot's attitude lag (--lag-compensation)"),
    "attitude_tau_s": Field(float, min=0.01, max=2.0, default=0.25,
                            doc="first-order time constant of the autopilot's attitude response "
                                "(the value used until identified, and without identify)"),
    "identify": Field(bool, default=False,
                      doc="identify the time constant on line from commanded against measured tilt"),
    "predict": Field(bool, default=True, doc="predict p, v to when the setpoint takes effect"),
    "lead": Field(bool, default=True, doc="feed-forward a_ref + tau * jerk_ref"),
    "tau_min_s": Field(float, min=0.01, max=1.0, default=0.05, doc="identification's lower bound"),
    "tau_max_s": Field(float, min=0.05, max=2.0, default=0.6, doc="identification's upper bound"),
    "identify_window_s": Field(float, min=1.0, max=120.0, default=10.0,
                               doc="forgetting time of the identification"),
    "tau_rate": Field(float, min=0.0, max=1.0, default=0.05,
                      doc="fastest change of the identified time constant, s per s"),
    "min_excitation_deg": Field(float, min=0.0, max=20.0, default=1.0,
                                doc="identify only while the command leads the vehicle by this "
                                    "much (rms tilt)"),
    "delay_s": Field(float, min=0.0, max=0.5, default=0.0,
                     doc="round trip beyond the telemetry age and the measured link's (link_rtt): "
                         "the state predicted by age + it, the reference by its uplink share"),
    "horizon_tau": Field(float, min=0.0, max=2.0, default=1.0,
                         doc="share of tau in the prediction horizon"),
    "accel_blend_s": Field(float, min=0.05, max=10.0, default=0.2,
                           doc="below 1 / this the measured acceleration, above it the lag model's"),
    "thrust_tau_s": Field(float, min=0.0, max=1.0, default=0.05,
                          doc="lag of the vertical acceleration to the collective thrust (motors)"),
    "rate_filter_s": Field(float, min=0.0, max=0.5, default=0.0,
                           doc="low-pass on the velocity of the error rate (0: none)"),
    "delay_predict": Field(bool, default=False,
                           doc="predict over the commands in flight: the lag model's response to the "
                               "setpoints of the last telemetry age + delay (a Smith predictor)"),
    "identify_delay": Field(bool, default=False,
                            doc="identify delay_s on line (the link's round trip beyond the measured "
                                "age) from commanded against measured tilt; delay_s is the start"),
    "delay_max_s": Field(float, min=0.02, max=0.5, default=0.3,
                         doc="upper bound of the identified delay"),
    "delay_rate": Field(float, min=0.0, max=1.0, default=0.05,
                        doc="fastest change of the identified delay, s per s"),
    "link_rtt": Field(str, choices=("measured", "off"), default="off",
                      doc="measured: the link's round trip (MAVLink TIMESYNC, 2 Hz) added to "
                          "delay_s each step; off: delay_s alone (identify_delay: the identified)"),
    "uplink_share": Field(float, min=0.0, max=1.0, default=0.5,
                          doc="the uplink's share of the round trip (the setpoint takes effect "
                              "that much after it is sent; the rest is the state's age beyond its "
                              "arrival); 0.5: a symmetric link (an assumption)"),
}

SCHEMA: dict = {
    "connection": {
        "url": Field(str, default="", doc="MAVSDK address of the autopilot (udpin://HOST:PORT, "
                                          "serial:///dev/serial0:921600 ...); empty: start the "
                                          "bundled simulated vehicle"),
        "timeout_s": Field(float, min=1.0, max=600.0, default=30.0,
                           doc="how long to wait for the autopilot's heartbeat"),
        "plant_scenario": Field(str, default="default",
                                doc="scenario of the bundled plant (configs/scenarios/NAME.yaml or a path)"),
        "plant_speed": Field(float, min=0.1, max=10.0, default=1.0,
                             doc="real-time factor of the bundled plant (1: real time)"),
    },
    "vehicle": Field(str, doc="vehicle file (configs/vehicles/NAME.yaml or a path): mass and limits "
                              "for the position loop"),
    "controller": Field(str, doc="gain file (configs/gains/NAME.yaml or a path)"),
    "trajectory": Field(str, doc="default trajectory (configs/trajectories/NAME.yaml or a path)"),
    "origin": Field(str, choices=("home", "local"), default="home",
                    doc="trajectory coordinates relative to the take-off point (home) or to the "
                        "autopilot's local NED origin"),
    "rates": {
        "control_hz": Field(float, min=20.0, max=250.0, default=100.0, doc="outer-loop rate"),
        "position_hz": Field(float, min=10.0, max=250.0, default=50.0,
                             doc="LOCAL_POSITION_NED rate asked of the autopilot"),
        "attitude_hz": Field(float, min=10.0, max=500.0, default=100.0,
                             doc="ATTITUDE_QUATERNION rate asked of the autopilot"),
    },
    "loop": {
        "sync": Field(str, choices=("telemetry", "timer"), default="telemetry",
                      doc="telemetry: each control tick is driven by the arrival of the driving "
                          "message (computed and sent at once; the timer is its fallback deadline, "
                          "so a stalled stream still trips the stale-telemetry failsafe); timer: "
                          "a fixed-rate deadline, the newest telemetry read at each tick"),
        "drive": Field(str, choices=("position", "attitude"), default="position",
                       doc="sync telemetry: the stream that drives the loop, asked of the "
                           "autopilot at rates.control_hz (position: LOCAL_POSITION_NED, the "
                           "outer loop's feedback; attitude: ATTITUDE_QUATERNION)"),
    },
    "limits": {
        "tilt_max_deg": Field(float, min=5.0, max=60.0, default=35.0,
                              doc="hard tilt limit of every setpoint"),
        "thrust_min_norm": Field(float, min=0.0, max=0.5, default=0.08,
                                 doc="lowest normalised thrust sent"),
        "thrust_max_norm": Field(float, min=0.3, max=1.0, default=0.9,
                                 doc="highest normalised thrust sent"),
        "rate_max_deg_s": Field(float, min=10.0, max=1000.0, default=220.0,
                                doc="body-rate limit with --inner-loop companion"),
    },
    "flight": {
        "takeoff_altitude_m": Field(float, min=1.0, max=50.0, default=2.5),
        "takeoff_timeout_s": Field(float, min=5.0, max=120.0, default=30.0),
        "prestream_s": Field(float, min=1.0, max=10.0, default=1.2,
                             doc="setpoints streamed before OFFBOARD is asked for (PX4 needs >= 1 s)"),
        "offboard_confirm_s": Field(float, min=0.5, max=10.0, default=3.0,
                                    doc="how long the heartbeat may take to show OFFBOARD"),
        "transition_speed_m_s": Field(float, min=0.2, max=10.0, default=2.0,
                                      doc="peak speed of the transition to the trajectory's start"),
        "transition_accel_m_s2": Field(float, min=0.2, max=10.0, default=1.5,
                                       doc="peak acceleration of the transition"),
        "land_at_end": Field(bool, default=True, doc="land and disarm after the trajectory"),
        "land_timeout_s": Field(float, min=5.0, max=300.0, default=60.0),
        "on_signal": Field(str, choices=("hold", "land"), default="hold",
                           doc="what SIGTERM / SIGINT asks of the autopilot"),
        "inner_loop": Field(str, choices=("autopilot", "companion"), default="autopilot",
                            doc="autopilot: stream attitude + thrust; companion: run the paper's "
                                "quaternion attitude loop here and stream body rates + thrust"),
        "estimate_timeout_s": Field(float, min=1.0, max=300.0, default=60.0,
                                    doc="how long to wait for a usable position estimate"),
    },
    "hover_thrust": {
        "estimate": Field(bool, default=True, doc="correct the hover thrust online"),
        "initial_norm": Field(float, min=0.1, max=0.9, default=None,
                              doc="start value; null: read MPC_THR_HOVER (PX4) / MOT_THST_HOVER"),
        "filter_tau_s": Field(float, min=0.0, max=1.0, default=0.1,
                              doc="low-pass on the measured acceleration and the thrust alike"),
        "thrust_lag_s": Field(float, min=0.0, max=0.5, default=0.04,
                              doc="thrust-to-acceleration lag modelled before fusing (motors)"),
    },
    "outer_loop": {
        "force_observer": {
            "enabled": Field(bool, default=False,
                             doc="estimate eq. 7's unmodelled force (drag, wind, a wrong mass) from "
                                 "the velocity and the thrust sent, and feed it forward "
                                 "(companion.core.force_observer); --force-observer overrides"),
            "bandwidth_hz": Field(float, min=0.05, max=10.0, default=3.0,
                                  doc="first-order bandwidth of the estimate"),
            "limit_m_s2": Field(float, min=0.0, max=10.0, default=4.0,
                                doc="largest norm of the estimate"),
            "rate_limit_m_s3": Field(float, min=0.1, max=200.0, default=20.0,
                                     doc="fastest change of the estimate (norm of its rate)"),
            "vertical": Field(bool, default=False,
                              doc="estimate the down axis too; false: the hover-thrust estimate "
                                  "alone corrects the vertical"),
        },
        "lag_compensation": LAG_COMPENSATION,
        "velocity_blend": {
            "enabled": Field(bool, default=False,
                             doc="make the error rate of the velocity plus the low-passed rate of "
                                 "the position over it (companion.core.velocity_blend); "
                                 "--velocity-blend overrides"),
            "tau_s": Field(float, min=0.02, max=10.0, default=0.3,
                           doc="below 1 / this the position's rate, above it the velocity"),
            "limit_m_s": Field(float, min=0.0, max=5.0, default=1.0,
                               doc="largest norm of the blend's correction"),
        },
        "delay_schedule": {
            "enabled": Field(bool, default=False,
                             doc="time-scale the law's bandwidth by the identified round trip of "
                                 "the link (companion.core.delay_schedule); --delay-schedule "
                                 "overrides"),
            "crossover_hz": Field(float, min=0.05, max=20.0, default=0.66,
                                  doc="the gains' crossover behind the attitude lag"),
            "delay_ref_s": Field(float, min=0.0, max=1.0, default=0.15,
                                 doc="the round trip the gains fly with as they are (k = 1 up to it)"),
            "k_min": Field(float, min=0.1, max=1.0, default=0.5, doc="lowest time scale"),
            "k_rate": Field(float, min=0.001, max=10.0, default=1.0,
                            doc="fastest change of the time scale, per s"),
            "vertical": Field(bool, default=False,
                              doc="scale the down axis too (by the thrust's lag)"),
            "attitude_tau_s": Field(float, min=0.05, max=0.6, default=0.25,
                                    doc="where the lag-only fit of the identification starts"),
            "thrust_tau_s": Field(float, min=0.0, max=2.0, default=0.05,
                                  doc="the thrust's lag (the vertical's rule)"),
            "delay_max_s": Field(float, min=0.01, max=1.0, default=0.3,
                                 doc="the identified round trip's upper bound"),
            "identify_window_s": Field(float, min=0.5, max=600.0, default=2.0,
                                       doc="the identification's forgetting window"),
            "delay_rate": Field(float, min=0.0, max=10.0, default=0.5,
                                doc="the identified round trip's fastest change, s per s"),
            "min_excitation_deg": Field(float, min=0.0, max=45.0, default=1.0,
                                        doc="identify only while the command moves this much"),
        },
    },
    "failsafe": {
        "position_max_age_s": Field(float, min=0.02, max=5.0, default=0.3),
        "attitude_max_age_s": Field(float, min=0.01, max=5.0, default=0.2),
        "heartbeat_timeout_s": Field(float, min=1.5, max=30.0, default=3.0,
                                     doc="at least 1.5 s: PX4 sends its heartbeat at 1 Hz"),
        "heartbeat_exit_s": Field(float, min=0.0, max=120.0, default=5.0,
                                  doc="after a heartbeat loss, exit after this long"),
        "stale_level_s": Field(float, min=0.0, max=5.0, default=0.5,
                               doc="level attitude at hover thrust for this long while HOLD is asked"),
        "geofence_radius_m": Field(float, min=1.0, max=10000.0, default=30.0,
                                   doc="horizontal distance from home"),
        "geofence_alt_max_m": Field(float, min=1.0, max=10000.0, default=30.0,
                                    doc="height above home"),
        "geofence_alt_min_m": Field(float, min=-100.0, max=100.0, default=0.3,
                                    doc="lowest height above home while flying the trajectory"),
        "ardupilot_guid_timeout_max_s": Field(
            float, min=0.1, max=3.0, default=1.0,
            doc="ArduPilot: refuse to fly if GUID_TIMEOUT (how long ArduCopter keeps flying the "
                "last setpoint after setpoints stop) is longer than this"),
    },
    "log": {
        "dir": Field(str, default="logs/flights",
                     doc="flight log root (relative paths: to the working directory)"),
    },
}


def load(path: str | Path | None = None) -> dict:
    """The checked settings mapping (defaults filled in)."""
    return load_config(Path(path) if path is not None else DEFAULT_PATH, SCHEMA)


def force_observer(data: dict, override: str | None = None):
    """The force observer's settings (``ForceObserverConfig``) if it is on, else None; ``override``
    ("on" / "off", the command line's ``--force-observer``) beats ``enabled``. A settings mapping
    without the section (a flight recorded before it existed) has no observer."""
    from companion.core.force_observer import ForceObserverConfig

    if "outer_loop" not in data:
        return None
    fo = dict(data["outer_loop"]["force_observer"])
    enabled = fo.pop("enabled")
    on = enabled if override is None else override == "on"
    return ForceObserverConfig(**fo) if on else None


def velocity_blend(data: dict, override: str | None = None):
    """The velocity blend's settings (``VelocityBlendConfig``) if it is on, else None;
    ``override`` ("on" / "off", ``--velocity-blend``) beats ``enabled``. Settings without the
    section (a flight recorded before it existed) have none."""
    from companion.core.velocity_blend import VelocityBlendConfig

    vb = data.get("outer_loop", {}).get("velocity_blend")
    if vb is None:
        return VelocityBlendConfig() if override == "on" else None
    vb = dict(vb)
    enabled = vb.pop("enabled")
    on = enabled if override is None else override == "on"
    return VelocityBlendConfig(**vb) if on else None


def delay_schedule(data: dict, override: str | None = None, file: str = "companion.yaml"):
    """The delay schedule's settings (a dict of :class:`~companion.core.delay_schedule.DelaySchedule`'s
    keyword arguments) if it is on, else None; ``override`` ("on" / "off", ``--delay-schedule``)
    beats ``enabled``. Settings without the section (a flight recorded before it existed) have
    none. ConfigError when ``delay_ref_s`` exceeds ``delay_max_s``."""
    from companion.config import ConfigError
    from companion.core.delay_schedule import DelaySchedule

    ds = data.get("outer_loop", {}).get("delay_schedule")
    if ds is None:
        if override != "on":
            return None
        from companion.schema import validate
        ds = validate({}, SCHEMA["outer_loop"]["delay_schedule"], file)
    ds = dict(ds)
    enabled = ds.pop("enabled")
    if not (enabled if override is None else override == "on"):
        return None
    if ds["delay_ref_s"] > ds["delay_max_s"]:
        raise ConfigError(file, "outer_loop.delay_schedule.delay_ref_s",
                          f"at most delay_max_s ({ds['delay_max_s']})", ds["delay_ref_s"])
    DelaySchedule(**ds)                 # checks the values
    return ds


def service_settings(data: dict, *, connect_url: str, duration_s: float | None = None,
                     inner_loop: str | None = None, rate_hz: float | None = None,
                     file: str = "companion.yaml", force_observer_override: str | None = None,
                     velocity_blend_override: str | None = None,
                     delay_schedule_override: str | None = None):
    """ServiceSettings (SI) from a checked mapping, with command-line overrides."""
    from companion.service.service import ServiceSettings

    lim, fl, fs, ht, rates = data["limits"], data["flight"], data["failsafe"], data["hover_thrust"], data["rates"]
    if lim["thrust_min_norm"] >= lim["thrust_max_norm"]:
        from companion.config import ConfigError
        raise ConfigError(file, "limits.thrust_min_norm",
                          f"less than limits.thrust_max_norm ({lim['thrust_max_norm']})",
                          lim["thrust_min_norm"])
    return ServiceSettings(
        connect_url=connect_url,
        connect_timeout_s=data["connection"]["timeout_s"],
        control_rate_hz=float(rate_hz or rates["control_hz"]),
        position_rate_hz=rates["position_hz"],
        attitude_rate_hz=rates["attitude_hz"],
        limits=sp.Limits(math.radians(lim["tilt_max_deg"]), lim["thrust_min_norm"],
                         lim["thrust_max_norm"], math.radians(lim["rate_max_deg_s"])),
        failsafe=FailsafeConfig(**{k: float(v) for k, v in fs.items()}),
        takeoff_altitude_m=fl["takeoff_altitude_m"],
        takeoff_timeout_s=fl["takeoff_timeout_s"],
        prestream_s=fl["prestream_s"],
        offboard_confirm_s=fl["offboard_confirm_s"],
        transition_speed_m_s=fl["transition_speed_m_s"],
        transition_accel_m_s2=fl["transition_accel_m_s2"],
        land_at_end=fl["land_at_end"],
        land_timeout_s=fl["land_timeout_s"],
        on_signal=fl["on_signal"],
        inner_loop=inner_loop or fl["inner_loop"],
        hover_estimate=ht["estimate"],
        hover_thrust_norm=ht["initial_norm"],
        hover_filter_tau_s=ht["filter_tau_s"],
        thrust_lag_s=ht["thrust_lag_s"],
        estimate_timeout_s=fl["estimate_timeout_s"],
        duration_s=duration_s,
        force_observer=force_observer(data, force_observer_override),
        # a settings mapping without the section (a flight recorded before it existed) ran on the
        # timer
        loop_sync=data["loop"]["sync"] if "loop" in data else "timer",
        loop_drive=data["loop"]["drive"] if "loop" in data else "position",
        velocity_blend=velocity_blend(data, velocity_blend_override),
        delay_schedule=delay_schedule(data, delay_schedule_override, file),
    )


def lag_compensation(data: dict, switch: str | None = None, file: str = "companion.yaml"):
    """A :class:`~companion.core.lag_compensation.LagCompensation` from the checked
    ``outer_loop.lag_compensation`` (``switch`` "on" / "off": the command line's override), or None
    when it is off. ConfigError when the bounds are out of order."""
    from companion.config import ConfigError
    from companion.core.lag_compensation import LagCompensation

    lc = dict(data["outer_loop"]["lag_compensation"])
    if not (switch == "on" or (switch is None and lc.pop("enabled"))):
        return None
    lc.pop("enabled", None)
    key = "outer_loop.lag_compensation."
    if not lc["tau_min_s"] < lc["tau_max_s"]:
        raise ConfigError(file, key + "tau_min_s", f"less than tau_max_s ({lc['tau_max_s']})",
                          lc["tau_min_s"])
    if not lc["tau_min_s"] <= lc["attitude_tau_s"] <= lc["tau_max_s"]:
        raise ConfigError(file, key + "attitude_tau_s", f"in [tau_min_s, tau_max_s] "
                          f"([{lc['tau_min_s']}, {lc['tau_max_s']}])", lc["attitude_tau_s"])
    if lc.get("identify_delay") and not lc["delay_s"] <= lc.get("delay_max_s", 0.3):
        raise ConfigError(file, key + "delay_s", f"at most delay_max_s ({lc['delay_max_s']})",
                          lc["delay_s"])
    return LagCompensation(**lag_kwargs(lc))


def lag_kwargs(lc: dict) -> dict:
    """:class:`~companion.core.lag_compensation.LagCompensation`'s arguments from the keys of
    ``outer_loop.lag_compensation`` (``enabled`` left out; ``link_rtt`` measured / off as
    ``measured_rtt``; a key a settings file from before it lacks takes the class's default)."""
    kw = {k: v for k, v in lc.items() if k not in ("enabled", "link_rtt", "attitude_tau_s")}
    kw["tau_s"] = lc["attitude_tau_s"]
    kw["measured_rtt"] = lc.get("link_rtt", "off") == "measured"
    return kw


def describe() -> list[str]:
    from companion.config import describe_schema
    return describe_schema(SCHEMA)
