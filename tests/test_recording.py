"""The engagement record: [log] configuration, folder names, the record clock, batching and named values."""

from __future__ import annotations

import random
from pathlib import Path

import pytest

from companion.companion_config import load_companion_config, parse_companion_config
from companion.config import ConfigError, Table
from companion.mavlink.messages import Received, as_received_from, heartbeat_message, mavlink2
from companion.observers import CSV_COLUMNS
from companion.recording import (
    NamedValuePublisher,
    RecordClock,
    Recorder,
    RecordingSource,
    engagement_folder,
    host_seconds,
    stamp_us,
)
from companion.tlog import TlogStats, read_tlog

ROOT = Path(__file__).resolve().parents[1]


def _table(**tables) -> Table:
    return Table({"reference": {"constant_m": 40.0}, **tables}, "test.toml")


def test_the_log_table_is_read_and_checked():
    log = {"dir": "/data/runs", "tlog": "a.tlog", "named_value_hz": 1.0}
    cfg = parse_companion_config(_table(log=log), "t")
    assert (cfg.log.dir, cfg.log.tlog, cfg.log.csv, cfg.log.named_value_hz) == (
        "/data/runs", "a.tlog", "guidance.csv", 1.0)
    assert cfg.status_period_s == cfg.log.status_period_s == 1.0
    for bad in ({"tlog": "x/a.tlog"}, {"csv": ""}, {"named_value_hz": 50.0}, {"colour": "red"}):
        with pytest.raises(ConfigError):
            parse_companion_config(_table(log=bad), "t")
    assert load_companion_config(ROOT / "configs" / "companion" / "fake-arducopter.toml").log.record is True


def test_each_run_gets_its_own_folder_named_by_its_start_time(tmp_path):
    t = 1797138723.4  # 2026-12-13T05:12:03.4 UTC
    first = engagement_folder(tmp_path, "%Y-%m-%dT%H-%M-%S", t)
    assert first.name == "2026-12-13T05-12-03"
    first.mkdir()
    assert engagement_folder(tmp_path, "%Y-%m-%dT%H-%M-%S", t).name == "2026-12-13T05-12-03-2"


def test_record_timestamps_give_back_the_exact_host_times():
    clock = RecordClock()
    rng = random.Random(1)
    for _ in range(100_000):
        us = clock.now_us() + rng.randrange(10**12)
        assert stamp_us(host_seconds(us)) == us
    assert abs(clock() - clock.now_us() / 1e6) < 1.0


def test_records_are_written_after_their_batch_in_time_order(tmp_path):
    clock = RecordClock()
    rec = Recorder(tmp_path / "c.tlog", None, None, clock)
    vehicle = as_received_from(mavlink2.MAVLink_heartbeat_message(2, 3, 0, 4, 4, 3), 1, 1)
    t0 = clock()

    class Batches:
        def __init__(self):
            self.n = 0

        def poll(self, timeout_s):
            self.n += 1
            return [Received(vehicle, t0 + self.n * 0.01)]

    source = RecordingSource(Batches(), rec)
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=191)
    for _ in range(3):
        for _received in source.poll(0.0):
            beat = heartbeat_message()
            beat.pack(mav)
            rec.sent(beat)  # sent while handling the batch: recorded after it
        # nothing of this batch is on disk yet: it is written at the next poll, after the setpoint went out
    stats = TlogStats()
    assert len(list(read_tlog(tmp_path / "c.tlog", stats=stats))) == 4
    rec.close()
    entries = list(read_tlog(tmp_path / "c.tlog", stats=TlogStats()))
    assert [e.message.get_srcComponent() for e in entries] == [1, 191] * 3
    assert [e.timestamp_us for e in entries][0::2] == [stamp_us(t0 + k * 0.01) for k in (1, 2, 3)]


def test_a_recorder_used_with_with_writes_out_its_records_and_closes_its_files(tmp_path):
    vehicle = as_received_from(mavlink2.MAVLink_heartbeat_message(2, 3, 0, 4, 4, 3), 1, 1)
    with Recorder(tmp_path / "c.tlog", tmp_path / "g.csv", tmp_path / "e.log", RecordClock()) as rec:
        rec.received([Received(vehicle, 1_800_000_000.0)])
        rec.event("started")
    assert rec.csv_file.closed and rec.events_file.closed
    assert len(list(read_tlog(tmp_path / "c.tlog", stats=TlogStats()))) == 1


def test_named_values_go_out_at_the_configured_rate_of_vehicle_time(tmp_path):
    sent = []
    publisher = NamedValuePublisher(sent.append, named_value_hz=2.0)
    row = [0.0] * len(CSV_COLUMNS)
    for k in range(201):  # 10 s at 20 Hz
        row[0], row[CSV_COLUMNS.index("time_boot_ms")] = k * 0.05, k * 50
        row[CSV_COLUMNS.index("rho_m")] = 0.1 * k
        publisher.on_step(tuple(row))
    names = [m.name for m in sent]
    assert names[:4] == ["rho", "a_P", "S", "range"] and len(sent) == 4 * 21
    assert sorted({m.time_boot_ms for m in sent})[:3] == [0, 500, 1000]
