"""The TIMESYNC round-trip estimator (companion.core.link_delay)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from companion.core.errors import ParameterError
from companion.core.link_delay import REQUEST_HZ, RoundTrip


def _fly(est: RoundTrip, d_up: float, d_down: float, duration_s: float, *, loss: float = 0.0,
         jitter_s: float = 0.0, seed: int = 1, spikes: float = 0.0):
    """Requests at REQUEST_HZ through a link with these latencies, loss (each way) and uniform
    jitter (each way); ``spikes``: the share of answers held up 0.3 s more (a queue). Returns the
    estimate at each request's time."""
    rng = np.random.default_rng(seed)
    answers = []                                     # (arrival time, ts1)
    out = []
    t = 0.0
    while t < duration_s:
        ts1 = est.request(t)
        if rng.random() >= loss and rng.random() >= loss:         # both ways through
            back = t + d_up + rng.random() * jitter_s + d_down + rng.random() * jitter_s
            if rng.random() < spikes:
                back += 0.3
            answers.append((back, ts1))
        t_next = t + 1.0 / REQUEST_HZ
        for arrival, k in sorted(a for a in answers if a[0] < t_next):
            est.answer(k, arrival)
        answers = [a for a in answers if a[0] >= t_next]
        t = t_next
        out.append(est.estimate(t))
    return out


def test_nothing_measured_until_the_first_answer():
    est = RoundTrip()
    assert math.isnan(est.estimate(0.0))
    ts1 = est.request(0.0)
    assert math.isnan(est.estimate(0.05))
    assert est.answer(ts1, 0.11) == pytest.approx(0.11)
    assert est.estimate(0.2) == pytest.approx(0.11)


def test_a_clean_link_gives_its_round_trip():
    est = RoundTrip()
    got = _fly(est, 0.05, 0.055, 10.0)
    assert got[-1] == pytest.approx(0.105, abs=1e-9)


def test_loss_and_jitter_leave_a_low_quantile_near_the_round_trip():
    # 20 % loss each way, 20 ms of jitter each way and a tenth of the answers queued 0.3 s more
    est = RoundTrip()
    got = _fly(est, 0.05, 0.05, 60.0, loss=0.2, jitter_s=0.02, spikes=0.1, seed=3)
    tail = np.array(got[20:])
    assert np.isfinite(tail).all()
    # the base round trip 0.1 s, its mean 0.12 s: a lower quartile between them, never the queue's
    assert (tail >= 0.1).all() and (tail <= 0.125).all()
    assert est.answers < est.requests            # some were lost
    # the minimum is the base round trip plus the least jitter seen
    m = RoundTrip(quantile=0.0)
    got_min = _fly(m, 0.05, 0.05, 60.0, loss=0.2, jitter_s=0.02, spikes=0.1, seed=3)
    assert (np.array(got_min[20:]) <= tail + 1e-12).all()


def test_answers_that_are_not_ours_are_ignored():
    est = RoundTrip()
    ts1 = est.request(1.0)
    assert math.isnan(est.answer(ts1 + 1, 1.1))          # another program's request's answer
    assert math.isnan(est.answer(1_000_000_000, 1.1))    # MAVSDK's own, say
    assert est.ignored == 2 and math.isnan(est.estimate(1.1))
    assert est.answer(ts1, 1.1) == pytest.approx(0.1)
    assert math.isnan(est.answer(ts1, 1.2))              # a duplicate counts once
    assert est.answers == 1


def test_late_answers_are_not_counted_and_pending_requests_are_bounded():
    est = RoundTrip(timeout_s=0.5, max_pending=4)
    ts1 = est.request(0.0)
    assert math.isnan(est.answer(ts1, 0.8))              # beyond the timeout: no round trip
    keys = [est.request(0.01 * i) for i in range(10)]
    assert len(est._pending) == 4                         # the oldest forgotten
    assert math.isnan(est.answer(keys[0], 0.2))
    assert est.answer(keys[-1], 0.2) == pytest.approx(0.11)
    assert len(set(keys)) == len(keys) and all(k % 1000 == 195 for k in keys)
    same = [est.request(5.0) for _ in range(3)]           # one instant: still unique
    assert len(set(same)) == 3


def test_the_estimate_lapses_when_answers_stop_and_comes_back_with_them():
    est = RoundTrip(max_age_s=3.0)
    _fly(est, 0.02, 0.02, 5.0)
    assert est.estimate(5.0) == pytest.approx(0.04)
    for i in range(20):                                   # the autopilot stops answering
        est.request(5.0 + 0.5 * i)
    assert math.isnan(est.estimate(9.0))
    ts1 = est.request(15.0)
    est.answer(ts1, 15.04)
    assert est.estimate(15.1) == pytest.approx(0.04)


def test_bad_parameters_are_refused():
    for kw in ({"window": 0}, {"quantile": 1.5}, {"timeout_s": math.nan}, {"max_pending": 0},
               {"tag": 1000}, {"window": True}):
        with pytest.raises(ParameterError):
            RoundTrip(**kw)


def test_the_estimate_is_its_age_and_the_downlinks_share_behind_the_step():
    from companion.core.link_delay import estimate_behind_s
    assert estimate_behind_s(0.02, 0.1, 0.5) == pytest.approx(0.07)
    assert estimate_behind_s(0.02, 0.1, 1.0) == pytest.approx(0.02)     # all of it uplink
    assert estimate_behind_s(0.02, 0.1, 0.0) == pytest.approx(0.12)
    for none in (math.nan, 0.0, -1.0):                                   # no round trip measured
        assert estimate_behind_s(0.02, none, 0.5) == pytest.approx(0.02)
        assert estimate_behind_s(none, 0.1, 0.5) == pytest.approx(0.05)  # no age: none of it
