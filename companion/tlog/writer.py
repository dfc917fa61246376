"""Writing a telemetry log: one ``timestamp + frame`` record per frame (see :mod:`companion.tlog.frame`).

Each record goes out with one ``write`` call, unbuffered: at companion rates (tens to a few hundred
messages a second) that costs microseconds, and a process killed with SIGKILL loses nothing it had
written.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, BinaryIO

from companion.tlog.frame import STAMP

__all__ = ["TlogWriter", "TLOG_SUFFIX"]

TLOG_SUFFIX = ".tlog"


class TlogWriter:
    """Append ``timestamp + frame`` records to a ``.tlog`` file; a context manager (closed on exit).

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

    def _file(self) -> BinaryIO:
        if self._fh is None:
            raise ValueError(f"{self.path}: log already closed")
        return self._fh

    def write(self, frame: bytes, unix_time_s: float) -> None:
        """Write one raw MAVLink frame received or sent at ``unix_time_s``."""
        self.write_us(frame, int(unix_time_s * 1e6))

    def write_us(self, frame: bytes, timestamp_us: int) -> None:
        """Write one raw frame with its timestamp already in whole microseconds since the Unix epoch."""
        self._file().write(STAMP.pack(timestamp_us) + bytes(frame))
        self.records += 1

    def write_batch(self, records: list[tuple[bytes, int]]) -> None:
        """Write ``(frame, timestamp_us)`` records, in order, with one ``write`` call."""
        pack = STAMP.pack
        self._file().write(b"".join(pack(stamp) + bytes(frame) for frame, stamp in records))
        self.records += len(records)

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
