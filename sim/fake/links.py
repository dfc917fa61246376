"""The fake autopilot's links: one listening MAVLink 2 endpoint with at most one peer each, like SITL's ports.

The sockets are :mod:`companion.mavlink.transport`'s, opened as SITL's behave: ``tcpin:HOST:PORT``
listens for one TCP client (a new connection replaces the old one; a slow peer gets at most
:attr:`Link.MAX_BACKLOG` bytes queued, then whole frames are dropped as a full serial buffer drops
them); ``udpin:HOST:PORT`` answers the last sender; ``udpout:HOST:PORT`` sends to a fixed address from
a port of its own and reads the replies there (PX4 SITL's offboard port). The transport moves bytes;
parsing, signing and the recording are this module's.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from companion.config import ConfigError
from companion.mavlink.transport import ConnectionSpec, PeerPolicy, open_transport
from companion.mavlink.trust import SignedParser, enable_signing, signing_timestamp
from companion.tlog import TlogWriter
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
    simulated target (system 2), each with its own sequence numbers. Opening it may raise
    :class:`companion.mavlink.transport.LinkError` (the port is taken).
    """

    MAX_BACKLOG = 1 << 20  # bytes queued for a slow TCP peer before dropping (like a full serial buffer)

    def __init__(self, url: str, index: int, signing_key: bytes | None = None) -> None:
        self.url = url
        self.signing_key = signing_key
        self.index = index
        self.kind, host, port = parse_listen_url(url)
        self.on_connect: Callable[[Link], None] | None = None
        self.rx = self._parser()
        self.transport = open_transport(
            ConnectionSpec(self.kind, host=host, port=port), peer_policy=PeerPolicy.LAST_SENDER,
            max_backlog_bytes=self.MAX_BACKLOG, on_connect=self._connected,
        )
        self.vehicle = mavlink.MAVLink(self, srcSystem=VEHICLE_SYSID, srcComponent=VEHICLE_COMPID)
        self.target = mavlink.MAVLink(self, srcSystem=TARGET_SYSID, srcComponent=TARGET_COMPID)
        if signing_key is not None:
            # MAVLink 2 signing as ArduPilot does it with a key set: everything sent is signed, unsigned or
            # wrongly signed frames are dropped.
            enable_signing(self.vehicle, signing_key, index)
            enable_signing(self.target, signing_key, index)
        self.received = 0
        # Recording (--out): every frame sent or received on this link, stamped with wall-clock Unix
        # time as telemetry logs are; shared by all links of the fake.
        self.tlog: TlogWriter | None = None

    @property
    def connected(self) -> bool:
        return self.transport.connected

    def fileobjs(self) -> list:
        return self.transport.fileobjs()

    def _connected(self) -> None:
        # A new peer (a TCP client accepted, replacing the old one; the first datagram on udpin) starts
        # with a parser of its own.
        self.rx = self._parser()
        if self.on_connect:
            self.on_connect(self)

    def _parser(self) -> mavlink.MAVLink:
        rx = SignedParser(None)
        rx.robust_parsing = True
        if self.signing_key is not None:
            enable_signing(rx, self.signing_key, self.index)
        return rx

    def read(self) -> list:
        """Read what is available; returns the parsed messages."""
        out = []
        for data, _ in self.transport.read():
            out += [m for m in self.rx.parse_buffer(data) or [] if m.get_type() != "BAD_DATA"]
        self.received += len(out)
        if self.tlog is not None and out:
            now = time.time()
            for m in out:
                self.tlog.write(m.get_msgbuf(), now)
        return out

    # file-like write for the pymavlink encoders
    def write(self, buf: bytes) -> None:
        # one frame per call: pymavlink's send() writes each packed frame at once; recorded if it was taken
        if self.transport.write(buf) and self.tlog is not None:
            self.tlog.write(buf, time.time())

    def write_raw(self, buf: bytes) -> None:
        self.write(buf)

    def flush(self) -> None:
        if self.signing_key is not None:
            # Signing timestamps follow the wall clock, never going back (MAVLink signing).
            now = signing_timestamp()
            for mav in (self.vehicle, self.target):
                mav.signing.timestamp = max(mav.signing.timestamp, now)
        self.transport.flush()

    def close(self) -> None:
        self.transport.close()
