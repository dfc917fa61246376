"""Setpoint shaping: from the law's lateral acceleration to what a velocity encoding commands.

The commanded course (:class:`CourseCommand`), the along-course acceleration that keeps the speed
(:func:`along_course_accel`) and the climb rate of the altitude hold (:func:`climb_rate`). Each takes
time and measurements as arguments; the encoding into MAVLink is :mod:`companion.mavlink.profiles`.
"""

from __future__ import annotations

import math

from companion.companion_config import COURSE_REFERENCES, VehicleConfig
from companion.guidance.angles import wrap_angle

__all__ = ["CourseCommand", "along_course_accel", "climb_rate"]


class CourseCommand:
    """The commanded course ``gamma_c`` of the velocity encodings (guidance frame, rad).

    ``reference = "measured"`` (the default): ``gamma_c`` is the measured
    course plus ``a_P / v * lead_s``, limited to ``max_lead_rad``. The
    acceleration feed-forward then makes the turn, and the velocity setpoint
    only keeps the speed and makes up for the age of the measured course; its
    lateral error is proportional to ``a_P`` and never accumulates.
    ``lead_s`` is the time the setpoint is ahead of the measurement (feed-forward
    encodings), or the velocity loop's time constant where the velocity
    setpoint alone must turn the vehicle (no feed-forward: lateral velocity
    error ``a_P lead_s`` asks the loop for ``a_P``).

    ``reference = "integrated"``: ``gamma_c`` turns at ``a_P / v`` from the
    course at engagement and is kept within ``max_lead_rad`` of the measured
    course. Whatever part of ``a_P`` the vehicle has not yet flown (a jerk-
    limited ramp, a lag) is stored in the lead and paid back later by the
    velocity loop, out of phase: on real ArduCopter that integral gave a
    +-a_max limit cycle for 8 s after the range error first closed.
    """

    def __init__(self, max_lead_rad: float, reference: str = "integrated", lead_s: float = 0.0) -> None:
        if reference not in COURSE_REFERENCES:
            raise ValueError(f"course reference must be one of {COURSE_REFERENCES}, got {reference!r}")
        self.max_lead_rad = max_lead_rad
        self.reference = reference
        self.lead_s = lead_s
        self.course_rad: float | None = None

    def reset(self) -> None:
        self.course_rad = None

    def step(self, dt_s: float, lateral_accel_m_s2: float, speed_m_s: float, measured_rad: float) -> float:
        if self.reference == "measured":
            lead = lateral_accel_m_s2 / speed_m_s * self.lead_s
            lead = max(-self.max_lead_rad, min(self.max_lead_rad, lead))
            self.course_rad = wrap_angle(measured_rad + lead)
            return self.course_rad
        if self.course_rad is None:
            self.course_rad = measured_rad
        else:
            self.course_rad = wrap_angle(self.course_rad + lateral_accel_m_s2 / speed_m_s * dt_s)
        lead = wrap_angle(self.course_rad - measured_rad)
        if abs(lead) > self.max_lead_rad:
            self.course_rad = wrap_angle(measured_rad + math.copysign(self.max_lead_rad, lead))
        return self.course_rad


def along_course_accel(vehicle: VehicleConfig, lateral_accel_m_s2: float, speed_m_s: float) -> float:
    """The along-course acceleration that brings the measured speed to ``speed_m_s`` (m/s^2).

    A velocity loop alone closes a speed error at its own time constant (1.5 s on ArduCopter from a
    hover: 8 m/s is reached about 5 s after engaging); fed forward, the speed error is closed at
    ``speed_gain_per_s`` with what the acceleration budget ``speed_accel_m_s2`` leaves beside the
    law's ``a_P``, so the turn keeps priority.
    """
    if vehicle.speed_accel_m_s2 <= 0.0:
        return 0.0
    room = math.sqrt(max(0.0, vehicle.speed_accel_m_s2 ** 2 - lateral_accel_m_s2 ** 2))
    error = vehicle.speed_m_s - speed_m_s
    want = vehicle.speed_gain_per_s * error
    if vehicle.speed_jerk_m_s3 > 0.0:
        # No faster than a jerk-limited vehicle can take back before the speed is reached: a <= sqrt(2 J e).
        want = math.copysign(min(abs(want), math.sqrt(2.0 * vehicle.speed_jerk_m_s3 * abs(error))), error)
    return max(-room, min(room, want))


def climb_rate(vehicle: VehicleConfig, altitude_ref_m: float | None, altitude_m: float) -> float:
    """The altitude hold's climb rate (m/s, positive up): proportional to the error, within the limit."""
    if not vehicle.altitude_hold or altitude_ref_m is None:
        return 0.0
    rate = vehicle.altitude_gain_per_s * (altitude_ref_m - altitude_m)
    return max(-vehicle.max_climb_rate_m_s, min(vehicle.max_climb_rate_m_s, rate))
