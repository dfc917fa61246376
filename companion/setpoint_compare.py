"""Recorded against recomputed setpoints: paired by (type, time_boot_ms, occurrence), compared field by field.

:func:`compare_setpoints` is how a replay (:mod:`companion.replay`) decides whether it reproduced a log:
equal encoded payloads are bit-exact float32/integer fields; otherwise every numeric field is compared
by its relative difference with the floor :data:`REL_DIFF_FLOOR`.
"""

from __future__ import annotations

import functools
import operator
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

__all__ = ["SETPOINT_TYPES", "REL_DIFF_FLOOR", "SetpointComparison", "SetpointCapture", "compare_setpoints",
           "wire_payload"]

# The guidance setpoints of every profile (companion.mavlink.profiles): what is compared.
SETPOINT_TYPES = frozenset({"SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT",
                            "SET_ATTITUDE_TARGET", "COMMAND_INT"})

# Relative difference of a recorded and a recomputed setpoint field: |recomputed - recorded| /
# max(|recorded|, REL_DIFF_FLOOR). The floor keeps a field that is zero (an ignored velocity, a zero
# feed-forward) from turning a last-bit float32 difference into an infinite ratio; it is far below any
# resolution that matters to a vehicle (1e-6 m/s, rad, m/s^2).
REL_DIFF_FLOOR = 1e-6


def _setpoint_keys(messages: list[Any]) -> list[tuple[str, int | None, int]]:
    """(type, time_boot_ms, occurrence of that pair so far) of each message, in order."""
    counters: dict[tuple[str, int | None], int] = {}
    keys = []
    for m in messages:
        base = (m.msgname, getattr(m, "time_boot_ms", None))
        k = counters.get(base, 0)
        counters[base] = k + 1
        keys.append((*base, k))
    return keys


def _payload(frame: bytes) -> bytes:
    """The payload of a MAVLink 1 or 2 frame (the encoded fields; header, CRC and signature excluded)."""
    start = 10 if frame[0] == 0xFD else 6
    return bytes(frame[start:start + frame[1]])


def wire_payload(message: Any) -> bytes:
    """Every field of a pymavlink message packed in wire order, as its ``pack`` does before framing.

    MAVLink 2 senders strip trailing zero bytes from this before framing it (see :func:`compare_setpoints`).
    """
    return _payload_packer(type(message))(message)


@functools.cache
def _payload_packer(cls: type) -> Callable[[Any], bytes]:
    fields = operator.attrgetter(*cls.ordered_fieldnames)
    pack = cls.unpacker.pack
    if not any(cls.array_lengths):
        return lambda message: pack(*fields(message))
    wire_types = [cls.fieldtypes[cls.fieldnames.index(f)] for f in cls.ordered_fieldnames]
    arrays = [n > 0 and not t.startswith("char") for n, t in zip(cls.array_lengths, wire_types)]

    def pack_with_arrays(message: Any) -> bytes:
        values: list[Any] = []
        for value, is_array in zip(fields(message), arrays):
            if is_array:
                values.extend(value)
            else:
                values.append(value.encode() if isinstance(value, str) else value)
        return pack(*values)

    return pack_with_arrays


@dataclass
class SetpointComparison:
    recorded: int = 0
    recomputed: int = 0
    matched: int = 0
    bit_exact: int = 0
    max_rel_diff: float | None = None
    worst: str = ""

    def as_dict(self) -> dict[str, Any]:
        return {"setpoints_recorded": self.recorded, "setpoints_recomputed": self.recomputed,
                "setpoints_matched": self.matched, "setpoints_bit_exact": self.bit_exact,
                "max_setpoint_rel_diff": self.max_rel_diff}


class SetpointCapture:
    """What the replayed companion would have sent: the setpoint messages, kept (encoded when compared)."""

    def __init__(self) -> None:
        self.messages: list[Any] = []

    def __call__(self, message: Any) -> None:
        if message.msgname in SETPOINT_TYPES:
            self.messages.append(message)


def compare_setpoints(recorded: list[Any], recomputed: list[Any]) -> SetpointComparison:
    """Pair setpoints by (type, time_boot_ms, occurrence) and compare their encoded fields.

    ``recorded``: the decoded setpoints of the log; ``recomputed``: the messages the replayed companion
    would have sent. Equal payload bytes are equal float32/integer fields (bit-exact); otherwise every
    numeric field is compared with the relative difference of :data:`REL_DIFF_FLOOR`.
    """
    cmp = SetpointComparison(recorded=len(recorded), recomputed=len(recomputed))
    ours = dict(zip(_setpoint_keys(recomputed), recomputed))
    worst = -1.0
    for key, m in zip(_setpoint_keys(recorded), recorded):
        mine = ours.get(key)
        if mine is None:
            continue
        cmp.matched += 1
        own = wire_payload(mine)
        theirs = _payload(m.get_msgbuf())
        # MAVLink 2 senders strip the payload's trailing zero bytes: equal fields, equal stripped bytes.
        if theirs.rstrip(b"\0") == own.rstrip(b"\0"):
            cmp.bit_exact += 1
            diff = 0.0
        else:
            unpacker = mine.unpacker
            theirs = (theirs + bytes(unpacker.size))[:unpacker.size]
            a, b = unpacker.unpack(theirs), unpacker.unpack(own)
            diff = max(abs(float(y) - float(x)) / max(abs(float(x)), REL_DIFF_FLOOR)
                       for x, y in zip(a, b) if isinstance(x, (int, float)))
        if diff > worst:
            worst = diff
            if diff > 0:
                cmp.worst = f"{m.msgname} at time_boot_ms {getattr(m, 'time_boot_ms', '-')}"
    if recorded and cmp.matched:
        cmp.max_rel_diff = worst
    return cmp
