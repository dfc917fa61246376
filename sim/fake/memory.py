"""The fake autopilot in process: its core with in-memory links, simulated time stepped by the caller.

What crosses a :class:`MemoryLink` is MAVLink 2 bytes, as on a socket: the core's messages are packed by
the vehicle's and the target's encoders (sequence numbers, system ids) and what a peer writes is parsed
by the shell's parser, so a test drives the same code as a companion on a socket, without the sockets,
the wall clock or a thread. The shell (:mod:`sim.fake.server`) keeps the sockets.
"""

from __future__ import annotations

from companion.mavlink.trust import SignedParser
from sim.fake.core import AutopilotCore, deliver
from sim.fake.firmware import profile_for
from sim.fake.wire import TARGET_COMPID, TARGET_SYSID, VEHICLE_COMPID, VEHICLE_SYSID, mavlink
from sim.scenario import Scenario

__all__ = ["MemoryLink", "InProcessFake"]


class MemoryLink:
    """One link of an :class:`InProcessFake`: the bytes the fake sent and its peer has not read yet."""

    def __init__(self, index: int) -> None:
        self.index = index
        self._out = bytearray()
        self.vehicle = mavlink.MAVLink(self, srcSystem=VEHICLE_SYSID, srcComponent=VEHICLE_COMPID)
        self.target = mavlink.MAVLink(self, srcSystem=TARGET_SYSID, srcComponent=TARGET_COMPID)
        self.rx = SignedParser(None)
        self.rx.robust_parsing = True

    def write(self, buf: bytes) -> None:  # file-like, for the pymavlink encoders
        self._out += buf

    write_raw = write

    def take(self) -> bytes:
        """What the fake sent since the last call."""
        out = bytes(self._out)
        self._out.clear()
        return out


class InProcessFake:
    """An :class:`AutopilotCore` for ``profile`` flying ``scenario`` with ``n_links`` in-memory links.

    The clock starts when the first link is connected (as the shell's does with its first client).
    ``core_options``: the keyword arguments of :class:`AutopilotCore` (``duration_s``, ``target``, ...).
    """

    def __init__(self, profile: str, scenario: Scenario, n_links: int = 1, **core_options) -> None:
        self.core = AutopilotCore(profile_for(profile, scenario), scenario, n_links, **core_options)
        self.links = [MemoryLink(i) for i in range(n_links)]

    def connect(self, link: int = 0) -> MemoryLink:
        """A peer appears on ``link``."""
        self._deliver(self.core.connect(link))
        if not self.core.started:
            self._deliver(self.core.start_clock())
        return self.links[link]

    def receive(self, link: int, data: bytes) -> None:
        """Bytes a peer wrote on ``link``: each message in them is handled at once."""
        rx = self.links[link].rx
        for msg in rx.parse_buffer(data) or []:
            if msg.get_type() != "BAD_DATA":
                self._deliver(self.core.handle(link, msg))

    def step(self) -> bool:
        """One step of simulated time; False (and no step) once the duration is simulated."""
        if self.core.finished:
            return False
        self._deliver(self.core.step())
        return True

    def _deliver(self, items) -> None:
        deliver(items, self.links)
