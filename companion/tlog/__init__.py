"""Telemetry logs (``.tlog``): writing every frame, and reading them back robustly and fast.

Format (as MAVProxy and QGroundControl write it): each record is an 8-byte big-endian unsigned
timestamp in microseconds since the Unix epoch, followed by one raw MAVLink 1 or 2 frame. pymavlink's
``mavlogfile`` and MAVProxy read it.

==================================  ===========================================================
:mod:`companion.tlog.writer`        :class:`TlogWriter`: one unbuffered write per record
:mod:`companion.tlog.frame`         the record and frame layout, the frame CRC (one, or many at
                                    once with numpy)
:mod:`companion.tlog.scan`          the vectorised scan: every record's length and CRC checked,
                                    damage counted (:class:`TlogStats`)
:mod:`companion.tlog.index`         :class:`TlogIndex` (the sound records as arrays), and the
                                    readers :func:`scan_tlog`, :func:`read_tlog`, :func:`probe_tlog`
:mod:`companion.tlog.decode`        records into genuine pymavlink messages (:class:`LogEntry`),
                                    a message type at a time, checked against pymavlink
==================================  ===========================================================
"""

from companion.tlog.decode import BY_PYMAVLINK, GENERATED, Decoders, LogEntry
from companion.tlog.index import LogFormatError, TlogIndex, probe_tlog, read_tlog, scan_tlog
from companion.tlog.scan import TlogStats
from companion.tlog.writer import TLOG_SUFFIX, TlogWriter

__all__ = [
    "TlogWriter", "TlogStats", "LogEntry", "LogFormatError", "TlogIndex", "read_tlog", "scan_tlog",
    "probe_tlog", "TLOG_SUFFIX", "Decoders", "GENERATED", "BY_PYMAVLINK",
]
