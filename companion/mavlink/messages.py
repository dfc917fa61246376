"""Decoded MAVLink messages: validated SI views of what the companion reads, and builders of what it sends.

Every decoder returns ``None`` for a message it cannot use (out-of-range
coordinates, non-finite floats, "unknown" sentinels where a value is
required), so a malformed message is dropped and counted, never raised.
Integer scalings go through :mod:`companion.mavlink.units`.

Builders create pymavlink message objects of the MAVLink 2 ``ardupilotmega``
dialect without a connection; :mod:`companion.mavlink.link` packs and sends
them. Field meanings follow the MAVLink message set
(https://mavlink.io/en/messages/common.html).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, NamedTuple

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from companion.mavlink import units

__all__ = [
    "mavlink2", "Received", "VehicleFix", "Heartbeat", "CommandAck", "StatusText",
    "decode_global_position_int", "decode_heartbeat", "decode_command_ack", "decode_statustext",
    "time_boot_s", "heartbeat_message", "command_long", "command_int", "set_message_interval",
    "statustext", "as_received_from", "MAV_COMP_ID_AUTOPILOT1", "MAV_COMP_ID_ONBOARD_COMPUTER",
]

# MAV_COMPONENT (common.xml): 1 is the autopilot, 191 the onboard computer.
MAV_COMP_ID_AUTOPILOT1 = mavlink2.MAV_COMP_ID_AUTOPILOT1
MAV_COMP_ID_ONBOARD_COMPUTER = mavlink2.MAV_COMP_ID_ONBOARD_COMPUTER

_UINT16_UNKNOWN = 65535  # GLOBAL_POSITION_INT.hdg: "If unknown, set to: UINT16_MAX"


class Received(NamedTuple):
    """One decoded message and where/when it arrived.

    Attributes
    ----------
    message : pymavlink message
        The decoded message (``get_type()``, ``get_srcSystem()``, fields).
    receipt_s : float
        Monotonic host time of receipt (s). Used only for link bookkeeping
        (heartbeat pacing, latency figures, vehicle-clock interpolation); the
        guidance runs on the vehicle's ``time_boot_ms``.
    link : str
        Name of the link it came from (``"vehicle"`` or ``"target"``).
    """

    message: Any
    receipt_s: float
    link: str = "vehicle"


class VehicleFix(NamedTuple):
    """GLOBAL_POSITION_INT in SI units.

    ``velocity_ned_m_s`` is (north, east, down); ``heading_ned_rad`` is the
    vehicle's yaw, clockwise from north, or None when the autopilot reports it
    unknown.
    """

    system_id: int
    time_boot_s: float
    lat_deg: float
    lon_deg: float
    alt_msl_m: float
    relative_alt_m: float
    velocity_ned_m_s: tuple[float, float, float]
    heading_ned_rad: float | None


class Heartbeat(NamedTuple):
    system_id: int
    component_id: int
    mav_type: int
    autopilot: int
    base_mode: int
    custom_mode: int

    @property
    def armed(self) -> bool:
        return bool(self.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)


class CommandAck(NamedTuple):
    command: int
    result: int

    @property
    def accepted(self) -> bool:
        return self.result == mavlink2.MAV_RESULT_ACCEPTED


@dataclass(frozen=True, slots=True)
class StatusText:
    system_id: int
    severity: int
    text: str


def _finite(*values: float) -> bool:
    return all(isinstance(v, int | float) and math.isfinite(v) for v in values)


def time_boot_s(message: Any) -> float | None:
    """``time_boot_ms`` of a message in seconds, or None if it has none."""
    value = getattr(message, "time_boot_ms", None)
    if isinstance(value, int) and value >= 0:
        return units.ms_to_s(value)
    return None


def _valid_lat_lon(lat_deg: float, lon_deg: float) -> bool:
    # lat = lon = 0 exactly is what autopilots send before a fix: not a position.
    return -90.0 <= lat_deg <= 90.0 and -180.0 <= lon_deg <= 180.0 and not (lat_deg == 0.0 and lon_deg == 0.0)


def decode_global_position_int(message: Any) -> VehicleFix | None:
    """GLOBAL_POSITION_INT (id 33): lat/lon degE7, alt/relative_alt mm, vx/vy/vz cm/s, hdg cdeg."""
    try:
        lat = units.deg_e7_to_deg(message.lat)
        lon = units.deg_e7_to_deg(message.lon)
        if not _valid_lat_lon(lat, lon):
            return None
        hdg = None if message.hdg == _UINT16_UNKNOWN else units.cdeg_to_rad(message.hdg)
        return VehicleFix(
            system_id=message.get_srcSystem(),
            time_boot_s=units.ms_to_s(message.time_boot_ms),
            lat_deg=lat,
            lon_deg=lon,
            alt_msl_m=units.mm_to_m(message.alt),
            relative_alt_m=units.mm_to_m(message.relative_alt),
            velocity_ned_m_s=(
                units.cm_s_to_m_s(message.vx), units.cm_s_to_m_s(message.vy), units.cm_s_to_m_s(message.vz),
            ),
            heading_ned_rad=hdg,
        )
    except (AttributeError, TypeError, ValueError):
        return None


def decode_heartbeat(message: Any) -> Heartbeat | None:
    try:
        return Heartbeat(
            message.get_srcSystem(), message.get_srcComponent(), int(message.type),
            int(message.autopilot), int(message.base_mode), int(message.custom_mode),
        )
    except (AttributeError, TypeError, ValueError):
        return None


def decode_command_ack(message: Any) -> CommandAck | None:
    try:
        return CommandAck(int(message.command), int(message.result))
    except (AttributeError, TypeError, ValueError):
        return None


def decode_statustext(message: Any) -> StatusText | None:
    try:
        text = message.text
        if isinstance(text, bytes):
            text = text.decode("utf-8", "replace")
        return StatusText(message.get_srcSystem(), int(message.severity), str(text).rstrip("\x00"))
    except (AttributeError, TypeError, ValueError):
        return None


# ----------------------------------------------------------------------------------------------------
# Builders (no connection needed; link.py packs them).
# ----------------------------------------------------------------------------------------------------

def heartbeat_message() -> Any:
    """HEARTBEAT of an onboard controller: MAV_TYPE_ONBOARD_CONTROLLER (18), MAV_AUTOPILOT_INVALID (8).

    common.xml HEARTBEAT: a component that is not an autopilot reports
    autopilot MAV_AUTOPILOT_INVALID; base_mode and custom_mode are then 0.
    """
    return mavlink2.MAVLink_heartbeat_message(
        mavlink2.MAV_TYPE_ONBOARD_CONTROLLER, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0,
        mavlink2.MAV_STATE_ACTIVE, 3,
    )


def command_long(target_system: int, target_component: int, command: int,
                 *params: float, confirmation: int = 0) -> Any:
    """COMMAND_LONG (id 76) with up to seven float params (missing ones 0)."""
    p = [float(v) for v in params] + [0.0] * (7 - len(params))
    if len(p) != 7:
        raise ValueError(f"COMMAND_LONG takes at most 7 params, got {len(params)}")
    return mavlink2.MAVLink_command_long_message(
        target_system, target_component, command, confirmation, *p
    )


def command_int(target_system: int, target_component: int, frame: int, command: int,
                param1: float = 0.0, param2: float = 0.0, param3: float = 0.0, param4: float = 0.0,
                x: int = 0, y: int = 0, z: float = 0.0) -> Any:
    """COMMAND_INT (id 75): params 1-4 float, x/y int32 (degE7 or local), z float."""
    return mavlink2.MAVLink_command_int_message(
        target_system, target_component, frame, command, 0, 0,
        float(param1), float(param2), float(param3), float(param4), int(x), int(y), float(z),
    )


def set_message_interval(target_system: int, target_component: int, message_id: int,
                         rate_hz: float) -> Any:
    """MAV_CMD_SET_MESSAGE_INTERVAL (511): p1 message id, p2 interval in microseconds.

    common.xml: p2 = -1 disables the stream, 0 restores the default rate.
    """
    interval_us = -1.0 if rate_hz <= 0.0 else 1e6 / rate_hz
    return command_long(target_system, target_component, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL,
                        float(message_id), interval_us)


def statustext(text: str, severity: int, chunk_id: int = 0) -> list[Any]:
    """STATUSTEXT (id 253) messages carrying ``text``.

    A text of up to 50 bytes is one message with ``id = 0``; a longer one is
    split into 50-byte chunks sharing a non-zero ``id`` with ``chunk_seq``
    0, 1, ... (common.xml STATUSTEXT: "id ... if not zero, ... a collection of
    chunks"; the last chunk is shorter than 50 bytes or NUL-terminated).
    """
    data = text.encode("utf-8")
    if len(data) <= 50:
        return [mavlink2.MAVLink_statustext_message(severity, data, 0, 0)]
    chunk_id = chunk_id or 1
    chunks = [data[i:i + 50] for i in range(0, len(data), 50)]
    if len(chunks[-1]) == 50:
        chunks.append(b"")
    return [mavlink2.MAVLink_statustext_message(severity, c, chunk_id, k) for k, c in enumerate(chunks)]


def as_received_from(message: Any, system_id: int, component_id: int) -> Any:
    """``message`` packed as MAVLink 2 by ``(system_id, component_id)`` and decoded again.

    The result carries a real header (``get_srcSystem()`` etc.), as a message
    off the wire does: for tests and for sources that synthesise messages.
    """
    mav = mavlink2.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
    decoded = mavlink2.MAVLink(None).parse_buffer(message.pack(mav))
    if not decoded:
        raise ValueError(f"could not round-trip {message.get_type()}")
    return decoded[0]
