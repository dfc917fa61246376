"""The scenario target (trajectory) and the stand-alone emitter ``enclose target``."""

from __future__ import annotations

import math
import os
import select
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from companion.config import ConfigError  # noqa: E402
from companion.mavlink.geodesy import LocalFrame  # noqa: E402
from companion.mavlink.units import deg_e7_to_deg  # noqa: E402
from sim.fake.server import FakeAutopilot  # noqa: E402
from sim.loopback import free_port  # noqa: E402
from sim.scenario import TargetTrajectory, load_scenario  # noqa: E402
from sim.target_emitter import AutopilotClock, ClientLink, EmitterParams, TargetEmitter, parse_origin  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "configs/scenarios/arducopter-maneuvering.toml"
ENCLOSE = [sys.executable, "-m", "enclose"]




def test_trajectory_is_deterministic_and_accurate():
    cfg = load_scenario(SCENARIO).target
    a = TargetTrajectory(cfg, 0.01)
    late = a.at(37.123)
    early = a.at(5.0)  # backward query restarts from 0
    b = TargetTrajectory(cfg, 0.01)
    assert b.at(5.0) == early and b.at(37.123) == late
    # heading: exact integral of a_T / v_T; position: compare with a fine explicit integration
    h = 1e-3
    x, y, g = cfg.east_m, cfg.north_m, math.pi / 2 - math.radians(cfg.heading_deg)
    for k in range(int(37.123 / h)):
        t = k * h
        g_mid = g + 0.5 * h * cfg.maneuver.value(t) / cfg.speed_m_s
        x += cfg.speed_m_s * math.cos(g_mid) * h
        y += cfg.speed_m_s * math.sin(g_mid) * h
        g += h * cfg.maneuver.value(t + 0.5 * h) / cfg.speed_m_s
    t_end = int(37.123 / h) * h
    ref = a.at(t_end)
    assert math.remainder(ref.heading_rad - g, 2 * math.pi) == pytest.approx(0.0, abs=1e-4)
    assert math.hypot(ref.east_m - x, ref.north_m - y) < 0.01


def test_trajectory_queries_in_any_order_give_identical_states():
    """Backward queries resume from a checkpoint: bit-identical to integrating forward from 0."""
    cfg = load_scenario(SCENARIO).target
    times = [0.0, 0.005, 3.33, 47.01, 46.99, 12.0, 100.0, 99.995, 1.0, 63.456]
    jumping = TargetTrajectory(cfg, 0.01)
    for t in times:
        assert jumping.at(t) == TargetTrajectory(cfg, 0.01).at(t)


def test_autopilot_clock_extrapolates_between_anchors():
    clock = AutopilotClock(speedup=20.0, wall_now=100.0)
    assert clock.now(100.5) == pytest.approx(10.0)  # no autopilot heard: its own clock, unbounded
    clock.anchor(3.0, 101.0)
    assert clock.following and clock.now(101.02) == pytest.approx(3.4)


def test_a_stopped_autopilot_stops_the_clock_a_few_of_its_intervals_later():
    """An autopilot sending every 0.05 s simulated at x20 that falls silent (a fake in lockstep waiting on
    a companion the host does not schedule): half a second of wall time would be 10 s of the target's
    future; the clock stops 4 x 0.05 s past the last anchor, and goes on when the autopilot does."""
    clock = AutopilotClock(speedup=20.0, wall_now=0.0)
    assert clock.now(0.0) == 0.0
    clock.anchor(0.0, 0.0)
    assert clock.now(0.5) == pytest.approx(1.0)  # intervals not measured yet: 1 s at most
    for k in range(1, 101):
        clock.anchor(0.05 * k, 0.0025 * k)
    assert clock.rate == pytest.approx(20.0) and clock.horizon_s == pytest.approx(0.2)
    assert clock.now(0.25 + 0.005) == pytest.approx(5.1)  # between two anchors: extrapolated
    assert clock.now(0.25 + 0.5) == pytest.approx(5.2)  # silent: held at the horizon
    clock.anchor(5.25, 0.8)  # back: followed from its time
    assert clock.now(0.8) == 5.25 and 5.25 < clock.now(0.8 + 0.0025) <= 5.25 + clock.horizon_s
    held = clock.now(2.0)
    clock.release(2.0)  # the link went down: its own clock again, from where it was, without a bound
    assert not clock.following and clock.now(2.0) == held and clock.now(3.0) > held + 1.0
    slow = AutopilotClock(speedup=20.0, wall_now=0.0)
    for k in range(41):
        slow.anchor(0.5 * k, 0.025 * k)  # a 2 Hz stream: its horizon is 2 s
    assert slow.horizon_s == pytest.approx(2.0) and slow.now(1.0 + 0.05) == pytest.approx(21.0)


def test_autopilot_clock_follows_an_autopilot_slower_than_its_speedup():
    """A fake autopilot in lockstep runs at x4 while nominally x20: between anchors the clock runs at x4."""
    clock = AutopilotClock(speedup=20.0, wall_now=0.0)
    for k in range(11):
        clock.anchor(0.1 * k, 0.025 * k)  # 0.1 s simulated every 25 ms of wall time
    assert clock.rate == pytest.approx(4.0)
    assert clock.now(0.25 + 0.02) == pytest.approx(1.0 + 0.08)
    clock.anchor(0.5, 0.3)  # the autopilot restarted: back to the nominal speedup until measured again
    assert clock.rate == 20.0 and clock.now(0.31) == pytest.approx(0.7)


def test_origin_parsing():
    assert parse_origin("-35.363261,149.165230,584").lat_deg == pytest.approx(-35.363261)
    with pytest.raises(ConfigError):
        parse_origin("1,2")


def _drain(sock: socket.socket) -> list:
    """Every datagram queued on ``sock`` now, parsed (loopback delivers within the sender's call)."""
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    out = []
    sock.setblocking(False)
    while True:
        try:
            data, _ = sock.recvfrom(65536)
        except BlockingIOError:
            return out
        out += [m for m in (parser.parse_buffer(data) or []) if m.get_type() != "BAD_DATA"]


class _Wall:
    """A wall clock the test moves by hand."""

    def __init__(self) -> None:
        self.s = 0.0

    def __call__(self) -> float:
        return self.s


def _emitter(connect: str, wall: _Wall, **params) -> TargetEmitter:
    p = EmitterParams(connect=connect, origin=parse_origin("-35.363261,149.165230,584"), **params)
    conn = ClientLink(p.connect, p.sysid, clock=wall)
    return TargetEmitter(load_scenario(SCENARIO), p, clock=wall, conn=conn)


def _run_for(emitter: TargetEmitter, wall: _Wall, seconds: float) -> None:
    """Turns of the emitter over ``seconds`` of wall time, each after the wait it asked for."""
    end = wall.s + seconds
    while wall.s < end:
        wait = emitter.turn(wall.s)
        assert wait is not None
        wall.s += max(wait, 1e-3)


def test_emitter_runs_its_own_clock_without_an_autopilot():
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    wall = _Wall()
    emitter = _emitter(f"udpout:127.0.0.1:{port}", wall, form="adsb", speedup=10.0, sysid=7)
    try:
        _run_for(emitter, wall, 2.5)
        msgs = _drain(sock)
        gpi = [m for m in msgs if m.get_type() == "GLOBAL_POSITION_INT"]
        adsb = [m for m in msgs if m.get_type() == "ADSB_VEHICLE"]
        assert len(gpi) > 20 and adsb
        assert {m.get_srcSystem() for m in msgs} == {7}
        assert adsb[0].ICAO_address == 0xE2E001 and adsb[0].flags & 1
        span_s = (gpi[-1].time_boot_ms - gpi[0].time_boot_ms) / 1000.0
        assert (len(gpi) - 1) / span_s == pytest.approx(10.0, rel=0.2)  # 10 Hz of simulated time
        # position agrees with the scenario trajectory at the stamped time
        traj = TargetTrajectory(load_scenario(SCENARIO).target, 0.01)
        frame = LocalFrame(load_scenario(SCENARIO).origin)
        last = gpi[-1]
        e, n, _ = frame.to_local(deg_e7_to_deg(last.lat), deg_e7_to_deg(last.lon), last.alt / 1000.0)
        s = traj.at(last.time_boot_ms / 1000.0)
        assert math.hypot(e - s.east_m, n - s.north_m) < 0.05
    finally:
        sock.close()
        emitter.conn.close()


def test_emitter_follows_the_fake_autopilot_clock_and_is_forwarded():
    from pymavlink import mavutil

    tcp_port, udp_port = free_port(), free_port(socket.SOCK_DGRAM)
    ap = FakeAutopilot(
        "arducopter",
        load_scenario(SCENARIO),
        [f"tcpin:127.0.0.1:{tcp_port}", f"udpin:127.0.0.1:{udp_port}"],
        speedup=20.0,
        duration_s=120.0,
        target="external",
        wait_for_client=False,
    )
    th = threading.Thread(target=ap.run, daemon=True)
    th.start()
    proc = subprocess.Popen(
        ENCLOSE
        + [
            "target",
            str(SCENARIO),
            "--connect",
            f"udpout:127.0.0.1:{udp_port}",
            "--origin=-35.363261,149.165230,584",
            "--speedup",
            "20",
        ],
        cwd=ROOT,
        start_new_session=True,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    m = None
    try:
        # the emitter starts (its own clock at 0) while the fake's simulated clock runs on to 20 s
        deadline = time.monotonic() + 10.0
        while ap.sim_time < 20.0 and time.monotonic() < deadline:
            time.sleep(0.02)
        m = mavutil.mavlink_connection(
            f"tcp:127.0.0.1:{tcp_port}", source_system=1, source_component=191, dialect="ardupilotmega"
        )
        vehicle_t = None
        lags = []
        end = time.monotonic() + 3.0
        while time.monotonic() < end and len(lags) < 30:
            msg = m.recv_match(type="GLOBAL_POSITION_INT", blocking=True, timeout=0.2)
            if msg is None:
                continue
            if msg.get_srcSystem() == 1:
                vehicle_t = msg.time_boot_ms
            elif msg.get_srcSystem() == 2 and vehicle_t is not None:
                lags.append(msg.time_boot_ms - vehicle_t)
        assert len(lags) >= 10, "the emitter's target was not forwarded to the other link"
        # following the fake's clock (within a fraction of a simulated second), not its own
        assert max(abs(x) for x in lags[5:]) < 500
    finally:
        if m is not None:
            m.close()
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGTERM)
        try:
            _, err = proc.communicate(timeout=10)
        finally:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
        ap.request_stop()
        th.join(5)
        ap.close()
    assert proc.returncode == 0 and b"Traceback" not in err  # `enclose target` stops cleanly on SIGTERM


def _target_fixes(sock: socket.socket, parser, timeout_s: float = 2.0) -> list:
    """The target's GLOBAL_POSITION_INT frames that reach the autopilot's end of a TCP link."""
    sock.settimeout(timeout_s)
    try:
        data = sock.recv(65536)
    except TimeoutError:
        return []
    return [m for m in parser.parse_buffer(data) or []
            if m.get_type() == "GLOBAL_POSITION_INT" and m.get_srcSystem() == 2]


def test_emitter_over_tcp_waits_for_the_autopilot_and_reconnects():
    """No autopilot yet: it keeps trying, once a second; once one listens it connects, follows its clock,
    and connects again when the autopilot goes away and comes back."""
    port = free_port()
    wall = _Wall()
    emitter = _emitter(f"tcp:127.0.0.1:{port}", wall, speedup=20.0)
    transport = emitter.conn.transport
    server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    accepted = []
    try:
        _run_for(emitter, wall, 3.0)  # nobody listens
        assert not emitter.conn.connected and transport.attempts == 3 and emitter.sent == 0
        server.bind(("127.0.0.1", port))
        server.listen(1)
        server.settimeout(2.0)
        wall.s += 1.0
        emitter.turn(wall.s)  # the next attempt is due
        client, _ = server.accept()
        accepted.append(client)
        _run_for(emitter, wall, 0.05)
        assert emitter.conn.connected and transport.attempts == 4
        parser = mavlink.MAVLink(None)
        own = _target_fixes(client, parser)
        assert own and own[-1].time_boot_ms > 60_000  # its own clock: 3 s of wall time x 20 and more
        # the autopilot's clock is at 40 s: the emitter follows it from there, at x20, and stops a second
        # later (AutopilotClock.HORIZON_UNMEASURED_S) while the autopilot says nothing more
        ap = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        client.sendall(ap.global_position_int_encode(40_000, 0, 0, 0, 0, 0, 0, 0, 0).pack(ap))
        select.select(emitter.conn.fds(), [], [], 2.0)
        emitter.receive(emitter.conn.read(), wall.s)
        _run_for(emitter, wall, 0.1)
        fixes = [m.time_boot_ms for m in _target_fixes(client, parser)]
        assert fixes[0] == 40_000 and all(40_000 <= t <= 41_000 for t in fixes) and len(fixes) >= 10, fixes
        # the autopilot goes away: the link goes down, and is tried again a second after the last attempt
        client.close()
        select.select(emitter.conn.fds(), [], [], 2.0)
        emitter.conn.read()
        assert not emitter.conn.connected
        _run_for(emitter, wall, 0.5)
        assert transport.attempts == 4 and not emitter.conn.connected  # at most one attempt a second
        _run_for(emitter, wall, 0.5)
        assert transport.attempts == 5
        client, _ = server.accept()
        accepted.append(client)
        _run_for(emitter, wall, 0.1)
        assert emitter.conn.connected
        assert _target_fixes(client, mavlink.MAVLink(None))
    finally:
        for sock in accepted:
            sock.close()
        server.close()
        emitter.conn.close()
