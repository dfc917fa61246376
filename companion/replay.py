"""Replay a recorded engagement through the live companion: the same code path, fed from a file.

A log is one more :class:`~companion.mavlink.link.MessageSource`: :class:`LogSource` turns its records
into :class:`~companion.mavlink.messages.Received` items whose receipt time is the record's timestamp
(:func:`companion.recording.host_seconds`), batched as a live read batches them (records with one
timestamp arrive in one poll), and :func:`companion.loop.run_loop` hands them to a
:class:`~companion.loop.Companion` whose host clock is the timestamp of the batch being handled. The
vehicle and target states are therefore rebuilt at each vehicle update exactly as live, and the
host-time housekeeping (heartbeat pacing, the silent-link check) runs on the record timestamps: the
replay is a pure function of the file and the configuration.

What the companion would send is captured, not sent. Messages the log holds from the companion's own
``(system_id, component_id)`` are what it sent then; they are not fed to it again, and those of the
setpoint types (:data:`SETPOINT_TYPES`) are compared field by field with the recomputed ones after the
same MAVLink encoding (float32 fields are compared as float32, so a faithful replay is bit for bit).

Formats: MAVLink telemetry logs (``.tlog``: ours, MAVProxy's, QGroundControl's) and ArduPilot DataFlash
logs (``.bin``, read through pymavlink's DFReader and turned into the MAVLink messages the companion
reads; see :func:`dataflash_messages`). PX4 ULog (``.ulg``) is recognised and refused with one line.
"""

from __future__ import annotations

import contextlib
import dataclasses
import gc
import io
import math
import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from companion.companion_config import CompanionConfig
from companion.engagement import NOTHING, Decision
from companion.loop import Companion, run_loop
from companion.mavlink.messages import Received, mavlink2
from companion.metrics import compute_metrics
from companion.observers import CSV_COLUMNS, GuidanceCsv, StepLog
from companion.recording import host_seconds
from companion.setpoint_compare import (
    REL_DIFF_FLOOR,
    SETPOINT_TYPES,
    SetpointCapture,
    SetpointComparison,
    compare_setpoints,
)
from companion.tlog import LogFormatError, TlogStats, probe_tlog, scan_tlog

__all__ = ["ReplayResult", "replay", "LogSource", "SETPOINT_TYPES", "REPLAY_TYPES", "REL_DIFF_FLOOR",
           "REPRODUCED_REL_DIFF", "detect_format", "AlwaysEngaged"]

# Message types the companion reads (loop.Companion.handle, targets.decode_target) and every type carrying
# time_boot_ms (each one from the vehicle moves the vehicle clock). Other frames are CRC-checked only.
REPLAY_TYPES = frozenset(
    {"GLOBAL_POSITION_INT", "HEARTBEAT", "COMMAND_ACK", "HOME_POSITION", "FOLLOW_TARGET", "ADSB_VEHICLE"}
    | {cls.msgname for cls in mavlink2.mavlink_map.values() if "time_boot_ms" in cls.fieldnames}
    | SETPOINT_TYPES
)

REPRODUCED_REL_DIFF = 1e-9  # at most this: the replay reproduces the log

_ULOG_MAGIC = b"ULog\x01\x12\x35"
_DATAFLASH_MAGIC = b"\xa3\x95"


def detect_format(path: str | os.PathLike) -> str:
    """``"tlog"``, ``"dataflash"`` or ``"ulog"`` from the first bytes (the suffix is not trusted)."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(16)
    except FileNotFoundError:
        raise LogFormatError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise LogFormatError(f"{path}: is a folder, not a log") from None
    if head.startswith(_ULOG_MAGIC):
        return "ulog"
    if head.startswith(_DATAFLASH_MAGIC) and len(head) >= 3 and head[2] == 128:  # FMT describes itself first
        return "dataflash"
    return "tlog"


def check_log(path: str | os.PathLike) -> str:
    """The format of a log replay can read (see :func:`detect_format`), or :class:`LogFormatError` at once.

    Cheap: it reads the first bytes, and for a telemetry log probes its start for a MAVLink record, so a
    file that is no log is refused before any configuration is looked at.
    """
    fmt = detect_format(path)
    if fmt == "ulog":
        raise LogFormatError(f"{path}: PX4 ULog (.ulg) is not supported; record the MAVLink stream as a "
                             ".tlog (QGroundControl, MAVProxy or enclose run) instead")
    if fmt == "tlog":
        probe_tlog(path)
    return fmt


# ----------------------------------------------------------------------------------------------------
# Sources
# ----------------------------------------------------------------------------------------------------

@dataclass
class _Entry:
    timestamp_us: int
    message: Any


class LogSource:
    """A :class:`~companion.mavlink.link.MessageSource` over a log's entries.

    Parameters
    ----------
    entries : iterator of objects with ``timestamp_us`` and ``message``
        In file order.
    own_ids : (system_id, component_id)
        The companion's identity: such entries are what it sent; they are kept in :attr:`sent`, not fed.
    link_of : callable, optional
        Link name (``"vehicle"`` / ``"target"``) of a received message; every message is on the vehicle
        link when omitted.
    progress : callable, optional
        Called now and then with no argument (the caller reads its own position).
    """

    def __init__(self, entries: Iterator[Any], own_ids: tuple[int, int],
                 link_of: Callable[[Any], str] | None = None,
                 progress: Callable[[], None] | None = None) -> None:
        self.own_ids = own_ids
        self.link_of = link_of
        self.progress = progress
        self.now_s = 0.0
        self._now_us = -1
        self.exhausted = False
        self.sent: list[tuple[float, Any]] = []
        self.fed = 0
        self._batches = self._batched(iter(entries))

    def poll(self, timeout_s: float) -> list[Received]:
        """The next batch: every record that shares one timestamp (as one live read), oldest first."""
        batch = next(self._batches, None)
        if batch is None:
            self.exhausted = True
            return []
        self.fed += len(batch)
        if self.progress is not None and (self.fed & 0xFFF) < len(batch):
            self.progress()
        return batch

    def _batched(self, entries: Iterator[Any]) -> Iterator[list[Received]]:
        own_system, own_component = self.own_ids
        link_of, sent = self.link_of, self.sent
        batch: list[Received] = []
        stamp = None
        now = self.now_s
        for entry in entries:
            if entry.timestamp_us != stamp:
                if stamp is not None:
                    yield batch
                    batch = []
                stamp = entry.timestamp_us
                # The companion's host clock is monotonic; a log's out-of-order record (counted by the
                # reader) is taken as received at the latest time seen so far.
                if stamp > self._now_us:
                    self._now_us = stamp
                    self.now_s = host_seconds(stamp)
                now = self.now_s
            msg = entry.message
            header = msg._header
            if header.srcSystem == own_system and header.srcComponent == own_component:
                sent.append((now, msg))
            else:
                batch.append(Received(msg, now, "vehicle" if link_of is None else link_of(msg)))
        if stamp is not None:
            yield batch


class AlwaysEngaged:
    """Engagement policy for logs flown without the companion: the law runs at every fresh update.

    A :class:`companion.engagement.EngagementPolicy`; it never requests a mode.
    """

    def __init__(self) -> None:
        self.state = "engaged"

    @property
    def commanding(self) -> bool:
        return True

    def on_mode(self, in_guided: bool, t_s: float, *, stale: bool = False, mode_name: str = "") -> Decision:
        return NOTHING

    def on_ack(self, accepted: bool, t_s: float) -> Decision:
        return NOTHING

    def relinquish(self, t_s: float) -> Decision:
        return NOTHING

    def on_time_reset(self, t_s: float) -> None:
        pass

    def on_fresh_again(self) -> None:
        pass

    def decide(self, t_s: float, data_fresh: bool) -> Decision:
        return NOTHING


# ----------------------------------------------------------------------------------------------------
# DataFlash (.bin)
# ----------------------------------------------------------------------------------------------------

def dataflash_messages(path: str | os.PathLike, vehicle_ids: tuple[int, int], target_sysid: int,
                       stats: TlogStats) -> tuple[Iterator[_Entry], dict[str, Any]]:
    """MAVLink messages rebuilt from an ArduPilot DataFlash log (pymavlink ``DFReader_binary``).

    Read: ``GPS`` (``Lat``, ``Lng``, ``Alt``, ``Spd``, ``GCrs``, ``VZ``, ``TimeUS``) as the vehicle's
    GLOBAL_POSITION_INT (velocity from ground speed and course), ``ATT.Yaw`` as its heading, ``MODE.ModeNum``
    as the HEARTBEAT custom mode, ``ORGN`` (type 0, EKF origin) or else ``POS`` of the first fix as
    HOME_POSITION, and ``ADSB`` (``ICAO_address``, ``Lat``, ``Lng``, ``Alt``, ``Heading``, ``Hor_vel``)
    as ADSB_VEHICLE reports for a target of kind ``adsb``. ArduPilot does not log another vehicle's
    GLOBAL_POSITION_INT; without ADSB records the log holds no target. Times are the vehicle's boot time
    (``TimeUS``), also used as receipt time.
    """
    from pymavlink import DFReader

    info: dict[str, Any] = {"format": "dataflash", "target_records": 0}
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            log = DFReader.DFReader_binary(str(path), zero_time_base=True)
    except Exception as exc:  # DFReader raises bare exceptions on a damaged header
        raise LogFormatError(f"{path}: not a readable DataFlash log: {exc}") from None
    enc_vehicle = mavlink2.MAVLink(None, srcSystem=vehicle_ids[0], srcComponent=vehicle_ids[1])
    parser = mavlink2.MAVLink(None)
    stats.bytes_total = os.path.getsize(path)

    def real(msg: Any) -> Any:
        return parser.decode(bytearray(msg.pack(enc_vehicle)))

    def gen() -> Iterator[_Entry]:
        heading_cdeg, mode, home_sent = 65535, None, False
        while True:
            # DFReader reports a record it cannot decode on standard output and goes on: count those.
            chatter = io.StringIO()
            try:
                with contextlib.redirect_stdout(chatter):
                    m = log.recv_match(type=["GPS", "ATT", "MODE", "ORGN", "ADSB"])
            except Exception:
                stats.bad_frames += 1
                continue
            finally:
                stats.bad_frames += chatter.getvalue().count("bad msg")
            if m is None:
                return
            stats.records += 1
            kind = m.get_type()
            t_us = int(getattr(m, "TimeUS", 0))
            if stats.first_timestamp_us is None:
                stats.first_timestamp_us = t_us
            stats.last_timestamp_us = max(t_us, stats.last_timestamp_us or 0)
            if kind == "ATT":
                heading_cdeg = int(round((m.Yaw % 360.0) * 100.0)) % 36000
                continue
            if kind == "MODE":
                mode = int(m.ModeNum)
                yield _Entry(t_us, real(mavlink2.MAVLink_heartbeat_message(
                    mavlink2.MAV_TYPE_GENERIC, mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA,
                    mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink2.MAV_MODE_FLAG_SAFETY_ARMED,
                    mode, mavlink2.MAV_STATE_ACTIVE, 3)))
                continue
            if kind == "ORGN" and not home_sent and int(getattr(m, "Type", 0)) == 0:
                home_sent = True
                yield _Entry(t_us, real(mavlink2.MAVLink_home_position_message(
                    int(round(m.Lat * 1e7)), int(round(m.Lng * 1e7)), int(round(m.Alt * 1e3)),
                    0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0)))
                continue
            if kind == "ADSB":
                info["target_records"] += 1
                enc = mavlink2.MAVLink(None, srcSystem=target_sysid, srcComponent=1)
                msg = mavlink2.MAVLink_adsb_vehicle_message(
                    int(m.ICAO_address), int(m.Lat), int(m.Lng), 0, int(m.Alt), int(m.Heading),
                    int(m.Hor_vel), int(m.Ver_vel), b"", 0, 0,
                    mavlink2.ADSB_FLAGS_VALID_COORDS | mavlink2.ADSB_FLAGS_VALID_HEADING
                    | mavlink2.ADSB_FLAGS_VALID_VELOCITY, 0)
                yield _Entry(t_us, parser.decode(bytearray(msg.pack(enc))))
                continue
            if kind == "GPS" and int(getattr(m, "Status", 3)) >= 3:
                course = math.radians(m.GCrs)
                vn, ve = m.Spd * math.cos(course), m.Spd * math.sin(course)
                yield _Entry(t_us, real(mavlink2.MAVLink_global_position_int_message(
                    (t_us // 1000) & 0xFFFFFFFF, int(round(m.Lat * 1e7)), int(round(m.Lng * 1e7)),
                    int(round(m.Alt * 1e3)), 0, int(round(vn * 100)), int(round(ve * 100)),
                    int(round(m.VZ * 100)), heading_cdeg)))
            stats.decoded += 1

    return gen(), info


# ----------------------------------------------------------------------------------------------------
# Replay
# ----------------------------------------------------------------------------------------------------

@dataclass
class ReplayResult:
    path: Path
    format: str
    stats: TlogStats
    config_name: str
    engaged_from: str
    rows: list[tuple]
    segments: list[tuple[int, int]]
    comparison: SetpointComparison
    target_found: bool
    notes: list[str] = field(default_factory=list)
    events: list[tuple[float, str]] = field(default_factory=list)

    @property
    def open_loop(self) -> bool:
        """True unless the recomputed setpoints are those that flew the recorded path."""
        c = self.comparison
        return not (c.max_rel_diff is not None and c.max_rel_diff <= REPRODUCED_REL_DIFF
                    and c.matched == c.recorded == c.recomputed)

    def series(self, segment: tuple[int, int] | None = None) -> dict[str, np.ndarray]:
        lo, hi = segment if segment is not None else (0, len(self.rows))
        rows = self.rows[lo:hi]
        if not rows:
            return {k: np.zeros(0) for k in CSV_COLUMNS}
        arr = np.array(rows, dtype=float)
        return {k: arr[:, i] for i, k in enumerate(CSV_COLUMNS)}

    def main_segment(self) -> tuple[int, int] | None:
        """The longest engagement (most guidance steps)."""
        if not self.segments:
            return None
        return max(self.segments, key=lambda s: s[1] - s[0])

    def metrics(self) -> dict[str, float | None]:
        from companion.metrics import Metrics

        keys = [f.name for f in dataclasses.fields(Metrics)]
        seg = self.main_segment()
        if seg is None or seg[1] - seg[0] < 2:
            return {k: None for k in keys}
        s = self.series(seg)
        return compute_metrics(s["t_s"], s["rho_m"], s["a_P_m_s2"], s["sigma_rad"], s["saturated"],
                               s["range_m"]).as_dict()

    def summary(self) -> dict[str, Any]:
        st = self.stats
        out: dict[str, Any] = {
            "log": str(self.path), "format": self.format, "config": self.config_name,
            "messages": st.records, "decoded": st.decoded, "bad_frames": st.bad_frames,
            "skipped_bytes": st.skipped_bytes, "unknown_frames": st.unknown_frames, "truncated": st.truncated,
            "out_of_order": st.out_of_order, "duration_s": st.duration_s,
            "guidance_steps": len(self.rows), "engagements": len(self.segments),
            "engaged_from": self.engaged_from, "target_found": self.target_found,
            "open_loop": self.open_loop,
        }
        out.update(self.comparison.as_dict())
        out["engagement_spans_s"] = [[self.rows[a][0], self.rows[b - 1][0]]
                                     for a, b in self.segments if b > a]
        out.update(self.metrics())
        out["notes"] = list(self.notes)
        return out


def _link_rule(config: CompanionConfig) -> Callable[[Any], str] | None:
    # A telemetry log does not say which link a frame came in on. With one link (the usual case) it is the
    # vehicle link; with a separate target link, the target's own system id marks the target link.
    if not config.link.target_connect:
        return None
    target_sysid = config.target.system_id

    def link_of(msg: Any) -> str:
        return "target" if msg._header.srcSystem == target_sysid else "vehicle"

    return link_of


@contextlib.contextmanager
def _collector_paused() -> Iterator[None]:
    """Python's cyclic garbage collector off for the block, as it was afterwards.

    What the replay makes per message (decoded messages, states, commands) holds no reference cycle and
    is freed by reference counting as soon as it is used; what it keeps (the guidance rows, the setpoints
    for the comparison) grows with the log. The collector would find nothing, yet each of its full
    passes walks everything kept so far: on the benchmark log a third of the replay's time.
    """
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()


def replay(path: str | os.PathLike, config: CompanionConfig, *, engaged: str = "auto",
           csv_file: TextIO | None = None, progress: Callable[[float], None] | None = None) -> ReplayResult:
    """Feed a log to a :class:`Companion` built from ``config``; see the module docstring.

    ``engaged``: ``"log"`` follows the modes and the companion's own engagement logic as recorded (exact
    reproduction); ``"always"`` runs the law at every vehicle update with fresh data (:class:`AlwaysEngaged`:
    for logs flown without the companion); ``"auto"`` is ``"log"`` when the log holds setpoints of the
    companion (its own system and component), else ``"always"``.

    Raises :class:`~companion.tlog.LogFormatError` for a file that is not a supported log.
    """
    path = Path(path)
    fmt = check_log(path)
    stats = TlogStats()
    own = (config.link.system_id, config.link.component_id)
    vehicle_ids = (config.link.vehicle_system_id, config.link.vehicle_component_id)
    notes: list[str] = []
    if fmt == "dataflash":
        entries, info = dataflash_messages(path, vehicle_ids, config.target.system_id, stats)
        if config.target.kind != "adsb":
            notes.append("a DataFlash log holds another vehicle only as ADSB records: set [target] kind = "
                         "\"adsb\" and icao_address to use them")
        has_own = False
    else:
        index = scan_tlog(path)
        stats = index.stats
        entries = index.messages(index.of_types(REPLAY_TYPES), stats)
        from_own = (index.sysid == own[0]) & (index.compid == own[1])
        has_own = bool(np.any(from_own & index.of_types(SETPOINT_TYPES)))

    mode = engaged
    if mode == "auto":
        mode = "log" if has_own else "always"
    if mode not in ("log", "always"):
        raise ValueError(f"engaged must be auto, log or always, got {engaged!r}")

    size = max(stats.bytes_total, 1)
    source = LogSource(entries, own, _link_rule(config),
                       progress=(lambda: progress(stats.bytes_read / size)) if progress and fmt == "tlog"
                       else None)
    capture = SetpointCapture()
    # The engagements are the runs of guidance steps between resets of the law (StepLog.segments).
    steps = StepLog()
    observers = [steps] if csv_file is None else [GuidanceCsv(csv_file), steps]
    companion = Companion(config, capture, send_all=lambda m: None, host_clock=lambda: source.now_s,
                          engagement=AlwaysEngaged() if mode == "always" else None, observers=observers)
    with _collector_paused():
        run_loop(companion, source, should_stop=lambda: source.exhausted, host_clock=lambda: source.now_s,
                 poll_s=0.0)
        if progress is not None:
            progress(1.0)
        recorded = [m for _, m in source.sent if m.msgname in SETPOINT_TYPES]
        comparison = compare_setpoints(recorded, capture.messages)
    rows, segments = steps.rows, steps.segments()
    target_found = companion.tracker.accepted > 0
    if not target_found:
        notes.append(f"no target in this log for [target] kind = {config.target.kind!r}"
                     + (f", system {config.target.system_id}" if config.target.kind != "adsb" else
                        f", ICAO {config.target.icao_address}") + ": no guidance step could be computed")
    if fmt == "dataflash" and info["target_records"] == 0:
        notes.append("this DataFlash log has no ADSB records: it holds no target position")
    if companion.last_fix is None:
        notes.append(f"no GLOBAL_POSITION_INT from the vehicle (system {vehicle_ids[0]}, component "
                     f"{vehicle_ids[1]}) in this log")
    return ReplayResult(path, fmt, stats, config.name, mode, rows, segments, comparison, target_found, notes,
                        steps.events)
