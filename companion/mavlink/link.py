"""MAVLink 2 links chosen by connection string, and the message pump the companion reads from.

Connection strings (the usual MAVLink tool forms):

=============================  ============================================================
``udpin:HOST:PORT``            listen for datagrams on HOST:PORT (PX4 SITL: 127.0.0.1:14540)
``udpout:HOST:PORT``           send datagrams to HOST:PORT, read the replies
``udp:HOST:PORT``              same as ``udpin`` (legacy form)
``tcp:HOST:PORT``              TCP client (ArduPilot SITL: 127.0.0.1:5762)
``tcpin:HOST:PORT``            TCP server; the most recent client is the peer
``serial:DEVICE[:BAUD]``       serial port; also ``DEVICE[:BAUD]`` / ``DEVICE,BAUD`` for
                               a path starting with ``/dev/`` (default 115200 baud)
=============================  ============================================================

Every link encodes and decodes MAVLink 2 with the ``ardupilotmega`` dialect
and identifies itself as ``(system_id, component_id)`` (component 191,
MAV_COMP_ID_ONBOARD_COMPUTER, by default). The companion loop never touches a
socket: it reads :class:`~companion.mavlink.messages.Received` items from a
:class:`MessageSource` (``poll(timeout_s) -> list[Received]``) and writes
through :meth:`MavLink.send`. A recorded log can later be another
``MessageSource`` with the receipt times it recorded.

Trust on a listening UDP link: datagrams may arrive from several peers
(autopilot, target emitter, a ground station). Every MAVLink identity (system,
component) is pinned to the first address it was heard from; the autopilot's
(``peer_system_id``, ``peer_component_id``) only by its first valid HEARTBEAT,
and nothing it claims to send is passed on before that. A frame claiming a
pinned identity from another address is an impostor's: dropped, counted and
reported once per address. What the companion sends goes only to the pinned
autopilot address. Each datagram is parsed on its own (MAVLink over UDP puts
whole frames in a datagram), so a garbage datagram cannot swallow the next
one's frames; frames of unknown message ids are counted as junk and dropped.

Signing (``signing_key``): MAVLink 2 signing with a 32-byte secret
(:mod:`companion.mavlink.trust`). Every frame sent is signed; a received frame
that is unsigned, wrongly signed or replayed (timestamp not newer than its
stream's last) is dropped and counted. Dropped frames are not passed on, so the
telemetry log, which records what the link passed on, does not hold them.
"""

from __future__ import annotations

import os
import select
import socket
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any, Protocol

from companion.mavlink.messages import (
    MAV_COMP_ID_AUTOPILOT1,
    MAV_COMP_ID_ONBOARD_COMPUTER,
    Received,
    heartbeat_message,
    mavlink2,
)
from companion.mavlink.trust import SignedParser, enable_signing, signing_timestamp

__all__ = [
    "LinkError", "ConnectionSpec", "parse_connection", "MessageSource", "MavLink", "LinkSet",
    "IterableSource", "HeartbeatPacer",
]

_KINDS = ("udpin", "udpout", "tcp", "tcpin", "serial")
_DEFAULT_BAUD = 115200


class LinkError(ValueError):
    """A connection string that cannot be used, or a link that could not be opened."""


@dataclass(frozen=True, slots=True)
class ConnectionSpec:
    """A parsed connection string: ``kind`` in udpin/udpout/tcp/tcpin/serial."""

    kind: str
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = _DEFAULT_BAUD

    def __str__(self) -> str:
        if self.kind == "serial":
            return f"serial:{self.device}:{self.baud}"
        return f"{self.kind}:{self.host}:{self.port}"


def _host_port(rest: str, url: str) -> tuple[str, int]:
    host, sep, port = rest.rpartition(":")
    if not sep or not host:
        raise LinkError(f"connection string {url!r}: expected HOST:PORT after the scheme")
    try:
        number = int(port)
    except ValueError:
        raise LinkError(f"connection string {url!r}: port {port!r} is not an integer") from None
    if not 0 < number < 65536:
        raise LinkError(f"connection string {url!r}: port {number} out of range 1-65535")
    return host, number


def _device_baud(rest: str, url: str) -> tuple[str, int]:
    for sep in (",", ":"):
        device, found, baud = rest.rpartition(sep)
        if found and baud.isdigit():
            return device, int(baud)
    if not rest:
        raise LinkError(f"connection string {url!r}: no serial device")
    return rest, _DEFAULT_BAUD


def parse_connection(url: str) -> ConnectionSpec:
    """Parse a MAVLink connection string; raises :class:`LinkError` naming what is wrong."""
    if not isinstance(url, str) or not url:
        raise LinkError("empty connection string")
    if url.startswith("/dev/") or url.startswith("COM"):
        device, baud = _device_baud(url, url)
        return ConnectionSpec("serial", device=device, baud=baud)
    scheme, sep, rest = url.partition(":")
    if not sep:
        raise LinkError(f"connection string {url!r}: expected one of {', '.join(_KINDS)}:..., or /dev/...")
    if scheme == "udp":
        scheme = "udpin"
    if scheme == "serial":
        device, baud = _device_baud(rest, url)
        return ConnectionSpec("serial", device=device, baud=baud)
    if scheme not in _KINDS:
        raise LinkError(f"connection string {url!r}: unknown scheme {scheme!r} (use {', '.join(_KINDS)})")
    host, port = _host_port(rest, url)
    return ConnectionSpec(scheme, host=host, port=port)


# ----------------------------------------------------------------------------------------------------
# Transports: bytes in, bytes out, one file descriptor each.
# ----------------------------------------------------------------------------------------------------

class _Transport(Protocol):
    def fileno(self) -> int: ...
    def read(self) -> list[tuple[bytes, Any]]: ...
    def write(self, data: bytes, peer: Any = None) -> None: ...
    def close(self) -> None: ...


class _UdpTransport:
    def __init__(self, spec: ConnectionSpec) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.listening = spec.kind == "udpin"
        if self.listening:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                self.sock.bind((spec.host, spec.port))
            except OSError as exc:
                self.sock.close()
                raise LinkError(f"{spec}: cannot listen: {exc}") from None
            self.destination = None
        else:
            try:
                self.destination = (socket.gethostbyname(spec.host), spec.port)
            except OSError as exc:  # socket.gaierror: the name does not resolve
                self.sock.close()
                raise LinkError(f"{spec}: cannot resolve host {spec.host!r}: {exc.strerror or exc}") from None
        self.sock.setblocking(False)

    def fileno(self) -> int:
        return self.sock.fileno()

    def read(self) -> list[tuple[bytes, Any]]:
        out = []
        while True:
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except ConnectionRefusedError:
                # udpout to a port nobody listens on yet: ICMP unreachable, keep trying.
                break
            out.append((data, addr))
        return out

    def write(self, data: bytes, peer: Any = None) -> None:
        # A listening link answers only the pinned peer it is given, never whoever sent the last datagram.
        dest = self.destination if self.destination is not None else peer
        if dest is None:
            return  # a listening link that has heard nobody cannot send yet
        try:
            self.sock.sendto(data, dest)
        except (BlockingIOError, ConnectionRefusedError, OSError):
            pass  # UDP is lossy by contract; the next period sends again

    def close(self) -> None:
        self.sock.close()


class _TcpClientTransport:
    """TCP client that reconnects (SITL restarts) without blocking the loop."""

    def __init__(self, spec: ConnectionSpec, connect_timeout_s: float = 10.0) -> None:
        self.spec = spec
        self.sock: socket.socket | None = None
        deadline = time.monotonic() + connect_timeout_s
        last_error: Exception | None = None
        while time.monotonic() < deadline:
            try:
                self._connect()
                return
            except OSError as exc:
                last_error = exc
                time.sleep(0.1)
        raise LinkError(f"{spec}: cannot connect within {connect_timeout_s:g} s: {last_error}")

    def _connect(self) -> None:
        try:
            socket.getaddrinfo(self.spec.host, self.spec.port, type=socket.SOCK_STREAM)
        except socket.gaierror as exc:  # a name that does not resolve will not resolve on a retry either
            raise LinkError(f"{self.spec}: cannot resolve host {self.spec.host!r}: {exc.strerror}") from None
        sock = socket.create_connection((self.spec.host, self.spec.port), timeout=2.0)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.setblocking(False)
        self.sock = sock

    def fileno(self) -> int:
        return self.sock.fileno() if self.sock is not None else -1

    def read(self) -> list[tuple[bytes, Any]]:
        if self.sock is None:
            try:
                self._connect()
            except (OSError, LinkError):
                return []
        out = []
        while True:
            try:
                data = self.sock.recv(65536)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                data = b""
            if not data:
                self.sock.close()
                self.sock = None
                break
            out.append((data, None))
        return out

    def write(self, data: bytes, peer: Any = None) -> None:
        if self.sock is None:
            return
        try:
            self.sock.sendall(data)
        except (BlockingIOError, OSError):
            pass

    def close(self) -> None:
        if self.sock is not None:
            self.sock.close()
            self.sock = None


class _TcpServerTransport:
    def __init__(self, spec: ConnectionSpec) -> None:
        self.server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self.server.bind((spec.host, spec.port))
        except OSError as exc:
            self.server.close()
            raise LinkError(f"{spec}: cannot listen: {exc}") from None
        self.server.listen(1)
        self.server.setblocking(False)
        self.client: socket.socket | None = None

    def fileno(self) -> int:
        return self.client.fileno() if self.client is not None else self.server.fileno()

    def read(self) -> list[tuple[bytes, Any]]:
        try:
            client, _ = self.server.accept()
            if self.client is not None:
                self.client.close()
            client.setblocking(False)
            client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self.client = client
        except (BlockingIOError, InterruptedError):
            pass
        out = []
        while self.client is not None:
            try:
                data = self.client.recv(65536)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                data = b""
            if not data:
                self.client.close()
                self.client = None
                break
            out.append((data, None))
        return out

    def fds(self) -> list[int]:
        return [self.server.fileno()] + ([self.client.fileno()] if self.client is not None else [])

    def write(self, data: bytes, peer: Any = None) -> None:
        if self.client is None:
            return
        try:
            self.client.sendall(data)
        except OSError:
            pass

    def close(self) -> None:
        if self.client is not None:
            self.client.close()
        self.server.close()


class _SerialTransport:
    """A serial device in raw mode at the given baud rate (POSIX termios; no extra dependency)."""

    def __init__(self, spec: ConnectionSpec) -> None:
        import termios
        import tty

        speed = getattr(termios, f"B{spec.baud}", None)
        if speed is None:
            raise LinkError(f"{spec}: unsupported baud rate {spec.baud}")
        try:
            self.fd = os.open(spec.device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError as exc:
            raise LinkError(f"{spec}: cannot open: {exc.strerror or exc}") from None
        try:
            tty.setraw(self.fd)
            attrs = termios.tcgetattr(self.fd)
            attrs[4] = attrs[5] = speed
            termios.tcsetattr(self.fd, termios.TCSANOW, attrs)
        except termios.error:
            os.close(self.fd)
            raise LinkError(f"{spec}: {spec.device} is not a serial port (a terminal device)") from None

    def fileno(self) -> int:
        return self.fd

    def read(self) -> list[tuple[bytes, Any]]:
        out = []
        while True:
            try:
                data = os.read(self.fd, 4096)
            except (BlockingIOError, InterruptedError):
                break
            if not data:
                break
            out.append((data, None))
        return out

    def write(self, data: bytes, peer: Any = None) -> None:
        try:
            os.write(self.fd, data)
        except OSError:
            pass

    def close(self) -> None:
        os.close(self.fd)


def _open_transport(spec: ConnectionSpec, connect_timeout_s: float) -> _Transport:
    if spec.kind in ("udpin", "udpout"):
        return _UdpTransport(spec)
    if spec.kind == "tcp":
        return _TcpClientTransport(spec, connect_timeout_s)
    if spec.kind == "tcpin":
        return _TcpServerTransport(spec)
    return _SerialTransport(spec)


# ----------------------------------------------------------------------------------------------------
# The link and the pump.
# ----------------------------------------------------------------------------------------------------

class MessageSource(Protocol):
    """Anything that yields received messages: a live link, several links, or a recorded log."""

    def poll(self, timeout_s: float) -> list[Received]:
        """Messages received within ``timeout_s`` (possibly none), oldest first."""
        ...


class _Writer:
    """File-like object pymavlink's ``MAVLink.send`` writes to; routes to the autopilot's address."""

    def __init__(self, link: MavLink) -> None:
        self.link = link

    def write(self, data: bytes) -> None:
        self.link._transport.write(data, self.link._autopilot_peer)
        self.link.bytes_sent += len(data)


class MavLink:
    """One MAVLink 2 link: connection string in, decoded messages out, packed messages sent.

    Parameters
    ----------
    url : str
        Connection string (see the module docstring).
    name : str
        Label put on every :class:`Received` (``"vehicle"``, ``"target"``).
    system_id, component_id : int
        Our own MAVLink identity (component 191 = MAV_COMP_ID_ONBOARD_COMPUTER).
    peer_system_id, peer_component_id : int
        The peer's identity (the autopilot's on the vehicle link): what we send goes to its pinned
        address on a listening UDP link (see the module docstring).
    pin_by_heartbeat : bool
        Pin the peer by its first HEARTBEAT only (an autopilot); else by its first frame (a target).
    only_systems, drop_systems : sets of system ids
        Pass on only frames of ``only_systems`` (if given) and none of ``drop_systems``; the others are
        counted as ``other``. With a separate target link each link then carries one party, which is
        what a replay assumes (a telemetry log does not say which link a frame came in on).
    signing_key : bytes or None
        MAVLink 2 signing secret (32 bytes): sign everything sent, accept only frames signed with it.
    signing_link_id : int
        The link id put in our signatures (MAVLink signing: one per link of a system).
    clock : callable
        Monotonic host clock for receipt times (s).
    on_event : callable, optional
        Receives one line per new kind of trouble (an impostor's address, the first unsigned frame...).
    """

    COUNTERS = ("bad", "junk", "unsigned", "badsig", "impostor", "other")

    def __init__(self, url: str, *, name: str = "vehicle", system_id: int = 1,
                 component_id: int = MAV_COMP_ID_ONBOARD_COMPUTER, peer_system_id: int = 1,
                 peer_component_id: int = MAV_COMP_ID_AUTOPILOT1, signing_key: bytes | None = None,
                 signing_link_id: int = 0, connect_timeout_s: float = 10.0,
                 clock: Callable[[], float] = time.monotonic,
                 on_event: Callable[[str], None] | None = None, pin_by_heartbeat: bool = True,
                 only_systems: frozenset[int] | None = None,
                 drop_systems: frozenset[int] = frozenset()) -> None:
        self.spec = parse_connection(url)
        self.name = name
        self.peer_system_id = peer_system_id
        self.peer_ids = (peer_system_id, peer_component_id)
        self.pin_by_heartbeat = pin_by_heartbeat
        self.only_systems = only_systems
        self.drop_systems = drop_systems
        self.clock = clock
        self.on_event = on_event
        self._transport = _open_transport(self.spec, connect_timeout_s)
        self._datagrams = self.spec.kind in ("udpin", "udpout")
        self._pinning = self.spec.kind == "udpin"
        self._pins: dict[tuple[int, int], Any] = {}
        self._reported: set[tuple[str, Any]] = set()
        self._autopilot_peer: Any = None
        self.mav = SignedParser(_Writer(self), srcSystem=system_id, srcComponent=component_id)
        self.mav.robust_parsing = True
        self.signed = signing_key is not None
        if signing_key is not None:
            enable_signing(self.mav, signing_key, signing_link_id)
        self.bytes_sent = 0
        self.messages_received = 0
        self.counts = dict.fromkeys(self.COUNTERS, 0)

    @property
    def bad_messages(self) -> int:
        return self.counts["bad"]

    def fds(self) -> list[int]:
        fds = getattr(self._transport, "fds", None)
        if fds is not None:
            return fds()
        fd = self._transport.fileno()
        return [fd] if fd >= 0 else []

    def _report(self, kind: str, key: Any, text: str) -> None:
        if (kind, key) in self._reported or len(self._reported) > 1000:
            return
        self._reported.add((kind, key))
        if self.on_event is not None:
            self.on_event(f"{self.name} link: {text}")

    def _drop_bad(self, msg: Any) -> None:
        reason = getattr(msg, "reason", "")
        if reason == "Invalid signature":
            data = bytes(getattr(msg, "data", b""))
            signed = len(data) > 2 and data[0] == 0xFD and data[2] & mavlink2.MAVLINK_IFLAG_SIGNED
            kind = "badsig" if signed else "unsigned"
            self.counts[kind] += 1
            self._report(kind, None, "frames signed with another key (or replayed) dropped" if signed
                         else "unsigned frames dropped (signing is on)")
        else:
            self.counts["bad"] += 1

    def _admit(self, msg: Any, addr: Any) -> bool:
        """The pinning rule of a listening UDP link (see the module docstring)."""
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        pinned = self._pins.get(src)
        if pinned is None:
            if src == self.peer_ids and self.pin_by_heartbeat and msg.get_type() != "HEARTBEAT":
                return False  # the autopilot is pinned by its HEARTBEAT only
            self._pins[src] = addr
            if src == self.peer_ids:
                self._autopilot_peer = addr
            return True
        if pinned == addr:
            return True
        self.counts["impostor"] += 1
        self._report("impostor", (src, addr), f"{addr[0]}:{addr[1]} claims system {src[0]} component "
                     f"{src[1]}, pinned to {pinned[0]}:{pinned[1]}: ignored, never answered")
        return False

    def read(self) -> list[Received]:
        """Everything available now, decoded (bad, junk, unsigned and impostors' frames dropped, counted)."""
        out: list[Received] = []
        mav = self.mav
        for data, addr in self._transport.read():
            receipt = self.clock()
            if self._datagrams and mav.buf_len():
                # A datagram holds whole frames: what the last one left unfinished was a broken frame.
                self.counts["bad"] += 1
                mav.buf, mav.buf_index, mav.expected_length = bytearray(), 0, mavlink2.HEADER_LEN_V1 + 2
            try:
                messages = mav.parse_buffer(data) or []
            except Exception:  # pymavlink raises its own MAVError on a broken frame
                self.counts["bad"] += 1
                continue
            for msg in messages:
                mtype = msg.get_type()
                if mtype == "BAD_DATA":
                    self._drop_bad(msg)
                    continue
                if mtype.startswith("UNKNOWN_"):
                    self.counts["junk"] += 1
                    self._report("junk", None, "frames of unknown message ids dropped (junk); counted")
                    continue
                if self._pinning and addr is not None and not self._admit(msg, addr):
                    continue
                if self.only_systems is not None or self.drop_systems:
                    system = msg.get_srcSystem()
                    if (self.only_systems is not None and system not in self.only_systems) \
                            or system in self.drop_systems:
                        self.counts["other"] += 1
                        continue
                self.messages_received += 1
                out.append(Received(msg, receipt, self.name))
        return out

    def poll(self, timeout_s: float) -> list[Received]:
        fds = self.fds()
        if fds and timeout_s > 0:
            select.select(fds, [], [], timeout_s)
        elif timeout_s > 0:
            time.sleep(timeout_s)
        return self.read()

    def send(self, message: Any) -> None:
        """Pack (MAVLink 2, our system/component, next sequence number; signed if a key is set) and write."""
        if self.signed:
            # The signing timestamp must never go back and should follow the wall clock (MAVLink signing).
            self.mav.signing.timestamp = max(self.mav.signing.timestamp, signing_timestamp())
        self.mav.send(message)

    def close(self) -> None:
        self._transport.close()


class LinkSet:
    """The vehicle link plus an optional separate target link, polled together.

    Setpoints and commands go only to the vehicle link (:meth:`send`).
    """

    def __init__(self, vehicle: MavLink, target: MavLink | None = None) -> None:
        self.vehicle = vehicle
        self.target = target
        self.links = [vehicle] + ([target] if target is not None else [])

    def poll(self, timeout_s: float) -> list[Received]:
        fds = [fd for link in self.links for fd in link.fds()]
        if fds and timeout_s > 0:
            select.select(fds, [], [], timeout_s)
        elif timeout_s > 0:
            time.sleep(timeout_s)
        out: list[Received] = []
        for link in self.links:
            out.extend(link.read())
        return out

    def send(self, message: Any) -> None:
        self.vehicle.send(message)

    def send_heartbeat(self) -> None:
        """Our HEARTBEAT on every link, so each peer sees the onboard controller."""
        for link in self.links:
            link.send(heartbeat_message())

    def close(self) -> None:
        for link in self.links:
            link.close()


class IterableSource:
    """A :class:`MessageSource` over a finite iterable of :class:`Received` (tests, replay)."""

    def __init__(self, items: Iterable[Received]) -> None:
        self._items = iter(items)
        self.exhausted = False

    def poll(self, timeout_s: float) -> list[Received]:
        try:
            return [next(self._items)]
        except StopIteration:
            self.exhausted = True
            return []


class HeartbeatPacer:
    """Decides when the next 1 Hz HEARTBEAT is due (host time, passed in)."""

    def __init__(self, period_s: float = 1.0) -> None:
        self.period_s = period_s
        self._next = float("-inf")

    @property
    def next_s(self) -> float:
        """Host time of the next beat (-inf before the first)."""
        return self._next

    def due(self, now_s: float) -> bool:
        if now_s >= self._next:
            late = now_s - self._next > self.period_s  # first beat, or the loop was held up: restart the grid
            self._next = now_s + self.period_s if late else self._next + self.period_s
            return True
        return False
