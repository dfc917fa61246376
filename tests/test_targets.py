"""Target sources (only the configured one, honouring its flags), the velocity filter, the vehicle clock."""

from __future__ import annotations

import math

import pytest

from companion.mavlink import units
from companion.mavlink.geodesy import GeodeticPoint, LocalFrame
from companion.mavlink.messages import Received, as_received_from, mavlink2
from companion.mavlink.targets import (
    AlphaBetaFilter,
    TargetSourceConfig,
    TargetTracker,
    VehicleClock,
    decode_target,
)

ORIGIN = GeodeticPoint(-35.363261, 149.165230, 584.0)
FRAME = LocalFrame(ORIGIN)


def latlon(east, north):
    p = FRAME.to_geodetic(east, north, 0.0)
    return units.deg_to_deg_e7(p.lat_deg), units.deg_to_deg_e7(p.lon_deg)


def gpi(east, north, vn=0.0, ve=0.0, system=2):
    lat, lon = latlon(east, north)
    m = mavlink2.MAVLink_global_position_int_message(0, lat, lon, 584000, 0, units.m_s_to_cm_s(vn),
                                                     units.m_s_to_cm_s(ve), 0, 0)
    return as_received_from(m, system, 1)


def follow(east, north, caps, vel=(1.0, 2.0, 0.0), system=2):
    lat, lon = latlon(east, north)
    m = mavlink2.MAVLink_follow_target_message(0, caps, lat, lon, 584.0, list(vel), [0.0] * 3,
                                               [1.0, 0.0, 0.0, 0.0], [0.0] * 3, [0.0] * 3, 0)
    return as_received_from(m, system, 1)


def adsb(east, north, flags, icao=0xABCDEF, heading_cdeg=9000, speed_cm_s=500):
    lat, lon = latlon(east, north)
    m = mavlink2.MAVLink_adsb_vehicle_message(icao, lat, lon, 0, 584000, heading_cdeg, speed_cm_s, 0, b"TGT",
                                              0, 1, flags, 0)
    return as_received_from(m, 1, 1)


def test_global_position_int_of_the_configured_system_only():
    cfg = TargetSourceConfig("global_position_int", system_id=2)
    geo = decode_target(gpi(10, 20, vn=1.0, ve=-2.0), cfg)
    assert geo.velocity_ned == pytest.approx((1.0, -2.0))
    assert decode_target(gpi(10, 20, system=3), cfg) is None
    assert decode_target(follow(10, 20, 3), cfg) is None  # not the configured kind


def test_follow_target_honours_est_capabilities():
    cfg = TargetSourceConfig("follow_target", system_id=2)
    assert decode_target(follow(0, 0, caps=0b10), cfg) is None           # no POS bit: unusable
    assert decode_target(follow(0, 0, caps=0b01), cfg).velocity_ned is None  # POS only: estimate velocity
    assert decode_target(follow(0, 0, caps=0b11), cfg).velocity_ned == pytest.approx((1.0, 2.0))


def test_adsb_honours_icao_and_validity_flags():
    cfg = TargetSourceConfig("adsb", icao_address=0xABCDEF)
    coords, heading, velocity = 1, 4, 8
    assert decode_target(adsb(0, 0, flags=heading | velocity), cfg) is None           # no valid coordinates
    assert decode_target(adsb(0, 0, flags=coords | heading | velocity, icao=0x123), cfg) is None
    assert decode_target(adsb(0, 0, flags=coords | heading), cfg).velocity_ned is None  # speed not valid
    geo = decode_target(adsb(0, 0, flags=coords | heading | velocity, heading_cdeg=9000, speed_cm_s=500), cfg)
    assert geo.velocity_ned == pytest.approx((0.0, 5.0), abs=1e-9)  # course 90 deg = east


def test_a_fix_at_lat_lon_zero_is_dropped():
    cfg = TargetSourceConfig("global_position_int", system_id=2)
    m = as_received_from(mavlink2.MAVLink_global_position_int_message(0, 0, 0, 0, 0, 0, 0, 0, 0), 2, 1)
    assert decode_target(m, cfg) is None


def test_alpha_beta_filter_tracks_a_constant_velocity_without_bias():
    f = AlphaBetaFilter(0.5)
    for k in range(60):
        t = 0.1 * k
        f.update(t, 3.0 * t + 5.0, -1.0 * t)
    _, x, y, vx, vy = f.state()
    assert (vx, vy) == pytest.approx((3.0, -1.0), abs=1e-6)
    assert x == pytest.approx(3.0 * 5.9 + 5.0, abs=1e-6)


def test_alpha_beta_filter_lag_under_acceleration_is_as_documented():
    theta, T, a = 0.5, 0.1, 0.8
    f = AlphaBetaFilter(theta)
    for k in range(400):
        t = T * k
        f.update(t, 0.5 * a * t * t, 0.0)
    _, _, _, vx, _ = f.state()
    alpha, beta = 1 - theta ** 2, (1 - theta) ** 2
    lag_s = T * (alpha - beta / 2) / beta
    assert lag_s == pytest.approx(0.25)
    assert a * (T * 399) - vx == pytest.approx(a * lag_s, rel=1e-3)


def test_alpha_beta_filter_restarts_after_a_gap():
    f = AlphaBetaFilter(0.5, reset_gap_s=1.0)
    for k in range(10):
        f.update(0.1 * k, 1.0 * k, 0.0)
    f.update(5.0, 100.0, 0.0)
    assert not f.ready


def test_vehicle_clock_interpolates_at_the_measured_speedup():
    c = VehicleClock(max_interpolation_s=0.5)
    for k in range(50):
        c.observe(0.05 * k * 10, 0.05 * k)  # vehicle runs 10x faster than the host
    t = c.at(0.05 * 49 + 0.01)
    assert t == pytest.approx(0.05 * 49 * 10 + 0.1, rel=1e-3)
    assert c.at(100.0) == pytest.approx(0.05 * 49 * 10 + 0.5)         # capped
    assert c.at(100.0, capped=False) > 100.0


def test_tracker_uses_vehicle_time_and_extrapolates_with_the_velocity():
    tr = TargetTracker(TargetSourceConfig("global_position_int", system_id=2), FRAME)
    fix = tr.handle(Received(gpi(10.0, 20.0, vn=2.0, ve=1.0), 0.0, "vehicle"), t_vehicle_s=7.0)
    assert fix.t_s == 7.0 and fix.x_m == pytest.approx(10.0, abs=0.02)
    s = tr.state_at(7.5)
    assert (s.x_m, s.y_m) == pytest.approx((10.5, 21.0), abs=0.02)
    assert s.speed_m_s == pytest.approx(math.hypot(2.0, 1.0), rel=1e-6)
    assert tr.age_s(7.5) == pytest.approx(0.5)


def test_tracker_estimates_velocity_when_the_source_gives_none():
    tr = TargetTracker(TargetSourceConfig("follow_target", system_id=2), FRAME)
    for k in range(30):
        tr.handle(Received(follow(2.0 * 0.1 * k, 0.0, caps=0b01), 0.0, "vehicle"), t_vehicle_s=0.1 * k)
    s = tr.state_at(2.9)
    assert s.speed_m_s == pytest.approx(2.0, rel=1e-2)
    assert s.heading_rad == pytest.approx(0.0, abs=1e-2)


def test_tracker_listens_only_on_its_link():
    tr = TargetTracker(TargetSourceConfig("global_position_int", system_id=2, link="target"), FRAME)
    assert tr.handle(Received(gpi(0, 0), 0.0, "vehicle"), 1.0) is None
    assert tr.handle(Received(gpi(0, 0), 0.0, "target"), 1.0) is not None


def test_tracker_stamps_a_fix_latency_s_before_its_receipt_and_predicts_it_forward():
    cfg = TargetSourceConfig("global_position_int", system_id=2, latency_s=0.3)
    tr = TargetTracker(cfg, FRAME)
    fix = tr.handle(Received(gpi(10.0, 20.0, vn=0.0, ve=2.0), 0.0, "vehicle"), t_vehicle_s=7.0)
    assert fix.t_s == pytest.approx(6.7)
    assert tr.age_s(7.0) == pytest.approx(0.3)  # the newest information is 0.3 s old on arrival
    s = tr.state_at(7.0)
    assert (s.x_m, s.y_m) == pytest.approx((10.6, 20.0), abs=0.02)  # moved on by 2 m/s x 0.3 s
    with pytest.raises(ValueError, match="latency_s"):
        TargetSourceConfig(latency_s=-0.1)


def test_tracker_age_counts_only_fixes_the_estimator_accepted():
    tr = TargetTracker(TargetSourceConfig("global_position_int", system_id=2), FRAME)
    for k in range(10):
        tr.handle(Received(gpi(0.2 * k, 0.0, ve=2.0), 0.0, "vehicle"), t_vehicle_s=0.1 * k)
    assert tr.age_s(0.9) == pytest.approx(0.0)
    tr.handle(Received(gpi(5_000.0, 0.0, ve=2.0), 0.0, "vehicle"), t_vehicle_s=1.0)
    assert tr.last_update.outcome == "rejected" and tr.last_fix.x_m == pytest.approx(5_000.0, abs=0.1)
    assert tr.age_s(1.0) == pytest.approx(0.1)
    assert tr.state_at(1.0).x_m == pytest.approx(2.0, abs=0.05)


def test_tracker_reset_forgets_the_estimate():
    tr = TargetTracker(TargetSourceConfig("global_position_int", system_id=2), FRAME)
    tr.handle(Received(gpi(1.0, 2.0, ve=2.0), 0.0, "vehicle"), t_vehicle_s=50.0)
    assert tr.state_at(50.0) is not None
    tr.reset()
    assert tr.state_at(0.1) is None and tr.age_s(0.1) == math.inf and tr.last_update is None
