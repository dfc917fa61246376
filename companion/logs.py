"""Telemetry logs (``.tlog``): writing every frame, and reading them back robustly and fast.

Format (as MAVProxy and QGroundControl write it): each record is an 8-byte
big-endian unsigned timestamp in microseconds since the Unix epoch, followed by
one raw MAVLink 1 or 2 frame. pymavlink's ``mavlogfile`` and MAVProxy read it.

:class:`TlogWriter` writes each record with one ``write`` call and flushes it to
the operating system at once: at companion rates (tens to a few hundred
messages a second) that costs microseconds, and a process killed with SIGKILL
loses nothing it had written.

:func:`scan_tlog` indexes a log without ``mavutil.recv_match``: it checks every
frame's length and CRC and resynchronises after damage, and gives the sound
records as numpy arrays (:class:`TlogIndex`: offsets, timestamps, message ids,
sources), from which any selection of them is decoded. :func:`read_tlog` is
that scan followed by the decoding of the message types asked for. What the
scan skips is counted in :class:`TlogStats`:

* ``bad_frames``: frames whose CRC fails, and stretches of bytes that are no
  frame at all (garbage), each stretch counted once;
* ``skipped_bytes``: bytes in those;
* ``unknown_frames``: well-formed frames of message ids the dialect does not
  know (skipped by their length, their CRC cannot be checked);
* ``truncated``: 1 if the file ends inside a record;
* ``out_of_order``: records whose timestamp is earlier than the one before
  (kept: their frame is sound; the receipt time is what is out of order).

:func:`read_tlog` fills its stats as the iteration proceeds: the scan's counts
as soon as it starts (the scan is done then), ``decoded`` and ``bytes_read`` a
batch of a few dozen messages at a time.

Speed. The record boundaries are chained by a lean loop (each record's length is
in its frame header); everything else is vectorised over all records: the
fields, the CRCs (numpy, table-driven, two bytes per look-up) and the unpacking
of the payloads, a message type at a time through a numpy structured dtype. The
messages are genuine instances of the dialect's classes, equal attribute for
attribute to what ``MAVLink.decode`` returns, made without the cost of their
``__init__`` (see ``_Decoder``). Damage is the rare case: at each unsound record
the record-by-record checks (``_Scanner``) count it and find where sound records
resume, and the vectorised scan goes on from there, so that both agree on what
is sound by construction.
"""

from __future__ import annotations

import itertools
import keyword
import operator
import os
import random
import re
import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from pymavlink.dialects.v20 import ardupilotmega as mavlink_dialect

try:  # pymavlink's own choice of CRC: the C implementation when installed.
    from fastcrc.crc16 import mcrf4xx as _mcrf4xx
except ImportError:  # pragma: no cover - fastcrc is a dependency
    _mcrf4xx = None

__all__ = [
    "TlogWriter", "TlogStats", "LogEntry", "LogFormatError", "TlogIndex", "read_tlog", "scan_tlog",
    "probe_tlog", "TLOG_SUFFIX",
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
    """What :func:`read_tlog` (or :func:`scan_tlog`) read and what it skipped (see the module docstring)."""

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


# ----------------------------------------------------------------------------------------------------
# The scalar checks: the one definition of a sound record and of resynchronisation
# ----------------------------------------------------------------------------------------------------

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


class _Scanner:
    """Checks one record position at a time: the definition of a sound record and of resynchronisation.

    The vectorised scan accepts exactly the records :meth:`_check` accepts, and hands over to
    :meth:`_skip` at each one it does not (damage is rare, so this path may be slow).
    """

    def __init__(self, buf: bytes, stats: TlogStats) -> None:
        self.buf, self.size, self.stats = buf, len(buf), stats
        self.types = mavlink_dialect.mavlink_map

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

    def _skip(self, pos: int) -> int:
        """Count the damage of the unsound record at ``pos``; return where sound records resume.

        A tail too short for any record, or a frame that runs past the end with nothing sound after it,
        is the truncation; anything else is one stretch of bad bytes up to the next sound known record.
        """
        size, stats = self.size, self.stats
        if size - pos < 8 + 8:
            stats.truncated = 1
            stats.skipped_bytes += size - pos
            return size
        nxt = self._resync(pos)
        if nxt >= size and self._looks_cut(pos):
            stats.truncated = 1
        else:
            stats.bad_frames += 1
        stats.skipped_bytes += nxt - pos
        return nxt


# ----------------------------------------------------------------------------------------------------
# The vectorised scan
# ----------------------------------------------------------------------------------------------------

def _crc_tables() -> tuple[np.ndarray, np.ndarray]:
    """Tables of CRC-16/MCRF4XX: one byte at a time, and two bytes (one little-endian word) at a time.

    One byte: ``crc = (crc >> 8) ^ T8[(crc ^ byte) & 0xFF]`` (MAVLink's ``crc_accumulate`` folded into a
    table). The register is 16 bits wide, so two bytes ``w = b0 | b1 << 8`` give a state that depends on
    ``crc ^ w`` alone: ``crc = T16[crc ^ w]`` with ``T16[x]`` two byte steps over zeros from ``x``.
    """
    i = np.arange(256, dtype=np.intp)
    tmp = (i ^ (i << 4)) & 0xFF
    t8 = ((tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF
    x = np.arange(65536, dtype=np.intp)
    s = (x >> 8) ^ t8[x & 0xFF]
    t16 = (s >> 8) ^ t8[s & 0xFF]
    return t8.astype(np.uint16), t16.astype(np.uint16)


_CRC_T8, _CRC_T16 = _crc_tables()
_MAX_ID = max(mavlink_dialect.mavlink_map)
# Indexed by min(msgid, _MAX_ID + 1): the last entry stands for every id beyond the dialect's.
_KNOWN_ID = np.zeros(_MAX_ID + 2, dtype=bool)
_CRC_EXTRA = np.zeros(_MAX_ID + 2, dtype=np.uint16)
for _id, _cls in mavlink_dialect.mavlink_map.items():
    _KNOWN_ID[_id] = True
    _CRC_EXTRA[_id] = _cls.crc_extra
del _id, _cls
_SIGNATURE = tuple(13 if flags & _SIGNED else 0 for flags in range(256))  # by incompat_flags

_BLOCK_BYTES = 1 << 22  # bytes chained and checked per block: bounds the temporaries of the CRC matrices
_SPAN = 8192            # records whose decoding is prepared at once (numpy, a message type at a time)
_BATCH = 64             # records whose messages are made at once (see TlogIndex._batches)


def _frame_crcs(buf: bytes | bytearray, start: np.ndarray, count: np.ndarray,
                extra: np.ndarray) -> np.ndarray:
    """CRC-16/MCRF4XX of ``buf[start:start + count] + bytes([extra])`` for many byte ranges at once.

    The checksum MAVLink puts after every frame, with ``start`` one past the magic byte, ``count`` the
    header and payload bytes after it and ``extra`` the message type's CRC extra byte.

    Parameters
    ----------
    buf : bytes or bytearray
        The bytes the ranges are in.
    start, count, extra : ndarray of int
        One entry per range (``extra`` in 0..255).

    Returns
    -------
    ndarray of uint16
        The CRCs, in the order of ``start``.

    Notes
    -----
    The ranges are grouped by length and by the parity of their start, so that each group is one matrix of
    little-endian words read from a view of ``buf`` (at byte 0 for even starts, at byte 1 for odd ones),
    and the CRC runs over its columns, two bytes per table look-up, in place.
    """
    start = np.asarray(start, dtype=np.intp)
    count = np.asarray(count, dtype=np.intp)
    extra = np.asarray(extra).astype(np.uint16)
    out = np.empty(len(start), dtype=np.uint16)
    if not len(start):
        return out
    u8 = np.frombuffer(buf, dtype=np.uint8)
    size = len(u8)
    words = (np.frombuffer(buf, dtype="<u2", count=size // 2),
             np.frombuffer(buf, dtype="<u2", offset=1, count=(size - 1) // 2) if size >= 3 else None)
    key = (count * 2 + (start & 1)).astype(np.uint16)  # small keys: numpy's stable sort is a radix sort
    order = np.argsort(key, kind="stable")
    sorted_key = key[order]
    cuts = (np.flatnonzero(sorted_key[1:] != sorted_key[:-1]) + 1).tolist()
    t8, t16 = _CRC_T8, _CRC_T16
    for a, b in zip([0, *cuts], [*cuts, len(order)]):
        rows = order[a:b]
        n, odd = divmod(int(sorted_key[a]), 2)
        st = start[rows]
        crc = np.full(b - a, 0xFFFF, dtype=np.uint16)
        if n >= 2:
            # One row of words per range (a copy of whole rows), turned so that each column is contiguous.
            matrix = sliding_window_view(words[odd], n // 2)[st >> 1].T.copy()
            for column in matrix:
                np.bitwise_xor(crc, column, out=crc)
                t16.take(crc, out=crc)
        if n & 1:
            crc = (crc >> 8) ^ t8[(crc ^ u8[st + (n - 1)]) & 0xFF]
        out[rows] = (crc >> 8) ^ t8[(crc ^ extra[rows]) & 0xFF]
    return out


def _chain(buf: bytes, pos: int, size: int) -> tuple[list[int], int]:
    """Starts of the structurally sound records from ``pos`` on, each where the one before ends.

    Structurally sound as :meth:`_Scanner._check` has it before the CRC: a magic byte, the ten header
    bytes it reads and the whole frame inside the file. Stops at the first other one, or after about
    :data:`_BLOCK_BYTES`; returns the starts and where it stopped. This loop is the one part of the scan
    that is not vectorised (each record's start comes from the one before), so it does the least it can.
    """
    out: list[int] = []
    append = out.append
    signature = _SIGNATURE
    last = min(size - 18, pos + _BLOCK_BYTES)
    while pos <= last:
        magic = buf[pos + 8]
        if magic == 0xFD:
            append(pos)
            pos += 20 + buf[pos + 9] + signature[buf[pos + 10]]
        elif magic == 0xFE:
            append(pos)
            pos += 16 + buf[pos + 9]
        else:
            break
    if pos > size:  # only the last frame can run past the end (the loop stops after it): not sound
        pos = out.pop()
    return out, pos


def _block_fields(buf: bytes, u8: np.ndarray, offset: np.ndarray,
                  stop: int) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Fields of chained records (see :func:`_chain`) and which of them are sound (CRC good or id unknown)."""
    m = offset + 8
    head = _rows_of(u8, offset, 18)  # timestamp and the ten frame bytes _Scanner._check reads
    v2 = head[:, 8] == _MAGIC_V2
    plen = head[:, 9].astype(np.intp)
    if v2.all():
        hlen = 10
        msgid = head[:, 15].astype(np.uint32) | (head[:, 16].astype(np.uint32) << 8) | (
            head[:, 17].astype(np.uint32) << 16)
        sysid, compid = head[:, 13], head[:, 14]
    else:
        hlen = np.where(v2, 10, 6)
        msgid = np.where(v2, head[:, 15].astype(np.uint32) | (head[:, 16].astype(np.uint32) << 8) | (
            head[:, 17].astype(np.uint32) << 16), head[:, 13])
        sysid, compid = np.where(v2, head[:, 13], head[:, 11]), np.where(v2, head[:, 14], head[:, 12])
    lookup = np.minimum(msgid, _MAX_ID + 1)
    known = _KNOWN_ID[lookup]
    end = m + hlen + plen
    received = u8[end].astype(np.uint16) | (u8[end + 1].astype(np.uint16) << 8)
    count = hlen + plen - 1
    if known.all():
        sound = _frame_crcs(buf, m + 1, count, _CRC_EXTRA[lookup]) == received
    else:
        sound = ~known
        k = np.flatnonzero(known)
        sound[k] = _frame_crcs(buf, m[k] + 1, count[k], _CRC_EXTRA[lookup[k]]) == received[k]
    fields = {
        "offset": offset,
        "length": np.diff(offset, append=stop).astype(np.int32),
        "timestamp_us": np.ascontiguousarray(head[:, :8]).view(">u8").reshape(-1).astype(np.uint64),
        "msgid": msgid,
        "sysid": np.ascontiguousarray(sysid),
        "compid": np.ascontiguousarray(compid),
        "known": known,
    }
    return fields, sound


def _index(buf: bytes) -> TlogIndex:
    """The :class:`TlogIndex` of a log's bytes (no check that they are a log: see :func:`scan_tlog`)."""
    size = len(buf)
    stats = TlogStats(bytes_total=size)
    scanner = _Scanner(buf, stats)
    u8 = np.frombuffer(buf, dtype=np.uint8)
    parts: list[dict[str, np.ndarray]] = []
    pos = 0
    while pos < size:
        starts, stop = _chain(buf, pos, size)
        if not starts:
            # The record at pos is unsound: the scalar reader counts the damage and finds where sound
            # records resume. (If the scalar check finds it sound after all, it is taken as one record.)
            checked = scanner._check(pos) if size - pos >= 16 else None
            if checked is None:
                pos = scanner._skip(pos)
                continue
            starts, stop = [pos], pos + checked[0]
        offset = np.array(starts, dtype=np.int64)
        fields, sound = _block_fields(buf, u8, offset, stop)
        first = 0
        pos = stop
        for bad in np.flatnonzero(~sound).tolist():
            if bad < first:  # inside a stretch the resynchronisation skipped
                continue
            parts.append({k: v[first:bad] for k, v in fields.items()})
            nxt = scanner._skip(int(offset[bad]))
            # Where the scalar reader resumes on a chained record, the chain from there is this one.
            resume = int(np.searchsorted(offset, nxt))
            if resume < len(offset) and offset[resume] == nxt:
                first = resume
            else:
                first = -1
                pos = nxt
                break
        if first >= 0:
            parts.append({k: v[first:] for k, v in fields.items()} if first else fields)
    columns = {k: np.concatenate([p[k] for p in parts]) if parts else np.empty(0, dtype=t)
               for k, t in (("offset", np.int64), ("length", np.int32), ("timestamp_us", np.uint64),
                            ("msgid", np.uint32), ("sysid", np.uint8), ("compid", np.uint8), ("known", bool))}
    n = len(columns["offset"])
    stats.records = n
    stats.unknown_frames = n - int(np.count_nonzero(columns["known"]))
    stamps = columns["timestamp_us"]
    if n:
        # A record is out of order if its stamp is below the latest in-order one, the running maximum.
        peak = np.maximum.accumulate(stamps)
        stats.out_of_order = int(np.count_nonzero(stamps[1:] < peak[:-1]))
        stats.first_timestamp_us = int(stamps[0])
        stats.last_timestamp_us = int(peak[-1])
    stats.bytes_read = size
    return TlogIndex(buf, stats, **columns)


# ----------------------------------------------------------------------------------------------------
# Decoding: genuine pymavlink messages, built a message type at a time
# ----------------------------------------------------------------------------------------------------

_STRUCT_TO_NUMPY = {"b": "i1", "B": "u1", "h": "<i2", "H": "<u2", "i": "<i4", "I": "<u4",
                    "q": "<i8", "Q": "<u8", "f": "<f4", "d": "<f8"}
_TOKEN = re.compile(r"(\d*)([a-zA-Z?])")
_PER_RECORD = ("_header", "_payload", "_msgbuf", "_crc")
# Per record, before the payload fields: timestamp, frame start and end in the file, payload end in the
# frame, CRC, and the header fields (incompat flags, compat flags, payload length, seq, system, component).
_META = ("t", "a", "b", "p", "c", "fi", "fc", "ml", "sq", "ss", "sc")


def _payload_dtype(msgtype: Any) -> tuple[np.dtype, list[tuple[str, bool]]] | None:
    """numpy dtype of the payload (wire order) and its fields as (name, is a char array), or None."""
    fmt = msgtype.unpacker.format
    fmt = fmt.decode() if isinstance(fmt, bytes) else fmt
    tokens = _TOKEN.findall(fmt[1:])
    names = list(msgtype.ordered_fieldnames)
    if fmt[:1] != "<" or "".join(a + b for a, b in tokens) != fmt[1:] or len(tokens) != len(names):
        return None
    fields, spec = [], []
    for name, (count, code) in zip(names, tokens):
        n = int(count) if count else 1
        if code == "s":
            fields.append((name, f"S{n}"))  # numpy drops the trailing NULs of S items: pymavlink's rstrip
        elif code in _STRUCT_TO_NUMPY:
            fields.append((name, _STRUCT_TO_NUMPY[code]) if n == 1 else (name, _STRUCT_TO_NUMPY[code], (n,)))
        else:
            return None
        spec.append((name, code == "s"))
    dtype = np.dtype(fields)
    if dtype.itemsize != msgtype.unpacker.size:
        return None
    return dtype, spec


def _builder_source(msgid: int, keys: list[str], header_keys: list[str], spec: list[tuple[str, bool]],
                    constants: dict[str, str], copy_slice: bool) -> str:
    """Source of a function that makes the next ``n`` LogEntry objects of one message type.

    ``records`` is an iterator over tuples of per-record values (:data:`_META`, then the payload fields),
    left where the last call stopped. Objects are made by ``object.__new__`` and given their attributes one by
    one in the order of ``keys`` (those of a message ``MAVLink.decode`` made, in its order): what their
    ``__init__`` does, at a fraction of the cost. ``constants`` holds the expression of each attribute
    that is the same in every message of the type.
    """
    values = [f"v{i}" for i in range(len(spec))]
    per_header = {"mlen": "ml", "seq": "sq", "srcSystem": "ss", "srcComponent": "sc", "msgId": str(msgid),
                  "incompat_flags": "fi", "compat_flags": "fc"}
    per_message = {"_header": "h", "_payload": "mb[6:p]", "_msgbuf": "mb", "_crc": "c"}
    for (name, is_char), v in zip(spec, values):
        if is_char:  # what pymavlink's generated __init__ does with a char array
            per_message[f"_{name}_raw"] = v
            per_message[name] = f"{v}.split(b'\\x00', 1)[0].decode('ascii', errors='replace')"
        else:
            per_message[name] = v
    lines = [
        "def build(data, n, records):",
        "    entries = list(map(new, repeat(entry, n)))",
        # zip stops at the end of entries before it takes anything more from records.
        f"    for e, o, h, ({', '.join(list(_META) + values)},) in zip("
        "entries, map(new, repeat(cls, n)), map(new, repeat(header, n)), records):",
    ]
    lines += [f"        h.{key} = {per_header[key]}" for key in header_keys]
    lines.append("        mb = bytearray(data[a:b])" if copy_slice else "        mb = data[a:b]")
    lines += [f"        o.{key} = {per_message.get(key) or constants[key]}" for key in keys]
    lines += ["        set_stamp(e, t)", "        set_message(e, o)", "    return entries"]
    return "\n".join(lines) + "\n"


def _rows_of(u8: np.ndarray, start: np.ndarray, width: int) -> np.ndarray:
    """The ``width`` bytes from each of ``start`` as a new (len(start), width) array; zeros past the end."""
    if len(start) and int(start.max()) + width <= len(u8):
        return sliding_window_view(u8, width)[start]  # whole rows at once, no index matrix
    at = start[:, None] + np.arange(width)
    return np.where(at < len(u8), u8.take(at, mode="clip"), 0).astype(np.uint8)


class _Decoder:
    """Decodes the records of one message type into the objects ``MAVLink.decode`` returns.

    ``MAVLink.decode`` spends most of its time in the message's ``__init__`` and in per-field Python work.
    Here the payloads of many records are unpacked at once through a numpy structured dtype (the zero
    padding of MAVLink 2's truncated payloads included) into lists of Python values, and each message
    is an ``object.__new__`` of the message class given the attributes a decoded one has, in the same
    order, of the same types. Whether that holds for the type is checked once against ``MAVLink.decode``
    on synthetic frames (MAVLink 2 whole and truncated, MAVLink 1); a type that fails the check, or
    whose payload numpy cannot describe, is decoded by ``MAVLink.decode`` frame by frame.
    """

    def __init__(self, msgtype: Any) -> None:
        self.msgtype = msgtype
        self.parser = mavlink_dialect.MAVLink(None)
        self.parser.robust_parsing = True
        self.builders: dict[bool, Any] = {}
        self.refused = 0  # frames MAVLink.decode refused, all calls of the builder together
        described = _payload_dtype(msgtype)
        self.vectorised = described is not None
        if self.vectorised:
            self.dtype, self.spec = described
            self.vectorised = self._matches_pymavlink()

    def columns(self, index: TlogIndex, rows: np.ndarray) -> list[list[Any]]:
        """Per-record values of the records ``rows`` of ``index`` (all of this type), for :meth:`builder`."""
        start = index.offset[rows] + 8
        stamps, end = index.timestamp_us[rows].tolist(), (start + index.length[rows] - 8).tolist()
        if not self.vectorised:
            return [stamps, start.tolist(), end]
        u8 = index._u8
        head = _rows_of(u8, start, 10)  # the frame headers (MAVLink 1's is 6 bytes, the rest is payload)
        plen = head[:, 1].astype(np.intp)
        v2 = head[:, 0] == _MAGIC_V2
        if v2.all():
            hlen, incompat, compat, seq, sysid, compid = 10, *head[:, 2:7].T
        else:
            hlen = np.where(v2, 10, 6)
            incompat = np.where(v2, head[:, 2], 0)
            compat = np.where(v2, head[:, 3], 0)
            seq, sysid, compid = (np.where(v2, head[:, k], head[:, k - 2]) for k in (4, 5, 6))
        pend = hlen + plen
        crc_at = start + pend
        crcs = u8[crc_at].astype(np.intp) | (u8[crc_at + 1].astype(np.intp) << 8)
        size = self.dtype.itemsize
        payload = _rows_of(u8, start + hlen, size)
        if (plen < size).any():  # MAVLink 2 drops trailing zero bytes of a payload: put them back
            payload[np.arange(size) >= plen[:, None]] = 0
        values = payload.view(self.dtype).reshape(-1)
        # Column by column: numpy makes the Python values of a column fast, those of a record slowly.
        return [stamps, start.tolist(), end, pend.tolist(), crcs.tolist(), incompat.tolist(), compat.tolist(),
                plen.tolist(), seq.tolist(), sysid.tolist(), compid.tolist(),
                *[values[name].tolist() for name, _ in self.spec]]

    def builder(self, data: bytes | bytearray) -> Any:
        """``build(data, n, records)``: the LogEntry objects of the next ``n`` of ``records``.

        ``records`` iterates over the tuples of the lists :meth:`columns` returns. None stands for a frame
        ``MAVLink.decode`` refused (counted in :attr:`refused`).
        """
        return self._builder(data) if self.vectorised else self._build_by_pymavlink

    def _build_by_pymavlink(self, data: bytes | bytearray, n: int, records: Iterator[tuple[int, int, int]]
                            ) -> list[LogEntry | None]:
        decode, out = self.parser.decode, []
        for _, (t, a, b) in zip(range(n), records):
            try:
                out.append(LogEntry(t, decode(bytearray(data[a:b]))))
            except (mavlink_dialect.MAVError, struct.error):
                out.append(None)
                self.refused += 1
        return out

    def _builder(self, data: bytes | bytearray) -> Any:
        copy_slice = not isinstance(data, bytearray)  # a slice of bytes is bytes: copy it into a bytearray
        build = self.builders.get(copy_slice)
        if build is None:
            env = {"new": object.__new__, "repeat": itertools.repeat, "cls": self.msgtype,
                   "header": mavlink_dialect.MAVLink_header, "entry": LogEntry,
                   "set_stamp": LogEntry.timestamp_us.__set__, "set_message": LogEntry.message.__set__,
                   **self.shared}
            source = _builder_source(self.msgtype.id, self.keys, self.header_keys, self.spec, self.constants,
                                     copy_slice)
            exec(source, env)  # noqa: S102 - our own source, from the dialect's names
            build = self.builders[copy_slice] = env["build"]
        return build

    # -- the self-check

    def _samples(self) -> bytearray:
        """Records of this type with distinct field values: MAVLink 2 whole and truncated, MAVLink 1."""
        msgtype, size = self.msgtype, self.msgtype.unpacker.size
        rng = random.Random(msgtype.id)
        # Bytes below 0x7F: no float is a NaN, whose bits the two paths need not convert alike.
        payload = bytes(rng.randrange(1, 0x7F) for _ in range(size))
        records = []
        for seq, (v1, plen) in enumerate(((False, size), (False, max(1, size // 2)), (True, size))):
            if v1 and msgtype.id > 255:
                continue
            if v1:
                head = struct.pack("<BBBBBB", _MAGIC_V1, plen, seq, 7, 9, msgtype.id)
            else:
                head = struct.pack("<BBBBBBBHB", _MAGIC_V2, plen, 0, 0, seq, 7, 9, msgtype.id & 0xFFFF,
                                   msgtype.id >> 16)
            body = head + payload[:plen]
            crc = _crc(body[1:] + bytes((msgtype.crc_extra,)))
            records.append(_STAMP.pack(1_000_000 + seq) + body + struct.pack("<H", crc))
        return bytearray(b"".join(records))

    def _matches_pymavlink(self) -> bool:
        try:
            index = _index(self._samples())
            theirs = [self.parser.decode(bytearray(index.frame(i))) for i in range(len(index))]
            template = vars(theirs[0])
            fields = {name for name, _ in self.spec} | {f"_{name}_raw" for name, char in self.spec if char}
            if not (set(_PER_RECORD) | fields) <= set(template) or not all(
                    key.isidentifier() and not keyword.iskeyword(key) for key in template):
                return False
            self.keys, self.header_keys = list(template), list(vars(theirs[0]._header))
            self.constants, self.shared = {}, {}
            for key, value in template.items():
                if key in _PER_RECORD or key in fields:
                    continue
                # The other attributes are shared by all messages of the type: only objects that are
                # the same object, or immutable and equal, in every decoded message may be.
                immutable = type(value) in (type(None), bool, int, str)
                for other in (vars(m).get(key, _MISSING) for m in theirs[1:]):
                    if other is not value and not (
                            immutable and type(other) is type(value) and other == value):
                        return False
                if immutable:
                    self.constants[key] = repr(value)
                else:
                    self.constants[key] = name = f"shared{len(self.shared)}"
                    self.shared[name] = value
            columns = self.columns(index, np.arange(len(index)))
            ours = self._builder(index.data)(index.data, len(index), zip(*columns))
        except Exception:  # noqa: BLE001 - whatever fails here, pymavlink's own decode is the answer
            return False
        return len(ours) == len(theirs) and all(_same(a.message, b) for a, b in zip(ours, theirs))


_MISSING = object()


def _same(a: Any, b: Any) -> bool:
    """Equal, of the same type, floats bit for bit; messages and headers attribute by attribute, in order."""
    if type(a) is not type(b):
        return False
    if isinstance(a, float):
        return struct.pack("<d", a) == struct.pack("<d", b)
    if isinstance(a, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, (mavlink_dialect.MAVLink_message, mavlink_dialect.MAVLink_header)):
        da, db = vars(a), vars(b)
        return list(da) == list(db) and all(_same(da[k], db[k]) for k in da)
    return bool(a == b)


_DECODERS: dict[int, _Decoder] = {}


def _decoder(msgid: int) -> _Decoder:
    decoder = _DECODERS.get(msgid)
    if decoder is None:
        decoder = _DECODERS[msgid] = _Decoder(mavlink_dialect.mavlink_map[msgid])
    return decoder


# ----------------------------------------------------------------------------------------------------
# The index and the readers
# ----------------------------------------------------------------------------------------------------

class TlogIndex:
    """The sound records of a telemetry log, as arrays in file order (see :func:`scan_tlog`).

    Attributes
    ----------
    data : bytes or bytearray
        The log's bytes (a bytearray when read from a file). Not to be modified.
    offset : ndarray of int64
        Where each record (its timestamp) starts in ``data``.
    length : ndarray of int32
        Each record's length in bytes: the 8 of the timestamp and the frame's.
    timestamp_us : ndarray of uint64
        Record timestamps, microseconds since the Unix epoch.
    msgid, sysid, compid : ndarray of uint32, uint8, uint8
        Message id and source system and component of each frame.
    known : ndarray of bool
        The message id is one of the dialect's: the frame's CRC was checked and it can be decoded.
        Frames of other ids are sound by their length only.
    stats : TlogStats
        What the scan found and skipped (``decoded`` is 0).

    Selections are boolean masks over the records, made with numpy, for example
    ``index.of_types({"GLOBAL_POSITION_INT"}) & (index.sysid == 1)``.
    """

    def __init__(self, data: bytes | bytearray, stats: TlogStats, *, offset: np.ndarray, length: np.ndarray,
                 timestamp_us: np.ndarray, msgid: np.ndarray, sysid: np.ndarray, compid: np.ndarray,
                 known: np.ndarray) -> None:
        self.data, self.stats = data, stats
        self.offset, self.length, self.timestamp_us = offset, length, timestamp_us
        self.msgid, self.sysid, self.compid, self.known = msgid, sysid, compid, known
        self._u8 = np.frombuffer(data, dtype=np.uint8)

    def __len__(self) -> int:
        return len(self.offset)

    def __repr__(self) -> str:
        return f"<TlogIndex of {len(self)} records in {len(self.data)} bytes>"

    def of_types(self, types: Iterable[str]) -> np.ndarray:
        """Mask of the records of the message types named (for example ``{"HEARTBEAT"}``).

        Raises
        ------
        ValueError
            For a name that is no message type of the dialect.
        """
        return self._of_ids(_message_ids(types))

    def _of_ids(self, ids: Iterable[int]) -> np.ndarray:
        table = np.zeros(_MAX_ID + 2, dtype=bool)
        table[list(ids)] = True
        return table[np.minimum(self.msgid, _MAX_ID + 1)]

    def frame(self, i: int) -> bytes:
        """The raw MAVLink frame of record ``i``."""
        a = int(self.offset[i])
        return bytes(self.data[a + 8:a + int(self.length[i])])

    def messages(self, select: np.ndarray | None = None,
                 stats: TlogStats | None = None) -> Iterator[LogEntry]:
        """Decode the selected records, lazily, in file order.

        Parameters
        ----------
        select : ndarray of bool, optional
            Mask over the records; records of unknown message ids are left out whatever it says.
            All known records when omitted.
        stats : TlogStats, optional
            ``decoded`` and ``bytes_read`` advance in it as the iteration proceeds (a few hundred
            records at a time); a frame pymavlink refuses to decode counts in ``bad_frames``.

        Returns
        -------
        iterator of LogEntry
            The record timestamp and the message: an instance of the dialect's message class, as
            ``MAVLink.decode`` returns it (header, ``_msgbuf``, ``_payload``, ``_crc`` included).
        """
        if select is None:
            mask = self.known
        else:
            mask = np.asarray(select)
            if mask.dtype != bool or mask.shape != self.known.shape:
                raise ValueError(f"select must be a boolean mask of {len(self)} records, "
                                 f"got {mask.dtype} of shape {mask.shape}")
            mask = mask & self.known
        # A chain over lists: the consumer's next() stays in C between batches.
        return itertools.chain.from_iterable(self._batches(np.flatnonzero(mask), stats))

    def _batches(self, rows: np.ndarray,
                 stats: TlogStats | None) -> Iterator[list[LogEntry] | tuple[LogEntry, ...]]:
        """The LogEntry objects of ``rows``, in batches of :data:`_BATCH`.

        The numpy work is done over spans of :data:`_SPAN` records, a message type at a time; the Python
        objects are made a batch at a time, all types of the batch, and handed out before the next batch
        is made: memory the consumer frees is reused while still in the processor's caches, and few of
        them are alive when the garbage collector runs (it traverses the young objects still alive, so
        larger batches cost more, not less).
        """
        data = self.data
        for s in range(0, len(rows), _SPAN):
            span = rows[s:s + _SPAN]
            ids = self.msgid[span]
            order = np.argsort(ids, kind="stable")
            sorted_ids = ids[order]
            cuts = (np.flatnonzero(sorted_ids[1:] != sorted_ids[:-1]) + 1).tolist()
            groups, kind = [], np.empty(len(span), dtype=np.intp)
            for g, (a, b) in enumerate(zip([0, *cuts], [*cuts, len(span)])):
                decoder = _decoder(int(sorted_ids[a]))
                groups.append((decoder, decoder.builder(data), zip(*decoder.columns(self, span[order[a:b]]))))
                kind[order[a:b]] = g
            # Batch j holds span records [j * _BATCH, (j + 1) * _BATCH); it is made type by type, so its
            # entries come in the order of (type, position); place[i] is where record i's entry is then.
            batch = np.arange(len(span)) // _BATCH
            key = batch * len(groups) + kind
            by_key = np.argsort(key, kind="stable")
            place = np.empty(len(span), dtype=np.intp)
            place[by_key] = np.arange(len(span))
            place -= batch * _BATCH
            counts = np.bincount(key, minlength=(int(batch[-1]) + 1) * len(groups)).reshape(-1, len(groups))
            place_list = place.tolist()
            for j, row_counts in enumerate(counts.tolist()):
                entries: list[LogEntry | None] = []
                refused = 0
                for (decoder, build, records), n in zip(groups, row_counts):
                    if n:
                        before = decoder.refused
                        entries += build(data, n, records)
                        refused += decoder.refused - before
                if len(entries) > 1 and len(row_counts) > 1:
                    entries = operator.itemgetter(*place_list[j * _BATCH:(j + 1) * _BATCH])(entries)
                if refused:  # frames pymavlink refused (never seen on a CRC-checked frame)
                    entries = [e for e in entries if e is not None]
                if stats is not None:
                    stats.decoded += len(entries)
                    stats.bad_frames += refused
                    stats.bytes_read = int(self.offset[span[min(len(span), (j + 1) * _BATCH) - 1]])
                yield entries
        if stats is not None:
            stats.bytes_read = len(data)


def _message_ids(types: Iterable[str]) -> set[int]:
    ids = set()
    by_name = {cls.msgname: msgid for msgid, cls in mavlink_dialect.mavlink_map.items()}
    for name in types:
        if name not in by_name:
            raise ValueError(f"unknown MAVLink message type {name!r}")
        ids.add(by_name[name])
    return ids


def _read_bytes(path: Path) -> bytearray:
    """The whole file, into a bytearray (message buffers are slices of it)."""
    try:
        with open(path, "rb") as fh:
            buf = bytearray(os.fstat(fh.fileno()).st_size)
            got = fh.readinto(buf)
            if got < len(buf):
                del buf[got:]
            else:
                buf += fh.read()  # a log still being written may have grown
    except FileNotFoundError:
        raise LogFormatError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise LogFormatError(f"{path}: is a folder, not a telemetry log") from None
    return buf


def scan_tlog(source: str | os.PathLike | bytes | bytearray) -> TlogIndex:
    """Index a telemetry log: every record checked (length, CRC), none decoded.

    Parameters
    ----------
    source : path-like, bytes or bytearray
        The log file, or its content.

    Returns
    -------
    TlogIndex
        The sound records, and in its ``stats`` what was skipped (see the module docstring).

    Raises
    ------
    LogFormatError
        If the file does not exist, or the first 64 KiB hold no MAVLink record.
    """
    if isinstance(source, (bytes, bytearray)):
        buf, name = source, "<bytes>"
    elif isinstance(source, memoryview):
        buf, name = bytes(source), "<bytes>"
    else:
        name = Path(source)
        buf = _read_bytes(name)
    _require_tlog_head(name, buf[:_PROBE_BYTES])
    return _index(buf)


def read_tlog(path: str | os.PathLike, types: Iterable[str] | None = None,
              stats: TlogStats | None = None) -> Iterator[LogEntry]:
    """Iterate over the decoded messages of a ``.tlog`` file, in file order.

    The file is read and checked whole (:func:`scan_tlog`) when the iteration starts, then decoded a
    chunk at a time.

    Parameters
    ----------
    path : path-like
        The log.
    types : iterable of str, optional
        Message type names to decode (for example ``{"GLOBAL_POSITION_INT"}``);
        all known types when omitted. Other frames are still checked, only not decoded.
    stats : TlogStats, optional
        Filled in as the iteration proceeds: what the scan counts as soon as it starts, ``decoded``
        and ``bytes_read`` a chunk at a time.

    Raises
    ------
    LogFormatError
        At once, if the file holds no MAVLink record in its first 64 KiB.
    """
    path = Path(path)
    buf = _read_bytes(path)
    stats = stats if stats is not None else TlogStats()
    stats.bytes_total = len(buf)
    wanted = _message_ids(types) if types is not None else None
    _require_tlog_head(path, buf[:_PROBE_BYTES])
    return _read(buf, wanted, stats)


def _read(buf: bytearray, wanted: set[int] | None, stats: TlogStats) -> Iterator[LogEntry]:
    """The entries of read_tlog: the scan when the iteration starts, then the decoding, batch by batch."""

    def batches() -> Iterator[list[LogEntry] | tuple[LogEntry, ...]]:
        index = _index(buf)
        found = index.stats
        # Added as the record-by-record reader added them, so that a TlogStats may sum several logs.
        stats.records += found.records
        stats.bad_frames += found.bad_frames
        stats.skipped_bytes += found.skipped_bytes
        stats.unknown_frames += found.unknown_frames
        stats.out_of_order += found.out_of_order
        if found.truncated:
            stats.truncated = 1
        if stats.first_timestamp_us is None:
            stats.first_timestamp_us = found.first_timestamp_us
        if found.last_timestamp_us is not None:
            stats.last_timestamp_us = found.last_timestamp_us
        mask = index.known if wanted is None else index._of_ids(wanted) & index.known
        yield from index._batches(np.flatnonzero(mask), stats)

    return itertools.chain.from_iterable(batches())  # next() stays in C within a batch


def _require_tlog_head(path: Path | str, head: bytes) -> None:
    probe = _Scanner(head, TlogStats())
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
