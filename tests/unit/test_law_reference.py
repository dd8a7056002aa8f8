"""The controllers' one implementation (eqs. 11, 14-18, on plain floats) against a slow, obviously
right reference written here on arrays from the equations, over whole simulated flights.

The reference recomputes every position-loop step of a simulated flight from the recorded errors:
eq. 14 as the full Grunwald-Letnikov sum over the memory (weights from their recursion, the history
kept whole), eq. 17's integral as ``I += v dt`` clamped, conditional integration, eq. 11 in the
paper's own sigmoid form ``K (2 / (1 + exp(-k1 e - k2 e_dot)) - 1)``. Each term of each step must
agree with what the simulator recorded to 1e-12.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from companion import config
from companion.core import simulate as sim

TOL = 1e-12


def gl_weights_ref(order: float, n: int) -> np.ndarray:
    """``w_j = (-1)^j binom(order, j)`` from ``w_0 = 1, w_j = w_{j-1} (1 - (order + 1) / j)``."""
    w = [1.0]
    for j in range(1, n):
        w.append(w[-1] * (1.0 - (order + 1.0) / j))
    return np.array(w)


class GLRef:
    """Eq. 14 the obvious way: ``h^-a sum_{j < memory} w_j x_{n-j}`` over the kept history (all
    of it); before the first sample the input is zero, or ``x0`` when primed."""

    def __init__(self, order: float, step_s: float, memory: int):
        self.order, self.h, self.memory = order, step_s, memory
        self.w = gl_weights_ref(order, memory)
        self.history: list[np.ndarray] = []
        self.before = None

    def prime(self, x0) -> None:
        self.before = np.array(x0, dtype=float)

    def push(self, x) -> np.ndarray:
        self.history.append(np.array(x, dtype=float))
        recent = np.array(self.history[-self.memory:][::-1])       # x_n, x_{n-1}, ...
        acc = (self.w[:len(recent), None] * recent).sum(axis=0)
        if self.before is not None and len(recent) < self.memory:   # the primed past
            acc = acc + self.w[len(recent):].sum() * self.before
        return acc * self.h ** (-self.order)


class IdentityRef:
    def prime(self, x0) -> None:
        pass

    def push(self, x) -> np.ndarray:
        return np.array(x, dtype=float)


def operator_ref(order: float, step_s: float, spec: dict):
    assert spec.get("operator", "gl") == "gl", "the shipped gain files use GL"
    return IdentityRef() if order == 0.0 else GLRef(order, step_s, int(spec.get("memory", 200)))


def per_axis(spec: dict, key: str, default=None) -> np.ndarray:
    return np.broadcast_to(np.asarray(spec.get(key, default), dtype=float), (3,)).astype(float)


class ReferenceController:
    """Eqs. 15, 16-17 and 18 (FOPID + ks * S-plane) on arrays, step by step (3 axes)."""

    def __init__(self, spec: dict, step_s: float):
        kind = spec["type"]
        self.kind, self.h = kind, step_s
        self.has_pid = kind != "splane"
        self.has_s = kind in ("splane", "fopid-splane")
        self.out_lim = per_axis(spec, "output_limit", math.inf)
        if self.has_pid:
            self.kp, self.ki, self.kd = (per_axis(spec, k) for k in ("kp", "ki", "kd"))
            lam = 1.0 if kind == "pid" else float(spec["lam"])
            mu = 1.0 if kind == "pid" else float(spec["mu"])
            self.derivative = "rate" if kind == "pid" else spec.get("derivative", "rate")
            d_order = mu if self.derivative == "error" else mu - 1.0
            self.d_op = operator_ref(d_order, step_s, spec)
            self.prime_d = bool(spec.get("prime", True)) and d_order > 0.0
            self.v_op = operator_ref(1.0 - lam, step_s, spec)
            il = per_axis(spec, "integral_limit", math.inf)
            self.i_lim = np.array([il[k] / self.ki[k] if self.ki[k] > 0 else math.inf
                                   for k in range(3)])
            self.integral = np.zeros(3)
            self.first = True
        if self.has_s:
            self.k1, self.k2, self.ks = (per_axis(spec, k) for k in ("k1", "k2", "ks"))

    def step(self, e: np.ndarray, r: np.ndarray, dt: float) -> dict[str, np.ndarray]:
        terms = {}
        other = np.zeros(3)
        if self.has_s:
            terms["s"] = self.ks * (2.0 / (1.0 + np.exp(-self.k1 * e - self.k2 * r)) - 1.0)
            other = other + terms["s"]
        if self.has_pid:
            x = e if self.derivative == "error" else r
            if self.first and self.prime_d:
                self.d_op.prime(x)
            self.first = False
            terms["p"] = self.kp * e
            terms["d"] = self.kd * self.d_op.push(x)
            other = other + terms["p"] + terms["d"]
            v = self.v_op.push(e)
            candidate = np.clip(self.integral + v * min(dt, 2.0 * self.h), -self.i_lim, self.i_lim)
            u = other + self.ki * candidate
            # conditional integration: hold where saturated and pushed further into it
            hold = (np.abs(u) > self.out_lim) & (u * (candidate - self.integral) > 0.0)
            self.integral = np.where(hold, self.integral, candidate)
            terms["i"] = self.ki * self.integral
        return terms


def _flight(vehicle: str, gains: str, trajectory: str):
    gain_file = config.resolve_preset("gains", gains)
    g = config.load_gains(gain_file)
    t_path = config.resolve_preset("trajectories", trajectory)
    traj = config.build_trajectory(config.load_trajectory_spec(t_path), t_path)
    veh = config.load_vehicle(config.resolve_preset("vehicles", vehicle))
    dist = config.load_disturbance_spec(config.resolve_preset("disturbances", "paper"))
    rates = g["rates"]
    res = sim.simulate(veh, traj, g["position"], g["attitude"], dist, None,
                       rate_pos_hz=rates["rate_pos_hz"], rate_att_hz=rates["rate_att_hz"],
                       loop=g[config.LOOP_SECTION], seed=0)
    return g["position"], 1.0 / rates["rate_pos_hz"], res


@pytest.mark.parametrize("vehicle, gains, trajectory", [
    ("paper", "pid", "spiral-paper"), ("paper", "fopid", "spiral-paper"),
    ("paper", "fopid-splane", "spiral-paper"), ("z410", "z410-fopid-splane", "spiral"),
])
def test_the_position_law_equals_the_reference_over_a_whole_simulated_flight(vehicle, gains,
                                                                            trajectory):
    # GIVEN a whole simulated flight with a shipped gain file (paper disturbance, seed 0)
    spec, step_s, res = _flight(vehicle, gains, trajectory)
    assert len(res.t) > 1000
    # WHEN the reference recomputes every position-loop step from the recorded errors
    ref = ReferenceController(dict(spec), step_s)
    e_all, r_all = res.p_ref - res.p, res.v_ref - res.v
    steps = [ref.step(e_all[k], r_all[k], step_s) for k in range(len(res.t))]
    # THEN each term of each step is the simulator's to 1e-12
    assert steps[0].keys() == res.pos_terms.keys()
    for name in steps[0]:
        want = np.array([terms[name] for terms in steps])
        np.testing.assert_allclose(res.pos_terms[name], want, rtol=TOL, atol=TOL,
                                   err_msg=f"{gains}: term {name}")
    assert res.saturated.any() or gains == "pid"      # the flight exercised the limits
