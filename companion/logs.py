"""Telemetry logs (``.tlog``): writing every frame, and reading them back robustly and fast.

Format (as MAVProxy and QGroundControl write it): each record is an 8-byte
big-endian unsigned timestamp in microseconds since the Unix epoch, followed by
one raw MAVLink 1 or 2 frame. pymavlink's ``mavlogfile`` and MAVProxy read it.

:class:`TlogWriter` writes each record with one ``write`` call and flushes it to
the operating system at once: at companion rates (tens to a few hundred
messages a second) that costs microseconds, and a process killed with SIGKILL
loses nothing it had written.

:func:`read_tlog` scans the file itself rather than through
``mavutil.recv_match``: it checks every frame's length and CRC, decodes only
the message types asked for, and resynchronises after damage. What it skips
is counted in :class:`TlogStats`:

* ``bad_frames``: frames whose CRC fails, and stretches of bytes that are no
  frame at all (garbage), each stretch counted once;
* ``skipped_bytes``: bytes in those;
* ``unknown_frames``: well-formed frames of message ids the dialect does not
  know (skipped by their length, their CRC cannot be checked);
* ``truncated``: 1 if the file ends inside a record;
* ``out_of_order``: records whose timestamp is earlier than the one before
  (kept: their frame is sound; the receipt time is what is out of order).
"""

from __future__ import annotations

import os
import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

from pymavlink.dialects.v20 import ardupilotmega as mavlink_dialect

try:  # pymavlink's own choice of CRC: the C implementation when installed.
    from fastcrc.crc16 import mcrf4xx as _mcrf4xx
except ImportError:  # pragma: no cover - fastcrc is a dependency
    _mcrf4xx = None

__all__ = [
    "TlogWriter", "TlogStats", "LogEntry", "LogFormatError", "read_tlog", "probe_tlog", "TLOG_SUFFIX",
]

TLOG_SUFFIX = ".tlog"
_STAMP = struct.Struct(">Q")
_MAGIC_V2, _MAGIC_V1 = 0xFD, 0xFE
_SIGNED = 0x01
_PROBE_BYTES = 65536


class LogFormatError(ValueError):
    """A file that is not a telemetry log at all."""


def _crc(data: bytes) -> int:
    if _mcrf4xx is not None:
        return _mcrf4xx(data)
    return mavlink_dialect.x25crc(data).crc  # pragma: no cover


class TlogWriter:
    """Append ``timestamp + frame`` records to a ``.tlog`` file.

    Parameters
    ----------
    path : path-like
        File to create (its folder is created too). An existing file is appended to.
    """

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh: BinaryIO | None = open(self.path, "ab", buffering=0)
        self.records = 0

    def write(self, frame: bytes, unix_time_s: float) -> None:
        """Write one raw MAVLink frame received or sent at ``unix_time_s``."""
        if self._fh is None:
            raise ValueError(f"{self.path}: log already closed")
        self._fh.write(_STAMP.pack(int(unix_time_s * 1e6)) + bytes(frame))
        self.records += 1

    def write_us(self, frame: bytes, timestamp_us: int) -> None:
        """Write one raw frame with its timestamp already in whole microseconds since the Unix epoch."""
        if self._fh is None:
            raise ValueError(f"{self.path}: log already closed")
        self._fh.write(_STAMP.pack(timestamp_us) + bytes(frame))
        self.records += 1

    def write_batch(self, records: list[tuple[bytes, int]]) -> None:
        """Write ``(frame, timestamp_us)`` records, in order, with one ``write`` call."""
        if self._fh is None:
            raise ValueError(f"{self.path}: log already closed")
        pack = _STAMP.pack
        self._fh.write(b"".join(pack(stamp) + bytes(frame) for frame, stamp in records))
        self.records += len(records)

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


@dataclass
class TlogStats:
    """What :func:`read_tlog` read and what it skipped (see the module docstring)."""

    bytes_total: int = 0
    records: int = 0
    decoded: int = 0
    bad_frames: int = 0
    skipped_bytes: int = 0
    unknown_frames: int = 0
    truncated: int = 0
    out_of_order: int = 0
    first_timestamp_us: int | None = None
    last_timestamp_us: int | None = None
    bytes_read: int = 0  # how far the reader has got (progress); the file size once it is done

    @property
    def duration_s(self) -> float:
        if self.first_timestamp_us is None or self.last_timestamp_us is None:
            return 0.0
        return max(0.0, (self.last_timestamp_us - self.first_timestamp_us) / 1e6)


@dataclass(frozen=True, slots=True)
class LogEntry:
    """One decoded message with its record timestamp (microseconds since the Unix epoch)."""

    timestamp_us: int
    message: Any


def _frame_at(buf: bytes, start: int, size: int) -> tuple[int, int] | None:
    """(frame length, message id) of a frame whose magic is at ``start``, or None if too short."""
    if start + 1 >= size:
        return None
    magic = buf[start]
    if magic == _MAGIC_V2:
        if start + 10 > size:
            return None
        length = 12 + buf[start + 1] + (13 if buf[start + 2] & _SIGNED else 0)
        msgid = buf[start + 7] | (buf[start + 8] << 8) | (buf[start + 9] << 16)
        return length, msgid
    if start + 6 > size:
        return None
    return 8 + buf[start + 1], buf[start + 5]


def _decoder(msgtype: Any, mav: Any) -> Any:
    """A decoder for one message type: direct unpacking where the type has no arrays or strings."""
    simple = all(n == 1 for n in msgtype.lengths) and not any(
        t.startswith("char") for t in msgtype.fieldtypes)
    if not simple:
        return lambda frame: mav.decode(bytearray(frame))
    unpack, size, orders = msgtype.unpacker.unpack, msgtype.unpacker.size, msgtype.orders
    header_cls, msgid = mavlink_dialect.MAVLink_header, msgtype.id

    def decode(frame: bytes) -> Any:
        v2 = frame[0] == _MAGIC_V2
        hlen = 10 if v2 else 6
        plen = frame[1]
        payload = frame[hlen:hlen + plen]
        if plen < size:  # MAVLink 2 truncates trailing zero bytes of the payload
            payload += bytes(size - plen)
        values = unpack(payload[:size])
        msg = msgtype(*[values[i] for i in orders])
        if v2:
            msg._header = header_cls(msgid, frame[2], frame[3], plen, frame[4], frame[5], frame[6])
        else:
            msg._header = header_cls(msgid, 0, 0, plen, frame[2], frame[3], frame[4])
        msg._msgbuf = bytearray(frame)
        return msg

    return decode


class _Scanner:
    def __init__(self, buf: bytes, wanted_ids: set[int] | None, stats: TlogStats) -> None:
        self.buf, self.size, self.stats = buf, len(buf), stats
        self.wanted_ids = wanted_ids
        self.mav = mavlink_dialect.MAVLink(None)
        self.mav.robust_parsing = True
        self.types = mavlink_dialect.mavlink_map
        self.decoders: dict[int, Any] = {}

    def _check(self, pos: int) -> tuple[int, int, bool] | None:
        """Validate the record at ``pos``: (record length, msgid, known id) or None if unsound."""
        buf, size = self.buf, self.size
        m = pos + 8
        if m + 10 > size:
            return None
        magic = buf[m]
        if magic == _MAGIC_V2:
            plen = buf[m + 1]
            end = m + 10 + plen
            length = 12 + plen + (13 if buf[m + 2] & _SIGNED else 0)
            msgid = buf[m + 7] | (buf[m + 8] << 8) | (buf[m + 9] << 16)
        elif magic == _MAGIC_V1:
            plen = buf[m + 1]
            end = m + 6 + plen
            length = 8 + plen
            msgid = buf[m + 5]
        else:
            return None
        if m + length > size:
            return None
        msgtype = self.types.get(msgid)
        if msgtype is None:
            return 8 + length, msgid, False
        if _crc(buf[m + 1:end] + bytes((msgtype.crc_extra,))) != buf[end] | (buf[end + 1] << 8):
            return None
        return 8 + length, msgid, True

    def _resync(self, pos: int) -> int:
        """First position after ``pos`` where a sound record with a known message id starts."""
        buf, size = self.buf, self.size
        candidate = pos + 1
        while candidate + 8 < size:
            hits = [h for h in (buf.find(b"\xfd", candidate + 8), buf.find(b"\xfe", candidate + 8)) if h >= 0]
            if not hits:
                return size
            start = min(hits) - 8
            checked = self._check(start)
            if checked is not None and checked[2]:
                return start
            candidate = start + 1
        return size

    def _looks_cut(self, pos: int) -> bool:
        """True if the record at ``pos`` is a frame whose declared length runs past the end."""
        m = pos + 8
        if m + 2 > self.size:
            return True
        if self.buf[m] not in (_MAGIC_V2, _MAGIC_V1):
            return False
        found = _frame_at(self.buf, m, self.size)
        return found is None or m + found[0] > self.size

    def __iter__(self) -> Iterator[LogEntry]:
        buf, size, stats = self.buf, self.size, self.stats
        wanted, decoders, check = self.wanted_ids, self.decoders, self._check
        unpack_stamp = _STAMP.unpack_from
        last_stamp = -1
        pos = 0
        while pos < size:
            if size - pos < 8 + 8:
                stats.truncated = 1
                stats.skipped_bytes += size - pos
                break
            checked = check(pos)
            if checked is None:
                # Damaged, or cut short: either the file ends here or it resumes later.
                nxt = self._resync(pos)
                if nxt >= size and self._looks_cut(pos):
                    stats.truncated = 1
                else:
                    stats.bad_frames += 1
                stats.skipped_bytes += nxt - pos
                pos = nxt
                continue
            length, msgid, known = checked
            stamp = unpack_stamp(buf, pos)[0]
            stats.records += 1
            if stats.first_timestamp_us is None:
                stats.first_timestamp_us = stamp
            if stamp < last_stamp:
                stats.out_of_order += 1
            else:
                last_stamp = stamp
                stats.last_timestamp_us = stamp
            if not known:
                stats.unknown_frames += 1
            elif wanted is None or msgid in wanted:
                decode = decoders.get(msgid)
                if decode is None:
                    decode = decoders[msgid] = _decoder(self.types[msgid], self.mav)
                try:
                    msg = decode(buf[pos + 8:pos + length])
                except (mavlink_dialect.MAVError, struct.error):
                    stats.bad_frames += 1
                else:
                    stats.decoded += 1
                    stats.bytes_read = pos
                    yield LogEntry(stamp, msg)
            pos += length
        stats.bytes_read = size


def _message_ids(types: Iterable[str]) -> set[int]:
    ids = set()
    by_name = {cls.msgname: msgid for msgid, cls in mavlink_dialect.mavlink_map.items()}
    for name in types:
        if name not in by_name:
            raise ValueError(f"unknown MAVLink message type {name!r}")
        ids.add(by_name[name])
    return ids


def read_tlog(path: str | os.PathLike, types: Iterable[str] | None = None,
              stats: TlogStats | None = None) -> Iterator[LogEntry]:
    """Iterate over the decoded messages of a ``.tlog`` file, in file order.

    Parameters
    ----------
    path : path-like
        The log.
    types : iterable of str, optional
        Message type names to decode (for example ``{"GLOBAL_POSITION_INT"}``);
        all known types when omitted. Other frames are still checked, only not decoded.
    stats : TlogStats, optional
        Filled in as the iteration proceeds.

    Raises
    ------
    LogFormatError
        At once, if the file holds no MAVLink record in its first 64 KiB.
    """
    path = Path(path)
    try:
        buf = path.read_bytes()
    except FileNotFoundError:
        raise LogFormatError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise LogFormatError(f"{path}: is a folder, not a telemetry log") from None
    stats = stats if stats is not None else TlogStats()
    stats.bytes_total = len(buf)
    scanner = _Scanner(buf, _message_ids(types) if types is not None else None, stats)
    _require_tlog_head(path, buf[:_PROBE_BYTES])
    return iter(scanner)


def _require_tlog_head(path: Path, head: bytes) -> None:
    probe = _Scanner(head, None, TlogStats())
    if not head or (probe._check(0) is None and probe._resync(0) >= len(head)):
        raise LogFormatError(
            f"{path}: not a telemetry log (.tlog): no timestamped MAVLink frame in its first "
            f"{len(head)} bytes"
        )


def probe_tlog(path: str | os.PathLike) -> None:
    """Raise :class:`LogFormatError` unless the first 64 KiB of ``path`` hold a tlog record.

    Reads no more than those bytes, so a caller can refuse a file that is no log at once.
    """
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            head = fh.read(_PROBE_BYTES)
    except FileNotFoundError:
        raise LogFormatError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise LogFormatError(f"{path}: is a folder, not a telemetry log") from None
    _require_tlog_head(path, head)
