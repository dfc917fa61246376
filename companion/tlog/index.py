"""The index of a telemetry log: every record checked (length, CRC), found fast, and the readers.

:func:`scan_tlog` indexes a log without ``mavutil.recv_match``: it checks every
frame's length and CRC and resynchronises after damage, and gives the sound
records as numpy arrays (:class:`TlogIndex`: offsets, timestamps, message ids,
sources), from which any selection of them is decoded (:mod:`companion.tlog.decode`).
:func:`read_tlog` is that scan followed by the decoding of the message types asked
for. What the scan skips is counted in :class:`TlogStats`:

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

How the scan is made fast and robust: :mod:`companion.tlog.scan`.
"""

from __future__ import annotations

import itertools
import os
from collections.abc import Iterable, Iterator
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink_dialect

from companion.tlog.decode import GENERATED, Decoders, LogEntry, decode_rows
from companion.tlog.frame import MAX_ID
from companion.tlog.scan import TlogStats, holds_a_record, scan_records

__all__ = ["TlogStats", "LogFormatError", "TlogIndex", "scan_tlog", "read_tlog", "probe_tlog"]

_PROBE_BYTES = 65536


class LogFormatError(ValueError):
    """A file that is not a telemetry log at all."""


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
        table = np.zeros(MAX_ID + 2, dtype=bool)
        table[list(ids)] = True
        return table[np.minimum(self.msgid, MAX_ID + 1)]

    def frame(self, i: int) -> bytes:
        """The raw MAVLink frame of record ``i``."""
        a = int(self.offset[i])
        return bytes(self.data[a + 8:a + int(self.length[i])])

    def messages(self, select: np.ndarray | None = None, stats: TlogStats | None = None,
                 decoders: Decoders = GENERATED) -> Iterator[LogEntry]:
        """Decode the selected records, lazily, in file order.

        Parameters
        ----------
        select : ndarray of bool, optional
            Mask over the records; records of unknown message ids are left out whatever it says.
            All known records when omitted.
        stats : TlogStats, optional
            ``decoded`` and ``bytes_read`` advance in it as the iteration proceeds (a few hundred
            records at a time); a frame pymavlink refuses to decode counts in ``bad_frames``.
        decoders : Decoders, optional
            How to decode: the generated decoders (default), or ``BY_PYMAVLINK``, ``MAVLink.decode``
            frame by frame (see :mod:`companion.tlog.decode`).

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
        return itertools.chain.from_iterable(decode_rows(self, np.flatnonzero(mask), stats, decoders))


def _index(buf: bytes | bytearray) -> TlogIndex:
    """The :class:`TlogIndex` of a log's bytes (no check that they are a log: see :func:`scan_tlog`)."""
    columns, stats = scan_records(buf)
    return TlogIndex(buf, stats, **columns)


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
              stats: TlogStats | None = None, decoders: Decoders = GENERATED) -> Iterator[LogEntry]:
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
    decoders : Decoders, optional
        As for :meth:`TlogIndex.messages`.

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
    return _read(buf, wanted, stats, decoders)


def _read(buf: bytearray, wanted: set[int] | None, stats: TlogStats,
          decoders: Decoders) -> Iterator[LogEntry]:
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
        yield from decode_rows(index, np.flatnonzero(mask), stats, decoders)

    return itertools.chain.from_iterable(batches())  # next() stays in C within a batch


def _require_tlog_head(path: Path | str, head: bytes) -> None:
    if not holds_a_record(head):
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
