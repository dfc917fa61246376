"""Decoding indexed records into genuine pymavlink messages, a message type at a time.

``MAVLink.decode`` spends most of its time in the message's ``__init__`` and in per-field Python work.
The generated decoder (:class:`Decoder`) unpacks the payloads of many records at once through a numpy
structured dtype (the zero padding of MAVLink 2's truncated payloads included) into lists of Python
values, and makes each message as an ``object.__new__`` of the dialect's message class given the
attributes a decoded one has, in the same order, of the same types, by a function generated from the
dialect's names (:func:`builder_source`). It leans on how pymavlink lays out a decoded message (its
attribute names and order), which is why it checks itself: once per type, against ``MAVLink.decode``
on synthetic frames (MAVLink 2 whole and truncated, MAVLink 1), attribute by attribute and floats bit
for bit (:func:`same_message`). A type that fails the check, or whose payload numpy cannot describe, is
decoded by ``MAVLink.decode`` frame by frame, as every type is with ``Decoders(generated=False)``.

It pays for itself: ``benchmarks/bench_tlog_decode.py`` decodes the recorded logs of ``tests/data`` both
ways (about three times as fast as ``MAVLink.decode``; docs/replay.md gives the figure), and
``tests/test_tlog_decode.py`` checks both ways agree, field by field, on every message type those logs
hold (``tests/test_tlog.py``: on every type of the dialect, with random payloads).
"""

from __future__ import annotations

import itertools
import keyword
import operator
import random
import re
import struct
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink_dialect

from companion.tlog.frame import MAGIC_V1, MAGIC_V2, STAMP, frame_crc, rows_of

__all__ = ["LogEntry", "Records", "Decoder", "Decoders", "GENERATED", "BY_PYMAVLINK", "decode_rows",
           "builder_source", "same_message"]

_SPAN = 8192            # records whose decoding is prepared at once (numpy, a message type at a time)
_BATCH = 64             # records whose messages are made at once (see decode_rows)

_STRUCT_TO_NUMPY = {"b": "i1", "B": "u1", "h": "<i2", "H": "<u2", "i": "<i4", "I": "<u4",
                    "q": "<i8", "Q": "<u8", "f": "<f4", "d": "<f8"}
_TOKEN = re.compile(r"(\d*)([a-zA-Z?])")
_PER_RECORD = ("_header", "_payload", "_msgbuf", "_crc")
# Per record, before the payload fields: timestamp, frame start and end in the file, payload end in the
# frame, CRC, and the header fields (incompat flags, compat flags, payload length, seq, system, component).
_META = ("t", "a", "b", "p", "c", "fi", "fc", "ml", "sq", "ss", "sc")
_MISSING = object()


@dataclass(frozen=True, slots=True)
class LogEntry:
    """One decoded message with its record timestamp (microseconds since the Unix epoch)."""

    timestamp_us: int
    message: Any


class Records(Protocol):
    """Records in a byte buffer, as arrays (a :class:`~companion.tlog.index.TlogIndex` is one)."""

    data: bytes | bytearray
    offset: np.ndarray        # where each record (its timestamp) starts in data
    length: np.ndarray        # each record's length: 8 + the frame's
    timestamp_us: np.ndarray
    msgid: np.ndarray


@dataclass(frozen=True)
class _SampleRecords:
    data: bytearray
    offset: np.ndarray
    length: np.ndarray
    timestamp_us: np.ndarray
    msgid: np.ndarray


def _payload_dtype(msgtype: Any) -> tuple[np.dtype, list[tuple[str, bool]]] | None:
    """numpy dtype of the payload (wire order) and its fields as (name, is a char array), or None."""
    fmt = msgtype.unpacker.format
    fmt = fmt.decode() if isinstance(fmt, bytes) else fmt
    tokens = _TOKEN.findall(fmt[1:])
    names = list(msgtype.ordered_fieldnames)
    if fmt[:1] != "<" or "".join(a + b for a, b in tokens) != fmt[1:] or len(tokens) != len(names):
        return None
    fields, spec = [], []
    for name, (count, code) in zip(names, tokens):
        n = int(count) if count else 1
        if code == "s":
            fields.append((name, f"S{n}"))  # numpy drops the trailing NULs of S items: pymavlink's rstrip
        elif code in _STRUCT_TO_NUMPY:
            fields.append((name, _STRUCT_TO_NUMPY[code]) if n == 1 else (name, _STRUCT_TO_NUMPY[code], (n,)))
        else:
            return None
        spec.append((name, code == "s"))
    dtype = np.dtype(fields)
    if dtype.itemsize != msgtype.unpacker.size:
        return None
    return dtype, spec


def builder_source(msgid: int, keys: list[str], header_keys: list[str], spec: list[tuple[str, bool]],
                   constants: dict[str, str], copy_slice: bool) -> str:
    """Source of a function that makes the next ``n`` LogEntry objects of one message type.

    ``records`` is an iterator over tuples of per-record values (:data:`_META`, then the payload fields),
    left where the last call stopped. Objects are made by ``object.__new__`` and given their attributes one by
    one in the order of ``keys`` (those of a message ``MAVLink.decode`` made, in its order): what their
    ``__init__`` does, at a fraction of the cost. ``constants`` holds the expression of each attribute
    that is the same in every message of the type.
    """
    values = [f"v{i}" for i in range(len(spec))]
    per_header = {"mlen": "ml", "seq": "sq", "srcSystem": "ss", "srcComponent": "sc", "msgId": str(msgid),
                  "incompat_flags": "fi", "compat_flags": "fc"}
    per_message = {"_header": "h", "_payload": "mb[6:p]", "_msgbuf": "mb", "_crc": "c"}
    for (name, is_char), v in zip(spec, values):
        if is_char:  # what pymavlink's generated __init__ does with a char array
            per_message[f"_{name}_raw"] = v
            per_message[name] = f"{v}.split(b'\\x00', 1)[0].decode('ascii', errors='replace')"
        else:
            per_message[name] = v
    lines = [
        "def build(data, n, records):",
        "    entries = list(map(new, repeat(entry, n)))",
        # zip stops at the end of entries before it takes anything more from records.
        f"    for e, o, h, ({', '.join(list(_META) + values)},) in zip("
        "entries, map(new, repeat(cls, n)), map(new, repeat(header, n)), records):",
    ]
    lines += [f"        h.{key} = {per_header[key]}" for key in header_keys]
    lines.append("        mb = bytearray(data[a:b])" if copy_slice else "        mb = data[a:b]")
    lines += [f"        o.{key} = {per_message.get(key) or constants[key]}" for key in keys]
    lines += ["        set_stamp(e, t)", "        set_message(e, o)", "    return entries"]
    return "\n".join(lines) + "\n"


def same_message(a: Any, b: Any) -> bool:
    """Equal, of the same type, floats bit for bit; messages and headers attribute by attribute, in order."""
    if type(a) is not type(b):
        return False
    if isinstance(a, float):
        return struct.pack("<d", a) == struct.pack("<d", b)
    if isinstance(a, list):
        return len(a) == len(b) and all(same_message(x, y) for x, y in zip(a, b))
    if isinstance(a, (mavlink_dialect.MAVLink_message, mavlink_dialect.MAVLink_header)):
        da, db = vars(a), vars(b)
        return list(da) == list(db) and all(same_message(da[k], db[k]) for k in da)
    return bool(a == b)


class Decoder:
    """Decodes the records of one message type into the objects ``MAVLink.decode`` returns.

    Parameters
    ----------
    msgtype : class
        The dialect's message class.
    generated : bool
        Use the generated decoder if the type passes the self-check (see the module docstring); False:
        ``MAVLink.decode`` frame by frame.
    source : callable
        Writes the generated decoder's source (:func:`builder_source`; a test passes a wrong one).
    """

    def __init__(self, msgtype: Any, *, generated: bool = True,
                 source: Callable[..., str] = builder_source) -> None:
        self.msgtype = msgtype
        self.source = source
        self.parser = mavlink_dialect.MAVLink(None)
        self.parser.robust_parsing = True
        self.builders: dict[bool, Any] = {}
        self.refused = 0  # frames MAVLink.decode refused, all calls of the builder together
        described = _payload_dtype(msgtype) if generated else None
        self.vectorised = described is not None
        if self.vectorised:
            self.dtype, self.spec = described
            self.vectorised = self._matches_pymavlink()

    def columns(self, records: Records, rows: np.ndarray) -> list[list[Any]]:
        """Per-record values of the records ``rows`` (all of this type), for :meth:`builder`."""
        start = records.offset[rows] + 8
        stamps, end = records.timestamp_us[rows].tolist(), (start + records.length[rows] - 8).tolist()
        if not self.vectorised:
            return [stamps, start.tolist(), end]
        u8 = np.frombuffer(records.data, dtype=np.uint8)
        head = rows_of(u8, start, 10)  # the frame headers (MAVLink 1's is 6 bytes, the rest is payload)
        plen = head[:, 1].astype(np.intp)
        v2 = head[:, 0] == MAGIC_V2
        if v2.all():
            hlen, incompat, compat, seq, sysid, compid = 10, *head[:, 2:7].T
        else:
            hlen = np.where(v2, 10, 6)
            incompat = np.where(v2, head[:, 2], 0)
            compat = np.where(v2, head[:, 3], 0)
            seq, sysid, compid = (np.where(v2, head[:, k], head[:, k - 2]) for k in (4, 5, 6))
        pend = hlen + plen
        crc_at = start + pend
        crcs = u8[crc_at].astype(np.intp) | (u8[crc_at + 1].astype(np.intp) << 8)
        size = self.dtype.itemsize
        payload = rows_of(u8, start + hlen, size)
        if (plen < size).any():  # MAVLink 2 drops trailing zero bytes of a payload: put them back
            payload[np.arange(size) >= plen[:, None]] = 0
        values = payload.view(self.dtype).reshape(-1)
        # Column by column: numpy makes the Python values of a column fast, those of a record slowly.
        return [stamps, start.tolist(), end, pend.tolist(), crcs.tolist(), incompat.tolist(), compat.tolist(),
                plen.tolist(), seq.tolist(), sysid.tolist(), compid.tolist(),
                *[values[name].tolist() for name, _ in self.spec]]

    def builder(self, data: bytes | bytearray) -> Any:
        """``build(data, n, records)``: the LogEntry objects of the next ``n`` of ``records``.

        ``records`` iterates over the tuples of the lists :meth:`columns` returns. None stands for a frame
        ``MAVLink.decode`` refused (counted in :attr:`refused`).
        """
        return self._builder(data) if self.vectorised else self._build_by_pymavlink

    def decode(self, records: Records, rows: np.ndarray) -> list[LogEntry | None]:
        """The LogEntry objects of ``rows`` (all of this type), in their order."""
        return self.builder(records.data)(records.data, len(rows), zip(*self.columns(records, rows)))

    def _build_by_pymavlink(self, data: bytes | bytearray, n: int, records: Iterator[tuple[int, int, int]]
                            ) -> list[LogEntry | None]:
        decode, out = self.parser.decode, []
        for _, (t, a, b) in zip(range(n), records):
            try:
                out.append(LogEntry(t, decode(bytearray(data[a:b]))))
            except (mavlink_dialect.MAVError, struct.error):
                out.append(None)
                self.refused += 1
        return out

    def _builder(self, data: bytes | bytearray) -> Any:
        copy_slice = not isinstance(data, bytearray)  # a slice of bytes is bytes: copy it into a bytearray
        build = self.builders.get(copy_slice)
        if build is None:
            env = {"new": object.__new__, "repeat": itertools.repeat, "cls": self.msgtype,
                   "header": mavlink_dialect.MAVLink_header, "entry": LogEntry,
                   "set_stamp": LogEntry.timestamp_us.__set__, "set_message": LogEntry.message.__set__,
                   **self.shared}
            source = self.source(self.msgtype.id, self.keys, self.header_keys, self.spec, self.constants,
                                 copy_slice)
            exec(source, env)  # noqa: S102 - our own source, from the dialect's names
            build = self.builders[copy_slice] = env["build"]
        return build

    # -- the self-check

    def _samples(self) -> _SampleRecords:
        """Records of this type with distinct field values: MAVLink 2 whole and truncated, MAVLink 1."""
        msgtype, size = self.msgtype, self.msgtype.unpacker.size
        rng = random.Random(msgtype.id)
        # Bytes below 0x7F: no float is a NaN, whose bits the two paths need not convert alike.
        payload = bytes(rng.randrange(1, 0x7F) for _ in range(size))
        records = []
        for seq, (v1, plen) in enumerate(((False, size), (False, max(1, size // 2)), (True, size))):
            if v1 and msgtype.id > 255:
                continue
            if v1:
                head = struct.pack("<BBBBBB", MAGIC_V1, plen, seq, 7, 9, msgtype.id)
            else:
                head = struct.pack("<BBBBBBBHB", MAGIC_V2, plen, 0, 0, seq, 7, 9, msgtype.id & 0xFFFF,
                                   msgtype.id >> 16)
            body = head + payload[:plen]
            crc = frame_crc(body[1:] + bytes((msgtype.crc_extra,)))
            records.append(STAMP.pack(1_000_000 + seq) + body + struct.pack("<H", crc))
        lengths = np.array([len(r) for r in records], dtype=np.int64)
        return _SampleRecords(bytearray(b"".join(records)), np.cumsum(lengths) - lengths, lengths,
                              np.arange(len(records), dtype=np.uint64) + 1_000_000,
                              np.full(len(records), msgtype.id, dtype=np.uint32))

    def _matches_pymavlink(self) -> bool:
        try:
            samples = self._samples()
            theirs = [self.parser.decode(bytearray(samples.data[a + 8:a + n]))
                      for a, n in zip(samples.offset.tolist(), samples.length.tolist())]
            template = vars(theirs[0])
            fields = {name for name, _ in self.spec} | {f"_{name}_raw" for name, char in self.spec if char}
            if not (set(_PER_RECORD) | fields) <= set(template) or not all(
                    key.isidentifier() and not keyword.iskeyword(key) for key in template):
                return False
            self.keys, self.header_keys = list(template), list(vars(theirs[0]._header))
            self.constants, self.shared = {}, {}
            for key, value in template.items():
                if key in _PER_RECORD or key in fields:
                    continue
                # The other attributes are shared by all messages of the type: only objects that are
                # the same object, or immutable and equal, in every decoded message may be.
                immutable = type(value) in (type(None), bool, int, str)
                for other in (vars(m).get(key, _MISSING) for m in theirs[1:]):
                    if other is not value and not (
                            immutable and type(other) is type(value) and other == value):
                        return False
                if immutable:
                    self.constants[key] = repr(value)
                else:
                    self.constants[key] = name = f"shared{len(self.shared)}"
                    self.shared[name] = value
            ours = self.decode(samples, np.arange(len(samples.offset)))
        except Exception:  # noqa: BLE001 - whatever fails here, pymavlink's own decode is the answer
            return False
        return len(ours) == len(theirs) and all(same_message(a.message, b) for a, b in zip(ours, theirs))


class Decoders:
    """One :class:`Decoder` per message id, made when first needed (the self-check runs then)."""

    def __init__(self, *, generated: bool = True) -> None:
        self.generated = generated
        self._by_id: dict[int, Decoder] = {}

    def __getitem__(self, msgid: int) -> Decoder:
        decoder = self._by_id.get(msgid)
        if decoder is None:
            msgtype = mavlink_dialect.mavlink_map[msgid]
            decoder = self._by_id[msgid] = Decoder(msgtype, generated=self.generated)
        return decoder


GENERATED = Decoders()                       # what the readers use
BY_PYMAVLINK = Decoders(generated=False)     # MAVLink.decode frame by frame: the reference, and the baseline


def decode_rows(records: Records, rows: np.ndarray, stats: Any = None,
                decoders: Decoders = GENERATED) -> Iterator[list[LogEntry] | tuple[LogEntry, ...]]:
    """The LogEntry objects of ``rows`` (records of known message ids), in batches of :data:`_BATCH`.

    The numpy work is done over spans of :data:`_SPAN` records, a message type at a time; the Python
    objects are made a batch at a time, all types of the batch, and handed out before the next batch
    is made: memory the consumer frees is reused while still in the processor's caches, and few of
    them are alive when the garbage collector runs (it traverses the young objects still alive, so
    larger batches cost more, not less). ``stats`` (a TlogStats) advances ``decoded``,
    ``bytes_read`` and, for frames pymavlink refused, ``bad_frames``.
    """
    data = records.data
    for s in range(0, len(rows), _SPAN):
        span = rows[s:s + _SPAN]
        ids = records.msgid[span]
        order = np.argsort(ids, kind="stable")
        sorted_ids = ids[order]
        cuts = (np.flatnonzero(sorted_ids[1:] != sorted_ids[:-1]) + 1).tolist()
        groups, kind = [], np.empty(len(span), dtype=np.intp)
        for g, (a, b) in enumerate(zip([0, *cuts], [*cuts, len(span)])):
            decoder = decoders[int(sorted_ids[a])]
            groups.append((decoder, decoder.builder(data), zip(*decoder.columns(records, span[order[a:b]]))))
            kind[order[a:b]] = g
        # Batch j holds span records [j * _BATCH, (j + 1) * _BATCH); it is made type by type, so its
        # entries come in the order of (type, position); place[i] is where record i's entry is then.
        batch = np.arange(len(span)) // _BATCH
        key = batch * len(groups) + kind
        by_key = np.argsort(key, kind="stable")
        place = np.empty(len(span), dtype=np.intp)
        place[by_key] = np.arange(len(span))
        place -= batch * _BATCH
        counts = np.bincount(key, minlength=(int(batch[-1]) + 1) * len(groups)).reshape(-1, len(groups))
        place_list = place.tolist()
        for j, row_counts in enumerate(counts.tolist()):
            entries: list[LogEntry | None] = []
            refused = 0
            for (decoder, build, columns), n in zip(groups, row_counts):
                if n:
                    before = decoder.refused
                    entries += build(data, n, columns)
                    refused += decoder.refused - before
            if len(entries) > 1 and len(row_counts) > 1:
                entries = operator.itemgetter(*place_list[j * _BATCH:(j + 1) * _BATCH])(entries)
            if refused:  # frames pymavlink refused (never seen on a CRC-checked frame)
                entries = [e for e in entries if e is not None]
            if stats is not None:
                stats.decoded += len(entries)
                stats.bad_frames += refused
                stats.bytes_read = int(records.offset[span[min(len(span), (j + 1) * _BATCH) - 1]])
            yield entries
    if stats is not None:
        stats.bytes_read = len(data)
