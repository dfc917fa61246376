"""Target messages: a target sample encoded as GLOBAL_POSITION_INT, FOLLOW_TARGET or ADSB_VEHICLE, and back.

Used by the fake autopilot (its internal target, an external target taken as truth) and by the
stand-alone target emitter (:mod:`sim.target_emitter`), so that both publish the same way. This is the
simulator's side of the target link: the companion decodes targets with its own code
(:mod:`companion.mavlink.targets`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from companion.mavlink.geodesy import LocalFrame
from sim.fake import convert
from sim.fake.wire import mavlink
from sim.scenario import TargetSample

__all__ = ["TARGET_MESSAGES", "PublishedTarget", "encode_target_messages", "decode_target_message"]


def encode_target_messages(
    mav: mavlink.MAVLink, frame: LocalFrame, sample: TargetSample, time_boot_ms: int, form: str, icao: int
) -> list:
    """The messages that publish one target sample: GLOBAL_POSITION_INT, plus FOLLOW_TARGET or ADSB_VEHICLE.

    ``form`` is ``global_position_int``, ``follow_target`` or ``adsb``.
    """
    geo = frame.to_geodetic(sample.east_m, sample.north_m, sample.up_m)
    v_e, v_n = sample.velocity_en
    psi = convert.ned_from_guidance(sample.heading_rad)
    lat, lon = convert.deg_e7(geo.lat_deg), convert.deg_e7(geo.lon_deg)
    time_boot_ms &= 0xFFFFFFFF
    msgs = [
        mav.global_position_int_encode(
            time_boot_ms,
            lat,
            lon,
            convert.mm(geo.alt_m),
            convert.mm(sample.up_m),
            convert.cm_s(v_n),
            convert.cm_s(v_e),
            0,
            convert.heading_cdeg(psi),
        )
    ]
    if form == "follow_target":
        # est_capabilities bits (FOLLOW_TARGET, common.xml): 1 position, 2 velocity, 4 acceleration,
        # 8 attitude + rates. Position and velocity are provided; acceleration from a_T along the normal.
        a = sample.lateral_accel_m_s2
        a_e, a_n = -a * math.sin(sample.heading_rad), a * math.cos(sample.heading_rad)
        msgs.append(
            mav.follow_target_encode(
                time_boot_ms,
                1 | 2 | 4,
                lat,
                lon,
                float(geo.alt_m),
                [v_n, v_e, 0.0],
                [a_n, a_e, 0.0],
                [1.0, 0.0, 0.0, 0.0],
                [0.0, 0.0, 0.0],
                [0.0, 0.0, 0.0],
                0,
            )
        )
    elif form == "adsb":
        # ADSB_FLAGS (common.xml): VALID_COORDS 1, VALID_ALTITUDE 2, VALID_HEADING 4, VALID_VELOCITY 8,
        # VALID_CALLSIGN 16, SIMULATED 64. altitude_type 1 = ADSB_ALTITUDE_TYPE_GEOMETRIC.
        msgs.append(
            mav.adsb_vehicle_encode(
                icao,
                lat,
                lon,
                1,
                convert.mm(geo.alt_m),
                convert.heading_cdeg(psi),
                min(convert.cm_s(sample.speed_m_s), 65535),
                0,
                b"TARGET",
                mavlink.ADSB_EMITTER_TYPE_NO_INFO,
                0,
                1 | 2 | 4 | 8 | 16 | 64,
                0,
            )
        )
    return msgs


@dataclass(frozen=True, slots=True)
class PublishedTarget:
    """One target state as a target message published it, in the local frame.

    ``stamp_s`` is the simulated time the publisher says the state is for (GLOBAL_POSITION_INT
    ``time_boot_ms``, FOLLOW_TARGET ``timestamp``), None for ADSB_VEHICLE, which has no time field.
    """

    east_m: float
    north_m: float
    up_m: float
    v_east_m_s: float
    v_north_m_s: float
    stamp_s: float | None
    heading_ned_rad: float | None  # reported heading, used when the target is still


# FOLLOW_TARGET.est_capabilities bits and ADSB_FLAGS (common.xml)
# FOLLOW_TARGET.est_capabilities bits and ADSB_FLAGS (common.xml)
_FT_POS, _FT_VEL = 1, 2
_ADSB_COORDS, _ADSB_HEADING, _ADSB_VELOCITY = 1, 4, 8
TARGET_MESSAGES = ("GLOBAL_POSITION_INT", "FOLLOW_TARGET", "ADSB_VEHICLE")


def decode_target_message(msg, frame: LocalFrame, icao: int) -> PublishedTarget | None:
    """The target state carried by a GLOBAL_POSITION_INT, FOLLOW_TARGET or ADSB_VEHICLE message.

    The inverse of :func:`encode_target_messages`. None for any other message, for a FOLLOW_TARGET
    without a position, and for an ADSB_VEHICLE of another ICAO address or without valid coordinates.
    A FOLLOW_TARGET without the velocity bit, or an ADSB_VEHICLE without valid heading and velocity,
    gives a still target.
    """
    kind = msg.get_type()
    if kind == "GLOBAL_POSITION_INT":
        e, n, u = frame.to_local(
            convert.from_deg_e7(msg.lat), convert.from_deg_e7(msg.lon), convert.from_mm(msg.alt)
        )
        hdg = None if msg.hdg == 65535 else convert.from_cdeg_rad(msg.hdg)  # UINT16_MAX: unknown
        v_n, v_e = convert.from_cm_s(msg.vx), convert.from_cm_s(msg.vy)  # vx north, vy east (NED)
        return PublishedTarget(e, n, u, v_e, v_n, convert.from_ms(msg.time_boot_ms), hdg)
    if kind == "FOLLOW_TARGET":
        if not msg.est_capabilities & _FT_POS:
            return None
        e, n, u = frame.to_local(convert.from_deg_e7(msg.lat), convert.from_deg_e7(msg.lon), msg.alt)
        v_n, v_e = (msg.vel[0], msg.vel[1]) if msg.est_capabilities & _FT_VEL else (0.0, 0.0)
        return PublishedTarget(e, n, u, v_e, v_n, convert.from_ms(msg.timestamp), None)
    if kind == "ADSB_VEHICLE":
        if msg.ICAO_address != icao or not msg.flags & _ADSB_COORDS:
            return None
        e, n, u = frame.to_local(
            convert.from_deg_e7(msg.lat), convert.from_deg_e7(msg.lon), convert.from_mm(msg.altitude)
        )
        v_n = v_e = 0.0
        hdg = None
        if msg.flags & _ADSB_HEADING and msg.flags & _ADSB_VELOCITY:
            hdg = convert.from_cdeg_rad(msg.heading)
            speed = convert.from_cm_s(msg.hor_velocity)
            v_n, v_e = speed * math.cos(hdg), speed * math.sin(hdg)
        return PublishedTarget(e, n, u, v_e, v_n, None, hdg)
    return None

