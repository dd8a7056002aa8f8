"""The flight log: one directory per flight, named by its UTC start time, written as the flight goes.

- ``flight.csv``   one row per control step (header with units; ``companion.report.CsvLog``);
                   ``companion report DIR`` reads it. The control loop only queues each step's
                   record (:class:`RowWriter`); a thread of its own turns each record into its row
                   as it comes and flushes the file every quarter second, so that a crash (SIGKILL)
                   loses at most the last quarter second and a normal close loses nothing;
- ``events.jsonl`` one JSON object per line (modes, failsafes, warnings, MAVSDK log lines),
                   flushed every line;
- ``flight.tlog``  the MAVLink traffic as a tlog (8-byte big-endian UNIX time in microseconds,
                   then the MAVLink 2 packet), encoded with pymavlink's generated dialect from the
                   messages MAVSDK hands over (every message received from the vehicle, and every
                   message and command the service sends itself; MAVSDK's own housekeeping
                   traffic such as its heartbeat is not visible to it). Written by a thread,
                   flushed twice a second. The same thread fsyncs the tlog, flight.csv and
                   events.jsonl once a second (never the control loop), so that a battery pull
                   loses at most about a second of them;
- ``summary.json`` at the end (IAE per axis by eq. 22, RMS, maximum error, duration, failsafes),
                   written atomically (temp file + rename); ``meta.json`` at the start (inputs,
                   seed, versions); ``gains.yaml`` at the start: the gain file flown, as it was
                   (``companion replay`` uses it, so that a retuned preset does not change the
                   controller of an old flight).
"""
from __future__ import annotations

import datetime as _dt
import json
import math
import os
import queue
import struct
import threading
import time
from pathlib import Path
from typing import Any, Callable, Sequence

from companion.report import CsvLog
from companion.service.clock import monotonic_s


def utc_dirname(now: _dt.datetime | None = None) -> str:
    now = now or _dt.datetime.now(_dt.timezone.utc)
    return now.strftime("%Y%m%dT%H%M%S") + f".{now.microsecond // 1000:03d}Z"


def make_flight_dir(root: str | os.PathLike, now: _dt.datetime | None = None) -> Path:
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    base = utc_dirname(now)
    for i in range(100):
        d = root / (base if i == 0 else f"{base}-{i}")
        try:
            d.mkdir()
            return d
        except FileExistsError:
            continue
    raise FileExistsError(f"cannot make a new flight directory under {root}")


def _json_default(o):
    try:
        import numpy as np
        if isinstance(o, np.ndarray):
            return o.tolist()
        if isinstance(o, np.generic):
            return o.item()
    except ImportError:     # pragma: no cover
        pass
    if hasattr(o, "value"):
        return o.value
    return str(o)


def _finite_or_none(x):
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


class EventLog:
    """JSON lines, flushed each line; ``t_s`` is the service clock (monotonic) and ``utc`` wall time."""

    def __init__(self, path: Path, clock=monotonic_s):
        self.path = Path(path)
        self._f = open(self.path, "w", buffering=1, encoding="utf-8")
        self._clock = clock
        self._lock = threading.Lock()
        self.count = 0

    def write(self, kind: str, **fields: Any) -> dict:
        rec = {"t_s": round(self._clock(), 6),
               "utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="milliseconds"),
               "event": kind}
        rec.update({k: _finite_or_none(v) for k, v in fields.items()})
        line = json.dumps(rec, default=_json_default, allow_nan=False)
        with self._lock:
            if not self._f.closed:
                self._f.write(line + "\n")
                self._f.flush()
                self.count += 1
        return rec

    def close(self) -> None:
        with self._lock:
            if not self._f.closed:
                self._f.flush()
                os.fsync(self._f.fileno())
                self._f.close()


class TlogWriter:
    """MAVLink tlog from (direction, message_name, system_id, component_id, fields) tuples.

    ``put`` may be called from any thread (MAVSDK's callback threads); encoding and writing happen
    on the writer's own thread. Messages pymavlink cannot encode are counted, not fatal.
    """

    def __init__(self, path: Path, dialect: str = "common", flush_s: float = 0.5, fsync_s: float = 1.0):
        from pymavlink.dialects.v20 import ardupilotmega, common   # only the generated dialects
        self._mod = ardupilotmega if dialect == "ardupilotmega" else common
        self.path = Path(path)
        self._f = open(self.path, "wb")
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self._flush_s = flush_s
        self._fsync_s = fsync_s
        self._sync_fds: tuple[int, ...] = ()
        self._mavs: dict[tuple[int, int], Any] = {}
        self._by_name = {cls.msgname if hasattr(cls, "msgname") else cls.name: cls
                         for cls in self._mod.mavlink_map.values()}
        self.written = 0
        self.failed = 0
        self._thread = threading.Thread(target=self._run, name="companion-tlog", daemon=True)
        self._thread.start()

    def put(self, name: str, system_id: int, component_id: int, fields: "dict | str",
            t_unix_s: float | None = None) -> None:
        self._q.put((time.time() if t_unix_s is None else t_unix_s, name, system_id,
                     component_id, fields))

    def _mav(self, sysid: int, compid: int):
        key = (sysid, compid)
        m = self._mavs.get(key)
        if m is None:
            m = self._mod.MAVLink(None, srcSystem=sysid, srcComponent=compid)
            self._mavs[key] = m
        return m

    def _encode(self, name, sysid, compid, fields) -> bytes:
        if isinstance(fields, str):
            fields = json.loads(fields)
        cls = self._by_name[name]
        args = []
        for fname, ftype, alen in zip(cls.fieldnames, [cls.fieldtypes[cls.ordered_fieldnames.index(n)]
                                                        for n in cls.fieldnames],
                                      [cls.array_lengths[cls.ordered_fieldnames.index(n)]
                                       for n in cls.fieldnames]):
            v = fields.get(fname)
            if ftype == "char":
                v = (v or "").encode() if isinstance(v, str) else bytes(v or b"")
            elif alen:
                v = list(v) if v is not None else [0] * alen
                v = (v + [0] * alen)[:alen]
            elif v is None:
                v = 0
            args.append(v)
        msg = cls(*args)
        return msg.pack(self._mav(sysid, compid))

    def sync_also(self, *fds: int) -> None:
        """File descriptors (already flushed by their writers) to fsync with the tlog."""
        self._sync_fds = tuple(fds)

    def _fsync_all(self) -> None:
        for fd in (self._f.fileno(), *self._sync_fds):
            try:
                os.fsync(fd)
            except (OSError, ValueError):      # a full disk, a file closed meanwhile: not fatal
                pass

    def _run(self) -> None:
        last_flush = monotonic_s()
        last_sync = last_flush
        while True:
            try:
                item = self._q.get(timeout=self._flush_s)
            except queue.Empty:
                item = False
            if item is None:
                break
            if item:
                t, name, sysid, compid, fields = item
                try:
                    pkt = self._encode(name, sysid, compid, fields)
                    self._f.write(struct.pack(">Q", int(t * 1e6)) + pkt)
                    self.written += 1
                except Exception:       # an unknown message or a field pymavlink refuses
                    self.failed += 1
            now = monotonic_s()
            if now - last_flush >= self._flush_s:
                try:
                    self._f.flush()
                except OSError:
                    pass
                last_flush = now
            if now - last_sync >= self._fsync_s:
                self._fsync_all()
                last_sync = now
        self._f.flush()
        os.fsync(self._f.fileno())
        self._f.close()

    def close(self, timeout_s: float = 1.0) -> None:
        if self._thread.is_alive():
            self._q.put(None)
            self._thread.join(timeout_s)


class RowWriter:
    """flight.csv's rows off the control loop: ``put(record, to_values)`` queues one step's record
    (any thread; a ``SimpleQueue`` put, no formatting, no I/O); the writer thread takes each
    record as it comes, turns it into values with ``to_values``, writes it into the file's buffer,
    and flushes the file every ``flush_s``. ``close()`` writes what is queued, then stops. The
    first failure (ENOSPC) stops the writing and is handed to ``on_error(exc)`` once (on the
    writer thread); later records are dropped.

    One row at a time, not a batch per flush: the loop queues a step's record after its send, so
    the row is made while the loop waits for its next tick, and the thread holds the GIL for one
    row (tens of microseconds) before it blocks on the queue again. A quarter second's batch (62
    rows at 250 Hz) held it for milliseconds, and every tick that fell in the batch waited for
    the GIL at each of its system calls (the switch interval, 0.5 ms, each time)."""

    _STOP = object()

    def __init__(self, csv: CsvLog, flush_s: float = 0.25):
        self._csv = csv
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self._flush_s = flush_s
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self.on_error: Callable[[BaseException], None] | None = None
        self.failed = False
        self.written = 0
        self._thread = threading.Thread(target=self._run, name="companion-rows", daemon=True)
        self._thread.start()

    def put(self, record, to_values: Callable[[Any], Sequence]) -> None:
        self._q.put((record, to_values))

    def _failed(self, exc: BaseException) -> None:
        self.failed = True
        if self.on_error is not None:
            try:
                self.on_error(exc)
            except Exception:
                pass

    def _write(self, batch: list, flush: bool) -> None:
        """``batch``'s rows into the file (under the lock); a failure is never raised."""
        if self.failed:
            return
        try:
            if batch:
                self._csv.write_rows([to_values(rec) for rec, to_values in batch], flush=flush)
                self.written += len(batch)
            elif flush:
                self._csv.flush()
        except Exception as exc:        # a full disk, a closed file: never raised to the loop
            self._failed(exc)

    def flush(self) -> None:
        """Write what is queued now, and flush the file (on the caller's thread)."""
        with self._lock:
            batch = []
            while True:
                try:
                    item = self._q.get_nowait()
                except queue.Empty:
                    break
                if item is not self._STOP:
                    batch.append(item)
            self._write(batch, flush=True)

    def _run(self) -> None:
        next_flush = monotonic_s() + self._flush_s
        while not self._stop.is_set():
            try:
                item = self._q.get(timeout=max(0.0, next_flush - monotonic_s()))
            except queue.Empty:
                item = None
            if item is self._STOP:
                break
            with self._lock:
                if item is not None:
                    self._write([item], flush=False)
                if monotonic_s() >= next_flush:
                    self._write([], flush=True)
                    next_flush = monotonic_s() + self._flush_s
        self.flush()

    def close(self, timeout_s: float = 5.0) -> None:
        if self._thread.is_alive():
            self._stop.set()
            self._q.put(self._STOP)
            self._thread.join(timeout_s)
        self.flush()


class FlightLog:
    """The four files of one flight."""

    def __init__(self, root: str | os.PathLike, columns: Sequence[str], dialect: str = "common",
                 now: _dt.datetime | None = None, clock: Callable[[], float] = monotonic_s):
        self.dir = make_flight_dir(root, now)
        self.csv = CsvLog(self.dir / "flight.csv", columns)    # companion.report's
        self.rows = RowWriter(self.csv)          # the service's rows, written by their own thread
        # events are stamped from any thread (MAVSDK's log lines too): a thread-safe time function
        # on the service's clock (real monotonic time, or clock.stamper() of a virtual one)
        self.events = EventLog(self.dir / "events.jsonl", clock)
        self.tlog = TlogWriter(self.dir / "flight.tlog", dialect)
        self.tlog.sync_also(self.csv._file.fileno(), self.events._f.fileno())
        self.closed = False

    def write_json(self, name: str, data: dict) -> Path:
        return self.write_text(name, json.dumps(data, indent=2, default=_json_default,
                                                allow_nan=False) + "\n")

    def write_text(self, name: str, text: str) -> Path:
        """``name`` in the flight's directory, written atomically (temp file, fsync, rename)."""
        path = self.dir / name
        tmp = path.with_suffix(path.suffix + ".tmp")
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
        return path

    def close(self, tlog_timeout_s: float = 1.0) -> None:
        if self.closed:
            return
        self.closed = True
        self.rows.close()                    # every queued row written before anything closes
        self.tlog.close(tlog_timeout_s)      # then the tlog: its thread fsyncs the other two
        self.csv.close()
        self.events.close()
