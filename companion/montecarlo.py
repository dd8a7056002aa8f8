"""Monte-Carlo conditions drawn around a vehicle file, and the cost of one gain set on one of them.

Used by ``companion tune`` (the tuning cost, docs/tuning.md) and ``companion compare --sweep``
(vehicles drawn from a distribution). Everything here is plain data in, plain data out, so that a
Dask worker on any machine can evaluate a condition: a condition is a JSON-able dict

    {"index", "vehicle": <vehicle-file mapping>, "trajectory": <trajectory spec>,
     "disturbance": <disturbance spec>, "seed", "rate_pos_hz", "latency_s", "duration_s",
     "draw": {...}}

The draws (:data:`DEFAULT_SPREAD`, all seeded by one ``mc_seed``, recorded in the study and the
gain file):

- mass ``x U(0.8, 1.2)``; linear and angular drag ``x logU(0.5, 2)``; inertia ``x logU(0.8, 1.25)``
  (the same factor on the three axes, so the body stays rigid); motor time constant: the file's
  ``+ U(0, 0.03)`` s;
- telemetry latency ``latency_s``: ``U(0, 0.04)`` s, the age of the position, velocity and
  attitude the companion acts on (the simulator's delay line, ``simulate(latency_s=...)``, on its
  1 ms physics steps), on top of the position loop's own sample-and-hold; the position loop runs
  at ``rate_pos_hz`` (a list to draw from; by default the gain files' 100 Hz only);
- wind: the disturbance file (its square-wave wind and control noise, seeded) plus a steady wind
  of ``U(0, 3)`` N in a random horizontal direction from a random start in (0, 10) s;
- the noise seed of the disturbance, one per condition;
- with :data:`PLANT_SPREAD` (the vehicles that fly, e.g. the Z410's tuning) also the **autopilot's
  attitude response** ``attitude_lag_s``: ``U(0.1, 0.3)`` s, the first-order lag with which the
  autopilot's cascade follows the companion's attitude setpoint (``simulate(attitude_lag_s=...)``:
  PX4's ``1 / MC_ROLL_P`` = 0.15 s on the Z410 and on ArduPilot, 0.25 s on PX4 SITL's SIH
  airframe, MC_ROLL_P 4), in place of the simulator's own inner loop with its rate feed-forward.
  Drawn last in each condition; without the key nothing is drawn (the sets of the spread without
  it are the same as before it existed).
- with :data:`FLIGHT_SPREAD` (the Z410's tuning since 2026-12-18) also the **autopilot's position
  estimate** (``estimator``: the plant's EKF2-like estimator, :mod:`companion.core.estimator`,
  with one of the plant scenarios' configurations, ``estimators``: the ``default`` scenario's
  slow-wander loop, ``px4-sih``'s EKF2 structure, or ``"none"`` as on ArduPilot; condition ``i`` on run
  ``i mod R`` of ``R`` takes kind ``(i + i // R) mod K``, so that each pass over the runs shifts
  the kinds by one and ``R x K`` conditions fly each run with each kind) and its seed
  (``estimator_seed``), and the personality's attitude response (``attitude_lag_by_estimator``:
  PX4's ``1 / MC_ROLL_P`` of the plant scenario, +-15 %, drawn in place of ``attitude_lag_s``'s);
  its IAE is against the position the loop saw (``score``, below), as the plant's flights are
  scored. FLIGHT_SPREAD also narrows the latency to the plant's (the lockstep flights' 5 ms link:
  the lag compensation predicts over the age of the message once it has arrived) and the steady
  wind to a light breeze (three of the plant's four scenarios are still air). Drawn after
  everything else.

The outer-loop options (:func:`outer_loop_spec`, ``evaluate(..., outer_loop=...)``): the force
observer and the lag compensation of the flight service (configs/companion.yaml ``outer_loop``,
read through the service's settings loader), as plain data so that a worker builds them fresh for
each run; ``simulate(force_observer=..., lag_compensation=...)`` runs them in the position step.
The velocity blend (``simulate(velocity_blend=...)``) is simulated on the conditions with an
estimator (FLIGHT_SPREAD), where it corrects the estimate's velocity as on the plant; on those
without one the telemetry velocity is the exact rate of the position (both through the same delay
line), its residual about zero, and it is left out (docs/tuning.md).

The score (``score`` of a condition, FLIGHT_SPREAD's ``"seen"``): the IAE against the position
the position loop saw (latency old, the estimate's when there is one), as the plant's lockstep
flights score (``estimate``); ``"estimate_now"``: against the estimate of the instant; absent or
``"truth"``: against the true position, as before. All three are returned.

The cost of a gain set on a condition (:func:`evaluate`): eq. 22's IAE summed over the axes
(m s) plus ``effort_weight`` times the control effort ``integral |u|^2 dt`` of the position
controller's output ``u`` (the wanted acceleration less the feed-forward and the injected noise,
m^2/s^3); a run that diverges costs :data:`DIVERGED_COST`.
"""
from __future__ import annotations

import math
import os
import socket
from pathlib import Path
from typing import Any, Mapping

import numpy as np

#: the spread of the draws around the vehicle file (see the module docstring)
DEFAULT_SPREAD: dict[str, Any] = {
    "mass_factor": [0.8, 1.2],            # uniform
    "drag_factor": [0.5, 2.0],            # log-uniform
    "inertia_factor": [0.8, 1.25],        # log-uniform
    "motor_tau_add_s": [0.0, 0.03],       # uniform, added to the file's motor_tau_s
    "rate_pos_hz": [100.0],               # one of (the gain files' rate)
    "latency_s": [0.0, 0.04],             # uniform telemetry latency
    "wind_n": [0.0, 3.0],                 # uniform magnitude of a steady horizontal wind
    "wind_start_s": [0.0, 10.0],          # uniform
}
#: the spread of the vehicles that fly on an autopilot: DEFAULT_SPREAD and the autopilot's
#: attitude response (module docstring)
PLANT_SPREAD: dict[str, Any] = dict(DEFAULT_SPREAD, attitude_lag_s=[0.1, 0.3])
#: PLANT_SPREAD as the plant flies (module docstring): the autopilot's estimate, taken in turn
#: from the plant scenarios whose ``estimator`` section is named (None: no estimator, the truth),
#: the plant's latency and a light breeze
FLIGHT_SPREAD: dict[str, Any] = dict(
    PLANT_SPREAD, latency_s=[0.003, 0.008], wind_n=[0.0, 1.0], estimators=["default", "px4-sih", "none"],
    # the attitude response of each personality: PX4's 1 / MC_ROLL_P, 6.5 on the Z410 (and
    # ArduPilot's plant), 4 on the SIH airframe, +-15 %
    attitude_lag_by_estimator={"default": [0.13, 0.177], "px4-sih": [0.213, 0.288], "none": [0.13, 0.177]},
    score="seen")
DIVERGED_COST = 1.0e6
#: the control-effort weight (s^4: m^2/s^3 -> m s) of the default cost; on the paper vehicle
#: it makes the effort term 5-10 % of the cost (IAE about 1000 m s, effort 2000-4000 m^2/s^3)
EFFORT_WEIGHT = 0.02


def _log_uniform(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))


def perturb_vehicle(mapping: Mapping[str, Any], rng: np.random.Generator,
                    spread: Mapping[str, Any] = DEFAULT_SPREAD) -> tuple[dict, dict]:
    """A vehicle-file mapping drawn around ``mapping``; (new mapping, the draws)."""
    m = dict(mapping)
    m.pop("notes", None)
    draw = {"mass_factor": float(rng.uniform(*spread["mass_factor"])),
            "drag_factor": _log_uniform(rng, *spread["drag_factor"]),
            "inertia_factor": _log_uniform(rng, *spread["inertia_factor"]),
            "motor_tau_add_s": float(rng.uniform(*spread["motor_tau_add_s"]))}
    m["mass_kg"] = float(m["mass_kg"]) * draw["mass_factor"]
    m["drag_linear"] = [float(x) * draw["drag_factor"] for x in m["drag_linear"]]
    m["drag_angular"] = [float(x) * draw["drag_factor"] for x in m["drag_angular"]]
    m["inertia"] = [float(x) * draw["inertia_factor"] for x in m["inertia"]]
    m["motor_tau_s"] = float(m["motor_tau_s"]) + draw["motor_tau_add_s"]
    return m, draw


def draw_conditions(vehicle_mapping: Mapping[str, Any], runs: list[tuple[dict, Mapping]], n: int,
                    mc_seed: int, *, duration_s: float | None = None,
                    spread: Mapping[str, Any] = DEFAULT_SPREAD) -> list[dict]:
    """``n`` conditions around ``vehicle_mapping``, seeded by ``mc_seed`` (the same seed gives the
    same conditions). ``runs``: (trajectory spec, disturbance-file mapping) pairs, used in turn;
    each condition adds its steady wind to the run's disturbance (to its own steady wind when it
    has one). ``duration_s``: shorten every run (None: the trajectory's own)."""
    if n < 1:
        raise ValueError(f"n: a whole number >= 1, got {n!r}")
    rng = np.random.default_rng([int(mc_seed), 0x7E57])
    out = []
    for i in range(n):
        veh, draw = perturb_vehicle(vehicle_mapping, rng, spread)
        rate = float(spread["rate_pos_hz"][int(rng.integers(len(spread["rate_pos_hz"])))])
        wind = float(rng.uniform(*spread["wind_n"]))
        heading = float(rng.uniform(0.0, 2.0 * math.pi))
        start = float(rng.uniform(*spread["wind_start_s"]))
        seed = int(rng.integers(0, 2 ** 31 - 1))
        latency = float(rng.uniform(*spread["latency_s"]))
        att_lag = float(rng.uniform(*spread["attitude_lag_s"])) if spread.get("attitude_lag_s") else 0.0
        traj, disturbance = runs[i % len(runs)]
        dist = {k: v for k, v in dict(disturbance).items() if k != "notes"}
        force = [wind * math.cos(heading), wind * math.sin(heading), 0.0]
        base = dist.get("constant_wind")
        if base:
            f0 = base["force_n"] if isinstance(base["force_n"], (list, tuple)) else [base["force_n"]] * 3
            dist["constant_wind"] = dict(base, force_n=[float(a) + b for a, b in zip(f0, force)])
        else:
            dist["constant_wind"] = {"force_n": force, "t_start_s": start, "t_end_s": None}
        draw.update(rate_pos_hz=rate, latency_s=latency, wind_n=wind,
                    wind_heading_deg=math.degrees(heading), wind_start_s=start)
        if spread.get("attitude_lag_s"):
            draw["attitude_lag_s"] = att_lag
        dur = float(traj["duration_s"]) if duration_s is None else min(float(duration_s),
                                                                       float(traj["duration_s"]))
        out.append({"index": i, "vehicle": veh, "trajectory": dict(traj), "disturbance": dist,
                    "seed": seed, "rate_pos_hz": rate, "latency_s": latency, "duration_s": dur,
                    "draw": draw})
        if spread.get("attitude_lag_s"):
            out[-1]["attitude_lag_s"] = att_lag
        if spread.get("estimators"):
            kinds = spread["estimators"]
            kind = kinds[(i + i // len(runs)) % len(kinds)]     # each run with each kind in turn
            est_seed = int(rng.integers(0, 2 ** 31 - 1))
            draw.update(estimator=kind, estimator_seed=est_seed)
            if kind != "none":
                out[-1].update(estimator=estimator_config(kind), estimator_seed=est_seed)
            lags = spread.get("attitude_lag_by_estimator")
            if lags:        # the personality's own attitude response, in place of the one above
                att_lag = float(rng.uniform(*lags[kind]))
                draw["attitude_lag_s"] = out[-1]["attitude_lag_s"] = att_lag
        if spread.get("score"):
            out[-1]["score"] = spread["score"]
    return out


def estimator_config(scenario: str) -> dict:
    """The plant scenario ``scenario``'s (configs/scenarios/) ``estimator`` section over the
    estimator's defaults (:data:`companion.core.estimator.DEFAULTS`), as plain data."""
    from companion import config
    from companion.core.estimator import DEFAULTS

    data = config.load_yaml(config.resolve_preset("scenarios", scenario)) or {}
    return {**DEFAULTS, **dict(data.get("estimator") or {})}


def worker_id() -> str:
    """Who evaluated: the Dask worker's address when run on one, else host:pid."""
    try:
        from distributed import get_worker

        return str(get_worker().address)
    except (ImportError, ValueError):
        return f"{socket.gethostname()}:{os.getpid()}"


def itae(t: np.ndarray, e: np.ndarray) -> float:
    """ITAE, ``sum over axes of integral t |e_i| dt`` (trapezoid): recorded beside the IAE, since it
    shows an error that grows late in a run (the criterion of the earlier tuning)."""
    y = t[:, None] * np.abs(e)
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t)[:, None]))


def control_effort(result) -> float:
    """``integral |u|^2 dt`` of the position controller's output ``u`` (m^2/s^3): the wanted
    acceleration less the feed-forward (when on) and the injected noise (trapezoid)."""
    u = result.accel_cmd - result.noise_pos
    if result.loop.feedforward:
        u = u - result.a_ref
    y = np.sum(u * u, axis=1)
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(result.t)))


#: the outer-loop options the simulator runs on every condition (the velocity blend, on those with
#: an estimator, is not among them: module docstring)
SIMULATED_OPTIONS = ("force_observer", "lag_compensation")


def outer_loop_spec(mode: str, settings_path=None) -> dict | None:
    """The outer-loop options as plain data for :func:`evaluate`: ``mode`` "off" -> None (the
    paper's loop); "shipped" -> ``{"force_observer": {...} | None, "lag_compensation": {...} |
    None, "velocity_blend": bool, "settings": path}`` from configs/companion.yaml (or
    ``settings_path``) as the flight service reads it (``companion.service.settings``: the same
    checks, the same values; an option switched off there is None here). ``velocity_blend`` says
    whether the service flies it; the simulator does not run it (module docstring)."""
    if mode == "off":
        return None
    if mode != "shipped":
        raise ValueError(f"outer_loop: 'shipped' or 'off', not {mode!r}")
    from companion.service import settings as st

    path = st.DEFAULT_PATH if settings_path is None else settings_path
    data = st.load(path)
    fo = st.force_observer(data)
    lag = st.lag_compensation(data, file=str(path))       # checked: ConfigError if out of order
    lc = None
    if lag is not None:
        lc = {k: v for k, v in data["outer_loop"]["lag_compensation"].items() if k != "enabled"}
    try:            # the repository's file by its relative name (a study's digest must not
        name = Path(path).resolve().relative_to(st.CONFIG_DIR.resolve().parent).as_posix()
    except ValueError:          # hold a worktree's or a machine's directory)
        name = str(path)
    vb = st.velocity_blend(data)
    return {"force_observer": fo.as_dict() if fo is not None else None, "lag_compensation": lc,
            "velocity_blend": vb is not None, "settings": name,
            "velocity_blend_config": vb.as_dict() if vb is not None else None}


def outer_loop_objects(spec: Mapping[str, Any] | None, estimator: bool = False) -> dict:
    """``simulate``'s keyword arguments for an :func:`outer_loop_spec` (fresh objects: the lag
    compensation keeps state). ``estimator``: the condition has one, so the velocity blend (when
    the service flies it) is simulated too; without one its residual is zero and it is not."""
    if not spec:
        return {}
    from companion.core.force_observer import ForceObserverConfig
    from companion.core.lag_compensation import LagCompensation
    from companion.core.velocity_blend import VelocityBlendConfig
    from companion.service.settings import lag_kwargs

    out = {}
    if estimator and spec.get("velocity_blend_config") is not None:
        out["velocity_blend"] = VelocityBlendConfig(**spec["velocity_blend_config"]).build()
    if spec.get("force_observer") is not None:
        out["force_observer"] = ForceObserverConfig(**spec["force_observer"])
    if spec.get("lag_compensation") is not None:
        out["lag_compensation"] = LagCompensation(**lag_kwargs(spec["lag_compensation"]))
    return out


def evaluate(condition: Mapping[str, Any], position: Mapping[str, Any], attitude: Mapping[str, Any],
             loop: Mapping[str, Any], effort_weight: float = EFFORT_WEIGHT,
             outer_loop: Mapping[str, Any] | None = None) -> dict:
    """The cost of one gain set (position and attitude controller specs, loop settings) on one
    condition: ``{"cost", "iae", "effort", "itae", "diverged", "index", "worker"}``.
    ``outer_loop``: an :func:`outer_loop_spec` (None: no options, the paper's loop)."""
    from companion.core import metrics, simulate as sim
    from companion.core import trajectories
    from companion.core.vehicle import VehicleParams

    vehicle = VehicleParams.from_mapping(condition["vehicle"])
    traj = trajectories.build(condition["trajectory"])
    est = None
    if condition.get("estimator"):
        from companion.core.estimator import Estimator

        est = Estimator(dict(condition["estimator"]),
                        np.random.default_rng(int(condition["estimator_seed"])))
    out = {"index": int(condition["index"]), "worker": worker_id()}
    try:
        r = sim.simulate(vehicle, traj, position, attitude, condition["disturbance"],
                         duration_s=condition["duration_s"], rate_pos_hz=condition["rate_pos_hz"],
                         seed=int(condition["seed"]), loop=loop,
                         latency_s=float(condition.get("latency_s", 0.0)),
                         attitude_lag_s=float(condition.get("attitude_lag_s", 0.0)),
                         estimator=est, **outer_loop_objects(outer_loop, est is not None))
    except sim.SimulationDiverged as e:
        return {**out, "cost": DIVERGED_COST, "iae": math.nan, "effort": math.nan,
                "itae": math.nan, "diverged": f"at {e.t_s:.2f} s: {e.reason}"}
    iae_truth = float(r.metrics.iae_total)
    iae_now = (iae_truth if est is None else
               float(metrics.tracking_metrics(r.t, r.p_ref, r.p_est).iae_total))
    iae_seen = float(metrics.tracking_metrics(r.t, r.p_ref, r.p_seen).iae_total)
    iae = {"truth": iae_truth, "estimate_now": iae_now, "seen": iae_seen}[condition.get("score", "truth")]
    effort = control_effort(r)
    cost = iae + effort_weight * effort
    res = {**out, "cost": cost, "iae": iae, "effort": effort, "itae": itae(r.t, r.error),
           "iae_truth": iae_truth, "iae_estimate_now": iae_now, "iae_seen": iae_seen,
           "diverged": None}
    if not math.isfinite(cost):
        res.update(cost=DIVERGED_COST, diverged="non-finite cost")
    return res
