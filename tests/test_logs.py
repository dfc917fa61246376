"""Telemetry logs: round trip, compatibility with pymavlink, and every kind of damage."""

from __future__ import annotations

import random

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.logs import LogFormatError, TlogStats, TlogWriter, read_tlog

T0 = 1.7e9


def _messages(n):
    vehicle = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    target = mavlink.MAVLink(None, srcSystem=2, srcComponent=1)
    out = []
    for i in range(n):
        if i % 3 == 0:
            msg, enc = mavlink.MAVLink_global_position_int_message(
                20 * i, -353632610 + i, 1491652300, 584000, 50000, 800, -300, 0, 9000), vehicle
        elif i % 3 == 1:
            msg, enc = mavlink.MAVLink_global_position_int_message(
                20 * i, -353632000, 1491652000 - i, 584000, 50000, 100, 100, 0, 65535), target
        else:
            msg, enc = mavlink.MAVLink_heartbeat_message(2, 3, 217, 4, 4, 3), vehicle
        out.append((T0 + 0.01 * i, msg.pack(enc)))
    return out


def _write(path, records):
    with TlogWriter(path) as w:
        for t, frame in records:
            w.write(frame, t)
    return path


def _read(path, types=None):
    stats = TlogStats()
    entries = list(read_tlog(path, types, stats))
    return entries, stats


def test_that_a_written_log_reads_back_whole_and_in_order(tmp_path):
    records = _messages(300)
    entries, stats = _read(_write(tmp_path / "a.tlog", records))
    assert stats.records == 300 and stats.decoded == 300
    assert (stats.bad_frames, stats.truncated, stats.out_of_order, stats.skipped_bytes) == (0, 0, 0, 0)
    assert [e.timestamp_us for e in entries] == [int(t * 1e6) for t, _ in records]
    assert entries[1].message.get_srcSystem() == 2 and entries[1].message.lon == 1491652000 - 1
    assert stats.duration_s == pytest.approx(2.99)


def test_that_pymavlink_reads_the_same_log(tmp_path):
    path = _write(tmp_path / "a.tlog", _messages(60))
    ours, _ = _read(path)
    conn = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    theirs = []
    while (msg := conn.recv_match()) is not None:
        theirs.append(msg)
    assert [m.to_dict() for m in theirs] == [e.message.to_dict() for e in ours]
    assert [m._timestamp for m in theirs] == pytest.approx([e.timestamp_us / 1e6 for e in ours])


def test_that_only_the_asked_types_are_decoded_but_all_are_checked(tmp_path):
    entries, stats = _read(_write(tmp_path / "a.tlog", _messages(90)), {"HEARTBEAT"})
    assert len(entries) == 30 and all(e.message.get_type() == "HEARTBEAT" for e in entries)
    assert stats.records == 90


def test_that_a_truncated_file_reads_up_to_the_cut(tmp_path):
    path = _write(tmp_path / "a.tlog", _messages(100))
    data = path.read_bytes()
    path.write_bytes(data[:-7])
    entries, stats = _read(path)
    assert len(entries) == 99 and stats.truncated == 1 and stats.bad_frames == 0


def test_that_garbage_between_frames_is_skipped_and_counted(tmp_path):
    records = _messages(100)
    path = tmp_path / "a.tlog"
    with TlogWriter(path) as w:
        for i, (t, frame) in enumerate(records):
            w.write(frame, t)
            if i in (10, 50):
                w._fh.write(random.Random(i).randbytes(37) + b"\xfd\xfe\x00garbage")
    entries, stats = _read(path)
    assert len(entries) == 100
    assert stats.bad_frames == 2 and stats.skipped_bytes == 2 * (37 + 10)


def test_that_a_frame_with_a_bad_crc_is_skipped_and_counted(tmp_path):
    records = _messages(50)
    damaged = bytearray(records[20][1])
    damaged[-1] ^= 0xFF
    records[20] = (records[20][0], bytes(damaged))
    entries, stats = _read(_write(tmp_path / "a.tlog", records))
    assert len(entries) == 49 and stats.bad_frames == 1
    assert 20 * 20 not in [e.message.time_boot_ms for e in entries if e.message.get_type() != "HEARTBEAT"]


def test_that_out_of_order_timestamps_are_kept_and_counted(tmp_path):
    records = _messages(30)
    records[10], records[11] = records[11], records[10]
    entries, stats = _read(_write(tmp_path / "a.tlog", records))
    assert len(entries) == 30 and stats.out_of_order == 1


@pytest.mark.parametrize(
    "content", [b"", b"hello, this is a text file\n" * 100, random.Random(7).randbytes(5000)],
    ids=["empty", "text", "random"],
)
def test_that_a_file_that_is_not_a_log_gets_one_clear_error(tmp_path, content):
    path = tmp_path / "notes.tlog"
    path.write_bytes(content)
    with pytest.raises(LogFormatError, match="not a telemetry log"):
        read_tlog(path)


def test_that_a_missing_file_is_reported():
    with pytest.raises(LogFormatError, match="no such file"):
        read_tlog("/nonexistent/x.tlog")


def test_that_the_writer_leaves_nothing_in_a_buffer(tmp_path):
    path = tmp_path / "live.tlog"
    w = TlogWriter(path)
    for t, frame in _messages(5):
        w.write(frame, t)
    # Not closed: another reader (or a post-mortem after SIGKILL) sees every record.
    entries, stats = _read(path)
    assert len(entries) == 5 and stats.truncated == 0
    w.close()
