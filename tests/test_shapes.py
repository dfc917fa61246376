"""Shape geometry (companion.guidance.shapes) and ``[reference] shape = {...}``: values, refusals."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from companion.config import ConfigError, Table, parse_reference
from companion.guidance.kinematics import PlanarState, relative_state
from companion.guidance.reference import Reference, SinusoidTerm, SumOfSinusoids
from companion.guidance.shapes import (
    ShapeError,
    ShapeReference,
    ellipse,
    racetrack,
    spline_through,
    superellipse,
)
from enclose.cli import main

ROOT = Path(__file__).resolve().parents[1]
KIDNEY = [(110.0, 0.0), (70.0, 75.0), (-20.0, 95.0), (-60.0, 40.0), (-95.0, -35.0), (-10.0, -80.0),
          (70.0, -60.0)]


def _fd_errors(profile, h=1e-5):
    worst = 0.0
    for phi in np.linspace(-7.0, 7.0, 97):
        f, f1, f2 = profile.evaluate(float(phi))
        up, down = profile.evaluate(float(phi) + h), profile.evaluate(float(phi) - h)
        worst = max(worst, abs((up[0] - down[0]) / (2 * h) - f1), abs((up[1] - down[1]) / (2 * h) - f2) / 10)
    return worst


def test_an_ellipse_has_its_semi_axes_on_its_axes_and_exact_derivatives():
    e = ellipse(120.0, 60.0)
    assert e.evaluate(0.0)[0] == pytest.approx(120.0)
    assert e.evaluate(math.pi / 2)[0] == pytest.approx(60.0)
    # On the curve: (x / a)^2 + (y / b)^2 = 1 at every bearing.
    for phi in np.linspace(0.0, 6.0, 13):
        r = e.evaluate(float(phi))[0]
        assert (r * math.cos(phi) / 120.0) ** 2 + (r * math.sin(phi) / 60.0) ** 2 == pytest.approx(1.0)
    assert _fd_errors(e) < 1e-4


@pytest.mark.parametrize("profile", [superellipse(100.0, 70.0, 4.0), superellipse(90.0, 90.0, 3.0),
                                     racetrack(120.0, 60.0, 30.0), spline_through(KIDNEY)],
                         ids=["superellipse4", "superellipse3", "racetrack", "spline"])
def test_profile_derivatives_match_finite_differences(profile):
    assert _fd_errors(profile) < 1e-3


def test_a_rounded_rectangle_lies_on_its_superellipse():
    s = superellipse(100.0, 70.0, 4.0)
    for phi in np.linspace(0.0, 6.0, 13):
        r = s.evaluate(float(phi))[0]
        assert abs(r * math.cos(phi) / 100.0) ** 4 + abs(r * math.sin(phi) / 70.0) ** 4 == pytest.approx(1.0)


def test_the_racetrack_is_as_long_and_wide_as_its_parts_and_has_continuous_curvature():
    rt = racetrack(120.0, 60.0, 30.0)
    assert rt.evaluate(0.0)[0] == pytest.approx(rt.evaluate(math.pi)[0])
    assert 60.0 + 60.0 < rt.evaluate(0.0)[0] < 60.0 + 60.0 + 30.0  # half straight + turn, the ramp adds
    assert 60.0 <= rt.evaluate(math.pi / 2)[0] < 61.0
    # Curvature of the polar curve, kappa = (r^2 + 2 r'^2 - r r'') / (r^2 + r'^2)^1.5, has no step.
    phi = np.linspace(0.0, 2 * math.pi, 20000)
    v = np.array([rt.evaluate(float(p)) for p in phi])
    kappa = (v[:, 0] ** 2 + 2 * v[:, 1] ** 2 - v[:, 0] * v[:, 2]) / (v[:, 0] ** 2 + v[:, 1] ** 2) ** 1.5
    assert np.max(np.abs(np.diff(kappa))) < 1e-3 / 60.0 * 20
    assert kappa.max() == pytest.approx(1.0 / 60.0, rel=1e-3)
    assert abs(kappa.min()) < 1e-4


def test_the_spline_passes_through_its_points_in_either_order():
    forward, backward = spline_through(KIDNEY), spline_through(KIDNEY[::-1])
    for x, y in KIDNEY:
        phi = math.atan2(y, x)
        assert forward.evaluate(phi)[0] == pytest.approx(math.hypot(x, y))
        assert backward.evaluate(phi)[0] == pytest.approx(forward.evaluate(phi)[0])


@pytest.mark.parametrize("build, message", [
    (lambda: superellipse(100.0, 50.0, 1.0), "exponent must be >= 2"),
    (lambda: ellipse(100.0, 0.0), "semi-axes must be positive"),
    (lambda: racetrack(100.0, 50.0, 0.0), "only C\\^1"),
    (lambda: spline_through([(100, 0), (0, 100), (-50, 10), (-100, 0), (0, -100)]), None),
    (lambda: spline_through([(100, 0), (-50, 50), (0, 100), (-100, 0), (0, -100)]), "not star-shaped"),
    (lambda: spline_through([(100, 0), (0, 0), (-100, 0), (0, -100)]), "on the target"),
    (lambda: spline_through([(100, 0), (0, 100), (-100, 0)]), "at least 4 points"),
    (lambda: ShapeReference(ellipse(100.0, 50.0), scale=SumOfSinusoids(1.0, (SinusoidTerm(1.0, 1.5),))),
     "must stay positive"),
    (lambda: ellipse(1100.0, 50.0), "barely star-shaped"),
])
def test_shapes_that_cannot_be_enclosed_are_refused(build, message):
    def shape():
        built = build()
        return built if isinstance(built, ShapeReference) else ShapeReference(built)

    if message is None:  # a dent that keeps the points in bearing order is star-shaped: accepted
        shape()
        return
    with pytest.raises(ShapeError, match=message):
        shape()


def test_a_spline_that_dips_through_the_target_is_refused():
    # Points in bearing order, but the interpolated range goes negative between two of them.
    points = [(100, 0), (3 * math.cos(1.0), 3 * math.sin(1.0)), (0, 100), (-100, 0), (0, -100)]
    with pytest.raises(ShapeError):
        ShapeReference(spline_through(points))


def test_a_course_frame_turns_the_shape_with_the_target():
    shape = ShapeReference(ellipse(120.0, 60.0), "course")
    # Target heading north: the major axis points north, so a pursuer due north is 120 m out.
    assert shape.range_at(0.0, math.pi / 2, math.pi / 2) == pytest.approx(120.0)
    assert shape.range_at(0.0, 0.0, math.pi / 2) == pytest.approx(60.0)
    fixed = ShapeReference(ellipse(120.0, 60.0), "fixed", math.pi / 2)
    assert fixed.range_at(0.0, math.pi / 2, 0.0) == pytest.approx(120.0)


def _reference(text: str):
    import tomllib

    return parse_reference(Table(tomllib.loads(text), "case").table("reference"))


def test_a_circle_shape_is_the_classic_reference_bit_for_bit():
    classic = _reference("[reference]\nconstant_m = 75.0\n"
                         "terms = [{omega_rad_s = 1.0, sin_m = 2.0, cos_m = 15.0}]")
    circle = _reference('[reference]\nshape = {kind = "circle", radius_m = 75.0, '
                        'terms = [{omega_rad_s = 1.0, sin_m = 2.0, cos_m = 15.0}]}')
    assert type(circle) is Reference and circle == classic
    rel = relative_state(PlanarState(-60.0, 10.0, 40.0, 0.3), PlanarState(0.0, 0.0, 20.0, 0.7))
    assert circle.sample(1.3, rel, 0.7, 0.1) == classic.at(1.3)


def test_shape_tables_are_parsed_and_checked():
    shape = _reference('[reference]\nshape = {kind = "ellipse", semi_major_m = 120.0, semi_minor_m = 60.0, '
                       'frame = "course", orientation_deg = 90.0, terms = [{omega_rad_s = 0.5, sin = 0.1}]}')
    assert isinstance(shape, ShapeReference) and shape.frame == "course"
    assert shape.orientation_rad == pytest.approx(math.pi / 2)
    assert shape.range_bounds_m == pytest.approx((60.0 * 0.9, 120.0 * 1.1))
    for text, message in [
        ('shape = {kind = "blob"}', "must be one of"),
        ('shape = {kind = "ellipse", semi_major_m = 120.0}', "missing required key 'semi_minor_m'"),
        ('shape = {kind = "ellipse", semi_major_m = 1.0, semi_minor_m = 0.5}', "accepted range"),
        ('shape = {kind = "superellipse", semi_axis_x_m = 100.0, semi_axis_y_m = 50.0, exponent = 1.5}',
         "exponent must be >= 2"),
        ('shape = {kind = "spline", points_m = [[1, 2], "x"]}', "pairs in metres"),
        ('shape = {kind = "ellipse", semi_major_m = 120.0, semi_minor_m = 60.0, frame = "body"}', "one of"),
        ('shape = {kind = "ellipse", semi_major_m = 120.0, semi_minor_m = 60.0}\nconstant_m = 75.0',
         "unknown key"),
    ]:
        with pytest.raises(ConfigError, match=message):
            _reference("[reference]\n" + text)


def test_a_bad_shape_in_a_case_file_is_one_line_and_exit_2(tmp_path, capsys):
    text = (ROOT / "configs" / "cases" / "shape-spline7-known.toml").read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("[-60.0, 40.0]", "[-60.0, -40.0]"))
    assert main(["sim", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not star-shaped" in err[0]
