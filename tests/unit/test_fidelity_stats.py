"""The signal statistics `companion fidelity` compares the plant with PX4 by."""
import math

import numpy as np
import pytest

from companion import fidelity_stats as fs


def test_the_correlation_time_of_a_gauss_markov_process_is_its_time_constant():
    rng = np.random.default_rng(1)
    dt, tau, n = 0.02, 2.0, 200_000
    phi = math.exp(-dt / tau)
    x = np.zeros(n)
    w = rng.normal(size=n) * math.sqrt(1 - phi * phi)
    for k in range(1, n):
        x[k] = phi * x[k - 1] + w[k]
    assert fs.correlation_time_s(x, dt) == pytest.approx(tau, rel=0.1)
    white = rng.normal(size=5000)
    assert fs.correlation_time_s(white, dt) == pytest.approx(dt)


def test_the_share_above_a_frequency_splits_two_sines_by_their_power():
    t = np.arange(0, 100, 0.01)
    y = np.sin(2 * np.pi * 0.2 * t) + 0.5 * np.sin(2 * np.pi * 5.0 * t)
    assert fs.share_above_hz(y, 0.01, 1.0) == pytest.approx(0.25 / 1.25, rel=1e-3)


def test_step_metrics_of_a_first_order_response():
    t = np.arange(0, 3, 0.001)
    y = np.where(t < 1.0, 0.0, 2.0 * (1 - np.exp(-(t - 1.0) / 0.1)))
    m = fs.step_metrics(t, y, 1.0, 0.0, 2.0, 1.5)
    assert m["rise_10_90_s"] == pytest.approx(0.1 * math.log(9), abs=2e-3)
    assert m["overshoot_pct"] == pytest.approx(0.0, abs=0.1)
    over = np.where(t < 1.0, 0.0, 1.0 + 0.2 * np.exp(-(t - 1.0) / 0.3) * np.sin((t - 1.0) * 10) + 0 * t)
    assert fs.step_metrics(t, over, 1.0, 0.0, 1.0, 1.5)["overshoot_pct"] > 5.0
    assert math.isnan(fs.step_metrics(t, y * 0.5, 1.0, 0.0, 2.0, 1.5)["rise_10_90_s"])


def test_iae_is_the_trapezoid_integral_of_the_absolute_error():
    t = np.linspace(0, 2, 201)
    assert fs.iae(t, -np.ones_like(t)) == pytest.approx(2.0)
