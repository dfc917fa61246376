"""Who flies the vehicle, and whether its data is fresh: the engagement and staleness policy.


Engagement (:class:`Engagement`). With ``engage = true`` the companion asks for
the guided mode (ArduPilot GUIDED, PX4 OFFBOARD) itself once vehicle and target
data are fresh; for PX4 it first streams a velocity-hold setpoint for
``stream_before_engage_s`` of vehicle time, because PX4 refuses OFFBOARD
without a setpoint stream. Success is confirmed only by HEARTBEAT.custom_mode,
never by the COMMAND_ACK: ArduCopter ACKs a GUIDED request while it is still
initialising and then drops back to STABILIZE. A mode lost within
``confirm_s`` of vehicle time after our own request is that trap and the mode
is requested again; a mode lost later is the pilot taking over. Without
``engage`` the companion waits for the pilot to select the mode. It commands
only while the last HEARTBEAT shows the guided mode: the first HEARTBEAT in
another mode stops the setpoints at once (before the next position update),
with a log line and STATUSTEXT, and after the pilot took over it resumes only
when the mode is selected again. Every (re)engagement resets the law's
integrators (S, w, eta) and the commanded course, because their history
belongs to an interval in which the law was not flying the vehicle. The
companion never arms unless ``arm`` is set (``enclose run --arm``).

Stale data (:class:`StaleMonitor`). If the vehicle's position or the target's
fix is older than ``limit_s`` of vehicle time, guidance setpoints stop; the
``action`` is either ``autopilot_timeout`` (do nothing more: ArduCopter's
GUID_TIMEOUT or PX4's COM_OF_LOSS_T failsafe holds the vehicle) or
``safe_command`` (request LOITER / HOLD once). The event is logged and sent
as STATUSTEXT; when fresh data returns the loop resumes with reset
integrators (re-requesting the mode if the companion itself, or the

Both classes take the vehicle time as an argument, touch no socket and return their decisions as values
(:class:`Decision`, message lists); :class:`~companion.loop.Companion` carries them out.
:class:`EngagementPolicy` is what the companion needs of an engagement policy: :class:`Engagement` is the
live one, :class:`companion.replay.AlwaysEngaged` the one of logs flown without the companion.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

__all__ = ["Decision", "NOTHING", "EngagementPolicy", "Engagement", "StaleMonitor"]


@dataclass(frozen=True, slots=True)
class Decision:
    """What :class:`Engagement` wants done at one instant (immutable: most instants share :data:`NOTHING`)."""

    request_mode: bool = False
    prestream: bool = False
    messages: tuple[str, ...] = ()
    reset_law: bool = False


NOTHING = Decision()
_PRESTREAM = Decision(prestream=True)

class EngagementPolicy(Protocol):
    """What :class:`~companion.loop.Companion` asks of an engagement policy (vehicle times in s).

    ``state`` names the policy's state for the status line; the companion commands only while
    ``commanding``; every other member returns what to do as a :class:`Decision` (or nothing).
    """

    state: str

    @property
    def commanding(self) -> bool: ...

    def on_mode(self, in_guided: bool, t_s: float, *, stale: bool = False, mode_name: str = "") -> Decision:
        ...

    def on_ack(self, accepted: bool, t_s: float) -> Decision: ...

    def relinquish(self, t_s: float) -> Decision: ...

    def on_time_reset(self, t_s: float) -> None: ...

    def on_fresh_again(self) -> None: ...

    def decide(self, t_s: float, data_fresh: bool) -> Decision: ...


class Engagement:
    """Who flies the vehicle: the state machine of mode selection (see the module docstring).

    States: ``waiting`` (not in the guided mode, nothing asked), ``prestream``
    (PX4: streaming setpoints before asking), ``requested`` (asked, waiting for
    HEARTBEAT to show the mode), ``engaged`` (the mode is on; the companion
    commands), ``pilot`` (the pilot left the mode after a confirmed
    engagement; passive until the mode is selected again), ``gave_up`` (too
    many refused requests).
    """

    def __init__(self, guided_label: str, *, engage: bool, confirm_s: float = 10.0, retry_s: float = 1.0,
                 max_attempts: int = 20, stream_before_s: float = 0.0) -> None:
        self.label = guided_label
        self.engage = engage
        self.confirm_s = confirm_s
        self.retry_s = retry_s
        self.max_attempts = max_attempts
        self.stream_before_s = stream_before_s
        self.state = "waiting"
        self.in_guided = False
        self.mode_known = False
        self.attempts = 0
        self._t_request: float | None = None
        self._t_engaged: float | None = None
        self._t_stream: float | None = None
        self._self_requested = False
        self._lost_while_stale = False
        self._resume = False

    @property
    def commanding(self) -> bool:
        """True while the companion may send guidance setpoints (the guided mode is on)."""
        return self.state == "engaged" and self.in_guided

    def on_mode(self, in_guided: bool, t_s: float, *, stale: bool = False, mode_name: str = "") -> Decision:
        """A HEARTBEAT showed the vehicle in (or out of) the guided mode at vehicle time ``t_s``."""
        was, self.in_guided, self.mode_known = self.in_guided, in_guided, True
        if in_guided and not was:
            if self.state in ("requested", "prestream", "waiting", "pilot", "gave_up"):
                # A mode that comes on within confirm_s of our last request is ours, whatever state a lost
                # or late HEARTBEAT left us in (ArduCopter's start-up drop, seen out of order).
                since = t_s - self._t_request if self._t_request is not None else math.inf
                ours = self.state == "requested" or (self.engage and 0.0 <= since < self.confirm_s)
                by = "on our request" if ours else "by the pilot"
                self._self_requested = ours
                self.state = "engaged"
                self._t_engaged = t_s
                self.attempts = 0
                return Decision(reset_law=True, messages=(f"{self.label} on ({by}): guidance engaged",))
        elif was and not in_guided:
            if self.state == "engaged":
                other = mode_name or "another mode"
                early = (self._self_requested and self._t_engaged is not None
                         and t_s - self._t_engaged < self.confirm_s)
                if stale or self._lost_while_stale:
                    self.state = "waiting"
                    self._lost_while_stale = True
                    return Decision(messages=(f"left {self.label} for {other} while data is stale: "
                                              "guidance stopped",))
                if early and self.engage:
                    self.state = "waiting"
                    # The drop is the vehicle ending its initialisation: the mode is accepted for good
                    # now, so ask again at once (a refusal or a silence after that still waits retry_s).
                    self._t_request = t_s - self.retry_s
                    after = t_s - self._t_engaged
                    return Decision(messages=(f"{self.label} dropped to {other} {after:.1f} s after our "
                                              "request (vehicle still initialising?): requesting it again",))
                self.state = "pilot"
                return Decision(messages=(f"pilot selected {other}: guidance stopped; waiting for "
                                          f"{self.label}",))
        return NOTHING

    def on_ack(self, accepted: bool, t_s: float) -> Decision:
        if self.state == "requested" and not accepted:
            return Decision(messages=(f"{self.label} request refused; retrying in {self.retry_s:g} s",))
        return NOTHING

    def relinquish(self, t_s: float) -> Decision:
        """The companion itself sent the safe mode (stale data): stop now; not the pilot's doing."""
        if self.state in ("engaged", "requested", "prestream"):
            self.state = "waiting"
            self._lost_while_stale = True
            self._self_requested = False
        return NOTHING

    def on_time_reset(self, t_s: float) -> None:
        """The vehicle's clock went back to ``t_s`` (reboot, time_boot_ms wrap): drop the old instants."""
        self._t_request = t_s - self.retry_s if self.state == "requested" else None
        self._t_engaged = None
        if self._t_stream is not None:
            self._t_stream = None
            if self.state == "prestream":
                self.state = "waiting"

    def on_fresh_again(self) -> None:
        """Data became fresh after a stale period: a mode lost meanwhile may be taken back."""
        if self._lost_while_stale and self.state == "waiting":
            self._lost_while_stale = False
            self._resume = True

    def decide(self, t_s: float, data_fresh: bool) -> Decision:
        """Periodic decision at vehicle time ``t_s`` (call on every position update)."""
        state = self.state
        if state == "engaged":
            return NOTHING  # the common case: nothing to decide while the companion flies
        if state == "waiting" and self.in_guided and self._resume and data_fresh:
            # After our own safe command the vehicle is still (or again) in the guided mode.
            self._resume = False
            self.state = "engaged"
            self._t_engaged = t_s
            self._self_requested = True
            return Decision(reset_law=True, messages=(f"still in {self.label}: guidance engaged again",))
        if not self.engage or not data_fresh or not self.mode_known:
            if state == "prestream" and not data_fresh:
                self.state = "waiting"
                self._t_stream = None
            return NOTHING
        if state == "waiting" and not self.in_guided:
            self._resume = False
            if self._lost_while_stale:
                return NOTHING
            if self._t_request is not None and t_s - self._t_request < self.retry_s:
                return NOTHING
            if self.stream_before_s > 0.0:
                self.state = "prestream"
                self._t_stream = t_s
                return Decision(prestream=True, messages=(
                    f"streaming setpoints {self.stream_before_s:g} s before requesting {self.label}",))
            return self._request(t_s, prestream=False)
        if state == "prestream":
            if t_s - self._t_stream >= self.stream_before_s:
                return self._request(t_s, prestream=True)
            return _PRESTREAM
        if state == "requested":
            prestream = self.stream_before_s > 0.0  # PX4 needs the stream to continue until OFFBOARD shows
            if t_s - self._t_request >= self.retry_s:
                return self._request(t_s, prestream=prestream)
            return _PRESTREAM if prestream else NOTHING
        return NOTHING

    def _request(self, t_s: float, *, prestream: bool) -> Decision:
        if self.attempts >= self.max_attempts:
            if self.state != "gave_up":
                self.state = "gave_up"
                return Decision(prestream=prestream, messages=(
                    f"{self.label} not confirmed after {self.attempts} requests: giving up; "
                    "select it by hand",))
            return _PRESTREAM if prestream else NOTHING
        self.attempts += 1
        self.state = "requested"
        self._t_request = t_s
        return Decision(request_mode=True, prestream=prestream,
                        messages=(f"requesting {self.label} (attempt {self.attempts})",))


class StaleMonitor:
    """Fresh or stale, for the vehicle's position and the target's fix, in vehicle time.

    :meth:`update` returns the messages of the transitions (empty when nothing changed).
    """

    def __init__(self, limit_s: float = 1.0) -> None:
        self.limit_s = limit_s
        self.vehicle_stale = True
        self.target_stale = True
        self.fresh = False  # neither is stale (kept, not derived: it is read at every message)
        self._ever_fresh = False

    def update(self, t_now_s: float, vehicle_age_s: float, target_age_s: float) -> tuple[list[str], bool]:
        """New state from the ages of both data; returns (messages, became_fresh)."""
        v_stale, t_stale = vehicle_age_s > self.limit_s, target_age_s > self.limit_s
        if v_stale == self.vehicle_stale and t_stale == self.target_stale:
            return [], False
        messages: list[str] = []
        was_fresh = self.fresh
        if self._ever_fresh:
            if v_stale and not self.vehicle_stale:
                messages.append(f"vehicle position stale ({vehicle_age_s:.1f} s): guidance stopped")
            if t_stale and not self.target_stale:
                messages.append(f"target stale ({target_age_s:.1f} s): guidance stopped")
        self.vehicle_stale, self.target_stale = v_stale, t_stale
        self.fresh = not (v_stale or t_stale)
        became_fresh = self.fresh and not was_fresh
        if became_fresh:
            messages.append("data fresh again: guidance resumes" if self._ever_fresh
                            else "vehicle and target data fresh")
            self._ever_fresh = True
        return messages, became_fresh

