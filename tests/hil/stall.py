"""A real-time flight test that fails after the machine stalled it is flown once more.

Why: a flight test checks what the service does with the vehicle. On a loaded machine the plant
(which stands in for an autopilot, a processor of its own) or MAVSDK's receiving side can be
descheduled for 0.2-1 s (seen: the plant's clock stood for 1.08 s under a load average of 12, at
nice -10, the CPU shared between the helpers' sessions). The service then rightly raises the
stale-telemetry failsafe, or tracks late, and the test's assertion fails for the machine's sake.

How a stall is told apart, on the plant's own clock: every telemetry message the service receives
carries the plant's ``time_boot_ms``, and the flight's tlog stamps its arrival. Between two
consecutive samples of a stream, a wait on the wall clock that the plant's stamps do not show
(the plant's clock stood, or its messages queued unread) is the machine; telemetry lost or
silenced on the link leaves a hole in the stamps as long as the wait (the plant ran on), and a
latency shifts both alike. A failed test whose flight logs show such a wait over ``STALL_S``
anywhere in the flight is run again, in a fresh directory, with a warning naming the stall; up
to ``RETRIES`` times as long as every failed flight was stalled (on a loaded machine one retry was
stalled again). The first failed flight without a stall stands, and so does the last retry's
failure: a test that fails without a stall fails at once, so this never hides a failure the
machine did not cause.
"""
from __future__ import annotations

import functools
import sys
import tempfile
import warnings
from pathlib import Path

STALL_S = 0.1          # the plant's own re-base threshold (hil/runner.py max_lag_s)
RETRIES = 3            # flights after the first, each only after a failed flight that stalled
_STREAMS = ("LOCAL_POSITION_NED", "ATTITUDE_QUATERNION")


def longest_stall_s(root: Path) -> tuple[float, str]:
    """The longest wait in the flight logs (``flight.tlog``) under ``root`` that the plant's stamps
    do not show, s, and where (the file, the stream, the plant time)."""
    from pymavlink import mavutil
    worst, where = 0.0, ""
    for tlog in sorted(Path(root).rglob("flight.tlog")):
        last: dict[str, tuple[float, float]] = {}
        m = mavutil.mavlink_connection(str(tlog))
        while (msg := m.recv_match(type=list(_STREAMS))) is not None:
            name, wall, stamp = msg.get_type(), float(msg._timestamp), msg.time_boot_ms / 1000.0
            if name in last:
                wall0, stamp0 = last[name]
                stall = (wall - wall0) - max(stamp - stamp0, 0.0)
                if stall > worst:
                    worst, where = stall, f"{tlog.parent.name} {name} at plant time {stamp0:.2f} s"
            last[name] = (wall, stamp)
    return worst, where


def again_after_a_stall(test):
    """Wrap a flight test (it takes ``tmp_path``): fly it again (at most RETRIES times) while it
    failed (an exception, not a skip) and the failed flight shows a stall over STALL_S."""
    @functools.wraps(test)
    def run(*args, **kwargs):
        tmp_path = kwargs.get("tmp_path")
        if tmp_path is None:
            return test(*args, **kwargs)
        where_now = tmp_path
        for attempt in range(1 + RETRIES):
            try:
                return test(*args, **dict(kwargs, tmp_path=where_now))
            except Exception:         # an assertion, or a step of the check that found nothing
                # this flight's logs only (the first flight's directory holds no retry yet)
                stall, where = longest_stall_s(where_now)
                if stall <= STALL_S or attempt == RETRIES:
                    raise
                note = (f"{test.__name__}: the machine stalled the flight for {stall:.2f} s "
                        f"({where}); flying it again ({attempt + 2} of {1 + RETRIES})")
                print(note, file=sys.stderr)
                warnings.warn(note, stacklevel=1)
                where_now = Path(tempfile.mkdtemp(prefix=f"again{attempt + 1}-", dir=tmp_path))
    return run
