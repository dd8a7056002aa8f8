"""Statistics of a flight's signals that the fidelity comparison holds the plant to PX4 with:
correlation time, the share of variance above a frequency, step-response figures, IAE.

Not an equation of the paper; numpy only, no I/O (``companion fidelity`` and the plant tests use
them). Conventions:

- :func:`correlation_time_s`: the lag at which the (biased, mean-removed) autocorrelation of a
  uniformly sampled signal first falls below 1/e;
- :func:`share_above_hz`: the fraction of the (mean-removed) signal's variance at frequencies
  above ``hz``, from its periodogram;
- :func:`step_metrics`: 10-90 % rise time and overshoot (per cent of the step, positive past the
  target) of a response to a step from ``y0`` to ``y1`` at ``t_step``.
"""
from __future__ import annotations

import math

import numpy as np


def resample(t_s, y, dt_s: float, t0: float | None = None, t1: float | None = None):
    """Linear interpolation of ``y(t)`` onto a uniform grid of ``dt_s`` (from t0 to t1)."""
    t = np.asarray(t_s, dtype=float)
    y = np.asarray(y, dtype=float)
    a = t[0] if t0 is None else t0
    b = t[-1] if t1 is None else t1
    grid = np.arange(a, b + 1e-12, dt_s)
    if y.ndim == 1:
        return grid, np.interp(grid, t, y)
    return grid, np.column_stack([np.interp(grid, t, y[:, i]) for i in range(y.shape[1])])


def correlation_time_s(y, dt_s: float) -> float:
    """Lag (s) where the autocorrelation of ``y`` first drops below 1/e (NaN if it never does)."""
    x = np.asarray(y, dtype=float)
    x = x - x.mean()
    n = len(x)
    if n < 4 or not np.any(x):
        return float("nan")
    f = np.fft.rfft(x, 2 * n)
    ac = np.fft.irfft(f * np.conj(f))[:n]
    ac = ac / ac[0]
    below = np.nonzero(ac < 1.0 / math.e)[0]
    return float(below[0] * dt_s) if len(below) else float("nan")


def share_above_hz(y, dt_s: float, hz: float = 1.0) -> float:
    """Fraction of the variance of ``y`` above ``hz`` (periodogram, mean removed)."""
    x = np.asarray(y, dtype=float)
    x = x - x.mean()
    p = np.abs(np.fft.rfft(x)) ** 2
    f = np.fft.rfftfreq(len(x), dt_s)
    total = float(p[1:].sum())
    return float(p[f > hz].sum() / total) if total > 0 else float("nan")


def step_metrics(t_s, y, t_step: float, y0: float, y1: float, window_s: float) -> dict:
    """Rise time (10-90 %) and overshoot (%) of ``y`` after a step ``y0 -> y1`` at ``t_step``,
    looked at for ``window_s``. Rise time NaN when the response never reaches 90 %."""
    t = np.asarray(t_s, dtype=float)
    y = np.asarray(y, dtype=float)
    m = (t >= t_step) & (t <= t_step + window_s)
    tt, yy = t[m], y[m]
    span = y1 - y0
    if len(tt) < 3 or abs(span) < 1e-12:
        return {"rise_10_90_s": float("nan"), "overshoot_pct": float("nan")}
    frac = (yy - y0) / span
    i10 = np.nonzero(frac >= 0.1)[0]
    i90 = np.nonzero(frac >= 0.9)[0]
    rise = float(tt[i90[0]] - tt[i10[0]]) if len(i10) and len(i90) else float("nan")
    overshoot = float((frac.max() - 1.0) * 100.0)
    return {"rise_10_90_s": rise, "overshoot_pct": overshoot}


def iae(t_s, err) -> float:
    """Integral of |err| dt (trapezoid) over the samples."""
    t = np.asarray(t_s, dtype=float)
    e = np.abs(np.asarray(err, dtype=float))
    return float(np.sum(0.5 * (e[1:] + e[:-1]) * np.diff(t)))
