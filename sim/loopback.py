"""Loopback helpers for the processes that stand in for the world (demo, tests, benchmarks)."""

from __future__ import annotations

import socket
import time
from pathlib import Path

__all__ = ["free_port", "tcp_listening", "wait_tcp_listening"]


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    """A port on 127.0.0.1 that is free now (TCP by default, ``socket.SOCK_DGRAM`` for UDP)."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def tcp_listening(port: int) -> bool:
    """True if something listens on TCP ``port`` (read from /proc; True if /proc cannot be read).

    Probing by connecting would count as a client, and the fake autopilot starts its clock at its
    first client.
    """
    try:
        rows = Path("/proc/net/tcp").read_text().splitlines()[1:]
    except OSError:
        return True
    return any(r.split()[3] == "0A" and int(r.split()[1].split(":")[1], 16) == port for r in rows)


def wait_tcp_listening(port: int, timeout_s: float) -> bool:
    """Poll :func:`tcp_listening` until it holds or ``timeout_s`` of wall time has passed."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if tcp_listening(port):
            return True
        time.sleep(0.02)
    return False
