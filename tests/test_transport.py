"""The MAVLink transports over real loopback sockets: peer policies, TCP clients and servers, backlogs."""

from __future__ import annotations

import select
import socket

import pytest

from companion.mavlink.transport import (
    LinkError,
    PeerPolicy,
    TcpClientTransport,
    TcpServerTransport,
    UdpTransport,
    open_transport,
    parse_connection,
)
from sim.loopback import free_port


def _udp_peer() -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(2.0)
    return sock


def _read_until(transport, count: int = 1, timeout_s: float = 2.0) -> list:
    got: list = []
    while len(got) < count and select.select(transport.fileobjs(), [], [], timeout_s)[0]:
        got += transport.read()
    return got


def _udpin(policy: PeerPolicy, **kwargs) -> UdpTransport:
    return open_transport(parse_connection(f"udpin:127.0.0.1:{free_port(socket.SOCK_DGRAM)}"),
                          peer_policy=policy, **kwargs)


def test_a_transport_needs_an_explicit_peer_policy():
    with pytest.raises(TypeError):
        open_transport(parse_connection("udpin:127.0.0.1:14550"))  # type: ignore[call-arg]


def test_udpin_last_sender_answers_whoever_sent_last_and_reports_the_first_peer():
    connects = []
    with _udpin(PeerPolicy.LAST_SENDER, on_connect=lambda: connects.append(1)) as t, \
            _udp_peer() as a, _udp_peer() as b:
        assert not t.connected and t.write(b"nobody yet") is False
        a.sendto(b"from a", t.local_address)
        assert _read_until(t) == [(b"from a", a.getsockname())]
        assert t.connected and connects == [1]
        assert t.write(b"to a") and a.recv(100) == b"to a"
        b.sendto(b"from b", t.local_address)
        _read_until(t)
        assert t.write(b"to b") and b.recv(100) == b"to b"
        assert connects == [1]  # one peer at a time: a new sender is not a new connection
        b.settimeout(0.05)
        a.settimeout(0.05)
        with pytest.raises(TimeoutError):
            a.recv(100)


def test_udpin_pinned_answers_only_the_address_it_is_given():
    with _udpin(PeerPolicy.PINNED) as t, _udp_peer() as pinned, _udp_peer() as stranger:
        pinned.sendto(b"heartbeat", t.local_address)
        stranger.sendto(b"impostor", t.local_address)
        assert len(_read_until(t, 2)) == 2
        assert t.write(b"no peer given") is False  # never the last sender
        assert t.write(b"setpoint", pinned.getsockname())
        assert pinned.recv(100) == b"setpoint"
        stranger.settimeout(0.05)
        with pytest.raises(TimeoutError):
            stranger.recv(100)


def test_udpout_sends_to_its_fixed_address_from_an_ephemeral_port_bound_at_once():
    with _udp_peer() as peer, open_transport(parse_connection(f"udpout:127.0.0.1:{peer.getsockname()[1]}"),
                                             peer_policy=PeerPolicy.LAST_SENDER) as t:
        own_host, own_port = t.local_address
        assert own_port != 0 and t.connected
        assert own_host == "127.0.0.1"  # a peer on this host: the reply port is not open to the network
        stranger = _udp_peer()
        stranger.sendto(b"early reply", ("127.0.0.1", own_port))  # readable before anything was sent
        assert _read_until(t) == [(b"early reply", stranger.getsockname())]
        assert t.write(b"telemetry")
        data, source = peer.recvfrom(100)
        assert data == b"telemetry" and source[1] == own_port  # to the fixed address, not the last sender
        stranger.close()


def test_udpout_to_a_port_nobody_listens_on_keeps_trying_quietly():
    port = free_port(socket.SOCK_DGRAM)
    spec = parse_connection(f"udpout:127.0.0.1:{port}")
    with open_transport(spec, peer_policy=PeerPolicy.LAST_SENDER) as t:
        for _ in range(3):  # each datagram draws an ICMP port unreachable: neither read nor write raises
            t.write(b"telemetry")
            select.select(t.fileobjs(), [], [], 0.2)
            assert t.read() == []
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as late:  # the peer comes up
            late.bind(("127.0.0.1", port))
            late.settimeout(2.0)
            assert t.write(b"now") and late.recv(100) == b"now"


def test_udpout_to_a_name_that_does_not_resolve_is_a_link_error():
    with pytest.raises(LinkError, match="cannot resolve"):
        open_transport(parse_connection("udpout:no-such-host.invalid:14550"), peer_policy=PeerPolicy.PINNED)


def test_tcpin_replaces_an_old_client_with_a_new_one():
    connects = []
    with TcpServerTransport(parse_connection(f"tcpin:127.0.0.1:{free_port()}"),
                            on_connect=lambda: connects.append(1)) as t:
        old = socket.create_connection(t.local_address, timeout=2.0)
        old.sendall(b"old")
        assert _read_until(t) == [(b"old", None)] and connects == [1] and len(t.fileobjs()) == 2
        new = socket.create_connection(t.local_address, timeout=2.0)
        select.select([t.server], [], [], 2.0)
        t.read()
        assert connects == [1, 1] and t.connected
        assert old.recv(100) == b""  # the old client was closed
        assert t.write(b"to the new one") and new.recv(100) == b"to the new one"
        new.close()
        select.select(t.fileobjs(), [], [], 2.0)
        t.read()
        assert not t.connected and t.write(b"nobody") is False and len(t.fileobjs()) == 1
        old.close()


def test_tcp_backlog_holds_whole_frames_only():
    """A client that does not read: frames beyond the backlog are dropped whole, none is cut."""
    frame_bytes = 100
    with TcpServerTransport(parse_connection(f"tcpin:127.0.0.1:{free_port()}"), max_backlog_bytes=5000) as t:
        client = socket.create_connection(t.local_address, timeout=2.0)
        client.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        select.select([t.server], [], [], 2.0)
        t.read()
        t.sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4096)  # a slow link: little in flight
        taken = []
        for k in range(20_000):
            frame = k.to_bytes(4, "big") * (frame_bytes // 4)
            if t.write(frame):
                taken.append(k)
            assert t.backlog_bytes <= 5000 + frame_bytes
        assert len(taken) < 20_000  # the peer did not keep up: some frames were dropped
        received = bytearray()
        client.settimeout(0.2)
        while True:
            t.flush()
            try:
                data = client.recv(65536)
            except TimeoutError:
                if t.backlog_bytes == 0:
                    break
                continue
            received += data
        client.close()
    assert len(received) % frame_bytes == 0
    frames = [bytes(received[i:i + frame_bytes]) for i in range(0, len(received), frame_bytes)]
    numbers = [int.from_bytes(f[:4], "big") for f in frames]
    assert all(f == f[:4] * (frame_bytes // 4) for f in frames)  # every frame whole
    assert numbers == taken  # exactly the frames taken, in order


class _Clock:
    def __init__(self) -> None:
        self.s = 0.0

    def __call__(self) -> float:
        return self.s


def test_tcp_client_tries_at_most_once_per_retry_period_and_never_blocks():
    port = free_port()
    clock = _Clock()
    connects = []
    with TcpClientTransport(parse_connection(f"tcp:127.0.0.1:{port}"), connect_timeout_s=0.0, retry_s=1.0,
                            clock=clock, on_connect=lambda: connects.append(1)) as t:
        for _ in range(50):
            t.read()
            clock.s += 0.05  # 2.5 s: attempts at 0, 1 and 2 s
        assert t.attempts == 3 and not t.connected and t.write(b"x") is False
        with socket.create_server(("127.0.0.1", port)) as server:
            server.settimeout(2.0)
            clock.s = 3.5
            t.flush()
            peer, _ = server.accept()
            t.flush()
            assert t.connected and connects == [1] and t.attempts == 4
            assert t.write(b"frame") and peer.recv(100) == b"frame"
            peer.close()
            select.select(t.fileobjs(), [], [], 2.0)
            t.read()
            assert not t.connected  # the peer went away
            t.read()
            assert t.attempts == 4  # the next attempt waits for the retry period
            clock.s = 4.5
            t.read()
            assert t.attempts == 5


def test_tcp_client_whose_peer_resets_the_connection_drops_it_and_tries_again():
    """A reset (the peer closed with data unread, or aborted) is a recv error, not an empty read: the link
    goes down without raising, and is tried again after the retry period."""
    import struct

    port = free_port()
    clock = _Clock()
    with socket.create_server(("127.0.0.1", port)) as server, \
            TcpClientTransport(parse_connection(f"tcp:127.0.0.1:{port}"), connect_timeout_s=0.0, retry_s=1.0,
                               clock=clock) as t:
        server.settimeout(2.0)
        t.flush()
        peer, _ = server.accept()
        t.flush()
        assert t.connected and t.attempts == 1
        peer.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
        peer.close()  # linger 0: an RST, so the client's recv raises ECONNRESET
        select.select(t.fileobjs(), [], [], 2.0)
        assert t.read() == [] and not t.connected
        clock.s = 1.5
        t.read()
        assert t.attempts == 2


def test_tcp_client_with_a_connect_timeout_says_when_nobody_listens():
    with pytest.raises(LinkError, match="cannot connect within 0.3 s"):
        TcpClientTransport(parse_connection(f"tcp:127.0.0.1:{free_port()}"), connect_timeout_s=0.3)


def test_transports_close_their_sockets_on_exit():
    with _udpin(PeerPolicy.PINNED) as udp:
        pass
    with TcpServerTransport(parse_connection(f"tcpin:127.0.0.1:{free_port()}")) as tcp:
        pass
    assert udp.sock.fileno() == -1 and tcp.server.fileno() == -1
