"""The operator gate: the flight-attempt marker (no equation of the paper).

A service that arms on its own is a hazard once systemd restarts it. So the marker is written,
and fsynced, before the arm command goes out (no marker written: no arm), and removed only after
a flight that ended with exit 0 after a landing with the vehicle disarmed. While it exists, the
service refuses to arm (:class:`RefusedAttempt`, exit 6) until the operator clears it
(``companion fly --clear-attempt``).
"""
from __future__ import annotations

import json
import os
import time
from pathlib import Path

from companion.service.link import LinkError

ATTEMPT_MARKER_NAME = "flight-attempt"
DEFAULT_STATE_DIR = "/var/lib/companion"


def attempt_marker_path(args, for_clearing: bool = False) -> str | None:
    """--attempt-marker, else $STATE_DIRECTORY/flight-attempt (systemd's StateDirectory=), else
    none for a flight (a desk flight keeps no marker) and /var/lib/companion's for clearing."""
    if getattr(args, "attempt_marker", None):
        return args.attempt_marker
    state = os.environ.get("STATE_DIRECTORY", "").split(":")[0]
    if state:
        return str(Path(state) / ATTEMPT_MARKER_NAME)
    return str(Path(DEFAULT_STATE_DIR) / ATTEMPT_MARKER_NAME) if for_clearing else None


class RefusedAttempt(LinkError):
    """An earlier flight attempt left its marker: the service does not arm until it is cleared."""


class AttemptMarker:
    def __init__(self, path: str | None):
        self.path = Path(path) if path else None    # None: no marker kept (a desk flight)
        self.written = False

    def write(self, wall_s: float, log_dir: str | None) -> bool:
        """Refuse (:class:`RefusedAttempt`) if an earlier attempt left its marker; else write ours,
        durably. Returns whether a marker was written (LinkError if it could not be)."""
        marker = self.path
        if marker is None:
            return False
        if marker.exists():
            try:
                before = marker.read_text(errors="replace").strip()
            except OSError as exc:
                before = f"unreadable: {exc}"
            raise RefusedAttempt(
                f"an earlier flight attempt did not end with a clean landing ({marker}: {before}); "
                "check the vehicle, then clear it with `companion fly --clear-attempt` (or delete "
                "the file) before the service may arm again")
        info = {"pid": os.getpid(), "utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(wall_s)),
                "log_dir": log_dir}
        try:
            marker.parent.mkdir(parents=True, exist_ok=True)
            with open(marker, "w") as fh:
                fh.write(json.dumps(info) + "\n")
                fh.flush()
                os.fsync(fh.fileno())
        except OSError as exc:
            raise LinkError(f"cannot write the flight-attempt marker {marker} ({exc}): not arming") from None
        self.written = True
        return True

    def clear(self) -> str | None:
        """Remove the marker this flight wrote; returns an error text if that failed."""
        if not self.written:
            return None
        try:
            self.path.unlink()
        except OSError as exc:
            return str(exc)
        self.written = False
        return None
