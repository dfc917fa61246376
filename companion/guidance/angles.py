"""Angle convention of the guidance frame: the one place angles are wrapped.

The guidance frame is the paper's planar inertial frame: x and y axes, angles
measured counter-clockwise from +x, in radians. Conversions from MAVLink's NED
frame (headings clockwise from north) belong to the MAVLink edge, never here.
"""

from __future__ import annotations

import math

__all__ = ["wrap_angle", "angle_difference"]

_TWO_PI = 2.0 * math.pi


def wrap_angle(angle_rad: float) -> float:
    """Wrap an angle to the half-open interval (-pi, pi].

    Parameters
    ----------
    angle_rad : float
        Any finite angle in radians.

    Returns
    -------
    float
        The equivalent angle in (-pi, pi].
    """
    wrapped = math.fmod(angle_rad + math.pi, _TWO_PI)
    if wrapped <= 0.0:
        wrapped += _TWO_PI
    return wrapped - math.pi


def angle_difference(a_rad: float, b_rad: float) -> float:
    """Signed smallest difference ``a - b`` wrapped to (-pi, pi]."""
    return wrap_angle(a_rad - b_rad)
