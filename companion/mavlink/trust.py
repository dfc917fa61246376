"""Who may steer the companion, and what the companion believes: signing keys, sequence order, plausibility.

Small pieces with time passed in (no sockets, no clocks), used by :mod:`companion.mavlink.link` (signing)
and :mod:`companion.loop` (heartbeat order, the law's pace, stream-rate requests, the vehicle fix gate):

* :func:`read_signing_key` reads a MAVLink 2 signing secret (32 bytes, MAVLink signing specification)
  from a key file that only its owner may read; :class:`SignedParser` is pymavlink's parser with the
  signature checked *before* the stream's timestamp is advanced (pymavlink advances it first, so one
  forged frame with a far-future timestamp would lock the real sender out for good);
* :class:`SequenceOrder` orders one sender's frames by their 8-bit MAVLink sequence number (with wrap):
  duplicates and frames overtaken by newer ones are recognised;
* :class:`StepPacer` keeps the law at most at its configured rate whatever arrives;
* :class:`FixGate` rejects a vehicle fix that implies an impossible speed;
* :class:`IntervalRequests` sends MAV_CMD_SET_MESSAGE_INTERVAL requests one at a time (COMMAND_ACK does
  not say which message it answers) and retries each until ACCEPTED;
* :class:`RateWatch` measures the position rate in vehicle time and says when it is too low.
"""

from __future__ import annotations

import hashlib
import math
import os
import stat
import time
from dataclasses import dataclass
from pathlib import Path

from companion.config import ConfigError
from companion.mavlink.messages import mavlink2

__all__ = [
    "KEY_BYTES", "read_signing_key", "SignedParser", "signing_timestamp", "SequenceOrder", "StepPacer",
    "FixGate", "IntervalRequests", "RateWatch", "enable_signing",
]

KEY_BYTES = 32  # MAVLink 2 signing: a 32-byte secret key shared by both ends of a link
# Signing timestamps count 10 µs units since 2015-01-01 00:00:00 UTC (MAVLink signing specification).
_SIGNING_EPOCH_UNIX_S = 1420070400


def signing_timestamp(unix_s: float | None = None) -> int:
    """The MAVLink 2 signing timestamp (10 µs units since 1 January 2015) of a Unix time (now by default)."""
    unix_s = time.time() if unix_s is None else unix_s
    return max(0, int((unix_s - _SIGNING_EPOCH_UNIX_S) * 100_000))


def read_signing_key(path: str | os.PathLike, where: str = "signing key") -> bytes:
    """The 32-byte secret in a key file: 32 raw bytes, or 64 hexadecimal digits (whitespace ignored).

    The file must belong to a regular file readable by its owner only (like an ssh key): a secret that
    others can read authenticates nobody. Any problem is a :class:`ConfigError` naming the file.
    """
    p = Path(path)
    try:
        info = p.stat()
        if not stat.S_ISREG(info.st_mode):
            raise ConfigError(f"{where} {p}: not a regular file")
        if info.st_mode & 0o077:
            mode = stat.S_IMODE(info.st_mode)
            raise ConfigError(f"{where} {p}: open to group or others (mode {mode:o}); chmod 600 {p}")
        data = p.read_bytes()
    except FileNotFoundError:
        raise ConfigError(f"{where} {p}: no such file") from None
    except OSError as exc:
        raise ConfigError(f"{where} {p}: cannot read: {exc.strerror or exc}") from None
    if len(data) == KEY_BYTES:
        return data
    text = b"".join(data.split())
    try:
        key = bytes.fromhex(text.decode("ascii"))
    except (UnicodeDecodeError, ValueError):
        key = b""
    if len(key) != KEY_BYTES:
        raise ConfigError(f"{where} {p}: expected a {KEY_BYTES}-byte secret (raw, or {2 * KEY_BYTES} "
                          f"hexadecimal digits), got {len(data)} bytes")
    return key


class SignedParser(mavlink2.MAVLink):
    """pymavlink's MAVLink 2 codec with the signature checked before the replay timestamp is advanced.

    MAVLink signing: a frame is accepted if its SHA-256 signature over key, header, payload, CRC, link id
    and timestamp is right and its 48-bit timestamp is newer than the last one of its stream (link id,
    system, component); a new stream must be no more than a minute behind our own timestamp.
    """

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:  # noqa: N803
        signing = self.signing
        h = hashlib.new("sha256")
        h.update(signing.secret_key)
        h.update(msgbuf[:-6])
        if h.digest()[:6] != bytes(msgbuf[-6:]):
            return False
        tlow, thigh = self.mav_sign_unpacker.unpack(msgbuf[-12:-6])
        timestamp = tlow + (thigh << 32)
        key = (msgbuf[-13], srcSystem, srcComponent)
        last = signing.stream_timestamps.get(key)
        if last is not None:
            if timestamp <= last:
                return False  # a replayed (or duplicated) frame
        elif timestamp + 6_000_000 < signing.timestamp:
            return False  # a new stream more than a minute old
        signing.stream_timestamps[key] = timestamp
        signing.timestamp = max(signing.timestamp, timestamp)
        return True


def enable_signing(mav: mavlink2.MAVLink, key: bytes, link_id: int = 0) -> None:
    """Sign what ``mav`` packs and accept only frames signed with ``key`` (no unsigned exception)."""
    mav.signing.secret_key = key
    mav.signing.sign_outgoing = True
    mav.signing.allow_unsigned_callback = None
    mav.signing.link_id = link_id & 0xFF
    mav.signing.timestamp = max(mav.signing.timestamp, signing_timestamp())


class SequenceOrder:
    """One sender's frames in the order it sent them, from the 8-bit MAVLink sequence number (with wrap).

    The sequence number counts every frame a sender sends, wrapping at 256. :meth:`position` extends it
    to an unbounded count: a frame 1..127 ahead (modulo 256) of the newest seen is newer, 0 is a
    duplicate, 128..255 ahead is older (overtaken by newer ones). A frame is only ever compared with the
    newest one of its sender, so the rule holds while fewer than 128 frames of that sender go missing in
    a row. After ``reset_s`` of host time without a frame the count restarts above every earlier value
    (the sender rebooted, or the sequence may have gone round unseen).
    """

    __slots__ = ("reset_s", "_seq", "_count", "_receipt_s")

    def __init__(self, reset_s: float = 2.0) -> None:
        self.reset_s = reset_s
        self._seq: int | None = None
        self._count = 0
        self._receipt_s = -math.inf

    def position(self, seq: int, receipt_s: float) -> int:
        """The frame's place in its sender's order (larger is newer; equal is a duplicate)."""
        seq &= 0xFF
        if self._seq is None or receipt_s - self._receipt_s > self.reset_s:
            self._count += 1024 if self._seq is not None else 0
            self._seq, self._receipt_s = seq, receipt_s
            return self._count
        ahead = (seq - self._seq) % 256
        if ahead == 0 or ahead >= 128:
            return self._count - (256 - ahead) % 256
        self._count += ahead
        self._seq, self._receipt_s = seq, receipt_s
        return self._count


class StepPacer:
    """At most one law step per period of vehicle time, on a fixed grid (so the mean rate never exceeds it).

    A position is stepped when it is no earlier than half a period before the next grid instant and
    0.6 period after the last step (the autopilot's own scheduling jitters its stamps, and two steps in
    one burst of positions would halve the useful rate); a loop that fell a period behind restarts the
    grid. Over any span ``T`` at most ``T / period + 1`` steps are taken.
    """

    __slots__ = ("period_s", "_due", "_last")

    def __init__(self, rate_hz: float) -> None:
        self.period_s = 1.0 / rate_hz
        self._due: float | None = None
        self._last = -math.inf

    def reset(self) -> None:
        self._due, self._last = None, -math.inf

    def due(self, t_s: float) -> bool:
        due, period = self._due, self.period_s
        if due is not None and (t_s < due - 0.5 * period or t_s - self._last < 0.6 * period):
            return False
        late = due is None or t_s - due >= period
        self._due = t_s + period if late else due + period
        self._last = t_s
        return True


@dataclass(frozen=True, slots=True)
class FixGate:
    """Whether a vehicle fix can follow the previous accepted one: ``distance <= max_speed * dt + margin``.

    ``max_speed_m_s`` bounds the speed implied by two fixes and the speed the fix itself reports.
    """

    max_speed_m_s: float
    margin_m: float

    def plausible(self, dt_s: float, distance_m: float, reported_speed_m_s: float) -> bool:
        if not (math.isfinite(distance_m) and math.isfinite(reported_speed_m_s)):
            return False
        if reported_speed_m_s > self.max_speed_m_s:
            return False
        return distance_m <= self.max_speed_m_s * max(dt_s, 0.0) + self.margin_m


@dataclass
class _Request:
    message_id: int
    rate_hz: float
    name: str


class IntervalRequests:
    """MAV_CMD_SET_MESSAGE_INTERVAL requests confirmed one at a time, each retried until ACCEPTED.

    COMMAND_ACK carries only the command number (511), not the message the request was for, so only one
    request is ever outstanding: the ACK answers that one. A request unanswered for ``retry_s`` of host
    time is sent again, at most ``max_attempts`` times; then (or when refused) the next one goes out.
    :meth:`again` queues a request once more (the measured rate says it did not take).
    """

    def __init__(self, retry_s: float = 1.0, max_attempts: int = 10) -> None:
        self.retry_s = retry_s
        self.max_attempts = max_attempts
        self._queue: list[_Request] = []
        self._attempts = 0
        self._next_s = -math.inf
        self.confirmed: dict[int, float] = {}
        self.failed: dict[int, int] = {}

    def add(self, message_id: int, rate_hz: float, name: str) -> None:
        if all(r.message_id != message_id for r in self._queue):
            self._queue.append(_Request(message_id, rate_hz, name))

    def again(self, message_id: int, rate_hz: float, name: str) -> None:
        self.confirmed.pop(message_id, None)
        self.add(message_id, rate_hz, name)

    @property
    def pending(self) -> bool:
        return bool(self._queue)

    def queued(self, message_id: int) -> bool:
        """True while a request for ``message_id`` waits for its ACK (or its turn)."""
        return any(r.message_id == message_id for r in self._queue)

    @property
    def next_s(self) -> float:
        return self._next_s if self._queue else math.inf

    def due(self, now_s: float) -> tuple[_Request | None, str | None]:
        """The request to send now (or None), and a line to report (a request given up), if any."""
        if not self._queue or now_s < self._next_s:
            return None, None
        note = None
        if self._attempts >= self.max_attempts:
            gone = self._queue.pop(0)
            self.failed[gone.message_id] = self._attempts
            note = (f"message interval for {gone.name} not acknowledged after {self._attempts} requests; "
                    "the measured rate is watched")
            self._attempts = 0
            if not self._queue:
                return None, note
        self._attempts += 1
        self._next_s = now_s + self.retry_s
        return self._queue[0], note

    def on_ack(self, accepted: bool, now_s: float) -> str | None:
        """A COMMAND_ACK for MAV_CMD_SET_MESSAGE_INTERVAL: it answers the request at the head of the queue."""
        if not self._queue or self._attempts == 0:
            return None  # a late duplicate of an ACK already taken
        done = self._queue.pop(0)
        self._attempts = 0
        self._next_s = now_s  # the next request may go at once
        if accepted:
            self.confirmed[done.message_id] = done.rate_hz
            return None
        self.failed[done.message_id] = 1
        return f"message interval for {done.name} refused by the autopilot"


class RateWatch:
    """The rate of accepted positions over windows of ``window_s`` of vehicle time, against a floor."""

    __slots__ = ("floor_hz", "window_s", "_t0", "_n", "rate_hz", "low")

    def __init__(self, requested_hz: float, fraction: float = 0.7, window_s: float = 2.0) -> None:
        self.floor_hz = fraction * requested_hz
        self.window_s = window_s
        self._t0: float | None = None
        self._n = 0
        self.rate_hz: float | None = None
        self.low = False

    def reset(self) -> None:
        self._t0, self._n = None, 0

    def update(self, t_s: float) -> bool | None:
        """Count a position at vehicle time ``t_s``; at the end of a window, True if the rate is low."""
        if self._t0 is None or t_s < self._t0:
            self._t0, self._n = t_s, 0
            return None
        self._n += 1
        span = t_s - self._t0
        if span < self.window_s:
            return None
        self.rate_hz = self._n / span
        self._t0, self._n = t_s, 0
        self.low = self.rate_hz < self.floor_hz
        return self.low
