"""The engagement record written by ``enclose run``: telemetry log, guidance CSV, event log.

One folder per engagement (``[log] dir`` / the start time formatted by ``[log] folder``, or
``--out``) holds:

* ``companion.tlog``: every MAVLink frame the companion received and sent, each as an 8-byte
  big-endian Unix timestamp in microseconds followed by the raw frame (:class:`~companion.tlog.TlogWriter`,
  unbuffered: each batch of records reaches the operating system in one write after the batch of
  messages it belongs to has been handled, at least every poll of the loop, 20 ms);
* ``guidance.csv``: one row of :data:`companion.observers.CSV_COLUMNS` per guidance step
  (:class:`~companion.observers.GuidanceCsv`), flushed at least every :data:`CSV_FLUSH_S` of wall time;
* ``events.log``: the event lines and status lines, flushed line by line.

Host time. The companion's host clock (:class:`RecordClock`) is the Unix time of the monotonic clock
(offset fixed at start, so it never steps) rounded to the microsecond, exactly the number the
``.tlog`` record stores. Replay turns a record's timestamp back into the same float
(:func:`host_seconds`), so the vehicle-clock interpolation, which uses receipt times, sees the very
same numbers as it did live and the replayed setpoints are bit for bit those sent.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any, TextIO

from companion.mavlink.messages import Received, mavlink2
from companion.observers import CSV_COLUMNS
from companion.tlog import TlogWriter

__all__ = ["RecordClock", "host_seconds", "stamp_us", "Recorder", "RecordingSource", "engagement_folder",
           "NamedValuePublisher", "CSV_FLUSH_S", "NAMED_VALUES"]

CSV_FLUSH_S = 0.5  # the guidance CSV reaches the operating system at least this often (wall time)

# NAMED_VALUE_FLOAT published live (name at most 10 characters, common.xml) -> CSV_COLUMNS name.
NAMED_VALUES = (("rho", "rho_m"), ("a_P", "a_P_m_s2"), ("S", "S_m_s"), ("range", "range_m"))


def host_seconds(timestamp_us: int) -> float:
    """The companion's host time (s) of a record timestamp (µs since the Unix epoch)."""
    return timestamp_us / 1e6


def stamp_us(host_s: float) -> int:
    """The record timestamp (µs) of a host time produced by :class:`RecordClock`.

    Exact inverse of :func:`host_seconds` for such times: a double near 1.8e9 s has a spacing of
    0.24 µs, below half a microsecond, so rounding recovers the integer.
    """
    return int(round(host_s * 1e6))


class RecordClock:
    """Monotonic host clock on the Unix time scale, in whole microseconds (see the module docstring)."""

    def __init__(self) -> None:
        self._offset_us = time.time_ns() // 1000 - time.monotonic_ns() // 1000

    def now_us(self) -> int:
        return time.monotonic_ns() // 1000 + self._offset_us

    def __call__(self) -> float:
        return (time.monotonic_ns() // 1000 + self._offset_us) / 1e6


def engagement_folder(parent: str | os.PathLike, pattern: str, unix_time_s: float) -> Path:
    """``parent / strftime(pattern, UTC start time)``, with ``-2``, ``-3``... if it exists already."""
    name = time.strftime(pattern, time.gmtime(unix_time_s))
    base = Path(parent) / name
    path, n = base, 1
    while path.exists():
        n += 1
        path = base.with_name(f"{base.name}-{n}")
    return path


class Recorder:
    """Writes the record of one run; the command wires :meth:`received` and :meth:`sent` to the links.

    Parameters
    ----------
    tlog_path : path-like or None
        The telemetry log (None: none).
    csv_path, events_path : path-like or None
        The guidance CSV and the event log (None: none).
    clock : RecordClock
        Host clock; sent frames are stamped with it.

    A context manager: the record is written out and its files closed on exit.
    """

    def __init__(self, tlog_path: str | os.PathLike | None, csv_path: str | os.PathLike | None,
                 events_path: str | os.PathLike | None, clock: RecordClock) -> None:
        self.clock = clock
        self._pending: list[tuple[bytes, int]] = []
        self.tlog = None
        self.csv_file: TextIO | None = None
        self.events_file: TextIO | None = None
        self.paths: list[Path] = []
        try:
            if tlog_path is not None:
                Path(tlog_path).unlink(missing_ok=True)  # TlogWriter appends; a new run starts a new log
                self.tlog = TlogWriter(tlog_path)
                self.paths.append(Path(tlog_path))
            for attr, path in (("csv_file", csv_path), ("events_file", events_path)):
                if path is not None:
                    Path(path).parent.mkdir(parents=True, exist_ok=True)
                    newline = "" if attr == "csv_file" else None  # the csv module writes its own line ends
                    setattr(self, attr, open(path, "w", encoding="utf-8", newline=newline))
                    self.paths.append(Path(path))
        except OSError:
            self.close()
            raise
        self._next_flush = 0.0

    # ------------------------------------------------------------------ the telemetry log
    # Records are collected in memory while a batch of messages is handled and written in one call at the
    # next poll (:class:`RecordingSource`): the disk write, which can stall for milliseconds, never sits
    # between a position message and its setpoint, and the file stays in time order. A SIGKILL loses at
    # most the batch being handled (one poll, 20 ms).
    def received(self, items: Iterable[Received]) -> None:
        """Record received messages with their receipt times (already on the record clock)."""
        if self.tlog is None:
            return
        pending = self._pending
        for r in items:
            pending.append((r.message.get_msgbuf(), stamp_us(r.receipt_s)))

    def sent(self, message: Any) -> None:
        """Record a message just packed and sent (pymavlink keeps the packed frame on the message)."""
        if self.tlog is not None:
            frame = message.get_msgbuf()
            if frame:
                self._pending.append((frame, self.clock.now_us()))

    def write_pending(self) -> None:
        if self._pending:
            pending, self._pending = self._pending, []
            self.tlog.write_batch(pending)

    # ------------------------------------------------------------------ text files
    def event(self, line: str) -> None:
        if self.events_file is not None:
            self.events_file.write(line + "\n")
            self.events_file.flush()

    def flush_if_due(self) -> None:
        """Flush the guidance CSV if :data:`CSV_FLUSH_S` passed since the last flush (wall time)."""
        now = time.monotonic()
        if now >= self._next_flush:
            self._next_flush = now + CSV_FLUSH_S
            if self.csv_file is not None:
                self.csv_file.flush()

    def close(self) -> None:
        if self.tlog is not None:
            self.write_pending()
            self.tlog.close()
        for fh in (self.csv_file, self.events_file):
            if fh is not None and not fh.closed:
                fh.close()

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


class RecordingSource:
    """A :class:`~companion.mavlink.link.MessageSource` that records what it passes on."""

    def __init__(self, source: Any, recorder: Recorder) -> None:
        self.source = source
        self.recorder = recorder

    def poll(self, timeout_s: float) -> list[Received]:
        # The previous batch has been handled (its setpoints sent): now is the time to write its records.
        self.recorder.write_pending()
        self.recorder.flush_if_due()
        items = self.source.poll(timeout_s)
        if items:
            self.recorder.received(items)
        return items


class NamedValuePublisher:
    """A companion observer (:mod:`companion.observers`) that sends a few internals as NAMED_VALUE_FLOAT.

    The :data:`NAMED_VALUES` of every step go to ``send`` at ``named_value_hz`` of vehicle time, on a
    fixed grid (a ground station plots them live).
    """

    def __init__(self, send: Callable[[Any], None], named_value_hz: float) -> None:
        if not named_value_hz > 0.0:
            raise ValueError(f"named_value_hz must be > 0, got {named_value_hz!r}")
        self._send = send
        self._period_s = 1.0 / named_value_hz
        self._next_publish_s = float("-inf")
        self._columns = {name: CSV_COLUMNS.index(column) for name, column in NAMED_VALUES}
        self._boot_ms = CSV_COLUMNS.index("time_boot_ms")

    def on_step(self, row: tuple) -> None:
        t_s = row[0]
        if t_s < self._next_publish_s - self._period_s:
            self._next_publish_s = float("-inf")  # the vehicle's clock went back (reboot, wrap): a new grid
        if t_s < self._next_publish_s:
            return
        # Keep to the grid unless the loop fell behind by more than a period (e.g. after a pause).
        late = t_s - self._next_publish_s >= self._period_s
        self._next_publish_s = t_s + self._period_s if late else self._next_publish_s + self._period_s
        boot_ms = int(row[self._boot_ms]) & 0xFFFFFFFF
        for name, index in self._columns.items():
            self._send(mavlink2.MAVLink_named_value_float_message(boot_ms, name.encode(), float(row[index])))

    def on_event(self, t_s: float, text: str) -> None:
        pass  # events go out as STATUSTEXT from the companion itself

    def on_reset(self, engaging: bool) -> None:
        pass  # the grid follows the vehicle clock, not the engagement
