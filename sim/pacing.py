"""Lockstep pacing of the fake autopilot: simulated time waits for the companion's answer to a position.

Free-running, the fake advances simulated time at ``speedup`` x wall time whatever the companion does, so
a companion descheduled for 100 ms on a loaded machine answers a position 1 s of simulated time late at
10x, and the closed loop flown is not the one the bounds of a test describe. In lockstep the fake sends a
vehicle position (GLOBAL_POSITION_INT) and does not step the physics again until the companion has
answered it with a setpoint (:data:`ANSWER_TYPES`; one that carries a non-zero ``time_boot_ms`` must be
for that position or a later one), or until ``timeout_s`` of wall time has passed. Only a link whose peer
answered its previous position is waited for: before the companion engages, after a pilot takes the mode,
while its data is stale, or on a link that never answers (the target emitter's), the fake runs free, and
the first unanswered positions cost a few timeouts (:data:`MISSES_BEFORE_FREE`: a companion late once
on a busy machine is still waited for). Between two timeouts the fake sends a position, so the
companion hears from it at least every ``timeout_s``. The companion is timed by the vehicle's
``time_boot_ms``, so simulated time may stall safely; the timeout is kept well below the companion's
silent-link limit (1 s of host time by default) so that a stall is never taken for a lost link.

The class takes wall time as an argument and touches no socket; :meth:`FakeAutopilot.run
<sim.fake.server.FakeAutopilot.run>` drives it.
"""

from __future__ import annotations

from collections.abc import Hashable
from typing import Any

__all__ = ["ANSWER_TYPES", "Lockstep", "DEFAULT_TIMEOUT_S", "MISSES_BEFORE_FREE"]

# What a companion sends in answer to a position: the guidance setpoints of every profile.
ANSWER_TYPES = frozenset({"SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT",
                          "SET_ATTITUDE_TARGET", "COMMAND_INT"})

DEFAULT_TIMEOUT_S = 0.5  # wall time; half the companion's default silent-link limit
MISSES_BEFORE_FREE = 3  # consecutive timeouts after which a peer is taken to have stopped answering


class Lockstep:
    """Which links hold simulated time, and until when (wall time passed in).

    ``timeout_s``: the longest wall time one position is waited for. Statistics: :attr:`answered`
    (positions answered while waited for), :attr:`timeouts`, :attr:`waited_s` (wall time spent waiting).
    """

    def __init__(self, timeout_s: float = DEFAULT_TIMEOUT_S) -> None:
        if not timeout_s > 0:
            raise ValueError(f"lockstep timeout must be > 0 s, got {timeout_s!r}")
        self.timeout_s = float(timeout_s)
        self._answers: dict[Hashable, bool] = {}          # link -> its peer answers positions
        self._misses: dict[Hashable, int] = {}            # link -> consecutive timeouts
        self._waiting: dict[Hashable, tuple[int, float]] = {}  # link -> (time_boot_ms, wall time sent)
        self.answered = 0
        self.timeouts = 0
        self.waited_s = 0.0

    def position_sent(self, link: Hashable, time_boot_ms: int, wall_s: float) -> None:
        """A vehicle position went out on ``link``: wait for it if that peer answers positions."""
        if self._answers.get(link, False):
            self._waiting[link] = (time_boot_ms, wall_s)

    def received(self, link: Hashable, message: Any, wall_s: float) -> None:
        """A message arrived on ``link``; a setpoint answers the position waited for."""
        if message.get_type() not in ANSWER_TYPES:
            return
        self._answers[link] = True
        self._misses[link] = 0
        waiting = self._waiting.get(link)
        if waiting is None:
            return
        stamp = getattr(message, "time_boot_ms", None)
        if isinstance(stamp, int) and 0 < stamp < waiting[0]:
            return  # the answer to an older position, still in flight (0: a sender that does not stamp)
        del self._waiting[link]
        self.answered += 1
        self.waited_s += max(0.0, wall_s - waiting[1])

    def holding(self, wall_s: float) -> bool:
        """True while a position is waited for; a wait past the timeout ends (and that link runs free)."""
        if not self._waiting:
            return False
        for link, (_, since) in list(self._waiting.items()):
            if wall_s - since >= self.timeout_s:
                del self._waiting[link]
                self._misses[link] = self._misses.get(link, 0) + 1
                if self._misses[link] >= MISSES_BEFORE_FREE:
                    self._answers[link] = False
                self.timeouts += 1
                self.waited_s += self.timeout_s
        return bool(self._waiting)

    @property
    def locked(self) -> bool:
        """True while some link's peer answers positions: its answers, not the wall clock, pace time."""
        return any(self._answers.values())

    def release_s(self) -> float | None:
        """Wall time at which the current wait times out (None when nothing is waited for)."""
        if not self._waiting:
            return None
        return min(since for _, since in self._waiting.values()) + self.timeout_s

    def forget(self, link: Hashable) -> None:
        """The peer of ``link`` went away: nothing is waited for there."""
        self._waiting.pop(link, None)
        self._answers.pop(link, None)
        self._misses.pop(link, None)

    def stats(self) -> dict[str, float]:
        return {"answered": self.answered, "timeouts": self.timeouts, "waited_s": self.waited_s}
