"""Closed-loop lockstep flights: the companion's control step against the plant, on the plant's clock.

    python -m hil lockstep --scenario NAME|FILE --trajectory NAME [--seeds N | --seed K]
        [--rate-hz HZ] [--force-observer on|off] [--lag-compensation on|off]
        [--velocity-blend on|off] [--delay-schedule on|off] [--inner-loop autopilot|companion] [--config FILE]
        [--controller NAME] [--duration S] [--latency-ms MS] [--settle-s S] [--clock-ratio R]
        [--link-rtt measured|off] [--log-csv FILE] [--truth-csv FILE] [--speed] [--json]

A measuring tool for the outer loop (issue 9), not a flight: no MAVSDK, no flight sequence, no
take-off, no real-time loop. The plant (:class:`hil.plant.Plant`, the scenario's autopilot
personality) and :class:`companion.service.step.ControlStep` advance together on the plant's
physics clock, so the machine's load cannot change the result: the same seed gives the same
numbers. What is the same as ``companion fly``:

- the controller, the limits and the two options (force observer, lag compensation) are built by
  ``companion.service.cli_fly.prepare`` from the same files and switches, and the step is called as
  the service calls it while tracking (``compute(snap, ref, hover, dt_s, age_s, observe=True)``);
- the hover-thrust estimate is fused as ``FlightService._update_hover`` does (the same filters);
- the telemetry is the plant's MAVLink stream (LOCAL_POSITION_NED and ATTITUDE_QUATERNION asked for
  with SET_MESSAGE_INTERVAL at ``rates.position_hz`` / ``rates.attitude_hz``, with the scenario's
  sensor noise and link faults), decoded and handed to the service's own
  :class:`companion.service.telemetry.Telemetry`, each message ``--latency-ms`` after the plant
  sent it; the age of the position message goes to the step;
- the setpoints are SET_ATTITUDE_TARGET messages packed with pymavlink and fed to the plant, which
  is armed and put in its offboard mode (PX4 OFFBOARD, ArduPilot GUIDED) first;
- the link's round trip is measured as the service's MAVSDK adapter measures it: TIMESYNC
  requests (``tc1`` 0, ``ts1`` the companion's clock, tagged) at
  :data:`companion.core.link_delay.REQUEST_HZ` through the same link as the setpoints (the
  scenario's ``link``), the plant's answers back through it (and ``--latency-ms``), matched by
  :class:`companion.core.link_delay.RoundTrip`, whose estimate goes to the step (``rtt_s``) as the
  service's does (``--link-rtt`` overrides ``outer_loop.lag_compensation.link_rtt``);
- each command (the stream rates, the arm, the mode) is sent as MAVSDK sends it: again after
  :data:`COMMAND_TIMEOUT_S` without its COMMAND_ACK, at most :data:`COMMAND_RETRIES` times (the
  ``confirmation`` field counting), so that a lossy link (the scenario's ``link``, both ways) can
  delay the offboard mode but not leave it unasked; a refused one is asked anew with its retries
  (OFFBOARD asked before any setpoint got through: the service streams ``flight.prestream_s`` of
  them first, so its first request is not refused so). The start point is held until the
  heartbeat shows the vehicle armed in its offboard mode (at most :data:`MODE_WAIT_S`) and then
  ``--settle-s`` more, as the service flies its transition and starts the trajectory only once
  the heartbeat shows OFFBOARD; the force observer learns (``observe``) and the hover-thrust
  estimate fuses only from then too, as the service's do (``HOVER_FUSED``): before it the
  autopilot does not fly the thrust sent (with ``--settle-s 0``, from the start, as before).

``--log-csv FILE`` writes one row per control step of the trajectory (the measured part): its
time ``t_s`` and, named as in ``companion fly``'s flight.csv, the tracking error against the
estimate ``e_x_m e_y_m e_z_m`` (reference minus the newest LOCAL_POSITION_NED) and the hover-thrust
estimate ``hover_thrust_norm`` the step used. ``--truth-csv FILE`` keeps the plant's ground truth
(every setpoint it received, its modes), as ``python -m hil --truth-csv`` does.

``--clock-ratio R`` runs the plant's clock at R plant seconds per second of the companion's (1: the
same clock). A PX4 SITL that cannot keep up with real time is such a plant: in the px4-sih
reference's spiral PX4's clock ran 0.968 of the companion's (``companion fidelity`` measures it
from the recording and flies its counterpart at it), so the vehicle answered the companion's
commands 3 % slower than the companion's clock expected and its velocities read 3 % high.

The vehicle starts at the trajectory's first point, in the air and at rest (:func:`hil.openloop.place`),
and holds it for ``--settle-s`` (the autopilot's estimate settles) before the trajectory, which
alone is measured.
The metrics are those of ``companion.core.metrics.tracking_metrics`` (IAE per axis, eq. 25's
integral of |e|), against the autopilot's estimate as the companion has it (``estimate``: the
newest LOCAL_POSITION_NED, its age and the link's latency old), against the autopilot's estimate
at the step's instant (``estimate_now``: what the estimate is when the reference is; a loop that
runs ``v age`` ahead of the reference looks better in ``estimate`` than it is) and against the
plant's truth.
"""
from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time

import numpy as np

from companion import fidelity_stats as fs
from companion.config import ConfigError

#: MAVSDK's command timeout and retries (a command is sent at most 1 + COMMAND_RETRIES times)
COMMAND_TIMEOUT_S = 0.5
COMMAND_RETRIES = 3
#: the longest the start point is held for the offboard mode to show in the heartbeat
MODE_WAIT_S = 10.0


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="companion plant lockstep",
                                description="closed-loop lockstep flight (a measuring tool for the outer loop)")
    p.add_argument("--scenario", default="default", help="scenario preset (configs/scenarios/) or YAML path")
    p.add_argument("--trajectory", default=None, help="trajectory preset [companion.yaml: trajectory]")
    seeds = p.add_mutually_exclusive_group()
    seeds.add_argument("--seeds", type=int, default=None, help="fly seeds 0..N-1 and give the medians")
    seeds.add_argument("--seed", type=int, default=None, help="one seed (default: the scenario's)")
    p.add_argument("--rate-hz", type=float, default=None, help="control rate [companion.yaml: rates.control_hz]")
    p.add_argument("--force-observer", choices=("on", "off"), default=None)
    p.add_argument("--lag-compensation", choices=("on", "off"), default=None)
    p.add_argument("--velocity-blend", choices=("on", "off"), default=None)
    p.add_argument("--delay-schedule", choices=("on", "off"), default=None)
    p.add_argument("--inner-loop", choices=("autopilot", "companion"), default=None,
                   help="who closes the attitude loop [companion.yaml: inner_loop]")
    p.add_argument("--config", default=None, help="companion settings file [configs/companion.yaml]")
    p.add_argument("--controller", default=None, help="gain preset [companion.yaml: controller]")
    p.add_argument("--duration", type=float, default=None, help="seconds of trajectory (default: all of it)")
    p.add_argument("--latency-ms", type=float, default=5.0,
                   help="telemetry latency added to the plant's link (ms, default 5)")
    p.add_argument("--settle-s", type=float, default=2.0,
                   help="hold the start point this long before the trajectory, not measured (default 2: "
                        "the autopilot's estimate starts off the truth where the scenario has an estimator)")
    p.add_argument("--clock-ratio", type=float, default=1.0,
                   help="plant seconds per second of the companion's clock (default 1; a slow SITL < 1)")
    p.add_argument("--link-rtt", choices=("measured", "off"), default=None,
                   help="the lag compensation adds the measured round trip [companion.yaml: "
                        "outer_loop.lag_compensation.link_rtt]")
    p.add_argument("--log-csv", default=None,
                   help="write the trajectory's rows (t_s, e_x_m e_y_m e_z_m, hover_thrust_norm) here")
    p.add_argument("--truth-csv", default=None, help="write the plant's ground-truth CSV here")
    p.add_argument("--speed", action="store_true",
                   help="also report the CPU time and x real time of each flight (they vary run to run)")
    p.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    return p


class _ArgError(Exception):
    pass


class _Parser(argparse.ArgumentParser):
    def error(self, message):          # one line, exit 2 (the caller prints it)
        raise _ArgError(f"lockstep: {message}")


def _flight_args(a):
    """The ``companion fly`` namespace for these options (its parser: its defaults and checks)."""
    from companion.service import cli_fly

    sub = _Parser(prog="lockstep").add_subparsers()
    argv = ["--log-dir", "/dev/null", "--scenario", a.scenario]
    for flag, value in (("--trajectory", a.trajectory), ("--rate-hz", a.rate_hz), ("--config", a.config),
                        ("--controller", a.controller), ("--force-observer", a.force_observer),
                        ("--lag-compensation", a.lag_compensation),
                        ("--velocity-blend", a.velocity_blend), ("--delay-schedule", a.delay_schedule),
                        ("--inner-loop", a.inner_loop)):
        if value is not None:
            argv += [flag, str(value)]
    fly = cli_fly.add_parser(sub)
    fly.error = _Parser.error.__get__(fly)
    return fly.parse_args(argv)


def _attitude_error_deg(q_cmd: np.ndarray, q_meas: np.ndarray) -> np.ndarray:
    """The angle between the commanded and the measured thrust axes (body z in NED), degrees."""
    def z_axis(q):
        w, x, y, z = q.T
        return np.stack([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)], 1)
    a, b = z_axis(q_cmd), z_axis(q_meas)
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    return np.degrees(np.arccos(np.clip((a * b).sum(1), -1.0, 1.0)))


def fly(pr, scenario: dict, scenario_name: str, seed: int | None, duration_s: float | None,
        latency_s: float, settle_s: float = 0.0, clock_ratio: float = 1.0,
        log_csv: str | None = None, truth_csv: str | None = None) -> dict:
    """One lockstep flight of the prepared flight ``pr`` (``cli_fly.prepare``) on ``scenario``:
    ``settle_s`` holding the start point, then the trajectory (``duration_s`` of it, or all), the
    plant's clock at ``clock_ratio`` plant seconds per companion second; the trajectory's rows
    written to ``log_csv`` and the plant's ground truth to ``truth_csv`` (if given)."""
    from pymavlink.dialects.v20 import common as mavlink

    from companion.core import metrics, quaternion as quat
    from companion.core.link_delay import REQUEST_HZ, RoundTrip, estimate_behind_s
    from companion.service.hover_thrust import FirstOrderLowPass, HoverThrustEstimator
    from companion.service.step import ControlStep, Reference
    from companion.service.telemetry import Telemetry
    from hil.openloop import InitialState, place
    from hil.plant import Plant

    cfg, veh, traj = pr.cfg, pr.setup.vehicle, pr.setup.trajectory
    lag = cfg.lag_compensation
    control = ControlStep.from_settings(cfg, pr.loop_ctl, veh.mass_kg, veh.g, pr.att_loop)
    control.reset()
    plant = Plant(scenario, seed=seed, truth_csv=truth_csv)
    try:
        pt0 = traj.sample(0.0)
        place(plant, InitialState(p_ned_m=np.array(pt0.p, dtype=float)))
        autopilot = scenario["autopilot"]
        if autopilot == "ardupilot" and not int(plant.params.get("GUID_OPTIONS")) & 8:
            # as the service refuses it (sequence._check_ardupilot): thrust would be a climb rate
            raise ConfigError(scenario_name, "params.GUID_OPTIONS", "bit 3 set (thrust is thrust)",
                              int(plant.params.get("GUID_OPTIONS")))
        if cfg.hover_thrust_norm is not None:
            hover0 = cfg.hover_thrust_norm
        else:
            hover0 = plant.params.get("MOT_THST_HOVER" if autopilot == "ardupilot" else "MPC_THR_HOVER")
        hover = HoverThrustEstimator(min(max(hover0, 0.1), 0.9), g=veh.g)
        thr_filter = FirstOrderLowPass(cfg.hover_filter_tau_s)
        thr_lag = FirstOrderLowPass(max(cfg.thrust_lag_s, 1e-6))
        tele = Telemetry(cfg.hover_filter_tau_s)
        snap = tele.snap
        link_rtt = RoundTrip()
        share = lag.uplink_share if lag is not None else 0.5

        gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        rx = mavlink.MAVLink(None)
        rx.robust_parsing = True

        commands: list[list] = []   # [command, params, sends, next send, first send (plant s)]
        retries = 0

        def command(cmd, *params):
            params = (*params, *([0.0] * (7 - len(params))))
            plant.feed(gcs.command_long_encode(1, 1, cmd, 0, *params).pack(gcs))
            commands.append([cmd, params, 1, plant.t_s + COMMAND_TIMEOUT_S, plant.t_s])

        def acknowledged(cmd, result):  # the oldest command of that id waiting for it
            for c in commands:
                if c[0] == cmd:
                    if result != mavlink.MAV_RESULT_ACCEPTED and plant.t_s - c[4] < MODE_WAIT_S:
                        c[2], c[3] = 0, plant.t_s   # refused (no stream yet): asked anew
                    else:
                        commands.remove(c)
                    return

        def resend_due():
            nonlocal retries
            for c in list(commands):
                if plant.t_s + 1e-9 < c[3]:
                    continue
                if c[2] > COMMAND_RETRIES:          # given up (MAVSDK reports a timeout)
                    commands.remove(c)
                    continue
                plant.feed(gcs.command_long_encode(1, 1, c[0], c[2], *c[1]).pack(gcs))
                retries += c[2] > 0
                c[2] += 1
                c[3] = plant.t_s + COMMAND_TIMEOUT_S

        # the streams the service asks for, at its rates; the ones it does not read are stopped
        # (a lockstep run decodes every packet: fewer is faster, and nothing here reads them)
        streams = {mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 1e6 / cfg.position_rate_hz,
                   mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 1e6 / cfg.attitude_rate_hz}
        for mid in (mavlink.MAVLINK_MSG_ID_ATTITUDE, mavlink.MAVLINK_MSG_ID_ODOMETRY,
                    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, mavlink.MAVLINK_MSG_ID_ATTITUDE_TARGET):
            streams[mid] = -1
        for mid, interval_us in streams.items():
            command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mid, interval_us)

        def send(setp):
            f = setp.fields(int(1000 * plant.t_s))
            plant.feed(gcs.set_attitude_target_encode(
                0, 1, 1, f["type_mask"], [float(x) for x in f["q"]], f["body_roll_rate"],
                f["body_pitch_rate"], f["body_yaw_rate"], f["thrust"]).pack(gcs))

        def reference(t, with_jerk):
            pp, vv, aa, yaw, _ = traj.sample_f(t)
            return Reference(pp, vv, aa, yaw, t, traj.jerk_f(t) if with_jerk else None)

        dt_c = cfg.step_s
        hz = plant.physics_hz * clock_ratio       # plant steps per second of the companion's clock
        steps_per = hz * dt_c
        lat_steps = int(round(latency_s * hz))
        # the first setpoint goes out before arming and the mode switch (the stream comes first)
        snap.p, snap.v = np.array(pt0.p, dtype=float), np.zeros(3)
        snap.q, snap.omega = np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3)
        setp, _ = control.compute(snap, reference(0.0, lag is not None), hover.h, dt_c, 0.0)
        send(setp)
        command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196)
        custom = 6 if autopilot == "px4" else 4        # PX4 main mode OFFBOARD / ArduCopter GUIDED
        command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom, 0)

        dur = traj.duration_s if duration_s is None else min(duration_s, traj.duration_s)
        n = int(round(dur / dt_c)) + 1
        n_settle = int(round(settle_s / dt_c))
        p0 = tuple(float(x) for x in pt0.p)
        yaw0 = float(traj.sample_f(0.0)[3])
        zero = (0.0, 0.0, 0.0)
        pending: list[tuple[int, object]] = []          # (step it arrives at, message)
        step = 0
        last_hb = None
        rows_t, rows_ref, rows_est, rows_true, rows_qc, rows_qm = [], [], [], [], [], []
        rows_now, rows_hover, rows_rtt, rows_back = [], [], [], []
        next_sync = 0.0
        cpu0 = time.process_time()
        cpu_plant = 0.0

        def in_mode(hb):
            return (hb is not None and bool(hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                    and ((int(hb.custom_mode) >> 16 & 0xFF) == 6 if autopilot == "px4"
                         else int(hb.custom_mode) == 4))

        k = -n_settle
        wait_max = int(round(MODE_WAIT_S / dt_c)) if n_settle > 0 else 0
        waited, shown = 0, False
        i = -1                          # the control steps so far
        while k < n:
            i += 1
            # the service flies its transition (and fuses the hover thrust and the force
            # observer) only once the heartbeat shows the offboard mode: the settle counts from then
            shown = shown or wait_max == 0 or in_mode(last_hb)
            if not shown and waited < wait_max:
                waited += 1             # the mode not shown yet: hold the start point
                j = -n_settle
            else:
                j = k
                k += 1
            t = j * dt_c
            target = int(round(i * steps_per))
            c0 = time.process_time()
            while step < target:
                plant.step(1)
                step += 1
                for pkt in plant.take_output():
                    for msg in rx.parse_buffer(pkt) or ():
                        pending.append((step + lat_steps, msg))
                while pending and pending[0][0] <= step:
                    _, msg = pending.pop(0)
                    mid, rx_s = msg.get_msgId(), step / hz
                    if mid == mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
                        tele.on_position(rx_s, msg.to_dict())
                    elif mid == mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
                        tele.on_attitude(rx_s, msg.to_dict())
                    elif mid == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
                        last_hb = msg
                    elif mid == mavlink.MAVLINK_MSG_ID_COMMAND_ACK:
                        acknowledged(msg.command, msg.result)
                    elif mid == mavlink.MAVLINK_MSG_ID_TIMESYNC and msg.tc1 != 0:
                        link_rtt.answer(msg.ts1, rx_s)
                if commands:
                    resend_due()
            cpu_plant += time.process_time() - c0
            now = step / hz
            age = now - snap.position_rx_s if snap.position_rx_s is not None else math.nan
            if now >= next_sync:            # the service's TIMESYNC requests, off the step's path
                next_sync = now + 1.0 / REQUEST_HZ
                plant.feed(gcs.timesync_encode(0, link_rtt.request(now)).pack(gcs))
            rtt = link_rtt.estimate(now)
            # settling: the start point held (as the service's transition ends there, its t
            # negative), then the trajectory; the metrics are of the trajectory only
            ref = (reference(t, lag is not None) if j >= 0 else
                   Reference(p0, zero, zero, yaw0, t, zero if lag is not None else None))
            setp, _info = control.compute(snap, ref, hover.h, dt_c, age, observe=shown, rtt_s=rtt)
            send(setp)
            # the hover-thrust estimate, as FlightService._update_hover fuses it while tracking
            if shown and cfg.hover_estimate and math.isfinite(snap.acc_up):
                r33 = float(quat.to_rotation_matrix(quat.qnormalize(snap.q))[2, 2])
                thr_up = thr_filter.update(thr_lag.update(setp.thrust_norm * r33, dt_c), dt_c)
                hover.update(thr_up, snap.acc_up, dt_c)
            if j < 0:
                continue
            rows_t.append(t)
            rows_ref.append(reference(t, False).p)
            rows_est.append(snap.p.copy())
            rows_true.append(np.array(plant.x[0:3]))
            rows_now.append(np.array(plant.est_p, dtype=float))
            rows_qc.append(np.array(setp.q, dtype=float))
            rows_qm.append(snap.q.copy())
            rows_hover.append(hover.h)
            rows_rtt.append(rtt)
            # the estimate's own time: its arrival less the downlink's share of the round trip
            rows_back.append(estimate_behind_s(age, rtt, share))
        cpu = time.process_time() - cpu0
        mode = (None if last_hb is None else
                {"armed": bool(last_hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED),
                 "offboard": (int(last_hb.custom_mode) >> 16 & 0xFF) == 6 if autopilot == "px4"
                 else int(last_hb.custom_mode) == 4})
    finally:
        plant.close()

    ts, pref = np.array(rows_t), np.array(rows_ref, dtype=float)
    pest, ptrue = np.array(rows_est), np.array(rows_true)
    if log_csv is not None:
        _write_log(log_csv, ts, pref - pest, np.array(rows_hover))
    m_est = metrics.tracking_metrics(ts, pref, pest)
    m_true = metrics.tracking_metrics(ts, pref, ptrue)
    m_now = metrics.tracking_metrics(ts, pref, np.array(rows_now))
    # the reference at the estimate's own time as the companion reckons it (its arrival less the
    # downlink's share of the measured round trip) minus the estimate: flight.csv's ea_*_m
    p_back = np.array([traj.sample_f(t - b)[0] for t, b in zip(rows_t, rows_back)], dtype=float)
    m_aligned = metrics.tracking_metrics(ts, p_back, pest)
    rtt_rows = np.array(rows_rtt, dtype=float)
    rtt_ok = rtt_rows[np.isfinite(rtt_rows)]
    att = _attitude_error_deg(np.array(rows_qc), np.array(rows_qm))
    # the whole rotation between commanded and measured (heading included), as companion
    # fidelity measures the recorded flight's
    rot = np.degrees(2 * np.arccos(np.clip(np.abs((np.array(rows_qc) * np.array(rows_qm)).sum(1)), 0.0, 1.0)))
    # the tracking error's share of variance above 1 Hz per axis (white noise puts 40-95 % there)
    grid, e_grid = fs.resample(ts, pest - pref, 0.02)
    share = [round(fs.share_above_hz(e_grid[:, i], 0.02), 5) for i in range(3)]

    def block(m):
        return {"iae_m_s": [round(float(x), 4) for x in m.iae], "iae_total_m_s": round(m.iae_total, 4),
                "rms_3d_m": round(float(np.sqrt((np.asarray(m.rms) ** 2).sum())), 4),
                "max_dev_m": round(m.max_norm, 4)}

    return {"scenario": scenario_name, "autopilot": scenario["autopilot"], "seed": plant.seed,
            "trajectory": pr.setup.trajectory_name, "controller": pr.setup.controller_name,
            "rate_hz": round(1.0 / dt_c, 6), "duration_s": round(float(ts[-1]), 6),
            "latency_ms": round(latency_s * 1e3, 6), "settle_s": round(n_settle * dt_c, 6),
            "force_observer": control.observer is not None, "lag_compensation": lag is not None,
            "velocity_blend": control.blend is not None, "delay_schedule": cfg.delay_schedule is not None,
            "delay_schedule_end": ([round(x, 4) for x in (control.schedule.delay_s, control.schedule.identifier.tau_s,
                                                           control.schedule.k, control.schedule.k_z)]
                                   if control.schedule is not None else None),
            "hover_thrust_end": round(hover.h, 4), "mode_end": mode,
            # speed (CPU time, not wall: the load of a shared machine stretches wall time): the
            # simulated seconds per CPU second of the whole flight, and of the plant's side alone
            # (physics, autopilot, telemetry packed and decoded)
            "speed": {"cpu_s": round(cpu, 3), "x_real_time": round(step / plant.physics_hz / cpu, 2),
                      "plant_us_per_step": round(1e6 * cpu_plant / max(step, 1), 1),
                      "plant_x_real_time": round(step / plant.physics_hz / max(cpu_plant, 1e-9), 2)},
            "flew": bool(mode and mode["armed"] and mode["offboard"]),
            "command_retries": retries, "mode_wait_s": round(waited * dt_c, 6),
            "estimate": {**block(m_est), "share_above_1hz": share}, "truth": block(m_true),
            "estimate_now": block(m_now), "estimate_aligned": block(m_aligned), "clock_ratio": clock_ratio,
            "link_rtt_s": round(float(np.median(rtt_ok)), 6) if rtt_ok.size else None,
            "link_rtt_measured": bool(lag is not None and lag.measured_rtt),
            "timesync": {"requests": link_rtt.requests, "answers": link_rtt.answers,
                         "steps_without": int(rtt_rows.size - rtt_ok.size)},
            "attitude_error_deg": {"p50": round(float(np.percentile(att, 50)), 3),
                                   "p95": round(float(np.percentile(att, 95)), 3),
                                   "rotation_p50": round(float(np.percentile(rot, 50)), 3),
                                   "rotation_p95": round(float(np.percentile(rot, 95)), 3)}}


def _write_log(path: str, ts: np.ndarray, err: np.ndarray, hover: np.ndarray) -> None:
    """The trajectory's rows: ``t_s``, the error against the estimate (reference minus estimate, as
    flight.csv's ``e_*_m``) and the hover-thrust estimate after the step, as flight.csv has it."""
    import csv
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t_s", "e_x_m", "e_y_m", "e_z_m", "hover_thrust_norm"])
        for t, e, h in zip(ts, err, hover):
            w.writerow([repr(float(t)), *(repr(float(x)) for x in e), repr(float(h))])


#: the figures the medians are taken of (path in the per-seed result)
_MEDIAN_KEYS = (("estimate", "iae_total_m_s"), ("estimate", "rms_3d_m"), ("estimate", "max_dev_m"),
                ("truth", "iae_total_m_s"), ("truth", "rms_3d_m"), ("truth", "max_dev_m"),
                ("estimate_now", "iae_total_m_s"), ("estimate_now", "rms_3d_m"),
                ("estimate_now", "max_dev_m"),
                ("estimate_aligned", "iae_total_m_s"), ("estimate_aligned", "rms_3d_m"),
                ("estimate_aligned", "max_dev_m"),
                ("attitude_error_deg", "p50"), ("attitude_error_deg", "p95"),
                ("attitude_error_deg", "rotation_p50"), ("attitude_error_deg", "rotation_p95"))


def medians(runs: list[dict]) -> dict:
    out: dict = {}
    for a, b in _MEDIAN_KEYS:
        out.setdefault(a, {})[b] = round(statistics.median(r[a][b] for r in runs), 4)
    for a in ("estimate", "truth", "estimate_now", "estimate_aligned"):
        out[a]["iae_m_s"] = [round(statistics.median(r[a]["iae_m_s"][i] for r in runs), 4) for i in range(3)]
    out["estimate"]["share_above_1hz"] = [round(statistics.median(r["estimate"]["share_above_1hz"][i] for r in runs), 5)
                                          for i in range(3)]
    return out


def _line(r: dict) -> str:
    """One run's figures: on time first (``estimate_aligned``: the estimate against the reference
    at the estimate's own time, what the service logs as ``ea_*``; the figure issue 9's lines are
    read on), then held (``estimate``: against the newest message, ``age + d_down`` old: it
    carries ``v (age + d_down)`` of the link's latency, and a vehicle that runs that far ahead of
    the path looks better in it), then the truth."""
    a, e, t, q = r["estimate_aligned"], r["estimate"], r["truth"], r["attitude_error_deg"]
    return (f"on time: IAE {a['iae_total_m_s']:.3f} m s (x y z {' '.join(f'{x:.3f}' for x in a['iae_m_s'])}), "
            f"RMS 3-D {a['rms_3d_m']:.3f} m, max {a['max_dev_m']:.3f} m | held: IAE "
            f"{e['iae_total_m_s']:.3f} m s (x y z {' '.join(f'{x:.3f}' for x in e['iae_m_s'])}), "
            f"RMS 3-D {e['rms_3d_m']:.3f} m, max {e['max_dev_m']:.3f} m | truth: IAE "
            f"{t['iae_total_m_s']:.3f} m s, RMS 3-D {t['rms_3d_m']:.3f} m, max {t['max_dev_m']:.3f} m | "
            f"attitude error p50 {q['p50']:.2f} deg, p95 {q['p95']:.2f} deg")


def _per_seed(path: str | None, seed: int | None, n: int) -> str | None:
    """``path`` for one flight; with several seeds, ``NAME.seedK.EXT`` for seed K."""
    if path is None or n == 1:
        return path
    stem, dot, ext = path.rpartition(".")
    return f"{stem}.seed{seed}.{ext}" if dot and "/" not in ext else f"{path}.seed{seed}"


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    parser.error = _Parser.error.__get__(parser)
    try:
        a = parser.parse_args(argv)
        if a.seeds is not None and a.seeds < 1:
            raise _ArgError("lockstep: --seeds must be >= 1")
        if a.duration is not None and not (math.isfinite(a.duration) and a.duration >= 0.1):
            raise _ArgError("lockstep: --duration must be at least 0.1 s")
        if not (math.isfinite(a.latency_ms) and 0.0 <= a.latency_ms <= 1000.0):
            raise _ArgError("lockstep: --latency-ms must be in [0, 1000]")
        if not (math.isfinite(a.settle_s) and 0.0 <= a.settle_s <= 600.0):
            raise _ArgError("lockstep: --settle-s must be in [0, 600]")
        if not (math.isfinite(a.clock_ratio) and 0.1 <= a.clock_ratio <= 10.0):
            raise _ArgError("lockstep: --clock-ratio must be in [0.1, 10]")
        from companion.service import cli_fly
        from hil.scenario import load_scenario
        pr0 = cli_fly.prepare(_flight_args(a))         # checks every file once
        scenario = load_scenario(a.scenario)
    except _ArgError as e:
        print(str(e), file=sys.stderr)
        return 2
    except ConfigError as e:
        print(str(e), file=sys.stderr)
        return 2
    seeds = list(range(a.seeds)) if a.seeds is not None else [a.seed]
    runs = []
    for i, seed in enumerate(seeds):
        pr = pr0 if i == 0 else cli_fly.prepare(_flight_args(a))    # fresh controller memories
        if a.link_rtt is not None and pr.cfg.lag_compensation is not None:
            pr.cfg.lag_compensation.measured_rtt = a.link_rtt == "measured"
        try:
            r = fly(pr, scenario, a.scenario, seed, a.duration, a.latency_ms / 1e3, a.settle_s, a.clock_ratio,
                    log_csv=_per_seed(a.log_csv, seed, len(seeds)),
                    truth_csv=_per_seed(a.truth_csv, seed, len(seeds)))
        except ConfigError as e:
            print(str(e), file=sys.stderr)
            return 2
        except OSError as e:             # --log-csv / --truth-csv not writable
            print(f"lockstep: {e}", file=sys.stderr)
            return 2
        runs.append(r)
        if not a.json:
            print(f"seed {r['seed']}: {_line(r)}")
            if a.speed:
                sp = r["speed"]
                print(f"  CPU {sp['cpu_s']:.2f} s: {sp['x_real_time']:.1f}x real time (the plant's side "
                      f"{sp['plant_us_per_step']:.0f} us per physics step, {sp['plant_x_real_time']:.1f}x)")
    head = runs[0]
    out = {k: head[k] for k in ("scenario", "autopilot", "trajectory", "controller", "rate_hz",
                                "duration_s", "latency_ms", "settle_s", "clock_ratio", "force_observer",
                                "lag_compensation", "velocity_blend", "delay_schedule")}
    keys = ("seed", "flew", "estimate", "truth", "estimate_now", "attitude_error_deg",
            "hover_thrust_end", "mode_end", "command_retries", "mode_wait_s", "delay_schedule_end",
            "estimate_aligned", "link_rtt_s", "link_rtt_measured", "timesync")
    out["runs"] = [{k: r[k] for k in keys + (("speed",) if a.speed else ())} for r in runs]
    if len(runs) > 1:
        out["median"] = medians(runs)
        if not a.json:
            print(f"median of {len(runs)}: {_line(out['median'])}")
    if a.json:
        print(json.dumps(out))
    else:
        print(f"force observer {'on' if head['force_observer'] else 'off'}, lag compensation "
              f"{'on' if head['lag_compensation'] else 'off'}, velocity blend "
              f"{'on' if head['velocity_blend'] else 'off'}, delay schedule "
              f"{'on' if head['delay_schedule'] else 'off'}, link round trip "
              f"{'measured' if head.get('link_rtt_measured') else 'not measured'} ({head['scenario']}, {head['trajectory']}, "
              f"{head['rate_hz']:g} Hz, latency {head['latency_ms']:g} ms)")
    bad = [r["seed"] for r in runs if not r["flew"]]
    if bad:        # the autopilot did not fly the stream to the end: the numbers measure nothing
        print(f"lockstep: seed(s) {bad}: the vehicle was not armed in its offboard mode at the end",
              file=sys.stderr)
        return 1
    return 0
