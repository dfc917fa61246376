"""Enclosing reference r_d(t) and the target maneuvers built on the same signal type."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.guidance.reference import InvalidReferenceError, Reference, SinusoidTerm, SumOfSinusoids
from sim.maneuvers import paper_maneuver, paper_maneuver_product_form

PAPER_RD = SumOfSinusoids(75.0, (SinusoidTerm(1.0, 2.0, 15.0),))


@settings(max_examples=50, deadline=None)
@given(st.floats(0.0, 100.0))
def test_the_derivatives_match_finite_differences(t):
    h = 1e-4
    v, d1, d2 = PAPER_RD.derivatives(t)
    assert v == pytest.approx(75.0 + 2.0 * math.sin(t) + 15.0 * math.cos(t), abs=1e-12)
    assert d1 == pytest.approx((PAPER_RD.value(t + h) - PAPER_RD.value(t - h)) / (2 * h), abs=1e-6)
    assert d2 == pytest.approx(
        (PAPER_RD.value(t + h) - 2 * PAPER_RD.value(t) + PAPER_RD.value(t - h)) / h**2, abs=1e-4)


def test_the_paper_reference_minimum_is_exact():
    assert Reference(PAPER_RD).minimum_m == pytest.approx(75.0 - math.sqrt(2.0**2 + 15.0**2), abs=1e-12)


def test_a_reference_reaching_zero_is_refused_with_its_minimum():
    with pytest.raises(InvalidReferenceError, match=r"must stay positive, but its minimum is -5 m"):
        Reference(SumOfSinusoids(10.0, (SinusoidTerm(1.0, 0.0, 15.0),)))


def test_commensurate_frequencies_use_the_true_periodic_minimum():
    # 12 + 6 sin t + 6 sin 2t: the bound 12 - 12 = 0 would refuse it, but its true minimum is positive.
    signal = SumOfSinusoids(12.0, (SinusoidTerm(1.0, 6.0), SinusoidTerm(2.0, 6.0)))
    t = np.linspace(0, 2 * np.pi, 2_000_001)
    true_min = float(np.min(12 + 6 * np.sin(t) + 6 * np.sin(2 * t)))
    assert signal.infimum() == pytest.approx(true_min, abs=1e-9)
    assert true_min > 0
    Reference(signal)  # accepted
    with pytest.raises(InvalidReferenceError):
        Reference(SumOfSinusoids(5.0, (SinusoidTerm(1.0, 6.0), SinusoidTerm(2.0, 6.0))))


def test_incommensurate_frequencies_use_the_bound_they_approach():
    signal = SumOfSinusoids(20.0, (SinusoidTerm(1.0, 6.0), SinusoidTerm(math.sqrt(2.0), 0.0, 8.0)))
    assert signal.infimum() == pytest.approx(20.0 - 14.0)


def test_non_finite_coefficients_are_refused():
    with pytest.raises(InvalidReferenceError, match="finite"):
        SumOfSinusoids(float("nan"))


@settings(max_examples=100, deadline=None)
@given(st.floats(0.0, 200.0))
def test_the_paper_maneuver_equals_its_printed_form(t):
    assert paper_maneuver().value(t) == pytest.approx(paper_maneuver_product_form(t), abs=1e-12)
