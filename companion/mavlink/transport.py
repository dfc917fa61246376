"""MAVLink transports: bytes in, bytes out, one file descriptor each (a TCP server: its listener too).

Connection strings (the usual MAVLink tool forms):

=============================  ============================================================
``udpin:HOST:PORT``            listen for datagrams on HOST:PORT (PX4 SITL: 127.0.0.1:14540)
``udpout:HOST:PORT``           send datagrams to HOST:PORT from an ephemeral port, read the
                               replies there
``udp:HOST:PORT``              same as ``udpin`` (legacy form)
``tcp:HOST:PORT``              TCP client (ArduPilot SITL: 127.0.0.1:5762)
``tcpin:HOST:PORT``            TCP server; a new client replaces the old one
``serial:DEVICE[:BAUD]``       serial port; also ``DEVICE[:BAUD]`` / ``DEVICE,BAUD`` for
                               a path starting with ``/dev/`` (default 115200 baud)
=============================  ============================================================

A transport knows nothing of MAVLink messages: :meth:`Transport.read` returns what arrived as
``(bytes, sender)`` pairs (``sender`` is the UDP source address, ``None`` on a stream), and
:meth:`Transport.write` takes whole frames. Nothing here blocks after the transport is open.

Peer policy of a listening UDP transport, chosen explicitly by whoever opens one
(:class:`PeerPolicy`):

* ``PINNED``: a datagram goes only to the address passed with each write, never to whoever sent
  last. The companion pins the autopilot's address by its first HEARTBEAT
  (:mod:`companion.mavlink.link`), so a stranger's datagram cannot redirect its setpoints.
* ``LAST_SENDER``: a datagram goes to whoever sent the last one, as SITL and MAVProxy answer
  (the fake autopilot; the target emitter on ``udpin``).

Streams (TCP) keep a bounded backlog of whole frames for a slow peer: a frame that does not fit
is dropped, as a full radio or serial buffer drops it, and a partly sent one is finished first,
so the peer never sees a cut frame. A TCP client connects without blocking and tries again at
most once per ``retry_s`` when the peer goes away (an autopilot restart).

Shared by the companion and the fake autopilot, a transport carries bytes and nothing else: it
packs, parses, signs, checks and scales nothing, so an error in a frame or in the meaning of a field
cannot be made on both sides by it and cancel out in an end-to-end test. What it could get wrong
(a lost, cut or misrouted frame) shows on either side as a missing or unparsable frame.

How the fake autopilot's server loop uses a transport: each endpoint of ``--listen`` is
``open_transport(parse_connection(url), peer_policy=PeerPolicy.LAST_SENDER,
max_backlog_bytes=1 << 20, on_connect=...)``, at most one peer each (``udpin`` answers the last
sender; ``udpout`` sends to the fixed address from its own ephemeral port, as PX4 SITL talks to
the offboard API port 14540; ``tcpin`` replaces an old client by a new one, so a restarted client
gets the port back at once). ``on_connect`` (a client accepted, or the first datagram heard) is
where the shell starts its telemetry streams and resets its parser; its selector watches
:meth:`Transport.fileobjs` (they change when a client comes or goes), it parses what
:meth:`Transport.read` returns, writes each packed frame with :meth:`Transport.write` (which says
whether the frame was taken, which is what its telemetry log records), calls
:meth:`Transport.flush` once per loop turn and uses :attr:`Transport.connected` to know whether a
peer is there.

Length: some 550 lines, as the one home of every way bytes reach a MAVLink peer here (connection
strings, the four transports and their options), so that each option the companion, the fake
autopilot and the target emitter need is defined once.
"""

from __future__ import annotations

import enum
import errno
import os
import select
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

__all__ = [
    "LinkError", "ConnectionSpec", "parse_connection", "PeerPolicy", "Transport", "UdpTransport",
    "TcpClientTransport", "TcpServerTransport", "SerialTransport", "open_transport", "DEFAULT_BACKLOG_BYTES",
]

_KINDS = ("udpin", "udpout", "tcp", "tcpin", "serial")
_DEFAULT_BAUD = 115200
DEFAULT_BACKLOG_BYTES = 1 << 16  # bytes queued for a slow TCP peer; beyond that whole frames are dropped
_RECV_BYTES = 65536
_INITIAL_RETRY_S = 0.1  # while a TCP client waits for its first connection (the peer is starting)

Address = tuple[str, int]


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


class PeerPolicy(enum.Enum):
    """Whom a listening UDP transport answers (see the module docstring)."""

    PINNED = "pinned"
    LAST_SENDER = "last sender"


class Transport:
    """Bytes in, bytes out; usable as a context manager (closed on exit)."""

    def fileobjs(self) -> list[Any]:
        """What to wait on for reading (sockets or descriptors); changes as TCP peers come and go."""
        raise NotImplementedError

    def fds(self) -> list[int]:
        fds = (f if isinstance(f, int) else f.fileno() for f in self.fileobjs())
        return [fd for fd in fds if fd >= 0]  # a closed socket's is -1

    @property
    def connected(self) -> bool:
        """A peer to write to is known (TCP: connected; listening UDP: someone was heard)."""
        return True

    def read(self) -> list[tuple[bytes, Address | None]]:
        """Everything available now, as ``(bytes, sender)``; never blocks."""
        raise NotImplementedError

    def write(self, data: bytes, peer: Address | None = None) -> bool:
        """Send (or queue) one or more whole frames; False if they were dropped."""
        raise NotImplementedError

    def flush(self) -> None:
        """Send what a stream's peer will take now (nothing to do on datagrams)."""

    def close(self) -> None:
        raise NotImplementedError

    def __enter__(self) -> Transport:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


class UdpTransport(Transport):
    """``udpin`` (listen on HOST:PORT) or ``udpout`` (send to HOST:PORT from an ephemeral port)."""

    def __init__(self, spec: ConnectionSpec, *, peer_policy: PeerPolicy, reuse_address: bool = False,
                 on_connect: Callable[[], None] | None = None) -> None:
        self.peer_policy = peer_policy
        self.on_connect = on_connect
        self.last_sender: Address | None = None
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.listening = spec.kind == "udpin"
        try:
            if self.listening:
                if reuse_address:
                    self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                self.destination: Address | None = None
                self._bind(spec, (spec.host, spec.port), "cannot listen")
            else:
                try:
                    self.destination = (socket.gethostbyname(spec.host), spec.port)
                except OSError as exc:  # socket.gaierror: the name does not resolve
                    raise LinkError(
                        f"{spec}: cannot resolve host {spec.host!r}: {exc.strerror or exc}") from None
                # Bound now, so that replies can be read before the first datagram goes out; to loopback
                # when the peer is on this host, so that the reply port is not open to the network.
                local = "127.0.0.1" if self.destination[0].startswith("127.") else "0.0.0.0"
                self._bind(spec, (local, 0), "cannot bind a local port")
        except LinkError:
            self.sock.close()
            raise
        self.sock.setblocking(False)

    def _bind(self, spec: ConnectionSpec, address: Address, what: str) -> None:
        try:
            self.sock.bind(address)
        except OSError as exc:
            raise LinkError(f"{spec}: {what}: {exc.strerror or exc}") from None

    @property
    def local_address(self) -> Address:
        return self.sock.getsockname()

    @property
    def connected(self) -> bool:
        return self.destination is not None or self.last_sender is not None

    def fileobjs(self) -> list[Any]:
        return [self.sock]

    def read(self) -> list[tuple[bytes, Address | None]]:
        out = []
        while True:
            try:
                data, addr = self.sock.recvfrom(_RECV_BYTES)
            except (BlockingIOError, InterruptedError):
                break
            except ConnectionRefusedError:
                # udpout to a port nobody listens on yet: ICMP unreachable, keep trying.
                break
            first = self.last_sender is None
            self.last_sender = addr
            if first and self.listening and self.on_connect is not None:
                self.on_connect()
            out.append((data, addr))
        return out

    def write(self, data: bytes, peer: Address | None = None) -> bool:
        if self.destination is not None:
            dest = self.destination
        elif self.peer_policy is PeerPolicy.PINNED:
            dest = peer  # never whoever sent the last datagram
        else:
            dest = self.last_sender
        if dest is None:
            return False  # a listening transport that has heard nobody cannot send yet
        try:
            self.sock.sendto(data, dest)
        except OSError:
            return False  # UDP is lossy by contract (full buffer, nobody listening): the next period resends
        return True

    def close(self) -> None:
        self.sock.close()


class _Stream(Transport):
    """The bounded backlog of whole frames of a TCP connection (see the module docstring)."""

    def __init__(self, max_backlog_bytes: int, on_connect: Callable[[], None] | None) -> None:
        self.max_backlog_bytes = max_backlog_bytes
        self.on_connect = on_connect
        self.sock: socket.socket | None = None
        self._out = bytearray()

    @property
    def connected(self) -> bool:
        return self.sock is not None

    @property
    def backlog_bytes(self) -> int:
        return len(self._out)

    def _attach(self, sock: socket.socket) -> None:
        self._drop()
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.sock = sock
        if self.on_connect is not None:
            self.on_connect()

    def _drop(self) -> None:
        if self.sock is not None:
            self.sock.close()
        self.sock = None
        self._out.clear()

    def _receive(self) -> list[tuple[bytes, Address | None]]:
        out: list[tuple[bytes, Address | None]] = []
        while self.sock is not None:
            try:
                data = self.sock.recv(_RECV_BYTES)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                data = b""
            if not data:
                self._drop()
                break
            out.append((data, None))
        return out

    def write(self, data: bytes, peer: Address | None = None) -> bool:
        if self.sock is None or len(self._out) > self.max_backlog_bytes:
            return False
        self._out += data
        self._send()
        return True

    def _send(self) -> None:
        if self.sock is None or not self._out:
            return
        try:
            sent = self.sock.send(self._out)
            del self._out[:sent]
        except (BlockingIOError, InterruptedError):
            pass
        except OSError:
            self._drop()  # the peer went away

    def flush(self) -> None:
        self._send()


class TcpClientTransport(_Stream):
    """TCP client: connects without blocking, and again at most once per ``retry_s`` when the peer goes.

    ``connect_timeout_s`` > 0 waits (blocking, at start only) that long for the first connection and
    raises :class:`LinkError` if none was made; 0 returns at once and connects in the background of
    :meth:`read`, :meth:`write` and :meth:`flush`. ``clock`` is the monotonic clock the retries are
    timed on.
    """

    def __init__(self, spec: ConnectionSpec, *, connect_timeout_s: float = 10.0, retry_s: float = 1.0,
                 max_backlog_bytes: int = DEFAULT_BACKLOG_BYTES, clock: Callable[[], float] = time.monotonic,
                 on_connect: Callable[[], None] | None = None) -> None:
        super().__init__(max_backlog_bytes, on_connect)
        self.spec = spec
        self.retry_s = retry_s
        self.clock = clock
        self.attempts = 0
        try:  # resolved once: a name that does not resolve now will not on a retry either
            info = socket.getaddrinfo(spec.host, spec.port, socket.AF_INET, socket.SOCK_STREAM)
        except (socket.gaierror, OverflowError) as exc:
            raise LinkError(f"{spec}: cannot resolve host {spec.host!r}: {exc}") from None
        self.address: Address = info[0][4]
        self._pending: socket.socket | None = None
        self._pending_until = 0.0
        self._next_try = float("-inf")
        self._last_error: str = "no answer"
        if connect_timeout_s > 0:
            self._wait_for_connection(connect_timeout_s)

    def _wait_for_connection(self, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while True:
            self.service(_INITIAL_RETRY_S)
            if self.sock is not None:
                return
            if time.monotonic() >= deadline:
                self._abandon()
                raise LinkError(f"{self.spec}: cannot connect within {timeout_s:g} s: {self._last_error}")
            if self._pending is not None:
                wait_s = min(_INITIAL_RETRY_S, max(0.0, deadline - time.monotonic()))
                select.select([], [self._pending], [], wait_s)
            else:
                time.sleep(_INITIAL_RETRY_S)

    def _abandon(self) -> None:
        if self._pending is not None:
            self._pending.close()
            self._pending = None

    def service(self, retry_s: float | None = None) -> None:
        """Start a connection attempt if one is due, or finish one in progress; never blocks."""
        if self.sock is not None:
            return
        now = self.clock()
        if self._pending is not None:
            _, writable, _ = select.select([], [self._pending], [], 0)
            if writable:
                error = self._pending.getsockopt(socket.SOL_SOCKET, socket.SO_ERROR)
                sock, self._pending = self._pending, None
                if error == 0:
                    self._attach(sock)
                    return
                sock.close()
                self._last_error = os.strerror(error)
            elif now >= self._pending_until:
                self._abandon()
                self._last_error = "timed out"
            return
        if now < self._next_try:
            return
        self._next_try = now + (self.retry_s if retry_s is None else retry_s)
        self.attempts += 1
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        sock.setblocking(False)
        error = sock.connect_ex(self.address)
        if error == 0:
            self._attach(sock)
        elif error in (errno.EINPROGRESS, errno.EWOULDBLOCK, errno.EALREADY, errno.EINTR):
            self._pending, self._pending_until = sock, now + self.retry_s
        else:
            sock.close()
            self._last_error = os.strerror(error)

    def fileobjs(self) -> list[Any]:
        return [self.sock] if self.sock is not None else []

    def read(self) -> list[tuple[bytes, Address | None]]:
        self.service()
        return self._receive()

    def write(self, data: bytes, peer: Address | None = None) -> bool:
        self.service()
        return super().write(data, peer)

    def flush(self) -> None:
        self.service()
        self._send()

    def close(self) -> None:
        self._abandon()
        self._drop()


class TcpServerTransport(_Stream):
    """TCP server with at most one client: a new connection replaces the old one."""

    def __init__(self, spec: ConnectionSpec, *, max_backlog_bytes: int = DEFAULT_BACKLOG_BYTES,
                 on_connect: Callable[[], None] | None = None) -> None:
        super().__init__(max_backlog_bytes, on_connect)
        self.server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self.server.bind((spec.host, spec.port))
        except OSError as exc:
            self.server.close()
            raise LinkError(f"{spec}: cannot listen: {exc.strerror or exc}") from None
        self.server.listen(1)
        self.server.setblocking(False)

    @property
    def local_address(self) -> Address:
        return self.server.getsockname()

    def fileobjs(self) -> list[Any]:
        return [self.server] + ([self.sock] if self.sock is not None else [])

    def read(self) -> list[tuple[bytes, Address | None]]:
        try:
            client, _ = self.server.accept()
        except (BlockingIOError, InterruptedError):
            pass
        except OSError:
            pass  # the client gave up before it was accepted
        else:
            self._attach(client)  # a restarted client gets the port back at once
        return self._receive()

    def close(self) -> None:
        self._drop()
        self.server.close()


class SerialTransport(Transport):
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

    def fileobjs(self) -> list[Any]:
        return [self.fd] if self.fd >= 0 else []

    def read(self) -> list[tuple[bytes, Address | None]]:
        out: list[tuple[bytes, Address | None]] = []
        while self.fd >= 0:
            try:
                data = os.read(self.fd, 4096)
            except (BlockingIOError, InterruptedError):
                break
            if not data:
                break
            out.append((data, None))
        return out

    def write(self, data: bytes, peer: Address | None = None) -> bool:
        try:
            return os.write(self.fd, data) == len(data)
        except OSError:
            return False

    def close(self) -> None:
        if self.fd >= 0:
            os.close(self.fd)
            self.fd = -1


def open_transport(spec: ConnectionSpec, *, peer_policy: PeerPolicy, connect_timeout_s: float = 10.0,
                   retry_s: float = 1.0, max_backlog_bytes: int = DEFAULT_BACKLOG_BYTES,
                   reuse_address: bool = False, clock: Callable[[], float] = time.monotonic,
                   on_connect: Callable[[], None] | None = None) -> Transport:
    """The transport of ``spec``; ``peer_policy`` (required) says whom a listening UDP transport answers.

    ``connect_timeout_s``, ``retry_s`` and ``clock``: a TCP client's (see :class:`TcpClientTransport`);
    ``max_backlog_bytes``: TCP; ``reuse_address``: a listening UDP socket's SO_REUSEADDR;
    ``on_connect``: called when a TCP connection is made or accepted, or a listening UDP transport
    hears its first datagram.
    """
    if spec.kind in ("udpin", "udpout"):
        return UdpTransport(spec, peer_policy=peer_policy, reuse_address=reuse_address, on_connect=on_connect)
    if spec.kind == "tcp":
        return TcpClientTransport(spec, connect_timeout_s=connect_timeout_s, retry_s=retry_s,
                                  max_backlog_bytes=max_backlog_bytes, clock=clock, on_connect=on_connect)
    if spec.kind == "tcpin":
        return TcpServerTransport(spec, max_backlog_bytes=max_backlog_bytes, on_connect=on_connect)
    return SerialTransport(spec)
