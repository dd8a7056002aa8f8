#!/usr/bin/env python3
"""Gain design for the three controllers of one vehicle, robust over a Monte-Carlo set (docs/tuning.md).

    companion tune --vehicle paper                      # print what it finds
    companion tune --vehicle paper --out candidates/    # write the three gain files there
    companion tune --vehicle paper --write              # ... into configs/gains/
    companion tune --vehicle z410 --scheduler tcp://HOST:8786   # on a running Dask cluster
    companion tune --vehicle paper --evaluate fopid-splane,candidates/fopid-splane.yaml --mc-seed 1001
    companion tune --bench                              # the default budget on 1 and 2 workers

Procedure (each step printed; nothing is read from the test scenarios):

1. Loop settings per vehicle (:data:`LOOP`): tilt and thrust limits the vehicle file supports.
2. Attitude loop, shared by all three gain files: an integer PID on the error quaternion, poles
   placed at ``omega_a`` (PX4's attitude bandwidth MC_ROLL_P = 6.5 1/s, capped at ``1 / (4 tau)``
   for a motor lag tau): ``kp = omega_a^2``, ``kd = 2 omega_a`` (critical damping),
   ``ki = omega_a^3 / 50``; the output limited to 90 % of the angular acceleration the mixer can
   give at half the maximum thrust (per axis), the integral term to 20 % of it.
3. Position FOPID alone (the same gains on x, y, z), by one of two designs (``--design``):
   ``frequency`` (default for the paper's vehicle, the Table-2 reproduction): Monje et al.'s
   frequency-domain design for the linearised loop ``A(s) e^(-sT) / s^2`` (crossover
   ``omega_a / 5``, 60 deg phase margin, flat phase at crossover, ``|T(j 10 wc)| <= -20 dB``,
   ``|S(j wc / 10)| <= -20 dB``, ``ki = kp wc / 5``), solved with scipy's Nelder-Mead, see
   :func:`frequency_design`; ``optuna`` (default for the Z410, the vehicle that flies):
   ``kp, ki, kd, lambda, mu`` minimising the Monte-Carlo cost (:mod:`companion.montecarlo`: IAE
   plus control effort over conditions drawn around the vehicle file on the TRAINING runs) with
   Optuna's TPE sampler (or CMA-ES); orders in (0, 2); gains > 0 on a log scale, the stiffness
   below a crossover of ``omega_a / 3`` (``kp < (omega_a / 3)^2``, ``ki < (omega_a / 3)^3``,
   ``kd < 2 omega_a / 3``).
4. Position PID, the baseline: the same design with lambda = mu = 1.
5. FOPID-S-plane: the FOPID gains of step 3 frozen, ``k1, k2, ks`` of the S-plane term found by
   the same Monte-Carlo search; k1, k2 in (0.01, 100), ks in (2 %, 100 %) of the position output
   limit. This is the comparison's fairness rule, the same in both designs.

The simulations of steps 3-5 run on Dask distributed (:mod:`companion.cluster`: a local cluster of
processes, or ``--scheduler``); each study is kept in an Optuna storage (SQLite by default), so an
interrupted run resumes where it stopped and several machines can work one study through a
shared storage. The trials run asynchronously (no batch barrier): ``--in-flight`` of them at a
time, the next one asked as soon as the oldest in flight is told; they are told in the order they
were asked, so with one driver the result does not depend on the number of workers or on which
finished first (:func:`run_stage`).
"""
from __future__ import annotations

import argparse
import datetime
import hashlib
import json
import math
import os
import shlex
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from companion import config, montecarlo
from companion.core.mixer import Mixer
from companion.montecarlo import itae  # noqa: F401  (the earlier criterion; recorded per trial)


#: loop settings per vehicle (gain file ``loop`` section) and why
LOOP = {
    "paper": ({"tilt_max_deg": 78.0, "thrust_min_norm": 0.05, "thrust_max_norm": 0.9,
               "rate_max_deg_s": [220.0, 220.0, 200.0], "feedforward": True,
               "thrust_projection": "current", "yaw_weight": 0.4},
              "eq. 21 needs atan(25 / 9.8) = 68.6 deg of tilt on the spiral; 78 deg leaves the "
              "position controller its output limit (15 m/s^2 per axis, 21.2 m/s^2 horizontally) "
              "on top of the spiral's 25 m/s^2: atan((25 + 21.2) / 9.8) = 78 deg. With T/W 6.0 "
              "and 90 % thrust the vehicle holds its altitude there with 12 % of vertical thrust "
              "to spare. Its inertia (1.25 kg m^2, about 4.7 rad/s^2 of roll authority) "
              "makes the attitude loop slow: the thrust is projected with the current tilt. "
              "PX4's yaw weight 0.4 (its yaw authority is 0.35 rad/s^2)."),
    "z410": ({"tilt_max_deg": 35.0, "thrust_min_norm": 0.12, "thrust_max_norm": 1.0,
              "rate_max_deg_s": [220.0, 220.0, 200.0], "feedforward": True,
              "thrust_projection": "planned", "yaw_weight": 0.4},
             "PX4 defaults (MPC_THR_MIN 0.12, MC_*RATE_MAX, MC_YAW_WEIGHT 0.4, PX4's thrust "
             "projection); tilt 35 deg: T/W 2.62 keeps 2.1 g of vertical thrust there, and the "
             "5 m spiral needs 7 deg."),
}

#: training runs: NOT the scenarios the gains are tested on (spiral-paper / spiral): other radii,
#: senses of turn, phases, climb rates, durations and disturbance seeds
TRAINING = {
    "paper": [
        {"trajectory": {"kind": "spiral", "frame": "paper", "center_m": [0.0, 0.0],
                        "radius_m": 90.0, "omega_rad_s": -0.5, "z0_m": 10.0,
                        "climb_rate_m_s": 4.0, "phase_deg": 135.0, "duration_s": 30.0,
                        "yaw": "constant", "yaw_deg": 0.0, "start_m": [0.0, 0.0, 0.0]},
         "disturbance": "paper", "seed": 101},
        {"trajectory": {"kind": "spiral", "frame": "paper", "center_m": [0.0, 0.0],
                        "radius_m": 110.0, "omega_rad_s": 0.45, "z0_m": 30.0,
                        "climb_rate_m_s": 2.0, "phase_deg": -60.0, "duration_s": 30.0,
                        "yaw": "constant", "yaw_deg": 0.0, "start_m": [0.0, 0.0, 0.0]},
         "disturbance": "paper", "seed": 102},
    ],
    # the Z410's runs as the plant's flights are (since 2026-12-18; the runs of before, with the
    # paper's square-wave disturbance and a steady wind, ranked stiff gains first where the plant
    # ranks them last: docs/tuning.md, "A set that ranks as the plant does"): two in still air
    # (the plant's default, px4-sih and ardupilot scenarios), one in gusts (its windy scenario);
    # other radii, speeds, senses and phases than the test spiral's (5 m, 0.5 rad/s, phase 0)
    "z410": [
        {"trajectory": {"kind": "spiral", "frame": "paper", "center_m": [0.0, 0.0],
                        "radius_m": 4.0, "omega_rad_s": 0.6, "z0_m": 2.5,
                        "climb_rate_m_s": 0.15, "phase_deg": 45.0, "duration_s": 30.0,
                        "yaw": "constant", "yaw_deg": 0.0, "ramp_s": 2.0},
         "disturbance": "none", "seed": 103},
        {"trajectory": {"kind": "spiral", "frame": "paper", "center_m": [0.0, 0.0],
                        "radius_m": 6.0, "omega_rad_s": -0.45, "z0_m": 3.0,
                        "climb_rate_m_s": 0.2, "phase_deg": 200.0, "duration_s": 30.0,
                        "yaw": "constant", "yaw_deg": 0.0, "ramp_s": 2.0},
         "disturbance": "none", "seed": 104},
        {"trajectory": {"kind": "spiral", "frame": "paper", "center_m": [0.0, 0.0],
                        "radius_m": 3.5, "omega_rad_s": 0.55, "z0_m": 3.5,
                        "climb_rate_m_s": 0.1, "phase_deg": -100.0, "duration_s": 30.0,
                        "yaw": "constant", "yaw_deg": 0.0, "ramp_s": 2.0},
         "disturbance": "gusts", "seed": 105},
    ],
}

#: the spread of the Monte-Carlo conditions per vehicle: the Z410 flies on an autopilot, so its set
#: flies as the plant's personalities do (montecarlo.FLIGHT_SPREAD: the autopilot's attitude
#: response and estimate, the plant's latency; docs/tuning.md); the paper's vehicle is the
#: simulator's own (Table 2)
SPREAD = {"paper": montecarlo.DEFAULT_SPREAD, "z410": montecarlo.FLIGHT_SPREAD}

#: the outer-loop options each vehicle is tuned with (``--outer-loop``): the Z410 flies with the
#: flight service's options as configs/companion.yaml ships them (force observer, lag
#: compensation; montecarlo.outer_loop_spec), so it is tuned with them; the paper's vehicle is the
#: paper's loop (Table 2), without them
OUTER_LOOP = {"paper": "off", "z410": "shipped"}

#: how the FOPID (and the PID) alone are designed, per vehicle (see docs/tuning.md)
DESIGN = {"paper": "frequency", "z410": "optuna"}

OMEGA_ATT = 6.5        # rad/s, PX4's MC_ROLL_P
GL_MEMORY = 200        # GL samples of the position FOPID (2 s at 100 Hz)
POS_OUTPUT_LIMIT = {"paper": 15.0, "z410": 8.0}  # m/s^2 per axis: about what the tilt limit leaves
POS_INTEGRAL_LIMIT = 5.0  # m/s^2 per axis

#: the default budget: trials per simulated stage, Monte-Carlo conditions per trial, trials in
#: flight (asynchronous ask / tell: run_stage), TPE's random start
TRIALS, CONDITIONS, BATCH, STARTUP = 40, 4, 4, 8
#: Monte-Carlo conditions per trial by vehicle: two per training run (the conditions take the
#: runs in turn, so a multiple of their number weighs them alike)
CONDITIONS_BY_VEHICLE = {"paper": CONDITIONS, "z410": 6}
MC_SEED, SAMPLER_SEED = 1, 0
STORAGE = "sqlite:///companion-tune.sqlite3"
ORDER_BOUNDS = (0.05, 1.95)   # lambda, mu of the Monte-Carlo search: inside (0, 2)

ORDER_RANGE = (0.7, 1.3)   # lambda and mu of the frequency design: mildly fractional


def _order(z: float) -> float:
    """Unbounded -> ORDER_RANGE."""
    lo, hi = ORDER_RANGE
    return lo + (hi - lo) / (1.0 + math.exp(-z))


def _order_inv(o: float) -> float:
    lo, hi = ORDER_RANGE
    return -math.log((hi - lo) / (o - lo) - 1.0)


def _r(x: float, digits: int = 4) -> float:
    return float(f"{x:.{digits}g}")


# ------------------------------------------------------------------------------------------------
def authority(vehicle) -> list[float]:
    """Angular acceleration (rad/s^2) per body axis the mixer gives at half the maximum thrust
    without saturating a rotor (bisection on the torque)."""
    mix = Mixer(vehicle)
    thrust = 0.5 * vehicle.max_thrust_n
    out = []
    for axis in range(3):
        lo, hi = 0.0, 100.0 * vehicle.max_thrust_n * vehicle.arm_m
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            tau = [0.0, 0.0, 0.0]
            tau[axis] = mid
            mix.rotor_speeds_f(thrust, *tau)
            lo, hi = (lo, mid) if mix.last_saturated else (mid, hi)
        out.append(lo / float(vehicle.inertia[axis]))
    return out


def attitude_design(vehicle) -> tuple[dict, str]:
    tau = vehicle.motor_tau_s
    wa = OMEGA_ATT if tau <= 0.0 else min(OMEGA_ATT, 1.0 / (4.0 * tau))
    alpha = authority(vehicle)
    lim = [_r(0.9 * a) for a in alpha]
    spec = {"type": "pid", "kp": _r(wa * wa), "ki": _r(wa ** 3 / 50.0), "kd": _r(2.0 * wa),
            "integral_limit": [_r(0.2 * v) for v in lim], "output_limit": lim}
    why = (f"omega_a = {wa:.3g} rad/s (PX4 MC_ROLL_P 6.5, motor lag {tau:g} s); authority at half "
           f"thrust {[round(a, 3) for a in alpha]} rad/s^2")
    return spec, why


def attitude_closed_loop(att: dict, motor_tau_s: float):
    """The attitude loop, linearised: the PID (with the rate feed-forward, so all three terms act
    on the error) around ``1 / (s^2 (tau s + 1))``; returns ``A(jw)`` = achieved / wanted tilt."""
    kp, ki, kd = att["kp"], att["ki"], att["kd"]

    def A(w):
        s = 1j * w
        la = (kd * s * s + kp * s + ki) / (s ** 3 * (motor_tau_s * s + 1.0))
        return la / (1.0 + la)
    return A


def frequency_design(att: dict, motor_tau_s: float, rate_pos_hz: float, fractional: bool, log=print):
    """Monje et al.'s FOPID design for the linearised position loop ``G(s) = A(s) e^(-s T) / s^2``
    (``A``: the attitude loop, ``T = 1.5 / rate_pos_hz``: sample and hold): gain crossover
    ``omega_c = omega_a / 5``, phase margin 60 deg, flat phase at ``omega_c`` (iso-damping),
    ``|T(j 10 omega_c)| <= -20 dB``, ``|S(j omega_c / 10)| <= -20 dB``, integral corner
    ``ki = kp omega_c / 5``; among the designs that meet the specs the least fractional one
    (a small penalty on ``(lambda - 1)^2 + (mu - 1)^2``). ``fractional=False``: lambda = mu = 1
    (the PID meets crossover and margin; a flat phase needs the fractional orders)."""
    from scipy import optimize

    A = attitude_closed_loop(att, motor_tau_s)
    delay = 1.5 / rate_pos_hz
    wa = att["kd"] / 2.0
    wc, pm = wa / 5.0, math.radians(60.0)
    wl, wh = wc / 10.0, wc * 10.0

    def G(w):
        s = 1j * w
        return A(w) * np.exp(-s * delay) / (s * s)

    def unpack(x):
        kp, kd = math.exp(x[0]), math.exp(x[1])
        lam, mu = (_order(x[2]), _order(x[3])) if fractional else (1.0, 1.0)
        return kp, kp * wc / 5.0, kd, lam, mu

    def L(w, p):
        kp, ki, kd, lam, mu = p
        s = 1j * w
        return (kp + ki * s ** (-lam) + kd * s ** mu) * G(w)

    def specs(p):
        l = L(wc, p)
        dw = wc * 1e-4
        ph = np.unwrap([np.angle(L(wc - dw, p)), np.angle(l), np.angle(L(wc + dw, p))])
        slope = (ph[2] - ph[0]) / (2.0 * dw) * wc
        th = abs(L(wh, p) / (1.0 + L(wh, p)))
        sl = abs(1.0 / (1.0 + L(wl, p)))
        return abs(l), float(np.angle(l)), float(slope), 20.0 * math.log10(th), 20.0 * math.log10(sl)

    def cost(x):
        p = unpack(x)
        mag, ph, slope, th, sl = specs(p)
        c = 100.0 * math.log(mag) ** 2 + 100.0 * (ph - (-math.pi + pm)) ** 2 + 10.0 * slope ** 2
        c += 10.0 * max(0.0, th + 20.0) ** 2
        # the FOPID: |S(j wc / 10)| on its bound (four specs for four unknowns, an isolated
        # solution); the PID (two unknowns): below it
        c += 10.0 * ((sl + 20.0) if fractional else max(0.0, sl + 20.0)) ** 2
        return c + 1e-3 * ((p[3] - 1.0) ** 2 + (p[4] - 1.0) ** 2)

    x0 = [math.log(wc * wc / 2.0), math.log(1.5 * wc), _order_inv(0.95), _order_inv(0.95)]
    if not fractional:
        x0 = x0[:2]
    best = None
    for scale in (1.0, 0.5, 2.0):
        start = np.array(x0) + math.log(scale) * np.array([1.0, 1.0, 0.0, 0.0][:len(x0)])
        simplex = np.vstack([start, start + 0.5 * np.eye(len(x0))])
        r = optimize.minimize(cost, start, method="Nelder-Mead",
                              options={"initial_simplex": simplex, "maxfev": 4000,
                                       "xatol": 1e-9, "fatol": 1e-12})
        if best is None or r.fun < best[1]:
            best = (r.x, float(r.fun))
    p = unpack(best[0])
    mag, ph, slope, th, sl = specs(p)
    log(f"    frequency design omega_c {wc:.3g} rad/s: |L| {mag:.3f}, phase margin "
        f"{math.degrees(ph + math.pi):.1f} deg, d(phase)/d(ln w) {slope:.3f} rad, "
        f"|T(10 wc)| {th:.1f} dB, |S(wc/10)| {sl:.1f} dB")
    return p


def fopid_spec(kp, ki, kd, lam, mu, output_limit: float) -> dict:
    return {"type": "fopid", "kp": _r(kp), "ki": _r(ki), "kd": _r(kd), "lam": _r(lam, 3),
            "mu": _r(mu, 3), "operator": "gl", "memory": GL_MEMORY, "derivative": "rate",
            "integral_limit": POS_INTEGRAL_LIMIT, "output_limit": output_limit}


def pid_spec(kp, ki, kd, output_limit: float) -> dict:
    return {"type": "pid", "kp": _r(kp), "ki": _r(ki), "kd": _r(kd),
            "integral_limit": POS_INTEGRAL_LIMIT, "output_limit": output_limit}


# ------------------------------------------------------------------------------------------------
# The Monte-Carlo search (Optuna) on Dask
# ------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Param:
    """One searched parameter: bounds and whether it is searched on a log scale."""

    name: str
    lo: float
    hi: float
    log: bool = True


@dataclass
class Search:
    """Everything one tuning run shares between its stages."""

    vehicle_name: str
    conditions: list
    attitude: dict
    loop: dict
    client: object
    storage: str
    sampler: str = "tpe"
    seed: int = SAMPLER_SEED
    trials: int = TRIALS
    batch: int = BATCH
    effort_weight: float = montecarlo.EFFORT_WEIGHT
    study_prefix: str | None = None
    progress: bool = True
    log: object = print
    mc: dict = field(default_factory=dict)          # how the conditions were drawn (recorded)
    incumbent: bool = True      # enqueue the shipped gains (configs/gains/) as each stage's trial 0
    stage_trials: dict = field(default_factory=dict)   # a stage's own budget (else ``trials``)
    outer_loop: dict | None = None  # montecarlo.outer_loop_spec (None: the options off)


def gain_space(att: dict, fractional: bool) -> tuple[list[Param], dict]:
    """The FOPID's (or, ``fractional=False``, the PID's) bounds and start: a PD placed a decade
    below the attitude loop (``omega_p = omega_a / 10``), a small integral, orders 0.9."""
    wa = att["kd"] / 2.0
    wp = wa / 10.0
    space = [Param("kp", 1e-4, (wa / 3.0) ** 2), Param("ki", 1e-6, (wa / 3.0) ** 3),
             Param("kd", 1e-3, 2.0 * wa / 3.0)]
    x0 = {"kp": wp * wp, "ki": 0.05 * wp ** 3, "kd": 2.0 * wp}
    if fractional:
        space += [Param("lam", *ORDER_BOUNDS, log=False), Param("mu", *ORDER_BOUNDS, log=False)]
        x0.update(lam=0.9, mu=0.9)
    return space, x0


def splane_space(fopid: dict, ulim: float) -> tuple[list[Param], dict]:
    """k1, k2 in (0.01, 100) (1/m, s/m), ks in (2 %, 100 %) of the output limit; start: the
    S-plane's small-signal PD a quarter of the FOPID's (``ks k1 / 2 = kp / 4``,
    ``k2 / k1 = kd / kp``), saturating at a quarter of the output limit."""
    ks0 = 0.25 * ulim
    k10 = fopid["kp"] / 2.0 / ks0
    x0 = {"k1": k10, "k2": k10 * fopid["kd"] / fopid["kp"], "ks": ks0}
    x0 = {k: min(max(v, lo), hi) for (k, v), (lo, hi) in
          zip(x0.items(), ((0.01, 100.0), (0.01, 100.0), (0.02 * ulim, ulim)))}
    return [Param("k1", 0.01, 100.0), Param("k2", 0.01, 100.0), Param("ks", 0.02 * ulim, ulim)], x0


def _digest(obj) -> str:
    return hashlib.sha1(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:10]


def _sampler(kind: str, seed: int, batch: int):
    """TPE (the default: Optuna's choice for budgets of tens to hundreds of trials; with the
    constant liar for the trials in flight; :data:`STARTUP` random trials first) or CMA-ES (for
    budgets of hundreds and more; its population is twice the trials in flight, at least 8; it
    starts at the centre of the box, the log-scale centre for the gains)."""
    import optuna

    if kind == "cmaes":
        return optuna.samplers.CmaEsSampler(seed=seed, popsize=max(8, 2 * batch))
    return optuna.samplers.TPESampler(seed=seed, n_startup_trials=STARTUP,
                                      multivariate=True, constant_liar=True)


def submit_set(client, conditions: list, position: dict, attitude: dict, loop: dict,
               effort_weight: float, priority: int = 0, outer_loop: dict | None = None) -> list:
    """One gain set on every condition, submitted: the futures of :func:`montecarlo.evaluate`.
    The search (:func:`run_stage`, per trial) and the held-out check (:func:`evaluate_on_set`)
    both cost a gain set with this and :func:`_summarise`: one cost function. ``conditions``:
    the condition mappings or their futures (``client.scatter``); ``priority``: Dask's (higher
    first), so that the oldest trial in flight is finished first. ``outer_loop``: the
    outer-loop options simulated (:func:`companion.montecarlo.outer_loop_spec`; None: off)."""
    return [client.submit(montecarlo.evaluate, c, position, attitude, loop, effort_weight,
                          outer_loop, pure=False, priority=priority) for c in conditions]


def evaluate_on_set(client, conditions: list, position: dict, attitude: dict, loop: dict,
                    effort_weight: float, bar=None, outer_loop: dict | None = None) -> dict:
    """One gain set on every condition, in parallel: the mean cost, IAE, effort and ITAE, how
    many runs diverged, and which workers evaluated."""
    from distributed import as_completed

    futures = submit_set(client, conditions, position, attitude, loop, effort_weight,
                         outer_loop=outer_loop)
    return _summarise(_collect(futures, as_completed, bar))


def _collect(futures, as_completed, bar) -> list[dict]:
    out = []
    for f in as_completed(futures):
        out.append(f.result())
        if bar is not None:
            bar.update(1)
    return sorted(out, key=lambda r: r["index"])


def _summarise(rows: list[dict]) -> dict:
    ok = [r for r in rows if r["diverged"] is None]

    def mean(k):
        return float(np.mean([r[k] for r in ok])) if ok else math.nan
    return {"cost": float(np.mean([r["cost"] for r in rows])), "iae": mean("iae"),
            "effort": mean("effort"), "itae": mean("itae"),
            "diverged": sum(r["diverged"] is not None for r in rows), "runs": len(rows),
            "workers": sorted({r["worker"] for r in rows}),
            "per_condition": [r["cost"] for r in rows]}


def _bar(total: int, desc: str, enabled: bool):
    from tqdm import tqdm

    # on a terminal only (disable=None), on stderr
    return tqdm(total=total, desc=desc, unit="sim", disable=None if enabled else True,
                file=sys.stderr, dynamic_ncols=True)


def run_stage(search: Search, stage: str, space: list[Param], x0: dict, make_spec,
              fixed: dict | None = None, incumbent: dict | None = None) -> dict:
    """One Optuna study: ``make_spec(params)`` -> position spec, evaluated on every condition;
    ``search.trials`` (``search.stage_trials[stage]`` when given) completed trials in the study
    (counting those of earlier or other runs), ``search.batch`` of them in flight at a time.
    The first trials are ``incumbent`` (the shipped gains' parameters, when given: the best found
    is then never worse than them on this set) and the start point ``x0``; the bounds are widened
    to hold the incumbent where it lies outside them. Returns the best trial's params, spec,
    summary and the study's provenance."""
    import optuna
    from distributed import as_completed

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    if incumbent:
        space = [Param(p.name, min(p.lo, incumbent[p.name]), max(p.hi, incumbent[p.name]), p.log)
                 for p in space]
    starts = [dict(incumbent)] if incumbent else []
    if not starts or any(abs(x0[k] - starts[0][k]) > 1e-12 * abs(x0[k]) for k in x0):
        starts.append(dict(x0))
    dists = {p.name: optuna.distributions.FloatDistribution(p.lo, p.hi, log=p.log) for p in space}
    key = {"stage": stage, "conditions": search.conditions, "attitude": search.attitude,
           "loop": search.loop, "fixed": fixed, "space": [vars(p) for p in space], "x0": x0,
           "effort_weight": search.effort_weight, "sampler": search.sampler, "seed": search.seed,
           "batch": search.batch}
    if incumbent:
        key["incumbent"] = incumbent
    if search.outer_loop is not None:
        key["outer_loop"] = search.outer_loop
    name = f"{search.study_prefix or search.vehicle_name}-{stage}-{_digest(key)}"
    study = optuna.create_study(study_name=name, storage=search.storage, direction="minimize",
                                sampler=_sampler(search.sampler, search.seed, search.batch),
                                load_if_exists=True)
    if not study.user_attrs:
        study.set_user_attr("companion", {"vehicle": search.vehicle_name, "stage": stage,
                                          "mc": search.mc, "fixed": fixed,
                                          "effort_weight": search.effort_weight,
                                          "sampler": search.sampler, "seed": search.seed,
                                          "batch": search.batch,
                                          "outer_loop": _outer_loop_record(search.outer_loop)})
        study.set_user_attr("conditions", search.conditions)

    def complete():
        return [t for t in study.get_trials(deepcopy=False)
                if t.state == optuna.trial.TrialState.COMPLETE]

    done = len(complete())
    budget = search.stage_trials.get(stage, search.trials)
    m = len(search.conditions)
    search.log(f"    study {name} in {search.storage}: {done} of {budget} trials done, "
               f"{m} conditions each")
    bar = _bar(max(0, budget - done) * m, stage, search.progress)
    workers = set()
    if done == 0 and not study.trials:
        for start in starts:
            study.enqueue_trial({k: float(v) for k, v in start.items()})
    # the conditions go to the workers once per stage (each task then carries only the gains)
    conds = search.client.scatter(search.conditions, broadcast=True, hash=False)
    window = max(1, search.batch)
    flight: dict[int, tuple] = {}      # trial number -> (trial, its futures), asked in this order
    results: dict[int, list] = {}
    order: list[int] = []
    owner: dict[str, int] = {}
    ac = as_completed()

    def ask():
        # the sampler sees every trial told so far and the ones in flight (constant liar)
        tr = study.ask(dists)
        fs = submit_set(search.client, conds, make_spec(tr.params), search.attitude, search.loop,
                        search.effort_weight, priority=-tr.number, outer_loop=search.outer_loop)
        flight[tr.number] = (tr, fs)
        results[tr.number] = []
        order.append(tr.number)
        for f in fs:
            owner[f.key] = tr.number
            ac.add(f)

    try:
        # asynchronous ask / tell, no batch barrier: ``window`` trials in flight; a trial is
        # told when it and every trial asked before it are complete, in the order asked, and
        # the next is asked right after each tell. So the sampler's state at each ask (the
        # trials told, the trials in flight) does not depend on which worker finished first or
        # on how many workers there are: one driver gets the same trials with 1 worker or 20.
        while len(flight) < min(window, budget - done):
            ask()
        for f in ac:
            num = owner.pop(f.key)
            results[num].append(f.result())
            bar.update(1)
            while order and len(results[order[0]]) == m:
                tr, _ = flight.pop(order.pop(0))
                s = _summarise(sorted(results.pop(tr.number), key=lambda r: r["index"]))
                workers.update(s["workers"])
                for a in ("iae", "effort", "itae", "diverged", "workers"):
                    tr.set_user_attr(a, s[a])
                study.tell(tr, s["cost"])
                done += 1
                if not bar.disable:
                    bar.write(f"    {stage}: {done}/{budget} trials, trial #{tr.number} cost "
                              f"{s['cost']:.2f}")
                if done + len(flight) < budget:
                    ask()
    except BaseException:
        for tr, fs in flight.values():
            study.tell(tr, state=optuna.trial.TrialState.FAIL)
            for f in fs:
                f.cancel()
        raise
    finally:
        bar.close()
    best = study.best_trial
    spec = make_spec(best.params)
    first = study.trials[0] if study.trials else None
    is_incumbent = bool(incumbent) and best.number == 0
    found = {"stage": stage, "params": dict(best.params), "spec": spec, "cost": float(best.value),
             "iae": best.user_attrs.get("iae"), "effort": best.user_attrs.get("effort"),
             "diverged": best.user_attrs.get("diverged"), "trial": best.number,
             "study": name, "storage": search.storage, "trials": done,
             "workers": sorted(workers), "incumbent": is_incumbent,
             "incumbent_cost": (float(first.value) if incumbent and first is not None
                                and first.value is not None else None)}
    if incumbent and found["incumbent_cost"] is not None:
        search.log(f"    the shipped gains (trial #0): cost {found['incumbent_cost']:.3f}; "
                   + ("the best found" if is_incumbent else
                      f"the best found is {found['incumbent_cost'] - best.value:.3f} lower"))
    search.log(f"    best trial #{best.number} of {done}: cost {best.value:.3f} (IAE "
               f"{found['iae']:.3f} m s, effort {found['effort']:.1f} m^2/s^3, "
               f"{found['diverged']} of {m} diverged): {spec}")
    return found


def _outer_loop_record(spec: dict | None) -> dict:
    """What a study and a gain file record of the outer-loop options simulated."""
    if spec is None:
        return {"mode": "off"}
    return {"mode": "shipped", "settings": spec["settings"],
            "simulated": {k: spec[k] for k in montecarlo.SIMULATED_OPTIONS},
            "velocity_blend": ("on in the service; simulated on the conditions with an estimator, "
                               "not simulated on those without (its residual is zero there)"
                               if spec["velocity_blend"] else "off")}


def _outer_loop_line(spec: dict | None) -> str:
    if spec is None:
        return "off (the paper's loop: no force observer, no lag compensation, no velocity blend)"
    on = [k.replace("_", " ") for k in montecarlo.SIMULATED_OPTIONS if spec[k] is not None]
    return (f"shipped ({spec['settings']} outer_loop): {', '.join(on) or 'none'} simulated"
            + ("; the velocity blend, on in the service, on the conditions with an estimator"
               if spec["velocity_blend"] else ""))


def shipped_params(vehicle_name: str, name: str, space: list[Param], search: Search) -> dict | None:
    """The searched parameters of the shipped ``configs/gains/[<vehicle>-]<name>.yaml`` (the
    incumbent a search starts from), or None when there is none, it is another controller type,
    or its attitude or loop section is not the search's (its cost would not be comparable)."""
    prefix = "" if vehicle_name == "paper" else f"{vehicle_name}-"
    path = config.CONFIG_DIR / "gains" / f"{prefix}{name}.yaml"
    if not path.is_file():
        return None
    g = config.load_gains(path)
    pos = g["position"]
    want = {"pid": "pid", "fopid": "fopid", "fopid-splane": "fopid-splane"}[name]
    if (pos.get("type") != want or g["attitude"] != search.attitude
            or dict(g["loop"]) != dict(search.loop)
            or any(not isinstance(pos.get(p.name), (int, float)) for p in space)):
        search.log(f"    {path.name}: not comparable with this search (type, attitude or loop); "
                   "not enqueued")
        return None
    return {p.name: float(pos[p.name]) for p in space}


def load_runs(vehicle_name: str) -> list[tuple[dict, dict]]:
    """The TRAINING runs as (trajectory spec, disturbance mapping) pairs."""
    return [(tr["trajectory"],
             config.load_disturbance_spec(config.resolve_preset("disturbances", tr["disturbance"])))
            for tr in TRAINING[vehicle_name]]


def mc_set(vehicle_name: str, n: int, mc_seed: int, duration_s: float | None) -> tuple[list, dict]:
    """The Monte-Carlo conditions of a vehicle (on its TRAINING runs) and how they were drawn."""
    vehicle = config.load_vehicle(config.resolve_preset("vehicles", vehicle_name))
    conds = montecarlo.draw_conditions(vehicle.to_mapping(), load_runs(vehicle_name), n, mc_seed,
                                       duration_s=duration_s, spread=SPREAD[vehicle_name])
    return conds, {"n": n, "mc_seed": mc_seed, "duration_s": duration_s,
                   "spread": SPREAD[vehicle_name],
                   "runs": [{"trajectory": t["trajectory"], "disturbance": t["disturbance"]}
                            for t in TRAINING[vehicle_name]]}


def tune(vehicle_name: str, design: str, search_args: dict, log=print) -> dict:
    """Steps 1-5 (module docstring) on the client in ``search_args["client"]``; returns the three
    position specs, the shared attitude spec and each one's provenance."""
    t0 = time.perf_counter()
    vehicle = config.load_vehicle(config.resolve_preset("vehicles", vehicle_name))
    att, why = attitude_design(vehicle)
    loop = dict(LOOP[vehicle_name][0])
    log(f"[1] loop settings: {loop}")
    log(f"[2] attitude PID: {att}  ({why})")
    conds, mc = mc_set(vehicle_name, search_args.pop("conditions"), search_args.pop("mc_seed"),
                       search_args.pop("duration_s"))
    for c in conds:
        log(f"    condition {c['index']}: seed {c['seed']}, {c['duration_s']:g} s, "
            + ", ".join(f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}"
                        for k, v in c["draw"].items()))
    search = Search(vehicle_name, conds, att, loop, log=log, mc=mc, **search_args)
    log(f"    outer-loop options: {_outer_loop_line(search.outer_loop)}")
    ulim = POS_OUTPUT_LIMIT[vehicle_name]
    prov = {}

    def incumbent(name, space):
        return shipped_params(vehicle_name, name, space, search) if search.incumbent else None

    def measured(stage, futures):
        from distributed import as_completed

        bar = _bar(len(conds), stage, search.progress)
        try:
            s = _summarise(_collect(futures, as_completed, bar))
        finally:
            bar.close()
        log(f"    {stage} on the Monte-Carlo set: cost {s['cost']:.3f} (IAE {s['iae']:.3f} m s, "
            f"{s['diverged']} of {s['runs']} diverged)")
        return {"stage": stage, "cost": s["cost"], "iae": s["iae"], "effort": s["effort"],
                "diverged": s["diverged"], "design": "frequency domain (no simulation)"}

    if design == "frequency":
        # the FOPID's simulations run while the driver designs the PID (no barrier between them)
        log("[3] FOPID alone, frequency-domain design:")
        fopid = fopid_spec(*frequency_design(att, vehicle.motor_tau_s, 100.0, True, log), ulim)
        log(f"    {fopid}")
        fopid_runs = submit_set(search.client, conds, fopid, att, loop, search.effort_weight,
                                outer_loop=search.outer_loop)
        log("[4] PID, the same specs with lambda = mu = 1:")
        kp, ki, kd, _, _ = frequency_design(att, vehicle.motor_tau_s, 100.0, False, log)
        pid = pid_spec(kp, ki, kd, ulim)
        log(f"    {pid}")
        pid_runs = submit_set(search.client, conds, pid, att, loop, search.effort_weight,
                              outer_loop=search.outer_loop)
        prov["fopid"] = measured("fopid", fopid_runs)
        prov["pid"] = measured("pid", pid_runs)
    else:
        log("[3] FOPID alone, Monte-Carlo search:")
        space, x0 = gain_space(att, True)
        prov["fopid"] = run_stage(search, "fopid", space, x0,
                                  lambda p: fopid_spec(p["kp"], p["ki"], p["kd"], p["lam"],
                                                       p["mu"], ulim),
                                  incumbent=incumbent("fopid", space))
        fopid = prov["fopid"]["spec"]
        log("[4] PID, Monte-Carlo search:")
        space, x0 = gain_space(att, False)
        prov["pid"] = run_stage(search, "pid", space, x0,
                                lambda p: pid_spec(p["kp"], p["ki"], p["kd"], ulim),
                                incumbent=incumbent("pid", space))
        pid = prov["pid"]["spec"]

    log("[5] FOPID-S-plane, the FOPID frozen, Monte-Carlo search of k1, k2, ks:")
    space, x0 = splane_space(fopid, ulim)
    # the shipped S-plane term, on the FOPID of step 3 (the shipped FOPID when step 3 kept it)
    prov["fopid-splane"] = run_stage(
        search, "splane", space, x0,
        lambda p: dict(fopid, type="fopid-splane", k1=_r(p["k1"]), k2=_r(p["k2"]), ks=_r(p["ks"])),
        fixed=fopid, incumbent=incumbent("fopid-splane", space))
    fs = prov["fopid-splane"]["spec"]
    log(f"    {time.perf_counter() - t0:.0f} s")
    return {"attitude": att, "attitude_why": why, "pid": pid, "fopid": fopid, "fopid-splane": fs,
            "provenance": prov, "design": design, "mc": mc, "sampler": search.sampler,
            "seed": search.seed, "batch": search.batch, "effort_weight": search.effort_weight,
            "outer_loop": search.outer_loop, "seconds": time.perf_counter() - t0}


def _provenance_lines(found: dict, name: str, argv: list[str]) -> list[str]:
    p = found["provenance"][name]
    mc = found["mc"]
    when = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    lines = [f"# Written {when} by: companion tune {shlex.join(argv)}"]
    if "study" in p:
        import optuna

        lines.append(f"# Optimiser: Optuna {optuna.__version__}, {found['sampler']} sampler (seed "
                     f"{found['seed']}, {found['batch']} trials in flight); study '{p['study']}' in "
                     f"{p['storage']}")
        lines.append(f"# Budget: {p['trials']} trials x {mc['n']} Monte-Carlo conditions; best "
                     f"trial #{p['trial']}")
        if p.get("incumbent_cost") is not None:
            what = ("the S-plane term shipped before this run, on this FOPID"
                    if name == "fopid-splane" else "the gains shipped before this run")
            lines.append(f"# Trial #0 was {what}, cost {p['incumbent_cost']:.4f}"
                         + (": the search found nothing better" if p.get("incumbent") else ""))
    else:
        lines.append(f"# Design: {p['design']}")
    each = f"{mc['duration_s']:g} s each" if mc["duration_s"] else "their full length"
    lines.append(f"# Monte-Carlo set: mc-seed {mc['mc_seed']}, {mc['n']} conditions on the training "
                 f"runs, {each}; spread {json.dumps(mc['spread'])}")
    lines.append(f"# Outer-loop options: {_outer_loop_line(found.get('outer_loop'))}")
    lines.append(f"# Cost: mean over the set of IAE + {found['effort_weight']:g} x integral |u|^2 dt "
                 f"= {p['cost']:.4f} (IAE {p['iae']:.4f} m s, effort {p['effort']:.2f} m^2/s^3, "
                 f"{p['diverged']} diverged)")
    return lines


def write(vehicle_name: str, found: dict, argv: list[str], out_dir: Path) -> list[Path]:
    """The three gain files, their provenance as comments, into ``out_dir``."""
    prefix = "" if vehicle_name == "paper" else f"{vehicle_name}-"
    loop, loop_why = LOOP[vehicle_name]
    out_dir.mkdir(parents=True, exist_ok=True)
    freq = found["design"] == "frequency"
    paths = []
    for name in ("pid", "fopid", "fopid-splane"):
        path = out_dir / f"{prefix}{name}.yaml"
        head = [
            f"# {prefix}{name}: gains for the '{vehicle_name}' vehicle, written by companion tune",
            *_provenance_lines(found, name, argv),
            "# (docs/tuning.md). Attitude: the same integer PID in all three files, "
            f"{found['attitude_why']}.",
            "# Position: " + {
                "pid": ("PID: the frequency-domain specs of the FOPID with lambda = mu = 1."
                        if freq else "PID (lambda = mu = 1) minimising the Monte-Carlo cost."),
                "fopid": ("FOPID (eqs. 16-17) on its own: frequency-domain design (crossover omega_a / 5, "
                          "60 deg phase margin, flat phase, noise and disturbance bounds)."
                          if freq else
                          "FOPID (eqs. 16-17) minimising the Monte-Carlo cost on its own."),
                "fopid-splane": "exactly the FOPID gains of fopid.yaml plus the S-plane term (eq. 18), "
                                "k1, k2, ks found with the FOPID frozen.",
            }[name],
            *[f"# Training run (not the test scenario): {tr}" for tr in TRAINING[vehicle_name]],
            f"# Loop: {loop_why}",
        ]
        doc = {"notes": f"companion tune --vehicle {vehicle_name}: {name} (docs/tuning.md)",
               "position": found[name], "attitude": found["attitude"], "loop": dict(loop),
               "rates": {"rate_pos_hz": 100.0, "rate_att_hz": 500.0}}
        text = "\n".join(head) + "\n" + yaml.safe_dump(doc, sort_keys=False, default_flow_style=None)
        path.write_text(text, encoding="utf-8")
        paths.append(path)
    return paths


# ------------------------------------------------------------------------------------------------
# Held-out evaluation and the benchmark
# ------------------------------------------------------------------------------------------------

def evaluate_files(vehicle_name: str, names: list[str], client, n: int, mc_seed: int,
                   duration_s: float | None, effort_weight: float, progress: bool, log=print,
                   outer_loop: dict | None = None) -> list[dict]:
    """Each gain file (preset or path) on one Monte-Carlo set of the vehicle, with the outer-loop
    options ``outer_loop`` (:func:`companion.montecarlo.outer_loop_spec`; None: off)."""
    conds, _ = mc_set(vehicle_name, n, mc_seed, duration_s)
    vehicle = config.load_vehicle(config.resolve_preset("vehicles", vehicle_name))
    rows = []
    for name in names:
        path = config.resolve_preset("gains", name)
        g = config.load_gains(path)
        config.check_loop_for_vehicle(g, vehicle, path)
        bar = _bar(len(conds), Path(str(name)).stem, progress)
        try:
            s = evaluate_on_set(client, conds, g["position"], g["attitude"], g["loop"],
                                effort_weight, bar, outer_loop=outer_loop)
        finally:
            bar.close()
        rows.append({"gains": str(name), **s})
    base = rows[0]["cost"]
    each = f"{duration_s:g} s each" if duration_s else "the training runs' full length"
    log(f"{vehicle_name}: {n} Monte-Carlo conditions, mc-seed {mc_seed}, {each}; "
        f"cost = IAE + {effort_weight:g} x effort")
    log(f"outer-loop options: {_outer_loop_line(outer_loop)}")
    log(f"{'gains':<40}{'cost':>11}{'IAE':>11}{'effort':>10}{'diverged':>10}{'/ first':>9}")
    for r in rows:
        log(f"{r['gains']:<40}{r['cost']:>11.3f}{r['iae']:>11.3f}{r['effort']:>10.1f}"
            f"{r['diverged']:>10d}{r['cost'] / base:>9.3f}")
    return rows


def _load() -> str:
    """The machine's load, as ``uptime`` prints it."""
    try:
        return subprocess.run(["uptime"], capture_output=True, text=True, timeout=5).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "load average: " + ", ".join(f"{x:.2f}" for x in os.getloadavg())


def bench(vehicle_name: str, design: str, workers_list: list[int], search_args: dict,
          log=print) -> dict:
    """The same tuning run (fresh SQLite studies) on a local cluster of each worker count: wall
    time of each (the cluster's start included), speedup over the first, the machine's load
    before and after each; and where the time went: the workers' CPU seconds, the share of the
    tuning's wall time each worker had a simulation running (Dask's task stream: what a barrier
    or a slow driver costs, far less tied to the load than the wall time) and the driver's CPU
    seconds (the driver process holds the local cluster's scheduler)."""
    from distributed import get_task_stream

    from companion import cluster

    rows = []
    for w in workers_list:
        with tempfile.TemporaryDirectory(prefix="companion-tune-bench-") as tmp:
            args = dict(search_args, storage=f"sqlite:///{tmp}/bench.sqlite3", progress=False)
            before = _load()
            t0 = time.perf_counter()
            cpu0 = time.process_time()
            with cluster.client(workers=w) as c:
                t1 = time.perf_counter()
                with get_task_stream(c) as ts:
                    found = tune(vehicle_name, design, dict(args, client=c), log=lambda *_: None)
                wall = time.perf_counter() - t0
                tune_s = time.perf_counter() - t1
                driver_cpu = time.process_time() - cpu0
                # CPU seconds each worker process got: with the wall time, how much of the
                # machine the workers had (a loaded machine depresses the speedup)
                cpu = sum(c.run(time.process_time).values())
            after = _load()
        busy = sum(ss["stop"] - ss["start"] for task in ts.data
                   for ss in task.get("startstops", ()) if ss.get("action") == "compute")
        fs = found["provenance"]["fopid-splane"]
        rows.append({"workers": w, "wall_s": wall, "load_before": before, "load_after": after,
                     "cluster_start_s": t1 - t0, "tune_s": tune_s,
                     "busy_share": busy / (tune_s * w), "driver_cpu_s": driver_cpu,
                     "worker_cpu_s": cpu, "cpu_share": cpu / (wall * w),
                     "best_cost": fs["cost"], "workers_used": len(fs["workers"]),
                     "simulations": sum(p.get("trials", 1) for p in found["provenance"].values())
                     * found["mc"]["n"]})
        log(f"{w} worker(s): {wall:.1f} s wall ({t1 - t0:.1f} s starting the cluster), {cpu:.1f} "
            f"CPU s in the workers ({100 * cpu / (wall * w):.0f} % of {w} core(s)), a simulation "
            f"running {100 * rows[-1]['busy_share']:.0f} % of the time on each, driver {driver_cpu:.1f}"
            f" CPU s; best S-plane cost {fs['cost']:.4f}, {rows[-1]['workers_used']} worker(s) "
            "evaluated")
        log(f"    before: {before}")
        log(f"    after:  {after}")
    for r in rows:
        r["speedup"] = rows[0]["wall_s"] / r["wall_s"]
    log(f"{'workers':>8}{'wall (s)':>10}{'speedup':>9}{'worker CPU (s)':>16}{'CPU share':>11}"
        f"{'busy':>7}{'driver CPU (s)':>16}")
    for r in rows:
        log(f"{r['workers']:>8}{r['wall_s']:>10.1f}{r['speedup']:>9.2f}{r['worker_cpu_s']:>16.1f}"
            f"{100 * r['cpu_share']:>10.0f}%{100 * r['busy_share']:>6.0f}%{r['driver_cpu_s']:>16.1f}")
    same = len({round(r["best_cost"], 9) for r in rows}) == 1
    log(f"the same best S-plane cost with every worker count: {'yes' if same else 'NO'}")
    return {"bench": "tune", "vehicle": vehicle_name, "design": design,
            "trials": search_args["trials"], "conditions": search_args["conditions"],
            "duration_s": search_args["duration_s"], "cores": os.cpu_count(), "runs": rows,
            "same_result": same}


# ------------------------------------------------------------------------------------------------
# Command line
# ------------------------------------------------------------------------------------------------

def _non_negative(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        v = math.nan
    if not (v >= 0 and math.isfinite(v)):
        raise argparse.ArgumentTypeError(f"a number >= 0, got {text!r}")
    return v


def _worker_list(text: str) -> list[int]:
    from companion.cliargs import count as _count

    return [_count(x) for x in text.split(",") if x.strip()]


def _stage_trials(text: str) -> dict:
    from companion.cliargs import count as _count

    out = {}
    for part in (x.strip() for x in text.split(",") if x.strip()):
        stage, _, n = part.partition("=")
        if stage not in ("fopid", "pid", "splane") or not n:
            raise argparse.ArgumentTypeError(f"STAGE=N with STAGE one of fopid, pid, splane; got {part!r}")
        out[stage] = _count(n)
    return out


def build_parser() -> argparse.ArgumentParser:
    from companion.cliargs import count as _count, positive as _positive, seed as _seed

    ap = argparse.ArgumentParser(prog="companion tune", description=__doc__.splitlines()[0])
    ap.add_argument("--vehicle", choices=sorted(LOOP), default="paper")
    ap.add_argument("--design", choices=("frequency", "optuna"), default=None,
                    help="how the FOPID / PID alone are designed [paper: frequency, z410: optuna]")
    ap.add_argument("--trials", type=_count, default=TRIALS,
                    help="completed trials per searched stage, in the study [%(default)s]")
    ap.add_argument("--stage-trials", type=_stage_trials, default={}, metavar="STAGE=N,...",
                    help="another budget for some stages (fopid, pid, splane), e.g. pid=1: only "
                         "the shipped PID (trial 0) [--trials for each]")
    ap.add_argument("--conditions", type=_count, default=None,
                    help="Monte-Carlo conditions per trial [paper 4, z410 6: two per training run]")
    ap.add_argument("--mc-seed", type=_seed, default=MC_SEED,
                    help="seed of the Monte-Carlo conditions [%(default)s]")
    ap.add_argument("--duration", type=_positive, default=None, metavar="S",
                    help="simulated seconds per run [the training run's 30 s]")
    ap.add_argument("--sampler", choices=("tpe", "cmaes"), default="tpe",
                    help="Optuna sampler [%(default)s]")
    ap.add_argument("--seed", type=_seed, default=SAMPLER_SEED,
                    help="the sampler's seed [%(default)s]")
    ap.add_argument("--in-flight", "--batch", dest="batch", type=_count, default=BATCH, metavar="N",
                    help="trials in flight at a time (asynchronous ask / tell; part of what "
                         "defines the study: the result does not depend on the workers) "
                         "[%(default)s]")
    ap.add_argument("--effort-weight", type=_non_negative, default=montecarlo.EFFORT_WEIGHT,
                    help="weight of integral |u|^2 dt in the cost, s^4 [%(default)s]")
    ap.add_argument("--storage", default=STORAGE,
                    help="Optuna storage URL; the same URL resumes a study, a shared database "
                         "(e.g. postgresql://...) lets several machines work one study [%(default)s]")
    ap.add_argument("--study", default=None, metavar="PREFIX",
                    help="study-name prefix [the vehicle's name]")
    ap.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                    help="a running Dask scheduler [a local cluster]")
    ap.add_argument("--workers", type=_count, default=None,
                    help="local cluster: worker processes [one per core]")
    ap.add_argument("--outer-loop", choices=("shipped", "off"), default=None,
                    help="the flight service's outer-loop options in the simulations (tuning and "
                         "--evaluate): shipped = configs/companion.yaml's outer_loop (force "
                         "observer, lag compensation; the velocity blend on the conditions with an "
                         "estimator), off = the paper's loop [z410: shipped, paper: off]")
    ap.add_argument("--no-incumbent", action="store_true",
                    help="do not enqueue the shipped gains (configs/gains/) as each search's "
                         "first trial")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    ap.add_argument("--json", action="store_true", help="the last line of stdout is JSON")
    out = ap.add_mutually_exclusive_group()
    out.add_argument("--write", action="store_true",
                     help="write configs/gains/[<vehicle>-]{pid,fopid,fopid-splane}.yaml")
    out.add_argument("--out", default=None, metavar="DIR", help="write the three gain files here")
    mode = ap.add_mutually_exclusive_group()
    mode.add_argument("--evaluate", default=None, metavar="GAINS,GAINS,...",
                      help="instead of tuning: the cost of these gain files on the Monte-Carlo set "
                           "(use another --mc-seed for a held-out set)")
    mode.add_argument("--bench", action="store_true",
                      help="instead of tuning once: the same run on local clusters of "
                           "--bench-workers, wall times and speedup")
    ap.add_argument("--bench-workers", type=_worker_list, default=[1, 2], metavar="N,N",
                    help="worker counts of --bench [1,2]")
    return ap


def missing_extra() -> str | None:
    """What of the ``tune`` extra is not installed (None: all of it)."""
    import importlib.util

    lacking = [m for m in ("optuna", "distributed", "scipy", "tqdm")
               if importlib.util.find_spec(m) is None]
    return (f"needs {', '.join(lacking)}: pip install -e '.[tune]' (docs/tuning.md)"
            if lacking else None)


def main(argv=None) -> int:
    from companion import cluster

    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    why = missing_extra()
    if why:
        print(f"companion tune: {why}", file=sys.stderr)
        return 2
    design = args.design or DESIGN[args.vehicle]
    if args.conditions is None:
        args.conditions = CONDITIONS_BY_VEHICLE[args.vehicle]
    from companion.config import ConfigError
    try:
        outer_loop = montecarlo.outer_loop_spec(args.outer_loop or OUTER_LOOP[args.vehicle])
    except ConfigError as e:
        print(f"companion tune: {e}", file=sys.stderr)
        return 2
    search_args = {"storage": args.storage, "sampler": args.sampler, "seed": args.seed,
                   "trials": args.trials, "batch": args.batch, "effort_weight": args.effort_weight,
                   "study_prefix": args.study, "progress": not args.no_progress,
                   "conditions": args.conditions, "mc_seed": args.mc_seed,
                   "duration_s": args.duration, "incumbent": not args.no_incumbent,
                   "stage_trials": args.stage_trials, "outer_loop": outer_loop}
    log = (lambda *a: print(*a, file=sys.stderr)) if args.json else print
    if args.bench:
        if args.scheduler:
            print("companion tune: --bench starts its own local clusters; drop --scheduler",
                  file=sys.stderr)
            return 2
        r = bench(args.vehicle, design, args.bench_workers, search_args, log=log)
        if args.json:
            print(json.dumps(r))
        return 0
    with cluster.client(args.scheduler, args.workers) as c:
        log(f"Dask: {args.scheduler or 'a local cluster'}, {cluster.n_workers(c)} worker(s)")
        if args.evaluate:
            names = [n.strip() for n in args.evaluate.split(",") if n.strip()]
            rows = evaluate_files(args.vehicle, names, c, args.conditions, args.mc_seed,
                                  args.duration, args.effort_weight, not args.no_progress, log=log,
                                  outer_loop=outer_loop)
            if args.json:
                print(json.dumps({"vehicle": args.vehicle, "mc_seed": args.mc_seed,
                                  "outer_loop": _outer_loop_record(outer_loop),
                                  "conditions": args.conditions, "results": rows}))
            return 0
        found = tune(args.vehicle, design, dict(search_args, client=c), log=log)
    paths = []
    if args.write or args.out:
        out_dir = config.CONFIG_DIR / "gains" if args.write else Path(args.out)
        paths = write(args.vehicle, found, argv, out_dir)
        for p in paths:
            log(f"wrote {p}")
    if args.json:
        print(json.dumps({k: found[k] for k in ("pid", "fopid", "fopid-splane", "provenance",
                                                 "design", "mc", "seconds")}
                         | {"written": [str(p) for p in paths]}, default=str))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
