"""Recorded against replayed SET_ATTITUDE_TARGET streams (no equation of the paper; a log check).

The two streams are paired in sending order: the n-th replayed setpoint with the n-th recorded
one (both start at the first streaming step; a replay that starts streaming elsewhere shows at
once as a divergence). Per pair:

- the quaternion angle ``2 atan2(|vec(q_rec^* q_rep)|, |w(q_rec^* q_rep)|)`` (rad; both
  normalised, sign-blind: q and -q are one attitude);
- the thrust difference ``|thrust_rep - thrust_rec|``;
- the body-rate difference ``max |rate_rep - rate_rec|`` (rad/s), only where a stream sent rates
  (type_mask bits 0-2 clear).

The recorded values are the tlog's, i.e. float32 on the wire: a replay that computes the same
doubles differs from them by float32 rounding (~1e-7 rad, ~3e-8 thrust). The first divergence is
the first pair where any difference exceeds its threshold; its time is the control-loop grid time
(``flight.csv``'s ``t_loop_s``) of that step.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

RATES_IGNORED = 1 | 2 | 4


@dataclass(frozen=True)
class Thresholds:
    quat_angle_rad: float = 1e-3
    thrust: float = 1e-3
    rate_rad_s: float = 1e-2


@dataclass
class Comparison:
    n: int                       # pairs compared
    n_recorded: int
    n_replayed: int
    t_loop_s: np.ndarray         # (n,) grid time of each pair's step
    tau_s: np.ndarray            # (n,) when the replayed step ran (grid clock)
    q_rec: np.ndarray            # (n, 4)
    q_rep: np.ndarray
    thrust_rec: np.ndarray       # (n,)
    thrust_rep: np.ndarray
    rates_rec: np.ndarray        # (n, 3), nan where not sent
    rates_rep: np.ndarray
    angle_rad: np.ndarray        # (n,)
    thrust_diff: np.ndarray
    rate_diff_rad_s: np.ndarray  # (n,), nan where neither sent rates
    first_divergence_s: float | None
    first_divergence_index: int | None
    thresholds: Thresholds

    max_quat_angle_rad = property(lambda self: _largest(self.angle_rad))
    rms_quat_angle_rad = property(lambda self: _rms(self.angle_rad))
    max_thrust_diff = property(lambda self: _largest(self.thrust_diff))
    rms_thrust_diff = property(lambda self: _rms(self.thrust_diff))
    max_rate_diff_rad_s = property(lambda self: _largest(self.rate_diff_rad_s))   # None: no rates
    rms_rate_diff_rad_s = property(lambda self: _rms(self.rate_diff_rad_s))


def _largest(a) -> float | None:
    a = a[np.isfinite(a)]
    return float(a.max()) if a.size else None


def _rms(a) -> float | None:
    a = np.asarray(a, float)
    a = a[np.isfinite(a)]
    return float(math.sqrt(float(np.mean(a * a)))) if a.size else None


def _arrays(stream: list[tuple[float, dict]]):
    n = len(stream)
    tau = np.array([t for t, _ in stream], dtype=float).reshape(n)
    q = np.array([f["q"] for _, f in stream], dtype=float).reshape(n, 4)
    thrust = np.array([f["thrust"] for _, f in stream], dtype=float).reshape(n)
    rates = np.array([[f.get("body_roll_rate", 0.0), f.get("body_pitch_rate", 0.0),
                       f.get("body_yaw_rate", 0.0)] for _, f in stream], dtype=float).reshape(n, 3)
    sent = np.array([(int(f.get("type_mask", 0)) & RATES_IGNORED) != RATES_IGNORED for _, f in stream],
                    dtype=bool).reshape(n)
    rates[~sent] = np.nan
    return tau, q, thrust, rates


def quat_angle(q_a: np.ndarray, q_b: np.ndarray) -> np.ndarray:
    """Rotation angle between attitude quaternions [w, x, y, z] (rows), sign-blind, rad."""
    a = q_a / np.linalg.norm(q_a, axis=1, keepdims=True)
    b = q_b / np.linalg.norm(q_b, axis=1, keepdims=True)
    wa, va = a[:, 0], a[:, 1:]
    wb, vb = b[:, 0], b[:, 1:]
    w = wa * wb + np.sum(va * vb, axis=1)                       # conj(a) * b
    v = wa[:, None] * vb - wb[:, None] * va - np.cross(va, vb)
    return 2.0 * np.arctan2(np.linalg.norm(v, axis=1), np.abs(w))


def compare(recorded: list[tuple[float, dict]], replayed: list[tuple[float, dict]], step_s: float,
            thresholds: Thresholds = Thresholds()) -> Comparison:
    """Pair the streams in order and measure them (see the module docstring)."""
    n = min(len(recorded), len(replayed))
    _, q_rec, th_rec, r_rec = _arrays(recorded[:n])
    tau, q_rep, th_rep, r_rep = _arrays(replayed[:n])
    angle = quat_angle(q_rec, q_rep) if n else np.zeros(0)
    dth = np.abs(th_rep - th_rec)
    both = np.where(np.isnan(r_rec), 0.0, r_rec), np.where(np.isnan(r_rep), 0.0, r_rep)
    any_rates = ~(np.isnan(r_rec).all(axis=1) & np.isnan(r_rep).all(axis=1))
    drate = np.where(any_rates, np.max(np.abs(both[1] - both[0]), axis=1) if n else 0.0, np.nan)
    bad = (angle > thresholds.quat_angle_rad) | (dth > thresholds.thrust) | \
        (np.nan_to_num(drate) > thresholds.rate_rad_s)
    t_loop = np.floor(tau / step_s + 1e-6) * step_s
    first = int(np.argmax(bad)) if bad.any() else None
    return Comparison(n, len(recorded), len(replayed), t_loop, tau, q_rec, q_rep, th_rec, th_rep,
                      r_rec, r_rep, angle, dth, drate,
                      float(round(t_loop[first], 9)) if first is not None else None, first, thresholds)


def plot(cmp: Comparison, out_dir, title: str = "") -> list:
    """Recorded against replayed setpoints over time, and their differences; returns the files."""
    from pathlib import Path

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t = cmp.t_loop_s
    has_rates = np.isfinite(cmp.rates_rec).any() or np.isfinite(cmp.rates_rep).any()
    rows = 6 if has_rates else 5
    fig, axes = plt.subplots(rows, 1, figsize=(10, 2.0 * rows), sharex=True)
    for i, c in enumerate("wxyz"):
        ax = axes[i]
        ax.plot(t, cmp.q_rec[:, i], label="recorded", lw=1.6, color="0.6")
        ax.plot(t, cmp.q_rep[:, i], label="replayed", lw=0.8, color="C0")
        ax.set_ylabel(f"q_{c}")
    axes[0].legend(loc="upper right")
    ax = axes[4]
    ax.plot(t, cmp.thrust_rec, lw=1.6, color="0.6", label="recorded")
    ax.plot(t, cmp.thrust_rep, lw=0.8, color="C0", label="replayed")
    ax.set_ylabel("thrust (norm)")
    if has_rates:
        ax = axes[5]
        for i, c in enumerate("xyz"):
            ax.plot(t, cmp.rates_rec[:, i], lw=1.6, color="0.6")
            ax.plot(t, cmp.rates_rep[:, i], lw=0.8, color=f"C{i}", label=f"rate {c}")
        ax.set_ylabel("body rate (rad/s)")
        ax.legend(loc="upper right")
    axes[-1].set_xlabel("control-loop time t_loop_s (s)")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    f1 = out / "setpoints.png"
    fig.savefig(f1, dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(1, 1, figsize=(10, 3.5))
    floor = 1e-12
    ax.semilogy(t, np.maximum(cmp.angle_rad, floor), lw=0.8, label="quaternion angle (rad)")
    ax.semilogy(t, np.maximum(cmp.thrust_diff, floor), lw=0.8, label="|thrust difference|")
    if has_rates:
        ax.semilogy(t, np.maximum(np.nan_to_num(cmp.rate_diff_rad_s), floor), lw=0.8,
                    label="max |rate difference| (rad/s)")
    if cmp.first_divergence_s is not None:
        ax.axvline(cmp.first_divergence_s, color="C3", ls="--", lw=0.8, label="first divergence")
    ax.set_xlabel("control-loop time t_loop_s (s)")
    ax.set_ylabel("replayed - recorded")
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    f2 = out / "difference.png"
    fig.savefig(f2, dpi=110)
    plt.close(fig)
    return [f1, f2]
