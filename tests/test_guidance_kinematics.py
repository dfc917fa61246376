"""Relative kinematics [engdyn], angle wrapping and the range-error identity [eddot]."""

from __future__ import annotations

import math

import numpy as np
import pytest
from helpers import fly_constant_turn
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.guidance.angles import angle_difference, wrap_angle
from companion.guidance.errors import CoincidentError, GuidanceError
from companion.guidance.kinematics import PlanarState, relative_state, relative_state_from_polar
from companion.guidance.reference import Reference, SinusoidTerm, SumOfSinusoids


@given(st.floats(-1e4, 1e4))
def test_wrapped_angles_lie_in_the_half_open_interval(angle):
    w = wrap_angle(angle)
    assert -math.pi < w <= math.pi
    assert math.isclose(math.cos(w), math.cos(angle), abs_tol=1e-9)
    assert math.isclose(math.sin(w), math.sin(angle), abs_tol=1e-9)


def test_pi_and_minus_pi_both_wrap_to_pi():
    assert wrap_angle(math.pi) == math.pi
    assert wrap_angle(-math.pi) == math.pi
    assert angle_difference(0.1, 2 * math.pi - 0.1) == pytest.approx(0.2)


def test_flying_straight_at_a_still_target_closes_at_full_speed():
    pursuer = PlanarState(-100.0, 0.0, 40.0, 0.0)
    target = PlanarState(0.0, 0.0, 0.0, 0.0)
    rel = relative_state(pursuer, target)
    assert rel.los_angle_rad == 0.0
    assert rel.look_angle_rad == 0.0
    assert rel.range_rate_m_s == -40.0
    assert rel.los_rate_rad_s == 0.0


def test_a_target_on_the_right_at_look_angle_plus_half_pi_is_circled_clockwise():
    # Pursuer heading north (+y) with the target due east: theta = 0, sigma = +pi/2.
    rel = relative_state(PlanarState(0.0, 0.0, 40.0, math.pi / 2), PlanarState(75.0, 0.0, 0.0, 0.0))
    assert rel.look_angle_rad == pytest.approx(math.pi / 2)
    assert rel.range_rate_m_s == pytest.approx(0.0, abs=1e-12)
    # The LOS turns clockwise: thetadot = -v sin(sigma) / r.
    assert rel.los_rate_rad_s == pytest.approx(-40.0 / 75.0)


@settings(max_examples=200, deadline=None)
@given(
    px=st.floats(-500, 500), py=st.floats(-500, 500), gp=st.floats(-4, 4), vp=st.floats(1, 60),
    tx=st.floats(-500, 500), ty=st.floats(-500, 500), gt=st.floats(-4, 4), vt=st.floats(0, 30),
)
def test_range_and_los_rates_match_the_cartesian_motion(px, py, gp, vp, tx, ty, gt, vt):
    if math.hypot(tx - px, ty - py) < 1.0:
        return
    rel = relative_state(PlanarState(px, py, vp, gp), PlanarState(tx, ty, vt, gt))
    # Exact derivatives of r and theta from the Cartesian relative velocity.
    dx, dy = tx - px, ty - py
    dvx, dvy = vt * math.cos(gt) - vp * math.cos(gp), vt * math.sin(gt) - vp * math.sin(gp)
    r = math.hypot(dx, dy)
    assert rel.range_rate_m_s == pytest.approx((dx * dvx + dy * dvy) / r, abs=1e-9)
    assert rel.los_rate_rad_s == pytest.approx((dx * dvy - dy * dvx) / r**2, abs=1e-9)


def test_a_pursuer_on_the_target_is_rejected_with_the_defined_guidance_failure():
    with pytest.raises(CoincidentError, match="range must be positive"):
        relative_state_from_polar(0.0, 0.0, 0.0, 0.0, 40.0, 0.0)
    with pytest.raises(GuidanceError, match="pursuer on the target"):
        relative_state(PlanarState(3.0, -4.0, 8.0, 0.0), PlanarState(3.0, -4.0, 2.0, 1.0))


@settings(max_examples=12, deadline=None)
@given(
    a_p=st.floats(-30.0, 30.0),
    pursuer_heading_deg=st.floats(-180.0, 180.0),
    target_heading_deg=st.floats(-180.0, 180.0),
    los_deg=st.floats(-180.0, 180.0),
)
def test_the_range_error_identity_holds_against_finite_differences(
    a_p, pursuer_heading_deg, target_heading_deg, los_deg
):
    """[eddot]: rho'' = r thetadot^2 + a_P sin(sigma) - a_T sin(gamma_T - theta) - r_d''."""
    case, res, fd = fly_constant_turn("eddot", a_p, los_deg, pursuer_heading_deg, target_heading_deg,
                                      Reference(SumOfSinusoids(75.0, (SinusoidTerm(1.0, 2.0, 15.0),))))
    t = res.t
    aspect = np.array([wrap_angle(g - th) for g, th in zip(res.target_heading, np.arctan2(
        res.target_y - res.pursuer_y, res.target_x - res.pursuer_x))])
    r_d_ddot = np.array([case.reference.at(float(x)).r_d_ddot_m_s2 for x in t])
    identity = (
        res.range * res.los_rate**2 + a_p * np.sin(res.sigma) - res.a_T * np.sin(aspect) - r_d_ddot
    )
    # Central differences at h = 1 ms: truncation ~ h^2 |rho''''| / 12, round-off ~ 4 eps r / h^2.
    err = fd.max_error(fd.rho_ddot_m_s2, identity)
    assert err < 2e-3, f"[eddot] violated by {err:.3g} m/s^2"
    # And rhodot agrees with the first difference (checks [epsdot] with the same data).
    assert fd.max_error(fd.rho_dot_m_s, res.rhodot) < 1e-4
