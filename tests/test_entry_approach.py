"""The approach variant of the entry (``entry_turn = "approach"``), the twisting integral's start at
hand-over (``entry_handover_w``) and the companion's along-course speed feed-forward."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from companion.companion_config import VehicleConfig
from companion.config import ConfigError, Table, parse_law
from companion.guidance.batch import BatchEnclosingLaw
from companion.guidance.entry import ARRAY, SCALAR, approach_range_rate
from companion.guidance.law import LawParams
from companion.mavlink import profiles as P
from companion.metrics import saturated_reversals
from companion.setpoints import along_course_accel
from sim.cases import load_case
from sim.engagement import simulate
from tests.test_entry import COPTER, _copter_case

APPROACH = dataclasses.replace(COPTER, entry_turn="approach", entry_accel_fraction=1.0,
                               entry_handover_w="curvature", entry_approach_braking=0.35,
                               entry_approach_gain_per_s=3.0, entry_approach_lead_s=0.5,
                               entry_handover_m=2.0)


def test_the_approach_reference_brakes_far_out_and_is_linear_near_the_circle():
    b, k = 1.4, 3.0
    near = 1e-4
    # Slope -k/4 at the circle (a critically damped range-acceleration loop of gain k follows it).
    assert approach_range_rate(near, b, k, SCALAR) / near == pytest.approx(-k / 4.0, rel=1e-3)
    # Far out the minimum-time braking curve -sqrt(2 b rho) of a range deceleration b.
    far = 1e6
    assert approach_range_rate(far, b, k, SCALAR) / -math.sqrt(2.0 * b * far) == pytest.approx(1.0, abs=0.01)
    rho = np.linspace(-5.0, 50.0, 56)
    ref = approach_range_rate(rho, b, k, ARRAY)
    assert np.all(ref[rho <= 0.0] == 0.0)
    assert np.all(np.diff(ref[rho >= 0.0]) < 0.0)  # closes faster the farther out
    assert ref[10] == approach_range_rate(float(rho[10]), b, k, SCALAR)


@pytest.mark.parametrize("n, offset_deg", [(4, 0.0), (4, 180.0)])
def test_the_approach_settles_a_lagged_copter_sooner_without_chatter(case_path, n, offset_deg):
    case = _copter_case(load_case(case_path(n)), offset_deg, APPROACH)
    res = simulate(case)
    law = simulate(dataclasses.replace(case, law=COPTER)).metrics()
    m = res.metrics()
    assert saturated_reversals(res.t, res.a_P, res.saturated) <= 2
    assert m.settle_time_s is not None and m.settle_time_s < law.settle_time_s, (m, law)
    # Steady enclosing as good as with the law's own entry (within a quarter, plus 5 cm, under noise).
    assert m.rho_rms_m <= 1.25 * law.rho_rms_m + 0.05, (m, law)


def test_the_approach_hands_over_near_the_circle_with_w_at_the_circles_curvature(case_path):
    case = _copter_case(load_case(case_path(4)), 0.0, APPROACH)
    res = simulate(case)
    entry = res.series["entry"].astype(bool)
    w = res.w
    frozen = np.flatnonzero(entry & (w != 0.0))
    assert frozen.size > 0
    first = int(frozen[0])
    # The hand-over step set w to -l2 r_d thetadot^2 (r_d constant) with the LOS rate it measured (noisy
    # telemetry: the true rate within a tenth), which on the circle is about v_P / r_d.
    r_d, rate = res.series["r_d"][first], res.series["los_rate"][first]
    assert w[first] == pytest.approx(-APPROACH.l2 * r_d * rate ** 2, rel=0.2)
    assert w[first] == pytest.approx(-APPROACH.l2 * 8.0 ** 2 / 35.0, rel=0.3)
    # ... near the circle, not from far out as the law's own entry does.
    assert abs(res.rho[first]) <= APPROACH.entry_handover_m + 0.5
    assert np.all(w[:first] == 0.0)


@pytest.mark.parametrize("offset_deg", [12.0, 45.0, -60.0])
def test_the_approach_takes_a_first_step_that_closes_from_far_out_at_any_look_angle(case_path,
                                                                                         offset_deg):
    base = _copter_case(load_case(case_path(4)), offset_deg, APPROACH, duration_s=20.0)
    res = simulate(base)
    assert abs(math.sin(res.sigma[0])) > APPROACH.entry_enter_abs_sin  # outside the singular band
    assert res.series["entry"][0]
    law = simulate(dataclasses.replace(base, law=COPTER))
    assert not law.series["entry"][0]
    assert res.metrics().settle_time_s < law.metrics().settle_time_s


def test_the_batch_law_refuses_the_scalar_only_options():
    for change in ({"entry_turn": "approach"}, {"entry_handover_w": "curvature"}):
        params = dataclasses.replace(COPTER, **change)
        with pytest.raises(ValueError, match="scalar simulator"):
            BatchEnclosingLaw(params, 3)


def test_parse_law_reads_and_checks_the_approach_keys():
    p = parse_law(Table({"curvature": "unknown", "entry_turn": "approach", "entry_handover_w": "curvature",
                         "entry_approach_gain_per_s": 2.5, "entry_approach_braking": 0.4,
                         "entry_approach_lead_s": 0.7, "entry_handover_m": 1.5}, "law"))
    assert (p.entry_turn, p.entry_handover_w, p.entry_approach_gain_per_s, p.entry_approach_braking,
            p.entry_approach_lead_s, p.entry_handover_m) == ("approach", "curvature", 2.5, 0.4, 0.7, 1.5)
    for bad, message in (({"entry_turn": "fast"}, "entry_turn"),
                         ({"entry_approach_braking": 1.5}, "entry_approach_braking"),
                         ({"entry_approach_gain_per_s": 0.0}, "entry_approach_gain_per_s"),
                         ({"entry_approach_lead_s": -0.1}, "entry_approach_lead_s"),
                         ({"entry_handover_m": 0.0}, "entry_handover_m")):
        with pytest.raises(ConfigError, match=message):
            parse_law(Table(bad, "law"))
    assert LawParams().entry_turn == "law" and LawParams().entry_handover_w == "hold"


def test_the_speed_feed_forward_closes_the_speed_error_within_the_budget_beside_a_p():
    off = VehicleConfig()
    assert along_course_accel(off, 1.0, 2.0) == 0.0  # the default leaves the speed to the vehicle
    v = dataclasses.replace(off, speed_m_s=8.0, speed_accel_m_s2=5.0, speed_gain_per_s=1.0)
    assert along_course_accel(v, 0.0, 6.0) == pytest.approx(2.0)
    assert along_course_accel(v, 0.0, 9.0) == pytest.approx(-1.0)
    # From a hover the error asks 7 m/s^2: a_P = 3 m/s^2 leaves sqrt(25 - 9) = 4 of the 5.
    assert along_course_accel(v, 3.0, 1.0) == pytest.approx(4.0)
    assert along_course_accel(v, 6.0, 1.0) == 0.0  # the turn first
    # A jerk-limited vehicle: no more than sqrt(2 J e), what it can take back before the speed is reached.
    jerk = dataclasses.replace(v, speed_gain_per_s=2.0, speed_jerk_m_s3=2.0)
    assert along_course_accel(jerk, 0.0, 5.0) == pytest.approx(math.sqrt(2.0 * 2.0 * 3.0))
    assert along_course_accel(jerk, 0.0, 7.9) == pytest.approx(2.0 * 0.1)  # near the speed: the gain


def test_the_velocity_encoding_carries_the_along_course_acceleration():
    course = math.radians(30.0)
    base = P.GuidanceSetpoint(1000, course, course, 8.0, 2.0, 0.0, 0.0)
    with_along = base._replace(along_accel_m_s2=1.5)
    for profile in (P.ArduCopterProfile(), P.Px4Profile()):
        (m0,) = profile.encode(base, "turn_rate", 1, 1)
        (m1,) = profile.encode(with_along, "turn_rate", 1, 1)
        # Guidance course 30 deg CCW from east: the along-course unit vector is (north, east) =
        # (sin 30, cos 30); the velocity and the lateral part are unchanged.
        assert m1.afx - m0.afx == pytest.approx(1.5 * math.sin(course))
        assert m1.afy - m0.afy == pytest.approx(1.5 * math.cos(course))
        assert (m1.vx, m1.vy, m1.type_mask) == (m0.vx, m0.vy, m0.type_mask)
