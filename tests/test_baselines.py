"""The baseline laws behave as their papers say, behind the same interface as the enclosing law."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from companion.guidance.baselines import (
    FeedbackLinearisingParams,
    FeedbackLinearisingRangeLaw,
    LyapunovVectorFieldLaw,
    VectorFieldParams,
)
from companion.guidance.kinematics import relative_state_from_polar
from companion.guidance.law import EnclosingLaw
from companion.guidance.protocol import GuidanceLaw
from companion.guidance.reference import Reference, ReferenceSample
from companion.guidance.registry import LAW_NAMES, make_law
from sim.cases import load_case, make_sim_config
from sim.engagement import simulate

CASES = Path(__file__).resolve().parents[1] / "configs" / "cases"
V_P = 40.0
R_D = 75.0


def still_target_case(initial_range_m: float = 100.0, heading_deg: float = 20.0, duration_s: float = 30.0):
    case = load_case(CASES / "case4.toml")  # still target at the origin, r_d = 75 m
    engagement = dataclasses.replace(case.engagement, initial_range_m=initial_range_m,
                                     pursuer_heading_deg=heading_deg)
    return dataclasses.replace(case, engagement=engagement,
                               sim=make_sim_config(0.001, 0.001, duration_s))


def test_every_law_satisfies_the_protocol():
    for law in (EnclosingLaw(), LyapunovVectorFieldLaw(), FeedbackLinearisingRangeLaw()):
        assert isinstance(law, GuidanceLaw)
    params = load_case(CASES / "case1.toml").law
    assert [type(make_law(name, params)).__name__ for name in LAW_NAMES] == [
        "EnclosingLaw", "LyapunovVectorFieldLaw", "FeedbackLinearisingRangeLaw"]


def test_vector_field_converges_to_the_standoff_circle_clockwise_for_a_still_target():
    # Paper case 4 geometry: the pursuer starts turning clockwise about the target
    # (thetadot < 0), so "auto" picks the clockwise limit cycle.
    law = LyapunovVectorFieldLaw()
    result = simulate(still_target_case(), law=law)
    assert law.circulation == -1.0
    late = result.t >= 20.0
    assert np.max(np.abs(result.rho[late])) < 1e-3
    # Clockwise orbit: LOS rate -v/r_d, steady turn a_P = -v^2 / r_d, look angle +pi/2.
    assert result.los_rate[-1] == pytest.approx(-V_P / R_D, rel=1e-4)
    assert result.a_P[-1] == pytest.approx(-V_P**2 / R_D, rel=1e-4)
    assert result.sigma[-1] == pytest.approx(math.pi / 2, abs=1e-4)


def test_vector_field_circulation_parameter_forces_counter_clockwise():
    law = LyapunovVectorFieldLaw(VectorFieldParams(circulation="ccw"))
    result = simulate(still_target_case(), law=law)
    late = result.t >= 20.0
    assert np.max(np.abs(result.rho[late])) < 1e-3
    assert result.los_rate[-1] == pytest.approx(V_P / R_D, rel=1e-4)
    assert result.a_P[-1] == pytest.approx(V_P**2 / R_D, rel=1e-4)


def test_vector_field_lyapunov_function_decreases_once_the_heading_is_captured():
    # V = (r^2 - r_d^2)^2 is the field's Lyapunov function: with the heading on the
    # field, rdot = -v (r^2 - r_d^2) / (r^2 + r_d^2), so V never grows.
    case = still_target_case(initial_range_m=250.0, heading_deg=-60.0)
    result = simulate(case, law=LyapunovVectorFieldLaw())
    lyapunov = (result.range**2 - R_D**2) ** 2
    captured = result.t >= 5.0
    assert np.all(np.diff(lyapunov[captured]) <= 1e-9 * lyapunov[captured][:-1] + 1e-12)
    assert lyapunov[-1] < 1e-6 * lyapunov[0]


def test_vector_field_moving_target_extension_encloses_a_constant_velocity_target():
    # Paper case 2 geometry with a constant r_d: the field is built in the target frame
    # and the target velocity added, so the standoff is reached about a moving target.
    case = load_case(CASES / "case2.toml")
    case = dataclasses.replace(case, reference=Reference.constant(R_D),
                               sim=make_sim_config(0.001, 0.001, 40.0))
    result = simulate(case, law=LyapunovVectorFieldLaw())
    # From 25 m off the circle to a residual of millimetres, left by the heading loop's lag.
    assert abs(result.rho[0]) == pytest.approx(25.0)
    assert result.metrics().rho_max_m < 1e-2
    assert not np.any(result.saturated[result.t >= 5.0])


def test_vector_field_command_is_the_steady_turn_on_the_circle():
    rel = relative_state_from_polar(R_D, 0.0, math.pi / 2, 0.0, V_P, 0.0)  # on the circle, clockwise
    cmd = LyapunovVectorFieldLaw().step(0.01, rel, ReferenceSample(R_D, 0.0, 0.0))
    assert cmd.lateral_accel_m_s2 == pytest.approx(-V_P**2 / R_D, rel=1e-12)
    sdre_only = (cmd.robust_accel_m_s2, cmd.sliding_surface_m_s, cmd.twisting_integral_m_s2, cmd.aux_state)
    assert sdre_only == (0.0, 0.0, 0.0, 0.0)
    assert cmd.nominal_accel_m_s2 == cmd.lateral_accel_m_s2 and not cmd.saturated and not cmd.singular


def test_feedback_linearising_law_holds_the_circle_with_the_v2_over_r_turn():
    # Start on the circle, tangential, clockwise: a_P = -v^2 / r_d and rho stays 0.
    result = simulate(still_target_case(initial_range_m=R_D, heading_deg=90.0, duration_s=20.0),
                      law=FeedbackLinearisingRangeLaw())
    assert np.max(np.abs(result.rho)) < 1e-9
    assert np.max(np.abs(result.a_P + V_P**2 / R_D)) < 1e-9


def test_feedback_linearising_law_imposes_the_second_order_error_dynamics():
    # From 5 m outside the circle, tangential: rho'' + 2 zeta w rho' + w^2 rho = 0 while
    # unsaturated, so rho(t) follows the analytic damped response.
    params = FeedbackLinearisingParams(omega_n_rad_s=1.5, zeta=0.9)
    result = simulate(still_target_case(initial_range_m=R_D + 5.0, heading_deg=90.0, duration_s=8.0),
                      law=FeedbackLinearisingRangeLaw(params))
    assert not np.any(result.saturated) and not np.any(result.singular)
    w, z, t = params.omega_n_rad_s, params.zeta, result.t
    wd = w * math.sqrt(1.0 - z * z)
    expected = 5.0 * np.exp(-z * w * t) * (np.cos(wd * t) + z * w / wd * np.sin(wd * t))
    # The 1 ms zero-order hold of the command is the only departure from the ideal response.
    assert np.max(np.abs(result.rho - expected)) < 5e-3
    assert abs(result.rho[-1]) < 2e-3


def test_feedback_linearising_law_reports_clamp_and_saturation():
    law = FeedbackLinearisingRangeLaw()
    rel = relative_state_from_polar(150.0, 0.0, 0.0, 0.0, V_P, 0.0)  # flying straight at the target
    cmd = law.step(0.01, rel, ReferenceSample(R_D, 0.0, 0.0))
    assert cmd.singular and cmd.saturated
    assert cmd.lateral_accel_m_s2 == pytest.approx(-98.1)
    # rho = 75 m, rhodot = -40 m/s, thetadot = 0, sin(sigma) clamped from 0 to +0.02.
    kp, kd = 1.5**2, 2.0 * 0.9 * 1.5
    assert cmd.nominal_accel_m_s2 == pytest.approx(-(kp * 75.0 + kd * -40.0) / 0.02, rel=1e-12)


@pytest.mark.parametrize("kwargs", [{"heading_gain_rad_s": 0.0}, {"a_max_m_s2": -1.0},
                                    {"circulation": "sideways"}, {"heading_gain_rad_s": math.inf}])
def test_vector_field_params_are_validated(kwargs):
    with pytest.raises(ValueError):
        VectorFieldParams(**kwargs)


@pytest.mark.parametrize("kwargs", [{"omega_n_rad_s": 0.0}, {"zeta": -0.5}, {"min_abs_sin_look": 1.0}])
def test_feedback_linearising_params_are_validated(kwargs):
    with pytest.raises(ValueError):
        FeedbackLinearisingParams(**kwargs)


def test_registry_rejects_unknown_names_and_parameters():
    params = load_case(CASES / "case1.toml").law
    with pytest.raises(ValueError, match="unknown law"):
        make_law("pure-pursuit", params)
    with pytest.raises(ValueError, match="heading_gain"):
        make_law("lyapunov-vf", params, {"heading_gian": 1.0})
    assert make_law("fblin-pd", params, {"zeta": 0.7}).params.a_max_m_s2 == params.a_max_m_s2


def test_enclose_sim_flies_a_baseline(capsys):
    import json

    from enclose.cli import main

    assert main(["sim", str(CASES / "case4.toml"), "--law", "fblin-pd", "--sim-seconds", "20", "--json"]) == 0
    metrics = json.loads(capsys.readouterr().out)
    assert metrics["final_aP_mps2"] == pytest.approx(-V_P**2 / R_D, rel=1e-6)
    assert main(["sim", str(CASES / "case4.toml"), "--law", "bang-bang"]) == 2
    assert "--law must be one of sdre-ismc, lyapunov-vf, fblin-pd" in capsys.readouterr().err
