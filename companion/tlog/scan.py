"""The vectorised scan of a telemetry log: every record's length and CRC checked, damage counted.

The record boundaries are chained by a lean loop (each record's length is in its frame header,
:func:`_chain`); everything else is vectorised over all records: the fields and the CRCs
(:func:`~companion.tlog.frame.frame_crcs`). Damage is the rare case: at each unsound record the
record-by-record checks (``_Scanner``, the one definition of a sound record and of resynchronisation)
count it and find where sound records resume, and the vectorised scan goes on from there, so that
both agree on what is sound by construction. What is skipped is counted in :class:`TlogStats` (see
:mod:`companion.tlog.index`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink_dialect

from companion.tlog.frame import (
    CRC_EXTRA,
    INCOMPAT_SIGNED,
    KNOWN_ID,
    MAGIC_V1,
    MAGIC_V2,
    MAX_ID,
    SIGNATURE_BYTES,
    frame_at,
    frame_crc,
    frame_crcs,
    rows_of,
)

__all__ = ["TlogStats", "scan_records", "holds_a_record"]

_BLOCK_BYTES = 1 << 22  # bytes chained and checked per block: bounds the temporaries of the CRC matrices
_SIGNATURE = tuple(SIGNATURE_BYTES if flags & INCOMPAT_SIGNED else 0 for flags in range(256))  # by incompat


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
        if magic == MAGIC_V2:
            plen = buf[m + 1]
            end = m + 10 + plen
            length = 12 + plen + (SIGNATURE_BYTES if buf[m + 2] & INCOMPAT_SIGNED else 0)
            msgid = buf[m + 7] | (buf[m + 8] << 8) | (buf[m + 9] << 16)
        elif magic == MAGIC_V1:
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
        if frame_crc(buf[m + 1:end] + bytes((msgtype.crc_extra,))) != buf[end] | (buf[end + 1] << 8):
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
        if self.buf[m] not in (MAGIC_V2, MAGIC_V1):
            return False
        found = frame_at(self.buf, m, self.size)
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
    head = rows_of(u8, offset, 18)  # timestamp and the ten frame bytes _Scanner._check reads
    v2 = head[:, 8] == MAGIC_V2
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
    lookup = np.minimum(msgid, MAX_ID + 1)
    known = KNOWN_ID[lookup]
    end = m + hlen + plen
    received = u8[end].astype(np.uint16) | (u8[end + 1].astype(np.uint16) << 8)
    count = hlen + plen - 1
    if known.all():
        sound = frame_crcs(buf, m + 1, count, CRC_EXTRA[lookup]) == received
    else:
        sound = ~known
        k = np.flatnonzero(known)
        sound[k] = frame_crcs(buf, m[k] + 1, count[k], CRC_EXTRA[lookup[k]]) == received[k]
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


def scan_records(buf: bytes | bytearray) -> tuple[dict[str, np.ndarray], TlogStats]:
    """The sound records of a log's bytes as columns (the arrays of a TlogIndex), and the stats.

    No check that the bytes are a log at all: see :func:`holds_a_record`.
    """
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
    return columns, stats


def holds_a_record(head: bytes | bytearray) -> bool:
    """True if ``head`` (a log's first bytes) holds at least one sound record of a known message id."""
    probe = _Scanner(head, TlogStats())
    return bool(head) and (probe._check(0) is not None or probe._resync(0) < len(head))
