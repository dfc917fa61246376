"""The companion's record survives SIGKILL (to within the last second) and closes cleanly on SIGTERM.

The fake ArduCopter and ``enclose run --engage`` run as separate processes on loopback (free ports, every
wait bounded, every process killed in ``finally``); the companion is killed in the middle of its
engagement, then its telemetry log and guidance CSV are read back.
"""

from __future__ import annotations

import csv
import io
import json
import os
import signal
import time
from pathlib import Path

from harness import COMPANION_CONFIGS, ENCLOSE, SCENARIOS, Processes, _wait_for_port

from companion.tlog import TlogStats, read_tlog
from enclose.cli import main
from sim.loopback import free_port


def _own_setpoints(path: Path) -> int:
    if not path.exists() or path.stat().st_size == 0:
        return 0
    try:
        return sum(1 for e in read_tlog(path, {"SET_POSITION_TARGET_LOCAL_NED"})
                   if e.message.get_srcComponent() == 191)
    except ValueError:
        return 0


def _start(tmp_path: Path, procs: Processes) -> Path:
    port = free_port()
    procs.start("fake", ENCLOSE + [
        "fake-autopilot", str(SCENARIOS / "arducopter-maneuvering.toml"), "--profile", "arducopter",
        "--listen", f"tcpin:127.0.0.1:{port}", "--speedup", "5", "--sim-seconds", "120"])
    _wait_for_port(port, 10.0)
    record = tmp_path / "record"
    procs.start("companion", ENCLOSE + [
        "run", str(COMPANION_CONFIGS / "fake-arducopter.toml"),
        "--connect", f"tcp:127.0.0.1:{port}",
        "--engage", "--quiet", "--out", str(record)])
    # Mid-engagement: wait for 150 guidance setpoints of ours in the log (7.5 s of vehicle time at 20 Hz).
    deadline = time.monotonic() + 40.0
    while _own_setpoints(record / "companion.tlog") < 150:
        if time.monotonic() > deadline:
            raise AssertionError(f"no engagement within 40 s; see {tmp_path}")
        time.sleep(0.2)
    time.sleep(0.7)  # not right after a flush
    return record


def _csv_rows(path: Path) -> list[dict]:
    text = path.read_text()
    complete = text[: text.rfind("\n") + 1]  # a row cut by the kill is not a row
    return list(csv.DictReader(io.StringIO(complete)))


def test_sigkill_leaves_the_record_readable_to_within_the_last_second(tmp_path, capsys):
    procs = Processes(tmp_path)
    try:
        record = _start(tmp_path, procs)
        companion = procs.procs["companion"]
        kill_unix_s = time.time()
        os.killpg(companion.pid, signal.SIGKILL)
        companion.wait(5.0)
    finally:
        procs.close()
    stats = TlogStats()
    entries = list(read_tlog(record / "companion.tlog", stats=stats))
    last_record_s = stats.last_timestamp_us / 1e6
    rows = _csv_rows(record / "guidance.csv")
    last_row_s = float(rows[-1]["receipt_s"])
    report = (f"\nSIGKILL at {kill_unix_s:.6f}: last tlog record {kill_unix_s - last_record_s:.3f} s before, "
              f"last CSV row {kill_unix_s - last_row_s:.3f} s before; {stats.records} records, "
              f"truncated {stats.truncated}, bad {stats.bad_frames}; {len(rows)} CSV rows")
    assert kill_unix_s - last_record_s <= 1.0
    assert kill_unix_s - last_row_s <= 1.0
    assert stats.bad_frames == 0 and len(entries) == stats.decoded
    # And the killed log replays with the run's own configuration, reproducing what was sent.
    capsys.readouterr()
    assert main(["replay", str(record / "companion.tlog"), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    with capsys.disabled():
        print(report)
        print(f"replay of the killed log: {out['messages']} messages, {out['setpoints_matched']} of "
              f"{out['setpoints_recorded']} setpoints paired, max rel diff {out['max_setpoint_rel_diff']}")
    assert out["max_setpoint_rel_diff"] is not None and out["max_setpoint_rel_diff"] <= 1e-9


def test_sigterm_closes_the_record_cleanly(tmp_path):
    procs = Processes(tmp_path)
    try:
        record = _start(tmp_path, procs)
        companion = procs.procs["companion"]
        os.killpg(companion.pid, signal.SIGTERM)
        rc = companion.wait(10.0)
    finally:
        procs.close()
    assert rc == 0
    stats = TlogStats()
    list(read_tlog(record / "companion.tlog", stats=stats))
    assert (stats.truncated, stats.bad_frames) == (0, 0)
    assert (record / "guidance.csv").read_text().endswith("\n")
    assert "terminated (SIGTERM)" in (record / "events.log").read_text()
    assert {p.name for p in record.iterdir()} >= {
        "companion.tlog", "guidance.csv", "events.log", "config.toml", "run.json"}
