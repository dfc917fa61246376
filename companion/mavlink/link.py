"""MAVLink 2 links chosen by connection string, and the message pump the companion reads from.

The bytes travel over a :mod:`companion.mavlink.transport` (connection strings are listed
there); this module adds MAVLink framing, signing and the trust rules below. Every link
encodes and decodes MAVLink 2 with the ``ardupilotmega`` dialect and identifies itself as
``(system_id, component_id)`` (component 191, MAV_COMP_ID_ONBOARD_COMPUTER, by default).
The companion loop never touches a socket: it reads :class:`~companion.mavlink.messages.Received`
items from a :class:`MessageSource` (``poll(timeout_s) -> list[Received]``) and writes through
:meth:`MavLink.send`. A recorded log can later be another ``MessageSource`` with the receipt times
it recorded.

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

import select
import time
from collections.abc import Callable, Iterable
from typing import Any, Protocol

from companion.mavlink.messages import (
    MAV_COMP_ID_AUTOPILOT1,
    MAV_COMP_ID_ONBOARD_COMPUTER,
    Received,
    heartbeat_message,
    mavlink2,
)
from companion.mavlink.transport import PeerPolicy, Transport, open_transport, parse_connection
from companion.mavlink.trust import SignedParser, enable_signing, signing_timestamp

__all__ = ["MessageSource", "MavLink", "LinkSet", "IterableSource", "HeartbeatPacer"]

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
    transport : Transport, optional
        The bytes' way in and out, if not the one ``url`` opens (an in-memory one in the fuzz tests);
        ``url`` still says which kind it stands for.

    A link is a context manager: closed on exit.
    """

    COUNTERS = ("bad", "junk", "unsigned", "badsig", "impostor", "other")

    def __init__(self, url: str, *, name: str = "vehicle", system_id: int = 1,
                 component_id: int = MAV_COMP_ID_ONBOARD_COMPUTER, peer_system_id: int = 1,
                 peer_component_id: int = MAV_COMP_ID_AUTOPILOT1, signing_key: bytes | None = None,
                 signing_link_id: int = 0, connect_timeout_s: float = 10.0,
                 clock: Callable[[], float] = time.monotonic,
                 on_event: Callable[[str], None] | None = None, pin_by_heartbeat: bool = True,
                 only_systems: frozenset[int] | None = None,
                 drop_systems: frozenset[int] = frozenset(), transport: Transport | None = None) -> None:
        self.spec = parse_connection(url)
        self.name = name
        self.peer_system_id = peer_system_id
        self.peer_ids = (peer_system_id, peer_component_id)
        self.pin_by_heartbeat = pin_by_heartbeat
        self.only_systems = only_systems
        self.drop_systems = drop_systems
        self.clock = clock
        self.on_event = on_event
        # The companion answers only the autopilot's pinned address, never the last sender (trust).
        self._transport = transport if transport is not None else open_transport(
            self.spec, peer_policy=PeerPolicy.PINNED, connect_timeout_s=connect_timeout_s, reuse_address=True)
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
        return self._transport.fds()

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
        self._transport.flush()  # what a slow TCP peer did not take with the last send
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

    def __enter__(self) -> MavLink:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


class LinkSet:
    """The vehicle link plus an optional separate target link, polled together.

    Setpoints and commands go only to the vehicle link (:meth:`send`). A context manager: both
    links are closed on exit.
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

    def __enter__(self) -> LinkSet:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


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
