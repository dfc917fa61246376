"""The fake autopilot's own conversions between its physics and MAVLink message fields.

Written here on purpose rather than imported from :mod:`companion.mavlink.units`: what the fake puts in
a message (integer scalings, NED signs, headings, quaternions) is what a real autopilot would put there,
defined from the MAVLink XML and the firmware sources, so that a scaling or sign error on the
companion's side meets the right value here and fails an end-to-end test (docs/fake-autopilot.md).

The physics (:mod:`sim.vehicles`) is north/east/up with NED headings (clockwise from north); the
scenario's target and the ground truth use guidance angles (counter-clockwise from east).
"""

from __future__ import annotations

import math

_TWO_PI = 2.0 * math.pi


def wrap_pi(angle_rad: float) -> float:
    """An angle in (-pi, pi]."""
    wrapped = math.fmod(angle_rad + math.pi, _TWO_PI)
    if wrapped <= 0.0:
        wrapped += _TWO_PI
    return wrapped - math.pi


# ----- integer scalings (common.xml field units) -----


def deg_e7(value_deg: float) -> int:
    """Degrees -> degE7 (lat, lon of GLOBAL_POSITION_INT, GPS_RAW_INT, HOME_POSITION, ...)."""
    return int(round(value_deg * 1e7))


def from_deg_e7(value: int) -> float:
    return value * 1e-7


def mm(value_m: float) -> int:
    """Metres -> millimetres (alt, relative_alt)."""
    return int(round(value_m * 1e3))


def from_mm(value: int) -> float:
    return value * 1e-3


def cm_s(value_m_s: float) -> int:
    """m/s -> cm/s (vx, vy, vz of GLOBAL_POSITION_INT, vel of GPS_RAW_INT, hor_velocity of ADSB_VEHICLE)."""
    return int(round(value_m_s * 1e2))


def from_cm_s(value: int) -> float:
    return value * 1e-2


def from_cdeg_rad(value: int) -> float:
    """Centidegrees -> radians (hdg, heading)."""
    return math.radians(value * 1e-2)


def heading_cdeg(psi_rad: float) -> int:
    """NED heading (clockwise from north) -> centidegrees in [0, 36000) (hdg, cog, heading)."""
    return int(round(math.degrees(psi_rad) * 100.0)) % 36000


def boot_ms(t_s: float) -> int:
    """Simulated seconds -> ``time_boot_ms`` (uint32, wrapping)."""
    return int(round(t_s * 1000.0)) & 0xFFFFFFFF


def from_ms(value_ms: int) -> float:
    return value_ms * 1e-3


# ----- headings: NED (clockwise from north) and guidance (counter-clockwise from east) -----


def ned_from_guidance(gamma_rad: float) -> float:
    """psi = pi/2 - gamma, in (-pi, pi]."""
    return wrap_pi(math.pi / 2.0 - gamma_rad)


def guidance_from_ned(psi_rad: float) -> float:
    """gamma = pi/2 - psi, in (-pi, pi]."""
    return wrap_pi(math.pi / 2.0 - psi_rad)


# ----- attitude -----


def roll_yaw_from_quaternion(q) -> tuple[float, float]:
    """Roll and yaw (rad) of a MAVLink (w, x, y, z) quaternion, aerospace ZYX order: roll positive right
    wing down, yaw clockwise from north (the attitude_target q of SET_ATTITUDE_TARGET)."""
    w, x, y, z = q
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, yaw
