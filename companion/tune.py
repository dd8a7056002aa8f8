#!/usr/bin/env python3
"""Reproducible gain design for the three controllers of one vehicle (docs/tuning.md).

    companion tune --vehicle paper              # print what it finds
    companion tune --vehicle paper --write      # and write configs/gains/
    companion tune --vehicle z410 --write       # configs/gains/z410-*.yaml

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
   ``|S(j wc / 10)| <= -20 dB``, ``ki = kp wc / 5``), see :func:`frequency_design`;
   ``itae`` (default for the Z410, the vehicle that flies): ``kp, ki, kd, lambda, mu`` minimising
   the ITAE (``integral t |e| dt`` summed over axes) of two TRAINING runs (:data:`TRAINING`:
   other spirals, starts and seeds than the test scenarios) with Nelder-Mead from a PD a decade
   below the attitude loop; orders kept in (0.7, 1.3), stiffness below a crossover of
   ``omega_a / 3`` (``kp < (omega_a / 3)^2``, ``ki < (omega_a / 3)^3``, ``kd < 2 omega_a / 3``).
4. Position PID, the baseline: the same design with lambda = mu = 1.
5. FOPID-S-plane: the FOPID gains of step 3 frozen, ``k1, k2, ks`` of the S-plane term found by
   the ITAE search on the training runs; k1, k2 in (0.01, 100), ks in (2 %, 100 %) of the
   position output limit.

The search is deterministic (fixed start, fixed seed, fixed evaluation count), so a rerun prints
the same numbers on the same numpy.
"""
from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import numpy as np
import yaml

from companion import config
from companion.core import simulate as sim
from companion.core import trajectories
from companion.core.mixer import Mixer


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
    "z410": [
        {"trajectory": {"kind": "spiral", "frame": "paper", "center_m": [0.0, 0.0],
                        "radius_m": 3.0, "omega_rad_s": 0.7, "z0_m": 3.0,
                        "climb_rate_m_s": 0.2, "phase_deg": 90.0, "duration_s": 30.0,
                        "yaw": "constant", "yaw_deg": 0.0, "ramp_s": 2.0},
         "disturbance": "paper", "seed": 101},
        {"trajectory": {"kind": "spiral", "frame": "paper", "center_m": [0.0, 0.0],
                        "radius_m": 7.0, "omega_rad_s": -0.4, "z0_m": 4.0,
                        "climb_rate_m_s": 0.1, "phase_deg": -30.0, "duration_s": 30.0,
                        "yaw": "constant", "yaw_deg": 0.0, "ramp_s": 2.0},
         # a steady wind, so that the search sees what an integral is for (the square wave of
         # the paper disturbance changes sign every 2-5 s and does not reward it)
         "disturbance": "constant-wind", "seed": 102},
    ],
}

#: how the FOPID (and the PID) alone are designed, per vehicle (see docs/tuning.md)
DESIGN = {"paper": "frequency", "z410": "itae"}

OMEGA_ATT = 6.5        # rad/s, PX4's MC_ROLL_P
GL_MEMORY = 200        # GL samples of the position FOPID (2 s at 100 Hz)
POS_OUTPUT_LIMIT = {"paper": 15.0, "z410": 8.0}  # m/s^2 per axis: about what the tilt limit leaves
POS_INTEGRAL_LIMIT = 5.0  # m/s^2 per axis
DIVERGED = 1e6


# ------------------------------------------------------------------------------------------------
def nelder_mead(f, x0, step, evals: int):
    """Plain Nelder-Mead (no scipy in the venv), at most ``evals`` function evaluations."""
    n = len(x0)
    pts = [np.array(x0, dtype=float)]
    for i in range(n):
        p = np.array(x0, dtype=float)
        p[i] += step[i]
        pts.append(p)
    vals = [f(p) for p in pts]
    used = n + 1
    while used < evals:
        order = np.argsort(vals)
        pts = [pts[i] for i in order]
        vals = [vals[i] for i in order]
        c = np.mean(pts[:-1], axis=0)
        xr = c + (c - pts[-1])
        fr = f(xr)
        used += 1
        if fr < vals[0]:
            xe = c + 2.0 * (c - pts[-1])
            fe = f(xe)
            used += 1
            pts[-1], vals[-1] = (xe, fe) if fe < fr else (xr, fr)
        elif fr < vals[-2]:
            pts[-1], vals[-1] = xr, fr
        else:
            xc = c + 0.5 * (pts[-1] - c)
            fc = f(xc)
            used += 1
            if fc < vals[-1]:
                pts[-1], vals[-1] = xc, fc
            else:
                for i in range(1, len(pts)):
                    pts[i] = pts[0] + 0.5 * (pts[i] - pts[0])
                    vals[i] = f(pts[i])
                    used += 1
    i = int(np.argmin(vals))
    return pts[i], vals[i]


ORDER_RANGE = (0.7, 1.3)   # lambda and mu: mildly fractional, around the integer PID


def _order(z: float) -> float:
    """Unbounded -> ORDER_RANGE."""
    lo, hi = ORDER_RANGE
    return lo + (hi - lo) / (1.0 + math.exp(-z))


def _order_inv(o: float) -> float:
    lo, hi = ORDER_RANGE
    return -math.log((hi - lo) / (o - lo) - 1.0)


def _bounded(z: float, lo: float, hi: float) -> float:
    """Unbounded -> (lo, hi) on a log scale."""
    return math.exp(math.log(lo) + (math.log(hi) - math.log(lo)) / (1.0 + math.exp(-z)))


def _bounded_inv(v: float, lo: float, hi: float) -> float:
    u = (math.log(v) - math.log(lo)) / (math.log(hi) - math.log(lo))
    return -math.log(1.0 / u - 1.0)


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


def itae(t: np.ndarray, e: np.ndarray) -> float:
    """ITAE, ``sum over axes of integral t |e_i| dt`` (trapezoid): the tuning criterion."""
    y = t[:, None] * np.abs(e)
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t)[:, None]))


class Trainer:
    """ITAE summed over the training runs for a position-controller spec (everything else fixed);
    also keeps the total IAE (eq. 22) of the last evaluation for the log."""

    def __init__(self, vehicle_name: str, attitude: dict):
        self.vehicle = config.load_vehicle(config.resolve_preset("vehicles", vehicle_name))
        self.runs_spec = []
        for tr in TRAINING[vehicle_name]:
            dist = config.load_disturbance_spec(config.resolve_preset("disturbances", tr["disturbance"]))
            self.runs_spec.append((trajectories.build(tr["trajectory"]), dist, tr["seed"]))
        self.loop = LOOP[vehicle_name][0]
        self.attitude = attitude
        self.runs = 0
        self.last_iae = math.nan

    def cost(self, position: dict) -> float:
        total, iae = 0.0, 0.0
        for traj, dist, seed in self.runs_spec:
            self.runs += 1
            try:
                r = sim.simulate(self.vehicle, traj, position, self.attitude, dist, seed=seed,
                                 loop=self.loop)
            except (sim.SimulationDiverged, ValueError):
                self.last_iae = math.nan
                return DIVERGED
            total += itae(r.t, r.error)
            iae += float(r.metrics.iae_total)
        self.last_iae = iae
        return total

    def report(self, position: dict) -> str:
        c = self.cost(position)
        return f"training ITAE {c:.1f} m s^2, IAE {self.last_iae:.2f} m s"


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
        c += 10.0 * max(0.0, th + 20.0) ** 2 + 10.0 * max(0.0, sl + 20.0) ** 2
        return c + 1e-3 * ((p[3] - 1.0) ** 2 + (p[4] - 1.0) ** 2)

    x0 = [math.log(wc * wc / 2.0), math.log(1.5 * wc), _order_inv(0.95), _order_inv(0.95)]
    if not fractional:
        x0 = x0[:2]
    best = None
    for scale in (1.0, 0.5, 2.0):
        start = np.array(x0) + math.log(scale) * np.array([1.0, 1.0, 0.0, 0.0][:len(x0)])
        x, v = nelder_mead(cost, start, [0.5] * len(x0), 4000)
        if best is None or v < best[1]:
            best = (x, v)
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


def tune(vehicle_name: str, evals: int, design: str, log=print) -> dict:
    t0 = time.perf_counter()
    vehicle = config.load_vehicle(config.resolve_preset("vehicles", vehicle_name))
    att, why = attitude_design(vehicle)
    log(f"[1] loop settings: {LOOP[vehicle_name][0]}")
    log(f"[2] attitude PID: {att}  ({why})")
    tr = Trainer(vehicle_name, att)
    for t in TRAINING[vehicle_name]:
        log(f"    training run: {t}")

    ulim = POS_OUTPUT_LIMIT[vehicle_name]
    if design == "frequency":
        log("[3] FOPID alone, frequency-domain design:")
        fopid = fopid_spec(*frequency_design(att, vehicle.motor_tau_s, 100.0, True, log), ulim)
        rep_f = tr.report(fopid)
        log(f"    {fopid}  {rep_f}")
        log("[4] PID, the same specs with lambda = mu = 1:")
        kp, ki, kd, _, _ = frequency_design(att, vehicle.motor_tau_s, 100.0, False, log)
        pid = pid_spec(kp, ki, kd, ulim)
        rep_p = tr.report(pid)
        log(f"    {pid}  {rep_p}")
    else:
        # start: PD placed a decade below the attitude loop (omega_p = omega_a / 10), small integral;
        # the stiffness kept below a crossover of omega_a / 3 (kp < (omega_a / 3)^2,
        # kd < 2 omega_a / 3): the simulation has no position-estimate noise, a real vehicle has
        wa = att["kd"] / 2.0
        wp = wa / 10.0
        kpb, kib, kdb = (1e-4, (wa / 3.0) ** 2), (1e-6, (wa / 3.0) ** 3), (1e-3, 2.0 * wa / 3.0)
        x0 = [_bounded_inv(wp * wp, *kpb), _bounded_inv(0.05 * wp ** 3, *kib),
              _bounded_inv(2.0 * wp, *kdb), _order_inv(0.9), _order_inv(0.9)]

        def gains(x):
            return _bounded(x[0], *kpb), _bounded(x[1], *kib), _bounded(x[2], *kdb)

        def f_fopid(x):
            return tr.cost(fopid_spec(*gains(x), _order(x[3]), _order(x[4]), ulim))

        xf, _ = nelder_mead(f_fopid, x0, [0.5, 1.0, 0.5, 1.0, 1.0], evals)
        fopid = fopid_spec(*gains(xf), _order(xf[3]), _order(xf[4]), ulim)
        rep_f = tr.report(fopid)
        log(f"[3] FOPID alone, ITAE search: {fopid}  {rep_f}")

        def f_pid(x):
            return tr.cost(pid_spec(*gains(x), ulim))

        xp, _ = nelder_mead(f_pid, x0[:3], [0.5, 1.0, 0.5], max(12, (evals * 3) // 5))
        pid = pid_spec(*gains(xp), ulim)
        rep_p = tr.report(pid)
        log(f"[4] PID, ITAE search: {pid}  {rep_p}")

    # bounds: k1, k2 in (0.01, 100) (1/m, s/m), ks in (2 %, 100 %) of the output limit
    kb, sb = (0.01, 100.0), (0.02 * ulim, ulim)

    def splane(x):
        return dict(fopid, type="fopid-splane", k1=_r(_bounded(x[0], *kb)), k2=_r(_bounded(x[1], *kb)),
                    ks=_r(_bounded(x[2], *sb)))

    # start: the S-plane's small-signal PD equal to a quarter of the FOPID's (ks k1 / 2 = kp / 4,
    # k2 / k1 = kd / kp), saturating at ks = a quarter of the output limit
    ks0 = 0.25 * ulim
    k10 = fopid["kp"] / 2.0 / ks0
    k20 = k10 * fopid["kd"] / fopid["kp"]
    xs, vs = nelder_mead(lambda x: tr.cost(splane(x)),
                         [_bounded_inv(k10, *kb), _bounded_inv(k20, *kb), _bounded_inv(ks0, *sb)],
                         [1.0, 1.0, 1.0], max(12, (evals * 3) // 5))
    fs = splane(xs)
    rep_s = tr.report(fs)
    log(f"[5] FOPID-S-plane (FOPID frozen): k1 {fs['k1']}, k2 {fs['k2']}, ks {fs['ks']}  {rep_s}")
    log(f"    {tr.runs} training runs, {time.perf_counter() - t0:.0f} s")
    return {"attitude": att, "attitude_why": why, "pid": pid, "fopid": fopid, "fopid-splane": fs,
            "training": {"pid": rep_p, "fopid": rep_f, "fopid-splane": rep_s}, "runs": tr.runs,
            "design": design}


def write(vehicle_name: str, found: dict, evals: int) -> list[Path]:
    prefix = "" if vehicle_name == "paper" else f"{vehicle_name}-"
    loop, loop_why = LOOP[vehicle_name]
    paths = []
    for name in ("pid", "fopid", "fopid-splane"):
        path = config.CONFIG_DIR / "gains" / f"{prefix}{name}.yaml"
        head = [
            f"# {prefix}{name}: gains for the '{vehicle_name}' vehicle, written by companion tune",
            f"#   companion tune --vehicle {vehicle_name} --design {found['design']} "
            f"--evals {evals} --write",
            "# (docs/tuning.md). Attitude: the same integer PID in all three files, "
            f"{found['attitude_why']}.",
            "# Position: " + {
                "pid": ("PID: the frequency-domain specs of the FOPID with lambda = mu = 1."
                        if found["design"] == "frequency" else
                        "PID (lambda = mu = 1) minimising the training runs' ITAE."),
                "fopid": ("FOPID (eqs. 16-17) on its own: frequency-domain design (crossover omega_a / 5, "
                          "60 deg phase margin, flat phase, noise and disturbance bounds)."
                          if found["design"] == "frequency" else
                          "FOPID (eqs. 16-17) minimising the training runs' ITAE on its own."),
                "fopid-splane": "exactly the FOPID gains of fopid.yaml plus the S-plane term (eq. 18), "
                                "k1, k2, ks found with the FOPID frozen.",
            }[name],
            *[f"# Training run (not the test scenario): {tr}" for tr in TRAINING[vehicle_name]],
            f"# Criterion: ITAE summed over the training runs; {found['training'][name]}.",
            f"# Loop: {loop_why}",
        ]
        doc = {"notes": f"companion tune --vehicle {vehicle_name}: {name} (docs/tuning.md)",
               "position": found[name], "attitude": found["attitude"], "loop": dict(loop),
               "rates": {"rate_pos_hz": 100.0, "rate_att_hz": 500.0}}
        text = "\n".join(head) + "\n" + yaml.safe_dump(doc, sort_keys=False, default_flow_style=None)
        path.write_text(text, encoding="utf-8")
        paths.append(path)
    return paths


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="companion tune", description=__doc__.splitlines()[0])
    ap.add_argument("--vehicle", choices=sorted(LOOP), default="paper")
    ap.add_argument("--evals", type=int, default=50,
                    help="Nelder-Mead evaluations for the FOPID (the S-plane and PID searches get 3/5 of it) [50]")
    ap.add_argument("--design", choices=("frequency", "itae"), default=None,
                    help="how the FOPID / PID alone are designed [paper: frequency, z410: itae]")
    ap.add_argument("--write", action="store_true", help="write configs/gains/[<vehicle>-]{pid,fopid,fopid-splane}.yaml")
    args = ap.parse_args(argv)
    found = tune(args.vehicle, args.evals, args.design or DESIGN[args.vehicle])
    if args.write:
        for p in write(args.vehicle, found, args.evals):
            print(f"wrote {p}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
