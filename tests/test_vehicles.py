"""Vehicle response models: lags, limits and the coordinated-turn relation."""

from __future__ import annotations

import math

import pytest

from companion.config import ConfigError, Table
from sim.vehicles import (
    GRAVITY_M_S2,
    CopterModel,
    CopterParams,
    PlaneModel,
    PlaneParams,
    parse_copter_params,
    parse_plane_params,
)

DT = 0.01


def run(model, seconds: float) -> None:
    for _ in range(int(round(seconds / DT))):
        model.step(DT)


def test_bank_first_order_lag_time_constant():
    p = PlaneParams(bank_lag_s=0.6, roll_limit_deg=45.0)
    plane = PlaneModel(p, 0.0, 0.0, 100.0, 0.0, 22.0)
    plane.command_bank(math.radians(20.0))
    run(plane, 0.6)
    # one time constant: 1 - 1/e of the step
    assert plane.bank / math.radians(20.0) == pytest.approx(1.0 - math.exp(-1.0), abs=0.01)
    run(plane, 4.0)
    assert plane.bank == pytest.approx(math.radians(20.0), abs=1e-3)


def test_roll_limit_clips_the_demand_and_counts_as_saturated():
    plane = PlaneModel(PlaneParams(roll_limit_deg=45.0), 0.0, 0.0, 100.0, 0.0, 22.0)
    plane.command_bank(math.radians(70.0))
    run(plane, 6.0)
    assert plane.bank == pytest.approx(math.radians(45.0), abs=1e-3)
    assert plane.saturated
    plane.command_bank(math.radians(30.0))
    plane.step(DT)
    assert not plane.saturated


def test_lateral_accel_is_g_tan_bank_and_turn_rate_matches():
    v = 22.0
    plane = PlaneModel(PlaneParams(), 0.0, 0.0, 100.0, 0.0, v)
    plane.command_bank(math.radians(30.0))
    run(plane, 5.0)
    assert plane.lateral_accel == pytest.approx(-GRAVITY_M_S2 * math.tan(plane.bank), rel=1e-9)
    psi0 = plane.heading
    run(plane, 1.0)
    rate = math.remainder(plane.heading - psi0, 2 * math.pi) / 1.0
    assert rate == pytest.approx(GRAVITY_M_S2 * math.tan(math.radians(30.0)) / v, rel=1e-3)
    assert rate > 0  # right bank: clockwise, NED heading increases; lateral accel (CCW positive) < 0


def test_guided_heading_loop_gain_and_accel_limit():
    p = PlaneParams(guided_p=0.873, roll_limit_deg=65.0, bank_lag_s=0.6)
    plane = PlaneModel(p, 0.0, 0.0, 100.0, 0.0, 22.0)
    plane.command_course(math.radians(10.0), max_lateral_accel_m_s2=100.0)
    plane.step(DT)
    assert plane.bank_demand == pytest.approx(0.873 * math.radians(10.0), rel=1e-3)
    plane.command_course(math.radians(90.0), max_lateral_accel_m_s2=3.0)
    plane.step(DT)
    assert plane.bank_demand == pytest.approx(math.atan(3.0 / GRAVITY_M_S2), rel=1e-6)
    run(plane, 30.0)
    assert math.degrees(plane.heading) == pytest.approx(90.0, abs=0.5)


def test_plane_loiter_circles_clockwise_at_the_loiter_radius():
    p = PlaneParams(loiter_radius_m=60.0, roll_limit_deg=65.0)
    plane = PlaneModel(p, 0.0, 0.0, 100.0, 0.0, 22.0)
    plane.command_loiter()
    run(plane, 10.0)
    expected = math.atan(22.0**2 / (GRAVITY_M_S2 * 60.0))
    assert plane.bank == pytest.approx(expected, abs=1e-3)


def test_copter_velocity_lag_and_accel_limit():
    p = CopterParams(velocity_lag_s=0.5, accel_limit_m_s2=3.0)
    c = CopterModel(p, 0.0, 0.0, 20.0, 0.0, 0.0)
    c.command_velocity(1.0, 0.0)  # small step: linear first-order response
    run(c, 0.5)
    assert c.vn == pytest.approx(1.0 - math.exp(-1.0), abs=0.02)
    c2 = CopterModel(p, 0.0, 0.0, 20.0, 0.0, 0.0)
    c2.command_velocity(10.0, 0.0)  # large step: the acceleration limit binds
    c2.step(DT)
    assert c2.saturated and math.hypot(c2.an, c2.ae) == pytest.approx(3.0)
    run(c2, 1.0)
    assert c2.vn == pytest.approx(3.0 * 1.01, abs=0.05)


def test_copter_jerk_limit_ramps_the_acceleration():
    p = CopterParams(velocity_lag_s=0.5, accel_limit_m_s2=5.0, jerk_limit_m_s3=5.0)
    c = CopterModel(p, 0.0, 0.0, 20.0, 0.0, 0.0)
    c.command_velocity(0.0, 0.0, an=0.0, ae=2.0)
    run(c, 0.2)
    assert c.ae == pytest.approx(1.0, abs=0.06)  # 5 m/s^3 x 0.2 s


def test_copter_feed_forward_turn_is_flown_and_left_is_ccw():
    p = CopterParams(velocity_lag_s=0.5, accel_limit_m_s2=5.0)
    v = 6.0
    c = CopterModel(p, 0.0, 0.0, 20.0, 0.0, v)  # flying north
    for _ in range(300):
        psi = math.atan2(c.ve, c.vn)
        a = 2.0  # to the left (counter-clockwise)
        c.command_velocity(v * math.cos(psi), v * math.sin(psi), an=a * math.sin(psi), ae=-a * math.cos(psi))
        c.step(DT)
    assert c.lateral_accel == pytest.approx(2.0, abs=0.05)
    assert math.atan2(c.ve, c.vn) < -math.radians(20)  # NED course decreased: a left turn


def test_copter_hold_stops():
    c = CopterModel(CopterParams(), 0.0, 0.0, 20.0, 0.0, 5.0)
    c.command_hold()
    run(c, 15.0)
    assert c.ground_speed_m_s < 0.05


def test_parameter_validation_names_the_key():
    with pytest.raises(ConfigError, match="roll_limit_deg"):
        parse_plane_params(Table({"roll_limit_deg": 90.0}, "vehicle"))
    with pytest.raises(ConfigError, match="velocity_lag_s"):
        parse_copter_params(Table({"velocity_lag_s": -1.0}, "vehicle"))


def test_models_are_deterministic():
    def fly():
        c = CopterModel(CopterParams(jerk_limit_m_s3=5.0), 0.0, 0.0, 20.0, 0.3, 2.0)
        p = PlaneModel(PlaneParams(), 0.0, 0.0, 100.0, 0.3, 22.0)
        for k in range(500):
            c.command_velocity(3.0 * math.cos(0.01 * k), 3.0 * math.sin(0.01 * k), an=0.5, ae=-0.2)
            p.command_bank(0.3 * math.sin(0.02 * k))
            c.step(DT)
            p.step(DT)
        return (c.north, c.east, c.vn, c.ve, c.yaw, p.north, p.east, p.heading, p.bank)

    assert fly() == fly()


# ----- the identified structure: delays, turn coordination, roll rate, PID velocity loop, braking -----

def test_bank_demand_arrives_after_the_delay():
    plane = PlaneModel(PlaneParams(bank_lag_s=0.02, bank_delay_s=0.2, roll_limit_deg=65.0), 0, 0, 100, 0, 22)
    plane.command_bank(math.radians(20.0))
    run(plane, 0.19)
    assert abs(plane.bank) < 1e-9
    run(plane, 0.2)
    assert math.degrees(plane.bank) == pytest.approx(20.0, abs=0.1)


def test_turn_coordination_scales_the_turn():
    p = PlaneParams(bank_lag_s=0.05, turn_coordination=0.74, roll_limit_deg=65.0)
    plane = PlaneModel(p, 0.0, 0.0, 100.0, 0.0, 22.0)
    plane.command_bank(math.radians(30.0))
    run(plane, 2.0)
    assert plane.lateral_accel == pytest.approx(-0.74 * GRAVITY_M_S2 * math.tan(math.radians(30.0)), rel=1e-6)
    assert plane.yaw_rate * plane.airspeed == pytest.approx(-plane.lateral_accel, rel=1e-6)


def test_roll_rate_limit_slows_a_reversal():
    p = PlaneParams(bank_lag_s=0.02, roll_rate_limit_deg_s=90.0, roll_limit_deg=65.0)
    plane = PlaneModel(p, 0.0, 0.0, 100.0, 0.0, 22.0)
    plane.bank = math.radians(-45.0)
    plane.command_bank(math.radians(45.0))
    run(plane, 0.5)
    assert math.degrees(plane.bank) == pytest.approx(0.0, abs=1.0)  # 45 deg in 0.5 s at 90 deg/s
    run(plane, 0.6)
    assert math.degrees(plane.bank) == pytest.approx(45.0, abs=1.0)


def test_eas2tas_scales_a_demanded_airspeed():
    plane = PlaneModel(PlaneParams(eas2tas=1.06), 0.0, 0.0, 100.0, 0.0, 22.0)
    plane.command_airspeed(22.0)
    assert plane.airspeed_sp == pytest.approx(23.32)


def test_copter_acceleration_delay_and_lag():
    p = CopterParams(velocity_lag_s=1.5, accel_delay_s=0.1, accel_lag_s=0.05, accel_limit_m_s2=5.0)
    copter = CopterModel(p, 0.0, 0.0, 20.0, 0.0, 5.0)
    copter.command_velocity(5.0, 0.0, None, 0.0, 1.0)  # 1 m/s^2 east, feed-forward
    run(copter, 0.09)
    assert abs(copter.ae) < 1e-9
    run(copter, 0.06)  # 0.05 s into the response: 1 - e^-1 of the lag
    assert copter.ae == pytest.approx(1.0 - math.exp(-1.0), abs=0.05)


def test_pid_loop_holds_the_speed_against_drag_with_a_deficit():
    p = CopterParams(velocity_lag_s=0.46, velocity_i_per_s2=0.47, velocity_d_s=0.2, drag_per_s=0.39,
                     accel_limit_m_s2=5.0)
    copter = CopterModel(p, 0.0, 0.0, 20.0, 0.0, 0.0)
    copter.command_velocity(8.0, 0.0)
    run(copter, 5.0)
    early = copter.vn
    run(copter, 60.0)
    assert early < 7.6  # the drag holds it back until the integrator has grown
    assert copter.vn == pytest.approx(8.0, abs=0.1)  # the integral removes the error in a straight line
    assert copter.vel_int_n == pytest.approx(0.39 * 8.0, rel=0.05)


def test_drag_beyond_the_acceleration_limit_caps_the_speed():
    p = CopterParams(velocity_lag_s=0.46, velocity_i_per_s2=0.47, velocity_d_s=0.2, drag_per_s=0.39,
                     accel_limit_m_s2=3.0)
    copter = CopterModel(p, 0.0, 0.0, 20.0, 0.0, 0.0)
    copter.command_velocity(8.0, 0.0)
    run(copter, 60.0)
    assert copter.vn == pytest.approx(3.0 / 0.39, rel=0.01) and copter.saturated


def test_brake_stops_at_the_brake_acceleration():
    p = CopterParams(velocity_lag_s=1.5, jerk_limit_m_s3=5.0, brake_accel_m_s2=2.5)
    copter = CopterModel(p, 0.0, 0.0, 20.0, 0.0, 5.0)
    copter.command_velocity(5.0, 0.0)
    run(copter, 1.0)
    copter.command_brake()
    run(copter, 3.5)
    assert abs(copter.vn) < 0.1 and abs(copter.ve) < 1e-6


@pytest.mark.parametrize(("key", "value"), [("bank_delay_s", -0.1), ("turn_coordination", 1.5),
                                            ("roll_rate_limit_deg_s", -1.0), ("eas2tas", 2.0)])
def test_plane_identified_keys_are_checked(key, value):
    with pytest.raises(ConfigError, match=key):
        parse_plane_params(Table({key: value}, "scenario.toml [vehicle]"))


@pytest.mark.parametrize(("key", "value"), [("accel_delay_s", -0.1), ("accel_lag_s", 9.0),
                                            ("drag_per_s", -1.0), ("velocity_i_per_s2", -0.4)])
def test_copter_identified_keys_are_checked(key, value):
    with pytest.raises(ConfigError, match=key):
        parse_copter_params(Table({key: value}, "scenario.toml [vehicle]"))
