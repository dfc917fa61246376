"""Latency and CPU benchmark of the companion at 50 Hz on loopback (a benchmark, not a test).

Runs ``enclose run`` as a separate process against a minimal MAVLink autopilot played by this script
over TCP on 127.0.0.1: HEARTBEAT in GUIDED (ArduCopter custom mode 4), GLOBAL_POSITION_INT of the
vehicle at 50 Hz of real time (a copter on a circle around a walking target) and the target's
GLOBAL_POSITION_INT (system 2) at 10 Hz. Reported:

* companion latency: from the receipt of each vehicle position message (the host time the bytes were
  read from the socket) to the return of the send of the setpoint it produced, measured inside the
  companion (``enclose run --latency``), p50 / p99 / max;
* round trip seen by this script: from writing the position message to reading the setpoint that
  carries its ``time_boot_ms`` (both kernels' loopback paths included), p50 / p99;
* CPU share of one core used by the companion process over the measurement window, from
  ``/proc/<pid>/stat`` (user + system time).

Usage: ``python benchmarks/bench_latency.py [--seconds 20] [--rate 50]``

``--backends pymavlink,mavsdk`` measures the two PX4 autopilot edges side by side in one run instead:
the script plays a minimal PX4 (HEARTBEAT in OFFBOARD, autopilot 12, quadrotor) on one TCP port and the
target on a second one, as the mavsdk backend needs (and the pymavlink one is given the same), and runs
``enclose run configs/companion/fake-px4.toml --backend B`` against it, one backend after the
other. The round trip is then from writing a position to reading the first copy of its setpoint, found by
its velocity in the companion's record (MAVSDK stamps its setpoints with its own clock, not the
position's ``time_boot_ms``); with the mavsdk backend the
companion's own figure starts when its loop reads the frame MAVSDK handed over, so MAVSDK's receive path
shows in the round trip only.
"""

from __future__ import annotations

import argparse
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

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pymavlink.dialects.v20 import ardupilotmega as mavlink2  # noqa: E402

from companion.mavlink import units  # noqa: E402
from companion.mavlink.geodesy import GeodeticPoint, LocalFrame  # noqa: E402

ORIGIN = GeodeticPoint(-35.363261, 149.165230, 584.0)


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    ticks = os.sysconf("SC_CLK_TCK")
    return (int(fields[11]) + int(fields[12])) / ticks  # utime, stime


def circle_positions(frame: LocalFrame, t_boot_ms: int, t_s: float, *,
                     heading: bool = False) -> tuple[mavlink2.MAVLink_message, mavlink2.MAVLink_message]:
    """GLOBAL_POSITION_INT of the vehicle and of the target at ``t_s``.

    The copter flies a 35 m circle at 8 m/s, 20 m up, around a target walking north at 1 m/s; its
    ``hdg`` is its course if ``heading`` (PX4 fills it), else 0 (unknown).
    """
    w = 8.0 / 35.0
    tx, ty = 0.0, 1.0 * t_s
    x, y = tx + 35.0 * math.cos(w * t_s), ty + 35.0 * math.sin(w * t_s)
    ve, vn = -8.0 * math.sin(w * t_s), 8.0 * math.cos(w * t_s) + 1.0
    p, q = frame.to_geodetic(x, y, 20.0), frame.to_geodetic(tx, ty, 0.0)
    hdg = units.ned_heading_to_cdeg(math.atan2(ve, vn)) if heading else 0
    vehicle = mavlink2.MAVLink_global_position_int_message(
        t_boot_ms, units.deg_to_deg_e7(p.lat_deg), units.deg_to_deg_e7(p.lon_deg), units.m_to_mm(p.alt_m),
        20000, units.m_s_to_cm_s(vn), units.m_s_to_cm_s(ve), 0, hdg)
    target = mavlink2.MAVLink_global_position_int_message(
        t_boot_ms, units.deg_to_deg_e7(q.lat_deg), units.deg_to_deg_e7(q.lon_deg), 584000, 0, 100, 0, 0, 0)
    return vehicle, target


def percentile(values, q):
    s = sorted(values)
    if not s:
        return math.nan
    k = min(len(s) - 1, max(0, int(round(q / 100.0 * (len(s) - 1)))))
    return s[k]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="measurement window (s of wall time)")
    ap.add_argument("--rate", type=float, default=50.0, help="vehicle position rate (Hz)")
    ap.add_argument("--backends", metavar="LIST",
                    help="comma-separated PX4 backends to compare (pymavlink,mavsdk): see the docstring")
    args = ap.parse_args()
    if args.backends:
        from bench_latency_px4 import compare_backends

        return compare_backends([b.strip() for b in args.backends.split(",") if b.strip()], args.seconds,
                                args.rate)

    frame = LocalFrame(ORIGIN)
    server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    server.bind(("127.0.0.1", 0))
    server.listen(1)
    port = server.getsockname()[1]
    tmp = Path(tempfile.mkdtemp(prefix="enclose-bench-"))
    latency_file = tmp / "latency.json"
    # A copy of the shipped ArduCopter config, with the stream rate the benchmark runs at.
    config = (ROOT / "configs" / "companion" / "fake-arducopter.toml").read_text()
    config = config.replace("position_rate_hz = 20.0", f"position_rate_hz = {args.rate:g}")
    (tmp / "bench.toml").write_text(config)
    companion = subprocess.Popen(
        [sys.executable, "-m", "enclose", "run", str(tmp / "bench.toml"),
         "--connect", f"tcp:127.0.0.1:{port}", "--quiet", "--latency", str(latency_file),
         "--out", str(tmp / "record")],
        cwd=ROOT, stdout=subprocess.DEVNULL, stderr=open(tmp / "companion.err", "w"), start_new_session=True)
    try:
        server.settimeout(15.0)
        conn, _ = server.accept()
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        conn.setblocking(False)
        mav_v = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        mav_t = mavlink2.MAVLink(None, srcSystem=2, srcComponent=1)
        parser = mavlink2.MAVLink(None)
        mode = 5  # LOITER until the companion asks for GUIDED
        period = 1.0 / args.rate
        warmup_s = 3.0
        t0 = time.monotonic()
        next_tick = t0
        k = 0
        sent_at: dict[int, float] = {}
        round_trips: list[float] = []
        cpu_start = cpu_end = None
        window_start = window_end = None
        while True:
            now = time.monotonic()
            elapsed = now - t0
            if elapsed >= warmup_s and cpu_start is None:
                # The companion's host clock is on the Unix time scale (it stamps its telemetry log).
                cpu_start, window_start = cpu_seconds(companion.pid), time.time()
            if elapsed >= warmup_s + args.seconds:
                cpu_end, window_end = cpu_seconds(companion.pid), time.time()
                break
            if now >= next_tick:
                t_boot_ms = int(round(k * period * 1000)) + 1
                vehicle, target = circle_positions(frame, t_boot_ms, k * period)
                out = b""
                if k % max(1, int(round(args.rate / 10))) == 0:
                    out += mavlink2.MAVLink_heartbeat_message(2, 3, 217, mode, 4, 3).pack(mav_v)
                    out += target.pack(mav_t)
                out += vehicle.pack(mav_v)
                conn.sendall(out)
                sent_at[t_boot_ms] = time.monotonic()
                k += 1
                next_tick += period
            r, _, _ = select.select([conn], [], [], max(0.0, min(next_tick - time.monotonic(), 0.01)))
            if not r:
                continue
            try:
                data = conn.recv(65536)
            except BlockingIOError:
                continue
            got = time.monotonic()
            for m in parser.parse_buffer(data) or []:
                kind = m.get_type()
                if kind == "COMMAND_LONG":
                    if m.command == mavlink2.MAV_CMD_DO_SET_MODE:
                        mode = int(m.param2)
                    conn.sendall(mavlink2.MAVLink_command_ack_message(m.command, 0).pack(mav_v))
                elif kind == "SET_POSITION_TARGET_LOCAL_NED":
                    t_sent = sent_at.pop(m.time_boot_ms, None)
                    if t_sent is not None and cpu_start is not None:
                        round_trips.append(got - t_sent)
    finally:
        try:
            os.killpg(companion.pid, signal.SIGINT)
            companion.wait(10.0)
        except (ProcessLookupError, subprocess.TimeoutExpired):
            os.killpg(companion.pid, signal.SIGKILL)
        server.close()
    pairs = json.loads(latency_file.read_text()) if latency_file.exists() else []
    inside = [sent - receipt for receipt, sent in pairs if window_start <= receipt <= window_end]
    window = window_end - window_start
    record = sorted((tmp / "record").glob("*"))
    print(f"record written: {', '.join(f'{p.name} {p.stat().st_size} B' for p in record) or 'none'}")
    cpu = (cpu_end - cpu_start) / window
    print(f"companion at {args.rate:g} Hz on loopback, {window:.1f} s window, {len(inside)} setpoints")
    print(f"  receipt -> setpoint sent (inside the companion): p50 {percentile(inside, 50) * 1e3:.3f} ms, "
          f"p99 {percentile(inside, 99) * 1e3:.3f} ms, max {max(inside) * 1e3:.3f} ms")
    rt50, rt99 = percentile(round_trips, 50) * 1e3, percentile(round_trips, 99) * 1e3
    print(f"  round trip seen by the autopilot side:           p50 {rt50:.3f} ms, "
          f"p99 {rt99:.3f} ms")
    print(f"  CPU share of one core used by the companion: {cpu * 100:.1f} %")
    target = percentile(inside, 99) <= 1e-3
    print(f"  target p99 <= 1 ms: {'met' if target else 'NOT met'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
