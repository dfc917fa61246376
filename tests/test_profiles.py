"""Every encoder's fields: frames, type masks, units, signs, COMMAND_INT params, mode numbers."""

from __future__ import annotations

import math

import pytest

from companion.guidance.angles import angle_difference
from companion.mavlink import profiles as P
from companion.mavlink.messages import mavlink2

G = P.STANDARD_GRAVITY_M_S2


COURSE_30 = math.radians(30.0)


def sp(a=2.0, course=COURSE_30, measured=None, speed=8.0, climb=0.0, heading=0.0):
    measured = course if measured is None else measured
    return P.GuidanceSetpoint(12345, course, measured, speed, a, climb, heading)


def euler_from_quaternion(q):
    w, x, y, z = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def test_the_type_masks_are_the_documented_numbers():
    assert P.TYPE_MASK_VEL_ACCEL_YAW_RATE == 1031  # accepted by ArduCopter (echoed 3079)
    assert P.TYPE_MASK_VEL_ACCEL_YAW == 2055
    assert P.TYPE_MASK_VEL_YAW_RATE == 1479        # PX4 offboard velocity + yaw rate
    assert P.ATTITUDE_MASK_ATTITUDE_THRUST == 7


def test_the_mode_numbers_are_the_firmware_numbers():
    assert P.ArduCopterProfile.GUIDED == 4 and P.ArduCopterProfile.LOITER == 5
    assert P.ArduPlaneProfile.GUIDED == 15 and P.ArduPlaneProfile.LOITER == 12
    assert P.Px4Profile.OFFBOARD == 0x60000
    assert P.Px4Profile.HOLD == (4 << 16) | (3 << 24)
    assert P.Px4Profile().is_guided(0x60000) and not P.Px4Profile().is_guided(P.Px4Profile.HOLD)
    assert P.Px4Profile().mode_name(P.Px4Profile.HOLD) == "HOLD"


@pytest.mark.parametrize("profile,p2,p3", [
    (P.ArduCopterProfile(), 4, 0.0), (P.ArduPlaneProfile(), 15, 0.0), (P.Px4Profile(), 6, 0.0),
])
def test_the_mode_request_is_do_set_mode_with_the_custom_mode_flag(profile, p2, p3):
    m = profile.mode_request(1, 1)
    assert m.get_type() == "COMMAND_LONG" and m.command == 176
    assert (m.param1, m.param2, m.param3) == (1.0, p2, p3)
    assert (m.target_system, m.target_component) == (1, 1)


def test_the_safe_modes_are_loiter_and_hold():
    assert P.ArduCopterProfile().safe_mode_request(1, 1).param2 == 5
    assert P.ArduPlaneProfile().safe_mode_request(1, 1).param2 == 12
    m = P.Px4Profile().safe_mode_request(1, 1)
    assert (m.param2, m.param3) == (4, 3)


ALL_PROFILES = [P.ArduCopterProfile(), P.ArduPlaneProfile(), P.Px4Profile(), P.Px4FixedWingProfile(),
                P.Px4VelocityYawProfile()]


@pytest.mark.parametrize("profile", ALL_PROFILES, ids=lambda p: type(p).__name__)
def test_the_declared_safe_mode_is_the_one_the_safe_mode_request_asks_for(profile):
    m = profile.safe_mode_request(1, 1)
    if isinstance(profile, P.Px4Profile):  # DO_SET_MODE p2 = main mode, p3 = sub mode
        requested = (int(m.param2) << 16) | (int(m.param3) << 24)
    else:
        requested = int(m.param2)
    assert requested == profile.safe_custom_mode
    assert profile.mode_name(profile.safe_custom_mode) in ("LOITER", "HOLD")


@pytest.mark.parametrize("profile,commands_speed", [
    (P.ArduCopterProfile(), True), (P.ArduPlaneProfile(), False), (P.Px4Profile(), True),
    (P.Px4FixedWingProfile(), False), (P.Px4VelocityYawProfile(), True),
], ids=lambda p: type(p).__name__ if isinstance(p, P.Profile) else str(p))
def test_the_velocity_encodings_declare_that_they_command_the_speed(profile, commands_speed):
    assert profile.commands_speed is commands_speed


@pytest.mark.parametrize("profile", ALL_PROFILES, ids=lambda p: type(p).__name__)
def test_a_hold_setpoint_exists_exactly_where_a_stream_must_precede_the_guided_mode(profile):
    hold = profile.hold_velocity(1500, (3.0, -4.0, 0.5), 1, 1)
    assert (hold is not None) == (profile.stream_before_engage_s > 0.0)
    if hold is not None:
        assert hold.get_type() in ("SET_POSITION_TARGET_LOCAL_NED", "SET_ATTITUDE_TARGET")
        assert hold.time_boot_ms == 1500


def test_arducopter_turn_rate_setpoint_fields():
    (m,) = P.ArduCopterProfile().encode(sp(a=2.0, course=math.radians(30.0), climb=0.5), "turn_rate", 1, 1)
    assert m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
    assert m.coordinate_frame == 1 and m.type_mask == 1031
    assert (m.target_system, m.target_component, m.time_boot_ms) == (1, 1, 12345)
    # velocity along the course (guidance 30 deg = NED course 60 deg), NED north/east
    assert m.vx == pytest.approx(8.0 * math.sin(math.radians(30.0)), abs=1e-6)   # north
    assert m.vy == pytest.approx(8.0 * math.cos(math.radians(30.0)), abs=1e-6)   # east
    assert m.vz == pytest.approx(-0.5)                                          # climb is negative down
    # acceleration along the left normal: perpendicular to the velocity, |a| = 2
    assert m.vx * m.afx + m.vy * m.afy == pytest.approx(0.0, abs=1e-6)
    assert math.hypot(m.afx, m.afy) == pytest.approx(2.0, rel=1e-6)
    # left of the velocity in NED (north, east): cross product v x a (down component) is negative
    assert m.vx * m.afy - m.vy * m.afx < 0
    assert m.yaw_rate == pytest.approx(-2.0 / 8.0, rel=1e-6)  # left turn: negative NED yaw rate


def test_arducopter_heading_setpoint_carries_the_course_as_yaw():
    (m,) = P.ArduCopterProfile().encode(sp(course=math.radians(30.0)), "heading", 1, 1)
    assert m.type_mask == 2055 and m.coordinate_frame == 1
    assert m.yaw == pytest.approx(math.radians(60.0), abs=1e-6)  # NED yaw, clockwise from north
    assert math.hypot(m.afx, m.afy) == pytest.approx(2.0, rel=1e-6)


def test_arduplane_heading_command_int_fields_and_lead():
    a = 3.0
    measured = math.radians(30.0)  # NED course 60 deg
    (m,) = P.ArduPlaneProfile(lateral_accel_limit_m_s2=9.8).encode(sp(a=a, measured=measured, speed=22.0),
                                                                    "heading", 1, 1)
    assert m.get_type() == "COMMAND_INT" and m.command == 43002 and m.frame == 0
    assert m.param1 == 0.0                          # HEADING_TYPE_COURSE_OVER_GROUND
    assert m.param3 == pytest.approx(9.8)           # max lateral acceleration, m/s^2
    lead_deg = math.degrees(math.atan(a / G) / 0.8726646)
    assert m.param2 == pytest.approx(60.0 - lead_deg, abs=1e-4)  # left turn: course leads to the left
    assert 0.0 <= m.param2 < 360.0
    # with that lead, ArduPlane's loop (bank = GUIDED_P x error) banks atan(a/g)
    assert 0.8726646 * math.radians(60.0 - m.param2) == pytest.approx(math.atan(a / G), rel=1e-4)


def test_arduplane_heading_defaults_are_the_firmware_defaults():
    (m,) = P.ArduPlaneProfile().encode(sp(a=-2.0, measured=math.radians(90.0), speed=22.0), "heading", 1, 1)
    # p3 = g tan(ROLL_LIMIT_DEG = 65): the vehicle's roll limit is the only bank limit
    assert m.param3 == pytest.approx(G * math.tan(math.radians(65.0)), rel=1e-6)
    assert m.param3 == pytest.approx(21.03, abs=0.01)
    # right turn from north: the course leads clockwise by atan(2/g) / (5000 cdeg/rad)
    assert m.param2 == pytest.approx(math.degrees(math.atan(2.0 / G) / math.radians(50.0)), rel=1e-5)


def test_arduplane_heading_lead_is_measured_from_the_measured_course_not_the_command():
    profile = P.ArduPlaneProfile()
    (m,) = profile.encode(sp(a=0.0, course=math.radians(80.0), measured=math.radians(20.0)), "heading", 1, 1)
    assert m.param2 == pytest.approx(70.0, abs=1e-4)  # NED course of the measured 20 deg, no lead


@pytest.mark.parametrize("guided_p_cdeg,roll_limit_deg,a,bank_deg", [
    (5000.0, 65.0, 30.0, 65.0),    # far beyond the roll limit: the lead stops where ArduPlane clips
    (4000.0, 45.0, 15.0, 45.0),
    (4000.0, 45.0, 5.0, math.degrees(math.atan(5.0 / G))),
])
def test_arduplane_heading_lead_is_bank_over_guided_p_clipped_at_the_roll_limit(guided_p_cdeg, roll_limit_deg,
                                                                                 a, bank_deg):
    guided_p = math.radians(guided_p_cdeg / 100.0)
    profile = P.ArduPlaneProfile(guided_p_rad_per_rad=guided_p, roll_limit_rad=math.radians(roll_limit_deg))
    (m,) = profile.encode(sp(a=a, measured=math.radians(90.0), speed=22.0), "heading", 1, 1)  # NED north
    lead_deg = -angle_difference(math.radians(m.param2), 0.0) * 180.0 / math.pi
    assert lead_deg == pytest.approx(bank_deg / guided_p, rel=1e-5)  # left turn: counter-clockwise lead
    assert guided_p * math.radians(lead_deg) == pytest.approx(math.radians(bank_deg), rel=1e-5)
    assert m.param3 == pytest.approx(G * math.tan(math.radians(roll_limit_deg)), rel=1e-6)


def test_arduplane_turn_coordination_asks_for_the_bank_the_airframe_needs():
    ratio, a = 0.74, 3.0
    profile = P.ArduPlaneProfile(turn_coordination=ratio)
    (m,) = profile.encode(sp(a=a, measured=math.radians(90.0), speed=22.0), "heading", 1, 1)
    bank = math.radians(50.0) * math.radians(360.0 - m.param2)   # GUIDED_P x course error
    assert ratio * G * math.tan(bank) == pytest.approx(a, rel=1e-5)  # the acceleration the airframe gets
    (att,) = profile.encode(sp(a=a, speed=22.0), "turn_rate", 1, 1)
    roll, _, _ = euler_from_quaternion(att.q)
    assert roll == pytest.approx(-math.atan(a / (ratio * G)), rel=1e-6)


def test_arduplane_turn_rate_bank_is_clipped_at_the_roll_limit():
    profile = P.ArduPlaneProfile(roll_limit_rad=math.radians(45.0))
    (att,) = profile.encode(sp(a=-40.0, speed=22.0), "turn_rate", 1, 1)
    roll, _, _ = euler_from_quaternion(att.q)
    assert roll == pytest.approx(math.radians(45.0), rel=1e-6)  # right turn banks right, at the limit


def test_arduplane_course_stays_in_0_360():
    setpoint = sp(a=-5.0, measured=math.radians(90.0) + 1e-9, speed=22.0)
    (m,) = P.ArduPlaneProfile().encode(setpoint, "heading", 1, 1)
    assert 0.0 <= m.param2 < 360.0


def test_arduplane_turn_rate_is_a_coordinated_bank_with_yaw_zero():
    (m,) = P.ArduPlaneProfile(cruise_thrust=0.6).encode(sp(a=3.0, speed=22.0, heading=1.0), "turn_rate", 1, 1)
    assert m.get_type() == "SET_ATTITUDE_TARGET" and m.type_mask == 7
    roll, pitch, yaw = euler_from_quaternion(m.q)
    assert roll == pytest.approx(-math.atan(3.0 / G), rel=1e-6)  # left turn banks left
    assert yaw == pytest.approx(0.0, abs=1e-9) and pitch == pytest.approx(0.0, abs=1e-9)
    assert m.thrust == pytest.approx(0.6)


def test_arduplane_airspeed_is_do_change_speed():
    (m,) = P.ArduPlaneProfile().engage_messages(1, 1, 22.0)
    assert m.command == 178 and (m.param1, m.param2, m.param3) == (0.0, 22.0, -1.0)


def test_px4_multicopter_velocity_acceleration_yaw_rate_fields():
    (m,) = P.Px4Profile().encode(sp(a=-1.5, course=math.radians(-90.0), climb=0.5), "turn_rate", 1, 1)
    assert m.coordinate_frame == 1 and m.type_mask == 1031   # velocity + acceleration + yaw rate
    assert m.vx == pytest.approx(-8.0, abs=1e-6) and m.vy == pytest.approx(0.0, abs=1e-6)  # heading south
    assert m.vz == pytest.approx(-0.5)
    # a right turn while heading south accelerates west: NED east component -1.5, on the right of v
    assert m.afx == pytest.approx(0.0, abs=1e-6) and m.afy == pytest.approx(-1.5, abs=1e-6)
    assert m.afz == 0.0
    assert m.vx * m.afy - m.vy * m.afx > 0                     # right of the velocity
    assert m.yaw_rate == pytest.approx(1.5 / 8.0, rel=1e-6)  # right turn: positive NED yaw rate


def test_px4_multicopter_without_feed_forward_is_velocity_and_yaw_rate_only():
    (m,) = P.Px4Profile(accel_feedforward=False).encode(sp(a=-1.5, course=math.radians(-90.0)),
                                                        "turn_rate", 1, 1)
    assert m.type_mask == 1479
    assert (m.afx, m.afy, m.afz) == (0.0, 0.0, 0.0)
    assert m.vx == pytest.approx(-8.0, abs=1e-6)
    assert m.yaw_rate == pytest.approx(1.5 / 8.0, rel=1e-6)


def test_px4_fixed_wing_attitude_target_fields():
    setpoint = sp(a=-4.0, speed=20.0, heading=0.7)
    (m,) = P.Px4FixedWingProfile(cruise_thrust=0.55).encode(setpoint, "turn_rate", 1, 1)
    assert m.get_type() == "SET_ATTITUDE_TARGET" and m.type_mask == 7
    roll, _, yaw = euler_from_quaternion(m.q)
    assert roll == pytest.approx(math.atan(4.0 / G), rel=1e-6)  # right turn banks right
    assert yaw == pytest.approx(0.7, abs=1e-6)
    assert m.thrust == pytest.approx(0.55)


@pytest.mark.parametrize("name,mode", [("arducopter", "turn_rate"), ("arducopter", "heading"),
                                       ("arduplane", "turn_rate"), ("arduplane", "heading"),
                                       ("px4", "turn_rate"), ("px4_fw", "turn_rate")])
def test_a_left_turn_command_is_a_left_turn_in_every_encoding(name, mode):
    """a_P > 0 (CCW) must mean: NED yaw rate < 0, NED roll < 0, or a NED course left of the present one."""
    profile = P.get_profile(name)
    course = math.radians(10.0)
    ahead = P.GuidanceSetpoint(0, course + 0.05, course, 10.0, 2.0, 0.0, 0.0)
    (m,) = profile.encode(ahead, mode, 1, 1)
    kind = m.get_type()
    if kind == "SET_POSITION_TARGET_LOCAL_NED":
        if not m.type_mask & 2048:
            assert m.yaw_rate < 0
        if not m.type_mask & 64:
            assert m.vx * m.afy - m.vy * m.afx < 0  # acceleration to the left of the velocity
        course_ned = math.atan2(m.vy, m.vx)
        assert angle_difference(course_ned, math.pi / 2 - course) < 0  # commanded course left of measured
    elif kind == "SET_ATTITUDE_TARGET":
        assert euler_from_quaternion(m.q)[0] < 0
    else:
        present_ned = math.pi / 2 - course
        assert angle_difference(math.radians(m.param2), present_ned) < 0


def test_an_unknown_control_mode_is_refused():
    with pytest.raises(ValueError):
        P.ArduCopterProfile().encode(sp(), "attitude", 1, 1)


def test_the_messages_pack_as_mavlink2():
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=191)
    for name in P.PROFILES:
        for message in P.get_profile(name).encode(sp(), "turn_rate", 1, 1):
            buf = message.pack(mav)
            assert buf[0] == 0xFD  # MAVLink 2 start-of-frame
