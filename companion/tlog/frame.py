"""The layout of a telemetry log record and of the MAVLink frame in it, and the frame's checksum.

A record is an 8-byte big-endian timestamp (µs since the Unix epoch, :data:`STAMP`) followed by one
raw MAVLink frame:

* MAVLink 2: magic ``0xFD``, payload length, incompat flags, compat flags, sequence, system,
  component, message id (3 bytes, little-endian), payload, CRC (2 bytes), and a 13-byte signature
  if the incompat flags have :data:`INCOMPAT_SIGNED`;
* MAVLink 1: magic ``0xFE``, payload length, sequence, system, component, message id (1 byte),
  payload, CRC.

The CRC is CRC-16/MCRF4XX of everything after the magic byte up to the CRC, followed by the message
type's CRC extra byte (:func:`frame_crc` for one frame, :func:`frame_crcs` for many at once, numpy,
table-driven, two bytes per look-up).
"""

from __future__ import annotations

import struct

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from pymavlink.dialects.v20 import ardupilotmega as mavlink_dialect

try:  # pymavlink's own choice of CRC: the C implementation when installed.
    from fastcrc.crc16 import mcrf4xx as _mcrf4xx
except ImportError:  # pragma: no cover - fastcrc is a dependency
    _mcrf4xx = None

__all__ = [
    "STAMP", "MAGIC_V2", "MAGIC_V1", "INCOMPAT_SIGNED", "SIGNATURE_BYTES", "MAX_ID", "KNOWN_ID", "CRC_EXTRA",
    "frame_crc", "frame_crcs", "frame_at", "rows_of",
]

STAMP = struct.Struct(">Q")
MAGIC_V2, MAGIC_V1 = 0xFD, 0xFE
INCOMPAT_SIGNED = 0x01
SIGNATURE_BYTES = 13

MAX_ID = max(mavlink_dialect.mavlink_map)
# Indexed by min(msgid, MAX_ID + 1): the last entry stands for every id beyond the dialect's.
KNOWN_ID = np.zeros(MAX_ID + 2, dtype=bool)
CRC_EXTRA = np.zeros(MAX_ID + 2, dtype=np.uint16)
for _id, _cls in mavlink_dialect.mavlink_map.items():
    KNOWN_ID[_id] = True
    CRC_EXTRA[_id] = _cls.crc_extra
del _id, _cls


def frame_crc(data: bytes) -> int:
    """CRC-16/MCRF4XX of ``data`` (the frame's bytes after the magic, then the CRC extra byte)."""
    if _mcrf4xx is not None:
        return _mcrf4xx(data)
    return mavlink_dialect.x25crc(data).crc  # pragma: no cover


def frame_at(buf: bytes, start: int, size: int) -> tuple[int, int] | None:
    """(frame length, message id) of a frame whose magic is at ``start``, or None if too short."""
    if start + 1 >= size:
        return None
    magic = buf[start]
    if magic == MAGIC_V2:
        if start + 10 > size:
            return None
        length = 12 + buf[start + 1] + (SIGNATURE_BYTES if buf[start + 2] & INCOMPAT_SIGNED else 0)
        msgid = buf[start + 7] | (buf[start + 8] << 8) | (buf[start + 9] << 16)
        return length, msgid
    if start + 6 > size:
        return None
    return 8 + buf[start + 1], buf[start + 5]


def rows_of(u8: np.ndarray, start: np.ndarray, width: int) -> np.ndarray:
    """The ``width`` bytes from each of ``start`` as a new (len(start), width) array; zeros past the end."""
    if len(start) and int(start.max()) + width <= len(u8):
        return sliding_window_view(u8, width)[start]  # whole rows at once, no index matrix
    at = start[:, None] + np.arange(width)
    return np.where(at < len(u8), u8.take(at, mode="clip"), 0).astype(np.uint8)


def _crc_tables() -> tuple[np.ndarray, np.ndarray]:
    """Tables of CRC-16/MCRF4XX: one byte at a time, and two bytes (one little-endian word) at a time.

    One byte: ``crc = (crc >> 8) ^ T8[(crc ^ byte) & 0xFF]`` (MAVLink's ``crc_accumulate`` folded into a
    table). The register is 16 bits wide, so two bytes ``w = b0 | b1 << 8`` give a state that depends on
    ``crc ^ w`` alone: ``crc = T16[crc ^ w]`` with ``T16[x]`` two byte steps over zeros from ``x``.
    """
    i = np.arange(256, dtype=np.intp)
    tmp = (i ^ (i << 4)) & 0xFF
    t8 = ((tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF
    x = np.arange(65536, dtype=np.intp)
    s = (x >> 8) ^ t8[x & 0xFF]
    t16 = (s >> 8) ^ t8[s & 0xFF]
    return t8.astype(np.uint16), t16.astype(np.uint16)


_CRC_T8, _CRC_T16 = _crc_tables()


def frame_crcs(buf: bytes | bytearray, start: np.ndarray, count: np.ndarray,
                extra: np.ndarray) -> np.ndarray:
    """CRC-16/MCRF4XX of ``buf[start:start + count] + bytes([extra])`` for many byte ranges at once.

    The checksum MAVLink puts after every frame, with ``start`` one past the magic byte, ``count`` the
    header and payload bytes after it and ``extra`` the message type's CRC extra byte.

    Parameters
    ----------
    buf : bytes or bytearray
        The bytes the ranges are in.
    start, count, extra : ndarray of int
        One entry per range (``extra`` in 0..255).

    Returns
    -------
    ndarray of uint16
        The CRCs, in the order of ``start``.

    Notes
    -----
    The ranges are grouped by length and by the parity of their start, so that each group is one matrix of
    little-endian words read from a view of ``buf`` (at byte 0 for even starts, at byte 1 for odd ones),
    and the CRC runs over its columns, two bytes per table look-up, in place.
    """
    start = np.asarray(start, dtype=np.intp)
    count = np.asarray(count, dtype=np.intp)
    extra = np.asarray(extra).astype(np.uint16)
    out = np.empty(len(start), dtype=np.uint16)
    if not len(start):
        return out
    u8 = np.frombuffer(buf, dtype=np.uint8)
    size = len(u8)
    words = (np.frombuffer(buf, dtype="<u2", count=size // 2),
             np.frombuffer(buf, dtype="<u2", offset=1, count=(size - 1) // 2) if size >= 3 else None)
    key = (count * 2 + (start & 1)).astype(np.uint16)  # small keys: numpy's stable sort is a radix sort
    order = np.argsort(key, kind="stable")
    sorted_key = key[order]
    cuts = (np.flatnonzero(sorted_key[1:] != sorted_key[:-1]) + 1).tolist()
    t8, t16 = _CRC_T8, _CRC_T16
    for a, b in zip([0, *cuts], [*cuts, len(order)]):
        rows = order[a:b]
        n, odd = divmod(int(sorted_key[a]), 2)
        st = start[rows]
        crc = np.full(b - a, 0xFFFF, dtype=np.uint16)
        if n >= 2:
            # One row of words per range (a copy of whole rows), turned so that each column is contiguous.
            matrix = sliding_window_view(words[odd], n // 2)[st >> 1].T.copy()
            for column in matrix:
                np.bitwise_xor(crc, column, out=crc)
                t16.take(crc, out=crc)
        if n & 1:
            crc = (crc >> 8) ^ t8[(crc ^ u8[st + (n - 1)]) & 0xFF]
        out[rows] = (crc >> 8) ^ t8[(crc ^ extra[rows]) & 0xFF]
    return out
