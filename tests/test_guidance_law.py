"""The enclosing law object: nominal input, manifold, guards, anti-windup, errors."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from companion.guidance.kinematics import relative_state_from_polar
from companion.guidance.law import EnclosingLaw, GuidanceError, LawParams
from companion.guidance.reference import Reference, ReferenceSample
from companion.guidance.riccati import RiccatiError, solve_closed_form
from sim.cases import load_case
from sim.engagement import simulate

REF75 = Reference.constant(75.0).at(0.0)


def test_the_first_step_anchors_the_manifold_at_zero():
    law = EnclosingLaw()
    cmd = law.step(0.001, relative_state_from_polar(90.0, 0.2, 1.5, 0.3, 40.0, 20.0), REF75)
    assert cmd.sliding_surface_m_s == 0.0 and cmd.twisting_integral_m_s2 == 0.0
    assert cmd.robust_accel_m_s2 == 0.0
    assert cmd.range_error_m == pytest.approx(15.0)


def test_the_nominal_input_is_the_sdre_feedback():
    params = LawParams(a_max_m_s2=1e9)
    rel = relative_state_from_polar(80.0, 0.1, 1.7, 0.9, 40.0, 20.0)
    ref = ReferenceSample(75.0, 1.0, -2.0)
    cmd = EnclosingLaw(params).step(0.001, rel, ref)
    a = rel.los_rate_rad_s**2
    g = ref.r_d_m * a - ref.r_d_ddot_m_s2
    sol = solve_closed_form(a, math.sin(rel.look_angle_rad), g / params.eta0, params.lam,
                            params.q1, params.q2, params.r_weight)
    rho, rhodot = rel.range_m - 75.0, rel.range_rate_m_s - 1.0
    expected = -(math.sin(rel.look_angle_rad) / params.r_weight) * (
        sol.p12 * rho + sol.p22 * rhodot + sol.p23 * params.eta0)
    assert cmd.nominal_accel_m_s2 == pytest.approx(expected, rel=1e-12)
    assert cmd.lateral_accel_m_s2 == cmd.nominal_accel_m_s2


def test_the_command_saturates_with_its_sign():
    law = EnclosingLaw(LawParams(a_max_m_s2=5.0))
    cmd = law.step(0.001, relative_state_from_polar(150.0, 0.0, 1.2, 0.0, 40.0, 0.0), REF75)
    assert cmd.saturated and abs(cmd.lateral_accel_m_s2) == 5.0
    assert math.copysign(1.0, cmd.lateral_accel_m_s2) == math.copysign(1.0, cmd.nominal_accel_m_s2)


def test_the_singularity_guard_keeps_the_command_finite_at_zero_look_angle():
    # The guard alone, as the paper writes the law: the clamped gains saturate the command.
    law = EnclosingLaw(LawParams(entry_mode="off"))
    cmd = law.step(0.001, relative_state_from_polar(100.0, 0.0, 0.0, 0.0, 40.0, 0.0), REF75)
    assert cmd.singular and math.isfinite(cmd.lateral_accel_m_s2) and not cmd.entry
    assert abs(cmd.lateral_accel_m_s2) == pytest.approx(98.1)
    # With the entry phase (the default) the same state gives the bounded entry turn.
    cmd = EnclosingLaw().step(0.001, relative_state_from_polar(100.0, 0.0, 0.0, 0.0, 40.0, 0.0), REF75)
    # It turns out as hard as the law asks within half the limit, in the sense held for the phase.
    assert cmd.singular and cmd.entry and abs(cmd.lateral_accel_m_s2) == pytest.approx(0.5 * 98.1)


@pytest.mark.parametrize("field", ["range_m", "los_rate_rad_s", "range_rate_m_s"])
def test_non_finite_telemetry_is_refused(field):
    rel = relative_state_from_polar(90.0, 0.2, 1.5, 0.3, 40.0, 20.0)._replace(**{field: float("nan")})
    with pytest.raises(GuidanceError, match="non-finite"):
        EnclosingLaw().step(0.001, rel, REF75)


def test_a_non_positive_step_is_refused_after_the_first():
    law = EnclosingLaw()
    rel = relative_state_from_polar(90.0, 0.2, 1.5, 0.3, 40.0, 20.0)
    law.step(0.001, rel, REF75)
    with pytest.raises(GuidanceError, match="dt must be positive"):
        law.step(0.0, rel, REF75)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(l2=0.0), "l2 must be non-zero"),
        (dict(beta=1.5), "beta must be in"),
        (dict(r_weight=-1.0), "R"),
        (dict(curvature="maybe"), "curvature"),
        (dict(riccati="lapack"), "riccati must be one of"),
        (dict(alpha1=float("nan")), "finite"),
    ],
)
def test_bad_parameters_are_refused_with_a_reason(kwargs, message):
    with pytest.raises(ValueError, match=message):
        LawParams(**kwargs)


def test_a_solver_failure_holds_the_last_gains_and_says_so():
    law = EnclosingLaw()
    rel = relative_state_from_polar(90.0, 0.2, 1.5, 0.3, 40.0, 20.0)
    first = law.step(0.001, rel, REF75)

    def failing(*args):
        raise RiccatiError("simulated failure")

    law._solve = failing
    second = law.step(0.001, rel, REF75)
    assert second.solver_fallback and not first.solver_fallback
    assert second.nominal_accel_m_s2 == pytest.approx(first.nominal_accel_m_s2, rel=1e-6)
    fresh = EnclosingLaw()
    fresh._solve = failing
    with pytest.raises(GuidanceError, match="no Riccati solution at the first step"):
        fresh.step(0.001, rel, REF75)


def test_the_manifold_measures_only_the_disturbance(case_path):
    """Fact 3: S' = l2 (sin(sigma) a_Pd - a_T sin(gamma_T - theta)) while unsaturated."""
    case = load_case(case_path(3))
    res = simulate(case, duration_s=20.0)
    theta = np.arctan2(res.target_y - res.pursuer_y, res.target_x - res.pursuer_x)
    h = -res.a_T * np.sin(res.target_heading - theta)
    s = np.sin(res.sigma)
    dt = res.t[1] - res.t[0]
    # Over each control interval the held a_Pd of its start acts (zero-order hold).
    increments = dt * (0.5 * (s[1:] + s[:-1]) * res.a_Pd[:-1] + 0.5 * (h[1:] + h[:-1]))
    predicted = np.concatenate([[0.0], np.cumsum(increments)])
    assert not res.saturated.any()
    # What remains is the trapezoidal quadrature error of the drift terms (second order in dt).
    assert np.max(np.abs(res.S - predicted)) < 2e-5
    # The super-twisting term really works: S stays near zero although h does not.
    assert np.max(np.abs(h)) > 1.0
    assert np.max(np.abs(res.S)) < 0.05


@pytest.mark.slow
def test_the_measured_drift_mode_leaves_only_the_maneuver_to_the_twisting_term(case_path):
    """Case 4 (still target): the turn v_P^2 / r_d is the feed-forward's, not w's; case 3: S measures a_T."""
    case = load_case(case_path(4))
    unknown = simulate(dataclasses.replace(case, law=dataclasses.replace(case.law, curvature="unknown")),
                       duration_s=20.0)
    measured = simulate(dataclasses.replace(case, law=dataclasses.replace(case.law, curvature="measured")),
                        duration_s=20.0)
    turn = case.engagement.pursuer_speed_m_s ** 2 / 75.0  # 21.3 m/s^2
    for res in (unknown, measured):
        assert abs(res.a_P[-1]) == pytest.approx(turn, rel=0.01)
        assert np.all(res.a_P == np.clip(res.a_Pn + res.a_Pd, -98.1, 98.1))
    # Unknown curvature: the twisting integral has learnt the turn; measured: the nominal carries it.
    assert abs(unknown.w[-1]) == pytest.approx(turn, rel=0.02)
    assert abs(measured.w[-1]) < 0.01 * turn and abs(measured.a_Pn[-1]) == pytest.approx(turn, rel=0.01)
    # With a maneuvering target, S' = l2 (sin(sigma) a_Pd + H2) as in fact 3: the drift is modelled.
    case = load_case(case_path(3))
    res = simulate(dataclasses.replace(case, law=dataclasses.replace(case.law, curvature="measured")),
                   duration_s=20.0)
    theta = np.arctan2(res.target_y - res.pursuer_y, res.target_x - res.pursuer_x)
    h = -res.a_T * np.sin(res.target_heading - theta)
    s = np.sin(res.sigma)
    dt = res.t[1] - res.t[0]
    free = ~res.saturated[:-1].astype(bool)
    increments = np.where(free, dt * (0.5 * (s[1:] + s[:-1]) * res.a_Pd[:-1] + 0.5 * (h[1:] + h[:-1])), 0.0)
    predicted = np.concatenate([[0.0], np.cumsum(increments)])
    assert np.max(np.abs(res.S - predicted)) < 1e-3
    assert np.max(np.abs(h)) > 1.0 and np.max(np.abs(res.S[res.t > 2.0])) < 0.05


def test_freeze_anti_windup_holds_s_and_w_while_saturated(case_path):
    case = load_case(case_path(1))
    frozen = simulate(case, duration_s=3.0)
    sat = frozen.saturated.astype(bool)
    assert sat[:50].all(), "case 1 is expected to start saturated"
    held = np.flatnonzero(sat[:-1])
    assert np.all(frozen.S[held + 1] == frozen.S[held])
    assert np.all(frozen.w[held + 1] == frozen.w[held])
    raw = simulate(dataclasses.replace(case, law=dataclasses.replace(case.law, anti_windup="none")),
                   duration_s=3.0)
    # Without anti-windup the clipped command winds the manifold up.
    assert np.max(np.abs(raw.S)) > 100 * np.max(np.abs(frozen.S))


@pytest.mark.slow
def test_both_backends_command_the_same(case_path):
    case = load_case(case_path(3))
    closed = simulate(case, duration_s=0.5)
    scipy = simulate(dataclasses.replace(case, law=dataclasses.replace(case.law, riccati="scipy")),
                     duration_s=0.5)
    np.testing.assert_allclose(closed.a_P, scipy.a_P, rtol=1e-6, atol=1e-9)
