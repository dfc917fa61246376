"""``[reference] shape = {...}``: the enclosing shape of :mod:`companion.guidance.shapes` from TOML.

Kinds and their keys (lengths in metres, in the shape's frame, the target at the origin):

==============  ===============================================================
kind            keys
==============  ===============================================================
circle          ``radius_m``, ``terms = [{omega_rad_s, sin_m, cos_m}]``: today's
                ``r_d(t)``, exactly the ``constant_m`` form
ellipse         ``semi_major_m`` (along the frame's x axis), ``semi_minor_m``
superellipse    ``semi_axis_x_m``, ``semi_axis_y_m``, ``exponent`` (>= 2; 4 is a
                rounded rectangle)
racetrack       ``straight_m``, ``radius_m``, ``transition_m`` (curvature ramp,
                default ``radius_m / 2``)
spline          ``points_m = [[x, y], ...]``, at least 4, once round the target
==============  ===============================================================

Every kind but the circle also takes ``frame = "fixed" | "course"`` (north-up,
or turning with the target's course), ``orientation_deg`` (counter-clockwise
rotation in that frame) and ``terms = [{omega_rad_s, sin, cos}]``: a
dimensionless time scale ``k(t) = 1 + sum`` of the whole shape.
"""

from __future__ import annotations

import math

from companion.config import R_D_MAX_M, R_D_MIN_M, ConfigError, Table, parse_terms
from companion.guidance.reference import InvalidReferenceError, Reference, SumOfSinusoids
from companion.guidance.shapes import (
    FRAMES,
    ShapeReference,
    ellipse,
    racetrack,
    spline_through,
    superellipse,
)

__all__ = ["parse_shape", "SHAPE_KINDS"]

SHAPE_KINDS = ("circle", "ellipse", "superellipse", "racetrack", "spline")


def _length(table: Table, key: str, default: float | None = None) -> float:
    return table.number(key, default, positive=True, maximum=R_D_MAX_M, unit="m")


def _points(table: Table) -> list[tuple[float, float]]:
    raw = table.raw("points_m")
    if not isinstance(raw, list) or not all(
        isinstance(p, list) and len(p) == 2
        and all(isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) for v in p)
        for p in raw
    ):
        raise ConfigError(f"{table.where}.points_m: expected a list of [x, y] pairs in metres, got {raw!r}")
    return [(float(x), float(y)) for x, y in raw]


def parse_shape(table: Table) -> Reference | ShapeReference:
    """The ``shape`` table of ``[reference]``; a circle gives the classic :class:`Reference`."""
    kind = table.string("kind", choices=SHAPE_KINDS)
    try:
        if kind == "circle":
            radius = _length(table, "radius_m")
            terms = parse_terms(table, "sin_m", "cos_m", max_coeff=R_D_MAX_M, unit="m")
            table.done()
            signal = SumOfSinusoids(radius, terms)
            if not signal.infimum() >= R_D_MIN_M:
                raise ConfigError(f"{table.where}: r_d falls to {signal.infimum():.6g} m; the accepted range "
                                  f"is {R_D_MIN_M:g} m to {R_D_MAX_M:g} m")
            return Reference(signal)
        if kind == "ellipse":
            profile = ellipse(_length(table, "semi_major_m"), _length(table, "semi_minor_m"))
        elif kind == "superellipse":
            profile = superellipse(_length(table, "semi_axis_x_m"), _length(table, "semi_axis_y_m"),
                                   table.number("exponent", 4.0, maximum=100.0))
        elif kind == "racetrack":
            radius = _length(table, "radius_m")
            profile = racetrack(table.number("straight_m", minimum=0.0, maximum=R_D_MAX_M, unit="m"), radius,
                                _length(table, "transition_m", 0.5 * radius))
        else:
            profile = spline_through(_points(table))
        frame = table.string("frame", "fixed", choices=FRAMES)
        orientation = math.radians(table.number("orientation_deg", 0.0))
        scale_terms = parse_terms(table, "sin", "cos", max_coeff=1.0)
        table.done()
        shape = ShapeReference(profile, frame, orientation, SumOfSinusoids(1.0, scale_terms))
    except InvalidReferenceError as exc:
        raise ConfigError(f"{table.where}: {exc}") from None
    low, high = shape.range_bounds_m
    if low < R_D_MIN_M or high > R_D_MAX_M:
        raise ConfigError(f"{table.where}: the {kind}'s range spans {low:.6g} m to {high:.6g} m; the "
                          f"accepted range is {R_D_MIN_M:g} m to {R_D_MAX_M:g} m")
    return shape
