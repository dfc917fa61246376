"""Shapes in the loop: the simulator, sweeps and the companion's course-rate estimate."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from companion.guidance.shapes import CourseRate, ShapeReference
from sim.cases import load_case, make_sim_config
from sim.engagement import simulate
from sim.sweep import draw_cases, load_sweep

ROOT = Path(__file__).resolve().parents[1]


def test_the_known_curvature_law_encloses_the_2_to_1_ellipse_around_the_maneuvering_target():
    case = load_case(ROOT / "configs" / "cases" / "shape-ellipse-fixed-known.toml")
    case = dataclasses.replace(case, sim=make_sim_config(0.002, 0.002, 30.0))
    res = simulate(case)
    m = res.metrics()
    assert m.settle_time_s is not None and m.settle_time_s < 15.0
    assert m.rho_rms_m < 0.3
    # rho is measured against the ellipse: r_d spans its semi-axes over a lap.
    late = res.t >= 10.0
    assert res.r_d[late].min() == pytest.approx(60.0, abs=2.0)
    assert res.r_d[late].max() == pytest.approx(120.0, abs=2.0)


def test_a_shape_sweep_draws_ellipses_in_both_frames():
    sweep = load_sweep(ROOT / "configs" / "sweeps" / "shapes.toml")
    cases, drawn = draw_cases(sweep, 40, 3)
    assert all(isinstance(c.reference, ShapeReference) for c in cases)
    ratio = drawn["shape_semi_major_m"] / drawn["shape_semi_minor_m"]
    assert np.all((ratio >= 1.0) & (ratio <= 2.0))
    assert 0 < int(np.sum(drawn["shape_course"])) < 40
    frames = {c.reference.frame for c in cases}
    assert frames == {"fixed", "course"}
    # Course frames only where the target turns slowly: |a_T| / v_T <= course_max_turn_rate_rad_s.
    for c in cases:
        if c.reference.frame == "course":
            bound = (abs(c.maneuver.constant) + sum(t.amplitude for t in c.maneuver.terms)) / \
                c.engagement.target_speed_m_s
            assert bound <= sweep.shape.course_max_turn_rate_rad_s + 1e-12
    again, _ = draw_cases(sweep, 40, 3)
    assert [c.reference for c in again] == [c.reference for c in cases]


def test_the_course_rate_follows_a_steady_turn_through_the_wrap():
    rate = CourseRate(time_constant_s=1.0)
    heading = 3.0
    for _ in range(200):  # 10 s at 20 Hz, crossing +-pi
        heading = math.remainder(heading + 0.15 * 0.05, 2.0 * math.pi)
        out = rate.step(0.05, heading, 5.0)
    assert out == pytest.approx(0.15, rel=1e-3)
    for _ in range(200):  # stopped: no course, the estimate decays to zero
        out = rate.step(0.05, 0.0, 0.0)
    assert abs(out) < 1e-3


@pytest.mark.parametrize("profile", ["arducopter", "arduplane"])
def test_the_ellipse_scenarios_and_their_companion_configs_agree(profile):
    from companion.companion_config import load_companion_config
    from sim.scenario import load_scenario

    scenario = load_scenario(ROOT / "configs" / "scenarios" / f"{profile}-ellipse.toml")
    companion = load_companion_config(ROOT / "configs" / "companion" / f"fake-{profile}-ellipse.toml")
    assert isinstance(scenario.reference, ShapeReference)
    assert companion.reference == scenario.reference
    # Vehicle-sized: the sharpest bend a / b^2 at the vehicle's speed plus the target's fits the law's limit.
    a, b = scenario.reference.profile.semi_axis_x_m, scenario.reference.profile.semi_axis_y_m
    v = companion.vehicle.speed_m_s + scenario.target.speed_m_s
    assert v**2 * a / b**2 < companion.law.a_max_m_s2
