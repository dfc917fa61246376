"""MAVLink integer encodings and the NED frame <-> the guidance frame.

This is the only module where units are scaled and signs flip.

MAVLink (NED): x north, y east, z down; heading/yaw ``psi`` clockwise from
north. Guidance frame (the paper's): x = East, y = North, angles
counter-clockwise from +x. Hence

* a guidance angle is ``gamma = pi/2 - psi`` and ``psi = pi/2 - gamma``;
* a positive lateral acceleration (turning counter-clockwise, to the left) is
  a *negative* NED yaw rate: ``psi_dot = -gamma_dot = -a / v``.
"""

from __future__ import annotations

import math

from companion.guidance.angles import wrap_angle

__all__ = [
    "ms_to_s", "s_to_ms", "deg_e7_to_deg", "deg_to_deg_e7", "mm_to_m", "m_to_mm",
    "cm_s_to_m_s", "m_s_to_cm_s",
    "cdeg_to_rad", "rad_to_cdeg", "ned_heading_to_guidance", "guidance_heading_to_ned",
    "ned_velocity_to_guidance", "guidance_vector_to_ned", "lateral_accel_to_ned_yaw_rate",
    "ned_yaw_rate_to_lateral_accel", "course_deg_from_guidance", "ned_heading_to_cdeg",
    "quaternion_from_euler", "euler_from_quaternion",
]


def ms_to_s(value_ms: int) -> float:
    """MAVLink millisecond times (``time_boot_ms``) -> seconds."""
    return value_ms * 1e-3


def s_to_ms(value_s: float) -> int:
    """Seconds -> a ``uint32`` millisecond time, wrapping as ``time_boot_ms`` does after 49.7 days."""
    return int(round(value_s * 1000.0)) & 0xFFFFFFFF


def deg_e7_to_deg(value: int) -> float:
    return value * 1e-7


def deg_to_deg_e7(value_deg: float) -> int:
    return int(round(value_deg * 1e7))


def mm_to_m(value: int) -> float:
    return value * 1e-3


def m_to_mm(value_m: float) -> int:
    return int(round(value_m * 1e3))


def cm_s_to_m_s(value: int) -> float:
    return value * 1e-2


def m_s_to_cm_s(value_m_s: float) -> int:
    return int(round(value_m_s * 1e2))


def cdeg_to_rad(value: int) -> float:
    return math.radians(value * 1e-2)


def rad_to_cdeg(value_rad: float) -> int:
    return int(round(math.degrees(value_rad) * 100.0))


def ned_heading_to_guidance(psi_rad: float) -> float:
    """NED heading (clockwise from north) -> guidance angle (CCW from east), wrapped."""
    return wrap_angle(math.pi / 2.0 - psi_rad)


def guidance_heading_to_ned(gamma_rad: float) -> float:
    """Guidance angle (CCW from east) -> NED heading (clockwise from north) in (-pi, pi]."""
    return wrap_angle(math.pi / 2.0 - gamma_rad)


def course_deg_from_guidance(gamma_rad: float) -> float:
    """Guidance angle -> course over ground in degrees in [0, 360), as MAVLink commands want."""
    deg = math.degrees(guidance_heading_to_ned(gamma_rad)) % 360.0
    return 0.0 if deg >= 360.0 else deg


def ned_velocity_to_guidance(v_north_m_s: float, v_east_m_s: float) -> tuple[float, float]:
    """NED horizontal velocity -> guidance-frame (x = East, y = North) velocity."""
    return v_east_m_s, v_north_m_s


def guidance_vector_to_ned(x_east: float, y_north: float) -> tuple[float, float]:
    """Guidance-frame horizontal vector -> (north, east) components."""
    return y_north, x_east


def lateral_accel_to_ned_yaw_rate(a_m_s2: float, speed_m_s: float) -> float:
    """Lateral acceleration (positive CCW) -> NED yaw rate (rad/s, positive clockwise)."""
    if not speed_m_s > 0.0:
        raise ValueError(f"a turn rate needs a positive speed, got {speed_m_s!r} m/s")
    return -a_m_s2 / speed_m_s


def ned_yaw_rate_to_lateral_accel(yaw_rate_rad_s: float, speed_m_s: float) -> float:
    """NED yaw rate (positive clockwise) -> lateral acceleration (positive CCW)."""
    return -yaw_rate_rad_s * speed_m_s


def ned_heading_to_cdeg(psi_rad: float) -> int:
    """NED heading -> centidegrees in [0, 36000), as GLOBAL_POSITION_INT.hdg and VFR_HUD carry it."""
    return int(round(math.degrees(psi_rad) * 100.0)) % 36000


def quaternion_from_euler(roll_rad: float, pitch_rad: float,
                          yaw_rad: float) -> tuple[float, float, float, float]:
    """(w, x, y, z) of the aerospace ZYX rotation (yaw, then pitch, then roll), as MAVLink's q fields.

    NED body attitude: roll positive right wing down, pitch positive nose up,
    yaw clockwise from north.
    """
    cr, sr = math.cos(0.5 * roll_rad), math.sin(0.5 * roll_rad)
    cp, sp = math.cos(0.5 * pitch_rad), math.sin(0.5 * pitch_rad)
    cy, sy = math.cos(0.5 * yaw_rad), math.sin(0.5 * yaw_rad)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def euler_from_quaternion(q: tuple[float, float, float, float]) -> tuple[float, float, float]:
    """(roll, pitch, yaw) in radians of a MAVLink (w, x, y, z) quaternion; inverse of the above."""
    w, x, y, z = q
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def rad_to_deg(value_rad: float) -> float:
    """Radians to degrees (MAVSDK's offboard and telemetry types are in degrees)."""
    return math.degrees(value_rad)


def deg_to_rad(value_deg: float) -> float:
    return math.radians(value_deg)
