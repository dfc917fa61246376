"""Connection strings, MAVLink 2 over real loopback sockets, routing to the autopilot, and `enclose run`."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from companion.mavlink.link import IterableSource, LinkSet, MavLink
from companion.mavlink.messages import Received, heartbeat_message, mavlink2
from companion.mavlink.transport import LinkError, parse_connection

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("url,kind,host,port,device,baud", [
    ("udpin:0.0.0.0:14540", "udpin", "0.0.0.0", 14540, "", 115200),
    ("udp:127.0.0.1:14550", "udpin", "127.0.0.1", 14550, "", 115200),
    ("udpout:127.0.0.1:14550", "udpout", "127.0.0.1", 14550, "", 115200),
    ("tcp:127.0.0.1:5762", "tcp", "127.0.0.1", 5762, "", 115200),
    ("tcpin:127.0.0.1:5760", "tcpin", "127.0.0.1", 5760, "", 115200),
    ("/dev/ttyUSB0:57600", "serial", "", 0, "/dev/ttyUSB0", 57600),
    ("/dev/ttyACM0,921600", "serial", "", 0, "/dev/ttyACM0", 921600),
    ("/dev/ttyAMA0", "serial", "", 0, "/dev/ttyAMA0", 115200),
    ("serial:/dev/serial0:115200", "serial", "", 0, "/dev/serial0", 115200),
])
def test_connection_strings(url, kind, host, port, device, baud):
    spec = parse_connection(url)
    assert (spec.kind, spec.host, spec.port, spec.device, spec.baud) == (kind, host, port, device, baud)


@pytest.mark.parametrize("url", ["", "tcp:127.0.0.1", "tcp:127.0.0.1:notaport", "tcp:127.0.0.1:70000",
                                 "http://x", "5760"])
def test_bad_connection_strings_are_link_errors(url):
    with pytest.raises(LinkError):
        parse_connection(url)


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _poll_until(link, predicate, timeout_s=3.0):
    deadline = time.monotonic() + timeout_s
    got = []
    while time.monotonic() < deadline:
        got += link.poll(0.05)
        if predicate(got):
            return got
    return got


def test_udpin_sends_only_to_the_autopilot_not_to_the_last_sender():
    port = _free_udp_port()
    link = MavLink(f"udpin:127.0.0.1:{port}", system_id=1, component_id=191, peer_system_id=1)
    autopilot = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    autopilot.bind(("127.0.0.1", 0))
    other.bind(("127.0.0.1", 0))
    try:
        ap = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        tgt = mavlink2.MAVLink(None, srcSystem=2, srcComponent=1)
        px4_heartbeat = mavlink2.MAVLink_heartbeat_message(2, 12, 145, 0, 4, 3)
        autopilot.sendto(px4_heartbeat.pack(ap), ("127.0.0.1", port))
        time.sleep(0.05)
        other.sendto(mavlink2.MAVLink_heartbeat_message(2, 8, 0, 0, 4, 3).pack(tgt), ("127.0.0.1", port))
        got = _poll_until(link, lambda g: len(g) >= 2)
        assert {r.message.get_srcSystem() for r in got} == {1, 2}
        link.send(heartbeat_message())
        autopilot.settimeout(2.0)
        data = autopilot.recv(1024)
        msg = mavlink2.MAVLink(None).parse_buffer(data)[0]
        assert data[0] == 0xFD  # MAVLink 2
        assert (msg.get_srcSystem(), msg.get_srcComponent(), msg.type, msg.autopilot) == (1, 191, 18, 8)
        other.settimeout(0.3)
        with pytest.raises(socket.timeout):
            other.recv(1024)
    finally:
        link.close()
        autopilot.close()
        other.close()


def test_tcp_client_and_server_links_exchange_mavlink2():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    server = MavLink(f"tcpin:127.0.0.1:{port}", name="vehicle", system_id=1, component_id=1)
    client = MavLink(f"tcp:127.0.0.1:{port}", system_id=1, component_id=191)
    try:
        for _ in range(3):
            client.send(heartbeat_message())
            time.sleep(0.02)
        got = _poll_until(server, lambda g: any(r.message.get_type() == "HEARTBEAT" for r in g))
        hb = next(r for r in got if r.message.get_type() == "HEARTBEAT")
        assert isinstance(hb, Received) and hb.link == "vehicle" and hb.message.get_srcComponent() == 191
        server.send(mavlink2.MAVLink_heartbeat_message(2, 3, 217, 4, 4, 3))
        got = _poll_until(client, lambda g: bool(g))
        assert got and got[0].message.custom_mode == 4
    finally:
        client.close()
        server.close()


def test_bad_bytes_are_counted_not_raised():
    port = _free_udp_port()
    link = MavLink(f"udpin:127.0.0.1:{port}")
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.sendto(b"\xfd\x09garbage-not-mavlink" * 5, ("127.0.0.1", port))
        time.sleep(0.1)
        assert link.poll(0.1) == []
    finally:
        link.close()


def test_an_iterable_is_a_message_source():
    src = IterableSource([Received("a", 0.0), Received("b", 1.0)])
    assert [r.message for r in src.poll(0) + src.poll(0)] == ["a", "b"]
    assert src.poll(0) == [] and src.exhausted


def test_a_link_set_sends_only_on_the_vehicle_link():
    sent = {"vehicle": 0, "target": 0}

    class Fake:
        def __init__(self, name):
            self.name = name

        def send(self, m):
            sent[self.name] += 1

        def fds(self):
            return []

    links = LinkSet(Fake("vehicle"), Fake("target"))
    links.send(heartbeat_message())
    assert sent == {"vehicle": 1, "target": 0}
    links.send_heartbeat()
    assert sent == {"vehicle": 2, "target": 1}


def test_links_and_link_sets_close_their_sockets_on_exit():
    with LinkSet(MavLink(f"udpin:127.0.0.1:{_free_udp_port()}"),
                 MavLink(f"udpin:127.0.0.1:{_free_udp_port()}", name="target")) as links:
        assert len(links.vehicle.fds() + links.target.fds()) == 2
    assert links.vehicle.fds() == [] and links.target.fds() == []
    with MavLink(f"udpin:127.0.0.1:{(port := _free_udp_port())}") as link:
        pass
    with MavLink(f"udpin:127.0.0.1:{port}") as again:  # the port is free again
        assert again.fds()
    assert link.fds() == []


def test_enclose_run_prints_status_sends_heartbeats_and_exits_cleanly_on_sigterm(tmp_path):
    """`enclose run` against a silent TCP autopilot: 1 Hz HEARTBEAT as an onboard controller, status lines,
    exit 0 on SIGTERM."""
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(1)
    port = server.getsockname()[1]
    proc = subprocess.Popen(
        [sys.executable, "-m", "enclose", "run", "configs/companion/fake-arducopter.toml",
         "--connect", f"tcp:127.0.0.1:{port}", "--out", str(tmp_path / "record")],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        start_new_session=True)
    try:
        server.settimeout(10.0)
        conn, _ = server.accept()
        conn.settimeout(5.0)
        parser, heartbeats, deadline = mavlink2.MAVLink(None), [], time.monotonic() + 2.6
        while time.monotonic() < deadline:
            try:
                data = conn.recv(4096)
            except TimeoutError:
                break
            heartbeats += [m for m in parser.parse_buffer(data) or [] if m.get_type() == "HEARTBEAT"]
        assert 2 <= len(heartbeats) <= 4
        assert all((m.get_srcComponent(), m.type, m.autopilot) == (191, 18, 8) for m in heartbeats)
        os.killpg(proc.pid, signal.SIGTERM)
        out, err = proc.communicate(timeout=10.0)
        assert proc.returncode == 0, err.decode()
        assert b"no autopilot" in out  # one status line per second
        assert b"SIGTERM" in err
        # The record holds the HEARTBEATs it sent, and was closed cleanly.
        from companion.tlog import TlogStats, read_tlog

        stats = TlogStats()
        beats = [e for e in read_tlog(tmp_path / "record" / "companion.tlog", {"HEARTBEAT"}, stats)]
        assert len(beats) >= len(heartbeats) and stats.truncated == 0
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(5)
        server.close()
