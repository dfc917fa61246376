"""Relative polar kinematics of the pursuer-target engagement, paper [engdyn].

Conventions (guidance frame, see :mod:`companion.guidance.angles`):

=================  =======================================================
symbol             meaning
=================  =======================================================
``gamma_i``        heading of vehicle i, rad, counter-clockwise from +x
``theta``          LOS angle: direction of the vector *from the pursuer to
                   the target*, rad
``sigma_P``        look angle ``gamma_P - theta`` wrapped to (-pi, pi]
``r``              range, m
``rdot``           range rate [rdot], m/s
``thetadot``       LOS rate from [thetadot], rad/s
=================  =======================================================

Check of the convention: with ``sigma_P = 0`` the pursuer flies straight at a
still target and ``rdot = -v_P``.

The states are NamedTuples, as :class:`~companion.guidance.law.Command` is:
immutable like a frozen dataclass, and several are built at every position
update of the live companion, where a NamedTuple costs a third as much.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from companion.guidance.angles import wrap_angle
from companion.guidance.errors import CoincidentError

__all__ = ["PlanarState", "RelativeState", "relative_state", "relative_state_from_polar"]


class PlanarState(NamedTuple):
    """A constant-speed planar vehicle: position (m), speed (m/s), heading (rad, CCW from +x)."""

    x_m: float
    y_m: float
    speed_m_s: float
    heading_rad: float


class RelativeState(NamedTuple):
    """Relative polar state of the engagement, paper [engdyn].

    Attributes
    ----------
    range_m : float
        ``r``, distance pursuer to target.
    los_angle_rad : float
        ``theta``, direction from the pursuer to the target.
    look_angle_rad : float
        ``sigma_P = gamma_P - theta`` wrapped to (-pi, pi].
    target_aspect_rad : float
        ``gamma_T - theta`` wrapped to (-pi, pi]; enters the disturbance term.
    range_rate_m_s : float
        ``rdot`` from [rdot].
    los_rate_rad_s : float
        ``thetadot`` from [thetadot].
    pursuer_speed_m_s, target_speed_m_s : float
        ``v_P`` and ``v_T``.
    course_valid : bool
        False when the pursuer's course (hence ``sigma_P``) is not measured but
        assumed, e.g. a vehicle too slow for its velocity to give its course;
        the enclosing law then stays in its entry phase and freezes its
        integrators. True by default.
    """

    range_m: float
    los_angle_rad: float
    look_angle_rad: float
    target_aspect_rad: float
    range_rate_m_s: float
    los_rate_rad_s: float
    pursuer_speed_m_s: float
    target_speed_m_s: float
    course_valid: bool = True


def relative_state_from_polar(
    range_m: float,
    los_angle_rad: float,
    pursuer_heading_rad: float,
    target_heading_rad: float,
    pursuer_speed_m_s: float,
    target_speed_m_s: float,
) -> RelativeState:
    """Relative state from range, LOS angle and both headings, by [rdot] and [thetadot]."""
    if not range_m > 0.0:
        raise CoincidentError(f"range must be positive, got {range_m!r} m (pursuer on the target)")
    sigma = wrap_angle(pursuer_heading_rad - los_angle_rad)
    aspect = wrap_angle(target_heading_rad - los_angle_rad)
    rdot = target_speed_m_s * math.cos(aspect) - pursuer_speed_m_s * math.cos(sigma)
    r_thetadot = target_speed_m_s * math.sin(aspect) - pursuer_speed_m_s * math.sin(sigma)
    return RelativeState(range_m, los_angle_rad, sigma, aspect, rdot, r_thetadot / range_m,
                         pursuer_speed_m_s, target_speed_m_s)


def relative_state(pursuer: PlanarState, target: PlanarState) -> RelativeState:
    """Relative polar state of ``target`` seen from ``pursuer``, paper [engdyn]."""
    dx = target.x_m - pursuer.x_m
    dy = target.y_m - pursuer.y_m
    # range, LOS angle, pursuer heading, target heading, pursuer speed, target speed
    return relative_state_from_polar(math.hypot(dx, dy), math.atan2(dy, dx), pursuer.heading_rad,
                                     target.heading_rad, pursuer.speed_m_s, target.speed_m_s)
