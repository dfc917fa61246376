"""enclose replay: the golden engagement, open-loop what-ifs, every kind of damaged input, other formats."""

from __future__ import annotations

import csv
import json
import random
import shutil
import struct
from pathlib import Path

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from companion.replay import REPRODUCED_REL_DIFF
from companion.tlog import TlogStats, read_tlog
from enclose.cli import main

GOLDEN = Path(__file__).resolve().parent / "data" / "golden"
TLOG = GOLDEN / "companion.tlog"
CONFIG = GOLDEN / "config.toml"


COUNTS = ("messages", "bad_frames", "skipped_bytes", "truncated", "out_of_order", "guidance_steps",
          "setpoints_recorded", "setpoints_bit_exact", "max_setpoint_rel_diff")


def _replay(capsys, *args: str) -> dict:
    rc = main(["replay", *map(str, args), "--json"])
    out = capsys.readouterr().out
    assert rc == 0
    result = json.loads(out)
    with capsys.disabled():  # the counts, for a reader of `pytest -s`
        print(f"\n  replay {Path(str(args[0])).name}: " + ", ".join(f"{k} {result[k]}" for k in COUNTS))
    return result


def _records(path: Path) -> list[tuple[int, bytes]]:
    """(timestamp_us, frame) of every record of a sound log, by frame lengths (the file is ours)."""
    data, out, pos = path.read_bytes(), [], 0
    while pos < len(data):
        stamp = struct.unpack_from(">Q", data, pos)[0]
        m = pos + 8
        length = 12 + data[m + 1] + (13 if data[m + 2] & 1 else 0) if data[m] == 0xFD else 8 + data[m + 1]
        out.append((stamp, data[m:m + length]))
        pos = m + length
    return out


def _write(path: Path, records) -> Path:
    path.write_bytes(b"".join(struct.pack(">Q", t) + f for t, f in records))
    return path


def _copy_golden(tmp_path: Path) -> Path:
    """The golden folder (log, config.toml, run.json) in tmp_path, so damaged copies find their config."""
    folder = tmp_path / "rec"
    shutil.copytree(GOLDEN, folder)
    return folder / "companion.tlog"


# ----------------------------------------------------------------------------------------------------
# The golden engagement
# ----------------------------------------------------------------------------------------------------

def test_replay_reproduces_the_golden_command_trace(capsys, tmp_path):
    out = _replay(capsys, TLOG, "--csv", tmp_path / "replay.csv")
    assert out["setpoints_recorded"] > 300
    assert out["setpoints_recomputed"] == out["setpoints_matched"] == out["setpoints_recorded"]
    assert out["max_setpoint_rel_diff"] <= REPRODUCED_REL_DIFF
    assert out["setpoints_bit_exact"] == out["setpoints_recorded"]  # the real target: the same float32s
    assert out["open_loop"] is False and out["engaged_from"] == "log"
    assert (out["bad_frames"], out["truncated"], out["out_of_order"]) == (0, 0, 0)
    assert out["guidance_steps"] == out["setpoints_recorded"] and out["engagements"] >= 1
    for key in ("messages", "duration_s", "settle_time_s", "rho_rms_m", "energy_m2ps3", "min_range_m"):
        assert key in out
    # The recomputed series is the live one, column for column, except the host time of the live send.
    live = list(csv.DictReader(open(GOLDEN / "guidance.csv", newline="")))
    again = list(csv.DictReader(open(tmp_path / "replay.csv", newline="")))
    assert len(again) == len(live) == out["guidance_steps"]
    for a, b in zip(live, again):
        assert {k for k in a if a[k] != b[k]} <= {"sent_s"}


def test_pymavlink_reads_the_companion_log_whole():
    conn = mavutil.mavlink_connection(str(TLOG), dialect="ardupilotmega")
    types = {}
    while (m := conn.recv_match()) is not None:
        types[m.get_type()] = types.get(m.get_type(), 0) + 1
    stats = TlogStats()
    assert sum(1 for _ in read_tlog(TLOG, stats=stats)) == sum(types.values()) == stats.records
    assert types["SET_POSITION_TARGET_LOCAL_NED"] > 300 and types["GLOBAL_POSITION_INT"] > 300


def test_the_record_publishes_named_values_at_about_2_hz_of_vehicle_time():
    named = [e.message for e in read_tlog(TLOG, {"NAMED_VALUE_FLOAT"})]
    names = {m.name for m in named}
    assert names == {"rho", "a_P", "S", "range"}
    stamps = sorted({m.time_boot_ms for m in named})
    gaps = [b - a for a, b in zip(stamps, stamps[1:])]
    # On a 2 Hz grid of vehicle time (a step late by one control period is followed by an early one);
    # longer gaps only while not commanding.
    assert 400 <= min(gaps) and sorted(gaps)[len(gaps) // 2] == 500


def test_another_config_is_an_open_loop_what_if(capsys, tmp_path):
    text = CONFIG.read_text()
    variant = tmp_path / "variant.toml"
    variant.write_text(text.replace("alpha1 = 0.7 ", "alpha1 = 1.4 ").replace(
        'curvature = "unknown"', 'curvature = "known"'))
    assert variant.read_text() != text
    out = _replay(capsys, TLOG, variant)
    assert out["open_loop"] is True
    assert out["max_setpoint_rel_diff"] > 1e-3
    assert out["guidance_steps"] == out["setpoints_recorded"]  # the same instants, other commands
    # The config may also follow an option: it is still the one replayed (the one beside the log would
    # reproduce the run, not print OPEN LOOP).
    assert main(["replay", str(TLOG), "--engaged", "auto", str(variant)]) == 0
    assert "OPEN LOOP" in capsys.readouterr().out


def test_plots_and_the_table_come_out(capsys, tmp_path):
    rc = main(["replay", str(TLOG), "--out", str(tmp_path / "fig")])
    text = capsys.readouterr().out
    assert rc == 0
    for line in ("messages read", "bad frames skipped", "engagements found", "duration", "energy_m2ps3"):
        assert line in text
    assert sorted(p.name for p in (tmp_path / "fig").iterdir()) == [
        "companion_rho_aP.png", "companion_sigma_S.png", "companion_target_frame.png",
        "companion_trajectory.png"]


def test_a_log_without_our_setpoints_is_replayed_open_loop_at_every_update(capsys, tmp_path):
    # What MAVProxy or QGroundControl would have recorded: the vehicle and the target, nothing of ours,
    # and the ground station's own HEARTBEAT (system 255, component 190) once a second.
    gcs = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    foreign, next_beat = [], 0
    for t, f in _records(TLOG):
        if (f[5], f[6]) == (1, 191):
            continue
        if t >= next_beat:
            foreign.append((t, mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(gcs)))
            next_beat = t + 1_000_000
        foreign.append((t, f))
    path = _write(tmp_path / "mavproxy.tlog", foreign)
    out = _replay(capsys, path, CONFIG)
    assert out["engaged_from"] == "always" and out["open_loop"] is True
    assert out["setpoints_recorded"] == 0 and out["max_setpoint_rel_diff"] is None
    assert out["guidance_steps"] > 400 and out["target_found"] is True


def test_sysid_options_select_the_vehicle_and_the_target(capsys, tmp_path):
    out = _replay(capsys, TLOG, "--target-sysid", 7)
    assert out["target_found"] is False and out["guidance_steps"] == 0
    assert any("no target" in n for n in out["notes"])
    out = _replay(capsys, TLOG, "--vehicle-sysid", 9)
    assert out["guidance_steps"] == 0 and any("no GLOBAL_POSITION_INT" in n for n in out["notes"])


# ----------------------------------------------------------------------------------------------------
# Damaged input: skipped, counted, and the replay finishes
# ----------------------------------------------------------------------------------------------------

def test_a_truncated_log_replays_up_to_the_cut(capsys, tmp_path):
    path = _copy_golden(tmp_path)
    whole = _replay(capsys, path)
    path.write_bytes(path.read_bytes()[:-7])
    out = _replay(capsys, path)
    assert out["truncated"] == 1 and out["bad_frames"] == 0
    assert out["messages"] == whole["messages"] - 1


def test_garbage_bytes_are_skipped_and_counted(capsys, tmp_path):
    path = _copy_golden(tmp_path)
    recs = _records(path)
    junk = [random.Random(k).randbytes(40) for k in range(3)]
    data = b""
    for i, (t, f) in enumerate(recs):
        data += struct.pack(">Q", t) + f
        if i in (100, 900, 1800):
            data += junk[(100, 900, 1800).index(i)]
    path.write_bytes(data)
    out = _replay(capsys, path)
    assert out["bad_frames"] == 3 and out["skipped_bytes"] == 120
    assert out["messages"] == len(recs)
    assert out["max_setpoint_rel_diff"] == 0.0  # nothing of the engagement was lost


def test_frames_with_a_bad_crc_are_skipped_and_counted(capsys, tmp_path):
    path = _copy_golden(tmp_path)
    recs = _records(path)
    damaged = [500, 501, 1500, 2000]
    for i in damaged:
        t, f = recs[i]
        recs[i] = (t, f[:-1] + bytes([f[-1] ^ 0x5A]))
    out = _replay(capsys, _write(path, recs))
    assert out["bad_frames"] == 3  # two neighbours are one damaged stretch
    assert out["messages"] == len(recs) - len(damaged)
    assert out["guidance_steps"] > 300


def test_out_of_order_timestamps_are_counted_and_replay_finishes(capsys, tmp_path):
    path = _copy_golden(tmp_path)
    recs = _records(path)
    swapped, i = 0, 300
    while swapped < 2:
        # Two records of different receipt times written in the wrong order: one earlier stamp after a later.
        if recs[i - 1][0] < recs[i][0] < recs[i + 1][0] < recs[i + 2][0]:
            recs[i], recs[i + 1] = recs[i + 1], recs[i]
            swapped, i = swapped + 1, i + 900
        i += 1
    out = _replay(capsys, _write(path, recs))
    assert out["out_of_order"] == 2 and out["bad_frames"] == 0
    assert out["messages"] == len(recs) and out["guidance_steps"] > 300


@pytest.mark.parametrize("content", [b"", b"time,x,y\n0,1,2\n" * 200, random.Random(3).randbytes(20000)],
                         ids=["empty", "csv", "random"])
def test_a_file_that_is_not_a_log_gets_one_line_and_exit_2(capsys, tmp_path, content):
    path = tmp_path / "rec" / "notes.tlog"
    path.parent.mkdir()
    shutil.copy(CONFIG, path.parent / "config.toml")
    path.write_bytes(content)
    rc = main(["replay", str(path), "--json"])
    err = capsys.readouterr().err
    assert rc == 2 and len(err.strip().splitlines()) == 1 and "not a telemetry log" in err


def test_a_px4_ulog_is_refused_in_one_line(capsys, tmp_path):
    path = tmp_path / "flight.ulg"
    path.write_bytes(b"ULog\x01\x12\x35\x01" + bytes(100))
    rc = main(["replay", str(path), str(CONFIG)])
    err = capsys.readouterr().err
    assert rc == 2 and len(err.strip().splitlines()) == 1 and "ULog" in err


def test_a_missing_config_is_one_line(capsys, tmp_path):
    path = tmp_path / "a.tlog"
    shutil.copy(TLOG, path)
    rc = main(["replay", str(path)])
    assert rc == 2 and "enclose replay LOG CONFIG" in capsys.readouterr().err


# ----------------------------------------------------------------------------------------------------
# ArduPilot DataFlash
# ----------------------------------------------------------------------------------------------------

def _df_fmt(msg_id: int, name: str, fmt: str, columns: str) -> bytes:
    length = 3 + struct.calcsize("<" + fmt.replace("n", "4s").replace("N", "16s").replace("Z", "64s")
                                 .replace("L", "i").replace("e", "i").replace("c", "h").replace("C", "H")
                                 .replace("M", "B"))
    return b"\xa3\x95\x80" + struct.pack("<BB4s16s64s", msg_id, length, name.encode(), fmt.encode(),
                                          columns.encode())


def _dataflash(path: Path, with_target: bool) -> Path:
    """A minimal DataFlash log: a copter circling a target that ADS-B reports (DFReader format)."""
    import math

    out = _df_fmt(128, "FMT", "BBnNZ", "Type,Length,Name,Format,Columns")
    out += _df_fmt(129, "GPS", "QBIHLLeffff", "TimeUS,Status,GMS,GWk,Lat,Lng,Alt,Spd,GCrs,VZ,Yaw")
    out += _df_fmt(130, "MODE", "QMBB", "TimeUS,Mode,ModeNum,Rsn")
    out += _df_fmt(131, "ATT", "Qffffff", "TimeUS,DesRoll,Roll,DesPitch,Pitch,DesYaw,Yaw")
    out += _df_fmt(132, "ADSB", "QIiiiHHhH", "TimeUS,ICAO_address,Lat,Lng,Alt,Heading,Hor_vel,Ver_vel,Squark")
    lat0, lon0 = -35.363261, 149.165230
    m_per_deg = 111_320.0
    out += b"\xa3\x95" + bytes([130]) + struct.pack("<QBBB", 1_000_000, 4, 4, 1)  # GUIDED
    for k in range(600):  # 30 s at 20 Hz
        t = k * 0.05
        w = 8.0 / 35.0
        tx, ty = 0.0, 0.5 * t
        x, y = tx + 35.0 * math.cos(w * t), ty + 35.0 * math.sin(w * t)
        ve, vn = -8.0 * math.sin(w * t), 8.0 * math.cos(w * t) + 0.5
        course = math.degrees(math.atan2(ve, vn)) % 360.0
        lat = lat0 + y / m_per_deg
        lon = lon0 + x / (m_per_deg * math.cos(math.radians(lat0)))
        t_us = 1_000_000 + int(t * 1e6)
        out += b"\xa3\x95" + bytes([131]) + struct.pack("<Qffffff", t_us, 0, 0, 0, 0, course, course)
        out += b"\xa3\x95" + bytes([129]) + struct.pack(
            "<QBIHiiiffff", t_us, 3, 100_000_000 + t_us // 1000, 2400, int(lat * 1e7), int(lon * 1e7), 60000,
            math.hypot(ve, vn), course, 0.0, 0.0)
        if with_target and k % 2 == 0:
            tlat = lat0 + ty / m_per_deg
            out += b"\xa3\x95" + bytes([132]) + struct.pack(
                "<QIiiiHHhH", t_us, 0xABCDEF, int(tlat * 1e7), int(lon0 * 1e7), 584000, 0, 50, 0, 1200)
    path.write_bytes(out)
    return path


def _adsb_config(tmp_path: Path) -> Path:
    text = CONFIG.read_text().replace('kind = "global_position_int"',
                                      'kind = "adsb"\nicao_address = 11259375')
    path = tmp_path / "adsb.toml"
    path.write_text(text.replace("engage = true ", "engage = false "))
    return path


def test_a_dataflash_log_with_adsb_target_is_replayed(capsys, tmp_path):
    path = _dataflash(tmp_path / "00000042.BIN", with_target=True)
    out = _replay(capsys, path, _adsb_config(tmp_path))
    assert out["format"] == "dataflash" and out["target_found"] is True
    assert out["guidance_steps"] > 500 and out["open_loop"] is True
    assert 30.0 < out["min_range_m"] < 40.0  # the copter circles the target at 35 m


def test_a_dataflash_log_without_target_says_so(capsys, tmp_path):
    path = _dataflash(tmp_path / "00000043.BIN", with_target=False)
    out = _replay(capsys, path, _adsb_config(tmp_path))
    assert out["target_found"] is False and out["guidance_steps"] == 0
    assert any("no ADSB records" in n for n in out["notes"])


def test_a_file_that_is_not_a_log_is_refused_before_any_config_is_needed(capsys, tmp_path):
    junk = tmp_path / "notes.tlog"  # no config.toml beside it, and none given
    junk.write_bytes(b"not a log\n" * 300)
    rc = main(["replay", str(junk)])
    err = capsys.readouterr().err
    assert rc == 2 and "not a telemetry log" in err
    assert err.strip().count("\n") == 0


# ----------------------------------------------------------------------------------------------------
# Setpoint comparison
# ----------------------------------------------------------------------------------------------------

def _setpoints():
    return [
        mavlink2.MAVLink_set_position_target_local_ned_message(
            1200, 1, 1, 1, 1031, 0.0, 0.0, 0.0, 7.25, -3.5, 0.0, 0.75, 1.5, 0.0, 0.0, -0.125),
        mavlink2.MAVLink_set_attitude_target_message(
            1200, 1, 1, 7, [0.96, 0.0, 0.0, -0.28], 0.0, 0.0, 0.0, 0.6),
        mavlink2.MAVLink_command_int_message(1, 1, 0, 43002, 0, 0, 0.0, 271.5, 4.0, 0.0, 0, 0, 0.0),
        mavlink2.MAVLink_set_position_target_global_int_message(
            1200, 1, 1, 6, 3527, -353632610, 1491652300, 20.0, 1.0, 2.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
    ]


def test_a_recomputed_setpoint_packs_as_its_sender_packed_it():
    from companion.setpoint_compare import wire_payload

    sender = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    for message in _setpoints():
        frame = message.pack(sender)
        payload = bytes(frame[10:10 + frame[1]])  # MAVLink 2 strips the trailing zero bytes
        full = wire_payload(message)
        assert len(full) == message.unpacker.size
        assert full[:len(payload)] == payload and not any(full[len(payload):]), message.get_type()


def test_the_comparison_pairs_setpoints_and_measures_the_largest_difference():
    from companion.setpoint_compare import compare_setpoints

    sender, parser = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190), mavlink2.MAVLink(None)
    recorded = [parser.decode(bytearray(m.pack(sender))) for m in _setpoints()]
    same = compare_setpoints(recorded, _setpoints())
    assert (same.recorded, same.recomputed, same.matched, same.bit_exact) == (4, 4, 4, 4)
    assert same.max_rel_diff == 0.0
    changed = _setpoints()
    changed[0].vx = 7.25 * (1 + 1e-3)   # a difference float32 keeps
    changed[2].param2 = 271.5 + 0.5     # 0.5 deg on 271.5 deg
    cmp = compare_setpoints(recorded, changed)
    assert (cmp.matched, cmp.bit_exact) == (4, 2)
    assert cmp.max_rel_diff == pytest.approx(0.5 / 271.5, rel=1e-6)
    assert "COMMAND_INT" in cmp.worst
    # A recomputed setpoint at another vehicle time pairs with nothing.
    changed[1].time_boot_ms = 1250
    assert compare_setpoints(recorded, changed).matched == 3
