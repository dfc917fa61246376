"""The range-error identity for a shape r_d(phi, t), [shape_eddot] of docs/shapes.md, against simulation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from helpers import fly_constant_turn
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.guidance.angles import wrap_angle
from companion.guidance.kinematics import PlanarState, relative_state
from companion.guidance.law import EnclosingLaw, LawParams
from companion.guidance.reference import SinusoidTerm, SumOfSinusoids
from companion.guidance.shapes import ShapeReference, ellipse, racetrack, spline_through

KIDNEY = [(110.0, 0.0), (70.0, 75.0), (-20.0, 95.0), (-60.0, 40.0), (-95.0, -35.0), (-10.0, -80.0),
          (70.0, -60.0)]


PROFILES = {"ellipse": lambda: ellipse(120.0, 60.0), "racetrack": lambda: racetrack(120.0, 60.0, 30.0),
            "spline": lambda: spline_through(KIDNEY)}


@settings(max_examples=12, deadline=None)
@given(
    kind=st.sampled_from(sorted(PROFILES)),
    frame=st.sampled_from(["fixed", "course"]),
    a_p=st.floats(-30.0, 30.0),
    pursuer_heading_deg=st.floats(-180.0, 180.0),
    target_heading_deg=st.floats(-180.0, 180.0),
    los_deg=st.floats(-180.0, 180.0),
    orientation_deg=st.floats(-180.0, 180.0),
)
def test_the_shape_range_error_identity_holds_against_finite_differences(
    kind, frame, a_p, pursuer_heading_deg, target_heading_deg, los_deg, orientation_deg
):
    """rho'' = r thetadot^2 + B2 a_P - a_T sin(gamma_T - theta) - r_d''_0
    - r_d,phi (a_T cos(gamma_T - theta) / r - psi'')  with psi'' = a_T' / v_T in a course frame."""
    shape = ShapeReference(PROFILES[kind](), frame, math.radians(orientation_deg),
                           SumOfSinusoids(1.0, (SinusoidTerm(0.7, 0.08, -0.05),)))
    case, res, fd = fly_constant_turn("shape-eddot", a_p, los_deg, pursuer_heading_deg, target_heading_deg,
                                      shape)
    maneuver, t = case.maneuver, res.t
    v_t = case.engagement.target_speed_m_s
    predicted = np.empty(len(t))
    for i, ti in enumerate(t):
        rel = relative_state(PlanarState(res.pursuer_x[i], res.pursuer_y[i], 40.0, res.pursuer_heading[i]),
                             PlanarState(res.target_x[i], res.target_y[i], v_t, res.target_heading[i]))
        a_t, a_t_dot, _ = maneuver.derivatives(float(ti))
        ref = shape.sample(float(ti), rel, res.target_heading[i], a_t / v_t)
        gain = math.sin(rel.look_angle_rad + ref.look_offset_rad) * ref.gain_scale
        # The same gain written out: sin(sigma) + (r_d,phi / r) cos(sigma), r_d,phi = r tan(delta).
        r_phi = rel.range_m * math.tan(ref.look_offset_rad)
        assert gain == pytest.approx(math.sin(rel.look_angle_rad)
                                     + r_phi / rel.range_m * math.cos(rel.look_angle_rad), abs=1e-9)
        aspect = wrap_angle(res.target_heading[i] - rel.los_angle_rad)
        psi_ddot = a_t_dot / v_t if frame == "course" else 0.0
        predicted[i] = (rel.range_m * rel.los_rate_rad_s**2 + gain * a_p - a_t * math.sin(aspect)
                        - ref.r_d_ddot_m_s2 - r_phi * (a_t * math.cos(aspect) / rel.range_m - psi_ddot))
    err = fd.max_error(fd.rho_ddot_m_s2, predicted)
    # Central differences at 1 ms: the paper's [eddot] test holds 2e-3 m/s^2; the spline's third derivative
    # jumps at its knots, which adds h |f'''| phidot^3 / 3 there.
    assert err < 5e-3, f"[shape_eddot] violated by {err:.3g} m/s^2"
    assert fd.max_error(fd.rho_dot_m_s, res.rhodot) < 1e-4


def test_leaving_out_the_bearing_terms_breaks_the_identity():
    """The paper's circle formula (B = sin sigma, r_d'' without the bearing) is off for an ellipse."""
    shape = ShapeReference(ellipse(120.0, 60.0), "course")
    rel = relative_state(PlanarState(-100.0, 20.0, 40.0, 0.3), PlanarState(0.0, 0.0, 20.0, 0.7))
    ref = shape.sample(0.0, rel, 0.7, 0.05)
    assert abs(math.tan(ref.look_offset_rad)) > 0.1
    assert ref.gain_scale == pytest.approx(1.0 / math.cos(ref.look_offset_rad))


def test_the_known_curvature_law_uses_the_shape_gain_and_the_unknown_keeps_sin_sigma():
    shape = ShapeReference(ellipse(120.0, 60.0))
    # sigma_P = 0 (flying at the target) is singular for a circle, not where the ellipse's slope is large.
    rel = relative_state(PlanarState(-60.0, -60.0, 40.0, math.pi / 4), PlanarState(0.0, 0.0, 0.0, 0.0))
    ref = shape.sample(0.0, rel, 0.0)
    assert abs(rel.look_angle_rad) < 1e-12 and abs(math.sin(ref.look_offset_rad)) > 0.3
    known = EnclosingLaw(LawParams(entry_mode="off")).step(0.01, rel, ref)
    unknown = EnclosingLaw(LawParams(entry_mode="off", curvature="unknown")).step(0.01, rel, ref)
    assert not known.singular
    assert unknown.singular
