"""The closed loop of Fig. 2 in simulation: trajectory (eq. 21) -> position loop -> attitude loop
(eq. 20 error quaternion) -> mixer (eq. 8) -> rigid body (eqs. 6-7), with the paper's disturbances,
scored by eq. 22.

Three rates, each an integer multiple of the next (``physics_hz`` a multiple of ``rate_att_hz``, a
multiple of ``rate_pos_hz``):

- ``rate_pos_hz`` (default 100): sample the reference, run :class:`PositionLoop` (the position
  controller's output plus the disturbance's position noise is the wanted acceleration), sample
  the wind force (held until the next position step) and record one row of the result;
- ``rate_att_hz`` (default 500): run :class:`AttitudeLoop` (torque form; the attitude noise, in
  rad/s^2 like the controller output, is scaled by the inertia and added; with feed-forward the
  error rate is ``omega_ff - omega``, ``omega_ff`` the angular velocity of the attitude that
  realises the reference acceleration, from the analytic reference one position step ahead,
  expressed in the vehicle's current body axes at each position step and clipped to the rate
  limits) and mix the collective thrust and the torque into rotor-speed commands
  (``Mixer``, held between attitude steps);
- ``physics_hz`` (default 1000, at least 1000): one RK4 step of :class:`Quadrotor`.

Telemetry latency (``latency_s``, default 0): the companion acts on a vehicle state that is
``latency_s`` old (MAVLink transport, the autopilot's estimator and the companion's queue). The
position loop and the rate feed-forward see position, velocity and attitude through a pure delay
line of ``round(latency_s * physics_hz)`` physics steps (``dt_s = 1 / physics_hz``); before the
run has lasted that long they see the start state (the vehicle was at rest there). The attitude
loop stands in for the flight controller's and sees the true state; the scores (eq. 22) are of the
true state. The latency used, on the physics step grid, is recorded in the result.

The vehicle starts at rest, level, rotors at hover speed, at ``start_m``: by default the
trajectory's declared vehicle start (an attribute ``start_m`` when the trajectory has one; the
paper's eq. 21 run starts at the origin), else the trajectory's first point. The model's ground
plane is at ``ground_z_m`` (NED, default 0; ``None`` for none).

Loop settings (the PX4 parameters MPC_TILTMAX_AIR, MPC_THR_MIN / MPC_THR_MAX, MC_*RATE_MAX,
MC_YAW_WEIGHT, the feed-forward switch and the thrust projection) come from the gain file's
``loop`` section (:data:`LOOP_KEYS`); absent keys take PX4's defaults (:data:`LOOP_DEFAULTS`).

Gain-file layout this module reads (``configs/gains/*.yaml``): ``position`` and ``attitude`` are
controller specs for ``controllers.build`` (3 channels each; position output in m/s^2, attitude
output in rad/s^2); ``loop`` as above; ``rates`` (optional) ``rate_pos_hz`` / ``rate_att_hz``.

Autopilot attitude response (``attitude_lag_s``, default 0: off, the simulator as it was): on
the real vehicle the companion sends an attitude setpoint and the autopilot's cascade follows it
(PX4 offboard attitude mode: the attitude P law ``w_sp = MC_ROLL_P e`` clipped to the rate limits,
then the rate loop; no body-rate feed-forward from the companion), about a first-order lag of
``1 / MC_ROLL_P`` = 0.15 s, slower on a soft vehicle. With ``attitude_lag_s = tau > 0`` the
wanted attitude ``q_d`` goes through that law first: at each attitude step the filtered attitude
``q_f`` turns by ``clip(e / tau, -rate_max, rate_max) dt_s`` (``e`` the error vector from ``q_f``
to ``q_d``, eq. 20), and the attitude loop tracks ``q_f`` with ``q_f``'s own rate as its
feed-forward (in place of the reference's): the vehicle's attitude follows ``q_d`` about as
``1 / (tau s + 1)``. The lag used is recorded in the result.

``force_observer`` (a :class:`~companion.core.force_observer.ForceObserverConfig`, default None:
off, as in the paper) runs the external-force observer at the position rate on the model's
velocity and attitude and the thrust commanded at the previous position step, and feeds its
estimate forward (``accel_offset``; frozen on a step after a position-loop limit acted); its
estimate is recorded (``SimResult.force_obs``, nan when off).

Pure: no files, no clocks; randomness only from the disturbance, seeded with ``seed`` (recorded in
the result, and the estimator's own generator when one is given). ``lag_compensation`` (a :class:`~companion.core.lag_compensation.LagCompensation`,
default None: off) runs in the position step as in the flight service (identification on the
vehicle's attitude, prediction with no telemetry age, the lead from the trajectory's ``jerk_f``);
it is reset at the start.

The autopilot's position estimate (``estimator``, an :class:`~companion.core.estimator.Estimator`,
default None: the companion sees the true state, the simulator as it was): on the vehicle the
companion is sent EKF2's estimate, which wanders slowly about the truth, and the autopilot flies
its attitude on its estimated attitude. With an estimator it is advanced at each position step
(``update(t, dt_pos, v_true, q_true)``, from the true state of that instant); the position loop,
the rate feed-forward, the force observer and the lag compensation see the delayed state (above)
plus the estimate's error of now (``p + error_p``, ``v + error_v``, ``q (x) error_q``: the error's
change over a few tens of milliseconds is negligible next to its correlation time of seconds),
and the attitude loop, standing in for the autopilot that steers its estimated attitude onto the
setpoint, tracks ``q_d (x) error_q*``. The estimate of the position now is recorded
(``SimResult.p_est``; empty when off), and so is the position the position loop saw
(``SimResult.p_seen``: delayed, and with the estimate's error when on): the plant's flights
(``python -m hil lockstep``) are scored against the position the companion has.

``velocity_blend`` (a :class:`~companion.core.velocity_blend.VelocityBlend`, default None: off)
runs in the position step as in the flight service (``companion/service/step.py``): on the
position and velocity the position loop sees, each position step a fresh sample, its residual
added to the velocity the loop acts on (after the lag compensation's prediction when that is on),
the force observer keeping the telemetry's velocity; it is reset at the start. Without an
estimator its residual is about zero (the velocity is the exact rate of the position).

The inner loops run on plain floats (the model's ``step_flat`` and the mixer's
``rotor_speeds_f``); numpy arrays are built once at the end.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping

import numpy as np

from companion.core import controllers, disturbance as disturbance_mod, metrics
from companion.core.attitude_loop import AttitudeLoop, error_vector_fast
from companion.core.errors import ParameterError
from companion.core.force_observer import thrust_accel
from companion.core.mixer import Mixer
from companion.core.position_loop import THRUST_PROJECTIONS, PositionLoop
from companion.core.quadrotor import Quadrotor
from companion.core.vehicle import VehicleParams

#: keys of a gain file's ``loop`` section: (allowed, meaning); every key is optional
LOOP_KEYS: dict[str, str] = {
    "tilt_max_deg": "number in (0, 90): largest tilt the position loop asks for (PX4 MPC_TILTMAX_AIR)",
    "thrust_min_norm": "number in [0, 1): least collective thrust, fraction of the vehicle's max (MPC_THR_MIN)",
    "thrust_max_norm": "number in (0, 1], > thrust_min_norm and able to hold the weight (MPC_THR_MAX)",
    "rate_max_deg_s": "number or list of 3 numbers > 0: body-rate limits of the rate form (MC_*RATE_MAX)",
    "feedforward": "true or false: feed the reference acceleration (position loop) and the reference attitude's body rate (attitude loop) forward",
    "thrust_projection": "planned or current: tilt the collective thrust is projected with (position_loop)",
    "yaw_weight": "number in (0, 1]: heading share of the attitude error, roll/pitch first (PX4 MC_YAW_WEIGHT)",
}
#: PX4's defaults for the keys of ``loop``
LOOP_DEFAULTS: dict[str, Any] = {
    "tilt_max_deg": 45.0, "thrust_min_norm": 0.12, "thrust_max_norm": 1.0,
    "rate_max_deg_s": [220.0, 220.0, 200.0], "feedforward": True, "thrust_projection": "planned",
    "yaw_weight": 1.0,
}
_ZERO3 = (0.0, 0.0, 0.0)
_NAN3 = (math.nan,) * 3
#: a run whose position error grows beyond this (m) is stopped as diverged
DIVERGE_ERROR_M = 1000.0


@dataclass(frozen=True)
class LoopSettings:
    """The loop settings (limits, feed-forward, projections) in SI units for one vehicle."""

    tilt_max_rad: float
    thrust_min_n: float
    thrust_max_n: float
    rate_max_rad_s: tuple[float, float, float]
    feedforward: bool = True
    thrust_projection: str = "planned"
    yaw_weight: float = 1.0

    @classmethod
    def from_mapping(cls, loop: Mapping[str, Any] | None, vehicle: VehicleParams) -> "LoopSettings":
        """From a gain file's ``loop`` section (None or missing keys: PX4 defaults).

        Raises ``ParameterError("loop.<key>", <allowed>, <value>)``.
        """
        d = dict(LOOP_DEFAULTS)
        for k, v in (loop or {}).items():
            if k not in LOOP_KEYS:
                raise ParameterError(f"loop.{k}", f"not a known key; allowed: {', '.join(LOOP_KEYS)}", v)
            d[k] = v

        def num(key, lo, hi, lo_open, hi_open):
            v = d[key]
            ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
            ok = ok and (v > lo if lo_open else v >= lo) and (v < hi if hi_open else v <= hi)
            if not ok:
                raise ParameterError(f"loop.{key}", LOOP_KEYS[key], v)
            return float(v)

        tilt = num("tilt_max_deg", 0.0, 90.0, True, True)
        tmin = num("thrust_min_norm", 0.0, 1.0, False, True)
        tmax = num("thrust_max_norm", 0.0, 1.0, True, False)
        if tmax <= tmin or tmax * vehicle.max_thrust_n <= vehicle.weight_n:
            raise ParameterError("loop.thrust_max_norm", f"{LOOP_KEYS['thrust_max_norm']} (hover "
                                 f"needs {vehicle.hover_thrust_norm:.3f} on {vehicle.name})", tmax)
        r = d["rate_max_deg_s"]
        rl = list(r) if isinstance(r, (list, tuple)) else [r, r, r]
        if len(rl) != 3 or not all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                   and math.isfinite(x) and x > 0 for x in rl):
            raise ParameterError("loop.rate_max_deg_s", LOOP_KEYS["rate_max_deg_s"], r)
        ff = d["feedforward"]
        if not isinstance(ff, bool):
            raise ParameterError("loop.feedforward", LOOP_KEYS["feedforward"], ff)
        tp = d["thrust_projection"]
        if tp not in THRUST_PROJECTIONS:
            raise ParameterError("loop.thrust_projection", LOOP_KEYS["thrust_projection"], tp)
        yw = num("yaw_weight", 0.0, 1.0, True, False)
        return cls(math.radians(tilt), tmin * vehicle.max_thrust_n, tmax * vehicle.max_thrust_n,
                   tuple(math.radians(float(x)) for x in rl), ff, tp, yw)


@dataclass
class SimResult:
    """One closed-loop run, sampled at the position-loop rate (row k at ``t[k] = k / rate_pos_hz``).

    States are the vehicle's at ``t[k]``; commands are the ones computed from them at ``t[k]``
    (the attitude-loop quantities ``torque_nm`` / ``att_terms`` are those of the last attitude
    step before ``t[k]``). NED / FRD, SI units.
    """

    t: np.ndarray                    # (N,) s
    p_ref: np.ndarray                # (N, 3) m
    v_ref: np.ndarray                # (N, 3) m/s
    a_ref: np.ndarray                # (N, 3) m/s^2
    yaw_ref: np.ndarray              # (N,) rad
    p: np.ndarray                    # (N, 3) m
    v: np.ndarray                    # (N, 3) m/s
    q: np.ndarray                    # (N, 4) body -> NED
    omega: np.ndarray                # (N, 3) rad/s body
    q_d: np.ndarray                  # (N, 4) wanted attitude
    thrust_n: np.ndarray             # (N,) collective thrust command, N
    accel_cmd: np.ndarray            # (N, 3) wanted acceleration (feed-forward + control + noise), m/s^2
    pos_terms: dict[str, np.ndarray]  # per-term position-controller outputs, each (N, 3) m/s^2
    att_terms: dict[str, np.ndarray]  # per-term attitude-controller outputs, each (N, 3) rad/s^2
    torque_nm: np.ndarray            # (N, 3) body torque command, N m
    rotors_rad_s: np.ndarray         # (N, 4) rotor speeds, rad/s
    wind_n: np.ndarray               # (N, 3) wind force, N NED
    noise_pos: np.ndarray            # (N, 3) position-loop noise, m/s^2
    noise_att: np.ndarray            # (N, 3) attitude-loop noise of the last attitude step, rad/s^2
    saturated: np.ndarray            # (N,) bool: a position-loop limit acted
    att_saturated: np.ndarray        # (N,) bool: the attitude controller's output was clipped
    metrics: metrics.TrackingMetrics  # eq. 22 IAE per axis and total, RMS, max over the run
    seed: int
    vehicle: str
    rate_pos_hz: float
    rate_att_hz: float
    physics_hz: float
    loop: LoopSettings
    max_thrust_n: float
    disturbance: dict[str, Any] = field(default_factory=dict)   # seeds and spec (replayable)
    off_grid_steps: dict[str, int] = field(default_factory=dict)
    lag_compensation: dict[str, np.ndarray] = field(default_factory=dict)  # lag_tau_s, lag_horizon_s (N,) when on
    latency_s: float = 0.0           # telemetry latency the position loop saw (physics-step grid)
    attitude_lag_s: float = 0.0      # the autopilot attitude response's lag (0: off)
    # (N, 3) the force observer's estimate (its negative is fed forward), m/s^2; nan: off
    force_obs: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    # (N, 3) the autopilot's estimate of the position (truth + the estimator's error), m; (0, 3): off
    p_est: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    # (N, 3) the position the position loop acted on (latency_s old; the estimate's when on), m
    p_seen: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))

    @property
    def error(self) -> np.ndarray:
        """Position tracking error ``p_ref - p`` (N, 3), m."""
        return self.p_ref - self.p

    @property
    def tilt_rad(self) -> np.ndarray:
        """Tilt of the body z axis from the vertical (N,), rad."""
        x, y = self.q[:, 1], self.q[:, 2]
        return np.arccos(np.clip(1.0 - 2.0 * (x * x + y * y), -1.0, 1.0))

    @property
    def thrust_norm(self) -> np.ndarray:
        """Collective thrust command as a fraction of the vehicle's maximum (PX4's linear map)."""
        return self.thrust_n / self.max_thrust_n


class SimulationDiverged(RuntimeError):
    """The simulated vehicle left any sensible state; ``t_s`` says when, ``partial`` holds the run so far."""

    def __init__(self, t_s: float, reason: str, partial: "SimResult | None"):
        self.t_s, self.reason, self.partial = t_s, reason, partial
        super().__init__(f"the simulated vehicle diverged at t = {t_s:.3f} s: {reason}")


def _rotate_f(q, vx: float, vy: float, vz: float) -> tuple[float, float, float]:
    """``R(q) v`` with plain floats (body vector -> earth frame; eq. 2)."""
    w, x, y, z = (float(c) for c in q)
    return ((1.0 - 2.0 * (y * y + z * z)) * vx + 2.0 * (x * y - w * z) * vy + 2.0 * (x * z + w * y) * vz,
            2.0 * (x * y + w * z) * vx + (1.0 - 2.0 * (x * x + z * z)) * vy + 2.0 * (y * z - w * x) * vz,
            2.0 * (x * z - w * y) * vx + 2.0 * (y * z + w * x) * vy + (1.0 - 2.0 * (x * x + y * y)) * vz)


def feedforward_body(q, omega_earth, rate_max) -> tuple[float, float, float]:
    """The reference angular velocity ``omega_earth`` (rad/s, earth frame) in the body frame of
    the attitude ``q`` (``R(q)^T omega = R(q*) omega``), each axis clipped to ``rate_max`` (rad/s)."""
    w, x, y, z = q
    bx, by, bz = _rotate_f((w, -x, -y, -z), *omega_earth)
    rx, ry, rz = rate_max
    return (max(-rx, min(rx, bx)), max(-ry, min(ry, by)), max(-rz, min(rz, bz)))


def _attitude_lag_step(q_f, q_d, tau_s: float, dt_s: float, rx: float, ry: float, rz: float):
    """One step of the autopilot's attitude response (module docstring): the P law
    ``w = clip(e / tau_s, -rate_max, rate_max)`` on the error vector ``e`` from ``q_f`` to ``q_d``
    (eq. 20, body axes of ``q_f``), ``q_f`` turned by ``w dt_s``; returns (new ``q_f``, ``w``)."""
    ex, ey, ez = error_vector_fast(q_d, q_f)
    wx = max(-rx, min(rx, ex / tau_s))
    wy = max(-ry, min(ry, ey / tau_s))
    wz = max(-rz, min(rz, ez / tau_s))
    hx, hy, hz = 0.5 * wx * dt_s, 0.5 * wy * dt_s, 0.5 * wz * dt_s
    n = math.sqrt(hx * hx + hy * hy + hz * hz)
    c, s = math.cos(n), (math.sin(n) / n if n > 1e-12 else 1.0)
    dw, dx, dy, dz = c, s * hx, s * hy, s * hz
    aw, ax, ay, az = q_f
    w = aw * dw - ax * dx - ay * dy - az * dz
    x = aw * dx + ax * dw + ay * dz - az * dy
    y = aw * dy - ax * dz + ay * dw + az * dx
    z = aw * dz + ax * dy - ay * dx + az * dw
    m = 1.0 / math.sqrt(w * w + x * x + y * y + z * z)
    return (w * m, x * m, y * m, z * m), (wx, wy, wz)


def _mul_conj(a, b) -> tuple[float, float, float, float]:
    """``a (x) b*`` of two unit quaternions [w, x, y, z] (Hamilton), as floats."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b[0], -b[1], -b[2], -b[3]
    return (aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw)


def _ratio(fast: float, slow: float, what: str) -> int:
    r = fast / slow
    n = int(round(r))
    if n < 1 or abs(r - n) > 1e-9 * max(1.0, r):
        raise ParameterError(what, f"an integer multiple, here {fast:g} / {slow:g}", r)
    return n


def _start_point(trajectory, start_m) -> np.ndarray:
    if start_m is None:
        start_m = getattr(trajectory, "start_m", None)
    if start_m is None:
        start_m = trajectory.sample(0.0).p
    p0 = np.asarray(start_m, dtype=float)
    if p0.shape != (3,) or not np.isfinite(p0).all():
        raise ParameterError("start_m", "3 finite numbers (NED, m)", start_m)
    return p0


def simulate(vehicle: VehicleParams, trajectory, position_ctrl_spec: Mapping[str, Any],
             attitude_ctrl_spec: Mapping[str, Any], disturbance=None, duration_s: float | None = None,
             rate_pos_hz: float = 100.0, rate_att_hz: float = 500.0, physics_hz: float = 1000.0,
             seed: int = 0, progress: Callable[[float], None] | None = None, *,
             loop: Mapping[str, Any] | LoopSettings | None = None, start_m=None,
             ground_z_m: float | None = 0.0, diverge_error_m: float = DIVERGE_ERROR_M,
             lag_compensation=None, latency_s: float = 0.0, force_observer=None,
             attitude_lag_s: float = 0.0, estimator=None, velocity_blend=None) -> SimResult:
    """Fly ``trajectory`` with the two controllers on ``vehicle``; see the module docstring.

    ``disturbance``: a disturbance-file mapping (built here with ``seed``), a built
    ``disturbance.Disturbance``, or None (still air). ``duration_s``: None for the trajectory's.
    ``progress(fraction)`` is called about every 1 % of the run and with 1.0 at the end.
    ``diverge_error_m``: a position error beyond it stops the run (:class:`SimulationDiverged`).
    ``latency_s``: telemetry latency (s, >= 0) of the state the position loop acts on, rounded to
    whole physics steps (module docstring).
    ``force_observer``: a ``ForceObserverConfig`` (module docstring) or None.
    ``attitude_lag_s``: the autopilot's attitude response (s, >= 0; 0: off), module docstring.
    ``estimator``: the autopilot's position estimate (a fresh ``Estimator``; module docstring) or None.
    ``velocity_blend``: a ``VelocityBlend`` (module docstring) or None.
    Raises ``ValueError`` for bad arguments, :class:`SimulationDiverged` if the vehicle diverges.
    """
    if duration_s is None:
        duration_s = float(trajectory.duration_s)
    duration_s = float(duration_s)
    if not (math.isfinite(duration_s) and duration_s > 0.0):
        raise ParameterError("duration_s", "a number > 0", duration_s)
    for name, v in (("rate_pos_hz", rate_pos_hz), ("rate_att_hz", rate_att_hz), ("physics_hz", physics_hz)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise ParameterError(name, "a number > 0", v)
    if physics_hz < 1000.0:
        raise ParameterError("physics_hz", "at least 1000", physics_hz)
    if not (isinstance(latency_s, (int, float)) and not isinstance(latency_s, bool)
            and math.isfinite(latency_s) and 0.0 <= latency_s <= 1.0):
        raise ParameterError("latency_s", "a number in [0, 1] (s)", latency_s)
    n_lat = int(round(float(latency_s) * physics_hz))
    if not (isinstance(attitude_lag_s, (int, float)) and not isinstance(attitude_lag_s, bool)
            and math.isfinite(attitude_lag_s) and 0.0 <= attitude_lag_s <= 5.0):
        raise ParameterError("attitude_lag_s", "a number in [0, 5] (s)", attitude_lag_s)
    att_lag = float(attitude_lag_s)
    n_att = _ratio(rate_att_hz, rate_pos_hz, "rate_att_hz / rate_pos_hz")
    n_phys = _ratio(physics_hz, rate_att_hz, "physics_hz / rate_att_hz")
    dt_pos, dt_att, dt_phys = 1.0 / rate_pos_hz, 1.0 / rate_att_hz, 1.0 / physics_hz
    lim = loop if isinstance(loop, LoopSettings) else LoopSettings.from_mapping(loop, vehicle)

    if isinstance(disturbance, disturbance_mod.Disturbance):
        dist = disturbance
        dist.reset()
    else:
        dist = disturbance_mod.build(disturbance, seed)
    seed = int(dist.seed)

    pos_ctrl = controllers.build(position_ctrl_spec, dt_pos, 3)
    att_ctrl = controllers.build(attitude_ctrl_spec, dt_att, 3)
    ploop = PositionLoop(pos_ctrl, vehicle.mass_kg, vehicle.g, lim.tilt_max_rad, lim.thrust_min_n,
                         lim.thrust_max_n, feedforward=lim.feedforward,
                         thrust_projection=lim.thrust_projection)
    aloop = AttitudeLoop(att_ctrl, vehicle.inertia, lim.rate_max_rad_s, yaw_weight=lim.yaw_weight)
    mixer = Mixer(vehicle)
    model = Quadrotor(vehicle, ground_z_m=ground_z_m)
    obs = None if force_observer is None else force_observer.build(vehicle.g)
    est = estimator
    blend = velocity_blend
    if blend is not None:
        blend.reset()
    weight = vehicle.mass_kg * vehicle.g

    p0 = _start_point(trajectory, start_m)
    x = model.pack(model.hover_state(p=p0, yaw=float(trajectory.sample(0.0).yaw)))
    n_rows = int(round(duration_s * rate_pos_hz)) + 1

    # recorded rows (plain lists; arrays at the end)
    rec: dict[str, list] = {k: [] for k in (
        "t", "p_ref", "v_ref", "a_ref", "yaw_ref", "p", "v", "q", "omega", "q_d", "thrust_n",
        "accel_cmd", "torque_nm", "rotors", "wind", "noise_pos", "noise_att", "sat", "att_sat",
        "force_obs", "p_est", "p_seen")}
    pos_terms: dict[str, list] = {}
    att_terms: dict[str, list] = {}

    ix, iy, iz = (float(c) for c in vehicle.inertia)
    step_flat = model.step_flat
    rotor_speeds_f = mixer.rotor_speeds_f
    torque_f = aloop.update_torque_f
    pos_noise, att_noise, wind_force = dist.position_noise, dist.attitude_noise, dist.wind_force
    cn = dist.control_noise
    noise_window = None if cn is None else (cn.t_start_s, cn.t_end_s)
    tq = (0.0, 0.0, 0.0)
    na = (0.0, 0.0, 0.0)
    every = max(1, n_rows // 100)
    t = 0.0

    def result(rows: int) -> SimResult:
        arr = {k: np.array(v[:rows], dtype=float) for k, v in rec.items() if k not in ("sat", "att_sat")}
        lag_rows = {k: arr.pop(k) for k in ("lag_tau_s", "lag_horizon_s") if k in arr}
        p_est = arr.pop("p_est").reshape(-1, 3)
        p_seen = arr.pop("p_seen").reshape(-1, 3)
        tt = arr["t"]
        m = metrics.tracking_metrics(tt, arr["p_ref"], arr["p"])
        return SimResult(
            t=tt, p_ref=arr["p_ref"], v_ref=arr["v_ref"], a_ref=arr["a_ref"], yaw_ref=arr["yaw_ref"],
            p=arr["p"], v=arr["v"], q=arr["q"], omega=arr["omega"], q_d=arr["q_d"],
            thrust_n=arr["thrust_n"], accel_cmd=arr["accel_cmd"],
            pos_terms={k: np.array(v[:rows], dtype=float) for k, v in pos_terms.items()},
            att_terms={k: np.array(v[:rows], dtype=float) for k, v in att_terms.items()},
            torque_nm=arr["torque_nm"], rotors_rad_s=arr["rotors"], wind_n=arr["wind"],
            noise_pos=arr["noise_pos"], noise_att=arr["noise_att"],
            saturated=np.array(rec["sat"][:rows], dtype=bool),
            force_obs=arr["force_obs"].reshape(-1, 3),
            att_saturated=np.array(rec["att_sat"][:rows], dtype=bool),
            metrics=m, seed=seed, vehicle=vehicle.name, rate_pos_hz=float(rate_pos_hz),
            rate_att_hz=float(rate_att_hz), physics_hz=float(physics_hz), loop=lim,
            max_thrust_n=float(vehicle.max_thrust_n),
            disturbance=dist.describe(),
            off_grid_steps={"position": int(pos_ctrl.off_grid_steps),
                            "attitude": int(att_ctrl.off_grid_steps)},
            lag_compensation=lag_rows, latency_s=n_lat / float(physics_hz),
            attitude_lag_s=att_lag, p_est=p_est, p_seen=p_seen)

    # the reference, and (with feed-forward) the body rate of the attitude that realises the
    # reference acceleration alone (differential flatness), differenced over one position step
    refs = [trajectory.sample(k * dt_pos) for k in range(n_rows + 1)]
    lag = lag_compensation
    if lag is not None:
        lag.reset()
        jerk_f = getattr(trajectory, "jerk_f", None)
        lag_tau = rec["lag_tau_s"] = []
        lag_h = rec["lag_horizon_s"] = []
    # in the earth frame: the body rates of the reference attitude belong to *its* body axes,
    # which the vehicle's own body axes match only as far as its heading does (the paper
    # vehicle's heading wanders by tens of degrees); each position step expresses them in the
    # vehicle's current body frame (feedforward_body) before clipping to the rate limits
    omega_ffs_earth = [None] * n_rows
    rate_max = tuple(float(r) for r in lim.rate_max_rad_s)
    if lim.feedforward:
        q_refs = [ploop.command_from_accel(r.a, r.yaw).q_d_f for r in refs]
        for k in range(n_rows):
            wx, wy, wz = error_vector_fast(q_refs[k + 1], q_refs[k])
            omega_ffs_earth[k] = _rotate_f(q_refs[k], wx / dt_pos, wy / dt_pos, wz / dt_pos)

    # the delay line of the telemetry: a ring of the states after the last n_lat + 1 physics
    # steps; the slot written next (seen_head) holds the one n_lat steps old
    seen_line = [x] * (n_lat + 1) if n_lat else None
    # the autopilot's attitude response: the filtered attitude the attitude loop tracks
    q_f = tuple(float(c) for c in x[6:10]) if att_lag > 0.0 else None
    rx_max, ry_max, rz_max = rate_max
    seen_head, seen_size = 0, n_lat + 1
    for k in range(n_rows):
        t = k * dt_pos
        ref = refs[k]
        xs = x if seen_line is None else seen_line[seen_head]    # what the companion sees
        if est is not None:     # ... as the autopilot estimates it (module docstring)
            if k > 0:
                est.update(t, dt_pos, x[3:6], x[6:10])
            ep, ev = est.error_p, est.error_v
            xs = ((xs[0] + ep[0], xs[1] + ep[1], xs[2] + ep[2], xs[3] + ev[0], xs[4] + ev[1],
                   xs[5] + ev[2]) + tuple(est.attitude(xs[6:10])) + tuple(xs[10:]))
            rec["p_est"].append((x[0] + ep[0], x[1] + ep[1], x[2] + ep[2]))
        wff = (None if omega_ffs_earth[k] is None or q_f is not None
               else feedforward_body(xs[6:10], omega_ffs_earth[k], rate_max))
        p = x[0:3]
        v = x[3:6]
        ex, ey, ez = ref.p[0] - p[0], ref.p[1] - p[1], ref.p[2] - p[2]
        if not (ex * ex + ey * ey + ez * ez < diverge_error_m ** 2):
            raise SimulationDiverged(t, f"position error {math.sqrt(ex * ex + ey * ey + ez * ez):.1f} m "
                                        f"(limit {diverge_error_m:g} m)", result(len(rec["t"])) if rec["t"] else None)
        npos = pos_noise(t, dt_pos)
        force = _NAN3
        if obs is not None:
            if k > 0:       # the thrust of the last position step acted since (in newtons: hover m g)
                qw, qx, qy, qz = xs[6:10]      # what the companion sees (latency_s old)
                tax, tay, taz = thrust_accel(thrust, weight, vehicle.g, qw, qx, qy, qz)
                force = obs.update(xs[3], xs[4], xs[5], tax, tay, taz, dt_pos, frozen=cmd.saturated)
            else:
                force = obs.estimate
            nx, ny, nz = npos.tolist()
            offset = (nx - force[0], ny - force[1], nz - force[2])
        else:
            offset = npos
        vs = xs[3:6]
        if blend is not None:       # the residual, added to the velocity the loop acts on
            blend.update(xs[0:3], vs, dt_pos, True)
            br = (blend.rx, blend.ry, blend.rz)
            if lag is None:
                vs = (vs[0] + br[0], vs[1] + br[1], vs[2] + br[2])
        try:
            if lag is None:
                cmd = ploop.update(ref.p, ref.v, ref.a, ref.yaw, xs[0:3], vs, dt_pos,
                                   accel_offset=offset, q=xs[6:10])
            else:
                lag.observe(tuple(xs[6:10]), dt_pos)
                pp, vp = lag.predict(tuple(xs[0:3]), tuple(vs), 0.0, dt_pos)
                if blend is not None:
                    vp = (vp[0] + br[0], vp[1] + br[1], vp[2] + br[2])
                rp, rv, ra = lag.reference(tuple(ref.p.tolist()), tuple(ref.v.tolist()),
                                           tuple(ref.a.tolist()), None if jerk_f is None else jerk_f(t))
                cmd = ploop.update(rp, rv, ra, ref.yaw, pp, vp, dt_pos, accel_offset=offset, q=xs[6:10])
                lag.commanded(cmd.accel_f, cmd.q_d_f, dt_pos)
                lag_tau.append(lag.tau_s)
                lag_h.append(lag.horizon_s)
        except ValueError as e:  # non-finite state from the model
            raise SimulationDiverged(t, str(e), result(len(rec["t"])) if rec["t"] else None) from None
        wind = wind_force(t, dt_pos)
        fwx, fwy, fwz = wind.tolist()
        qd = cmd.q_d_f
        thrust = cmd.thrust_n
        # the attitude the autopilot steers the vehicle to: its estimated attitude onto q_d
        qd_ap = qd if est is None else _mul_conj(qd, est.error_q)

        rec["t"].append(t)
        rec["p_ref"].append(ref.p)
        rec["v_ref"].append(ref.v)
        rec["a_ref"].append(ref.a)
        rec["yaw_ref"].append(ref.yaw)
        rec["p"].append(p)
        rec["p_seen"].append(xs[0:3])
        rec["v"].append(v)
        rec["q"].append(x[6:10])
        rec["omega"].append(x[10:13])
        rec["q_d"].append(qd)
        rec["thrust_n"].append(thrust)
        rec["accel_cmd"].append(cmd.accel_f)
        rec["torque_nm"].append(tq)
        rec["rotors"].append(x[13:17])
        rec["wind"].append((fwx, fwy, fwz))
        rec["noise_pos"].append(npos)
        rec["noise_att"].append(na)
        rec["sat"].append(cmd.saturated)
        rec["force_obs"].append(force)
        rec["att_sat"].append(aloop.saturated)
        for name, val in cmd.terms_f.items():
            pos_terms.setdefault(name, []).append(val)
        for name, val in att_ctrl.terms_f.items():
            att_terms.setdefault(name, []).append(val)
        if progress is not None and k % every == 0:
            progress(k / n_rows)
        if k == n_rows - 1:
            break

        noisy = noise_window is not None and noise_window[0] <= t + dt_pos and t < noise_window[1]
        for j in range(n_att):
            ta = t + j * dt_att
            na = att_noise(ta, dt_att).tolist() if noisy else _ZERO3
            try:
                if q_f is None:
                    tx, ty, tz = torque_f(qd_ap, x[6:10], x[10:13], dt_att, na, wff)
                else:
                    q_f, w_f = _attitude_lag_step(q_f, qd_ap, att_lag, dt_att, rx_max, ry_max, rz_max)
                    wff_f = feedforward_body(x[6:10], _rotate_f(q_f, *w_f), rate_max)
                    tx, ty, tz = torque_f(q_f, x[6:10], x[10:13], dt_att, na, wff_f)
            except ValueError as e:
                raise SimulationDiverged(ta, str(e), result(len(rec["t"]))) from None
            tq = (tx, ty, tz)
            c1, c2, c3, c4 = rotor_speeds_f(thrust, tx, ty, tz)
            if seen_line is None:
                for _ in range(n_phys):
                    x = step_flat(x, c1, c2, c3, c4, dt_phys, fwx, fwy, fwz)
            else:
                for _ in range(n_phys):
                    x = step_flat(x, c1, c2, c3, c4, dt_phys, fwx, fwy, fwz)
                    seen_line[seen_head] = x
                    seen_head = (seen_head + 1) % seen_size
        if not math.isfinite(math.fsum(x)):
            raise SimulationDiverged(t + dt_pos, "non-finite vehicle state", result(len(rec["t"])))

    if progress is not None:
        progress(1.0)
    return result(len(rec["t"]))
