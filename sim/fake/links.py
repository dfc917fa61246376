"""The fake autopilot's links: listening MAVLink 2 sockets with at most one peer each, like SITL's ports.

``tcpin:HOST:PORT`` listens for one TCP client (a new connection replaces the old one, and a slow peer
gets at most :attr:`Link.MAX_BACKLOG` bytes queued); ``udpin:HOST:PORT`` answers the last sender;
``udpout:HOST:PORT`` sends to a fixed address from a port of its own and reads the replies there
(PX4 SITL's offboard port).
"""

from __future__ import annotations

import errno
import socket
import time
from collections.abc import Callable

from companion.config import ConfigError
from companion.logs import TlogWriter
from companion.mavlink.trust import SignedParser, enable_signing, signing_timestamp
from sim.fake.wire import TARGET_COMPID, TARGET_SYSID, VEHICLE_COMPID, VEHICLE_SYSID, mavlink

__all__ = ["Link", "parse_listen_url"]


def parse_listen_url(url: str) -> tuple[str, str, int]:
    """``tcpin:HOST:PORT``, ``udpin:HOST:PORT`` or ``udpout:HOST:PORT`` -> (kind, host, port).

    ``udpout`` is how PX4 SITL talks: it sends to a fixed address (e.g. the offboard API port
    14540) from a port of its own and reads the replies there.
    """
    parts = url.split(":")
    if len(parts) != 3 or parts[0] not in ("tcpin", "udpin", "udpout"):
        raise ConfigError(f"--listen {url!r}: expected tcpin:HOST:PORT, udpin:HOST:PORT or udpout:HOST:PORT")
    try:
        port = int(parts[2])
    except ValueError:
        raise ConfigError(f"--listen {url!r}: port must be an integer") from None
    if not 0 < port < 65536:
        raise ConfigError(f"--listen {url!r}: port out of range")
    return parts[0], parts[1], port


class Link:
    """One listening MAVLink 2 endpoint with at most one peer, like a SITL serial port.

    Received bytes are parsed with the ardupilotmega dialect; outgoing messages
    are packed by two encoders, one for the vehicle (system 1) and one for the
    simulated target (system 2), each with its own sequence numbers.
    """

    MAX_BACKLOG = 1 << 20  # bytes queued for a slow TCP peer before dropping (like a full serial buffer)

    def __init__(self, url: str, index: int, signing_key: bytes | None = None) -> None:
        self.url = url
        self.signing_key = signing_key
        self.index = index
        self.kind, host, port = parse_listen_url(url)
        self.client: socket.socket | None = None
        self.peer: tuple[str, int] | None = None
        self._out = bytearray()
        if self.kind == "tcpin":
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self.sock.bind((host, port))
            self.sock.listen(1)
        elif self.kind == "udpin":
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.sock.bind((host, port))
        else:  # udpout: fixed destination, replies read on our own (ephemeral) port
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.sock.bind((host, 0))
            self.peer = (host, port)
        self.sock.setblocking(False)
        self.rx = self._parser()
        self.vehicle = mavlink.MAVLink(self, srcSystem=VEHICLE_SYSID, srcComponent=VEHICLE_COMPID)
        self.target = mavlink.MAVLink(self, srcSystem=TARGET_SYSID, srcComponent=TARGET_COMPID)
        if signing_key is not None:
            # MAVLink 2 signing as ArduPilot does it with a key set: everything sent is signed, unsigned or
            # wrongly signed frames are dropped.
            enable_signing(self.vehicle, signing_key, index)
            enable_signing(self.target, signing_key, index)
        self.on_connect: Callable[[Link], None] | None = None
        self.received = 0
        # Recording (--log-dir): every frame sent or received on this link, stamped with wall-clock Unix
        # time as telemetry logs are; shared by all links of the fake.
        self.tlog: TlogWriter | None = None

    @property
    def connected(self) -> bool:
        return self.client is not None if self.kind == "tcpin" else self.peer is not None

    def fileobjs(self) -> list[socket.socket]:
        return [self.sock] + ([self.client] if self.client is not None else [])

    def _drop_client(self) -> None:
        if self.client is not None:
            try:
                self.client.close()
            except OSError:
                pass
        self.client = None
        self._out.clear()
        self.rx = self._parser()

    def _parser(self) -> mavlink.MAVLink:
        rx = SignedParser(None)
        rx.robust_parsing = True
        if self.signing_key is not None:
            enable_signing(rx, self.signing_key, self.index)
        return rx

    def read(self, fileobj: socket.socket) -> list:
        """Read what is available on ``fileobj``; returns the parsed messages."""
        data = b""
        if self.kind == "tcpin":
            if fileobj is self.sock:
                try:
                    conn, _ = self.sock.accept()
                except OSError:
                    return []
                # A new connection replaces the old one: a restarted client gets the port back at once.
                self._drop_client()
                conn.setblocking(False)
                conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                self.client = conn
                if self.on_connect:
                    self.on_connect(self)
                return []
            try:
                data = fileobj.recv(65536)
            except (BlockingIOError, InterruptedError):
                return []
            except OSError:
                data = b""
            if not data:
                self._drop_client()
                return []
        else:
            try:
                data, addr = self.sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError, ConnectionRefusedError):
                return []
            if self.kind == "udpin":
                first = self.peer is None
                self.peer = addr
                if first and self.on_connect:
                    self.on_connect(self)
        msgs = self.rx.parse_buffer(data) or []
        out = [m for m in msgs if m.get_type() != "BAD_DATA"]
        self.received += len(out)
        if self.tlog is not None and out:
            now = time.time()
            for m in out:
                self.tlog.write(m.get_msgbuf(), now)
        return out

    # file-like write for the pymavlink encoders
    def write(self, buf: bytes) -> None:
        if self.kind == "tcpin":
            if self.client is None:
                return
            if len(self._out) > self.MAX_BACKLOG:
                return
            self._out += buf
        elif self.peer is not None:
            try:
                self.sock.sendto(buf, self.peer)
            except OSError:
                return
        else:
            return
        if self.tlog is not None:  # one frame per call: pymavlink's send() writes each packed frame at once
            self.tlog.write(buf, time.time())

    def write_raw(self, buf: bytes) -> None:
        self.write(buf)

    def flush(self) -> None:
        if self.signing_key is not None:
            # Signing timestamps follow the wall clock, never going back (MAVLink signing).
            now = signing_timestamp()
            for mav in (self.vehicle, self.target):
                mav.signing.timestamp = max(mav.signing.timestamp, now)
        if self.kind != "tcpin" or self.client is None or not self._out:
            return
        try:
            sent = self.client.send(self._out)
            del self._out[:sent]
        except (BlockingIOError, InterruptedError):
            pass
        except OSError as exc:
            if exc.errno in (errno.EPIPE, errno.ECONNRESET, errno.ENOTCONN):
                self._drop_client()

    def close(self) -> None:
        self._drop_client()
        try:
            self.sock.close()
        except OSError:
            pass
