"""The one module where MAVLink units are scaled and the NED/guidance signs flip."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from companion.mavlink import units


def test_headings_convert_between_ned_and_the_guidance_frame():
    # North in NED (psi = 0) is +y, i.e. gamma = pi/2; east (psi = pi/2) is +x, gamma = 0.
    assert units.ned_heading_to_guidance(0.0) == pytest.approx(math.pi / 2)
    assert units.ned_heading_to_guidance(math.pi / 2) == pytest.approx(0.0)
    assert units.guidance_heading_to_ned(math.pi) == pytest.approx(-math.pi / 2)
    assert units.course_deg_from_guidance(0.0) == pytest.approx(90.0)
    assert units.course_deg_from_guidance(-math.pi / 2) == pytest.approx(180.0)


def test_a_left_turn_is_a_negative_ned_yaw_rate():
    assert units.lateral_accel_to_ned_yaw_rate(4.0, 8.0) == -0.5
    assert units.ned_yaw_rate_to_lateral_accel(-0.5, 8.0) == 4.0
    with pytest.raises(ValueError, match="positive speed"):
        units.lateral_accel_to_ned_yaw_rate(1.0, 0.0)


def test_ned_velocity_maps_to_east_north():
    assert units.ned_velocity_to_guidance(3.0, -2.0) == (-2.0, 3.0)
    assert units.guidance_vector_to_ned(-2.0, 3.0) == (3.0, -2.0)


def test_integer_encodings_round_trip():
    assert units.deg_to_deg_e7(-35.363261) == -353632610
    assert units.deg_e7_to_deg(-353632610) == pytest.approx(-35.363261)
    assert units.m_s_to_cm_s(-1.234) == -123 and units.cm_s_to_m_s(-123) == pytest.approx(-1.23)
    assert units.m_to_mm(584.0) == 584000 and units.mm_to_m(584000) == 584.0
    assert units.ned_heading_to_cdeg(-0.01) == 35943 and units.ned_heading_to_cdeg(2 * math.pi) == 0


@given(st.floats(-1.5, 1.5), st.floats(-1.5, 1.5), st.floats(-3.1, 3.1))
def test_quaternions_round_trip_through_euler_angles(roll, pitch, yaw):
    q = units.quaternion_from_euler(roll, pitch, yaw)
    assert sum(c * c for c in q) == pytest.approx(1.0)
    r2, p2, y2 = units.euler_from_quaternion(q)
    assert (r2, p2, y2) == pytest.approx((roll, pitch, yaw), abs=1e-9)


def test_a_right_bank_has_a_positive_x_component():
    w, x, y, z = units.quaternion_from_euler(0.3, 0.0, 0.0)
    assert x > 0 and y == 0 and z == 0


def test_boot_times_convert_and_wrap_like_uint32():
    assert units.ms_to_s(1500) == 1.5
    assert units.s_to_ms(1.5) == 1500
    assert units.s_to_ms(2**32 / 1000.0 + 0.001) == 1
