"""Plant scenarios: the YAML files under ``configs/scenarios/`` (schema and loader).

Not an equation of the paper; a scenario picks the vehicle (eqs. 7-8, ``configs/vehicles/``), the
disturbance (section 4.3's white noise on the control inputs and section 2's random square wave,
``configs/disturbances/``), the sensor noise, the link faults, an RC takeover, the battery and the
autopilot's parameters. Every key is checked on load (``companion.config``): an unknown key, a
missing one, a wrong type or an out-of-range value is a ConfigError naming file, key and what is
allowed (the CLI exits with status 2).

Keys (all optional; ``docs/plant.md`` has the full table)::

    notes: "free text"
    vehicle: z410                    # preset name or path (configs/vehicles/)
    autopilot: px4                   # px4 | ardupilot
    seed: 0                          # link faults, sensor noise and disturbance are seeded from it
    physics_hz: 1000
    home: {lat_deg: 47.397742, lon_deg: 8.545594, alt_m: 488.0}
    start: {north_m: 0.0, east_m: 0.0, yaw_deg: 0.0}
    disturbance: none                # preset name or path (configs/disturbances/)
    sensor_noise: {position_m: 0.0, velocity_m_s: 0.0, attitude_rad: 0.0, gyro_rad_s: 0.0}
    estimator: {enabled: false, gps_rate_hz: 10, gps_noise_m: 0.05, gps_drift_m: [0.125, 0.22],
                gps_drift_tau_s: 7, baro_rate_hz: 20, baro_noise_m: 0.1, baro_drift_m: 0.45,
                baro_drift_tau_s: 18, fusion: loop, fusion_bandwidth_rad_s: 0.5,
                gps_vel_noise_m_s: [0.06, 0.077, 0.158], accel_noise_m_s2: [0, 0, 0],
                imu_rate_hz: 250, ekf_gps_pos_noise_m: 0.9, ekf_gps_vel_noise_m_s: 0.4,
                ekf_baro_noise_m: 3.5, ekf_process_noise_m2_s3: [6e-3, 6e-3, 2e-3],
                ekf_tilt_gain_rad_s_m: 0.00118,
                attitude_drift_deg: [1, 1, 3], attitude_drift_tau_s: [3, 3, 10],
                attitude_bias_deg: [0, 0, 0]}
                                     # companion/core/estimator.py: PX4 EKF2-like wander of the position
    gps: {fix_at_s: 0.0, lost_at_s: null, lost_duration_s: null}
    px4: {allocation: torque_authority, gyro_cutoff_hz: 0, dgyro_cutoff_hz: 0,
          yaw_torque_cutoff_hz: 0}      # geometry: PX4's control allocation (hil/px4_allocation.py)
    battery: {cells: 4, capacity_mah: 4000, v_full_cell: 4.2, v_empty_cell: 3.5,
              hover_current_a: 12.0,
              sag: {enabled: false, start_s: 0.0, thrust_loss_per_min: 0.02, max_loss: 0.25}}
    params: {MPC_THR_HOVER: 0.45}    # autopilot parameters at boot (default MPC_THR_HOVER: the
                                     # vehicle's true hover thrust)
    link: {loss_rate: 0, latency_s: 0, jitter_s: 0, duplicate_rate: 0, corrupt_rate: 0,
           heartbeat_stop_at_s: null, heartbeat_stop_duration_s: null,
           silence_at_s: null, silence_duration_s: null, direction: both}
    rc_takeover: {at_s: null, reference: boot, mode: hold}   # reference: boot | offboard
    telemetry_rates_hz: {ATTITUDE_QUATERNION: 100}           # override the default rates
    truth_rate_hz: 50.0
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

from companion.config import ConfigError, Field, load_yaml, resolve_preset, validate
from companion.core.estimator import DEFAULTS as _EST
from hil.params import ARDUPILOT_PARAMS, PX4_PARAMS
from hil.telemetry import DEFAULT_RATES_HZ
from pymavlink.dialects.v20 import common as mavlink

_OPT_S = dict(min=0.0, max=1e6, default=None)

_STREAM_NAMES = {mavlink.mavlink_map[i].msgname: i for i in DEFAULT_RATES_HZ}

SCENARIO_SCHEMA: dict = {
    "notes": Field(str, default=None, doc="free text"),
    "vehicle": Field(str, default="z410", doc="vehicle preset name or path (configs/vehicles/)"),
    "autopilot": Field(str, choices=("px4", "ardupilot"), default="px4",
                       doc="which autopilot the plant imitates"),
    "seed": Field(int, min=0, max=2**32 - 1, default=0, doc="seed of every random process"),
    "physics_hz": Field(int, min=250, max=4000, default=1000, doc="physics (and rate loop) rate"),
    "home": {
        "lat_deg": Field(float, min=-89.0, max=89.0, default=47.397742, doc="home latitude"),
        "lon_deg": Field(float, min=-180.0, max=180.0, default=8.545594, doc="home longitude"),
        "alt_m": Field(float, min=-500.0, max=9000.0, default=488.0, doc="home altitude AMSL"),
    },
    "start": {
        "north_m": Field(float, min=-1e4, max=1e4, default=0.0, doc="start position, north of home"),
        "east_m": Field(float, min=-1e4, max=1e4, default=0.0, doc="start position, east of home"),
        "yaw_deg": Field(float, min=-360.0, max=360.0, default=0.0, doc="start heading"),
    },
    "disturbance": Field(str, default="none", doc="disturbance preset name or path"),
    "sensor_noise": {
        "position_m": Field(float, min=0.0, max=10.0, default=0.0, doc="std dev per axis"),
        "velocity_m_s": Field(float, min=0.0, max=10.0, default=0.0, doc="std dev per axis"),
        "attitude_rad": Field(float, min=0.0, max=0.5, default=0.0, doc="std dev per axis"),
        "gyro_rad_s": Field(float, min=0.0, max=5.0, default=0.0, doc="std dev per axis"),
    },
    "estimator": {
        "enabled": Field(bool, default=_EST["enabled"],
                         doc="an EKF-like position estimate (companion/core/estimator.py) instead of the truth"),
        "gps_rate_hz": Field(float, min=1.0, max=50.0, default=_EST["gps_rate_hz"], doc="GPS sample rate"),
        "gps_noise_m": Field(float, min=0.0, max=10.0, default=_EST["gps_noise_m"], doc="GPS white noise, std per axis"),
        "gps_drift_m": Field(list, length=2, item=Field(float, min=0.0, max=20.0), default=_EST["gps_drift_m"],
                             doc="[north, east] std of the GPS's slow wander (Gauss-Markov)"),
        "gps_drift_tau_s": Field(float, min=0.1, max=1e4, default=_EST["gps_drift_tau_s"], doc="its correlation time"),
        "baro_rate_hz": Field(float, min=1.0, max=200.0, default=_EST["baro_rate_hz"], doc="baro sample rate"),
        "baro_noise_m": Field(float, min=0.0, max=10.0, default=_EST["baro_noise_m"], doc="baro white noise, std"),
        "baro_drift_m": Field(float, min=0.0, max=20.0, default=_EST["baro_drift_m"], doc="std of the baro's slow wander"),
        "baro_drift_tau_s": Field(float, min=0.1, max=1e4, default=_EST["baro_drift_tau_s"], doc="its correlation time"),
        "fusion": Field(str, choices=("loop", "ekf2"), default=_EST["fusion"],
                        doc="loop: a fixed second-order loop on the position samples; ekf2: EKF2's "
                            "structure (prediction on the estimated attitude, GPS velocity fused)"),
        "fusion_bandwidth_rad_s": Field(float, min=0.05, max=20.0, default=_EST["fusion_bandwidth_rad_s"],
                                        doc="loop: natural frequency of the correction loop"),
        "gps_vel_noise_m_s": Field(list, length=3, item=Field(float, min=0.0, max=10.0),
                                   default=_EST["gps_vel_noise_m_s"],
                                   doc="ekf2: GPS velocity white noise [north, east, down] (SIH's)"),
        "accel_noise_m_s2": Field(list, length=3, item=Field(float, min=0.0, max=50.0), default=_EST["accel_noise_m_s2"],
                                  doc="ekf2: accelerometer white noise [x, y, z] body, std per IMU sample"),
        "imu_rate_hz": Field(float, min=10.0, max=10000.0, default=_EST["imu_rate_hz"], doc="ekf2: the IMU's sample rate"),
        "ekf_gps_pos_noise_m": Field(float, min=0.01, max=100.0, default=_EST["ekf_gps_pos_noise_m"],
                                     doc="ekf2: GPS position std EKF2 assumes, max(EKF2_GPS_P_NOISE, eph)"),
        "ekf_gps_vel_noise_m_s": Field(float, min=0.01, max=100.0, default=_EST["ekf_gps_vel_noise_m_s"],
                                       doc="ekf2: GPS velocity std EKF2 assumes, max(EKF2_GPS_V_NOISE, s_variance)"),
        "ekf_baro_noise_m": Field(float, min=0.01, max=100.0, default=_EST["ekf_baro_noise_m"], doc="ekf2: EKF2_BARO_NOISE"),
        "ekf_process_noise_m2_s3": Field(list, length=3, item=Field(float, min=1e-7, max=10.0),
                                         default=_EST["ekf_process_noise_m2_s3"],
                                         doc="ekf2: velocity process noise density per axis"),
        "ekf_tilt_gain_rad_s_m": Field(float, min=0.0, max=0.1, default=_EST["ekf_tilt_gain_rad_s_m"],
                                       doc="ekf2: attitude correction per GPS velocity innovation"),
        "attitude_drift_deg": Field(list, length=3, item=Field(float, min=0.0, max=30.0), default=_EST["attitude_drift_deg"],
                                    doc="[roll, pitch, yaw] std of the attitude estimate's wander"),
        "attitude_bias_deg": Field(list, length=3, item=Field(float, min=-30.0, max=30.0), default=_EST["attitude_bias_deg"],
                                   doc="[roll, pitch, yaw] constant error of the attitude estimate"),
        "attitude_drift_tau_s": Field(list, length=3, item=Field(float, min=0.1, max=1e4),
                                      default=_EST["attitude_drift_tau_s"], doc="their correlation times"),
    },
    "px4": {
        "allocation": Field(str, choices=("torque_authority", "geometry"), default="torque_authority",
                            doc="normalised torque -> a fixed angular acceleration, or PX4's control "
                                "allocation on the rotor geometry (hil/px4_allocation.py)"),
        "gyro_cutoff_hz": Field(float, min=0.0, max=1000.0, default=0.0,
                                doc="rate loop's gyro low pass (PX4 IMU_GYRO_CUTOFF), 0 = off"),
        "dgyro_cutoff_hz": Field(float, min=0.0, max=1000.0, default=0.0,
                                 doc="D term's low pass (PX4 IMU_DGYRO_CUTOFF), 0 = off"),
        "yaw_torque_cutoff_hz": Field(float, min=0.0, max=1000.0, default=0.0,
                                      doc="yaw torque low pass (PX4 MC_YAW_TQ_CUTOFF), 0 = off"),
    },
    "gps": {
        "fix_at_s": Field(float, min=0.0, max=1e6, default=0.0,
                          doc="time after boot at which the position estimate becomes valid"),
        "lost_at_s": Field(float, **_OPT_S, doc="time at which it is lost (null: never)"),
        "lost_duration_s": Field(float, **_OPT_S, doc="how long (null: for good)"),
    },
    "battery": {
        "cells": Field(int, min=1, max=14, default=4, doc="cells in series"),
        "capacity_mah": Field(float, min=100.0, max=1e5, default=4000.0, doc="capacity, mAh"),
        "v_full_cell": Field(float, min=3.0, max=4.5, default=4.2, doc="V per cell, full"),
        "v_empty_cell": Field(float, min=2.5, max=4.0, default=3.5, doc="V per cell, empty"),
        "hover_current_a": Field(float, min=0.0, max=500.0, default=12.0, doc="current at hover, A"),
        "sag": {
            "enabled": Field(bool, default=False, doc="lower max thrust over time"),
            "start_s": Field(float, min=0.0, max=1e6, default=0.0, doc="when the sag starts"),
            "thrust_loss_per_min": Field(float, min=0.0, max=1.0, default=0.02,
                                         doc="fraction of max thrust lost per minute"),
            "max_loss": Field(float, min=0.0, max=0.6, default=0.25, doc="largest fraction lost"),
        },
    },
    "params": Field(dict, default={}, item=Field(float, min=-1e9, max=1e9),
                    doc="autopilot parameters at boot, by name"),
    "link": {
        "loss_rate": Field(float, min=0.0, max=1.0, default=0.0, doc="probability a packet is lost"),
        "latency_s": Field(float, min=0.0, max=10.0, default=0.0, doc="one-way delay"),
        "jitter_s": Field(float, min=0.0, max=10.0, default=0.0, doc="extra uniform delay [0, jitter)"),
        "duplicate_rate": Field(float, min=0.0, max=1.0, default=0.0, doc="probability of a copy"),
        "corrupt_rate": Field(float, min=0.0, max=1.0, default=0.0,
                              doc="probability a packet has a flipped byte"),
        "heartbeat_stop_at_s": Field(float, **_OPT_S, doc="HEARTBEAT stops (null: never)"),
        "heartbeat_stop_duration_s": Field(float, **_OPT_S, doc="for how long (null: for good)"),
        "silence_at_s": Field(float, **_OPT_S, doc="the link goes silent both ways (null: never)"),
        "silence_duration_s": Field(float, **_OPT_S, doc="for how long (null: for good)"),
        "direction": Field(str, choices=("both", "downlink", "uplink"), default="both",
                           doc="where loss/latency/jitter/duplicates/corruption apply"),
    },
    "rc_takeover": {
        "at_s": Field(float, **_OPT_S, doc="when the pilot takes over (null: never)"),
        "reference": Field(str, choices=("boot", "offboard"), default="boot",
                           doc="at_s counts from boot or from the first entry into OFFBOARD"),
        "mode": Field(str, choices=("hold", "position"), default="hold",
                      doc="the mode the vehicle switches itself to"),
    },
    "telemetry_rates_hz": Field(dict, default={}, item=Field(float, min=0.0, max=500.0),
                                doc="stream rates by message name: " + ", ".join(sorted(_STREAM_NAMES))),
    "truth_rate_hz": Field(float, min=1.0, max=4000.0, default=50.0, doc="rate of the truth CSV's state rows"),
}


def scenario_path(name_or_path: str) -> Path:
    return resolve_preset("scenarios", name_or_path)


def check_scenario(data: Any, file: str) -> dict:
    """Validate a parsed scenario mapping (also the cross-key rules); returns it with defaults."""
    if data is None:
        data = {}
    sc = validate(data, SCENARIO_SCHEMA, file)
    table = PX4_PARAMS if sc["autopilot"] == "px4" else ARDUPILOT_PARAMS
    specs = {p.name: p for p in table}
    for name, value in sc["params"].items():
        spec = specs.get(name)
        if spec is None:
            raise ConfigError(file, f"params.{name}", f"a {sc['autopilot']} parameter of this plant "
                              f"({', '.join(sorted(specs))})", name)
        if not spec.min <= value <= spec.max:
            raise ConfigError(file, f"params.{name}", f"a number in [{spec.min:g}, {spec.max:g}]", value)
    rates = {}
    for name, hz in sc["telemetry_rates_hz"].items():
        if name not in _STREAM_NAMES:
            raise ConfigError(file, f"telemetry_rates_hz.{name}",
                              "one of " + ", ".join(sorted(_STREAM_NAMES)), name)
        rates[_STREAM_NAMES[name]] = hz
    sc["telemetry_rates_by_id"] = rates
    b = sc["battery"]
    if b["v_empty_cell"] >= b["v_full_cell"]:
        raise ConfigError(file, "battery.v_empty_cell", f"a number < battery.v_full_cell ({b['v_full_cell']:g})",
                          b["v_empty_cell"])
    sc["file"] = file
    return sc


def load_scenario(name_or_path: str | None) -> dict:
    """A scenario by preset name or path (``None``: every default, still checked)."""
    if name_or_path is None:
        return check_scenario({}, "<defaults>")
    path = scenario_path(name_or_path)
    return check_scenario(load_yaml(path), str(path))
