"""Enclosing shapes: the desired range as a function of bearing, ``r_d(phi, t) = k(t) f(phi)``.

The paper asks for enclosing "within arbitrary geometric patterns" given by a
C^2 range-parameterised closed curve (abstract, rmk:gxhx). Here a shape is a
*profile* ``f(phi)`` -- the distance from the target to the curve along the
ray at bearing ``phi`` -- scaled in time by ``k(t)`` (1 unless configured):

* ``phi`` is the bearing of the pursuer seen from the target, in the shape's
  frame: ``phi = theta + pi - psi`` with ``theta`` the LOS angle (pursuer to
  target) and ``psi`` the frame's angle, a constant ``psi_0`` (``frame =
  "fixed"``, north-up, rotated by ``orientation_deg``) or ``psi_0 +
  gamma_T`` (``frame = "course"``: the shape turns with the target's course).
* Every profile is star-shaped about the target by construction (one range
  per bearing), and C^2 in ``phi``; the constructors refuse what is not.

:meth:`ShapeReference.sample` returns ``r_d``, ``r_d'`` exactly and the part
of ``r_d''`` that does not depend on the accelerations, together with the
modified input gain ``B2 = sin(sigma_P) + (r_d,phi / r) cos(sigma_P)``
as the look-angle offset ``delta = atan2(r_d,phi, r)`` and the scale
``1 / cos(delta)``: ``B2 = sin(sigma_P + delta) / cos(delta)``. The
derivation is in ``docs/shapes.md``; :mod:`companion.guidance.law` uses it in
the known-curvature mode.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field
from typing import Literal, Protocol

import numpy as np

from companion.guidance.kinematics import RelativeState
from companion.guidance.reference import InvalidReferenceError, ReferenceSample, SumOfSinusoids

__all__ = ["ShapeError", "Profile", "SuperellipseProfile", "SplineProfile", "ShapeReference",
           "superellipse_arrays", "SuperellipseBank", "ellipse", "superellipse", "racetrack",
           "spline_through", "FRAMES"]

FRAMES = ("fixed", "course")
_TWO_PI = 2.0 * math.pi
# Bearings at which a profile is checked (minimum range, grazing rays): 0.1 deg apart.
_CHECK_SAMPLES = 3600
# |r_d,phi| / r_d above this means rays from the target nearly graze the curve (the curve is star-shaped
# only barely): the input gain's offset delta would sit within 6 deg of 90 deg.
_MAX_SLOPE_RATIO = 10.0


class ShapeError(InvalidReferenceError):
    """A shape the law cannot enclose: not star-shaped about the target, not C^2, or not positive."""


class Profile(Protocol):
    """``f(phi)`` (m) and its first two derivatives in the bearing; 2 pi periodic."""

    kind: str

    def evaluate(self, phi_rad: float) -> tuple[float, float, float]: ...


@dataclass(frozen=True, slots=True)
class SuperellipseProfile:
    """``|x / a|^n + |y / b|^n = 1`` in the shape frame: an ellipse at ``n = 2``, a rounded rectangle above.

    ``f(phi) = g(phi)^(-1/n)`` with ``g = |cos(phi) / a|^n + |sin(phi) / b|^n``;
    ``g`` is C^2 iff ``n >= 2`` (``|u|^n`` at ``u = 0``), so a smaller exponent
    (a diamond at ``n = 1``, a star below) is refused.
    """

    semi_axis_x_m: float
    semi_axis_y_m: float
    exponent: float = 2.0
    kind: str = "superellipse"

    def __post_init__(self) -> None:
        a, b, n = self.semi_axis_x_m, self.semi_axis_y_m, self.exponent
        if not (math.isfinite(a) and math.isfinite(b) and a > 0.0 and b > 0.0):
            raise ShapeError(f"{self.kind} semi-axes must be positive and finite, got {a!r} m and {b!r} m")
        if not (math.isfinite(n) and n >= 2.0):
            raise ShapeError(f"superellipse exponent must be >= 2 for a C^2 curve (|x|^n is not C^2 at 0 "
                             f"for n < 2), got {n!r}")

    def evaluate(self, phi_rad: float) -> tuple[float, float, float]:
        a, b, n = self.semi_axis_x_m, self.semi_axis_y_m, self.exponent
        c, s = math.cos(phi_rad), math.sin(phi_rad)
        ac, as_ = abs(c), abs(s)
        if n == 2.0:
            p, q = 1.0 / (b * b), 1.0 / (a * a)
            g = c * c * q + s * s * p
        else:
            p = as_ ** (n - 2.0) / b**n  # |sin|^(n-2) / b^n
            q = ac ** (n - 2.0) / a**n
            g = ac * q * ac + as_ * p * as_
        return _superellipse_range(n, c, s, p, q, g)


def _superellipse_range(n, c, s, p, q, g):
    """``f, f', f''`` from ``g`` and its parts; floats or arrays alike (the scalar and the batch form)."""
    return _superellipse_range_parts(n, c, s, c * c, s * s, p, q, p - q, n * (n - 2.0), -1.0 / n,
                                     1.0 / n + 1.0, g)


def _superellipse_range_parts(n, c, s, cc, ss, p, q, p_minus_q, n_n_minus_2, minus_inv_n, inv_n_plus_1, g):
    """:func:`_superellipse_range` given ``c^2``, ``s^2`` and its factors that depend on ``n``, ``p``
    and ``q`` only (a batch of ellipses computes those once per run)."""
    g1 = n * c * s * p_minus_q
    g2 = n * (cc - ss) * p_minus_q + n_n_minus_2 * (cc * p + ss * q)
    f = g ** minus_inv_n
    f1 = -f * g1 / (n * g)
    f2 = -(f / n) * (g2 / g - inv_n_plus_1 * (g1 / g) ** 2)
    return f, f1, f2


def superellipse_arrays(a: np.ndarray, b: np.ndarray, n: np.ndarray, c: np.ndarray,
                        s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:meth:`SuperellipseProfile.evaluate` for arrays of profiles, from ``cos phi`` and ``sin phi``.

    Row by row the scalar method's arithmetic (its ellipse branch where ``n == 2``), so the batch
    simulator agrees with the scalar one to rounding; only the cosine and sine come in from outside.
    """
    return SuperellipseBank(a, b, n).evaluate(c, s)


class SuperellipseBank:
    """The profiles of :func:`superellipse_arrays`, with what depends on them alone computed once.

    A batch evaluates the same profiles at every step; when all are ellipses (the common batch), the
    branch np.where would pick is taken alone and its ``p``, ``q`` and the factors of ``n`` are
    constants of the run.
    """

    def __init__(self, a: np.ndarray, b: np.ndarray, n: np.ndarray) -> None:
        self.a, self.b, self.n = a, b, n
        self.ellipse_rows = n == 2.0
        self.all_ellipses = bool(self.ellipse_rows.all())
        if self.all_ellipses:
            p, q = 1.0 / (b * b), 1.0 / (a * a)
            self._ellipse = (p, q, p - q, n * (n - 2.0), -1.0 / n, 1.0 / n + 1.0)

    def evaluate(self, c: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``f, f', f''`` of every row at the bearing whose cosine and sine are ``c`` and ``s``."""
        a, b, n = self.a, self.b, self.n
        if self.all_ellipses:
            p, q, p_minus_q, n_n_minus_2, minus_inv_n, inv_n_plus_1 = self._ellipse
            cc, ss = c * c, s * s
            return _superellipse_range_parts(n, c, s, cc, ss, p, q, p_minus_q, n_n_minus_2, minus_inv_n,
                                             inv_n_plus_1, cc * q + ss * p)
        ac, as_ = np.abs(c), np.abs(s)
        ellipse_rows = self.ellipse_rows
        with np.errstate(divide="ignore", invalid="ignore"):
            p = np.where(ellipse_rows, 1.0 / (b * b), as_ ** (n - 2.0) / b**n)
            q = np.where(ellipse_rows, 1.0 / (a * a), ac ** (n - 2.0) / a**n)
        g = np.where(ellipse_rows, c * c * q + s * s * p, ac * q * ac + as_ * p * as_)
        return _superellipse_range(n, c, s, p, q, g)


class SplineProfile:
    """A periodic C^2 cubic spline ``f(phi)`` through ``(phi_i, r_i)`` (scipy ``bc_type='periodic'``).

    Interpolating the range in the bearing, rather than x and y in a curve
    parameter, makes the curve star-shaped about the target by construction and
    gives ``f, f', f''`` directly. The pieces are evaluated here (Horner, one
    bisection), a few times faster per call than scipy's ``PPoly.__call__``.
    """

    __slots__ = ("kind", "_breaks", "_coeffs", "_phi0", "knots_phi_rad", "knots_r_m", "_break_array",
                 "_coeff_array")

    def __init__(self, phi_rad: np.ndarray, r_m: np.ndarray, kind: str = "spline") -> None:
        from scipy.interpolate import CubicSpline

        phi = np.asarray(phi_rad, dtype=float)
        r = np.asarray(r_m, dtype=float)
        if phi.ndim != 1 or phi.size < 4 or phi.shape != r.shape:
            raise ShapeError(f"a {kind} needs at least 4 points around the target, got {phi.size}")
        if not (np.all(np.isfinite(phi)) and np.all(np.isfinite(r))):
            raise ShapeError(f"{kind} points must be finite")
        if not np.all(np.diff(phi) > 0.0) or not phi[-1] - phi[0] < _TWO_PI:
            raise ShapeError(f"{kind}: the bearings of the points must increase strictly within one turn")
        self.kind = kind
        self.knots_phi_rad, self.knots_r_m = phi, r
        spline = CubicSpline(np.append(phi, phi[0] + _TWO_PI), np.append(r, r[0]), bc_type="periodic")
        self._phi0 = float(phi[0])
        self._breaks = [float(x) for x in spline.x]
        self._coeffs = [tuple(float(v) for v in spline.c[:, i]) for i in range(spline.c.shape[1])]
        self._break_array = np.array(self._breaks)
        self._coeff_array = np.array(self._coeffs).T

    def evaluate(self, phi_rad: float) -> tuple[float, float, float]:
        u = self._phi0 + math.fmod(phi_rad - self._phi0, _TWO_PI)
        if u < self._phi0:
            u += _TWO_PI
        i = min(max(bisect.bisect_right(self._breaks, u) - 1, 0), len(self._coeffs) - 1)
        c3, c2, c1, c0 = self._coeffs[i]
        x = u - self._breaks[i]
        return ((c3 * x + c2) * x + c1) * x + c0, (3.0 * c3 * x + 2.0 * c2) * x + c1, 6.0 * c3 * x + 2.0 * c2

    def evaluate_array(self, phi_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`evaluate` at an array of bearings: the same wrap, piece and Horner sums per element."""
        u = self._phi0 + np.fmod(phi_rad - self._phi0, _TWO_PI)
        u = np.where(u < self._phi0, u + _TWO_PI, u)
        # The array method and minimum/maximum: np.clip's wrappers cost more than the work on a few rows.
        i = np.minimum(np.maximum(self._break_array.searchsorted(u, side="right") - 1, 0),
                       len(self._coeffs) - 1)
        c3, c2, c1, c0 = self._coeff_array[:, i]
        x = u - self._break_array[i]
        return ((c3 * x + c2) * x + c1) * x + c0, (3.0 * c3 * x + 2.0 * c2) * x + c1, 6.0 * c3 * x + 2.0 * c2


def ellipse(semi_major_m: float, semi_minor_m: float) -> SuperellipseProfile:
    """An ellipse with its ``semi_major_m`` axis along the shape frame's x axis."""
    return SuperellipseProfile(semi_major_m, semi_minor_m, 2.0, kind="ellipse")


def superellipse(semi_axis_x_m: float, semi_axis_y_m: float, exponent: float) -> SuperellipseProfile:
    return SuperellipseProfile(semi_axis_x_m, semi_axis_y_m, exponent)


def spline_through(points_m: list[tuple[float, float]] | np.ndarray) -> SplineProfile:
    """The periodic spline through user points ``(x, y)`` (m, shape frame, target at the origin).

    The points must go round the target once in order (either sense): a ray
    from the target that meets the polygon of points twice would meet the
    curve twice, and no range-by-bearing reference can describe it.
    """
    pts = np.asarray(points_m, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] < 4:
        raise ShapeError(f"a spline needs at least 4 points [x, y] around the target, got {pts.tolist()!r}")
    r = np.hypot(pts[:, 0], pts[:, 1])
    if not np.all(r > 0.0):
        raise ShapeError("a spline point lies on the target; every point needs a positive range")
    phi = np.unwrap(np.arctan2(pts[:, 1], pts[:, 0]))
    steps = np.diff(np.append(phi, phi[0] + math.copysign(_TWO_PI, phi[-1] - phi[0])))
    if not (np.all(steps > 0.0) or np.all(steps < 0.0)) or abs(abs(np.sum(steps)) - _TWO_PI) > 1e-9:
        raise ShapeError("the spline points are not star-shaped about the target: they must go round it "
                         "once, each at a larger bearing than the last (a ray from the target would cross "
                         "the curve twice)")
    if steps[0] < 0.0:
        phi, r = phi[::-1], r[::-1]
    start = int(np.argmin(np.mod(phi, _TWO_PI)))
    phi = np.roll(np.mod(phi, _TWO_PI), -start)
    r = np.roll(r, -start)
    phi[1:] = phi[0] + np.mod(phi[1:] - phi[0], _TWO_PI)
    return SplineProfile(phi, r, kind="spline")


def racetrack(straight_m: float, radius_m: float, transition_m: float | None = None,
              knots: int = 720) -> SplineProfile:
    """Two half-turns of radius ``radius_m`` joined by straights ``straight_m`` long, C^2-smoothed.

    A stadium of straights and semicircles has a curvature step where they
    meet, so it is only C^1 and [eddot]'s ``r_d''`` would jump. Here the
    curvature ramps from 0 to ``1 / radius_m`` over ``transition_m`` of arc
    (a smoothstep, so it is C^1 and the curve C^3), the turn keeps its
    radius in the middle, and the four mirrored quarters close the curve
    exactly. The curve is convex and centred on the target; its range by
    bearing is a periodic spline through ``knots`` of its points.
    """
    if not (math.isfinite(straight_m) and straight_m >= 0.0 and math.isfinite(radius_m) and radius_m > 0.0):
        raise ShapeError(f"racetrack needs straight_m >= 0 and radius_m > 0, got {straight_m!r} m and "
                         f"{radius_m!r} m")
    lt = 0.5 * radius_m if transition_m is None else transition_m
    if not (math.isfinite(lt) and 0.0 < lt < math.pi * radius_m):
        raise ShapeError(f"racetrack transition_m must be in (0, pi radius_m) = (0, {math.pi * radius_m:g}) "
                         f"m: without a curvature transition a stadium is only C^1, got {lt!r} m")
    half = 0.5 * straight_m
    arc = radius_m * (0.5 * math.pi - lt / (2.0 * radius_m))
    total = half + lt + arc
    s = np.linspace(0.0, total, 20001)
    x_ramp = np.clip((s - half) / lt, 0.0, 1.0)
    kappa = np.where(s < half, 0.0, np.where(s < half + lt, (3.0 - 2.0 * x_ramp) * x_ramp**2, 1.0)) / radius_m
    ds = s[1] - s[0]
    heading = np.concatenate(([0.0], np.cumsum(0.5 * (kappa[1:] + kappa[:-1]) * ds)))
    x = np.concatenate(([0.0], np.cumsum(0.5 * (np.cos(heading[1:]) + np.cos(heading[:-1])) * ds)))
    y = np.concatenate(([0.0], np.cumsum(0.5 * (np.sin(heading[1:]) + np.sin(heading[:-1])) * ds)))
    y -= y[-1]  # the quarter runs from the bottom of the track (x = 0) to its right end (y = 0)
    quarter = np.column_stack([x, y])[:-1]
    curve = np.concatenate([quarter, (quarter * [-1.0, 1.0])[::-1][:-1], quarter[1:] * [-1.0, -1.0],
                            (quarter * [1.0, -1.0])[::-1][:-1]])
    phi = np.mod(np.arctan2(curve[:, 1], curve[:, 0]), _TWO_PI)
    order = np.argsort(phi)
    phi, r = phi[order], np.hypot(curve[order, 0], curve[order, 1])
    keep = np.unique(np.round(np.linspace(0, phi.size - 1, knots, endpoint=False)).astype(int))
    return SplineProfile(phi[keep], r[keep], kind="racetrack")


def _profile_check(profile: Profile) -> tuple[float, float]:
    """(minimum, maximum) of ``f`` over the bearings; refuses grazing rays."""
    values = [profile.evaluate(_TWO_PI * i / _CHECK_SAMPLES) for i in range(_CHECK_SAMPLES)]
    f = np.array([v[0] for v in values])
    f1 = np.array([v[1] for v in values])
    lowest = float(f.min())
    if not lowest > 0.0:
        raise ShapeError(f"the {profile.kind}'s range falls to {lowest:.6g} m; it must stay positive "
                         "all round the target")
    slope = float(np.max(np.abs(f1) / f))
    if slope > _MAX_SLOPE_RATIO:
        raise ShapeError(f"the {profile.kind} is barely star-shaped about the target: a ray from it nearly "
                         f"grazes the curve (|dr_d/dphi| / r_d reaches {slope:.3g}, at most "
                         f"{_MAX_SLOPE_RATIO:g} accepted)")
    return lowest, float(f.max())


@dataclass(frozen=True)
class ShapeReference:
    """``r_d(phi, t) = k(t) f(phi)`` in a fixed or a course-turning frame.

    Parameters
    ----------
    profile : Profile
        ``f(phi)``.
    frame : {"fixed", "course"}
        The shape's x axis at ``orientation_rad`` from east (fixed), or from
        the target's course (course).
    orientation_rad : float
        Rotation of the shape in its frame, counter-clockwise.
    scale : SumOfSinusoids
        ``k(t)``, dimensionless, > 0 at all times; 1 by default.
    """

    profile: Profile
    frame: Literal["fixed", "course"] = "fixed"
    orientation_rad: float = 0.0
    scale: SumOfSinusoids = field(default_factory=lambda: SumOfSinusoids(1.0))
    range_bounds_m: tuple[float, float] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.frame not in FRAMES:
            raise ShapeError(f"shape frame must be one of {', '.join(FRAMES)}, got {self.frame!r}")
        if not math.isfinite(self.orientation_rad):
            raise ShapeError(f"shape orientation must be finite, got {self.orientation_rad!r}")
        k_low = self.scale.infimum()
        if not k_low > 0.0:
            raise ShapeError(f"the shape's time scale k(t) must stay positive, but its minimum is "
                             f"{k_low:.6g}")
        lowest, highest = _profile_check(self.profile)
        k_high = self.scale.constant + sum(t.amplitude for t in self.scale.terms)
        object.__setattr__(self, "range_bounds_m", (lowest * k_low, highest * k_high))

    @property
    def minimum_m(self) -> float:
        return self.range_bounds_m[0]

    def frame_angle(self, target_heading_rad: float) -> float:
        """``psi``: the angle of the shape's x axis, counter-clockwise from east."""
        return self.orientation_rad + (target_heading_rad if self.frame == "course" else 0.0)

    def range_at(self, t_s: float, bearing_rad: float, target_heading_rad: float) -> float:
        """``r_d`` (m) at time ``t_s`` for the pursuer at inertial ``bearing_rad`` seen from the target."""
        phi = bearing_rad - self.frame_angle(target_heading_rad)
        return self.scale.value(t_s) * self.profile.evaluate(phi)[0]

    def sample(self, t_s: float, rel: RelativeState, target_heading_rad: float,
               target_turn_rate_rad_s: float = 0.0) -> ReferenceSample:
        """``r_d``, ``r_d'`` and the acceleration-free part of ``r_d''``, with the input gain's offset.

        ``target_turn_rate_rad_s`` (``gamma_T'``, measured or estimated) enters
        ``phi' = thetadot - gamma_T'`` of a course frame; the target's turn
        acceleration ``gamma_T''`` and ``a_T`` are left to the disturbance
        (docs/shapes.md, [shape_eddot]).
        """
        r, rdot, thetadot = rel.range_m, rel.range_rate_m_s, rel.los_rate_rad_s
        phi = rel.los_angle_rad + math.pi - self.frame_angle(target_heading_rad)
        phidot = thetadot - (target_turn_rate_rad_s if self.frame == "course" else 0.0)
        k, k1, k2 = self.scale.derivatives(t_s)
        f, f1, f2 = self.profile.evaluate(phi)
        r_phi = k * f1
        phiddot_known = -2.0 * rdot * thetadot / r  # [shape_thetaddot] without a_P, a_T
        r_d = k * f
        r_d_dot = k1 * f + r_phi * phidot
        r_d_ddot = k2 * f + 2.0 * k1 * f1 * phidot + k * f2 * phidot * phidot + r_phi * phiddot_known
        return ReferenceSample(r_d, r_d_dot, r_d_ddot, math.atan2(r_phi, r), math.hypot(r, r_phi) / r)

    def outline(self, t_s: float = 0.0, samples: int = 721) -> tuple[np.ndarray, np.ndarray]:
        """The curve at ``t_s`` in the shape's own frame (x along its axis), for figures."""
        phi = np.linspace(0.0, _TWO_PI, samples)
        k = self.scale.value(t_s)
        r = np.array([k * self.profile.evaluate(float(p))[0] for p in phi])
        a = phi + self.orientation_rad
        return r * np.cos(a), r * np.sin(a)


class CourseRate:
    """The target's course rate ``gamma_T'`` (rad/s) from successive course estimates, low-passed.

    A course frame needs it for ``phi' = thetadot - gamma_T'`` (and so for
    ``r_d'``); a constant-velocity target filter does not estimate it, so it is
    differenced here and smoothed with a first-order filter of ``time_constant_s``
    (course noise divided by the step would otherwise dominate). Below
    ``min_speed_m_s`` the course is not defined and the rate decays to 0.

    The filter's lag is an error ``r_d,phi (gamma_T'_est - gamma_T')`` in ``r_d'``, hence in
    ``rho'``, which the range loop turns into a range error of about ``k_rhodot / k_rho`` times it.
    On the fake ArduPlane's weaving target (``gamma_T'`` up to 0.07 rad/s at 0.1 rad/s, reports at
    10 Hz) the rate's RMS error is 0.0073 rad/s with 2 s, 0.0034 with 0.5 s and 0.0053 with 0.25 s
    (noise), and with 2 s the ellipse's range error followed it (correlation 0.72, 1.4 m RMS):
    hence 0.5 s.
    """

    __slots__ = ("time_constant_s", "min_speed_m_s", "_last", "rate_rad_s")

    def __init__(self, time_constant_s: float = 0.5, min_speed_m_s: float = 0.5) -> None:
        if not (time_constant_s > 0.0 and min_speed_m_s >= 0.0):
            raise ValueError("course-rate filter needs time_constant_s > 0 and min_speed_m_s >= 0")
        self.time_constant_s = time_constant_s
        self.min_speed_m_s = min_speed_m_s
        self.reset()

    def reset(self) -> None:
        self._last: float | None = None
        self.rate_rad_s = 0.0

    def step(self, dt_s: float, course_rad: float, speed_m_s: float) -> float:
        from companion.guidance.angles import angle_difference

        moving = speed_m_s >= self.min_speed_m_s
        if dt_s > 0.0 and (self._last is not None or not moving):
            raw = angle_difference(course_rad, self._last) / dt_s if moving else 0.0
            self.rate_rad_s += (1.0 - math.exp(-dt_s / self.time_constant_s)) * (raw - self.rate_rad_s)
        self._last = course_rad if moving else None
        return self.rate_rad_s
