"""The entry phase on a shape acts on the shape's input gain B2, singular at sigma_P + delta in {0, pi}.

docs/shapes.md, section "The entry phase on a shape".
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from companion.guidance.kinematics import PlanarState, relative_state
from companion.guidance.law import EnclosingLaw, LawParams
from companion.guidance.reference import SumOfSinusoids
from companion.guidance.shapes import ShapeReference, ellipse
from sim.cases import CaseConfig, EngagementConfig, SimConfig
from sim.engagement import simulate

SHAPE = ShapeReference(ellipse(120.0, 60.0))
LOS_DEG = -135.0  # the pursuer north-east of the target, where the ellipse's slope is large


def on_the_shapes_singular_set(range_m: float) -> tuple[CaseConfig, float]:
    """A still target; the pursuer ``range_m`` away, heading at sigma_P = -delta, so B2 = 0 exactly."""
    los = math.radians(LOS_DEG)
    rel = relative_state(PlanarState(-range_m * math.cos(los), -range_m * math.sin(los), 40.0, 0.0),
                         PlanarState(0.0, 0.0, 0.0, 0.0))
    delta = SHAPE.sample(0.0, rel, 0.0).look_offset_rad
    engagement = EngagementConfig(40.0, 0.0, range_m, LOS_DEG, LOS_DEG - math.degrees(delta), 0.0)
    return CaseConfig("entry-on-a-shape", engagement, SHAPE, SumOfSinusoids(0.0), LawParams(),
                      SimConfig(1e-3, 1e-3, 20.0)), delta


def sign_flips(a_p: np.ndarray) -> int:
    return int(np.sum(np.sign(a_p[1:]) != np.sign(a_p[:-1])))


def test_the_entry_starts_on_the_shapes_singular_set_where_the_circles_rule_would_not():
    case, delta = on_the_shapes_singular_set(300.0)
    # Flying along sigma_P = -delta, a range ray of the ellipse: sin(sigma_P) = 0.15 is outside the circle's
    # band (entry_enter_abs_sin = 0.1), B2 = sin(sigma_P + delta) / cos(delta) is 0.
    assert abs(math.sin(delta)) == pytest.approx(0.15, abs=0.01)
    assert abs(math.sin(delta)) > case.law.entry_enter_abs_sin
    known = simulate(case)
    assert known.entry[0]
    first_3_s = slice(0, 3000)
    assert sign_flips(known.a_P[first_3_s]) <= 2
    # Without the phase the command is the sign of the vanishing gain: a saturated bang-bang.
    off = simulate(dataclasses.replace(case, law=dataclasses.replace(case.law, entry_mode="off")))
    assert sign_flips(off.a_P[first_3_s]) > 1000
    assert off.metrics().saturated_fraction > 10 * known.metrics().saturated_fraction
    # The phase hands over and the law encloses the ellipse.
    assert not known.entry[-1]
    metrics = known.metrics()
    assert metrics.settle_time_s is not None and metrics.settle_time_s < 10.0
    assert metrics.rho_rms_m < 0.01


def test_the_entry_band_is_on_b2_in_the_known_mode_and_on_sin_sigma_in_the_unknown_mode():
    case, delta = on_the_shapes_singular_set(300.0)
    law = EnclosingLaw(case.law)
    unknown = EnclosingLaw(dataclasses.replace(case.law, curvature="unknown"))
    e = case.engagement
    los = math.radians(e.initial_los_angle_deg)
    rel = relative_state(PlanarState(-e.initial_range_m * math.cos(los), -e.initial_range_m * math.sin(los),
                                     40.0, math.radians(e.pursuer_heading_deg)),
                         PlanarState(0.0, 0.0, 0.0, 0.0))
    ref = SHAPE.sample(0.0, rel, 0.0)
    assert rel.look_angle_rad == pytest.approx(-delta, abs=1e-12)
    assert law.step(0.001, rel, ref).entry
    assert not unknown.step(0.001, rel, ref).entry
    # Flying straight at the target (sin sigma_P = 0) is not singular on the ellipse: B2 = tan(delta).
    at_target = rel._replace(look_angle_rad=0.0)
    assert not EnclosingLaw(case.law).step(0.001, at_target, ref).entry
    assert EnclosingLaw(dataclasses.replace(case.law, curvature="unknown")).step(0.001, at_target, ref).entry
