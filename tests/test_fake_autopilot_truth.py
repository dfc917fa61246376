"""Ground truth of the fake autopilot: the external target as published, and the recording (--out).

Networked tests use loopback ports found at run time, bound their time and stop every process or
thread they start in ``finally``.
"""

from __future__ import annotations

import csv
import json
import math
import os
import signal
import socket
import subprocess
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402
from test_fake_autopilot import (  # noqa: E402
    ENCLOSE,
    ROOT,
    SCENARIOS,
    Client,
    engage,
    stream_setpoints,
)

from companion.config import ConfigError  # noqa: E402
from companion.mavlink import units  # noqa: E402
from companion.mavlink.geodesy import LocalFrame  # noqa: E402
from companion.metrics import compute_metrics  # noqa: E402
from companion.tlog import TlogStats, read_tlog  # noqa: E402
from sim.fake.server import FakeAutopilot  # noqa: E402
from sim.fake.target_codec import decode_target_message, encode_target_messages  # noqa: E402
from sim.fake.truth import TRUTH_COLUMNS  # noqa: E402
from sim.loopback import free_port  # noqa: E402
from sim.scenario import TargetTrajectory, load_scenario  # noqa: E402

COPTER = SCENARIOS["arducopter"]
ORIGIN_ARG = "--origin=-35.363261,149.165230,584"


def read_truth(path: Path) -> dict[str, np.ndarray]:
    """truth.csv as columns (complete lines only: a killed writer may leave a partial last line)."""
    text = path.read_text()
    lines = text.splitlines(keepends=True)
    if lines and not lines[-1].endswith("\n"):
        lines = lines[:-1]
    rows = list(csv.reader(lines))
    assert tuple(rows[0]) == TRUTH_COLUMNS
    cols = {}
    for i, name in enumerate(TRUTH_COLUMNS):
        values = [r[i] for r in rows[1:]]
        cols[name] = np.array(values) if name == "mode" else np.array([float(v) for v in values])
    return cols


def metrics_from_truth(cols: dict[str, np.ndarray]) -> dict:
    return compute_metrics(
        cols["t_s"],
        cols["rho_m"],
        cols["pursuer_lateral_accel_m_s2"],
        cols["sigma_rad"],
        cols["saturated"] > 0.5,
        cols["range_m"],
    ).as_dict()


def assert_same_metrics(report: dict, recomputed: dict) -> None:
    """The report's metrics (JSON) equal those recomputed from truth.csv."""
    assert set(report) == set(recomputed) | {"wall_time_s"}
    for key, value in recomputed.items():
        if value is None:
            assert report[key] is None, key
        else:
            assert report[key] == pytest.approx(value, rel=1e-12, abs=1e-12), key


def stop_group(proc: subprocess.Popen, sig: int = signal.SIGTERM, timeout: float = 10.0) -> int | None:
    try:
        if proc.poll() is None:
            os.killpg(proc.pid, sig)
        proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        pass
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(5)
    return proc.returncode


def start(args: list[str]) -> subprocess.Popen:
    return subprocess.Popen(
        ENCLOSE + args,
        cwd=ROOT,
        start_new_session=True,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


# ------------------------------------------------------------------------------------------------
# Helpers shared with the emitter
# ------------------------------------------------------------------------------------------------


def test_attitude_setpoints_read_roll_and_yaw_from_the_zyx_quaternion():
    for roll, yaw in ((0.0, 0.0), (math.radians(-30.0), math.radians(40.0)), (0.5, -2.5)):
        cr, sr, cy, sy = math.cos(roll / 2), math.sin(roll / 2), math.cos(yaw / 2), math.sin(yaw / 2)
        q = [cr * cy, sr * cy, sr * sy, cr * sy]  # ZYX with pitch 0
        r, _, y = units.euler_from_quaternion(tuple(q))
        assert r == pytest.approx(roll, abs=1e-12) and y == pytest.approx(yaw, abs=1e-12)


def test_the_shared_geodesy_puts_east_and_north_where_pymavlink_does():
    """The fake and the companion share companion.mavlink.geodesy, so an error in it would cancel between
    them; its axes and signs are pinned here by pymavlink's own (spherical) offset formula instead."""
    from pymavlink import mavextra

    o = load_scenario(COPTER).origin
    frame = LocalFrame(o)
    for east, north in ((100.0, 0.0), (0.0, 100.0), (-70.0, 50.0), (300.0, -400.0)):
        geo = frame.to_geodetic(east, north, 0.0)
        lat, lon = mavextra.gps_offset(o.lat_deg, o.lon_deg, east, north)
        d_north = (geo.lat_deg - lat) * math.radians(1.0) * 6378100.0
        d_east = (geo.lon_deg - lon) * math.radians(1.0) * 6378100.0 * math.cos(math.radians(lat))
        # the sphere and the ellipsoid differ by well under 1 %; a swapped or flipped axis by 100 % or more
        assert math.hypot(d_east, d_north) < 0.01 * math.hypot(east, north), (east, north, d_east, d_north)


@pytest.mark.parametrize("form", ["global_position_int", "follow_target", "adsb"])
def test_target_messages_decode_to_what_was_encoded(form):
    scenario = load_scenario(COPTER)
    frame = LocalFrame(scenario.origin)
    sample = TargetTrajectory(scenario.target, 0.01).at(12.34)
    mav = mavlink.MAVLink(None, srcSystem=2, srcComponent=1)
    msgs = encode_target_messages(mav, frame, sample, 12340, form, scenario.target.icao)
    v_e, v_n = sample.velocity_en
    for msg in msgs:
        decoded = mav.decode(bytearray(msg.pack(mav)))
        fix = decode_target_message(decoded, frame, scenario.target.icao)
        assert fix is not None
        assert math.hypot(fix.east_m - sample.east_m, fix.north_m - sample.north_m) < 0.02
        assert math.hypot(fix.v_east_m_s - v_e, fix.v_north_m_s - v_n) < 0.02
        assert fix.stamp_s == (None if msg.get_type() == "ADSB_VEHICLE" else 12.34)
    if form == "adsb":  # another aircraft's report is not the target
        assert decode_target_message(msgs[-1], frame, scenario.target.icao + 1) is None


# ------------------------------------------------------------------------------------------------
# External target: the truth is what was published
# ------------------------------------------------------------------------------------------------


def test_external_truth_follows_hand_made_target_messages(tmp_path):
    """A publisher far from the scenario's target, with a clock 2 s behind: the truth is what it sent.

    Before the first message the truth is the scenario's target; from then on it is the published
    state, moved along the published velocity, also across a gap in the messages.
    """
    scenario = load_scenario(COPTER)
    frame = LocalFrame(scenario.origin)
    tcp_port, udp_port = free_port(), free_port(socket.SOCK_DGRAM)
    ap = FakeAutopilot(
        "arducopter",
        scenario,
        [f"tcpin:127.0.0.1:{tcp_port}", f"udpin:127.0.0.1:{udp_port}"],
        speedup=10.0,
        duration_s=20.0,  # 7 s of dead reckoning after the last message
        target="external",
        wait_for_client=False,
        log_dir=tmp_path,
    )
    th = threading.Thread(target=ap.run, daemon=True)
    th.start()
    pub = mavutil.mavlink_connection(
        f"udpout:127.0.0.1:{udp_port}", source_system=5, source_component=1, dialect="ardupilotmega"
    )
    x0, v = (120.0, -60.0), (1.0, -0.5)  # east, north (m); velocity east, north (m/s)
    try:
        pub.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        fake_t = None
        sent = 0
        end = time.monotonic() + 10.0
        while time.monotonic() < end:
            msg = pub.recv_match(type="GLOBAL_POSITION_INT", blocking=True, timeout=0.1)
            if msg is None or msg.get_srcSystem() != 1:
                continue
            fake_t = msg.time_boot_ms / 1000.0
            if fake_t < 6.0:
                continue  # the truth starts on the scenario's target
            if fake_t > 12.0:
                break  # then a gap until the end: the truth dead-reckons
            t_pub = fake_t - 2.0  # the publisher's clock is 2 s behind the autopilot's
            e, n = x0[0] + v[0] * t_pub, x0[1] + v[1] * t_pub
            geo = frame.to_geodetic(e, n, 0.0)
            pub.mav.global_position_int_send(
                int(t_pub * 1000), units.deg_to_deg_e7(geo.lat_deg), units.deg_to_deg_e7(geo.lon_deg),
                units.m_to_mm(geo.alt_m), 0, units.m_s_to_cm_s(v[1]), units.m_s_to_cm_s(v[0]), 0, 65535,
            )
            sent += 1
        assert sent >= 10 and fake_t is not None and fake_t > 12.0
        th.join(timeout=15.0)
        assert not th.is_alive()
    finally:
        pub.close()
        ap.request_stop()
        th.join(5)
        ap.close()
    stats = ap.external_target_stats()
    assert stats["messages"] == sent and stats["system"] == 5
    assert stats["stamp_error_rms_s"] == pytest.approx(2.0, abs=0.3)

    cols = read_truth(tmp_path / "truth.csv")
    t, te, tn = cols["t_s"], cols["target_east_m"], cols["target_north_m"]
    traj = TargetTrajectory(scenario.target, scenario.run.step_s)
    before = t < 5.5
    for k in np.flatnonzero(before)[::25]:
        s = traj.at(t[k])
        assert (te[k], tn[k]) == (s.east_m, s.north_m)
    # once published: on the published line (with the publisher's 2 s lag), nowhere near the scenario
    after = t > 7.0
    t_pub = t[after] - 2.0
    dist_pub = np.hypot(te[after] - (x0[0] + v[0] * t_pub), tn[after] - (x0[1] + v[1] * t_pub))
    # within the publisher's reaction time (it answers the fake's messages) at 1.1 m/s
    assert np.percentile(dist_pub, 90) < 0.3 and dist_pub.max() < 2.0, dist_pub.max()
    assert np.all(cols["target_speed_m_s"][after] == pytest.approx(math.hypot(*v), abs=1e-9))
    course = math.atan2(v[0], v[1]) % (2 * math.pi)  # NED course: atan2(east, north)
    assert np.allclose(cols["target_course_ned_rad"][after], course)
    # the gap after 12 s: exactly the published velocity
    gap = t > 13.0
    step = np.diff(te[gap]) / np.diff(t[gap]), np.diff(tn[gap]) / np.diff(t[gap])
    assert np.allclose(step[0], v[0]) and np.allclose(step[1], v[1])
    # and the range is measured to it
    assert np.allclose(cols["range_m"], np.hypot(te - cols["pursuer_east_m"], tn - cols["pursuer_north_m"]))
    assert ap.metrics()["min_range_m"] == pytest.approx(cols["range_m"].min())


def test_external_truth_follows_an_emitter_with_an_offset_clock(tmp_path):
    """``enclose target --clock-offset -3``: the target it publishes lags the scenario's by 3 s; the
    fake's truth (truth.csv and the report) is that published target, not its own copy."""
    scenario = load_scenario(COPTER)
    client_port, target_port = free_port(), free_port()
    report = tmp_path / "report.json"
    fake = start(
        ["fake-autopilot", str(COPTER), "--profile", "arducopter",
         "--listen", f"tcpin:127.0.0.1:{client_port}", "--listen", f"tcpin:127.0.0.1:{target_port}",
         "--target", "external",
         "--speedup", "10", "--sim-seconds", "40", "--no-wait", "--out", str(tmp_path), "-v"]
    )
    emitter = None
    try:
        emitter = start(
            ["target", str(COPTER), "--connect", f"tcp:127.0.0.1:{target_port}", ORIGIN_ARG,
             "--speedup", "10", "--clock-offset", "-3"]
        )
        _, err = fake.communicate(timeout=30)
        assert fake.returncode == 0, err
    finally:
        if emitter is not None:
            stop_group(emitter)
        stop_group(fake, signal.SIGKILL)
    assert "external target:" in err and "stamps minus this clock" in err, err
    cols = read_truth(tmp_path / "truth.csv")
    t, te, tn = cols["t_s"], cols["target_east_m"], cols["target_north_m"]
    traj = TargetTrajectory(scenario.target, scenario.run.step_s)
    late = t > 25.0  # the emitter is up and following the clock by then
    assert late.sum() > 500
    d_published, d_copy = [], []
    for k in np.flatnonzero(late):
        p, c = traj.at(t[k] - 3.0), traj.at(t[k])
        d_published.append(math.hypot(te[k] - p.east_m, tn[k] - p.north_m))
        d_copy.append(math.hypot(te[k] - c.east_m, tn[k] - c.north_m))
    # what it published, to within how well the emitter follows the clock (a stalled emitter publishes a
    # stale state, which is then the truth too) ...
    assert np.percentile(d_published, 90) < 0.5, np.percentile(d_published, 90)
    # ... 3 s at 2 m/s away from the fake's own copy of the scenario's target
    assert np.percentile(d_copy, 10) > 4.0, np.percentile(d_copy, 10)
    data = json.loads(report.read_text())
    recomputed = metrics_from_truth(cols)
    assert_same_metrics(data, recomputed)


# ------------------------------------------------------------------------------------------------
# Recording: --out
# ------------------------------------------------------------------------------------------------


def test_log_dir_records_the_tlog_and_the_truth(tmp_path):
    port = free_port()
    logs = tmp_path / "logs"
    report = logs / "report.json"
    wall0 = time.time()
    proc = start(
        ["fake-autopilot", str(COPTER), "--profile", "arducopter", "--listen", f"tcpin:127.0.0.1:{port}",
         "--speedup", "25", "--sim-seconds", "25", "--out", str(logs)]
    )
    try:
        c = Client(f"tcp:127.0.0.1:{port}", deadline_s=10.0)
        try:
            engage(c, "arducopter")
            stream_setpoints(c, 3000, lambda cl: cl.velocity_setpoint(3.0, 0.0))
        finally:
            c.close()
        assert proc.wait(timeout=20) == 0
    finally:
        stop_group(proc, signal.SIGKILL)
    wall1 = time.time()
    tlog = logs / "fake-arducopter.tlog"
    assert sorted(p.name for p in logs.iterdir()) == ["fake-arducopter.tlog", "report.json", "truth.csv"]

    # the tlog: read_tlog and pymavlink's reader see the same messages
    stats = TlogStats()
    ours = list(read_tlog(tlog, stats=stats))
    assert stats.bad_frames == 0 and stats.truncated == 0 and stats.unknown_frames == 0
    mlog = mavutil.mavlink_connection(str(tlog), dialect="ardupilotmega")
    theirs = []
    while True:
        m = mlog.recv_match()
        if m is None:
            break
        if m.get_type() != "BAD_DATA":
            theirs.append(m)
    mlog.close()
    assert len(ours) == len(theirs) > 100
    for a, b in zip(ours, theirs, strict=True):
        assert bytes(a.message.get_msgbuf()) == bytes(b.get_msgbuf())
        assert a.timestamp_us / 1e6 == pytest.approx(b._timestamp, abs=1e-6)
    assert wall0 <= ours[0].timestamp_us / 1e6 <= ours[-1].timestamp_us / 1e6 <= wall1
    kinds = {(e.message.get_type(), e.message.get_srcSystem(), e.message.get_srcComponent()) for e in ours}
    # sent by the vehicle and the internal target ...
    assert {("HEARTBEAT", 1, 1), ("POSITION_TARGET_LOCAL_NED", 1, 1), ("COMMAND_ACK", 1, 1),
            ("GLOBAL_POSITION_INT", 2, 1)} <= kinds
    # ... and received from the companion-like client
    assert {("COMMAND_LONG", 1, 191), ("SET_POSITION_TARGET_LOCAL_NED", 1, 191)} <= kinds

    # truth.csv: the columns, the rate, and the report recomputed from it
    cols = read_truth(logs / "truth.csv")
    t = cols["t_s"]
    assert len(t) == pytest.approx(25.0 * 50, abs=2)
    assert np.allclose(np.diff(t), 0.02)
    assert np.array_equal(cols["time_boot_ms"], np.round(t * 1000.0))
    assert np.allclose(cols["rho_m"], cols["range_m"] - cols["r_d_m"])
    assert "GUIDED" in set(cols["mode"]) and "LOITER" in set(cols["mode"])
    data = json.loads(report.read_text())
    recomputed = metrics_from_truth(cols)
    assert data["rho_rms_m"] is not None
    assert recomputed["rho_rms_m"] == pytest.approx(data["rho_rms_m"], rel=1e-12)
    assert_same_metrics(data, recomputed)


def test_log_dir_survives_sigkill_and_closes_on_sigterm(tmp_path):
    """SIGKILL loses at most about the last wall second of truth; SIGTERM closes both files cleanly.

    The two recordings run side by side, each in its own process, folder and port, each watched by its
    own thread and client as if alone.
    """

    def record(sig: signal.Signals) -> tuple[float, int | None]:
        port = free_port()
        proc = start(
            ["fake-autopilot", str(SCENARIOS["px4"]), "--profile", "px4",
             "--listen", f"tcpin:127.0.0.1:{port}", "--speedup", "10", "--no-wait",
             "--out", str(tmp_path / sig.name)]
        )
        try:
            c = Client(f"tcp:127.0.0.1:{port}", deadline_s=10.0)
            try:
                c.wait_sim(25000, timeout=15.0)
                seen_s = c.sim_time_ms() / 1000.0
            finally:
                c.close()
            os.killpg(proc.pid, sig)
            return seen_s, proc.wait(timeout=10)
        finally:
            stop_group(proc, signal.SIGKILL)

    sigs = (signal.SIGKILL, signal.SIGTERM)
    with ThreadPoolExecutor(len(sigs)) as pool:
        outcomes = dict(zip(sigs, pool.map(record, sigs), strict=True))
    for sig, (seen_s, rc) in outcomes.items():
        logs = tmp_path / sig.name
        cols = read_truth(logs / "truth.csv")
        # flushed at least every half wall second: no more than a wall second (10 s simulated) lost
        assert cols["t_s"][-1] >= seen_s - 10.0, (cols["t_s"][-1], seen_s)
        entries = list(read_tlog(logs / "fake-px4.tlog"))
        assert any(e.message.get_type() == "HEARTBEAT" for e in entries)
        if sig == signal.SIGTERM:
            assert rc == 0
            assert (logs / "truth.csv").read_text().endswith("\n")
            assert cols["t_s"][-1] >= seen_s - 0.02 - 1e-9  # up to the sample before the signal (50 Hz)


def test_log_dir_that_cannot_be_written_is_a_one_line_error(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    proc = subprocess.run(
        ENCLOSE
        + ["fake-autopilot", "--profile", "arducopter", "--listen", f"tcpin:127.0.0.1:{free_port()}",
           str(COPTER), "--out", str(blocker / "logs")],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=20,
    )
    assert proc.returncode == 2
    assert "--out" in proc.stderr and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    with pytest.raises(ConfigError, match="--out"):
        FakeAutopilot(
            "arducopter", load_scenario(COPTER), [f"tcpin:127.0.0.1:{free_port()}"], log_dir=blocker
        )


def test_recording_does_not_change_the_ground_truth(tmp_path):
    """The same run with and without a recording: identical metrics, and truth.csv holds them."""

    def run(log_dir) -> dict:
        with FakeAutopilot("arduplane", load_scenario(SCENARIOS["arduplane"]),
                           [f"tcpin:127.0.0.1:{free_port()}"], speedup=200.0, duration_s=25.0,
                           wait_for_client=False, log_dir=log_dir) as ap:
            metrics = ap.run()
        metrics.pop("wall_time_s")
        return metrics

    plain, recorded = run(None), run(tmp_path)
    assert plain == recorded
    from_csv = metrics_from_truth(read_truth(tmp_path / "truth.csv"))
    assert_same_metrics(dict(recorded, wall_time_s=0.0), from_csv)
