"""Telemetry logs: round trip, compatibility with pymavlink, and every kind of damage."""

from __future__ import annotations

import random
import struct
from pathlib import Path

import numpy as np
import pytest
from fastcrc.crc16 import mcrf4xx
from pymavlink import mavutil
from pymavlink.dialects.v10 import ardupilotmega as mavlink1
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.tlog import (
    GENERATED,
    Decoders,
    LogFormatError,
    TlogIndex,
    TlogStats,
    TlogWriter,
    read_tlog,
    scan_tlog,
)
from companion.tlog.decode import Decoder, builder_source
from companion.tlog.frame import frame_crcs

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


def test_a_written_log_reads_back_whole_and_in_order(tmp_path):
    records = _messages(300)
    entries, stats = _read(_write(tmp_path / "a.tlog", records))
    assert stats.records == 300 and stats.decoded == 300
    assert (stats.bad_frames, stats.truncated, stats.out_of_order, stats.skipped_bytes) == (0, 0, 0, 0)
    assert [e.timestamp_us for e in entries] == [int(t * 1e6) for t, _ in records]
    assert entries[1].message.get_srcSystem() == 2 and entries[1].message.lon == 1491652000 - 1
    assert stats.duration_s == pytest.approx(2.99)


def test_pymavlink_reads_the_same_log(tmp_path):
    path = _write(tmp_path / "a.tlog", _messages(60))
    ours, _ = _read(path)
    conn = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    theirs = []
    while (msg := conn.recv_match()) is not None:
        theirs.append(msg)
    assert [m.to_dict() for m in theirs] == [e.message.to_dict() for e in ours]
    assert [m._timestamp for m in theirs] == pytest.approx([e.timestamp_us / 1e6 for e in ours])


def test_only_the_asked_types_are_decoded_but_all_are_checked(tmp_path):
    entries, stats = _read(_write(tmp_path / "a.tlog", _messages(90)), {"HEARTBEAT"})
    assert len(entries) == 30 and all(e.message.get_type() == "HEARTBEAT" for e in entries)
    assert stats.records == 90


def test_a_truncated_file_reads_up_to_the_cut(tmp_path):
    path = _write(tmp_path / "a.tlog", _messages(100))
    data = path.read_bytes()
    path.write_bytes(data[:-7])
    entries, stats = _read(path)
    assert len(entries) == 99 and stats.truncated == 1 and stats.bad_frames == 0


def test_garbage_between_frames_is_skipped_and_counted(tmp_path):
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


def test_a_frame_with_a_bad_crc_is_skipped_and_counted(tmp_path):
    records = _messages(50)
    damaged = bytearray(records[20][1])
    damaged[-1] ^= 0xFF
    records[20] = (records[20][0], bytes(damaged))
    entries, stats = _read(_write(tmp_path / "a.tlog", records))
    assert len(entries) == 49 and stats.bad_frames == 1
    assert 20 * 20 not in [e.message.time_boot_ms for e in entries if e.message.get_type() != "HEARTBEAT"]


def test_out_of_order_timestamps_are_kept_and_counted(tmp_path):
    records = _messages(30)
    records[10], records[11] = records[11], records[10]
    entries, stats = _read(_write(tmp_path / "a.tlog", records))
    assert len(entries) == 30 and stats.out_of_order == 1


@pytest.mark.parametrize(
    "content", [b"", b"hello, this is a text file\n" * 100, random.Random(7).randbytes(5000)],
    ids=["empty", "text", "random"],
)
def test_a_file_that_is_not_a_log_gets_one_clear_error(tmp_path, content):
    path = tmp_path / "notes.tlog"
    path.write_bytes(content)
    with pytest.raises(LogFormatError, match="not a telemetry log"):
        read_tlog(path)


def test_a_missing_file_is_reported():
    with pytest.raises(LogFormatError, match="no such file"):
        read_tlog("/nonexistent/x.tlog")


def test_the_writer_leaves_nothing_in_a_buffer(tmp_path):
    path = tmp_path / "live.tlog"
    w = TlogWriter(path)
    for t, frame in _messages(5):
        w.write(frame, t)
    # Not closed: another reader (or a post-mortem after SIGKILL) sees every record.
    entries, stats = _read(path)
    assert len(entries) == 5 and stats.truncated == 0
    w.close()


# ----------------------------------------------------------------------------------------------------
# The vectorised reader: CRC, index, decoding, damage (against pymavlink and the record-by-record reader)
# ----------------------------------------------------------------------------------------------------

GOLDEN_TLOG = Path(__file__).resolve().parent / "data" / "golden" / "companion.tlog"
STAMP = struct.Struct(">Q")


def _frame(msgtype, payload, *, seq=0, src=(1, 1), v1=False, signed=False):
    """A well-formed frame of ``msgtype`` with the raw ``payload`` (any length, any bytes)."""
    signed = signed and not v1
    if v1:
        head = struct.pack("<BBBBBB", 0xFE, len(payload), seq, *src, msgtype.id)
    else:
        head = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 1 if signed else 0, 0, seq, *src,
                           msgtype.id & 0xFFFF, msgtype.id >> 16)
    body = head + payload
    frame = body + struct.pack("<H", mcrf4xx(body[1:] + bytes([msgtype.crc_extra])))
    return frame + (bytes(range(13)) if signed else b"")


def _unknown_frame(rng, seq=0):
    """A well-formed MAVLink 2 frame of a message id the dialect does not know (CRC arbitrary)."""
    msgid = 0xFFFFF0 + rng.randrange(8)
    assert msgid not in mavlink.mavlink_map
    payload = rng.randbytes(rng.randrange(1, 40))
    head = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, seq, 3, 4, msgid & 0xFFFF, msgid >> 16)
    return head + payload + rng.randbytes(2)


def _many_types_log():
    """Records of many message types, MAVLink 2 (plain and signed) and MAVLink 1, by pymavlink's encoders."""
    v2 = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    target = mavlink.MAVLink(None, srcSystem=2, srcComponent=1)
    signed = mavlink.MAVLink(None, srcSystem=1, srcComponent=190)
    signed.signing.secret_key, signed.signing.sign_outgoing = bytes(range(32)), True
    signed.signing.link_id, signed.signing.timestamp = 3, 1000
    v1 = mavlink1.MAVLink(None, srcSystem=1, srcComponent=1)
    m2, m1 = mavlink, mavlink1
    frames = []
    for i in range(40):
        f = 0.1 * i - 1.7
        frames += [
            m2.MAVLink_global_position_int_message(20 * i, -353632610 + i, 1491652300, 584000, 50000, 800,
                                                   -300, 0, 9000).pack(v2),
            m2.MAVLink_global_position_int_message(20 * i, 0, 0, 0, 0, 0, 0, 0, 0).pack(target),  # all zeros
            m2.MAVLink_heartbeat_message(2, 3, 217, 4 + i, 4, 3).pack(v2),
            m2.MAVLink_attitude_message(20 * i, f, -f, 3.0, 1e-30, -0.0, float("inf")).pack(v2),
            m2.MAVLink_set_position_target_local_ned_message(20 * i, 1, 1, 1, 0b110111000000, f, 2 * f, -3.0,
                                                             0.5, 0, 0, 0, 0, 0, 0.1, 0).pack(signed),
            m2.MAVLink_position_target_local_ned_message(20 * i, 1, 3527, f, f, f, 0, 0, 0, 0, 0, 0, 0,
                                                         0).pack(v2),
            m2.MAVLink_named_value_float_message(20 * i, [b"rho", b"a_P", b"S", b"range_full"][i % 4],
                                                 f).pack(v2),
            m2.MAVLink_statustext_message(6, (b"status %d " % i) * (i % 6 + 1), i, 0).pack(v2),
            m2.MAVLink_command_ack_message(176, i % 5, 0, 0, 255, 190).pack(v2),
            m2.MAVLink_home_position_message(-353632610, 1491652300, 584000, 0.0, 0.0, 0.0, [1.0, 0, f, 0],
                                             0.0, 0.0, 0.0, 10 ** 12 + i).pack(v2),
            m2.MAVLink_adsb_vehicle_message(0xABCDEF, -353632610, 1491652300, 0, 584000, 9000, 1500, -20,
                                            b"CALL%d" % i, 14, 1, 0x1FF, 7000).pack(target),
            m2.MAVLink_follow_target_message(10 ** 9 + i, 1, -353632610, 1491652300, 584.5, [f, 1, 2],
                                             [0, 0, f], [1, 0, 0, 0], [0.1, 0.2, 0.3], [1, 2, f],
                                             2 ** 63 + i).pack(target),
            m2.MAVLink_param_value_message(b"GUID_%02d" % i, f, 9, 300, i).pack(signed),
            m1.MAVLink_attitude_message(20 * i, f, 0.2, 0.3, 0.4, 0.5, 0.6).pack(v1),
            m1.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(v1),
            m1.MAVLink_global_position_int_message(20 * i, -353632610, 1491652300, 1, 2, 3, 4, 5, 6).pack(v1),
            m1.MAVLink_statustext_message(4, b"v1 text %d" % i).pack(v1),
        ]
    return frames


def _same_message(ours, theirs):
    """Attribute by attribute, in order, of the same types, floats bit for bit (NaNs too)."""
    assert type(ours) is type(theirs)
    a, b = vars(ours), vars(theirs)
    assert list(a) == list(b)
    for key in a:
        x, y = a[key], b[key]
        if key == "_header":
            assert list(vars(x).items()) == list(vars(y).items()) and type(x) is type(y)
        else:
            assert type(x) is type(y), key
            if isinstance(x, float):
                assert struct.pack("<d", x) == struct.pack("<d", y), key
            elif isinstance(x, list):
                assert [type(v) for v in x] == [type(v) for v in y], key
                assert [struct.pack("<d", v) if isinstance(v, float) else v for v in x] == \
                    [struct.pack("<d", v) if isinstance(v, float) else v for v in y], key
            else:
                assert x == y, key
    assert ours.to_dict().keys() == theirs.to_dict().keys()


def _write_frames(path, frames, t0_us=1_700_000_000_000_000, step_us=1000):
    path.write_bytes(b"".join(STAMP.pack(t0_us + i * step_us) + f for i, f in enumerate(frames)))
    return path


def test_the_vectorised_crc_is_mavlinks_on_every_frame_of_the_golden_log():
    data = GOLDEN_TLOG.read_bytes()
    index = scan_tlog(GOLDEN_TLOG)
    # About 2,500 records; a regenerated record varies by a few tens with the start-up timing.
    assert len(index) > 2400 and index.stats.bad_frames == 0
    start = index.offset + 9
    # Header after the magic and payload: 9 + length in MAVLink 2, 5 + length in MAVLink 1.
    count = np.array([(9 if data[o + 8] == 0xFD else 5) + data[o + 9] for o in index.offset.tolist()])
    extra = np.array([mavlink.mavlink_map[i].crc_extra for i in index.msgid.tolist()])
    ours = frame_crcs(data, start, count, extra)
    ranges = list(zip(start.tolist(), count.tolist(), extra.tolist()))
    theirs = [mcrf4xx(data[s:s + c] + bytes([e])) for s, c, e in ranges]
    pymav = [mavlink.x25crc(data[s:s + c] + bytes([e])).crc for s, c, e in ranges]
    stored = [data[s + c] | data[s + c + 1] << 8 for s, c in zip(start.tolist(), count.tolist())]
    assert ours.tolist() == theirs == pymav == stored


def test_the_vectorised_crc_agrees_with_fastcrc_on_random_ranges():
    rng = random.Random(11)
    buf = rng.randbytes(5000)
    start = np.array([rng.randrange(0, 4700) for _ in range(3000)])
    count = np.array([rng.choice([0, 1, 2, 3, rng.randrange(0, 290)]) for _ in range(3000)])
    extra = np.array([rng.randrange(256) for _ in range(3000)])
    ours = frame_crcs(buf, start, count, extra).tolist()
    assert ours == [mcrf4xx(buf[s:s + c] + bytes([e])) for s, c, e in zip(start.tolist(), count.tolist(),
                                                                           extra.tolist())]
    assert len({(c, s % 2) for s, c in zip(start.tolist(), count.tolist())}) > 300  # many groups


def test_the_vectorised_check_agrees_with_the_scalar_check_on_corrupted_frames():
    rng = random.Random(5)
    types = list(mavlink.mavlink_map.values())
    frames = []
    for i in range(3000):
        msgtype = rng.choice(types)
        payload = rng.randbytes(rng.randrange(1, msgtype.unpacker.size + 1))
        frame = bytearray(_frame(msgtype, payload, seq=i % 256, v1=msgtype.id < 256 and rng.random() < 0.2,
                                 signed=rng.random() < 0.1))
        if rng.random() < 0.3:  # damage any byte but the magic and the length (the chain stays the same)
            at = rng.choice([2, 3, 4, 5, 6] + list(range(7 if frame[0] == 0xFE else 10, len(frame))))
            if not (frame[0] == 0xFD and at == 2):  # the signed flag changes the length
                frame[at] ^= 1 << rng.randrange(8)
        frames.append(bytes(frame))
    buf = b"".join(STAMP.pack(i) + f for i, f in enumerate(frames))
    starts = np.cumsum([0] + [8 + len(f) for f in frames[:-1]]).tolist()
    reference = _ScalarReader(buf)
    expected = [reference.check(s) is not None for s in starts]
    # The damage leaves every frame's length as it was: the scan keeps exactly the records the
    # record-by-record check finds sound, each where it starts, except that after an unsound one it
    # resumes at the next sound record of a known message id (one stretch of damage each).
    kept, stretches, skipping = [], 0, False
    for start, ok in zip(starts, expected):
        if not ok:
            stretches += not skipping
            skipping = True
        elif not (skipping and not reference.check(start)[2]):
            skipping = False
            kept.append(start)
    index = scan_tlog(buf)
    assert index.offset.tolist() == kept and index.stats.bad_frames == stretches
    assert 600 < expected.count(False) < 1000  # the damage was seen (some flips hit unknown ids' bytes)


def test_the_index_holds_every_record_with_its_fields(tmp_path):
    rng = random.Random(2)
    frames = _many_types_log()
    frames.insert(7, _unknown_frame(rng, 9))
    path = _write_frames(tmp_path / "many.tlog", frames)
    index = scan_tlog(path)
    assert isinstance(index, TlogIndex) and len(index) == len(frames) == index.stats.records
    assert index.stats.unknown_frames == 1 and index.stats.bad_frames == 0 and index.stats.decoded == 0
    offsets = np.cumsum([0] + [8 + len(f) for f in frames[:-1]])
    assert index.offset.tolist() == offsets.tolist()
    assert index.length.tolist() == [8 + len(f) for f in frames]
    assert index.timestamp_us.tolist() == [1_700_000_000_000_000 + i * 1000 for i in range(len(frames))]
    ids = [f[5] if f[0] == 0xFE else f[7] | f[8] << 8 | f[9] << 16 for f in frames]
    assert index.msgid.tolist() == ids
    assert index.sysid.tolist() == [f[3] if f[0] == 0xFE else f[5] for f in frames]
    assert index.compid.tolist() == [f[4] if f[0] == 0xFE else f[6] for f in frames]
    assert index.known.tolist() == [i in mavlink.mavlink_map for i in ids]
    assert [index.frame(i) for i in range(len(index))] == frames
    assert scan_tlog(path.read_bytes()).offset.tolist() == index.offset.tolist()  # from bytes too
    assert scan_tlog(bytearray(path.read_bytes())).msgid.tolist() == ids


def test_decoded_messages_are_those_pymavlink_decodes(tmp_path):
    frames = _many_types_log()
    path = _write_frames(tmp_path / "many.tlog", frames)
    stats = TlogStats()
    ours = list(read_tlog(path, stats=stats))
    parser = mavlink.MAVLink(None)
    theirs = [parser.decode(bytearray(f)) for f in frames]
    assert len(ours) == len(theirs) == stats.decoded == len(frames)
    assert len({m.get_type() for m in theirs}) == 12
    assert {f[0] for f in frames} == {0xFD, 0xFE} and any(f[2] & 1 for f in frames if f[0] == 0xFD)
    for entry, msg, frame in zip(ours, theirs, frames):
        _same_message(entry.message, msg)
        assert entry.message.get_msgbuf() == bytearray(frame) and isinstance(entry.message._msgbuf, bytearray)
        assert entry.message.to_dict() == msg.to_dict()
        assert str(entry.message) == str(msg)
        assert entry.message == msg  # pymavlink's own comparison (type, crc, seq, source, fields)
    # From a bytes index (message buffers are copied out of it) the same.
    for entry, msg in zip(scan_tlog(path.read_bytes()).messages(), theirs):
        _same_message(entry.message, msg)


def test_every_message_type_of_the_dialect_decodes_as_pymavlink_decodes_it(tmp_path):
    """Random payloads (NaNs and all), whole and truncated, MAVLink 1 and 2, of each type of the dialect."""
    rng = random.Random(17)
    frames = []
    for msgtype in mavlink.mavlink_map.values():
        size = msgtype.unpacker.size
        for _ in range(3):
            src = (rng.randrange(256), 1)
            frames.append(_frame(msgtype, rng.randbytes(size), seq=rng.randrange(256), src=src))
        frames.append(_frame(msgtype, rng.randbytes(rng.randrange(1, size + 1)), signed=True))
        if size <= 252:
            frames.append(_frame(msgtype, rng.randbytes(size + 3)))  # longer than the type's
        if msgtype.id < 256:
            frames.append(_frame(msgtype, rng.randbytes(rng.randrange(1, size + 1)), v1=True))
    rng.shuffle(frames)
    path = _write_frames(tmp_path / "all.tlog", frames)
    parser = mavlink.MAVLink(None)
    ours = list(read_tlog(path))
    assert len(ours) == len(frames) > 1500
    for entry, frame in zip(ours, frames):
        _same_message(entry.message, parser.decode(bytearray(frame)))
    assert all(GENERATED[i].vectorised for i in mavlink.mavlink_map)  # none fell back to pymavlink


def test_a_type_failing_the_self_check_is_decoded_by_pymavlink(tmp_path):
    frames = _many_types_log()
    index = scan_tlog(_write_frames(tmp_path / "many.tlog", frames))

    def swapped(msgid, keys, *args):  # a builder that gets two attributes the wrong way round
        source = builder_source(msgid, keys, *args)
        source = source.replace("o.lat = ", "o.LAT = ").replace("o.lon = ", "o.lat = ")
        return source.replace("o.LAT = ", "o.lon = ")

    position = Decoder(mavlink.MAVLink_global_position_int_message, source=swapped)
    heartbeat = Decoder(mavlink.MAVLink_heartbeat_message, source=swapped)
    assert not position.vectorised and heartbeat.vectorised
    parser = mavlink.MAVLink(None)
    for decoder, name in ((position, "GLOBAL_POSITION_INT"), (heartbeat, "HEARTBEAT")):
        rows = np.flatnonzero(index.of_types({name}))
        ours = decoder.decode(index, rows)
        assert len(ours) == len(rows) > 0
        for entry, i in zip(ours, rows.tolist()):
            _same_message(entry.message, parser.decode(bytearray(frames[i])))


def test_masks_select_records_by_type_and_by_source(tmp_path):
    frames = _many_types_log()
    index = scan_tlog(_write_frames(tmp_path / "many.tlog", frames))
    positions = index.of_types({"GLOBAL_POSITION_INT"})
    assert positions.sum() == 120
    from_target = positions & (index.sysid == 2)
    got = list(index.messages(from_target))
    assert len(got) == 40 and all(e.message.get_srcSystem() == 2 and e.message.lat == 0 for e in got)
    assert [e.timestamp_us for e in got] == index.timestamp_us[from_target].tolist()
    signed = index.of_types({"SET_POSITION_TARGET_LOCAL_NED", "PARAM_VALUE"})
    assert {e.message.get_type() for e in index.messages(signed)} == {"SET_POSITION_TARGET_LOCAL_NED",
                                                                       "PARAM_VALUE"}
    assert (index.compid[signed] == 190).all()
    everything = list(index.messages())
    assert [e.message.get_msgbuf() for e in everything] == [bytearray(f) for f in frames]
    stats = TlogStats()
    assert len(list(index.messages(np.ones(len(index), bool), stats))) == len(frames) == stats.decoded
    assert stats.bytes_read == len(index.data)
    assert list(index.messages(np.zeros(len(index), bool))) == []
    with pytest.raises(ValueError, match="unknown MAVLink message type"):
        index.of_types({"NO_SUCH_MESSAGE"})
    with pytest.raises(ValueError, match="boolean mask"):
        index.messages(np.ones(3, bool))


def test_a_non_log_is_refused_by_scan_tlog(tmp_path):
    with pytest.raises(LogFormatError, match="not a telemetry log"):
        scan_tlog(b"hello, this is a text file\n" * 100)
    with pytest.raises(LogFormatError, match="no such file"):
        scan_tlog(tmp_path / "missing.tlog")


def test_messages_are_made_lazily(tmp_path):
    frames = _many_types_log() * 20
    path = _write_frames(tmp_path / "long.tlog", frames)
    stats = TlogStats()
    it = read_tlog(path, stats=stats)
    assert stats.records == 0  # nothing read before the iteration starts
    first = next(it)
    assert first.message.get_type() == "GLOBAL_POSITION_INT"
    assert stats.records == len(frames) and stats.decoded < 500 and 0 <= stats.bytes_read < stats.bytes_total
    assert sum(1 for _ in it) == len(frames) - 1 and stats.decoded == len(frames)
    assert stats.bytes_read == stats.bytes_total


# -- damage: the vectorised reader against the record-by-record reader it replaced

class _ScalarReader:
    """The record-by-record reader read_tlog was before the vectorised scan, kept here as the reference."""

    def __init__(self, buf):
        self.buf, self.size, self.stats = buf, len(buf), TlogStats(bytes_total=len(buf))

    def check(self, pos):
        buf, size = self.buf, self.size
        m = pos + 8
        if m + 10 > size:
            return None
        magic = buf[m]
        if magic == 0xFD:
            plen = buf[m + 1]
            end = m + 10 + plen
            length = 12 + plen + (13 if buf[m + 2] & 1 else 0)
            msgid = buf[m + 7] | (buf[m + 8] << 8) | (buf[m + 9] << 16)
        elif magic == 0xFE:
            plen = buf[m + 1]
            end = m + 6 + plen
            length = 8 + plen
            msgid = buf[m + 5]
        else:
            return None
        if m + length > size:
            return None
        msgtype = mavlink.mavlink_map.get(msgid)
        if msgtype is None:
            return 8 + length, msgid, False
        if mcrf4xx(buf[m + 1:end] + bytes((msgtype.crc_extra,))) != buf[end] | (buf[end + 1] << 8):
            return None
        return 8 + length, msgid, True

    def resync(self, pos):
        buf, size = self.buf, self.size
        candidate = pos + 1
        while candidate + 8 < size:
            hits = [h for h in (buf.find(b"\xfd", candidate + 8), buf.find(b"\xfe", candidate + 8)) if h >= 0]
            if not hits:
                return size
            start = min(hits) - 8
            checked = self.check(start)
            if checked is not None and checked[2]:
                return start
            candidate = start + 1
        return size

    def looks_cut(self, pos):
        m = pos + 8
        if m + 2 > self.size:
            return True
        if self.buf[m] not in (0xFD, 0xFE):
            return False
        if self.buf[m] == 0xFD:
            if m + 10 > self.size:
                return True
            return m + 12 + self.buf[m + 1] + (13 if self.buf[m + 2] & 1 else 0) > self.size
        if m + 6 > self.size:
            return True
        return m + 8 + self.buf[m + 1] > self.size

    def records(self):
        """(timestamp, frame) of each decodable record, in order; the counts in self.stats."""
        buf, size, stats = self.buf, self.size, self.stats
        last_stamp, pos, out = -1, 0, []
        while pos < size:
            if size - pos < 16:
                stats.truncated = 1
                stats.skipped_bytes += size - pos
                break
            checked = self.check(pos)
            if checked is None:
                nxt = self.resync(pos)
                if nxt >= size and self.looks_cut(pos):
                    stats.truncated = 1
                else:
                    stats.bad_frames += 1
                stats.skipped_bytes += nxt - pos
                pos = nxt
                continue
            length, msgid, known = checked
            stamp = STAMP.unpack_from(buf, pos)[0]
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
            else:
                out.append((stamp, bytes(buf[pos + 8:pos + length])))
                stats.decoded += 1
            pos += length
        stats.bytes_read = size
        return out


def _damaged_log(seed):
    """A long sound log, then damage of every kind at random places."""
    rng = random.Random(seed)
    frames = _many_types_log()
    records = []
    t = 1_700_000_000_000_000
    for i in range(1500):
        t += rng.randrange(0, 3000)
        frame = _unknown_frame(rng, i % 256) if rng.random() < 0.02 else frames[rng.randrange(len(frames))]
        records.append(STAMP.pack(t) + frame)
    data = bytearray(b"".join(records))
    for _ in range(rng.randrange(1, 12)):
        kind = rng.choice(["flip", "flip", "garbage", "magic", "delete", "stamp"])
        at = rng.randrange(len(data))
        if kind == "flip":
            data[at] ^= 1 << rng.randrange(8)
        elif kind == "garbage":
            junk = rng.randbytes(rng.randrange(1, 80))
            data[at:at] = junk + rng.choice([b"", b"\xfd", b"\xfe\x00", b"\xfd\x05"])
        elif kind == "magic":  # a false frame start: magic and header of a known type
            data[at:at] = b"\xfd" + bytes([rng.randrange(60)]) + bytes(8)
        elif kind == "delete":
            del data[at:at + rng.randrange(1, 30)]
        else:  # a timestamp byte: out of order, or far in the future
            data[(at // 8) * 8] ^= 0x40
    if rng.random() < 0.5:
        del data[len(data) - rng.randrange(1, 60):]
    return bytes(data)


@pytest.mark.parametrize("seed", range(40))
def test_damage_is_found_and_counted_as_the_record_by_record_reader_did(tmp_path, seed):
    data = _damaged_log(seed)
    path = tmp_path / "damaged.tlog"
    path.write_bytes(data)
    reference = _ScalarReader(data)
    expected = reference.records()
    stats = TlogStats()
    got = [(e.timestamp_us, bytes(e.message.get_msgbuf())) for e in read_tlog(path, stats=stats)]
    assert got == expected
    assert stats == reference.stats
    index = scan_tlog(path)
    assert (index.stats.records, index.stats.bad_frames, index.stats.skipped_bytes, index.stats.truncated,
            index.stats.out_of_order, index.stats.unknown_frames) == (
        reference.stats.records, reference.stats.bad_frames, reference.stats.skipped_bytes,
        reference.stats.truncated, reference.stats.out_of_order, reference.stats.unknown_frames)


def test_the_damage_seeds_cover_every_kind_of_damage():
    keys = ("records", "bad_frames", "skipped_bytes", "truncated", "out_of_order", "unknown_frames")
    totals = dict.fromkeys(keys, 0)
    for seed in range(40):
        reference = _ScalarReader(_damaged_log(seed))
        reference.records()
        for key in totals:
            totals[key] += getattr(reference.stats, key)
    assert totals == {"records": 59762, "bad_frames": 223, "skipped_bytes": 17183, "truncated": 26,
                      "out_of_order": 6618, "unknown_frames": 1214}


def test_damage_in_the_middle_of_a_long_sound_run_is_counted_exactly(tmp_path):
    records = _messages(30000)
    damaged = {5000: "crc", 5001: "crc", 17000: "garbage", 29000: "crc"}
    out = []
    for i, (t, frame) in enumerate(records):
        frame = bytearray(frame)
        if damaged.get(i) == "crc":
            frame[12] ^= 0xFF
        out.append(STAMP.pack(int(t * 1e6)) + bytes(frame))
        if damaged.get(i) == "garbage":
            out.append(b"\x00" * 33)
    path = tmp_path / "long.tlog"
    path.write_bytes(b"".join(out))
    stats = TlogStats()
    entries = list(read_tlog(path, stats=stats))
    assert len(entries) == stats.records == 30000 - 3
    bad_bytes = sum(8 + len(records[i][1]) for i in (5000, 5001, 29000)) + 33
    assert (stats.bad_frames, stats.skipped_bytes, stats.truncated) == (3, bad_bytes, 0) == (3, 139, 0)
    lost = {int(records[i][0] * 1e6) for i in (5000, 5001, 29000)}
    assert lost.isdisjoint(e.timestamp_us for e in entries)


def test_a_frame_pymavlink_refuses_is_counted_and_left_out(tmp_path, monkeypatch):
    # Never seen on a CRC-checked frame; forced here on the types decoded by pymavlink frame by frame.
    frames = _many_types_log()
    path = _write_frames(tmp_path / "many.tlog", frames)
    real_decode = mavlink.MAVLink.decode

    def refusing(self, msgbuf):
        if msgbuf[0] == 0xFE and msgbuf[5] == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            raise mavlink.MAVError("refused")
        return real_decode(self, msgbuf)

    monkeypatch.setattr(mavlink.MAVLink, "decode", refusing)
    stats = TlogStats()
    ours = list(read_tlog(path, stats=stats, decoders=Decoders(generated=False)))  # every type by decode
    kept = [f for f in frames if not (f[0] == 0xFE and f[5] == mavlink.MAVLINK_MSG_ID_HEARTBEAT)]
    assert len(frames) - len(kept) == 40
    assert [bytes(e.message.get_msgbuf()) for e in ours] == kept
    assert (stats.records, stats.decoded, stats.bad_frames) == (len(frames), len(kept), 40)
