"""Random enclosing ellipses for sweeps: ``[reference] shape = "ellipse"`` of a sweep file.

The keys (a *range* is one number or ``[low, high]``, drawn uniformly):

``semi_major_m``        range of the semi-major axis ``a`` (m)
``axis_ratio``          range of ``a / b`` (>= 1; 1 is a circle flown as a shape)
``orientation_deg``     range of the major axis' angle in its frame (deg, counter-clockwise)
``course_probability``  share of runs whose ellipse turns with the target's course (the rest north-up)
``course_max_turn_rate_rad_s``  a run gets a course frame only if its target's turn rate
                        ``|a_T| / v_T`` is bounded by this (``(|a0| + sum |A_i|) / v_T``); else north-up.
                        A course-frame ellipse turns with the target: at ``omega_T`` its curve moves
                        along the ray at ``|dr_d/dphi| omega_T``, up to about ``0.75 a omega_T`` at
                        ``a / b = 2``, which a pursuer of finite speed cannot follow for long; a
                        weaving target at walking speed would spin its shape at radians per second.

The draws come after every other draw of :func:`sim.sweep.draw_cases`, so a
sweep without a shape draws what it always drew; a run's shape is in the
per-run table (``shape_semi_major_m``, ``shape_semi_minor_m``,
``shape_orientation_deg``, ``shape_course``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from companion.config import R_D_MAX_M, R_D_MIN_M, ConfigError, Table
from companion.guidance.shapes import ShapeReference, ellipse

__all__ = ["ShapeDraw", "parse_shape_draw", "draw_shapes", "shape_of_row"]

Range = tuple[float, float]


@dataclass(frozen=True)
class ShapeDraw:
    semi_major_m: Range
    axis_ratio: Range
    orientation_deg: Range
    course_probability: float
    course_max_turn_rate_rad_s: float = math.inf


def parse_shape_draw(table: Table, read_range: Any) -> ShapeDraw:
    """The shape keys of a sweep's ``[reference]``; ``read_range`` is :func:`sim.sweep._range`."""
    kind = table.string("shape", choices=("ellipse",))
    assert kind == "ellipse"
    semi_major = read_range(table, "semi_major_m", positive=True)
    ratio = read_range(table, "axis_ratio", 1.0, minimum=1.0)
    orientation = read_range(table, "orientation_deg", 0.0)
    course = table.number("course_probability", 0.0, minimum=0.0, maximum=1.0)
    max_turn = table.number("course_max_turn_rate_rad_s", math.inf, positive=True) \
        if "course_max_turn_rate_rad_s" in table else math.inf
    table.done()
    if semi_major[1] > R_D_MAX_M or semi_major[0] / ratio[1] < R_D_MIN_M:
        raise ConfigError(f"{table.where}: the ellipses' ranges must stay within {R_D_MIN_M:g} m to "
                          f"{R_D_MAX_M:g} m; semi_major_m {semi_major} over axis_ratio {ratio} does not")
    return ShapeDraw(semi_major, ratio, orientation, course, max_turn)


def draw_shapes(spec: ShapeDraw, rng: np.random.Generator, n: int,
                drawn: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The columns that describe ``n`` ellipses (:func:`shape_of_row` builds one); ``drawn``: the
    sweep's other draws."""
    a = rng.uniform(*spec.semi_major_m, n)
    b = a / rng.uniform(*spec.axis_ratio, n)
    orientation = rng.uniform(*spec.orientation_deg, n)
    course = rng.uniform(0.0, 1.0, n) < spec.course_probability
    if math.isfinite(spec.course_max_turn_rate_rad_s):
        accel = np.abs(drawn["a_T_constant_m_s2"]) + sum(
            (drawn[k] for k in drawn if k.startswith("a_T_amplitude")), np.zeros(n))
        speed = drawn["target_speed_m_s"]
        bound = np.where(accel > 0.0, accel / np.maximum(speed, 1e-12), 0.0)
        course &= bound <= spec.course_max_turn_rate_rad_s
    return {"shape_semi_major_m": a, "shape_semi_minor_m": b, "shape_orientation_deg": orientation,
            "shape_course": course}


def shape_of_row(drawn: dict[str, np.ndarray], i: int) -> ShapeReference:
    """The ellipse of row ``i`` of a drawn table (a row alone fixes it, whatever the chunking)."""
    curve = ellipse(float(drawn["shape_semi_major_m"][i]), float(drawn["shape_semi_minor_m"][i]))
    return ShapeReference(curve,
                          "course" if drawn["shape_course"][i] else "fixed",
                          math.radians(float(drawn["shape_orientation_deg"][i])))
