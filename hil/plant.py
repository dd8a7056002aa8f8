"""The MAVLink software plant: the core's quadrotor model (eq. 7 with the rotor forces of eq. 8)
stepped behind a MAVLink 2 endpoint that behaves like PX4 (or ArduPilot) where a companion sees it.

One :class:`Plant` is one vehicle with its autopilot. It knows nothing of clocks or sockets:

- ``feed(data)`` hands it received bytes (one UDP datagram or a chunk of a serial stream),
- ``step(n)`` advances ``n`` physics steps of ``1 / physics_hz`` (lockstep: tests drive it
  directly, deterministic and fast),
- ``take_output()`` returns the packets due to be sent by now.

:mod:`hil.runner` paces it in real time (or at a speed factor) over a transport; tests of the plant
logic drive it in lockstep with pymavlink as the companion.

Per physics step (default 1 kHz): received packets due (after the link's faults) are parsed with
pymavlink's generated dialect and handled by the autopilot; every ``physics_hz / 250`` steps the
autopilot's supervisor (failsafes, land detector) and its position (100 Hz) and attitude (250 Hz)
loops run, with the disturbance's wind force and control noise sampled; the rate loop and the mixer
run every step; the model takes one RK4 step; telemetry due is encoded and queued on the downlink.

The onboard estimate is the truth, or, with the scenario's ``estimator`` on (``default`` and
``px4-sih``), the truth plus an EKF2-like slow wander of the position (:mod:`companion.core.estimator`): the
onboard cascade and the telemetry both see that estimate, the truth CSV keeps the truth. The
scenario's sensor noise is added on top of what is sent to the companion.
"""
from __future__ import annotations

import math

import numpy as np

from companion.config import load_disturbance, load_vehicle
from companion.core import quaternion as quat
from companion.core.mixer import Mixer
from companion.core.quadrotor import Quadrotor
from hil.battery import Battery
from companion.core.estimator import Estimator
from hil.link import FaultyLink, LinkFaults
from hil.params import ARDUPILOT_PARAMS, PX4_PARAMS, ParamTable
from hil.px4_control import Cascade, authority_warning
from hil.telemetry import EARTH_RADIUS_M, Telemetry
from hil.truth import TruthWriter
from pymavlink.dialects.v20 import ardupilotmega as mavlink

RATE_HZ = 500.0        # PX4's rate loop runs at the gyro rate (IMU_GYRO_RATEMAX, 400 Hz on FMUv3)
CONTROL_HZ = 250.0     # attitude loop, supervisor, disturbance sampling
POSITION_HZ = 100.0    # position / velocity loop


class _Collector:
    """The 'file' pymavlink's MAVLink object writes packed messages to: one packet per write."""

    def __init__(self):
        self.packets: list[tuple[bytes, bool]] = []
        self.next_is_heartbeat = False

    def write(self, data: bytes) -> None:
        self.packets.append((bytes(data), self.next_is_heartbeat))
        self.next_is_heartbeat = False


#: ArduPilot's own TIMESYNC requests, one per this many seconds (GCS_MAVLINK _timesync_request)
ARDUPILOT_TIMESYNC_S = 10.0


def _link_faults(link: dict) -> LinkFaults:
    def opt(v):
        return -1.0 if v is None else float(v)
    return LinkFaults(loss_rate=link["loss_rate"], latency_s=link["latency_s"], jitter_s=link["jitter_s"],
                      duplicate_rate=link["duplicate_rate"], corrupt_rate=link["corrupt_rate"],
                      heartbeat_stop_at_s=opt(link["heartbeat_stop_at_s"]),
                      heartbeat_stop_duration_s=opt(link["heartbeat_stop_duration_s"]),
                      silence_at_s=opt(link["silence_at_s"]), silence_duration_s=opt(link["silence_duration_s"]))


class Plant:
    system_id = 1
    component_id = 1

    def __init__(self, scenario: dict, seed: int | None = None, truth_csv: str | None = None):
        self.scenario = scenario
        self.seed = int(scenario["seed"] if seed is None else seed)
        self.vehicle = load_vehicle(scenario["vehicle"])
        self.model = Quadrotor(self.vehicle)
        self.mixer = Mixer(self.vehicle)
        self.physics_hz = int(scenario["physics_hz"])
        self.dt_s = 1.0 / self.physics_hz
        self._rate_div = max(1, int(round(self.physics_hz / RATE_HZ)))
        self.rate_dt_s = self._rate_div * self.dt_s
        self._cmd = (0.0, 0.0, 0.0, 0.0)
        self._ctrl_div = max(1, int(round(self.physics_hz / CONTROL_HZ)))
        self._pos_div = max(1, int(round(CONTROL_HZ / POSITION_HZ)))
        self.ctrl_dt_s = self._ctrl_div * self.dt_s
        self.t_s = 0.0
        self.steps = 0
        self._ctrl_ticks = 0

        ss = np.random.SeedSequence(self.seed)
        up_ss, down_ss, sensor_ss, dist_ss, est_ss = ss.spawn(5)
        dist_seed = int(dist_ss.generate_state(1, dtype=np.uint32)[0])
        self.disturbance = load_disturbance(scenario["disturbance"], seed=dist_seed)

        # parameters: the autopilot's defaults, MPC_THR_HOVER = the vehicle's, then the scenario's
        autopilot = scenario["autopilot"]
        self.params = ParamTable(PX4_PARAMS if autopilot == "px4" else ARDUPILOT_PARAMS,
                                 bytewise=(autopilot == "px4"))
        hover = min(max(self.vehicle.hover_thrust_norm, 0.1), 0.8)
        if "MPC_THR_HOVER" in self.params:
            self.params.set("MPC_THR_HOVER", hover)
        if "MOT_THST_HOVER" in self.params:
            self.params.set("MOT_THST_HOVER", min(max(hover, 0.125), 0.6875))
        for name, value in scenario["params"].items():
            ok, reason = self.params.set(name, value)
            if not ok:
                raise ValueError(reason)
        self.true_hover_thrust_norm = self.vehicle.hover_thrust_norm
        # the onboard cascade and the mode behaviours read PX4-named parameters; for PX4 that is
        # the table on the wire, for ArduPilot a hidden table kept in step with the wire one
        if autopilot == "px4":
            self.control_params = self.params
        else:
            self.control_params = ParamTable(PX4_PARAMS, bytewise=True)

        # MAVLink: one object packs what we send (its sequence numbers), another parses
        self._out = _Collector()
        self.mav = mavlink.MAVLink(self._out, srcSystem=self.system_id, srcComponent=self.component_id)
        self.mav_rx = mavlink.MAVLink(None, srcSystem=self.system_id, srcComponent=self.component_id)
        self.mav_rx.robust_parsing = True
        self.uid = int(ss.generate_state(1, dtype=np.uint64)[0]) & 0x7FFFFFFFFFFFFFFF

        # home and the start state
        home = scenario["home"]
        self.home_lat_deg = home["lat_deg"]
        self.home_lon_deg = home["lon_deg"]
        self.home_alt_m = home["alt_m"]
        self.home_ned = np.zeros(3)            # home is the local origin
        self._ref_lat, self._ref_lon, self._ref_alt = self.home_lat_deg, self.home_lon_deg, self.home_alt_m
        start = scenario["start"]
        st = self.model.resting_state(start["north_m"], start["east_m"], math.radians(start["yaw_deg"]))
        self.x = Quadrotor.pack(st)
        self._v_prev = np.zeros(3)
        self.est_v_dot = np.zeros(3)
        self.wind_n = np.zeros(3)
        self._torque_noise = (0.0, 0.0, 0.0)
        self.estimator = Estimator(scenario["estimator"], np.random.default_rng(est_ss))
        self._update_estimate()

        self.battery = Battery(scenario["battery"], self.vehicle.weight_n)
        self.cascade = Cascade(self.control_params, self.vehicle, self.mixer, scenario["px4"],
                               rate_hz=1.0 / self.rate_dt_s)
        self.authority_warning = authority_warning(self.vehicle, self.mixer.matrix)
        self.telemetry = Telemetry(self, scenario["sensor_noise"], np.random.default_rng(sensor_ss),
                                   scenario["telemetry_rates_by_id"])
        if autopilot == "px4":
            from hil.px4 import Px4Autopilot
            self.autopilot = Px4Autopilot(self)
        else:
            from hil.ardupilot import ArduPilotAutopilot
            self.autopilot = ArduPilotAutopilot(self)

        link = scenario["link"]
        faults = _link_faults(link)
        direction = link["direction"]
        self.downlink = FaultyLink(faults, np.random.default_rng(down_ss), direction in ("both", "downlink"))
        self.uplink = FaultyLink(faults, np.random.default_rng(up_ss), direction in ("both", "uplink"))
        rc = scenario["rc_takeover"]
        self.scenario_rc = None if rc["at_s"] is None else rc
        gps = scenario["gps"]
        self._gps_fix_at = gps["fix_at_s"]
        self._gps_lost = (gps["lost_at_s"], gps["lost_duration_s"])

        self._truth_div = max(1, int(round(self.physics_hz / scenario["truth_rate_hz"])))
        self.truth: TruthWriter | None = None
        if truth_csv:
            self.truth = TruthWriter(truth_csv, {
                "scenario": scenario.get("file", ""), "seed": self.seed, "autopilot": autopilot,
                "vehicle": self.vehicle.name, "physics_hz": self.physics_hz,
                "disturbance": self.disturbance.describe(), "hover_thrust_norm": self.vehicle.hover_thrust_norm,
                "estimator": self.estimator.enabled,
                "warnings": [w for w in (self.authority_warning,) if w],
            })
        self.messages_in = 0
        self.bad_packets_in = 0
        self._timesync_every_s = ARDUPILOT_TIMESYNC_S if autopilot == "ardupilot" else 0.0
        self._timesync_sent_s = 0.0

    # =================================================================================== lockstep
    def feed(self, data: bytes) -> None:
        """Bytes received from the companion (one datagram, or a chunk of a serial stream)."""
        self.uplink.push(bytes(data), self.t_s)
        self._deliver_uplink()

    def step(self, n: int = 1) -> None:
        """Advance ``n`` physics steps."""
        for _ in range(n):
            self._step_once()

    def run_for(self, duration_s: float) -> None:
        self.step(int(round(duration_s / self.dt_s)))

    def take_output(self) -> list[bytes]:
        """Packets to send now (after the downlink's faults)."""
        return self.downlink.pop_due(self.t_s)

    def close(self) -> None:
        if self.truth is not None:
            self.truth.close()

    # ================================================================================== messaging
    def send(self, msg) -> None:
        """Pack and queue one message on the downlink (faults applied there)."""
        is_hb = msg.get_msgId() == mavlink.MAVLINK_MSG_ID_HEARTBEAT
        self.mav.send(msg)
        for data, _ in self._out.packets:
            self.downlink.push(data, self.t_s, is_heartbeat=is_hb)
        self._out.packets.clear()

    def _deliver_uplink(self) -> None:
        for packet in self.uplink.pop_due(self.t_s):
            if self.uplink.silenced(self.t_s):
                continue
            try:
                msgs = self.mav_rx.parse_buffer(packet) or []
            except mavlink.MAVError:
                self.bad_packets_in += 1
                continue
            for msg in msgs:
                if msg.get_type() == "BAD_DATA":
                    self.bad_packets_in += 1
                    continue
                self.messages_in += 1
                self._handle(msg)

    def _handle(self, msg) -> None:
        mtype = msg.get_type()
        if mtype == "PING":
            if msg.target_system == 0:
                self.send(self.mav.ping_encode(msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()))
            return
        if mtype == "TIMESYNC":
            # a request (tc1 0) is answered at once with tc1 the autopilot's clock in ns at
            # microsecond resolution and ts1 echoed: PX4 (MavlinkTimesync::handle_message:
            # hrt_absolute_time() * 1000, sent back to the requester) and ArduPilot
            # (GCS_MAVLINK::handle_timesync: the receive time, micros64() * 1000, broadcast) alike,
            # as the plant handles a packet when it is received; an answer (tc1 != 0) is one to
            # ArduPilot's own requests (below), whose round trip ArduPilot only logs
            if msg.tc1 == 0:
                self.send(self.mav.timesync_encode(int(self.t_s * 1e6) * 1000, msg.ts1))
            return
        self.autopilot.handle(msg)

    def record_setpoint(self, msg) -> None:
        if self.truth is not None:
            d = msg.to_dict()
            d.pop("mavpackettype", None)
            self.truth.event(self.t_s, "setpoint", msg.get_type(), self.autopilot.mode_name(),
                             self.autopilot.armed, _compact(d))

    def record_event(self, name: str, detail: str) -> None:
        if self.truth is not None:
            kind = "command" if name == "command" else "event"
            self.truth.event(self.t_s, kind, name, self.autopilot.mode_name(), self.autopilot.armed, detail)

    # ==================================================================================== physics
    def _update_estimate(self) -> None:
        x = self.x
        est = self.estimator
        if est.enabled:
            ep, ev = est.error_p, est.error_v
            self.est_p = np.array((x[0] + ep[0], x[1] + ep[1], x[2] + ep[2]))
            self.est_v = np.array((x[3] + ev[0], x[4] + ev[1], x[5] + ev[2]))
        else:
            self.est_p = np.array(x[0:3])
            self.est_v = np.array(x[3:6])
        self.est_q = np.array(est.attitude(x[6:10]) if est.enabled else x[6:10])
        self.est_yaw = quat.yaw_of(self.est_q)

    def reset_estimate(self) -> None:
        """Restart the onboard estimate at the current true state (after the state was set)."""
        self.estimator.reset()
        self._update_estimate()

    @property
    def on_ground(self) -> bool:
        return self.x[17] > 0.5

    def position_valid(self) -> bool:
        t = self.t_s
        if t < self._gps_fix_at:
            return False
        lost_at, dur = self._gps_lost
        if lost_at is not None and t >= lost_at and (dur is None or t < lost_at + dur):
            return False
        return True

    def _step_once(self) -> None:
        self.t_s = (self.steps + 1) * self.dt_s
        self.steps += 1
        if self.uplink.pending:
            self._deliver_uplink()
        ap = self.autopilot
        cas = self.cascade
        if self.steps % self._ctrl_div == 0:
            self._control_tick()
        x = self.x
        if self.steps % self._rate_div == 0:
            if ap.armed:
                thrust_max = self.vehicle.max_thrust_n * self.battery.thrust_factor
                self._cmd = cas.rate_step((x[10], x[11], x[12]), self.rate_dt_s, ap.landed, thrust_max)
            else:
                self._cmd = (0.0, 0.0, 0.0, 0.0)
        c1, c2, c3, c4 = self._cmd
        w = self.wind_n
        td = self._torque_noise
        self.x = self.model.step_flat(x, c1, c2, c3, c4, self.dt_s, w[0], w[1], w[2], td[0], td[1], td[2])
        if self.steps % 2 == 0:
            self.telemetry.due(self.t_s)
            if self._timesync_every_s and self.t_s - self._timesync_sent_s > self._timesync_every_s:
                # ArduPilot broadcasts a TIMESYNC request of its own every 10 s (GCS_MAVLINK::
                # update_receive: ts1 micros64() * 1000 + its system id); PX4 streams requests
                # of its own too (10 Hz on an onboard link), not imitated: the companion ignores
                # every request, as it does this one
                self._timesync_sent_s = self.t_s
                self.send(self.mav.timesync_encode(0, int(self.t_s * 1e6) * 1000 + self.system_id))
        if self.truth is not None and self.steps % self._truth_div == 0:
            self.truth.state(self.t_s, ap.mode_name(), ap.armed, self.x, cas.thrust_norm, w)

    def _control_tick(self) -> None:
        t, dt = self.t_s, self.ctrl_dt_s
        x = self.x
        self.estimator.update(t, dt, (x[3], x[4], x[5]), (x[6], x[7], x[8], x[9]))
        self._update_estimate()
        self.est_v_dot = 0.7 * self.est_v_dot + 0.3 * (self.est_v - self._v_prev) / dt
        self._v_prev = self.est_v
        dist = self.disturbance
        self.wind_n = dist.wind_force(t, dt)
        cas = self.cascade
        if dist.control_noise is not None:
            cas.pos.acc_noise = dist.position_noise(t, dt)
            alpha = dist.attitude_noise(t, dt)
            inertia = cas.inertia
            self._torque_noise = (inertia[0] * alpha[0], inertia[1] * alpha[1], inertia[2] * alpha[2])
        ap = self.autopilot
        ap.sync_params()
        ap.supervise()
        run_position = self._ctrl_ticks % self._pos_div == 0
        self._ctrl_ticks += 1
        cas.refresh_gains()
        ap.control(self._pos_div * dt, run_position)
        if cas.level == "attitude":
            cas.attitude_step(self.est_q)
        thrust_n = cas.thrust_norm * self.vehicle.max_thrust_n * self.battery.thrust_factor if ap.armed else 0.0
        self.battery.update(t, dt, thrust_n, ap.armed)

    # ================================================================================== geodesy
    def global_from_ned(self, p) -> tuple[float, float, float]:
        """(lat_deg, lon_deg, alt_m AMSL) of a local NED position (flat earth about the origin)."""
        lat = self._ref_lat + math.degrees(p[0] / EARTH_RADIUS_M)
        lon = self._ref_lon + math.degrees(p[1] / (EARTH_RADIUS_M * math.cos(math.radians(self._ref_lat))))
        return lat, lon, self._ref_alt - p[2]

    def ned_from_global(self, lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
        n = math.radians(lat_deg - self._ref_lat) * EARTH_RADIUS_M if math.isfinite(lat_deg) else float("nan")
        e = (math.radians(lon_deg - self._ref_lon) * EARTH_RADIUS_M * math.cos(math.radians(self._ref_lat))
             if math.isfinite(lon_deg) else float("nan"))
        d = self._ref_alt - alt_m if math.isfinite(alt_m) else float("nan")
        return n, e, d

    def set_home_here(self) -> None:
        self.home_ned = np.array(self.est_p)
        self.home_lat_deg, self.home_lon_deg, self.home_alt_m = self.global_from_ned(self.est_p)

    def set_home(self, lat_deg: float, lon_deg: float, alt_m: float) -> None:
        n, e, d = self.ned_from_global(lat_deg, lon_deg, alt_m)
        if math.isfinite(n) and math.isfinite(e) and math.isfinite(d):
            self.home_ned = np.array([n, e, d])
            self.home_lat_deg, self.home_lon_deg, self.home_alt_m = lat_deg, lon_deg, alt_m

    # ================================================================================ inspection
    def state(self):
        """The true state as a QuadState (for tests and the CLI)."""
        return Quadrotor.unpack(self.x)


def _compact(d: dict) -> str:
    out = []
    for k, v in d.items():
        if isinstance(v, float):
            out.append(f"{k}={v:.6g}")
        elif isinstance(v, (list, tuple)):
            out.append(f"{k}=[" + ",".join(f"{x:.6g}" if isinstance(x, float) else str(x) for x in v) + "]")
        else:
            out.append(f"{k}={v}")
    return " ".join(out)
