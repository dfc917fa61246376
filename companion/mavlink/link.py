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

Routing rule for a listening UDP link: datagrams may arrive from several
peers (autopilot, target emitter, a ground station); what the companion sends
goes only to the address the *autopilot* (``peer_system_id``, component 1)
last sent from, never to whoever sent the last packet.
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
        self.last_peer: Any = None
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
            self.last_peer = addr
            out.append((data, addr))
        return out

    def write(self, data: bytes, peer: Any = None) -> None:
        dest = self.destination if self.destination is not None else (peer or self.last_peer)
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
    peer_system_id : int
        The autopilot's system id, for routing on a listening UDP link.
    clock : callable
        Monotonic host clock for receipt times (s).
    """

    def __init__(self, url: str, *, name: str = "vehicle", system_id: int = 1,
                 component_id: int = MAV_COMP_ID_ONBOARD_COMPUTER, peer_system_id: int = 1,
                 connect_timeout_s: float = 10.0, clock: Callable[[], float] = time.monotonic) -> None:
        self.spec = parse_connection(url)
        self.name = name
        self.peer_system_id = peer_system_id
        self.clock = clock
        self._transport = _open_transport(self.spec, connect_timeout_s)
        self._autopilot_peer: Any = None
        self.mav = mavlink2.MAVLink(_Writer(self), srcSystem=system_id, srcComponent=component_id)
        self.mav.robust_parsing = True
        self.bytes_sent = 0
        self.messages_received = 0
        self.bad_messages = 0

    def fds(self) -> list[int]:
        fds = getattr(self._transport, "fds", None)
        if fds is not None:
            return fds()
        fd = self._transport.fileno()
        return [fd] if fd >= 0 else []

    def read(self) -> list[Received]:
        """Everything available now, decoded (bad frames dropped and counted)."""
        out: list[Received] = []
        for data, addr in self._transport.read():
            receipt = self.clock()
            try:
                messages = self.mav.parse_buffer(data) or []
            except Exception:  # pymavlink raises its own MAVError on a broken frame
                self.bad_messages += 1
                continue
            for msg in messages:
                if msg.get_type() == "BAD_DATA":
                    self.bad_messages += 1
                    continue
                if (addr is not None and msg.get_srcSystem() == self.peer_system_id
                        and msg.get_srcComponent() == MAV_COMP_ID_AUTOPILOT1):
                    self._autopilot_peer = addr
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
        """Pack (MAVLink 2, our system/component, next sequence number) and write."""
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
