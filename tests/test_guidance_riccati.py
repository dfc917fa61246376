"""Closed-form Riccati solution [ARE] against scipy's solver and its own residual."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.guidance.riccati import (
    RiccatiError,
    residual,
    solve_closed_form,
    solve_scipy,
    system_matrices,
)

PAPER_Q1, PAPER_Q2, PAPER_R = 1e8, 1e8, 4e4


def _relative_residual(sol, a, s, c, lam, q1, q2, r):
    res = residual(sol, a, s, c, lam, q1, q2, r)
    # Scale by the size of the terms that cancel in the equation.
    a_mat, b_mat = system_matrices(a, s, c, lam)
    p = sol.matrix()
    scale = max(np.abs(a_mat.T @ p).max(), np.abs((p @ b_mat) @ (b_mat.T @ p)).max() / r, q1, q2)
    return np.abs(res).max() / scale


def _assert_stabilising(sol, a, s, c, lam, r):
    a_mat, b_mat = system_matrices(a, s, c, lam)
    k = np.array([[sol.k_rho, sol.k_rhodot, sol.k_eta]])
    poles = np.linalg.eigvals(a_mat - b_mat @ k)
    assert np.all(poles.real < 0), f"closed loop not stable: {poles}"
    # The eta mode is not controllable; its pole stays at -Lambda.
    assert np.min(np.abs(poles + lam)) < 1e-6 * max(1.0, lam)


states = st.tuples(
    st.floats(0.0, 0.5),                                    # a = thetadot^2
    st.floats(0.01, 1.0).flatmap(lambda m: st.sampled_from([m, -m])),  # s = sin(sigma)
    st.floats(-1e3, 1e3),                                   # c = g / eta
    st.floats(1e-3, 0.1),                                   # Lambda
)


@settings(max_examples=300, deadline=None)
@given(states)
def test_the_closed_form_matches_scipy_on_random_states(state):
    a, s, c, lam = state
    closed = solve_closed_form(a, s, c, lam, PAPER_Q1, PAPER_Q2, PAPER_R)
    oracle = solve_scipy(a, s, c, lam, PAPER_Q1, PAPER_Q2, PAPER_R)
    gains = np.array([closed.k_rho, closed.k_rhodot, closed.k_eta])
    expected = np.array([oracle.k_rho, oracle.k_rhodot, oracle.k_eta])
    assert np.max(np.abs(gains - expected)) <= 1e-7 * np.max(np.abs(expected))
    assert _relative_residual(closed, a, s, c, lam, PAPER_Q1, PAPER_Q2, PAPER_R) < 1e-12
    _assert_stabilising(closed, a, s, c, lam, PAPER_R)


@settings(max_examples=200, deadline=None)
@given(
    states,
    st.floats(1e-2, 1e9),   # q1
    st.floats(0.0, 1e9),    # q2
    st.floats(1e-2, 1e6),   # R
)
def test_the_closed_form_solves_its_equation_for_any_weights(state, q1, q2, r):
    a, s, c, lam = state
    sol = solve_closed_form(a, s, c, lam, q1, q2, r)
    assert _relative_residual(sol, a, s, c, lam, q1, q2, r) < 1e-10
    _assert_stabilising(sol, a, s, c, lam, r)


@pytest.mark.parametrize(
    "a, s, c, lam",
    [
        (0.0, 1.0, 0.0, 0.01),        # double integrator, no curvature
        (0.0, 0.01, 500.0, 0.01),     # at the singularity guard
        (0.5, -1.0, -1e3, 1e-3),      # fast LOS, large curvature, slow eta
        (0.284, 1.0, 21.3, 0.1),      # case 4 steady circle
        (1e-12, 0.5, 1e-9, 0.05),     # nearly nothing to do
        (0.3, 0.999, 0.0, 0.02),      # unknown-curvature mode (c = 0)
    ],
    ids=["double-integrator", "guard", "fast-los", "case4-circle", "tiny", "unknown-curvature"],
)
def test_edge_cases_against_scipy(a, s, c, lam):
    closed = solve_closed_form(a, s, c, lam, PAPER_Q1, PAPER_Q2, PAPER_R)
    oracle = solve_scipy(a, s, c, lam, PAPER_Q1, PAPER_Q2, PAPER_R)
    np.testing.assert_allclose(closed.matrix(), oracle.matrix(), rtol=1e-6,
                               atol=1e-9 * np.abs(oracle.matrix()).max())
    _assert_stabilising(closed, a, s, c, lam, PAPER_R)


def test_the_double_integrator_gives_the_textbook_lqr_gain():
    # rho'' = u with Q = diag(q1, q2), R: K = [sqrt(q1/R), sqrt(2 sqrt(q1/R) + q2/R)].
    q1, q2, r = 4.0, 9.0, 1.0
    sol = solve_closed_form(0.0, 1.0, 0.0, 0.01, q1, q2, r)
    assert sol.k_rho == pytest.approx(2.0, rel=1e-14)
    assert sol.k_rhodot == pytest.approx(math.sqrt(4.0 + 9.0), rel=1e-14)
    assert sol.k_eta == 0.0


def test_unknown_curvature_decouples_the_auxiliary_state():
    sol = solve_closed_form(0.2, 0.7, 0.0, 0.01, PAPER_Q1, PAPER_Q2, PAPER_R)
    assert sol.p13 == 0.0 and sol.p23 == 0.0 and sol.p33 == 0.0 and sol.k_eta == 0.0


def test_the_gain_sign_follows_the_input_direction():
    plus = solve_closed_form(0.1, 0.5, 3.0, 0.01, PAPER_Q1, PAPER_Q2, PAPER_R)
    minus = solve_closed_form(0.1, -0.5, 3.0, 0.01, PAPER_Q1, PAPER_Q2, PAPER_R)
    assert plus.k_rho == -minus.k_rho and plus.k_rhodot == -minus.k_rhodot


@pytest.mark.parametrize("solver", [solve_closed_form, solve_scipy])
def test_a_zero_input_gain_is_refused_with_a_reason(solver):
    with pytest.raises(RiccatiError, match="singularity"):
        solver(0.1, 0.0, 1.0, 0.01, PAPER_Q1, PAPER_Q2, PAPER_R)


@pytest.mark.parametrize("bad", [dict(a=float("nan")), dict(c=float("inf")), dict(s=float("nan"))])
def test_non_finite_states_are_refused(bad):
    args = dict(a=0.1, s=0.5, c=1.0, lam=0.01, q1=1.0, q2=1.0, r=1.0) | bad
    with pytest.raises(RiccatiError, match="non-finite"):
        solve_closed_form(**args)


def test_bad_weights_are_refused():
    with pytest.raises(RiccatiError, match="R > 0"):
        solve_closed_form(0.1, 0.5, 1.0, 0.01, 1.0, 1.0, 0.0)
