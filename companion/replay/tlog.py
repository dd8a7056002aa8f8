"""Reading a flight's ``flight.tlog`` (no equation of the paper: this is the log format).

A tlog is a sequence of records: an 8-byte big-endian UNIX time in microseconds, then one MAVLink
packet (v2: magic 0xFD, v1: 0xFE). :func:`read_tlog` frames the records itself, so that it knows
the byte offset of each one, and hands every packet to pymavlink's parser (``MAVLink.decode``, the
generated ``ardupilotmega`` dialect, a superset of ``common``), which checks its CRC. A file that
breaks (cut mid-record, a bad magic byte, a bad CRC, a time stamp that cannot be a tlog's) raises
:class:`TlogError` with the file and the byte offset where the record that breaks starts.
"""
from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path

MAGIC_V2 = 0xFD
MAGIC_V1 = 0xFE
# a tlog's time stamps are UNIX microseconds: between 2001 and 2100
_T_MIN_US = 1_000_000_000 * 1_000_000
_T_MAX_US = 4_102_444_800 * 1_000_000


class TlogError(ValueError):
    """The file is not a readable tlog; ``offset`` is the byte where it breaks (None: the file)."""

    def __init__(self, path, offset: int | None, what: str):
        self.path = str(path)
        self.offset = offset
        self.what = what
        where = f" at byte {offset}" if offset is not None else ""
        super().__init__(f"{self.path}: {what}{where}")


@dataclass(frozen=True)
class TlogMessage:
    t_unix_s: float      # the record's time stamp (the companion's wall clock when it was logged)
    offset: int          # byte offset of the record in the file
    name: str            # MAVLink message name, e.g. "LOCAL_POSITION_NED"
    sysid: int
    compid: int
    fields: dict         # field name -> value, as pymavlink decodes it


def _packet_length(buf: bytes, pos: int) -> int | None:
    """Length of the MAVLink packet starting at ``pos`` (None: not a packet start)."""
    magic = buf[pos]
    if magic == MAGIC_V2:
        if pos + 3 > len(buf):
            return -1
        payload = buf[pos + 1]
        incompat = buf[pos + 2]
        return 10 + payload + 2 + (13 if incompat & 0x01 else 0)
    if magic == MAGIC_V1:
        if pos + 2 > len(buf):
            return -1
        return 6 + buf[pos + 1] + 2
    return None


def read_tlog(path) -> list[TlogMessage]:
    """Every message of the tlog at ``path``, in file order. Raises TlogError (see the module)."""
    from pymavlink.dialects.v20 import ardupilotmega as dialect

    path = Path(path)
    try:
        buf = path.read_bytes()
    except OSError as exc:
        raise TlogError(path, None, f"cannot read ({exc.strerror or exc})") from None
    if not buf:
        raise TlogError(path, None, "empty file, not a tlog")
    mav = dialect.MAVLink(None)
    mav.robust_parsing = False
    out: list[TlogMessage] = []
    pos = 0
    n = len(buf)
    while pos < n:
        if pos + 9 > n:
            raise TlogError(path, pos, f"truncated: a record starts with {n - pos} bytes left")
        (t_us,) = struct.unpack_from(">Q", buf, pos)
        if not _T_MIN_US <= t_us <= _T_MAX_US:
            what = "not a tlog (no time stamp)" if pos == 0 else "corrupt record (bad time stamp)"
            raise TlogError(path, pos, what)
        length = _packet_length(buf, pos + 8)
        if length is None:
            what = "not a tlog (no MAVLink packet)" if pos == 0 else "corrupt record (no MAVLink packet)"
            raise TlogError(path, pos, what)
        if length < 0 or pos + 8 + length > n:
            raise TlogError(path, pos, f"truncated: a record of {8 + max(length, 0)} bytes starts "
                                       f"with {n - pos} bytes left")
        pkt = bytearray(buf[pos + 8:pos + 8 + length])
        try:
            msg = mav.decode(pkt)
        except Exception as exc:        # pymavlink's MAVError: bad CRC, unknown message, bad length
            text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise TlogError(path, pos, f"corrupt record ({text})") from None
        name = msg.get_type()
        if name != "BAD_DATA":
            fields = msg.to_dict()
            fields.pop("mavpackettype", None)
            out.append(TlogMessage(t_us / 1e6, pos, name, msg.get_srcSystem(),
                                   msg.get_srcComponent(), fields))
        pos += 8 + length
    return out
