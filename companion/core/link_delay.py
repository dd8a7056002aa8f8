"""The link's round trip from MAVLink TIMESYNC request / answer pairs.

Not an equation of the paper: it measures the ``D`` of :mod:`companion.core.lag_compensation`
(the pure delay ``e^{-D s}`` in front of eq. 7's attitude lag, ``D = d_up + d_down``) where the
paper's hardware link (section 4.1) has one. The companion sends TIMESYNC requests (``tc1 = 0``,
``ts1`` = its own clock in ns, tagged); the autopilot answers with ``tc1`` its own clock and
``ts1`` echoed (PX4 ``MavlinkTimesync``, ArduPilot ``GCS_MAVLINK::handle_timesync``); the round
trip of one pair is ``r = t_answer - t_request``, on the companion's clock alone (no clock offset
enters it). Each answer is matched to a request of ours by ``ts1``; anything else (another
program's requests and their answers, the autopilot's own requests) is not ours and is ignored.

Queueing (the radio, the autopilot's and MAVSDK's threads) only adds delay, so the estimate is a
low quantile (``quantile``, the lower quartile by default; 0: the minimum) of the last ``window``
round trips, robust to the occasional late answer and to jitter's upper tail. Bounded: a
request not answered within ``timeout_s`` is forgotten (its answer, if it comes, is not counted:
no round trip above ``timeout_s`` is ever measured), at most ``max_pending`` requests are kept.
Until the first answer, and once no answer has come for ``max_age_s`` (the autopilot does not
answer, the link is down), :meth:`RoundTrip.estimate` is nan: the caller then has no measured
round trip (the lag compensation falls back to its configured ``delay_s``). Nothing is random.

Pure: floats and ints only; no clock: every time comes in as an argument (seconds).
"""
from __future__ import annotations

import math

from companion.core.errors import ParameterError

#: TIMESYNC requests per second (low: one pair of 16-byte messages; off the loop's path)
REQUEST_HZ = 2.0


def _num(name: str, v, lo: float, hi: float) -> float:
    ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and lo <= v <= hi
    if not ok:
        raise ParameterError(name, f"a number in [{lo:g}, {hi:g}]", v)
    return float(v)


def estimate_behind_s(age_s: float, rtt_s: float, uplink_share: float) -> float:
    """How long before the step a position message's estimate holds: its age since it arrived
    plus the downlink's share (``1 - uplink_share``) of the measured round trip ``rtt_s`` (nan or
    not positive, either of them: none of it). The aligned tracking error is the reference that
    long before the step minus the estimate (flight.csv's ``ea_*_m``, lockstep's
    ``estimate_aligned``)."""
    return ((age_s if age_s > 0.0 else 0.0)
            + ((1.0 - uplink_share) * rtt_s if rtt_s > 0.0 else 0.0))    # nan compares False


class RoundTrip:
    """TIMESYNC round-trip estimator (module docstring). Per request :meth:`request` (the ``ts1``
    to send), per TIMESYNC answer received :meth:`answer`, per step :meth:`estimate`."""

    def __init__(self, window: int = 10, quantile: float = 0.25, timeout_s: float = 1.0,
                 max_age_s: float = 10.0, max_pending: int = 16, tag: int = 195):
        if not (isinstance(window, int) and not isinstance(window, bool) and 1 <= window <= 1000):
            raise ParameterError("window", "an integer in [1, 1000]", window)
        if not (isinstance(max_pending, int) and not isinstance(max_pending, bool) and 1 <= max_pending <= 1000):
            raise ParameterError("max_pending", "an integer in [1, 1000]", max_pending)
        if not (isinstance(tag, int) and not isinstance(tag, bool) and 0 <= tag <= 999):
            raise ParameterError("tag", "an integer in [0, 999]", tag)
        self.window = window
        self.quantile = _num("quantile", quantile, 0.0, 1.0)
        self.timeout_s = _num("timeout_s", timeout_s, 1e-3, 60.0)
        self.max_age_s = _num("max_age_s", max_age_s, 1e-3, 3600.0)
        self.max_pending = max_pending
        self.tag = tag
        self.reset()

    def reset(self) -> None:
        """Nothing sent, nothing measured."""
        self._pending: dict[int, float] = {}      # ts1 -> the request's time (s)
        self._samples: list[float] = []           # the last round trips (s), oldest first
        self._last_answer_s = math.nan
        self._last_ts1 = -1
        self._value = math.nan                     # the quantile of _samples
        self.requests = self.answers = self.ignored = 0

    def request(self, t_s: float) -> int:
        """A request sent at ``t_s`` (the companion's clock, s): the ``ts1`` to send (ns, its last
        three digits the tag, unique). Requests older than ``timeout_s`` are forgotten."""
        self._expire(t_s)
        ts1 = int(t_s * 1e6) * 1000 + self.tag
        if ts1 <= self._last_ts1:
            ts1 = self._last_ts1 + 1000
        self._last_ts1 = ts1
        pending = self._pending
        if len(pending) >= self.max_pending:
            del pending[next(iter(pending))]       # the oldest
        pending[ts1] = t_s
        self.requests += 1
        return ts1

    def answer(self, ts1: int, t_s: float) -> float:
        """A TIMESYNC answer (``tc1 != 0``) with this ``ts1`` received at ``t_s``: its round trip
        (s), or nan if it answers no pending request of ours (ignored)."""
        sent = self._pending.pop(ts1, None)
        if sent is None or not (0.0 <= t_s - sent <= self.timeout_s):
            self.ignored += 1
            return math.nan
        r = t_s - sent
        s = self._samples
        s.append(r)
        if len(s) > self.window:
            del s[0]
        srt = sorted(s)
        x = self.quantile * (len(srt) - 1)          # linear interpolation between order statistics
        i = int(x)
        self._value = srt[i] if i + 1 >= len(srt) else srt[i] + (x - i) * (srt[i + 1] - srt[i])
        self._last_answer_s = t_s
        self.answers += 1
        return r

    def estimate(self, t_s: float) -> float:
        """The round trip (s) at ``t_s``: nan before the first answer and once none has come for
        ``max_age_s``."""
        if not (t_s - self._last_answer_s <= self.max_age_s):    # nan compares False
            return math.nan
        return self._value

    def _expire(self, t_s: float) -> None:
        pending = self._pending
        old = [k for k, sent in pending.items() if t_s - sent > self.timeout_s]
        for k in old:
            del pending[k]
