"""The PX4 half of ``benchmarks/bench_latency.py --backends pymavlink,mavsdk`` (see its docstring).

A minimal PX4 on 127.0.0.1 over UDP, as PX4 SITL's offboard port: HEARTBEAT (system 1, autopilot 12,
quadrotor, OFFBOARD, armed) at 10 Hz, the
vehicle's GLOBAL_POSITION_INT at ``rate`` Hz of real time (a copter on a circle around a walking target),
COMMAND_ACK (accepted) for every COMMAND_LONG, and the target's GLOBAL_POSITION_INT (system 2) at 10 Hz
on its own port. Each backend runs against the same stream for the same window, one after the other.
"""

from __future__ import annotations

import json
import math
import os
import select
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench_latency import ORIGIN, ROOT, circle_positions, cpu_seconds, percentile
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from companion.mavlink.geodesy import LocalFrame

OFFBOARD = 6 << 16
WARMUP_S = 4.0  # MAVSDK's discovery and the companion's engagement come first


def _server() -> tuple[socket.socket, int]:
    server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    server.bind(("127.0.0.1", 0))
    server.listen(1)
    return server, server.getsockname()[1]


def _accept(server: socket.socket) -> socket.socket:
    server.settimeout(15.0)
    conn, _ = server.accept()
    conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    conn.setblocking(False)
    return conn


def measure(backend: str, seconds: float, rate_hz: float) -> dict:
    frame = LocalFrame(ORIGIN)
    # The vehicle over UDP as PX4 SITL's offboard port (the companion listens, PX4 sends to it): MAVSDK's
    # TCP client leaves Nagle's algorithm on, which holds each setpoint until the next position arrives.
    from sim.loopback import free_port

    vehicle_port = free_port(socket.SOCK_DGRAM)
    target_server, target_port = _server()
    tmp = Path(tempfile.mkdtemp(prefix=f"enclose-bench-{backend}-"))
    latency_file = tmp / "latency.json"
    config = (ROOT / "configs" / "companion" / "fake-px4.toml").read_text()
    config = config.replace("position_rate_hz = 20.0", f"position_rate_hz = {rate_hz:g}")
    (tmp / "bench.toml").write_text(config)
    companion = subprocess.Popen(
        [sys.executable, "-m", "enclose", "run", str(tmp / "bench.toml"),
         "--backend", backend, "--connect", f"udpin:127.0.0.1:{vehicle_port}",
         "--target-connect", f"tcp:127.0.0.1:{target_port}", "--quiet", "--latency", str(latency_file),
         "--out", str(tmp / "record")],
        cwd=ROOT, stdout=subprocess.DEVNULL, stderr=open(tmp / "companion.err", "w"), start_new_session=True)
    conns: list[socket.socket] = []
    try:
        target_conn = _accept(target_server)
        conn = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        conn.bind(("127.0.0.1", 0))
        conn.connect(("127.0.0.1", vehicle_port))
        conn.setblocking(False)
        conns = [conn, target_conn]
        mav_v = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        mav_t = mavlink2.MAVLink(None, srcSystem=2, srcComponent=1)
        parser = mavlink2.MAVLink(None)
        period = 1.0 / rate_hz
        t0 = time.monotonic()
        next_tick = t0
        k = 0
        written: dict[int, float] = {}  # time_boot_ms -> host time the position was written
        arrived: list[tuple[float, tuple[float, float, float]]] = []  # setpoints read: time, velocity
        cpu_start = window_start = None
        while True:
            now = time.monotonic()
            elapsed = now - t0
            if elapsed >= WARMUP_S and cpu_start is None:
                cpu_start, window_start = cpu_seconds(companion.pid), time.time()
            if elapsed >= WARMUP_S + seconds:
                cpu_end, window_end = cpu_seconds(companion.pid), time.time()
                break
            if now >= next_tick:
                t_boot_ms = int(round(k * period * 1000)) + 1
                vehicle, target = circle_positions(frame, t_boot_ms, k * period, heading=True)
                out = b""
                if k % max(1, int(round(rate_hz / 10))) == 0:
                    out += mavlink2.MAVLink_heartbeat_message(
                        mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4, 129, OFFBOARD, 4, 3
                    ).pack(mav_v)
                    target_conn.sendall(target.pack(mav_t))
                out += vehicle.pack(mav_v)
                try:
                    conn.send(out)
                except ConnectionRefusedError:
                    pass  # the companion's port is not open yet
                written[t_boot_ms] = time.monotonic()
                k += 1
                next_tick += period
            r, _, _ = select.select(conns, [], [], max(0.0, min(next_tick - time.monotonic(), 0.01)))
            if conn not in r:
                for c in r:  # the target link: drain what the companion sends there
                    try:
                        c.recv(65536)
                    except BlockingIOError:
                        pass
                continue
            try:
                data = conn.recv(65536)
            except (BlockingIOError, ConnectionRefusedError):
                continue
            got = time.monotonic()
            for m in parser.parse_buffer(data) or []:
                kind = m.get_type()
                if kind == "COMMAND_LONG":
                    conn.send(mavlink2.MAVLink_command_ack_message(m.command, 0).pack(mav_v))
                elif kind == "SET_POSITION_TARGET_LOCAL_NED" and cpu_start is not None:
                    arrived.append((got, (m.vx, m.vy, m.vz)))
    finally:
        try:
            os.killpg(companion.pid, signal.SIGINT)
            companion.wait(10.0)
        except (ProcessLookupError, subprocess.TimeoutExpired):
            os.killpg(companion.pid, signal.SIGKILL)
        for c in conns:
            c.close()
        target_server.close()
    # Which position each arriving setpoint answers: the companion's record holds its setpoints with the
    # position's time_boot_ms; MAVSDK's copy on the wire carries the same float32 velocity.
    position_of: dict[tuple[float, float, float], int] = {}
    log = mavutil.mavlink_connection(str(tmp / "record" / "companion.tlog"))
    while (m := log.recv_match(type="SET_POSITION_TARGET_LOCAL_NED")) is not None:
        if (m.get_srcSystem(), m.get_srcComponent()) == (1, 191):
            position_of.setdefault((m.vx, m.vy, m.vz), m.time_boot_ms)
    round_trips, answered = [], set()
    for got, key in arrived:
        t_boot_ms = position_of.get(key)
        if t_boot_ms in written and t_boot_ms not in answered:  # the first copy (not MAVSDK's re-sends)
            answered.add(t_boot_ms)
            round_trips.append(got - written[t_boot_ms])
    pairs = json.loads(latency_file.read_text()) if latency_file.exists() else []
    inside = [sent - receipt for receipt, sent in pairs if window_start <= receipt <= window_end]
    window = window_end - window_start
    return {"backend": backend, "window_s": window, "steps": len(inside), "setpoints_at_px4": len(arrived),
            "matched": len(round_trips),
            "inside_p50_ms": percentile(inside, 50) * 1e3, "inside_p99_ms": percentile(inside, 99) * 1e3,
            "inside_max_ms": max(inside, default=math.nan) * 1e3,
            "rt_p50_ms": percentile(round_trips, 50) * 1e3, "rt_p99_ms": percentile(round_trips, 99) * 1e3,
            "cpu_percent": (cpu_end - cpu_start) / window * 100.0}


def compare_backends(backends: list[str], seconds: float, rate_hz: float) -> int:
    unknown = [b for b in backends if b not in ("pymavlink", "mavsdk")]
    if unknown:
        print(f"bench_latency: unknown backend(s) {', '.join(unknown)}; use pymavlink, mavsdk",
              file=sys.stderr)
        return 2
    results = [measure(b, seconds, rate_hz) for b in backends]
    print(f"PX4 (minimal, OFFBOARD) at {rate_hz:g} Hz on loopback, {seconds:g} s window per backend")
    print("| backend | steps | setpoints at PX4 (matched) | receipt -> setpoint p50 / p99 / max (companion) "
          "| position written -> its setpoint read p50 / p99 (autopilot side) | CPU share of one core |")
    print("| --- | --- | --- | --- | --- | --- |")
    for r in results:
        print(f"| {r['backend']} | {r['steps']} | {r['setpoints_at_px4']} ({r['matched']}) | "
              f"{r['inside_p50_ms']:.3f} / {r['inside_p99_ms']:.3f} / "
              f"{r['inside_max_ms']:.3f} ms | {r['rt_p50_ms']:.3f} / {r['rt_p99_ms']:.3f} ms | "
              f"{r['cpu_percent']:.1f} % |")
    return 0
