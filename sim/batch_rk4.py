"""One RK4 step of constant-speed unicycles on arrays, for :mod:`sim.batch`.

The stage headings ``gamma + delta`` are rotations of ``(cos gamma, sin gamma)`` by Taylor
polynomials of ``delta``, exact to double precision for ``|delta| <= 0.02``; an engagement whose
turn-rate bound exceeds that gets ``cos`` and ``sin`` directly. The heading's own cosine and sine
are carried to the next step by the stage-4 rotation, corrected by the step's small remainder.

:func:`rk4_step` takes the rows of any vehicles (the batch stacks the pursuers' and the targets'):
every row's arithmetic is elementwise, so a row's numbers do not depend on the array it sits in.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

# Largest |delta| (rad) for which the degree-7/8 Taylor polynomials of sin and
# cos are exact to double precision: the first omitted terms, d^9/9! and
# d^10/10!, are below 2e-21, far under the last bit of sin d and cos d.
SMALL_ANGLE = 0.02

# The constants of the step as 0-d arrays: numpy converts a Python float operand at every call,
# which costs half as much again as the operation itself on the few rows of a small batch. The
# values, hence every product and sum, are those of the floats.
_ONE, _TWO, _HALF = np.array(1.0), np.array(2.0), np.array(0.5)
_SIN3, _SIN5, _SIN7 = np.array(-1.0 / 6.0), np.array(1.0 / 120.0), np.array(-1.0 / 5040.0)
_COS4, _COS6, _COS8 = np.array(1.0 / 24.0), np.array(-1.0 / 720.0), np.array(1.0 / 40320.0)
_MINUS_HALF, _SIXTH, _TINY = np.array(-0.5), np.array(1.0 / 6.0), np.array(1e-4)


def _sincos_small(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``sin d`` and ``cos d`` for ``|d| <= 0.02`` by Taylor polynomials (Horner in ``d^2``)."""
    d2 = d * d
    s = d + d * (d2 * (_SIN3 + d2 * (_SIN5 + d2 * _SIN7)))
    c = _ONE + d2 * (_MINUS_HALF + d2 * (_COS4 + d2 * (_COS6 + d2 * _COS8)))
    return s, c


def _rotate_tiny(cg: np.ndarray, sg: np.ndarray, e: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation by ``|e| <= 1e-4``: ``sin e = e - e^3/6``, ``cos e = 1 - e^2/2`` (next terms < 1e-20)."""
    e2 = e * e
    s = e - e * e2 * _SIXTH
    c = _ONE - _HALF * e2
    return cg * c - sg * s, sg * c + cg * s


class Rotator:
    """``cos`` and ``sin`` of ``gamma + delta`` from those of ``gamma``, per row.

    Rows whose half-step angle can exceed the polynomial's range (a slow target with a strong
    maneuver turns fast) get ``cos``/``sin`` directly; only those few are recomputed, by index.
    """

    def __init__(self, bound_half_delta: np.ndarray) -> None:
        self.direct = np.flatnonzero(bound_half_delta > SMALL_ANGLE)
        self.any_direct = bool(self.direct.size)

    def fix(self, g: np.ndarray, d2: np.ndarray, d3: np.ndarray, stages: list) -> None:
        """Overwrite the direct rows of the stage rotations ``stages`` (``(cos, sin)`` pairs by the
        angles ``d2``, ``d3``, ``2 d3``, or by ``d2`` and ``2 d3`` when two are given) with ``cos``
        and ``sin`` of ``g + angle``: one call of each for all stages."""
        i = self.direct
        g_i, d3_i = g[i], d3[i]
        offsets = (d2[i], d3_i, _TWO * d3_i) if len(stages) == 3 else (d2[i], _TWO * d3_i)
        angles = np.concatenate([g_i + offset for offset in offsets])
        cos_a, sin_a = np.cos(angles), np.sin(angles)
        k = i.size
        for j, (out_c, out_s) in enumerate(stages):
            out_c[i] = cos_a[j * k:(j + 1) * k]
            out_s[i] = sin_a[j * k:(j + 1) * k]


def _rotate(cg: np.ndarray, sg: np.ndarray, c: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation by the angle whose cosine and sine are ``c`` and ``s``."""
    return cg * c - sg * s, sg * c + cg * s


def _double(cg: np.ndarray, sg: np.ndarray, s: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation by ``2 d`` given ``sin d``, ``cos d`` (``h w = 2 (h/2) w`` exactly in floating point)."""
    two_s = _TWO * s
    return _rotate(cg, sg, _ONE - two_s * s, two_s * c)


def carry(g_new: np.ndarray, c4: np.ndarray, s4: np.ndarray, remainder: np.ndarray):
    """Cosine and sine of the new heading from the stage-4 rotation and the small remainder.

    The remainder ``h/6 (w1 - 2 w2 + w4)`` is a second difference of the turn
    rate over one step, orders of magnitude below 1e-4 rad; where it is not,
    the heading's cosine and sine are computed directly.
    """
    out_c, out_s = _rotate_tiny(c4, s4, remainder)
    beyond = np.abs(remainder) > _TINY
    if np.count_nonzero(beyond):
        large = np.flatnonzero(beyond)
        out_c[large] = np.cos(g_new[large])
        out_s[large] = np.sin(g_new[large])
    return out_c, out_s


@dataclass
class Kinematics:
    """Positions (m), headings (rad) with their cosines and sines, and speeds (m/s), one row each.

    ``v_twice`` is ``v`` twice end to end (stages 2 and 3 of a step are computed end to end): made
    from ``v`` when not given, and handed on from step to step, since the speeds are constant.
    """

    x: np.ndarray
    y: np.ndarray
    g: np.ndarray
    cg: np.ndarray
    sg: np.ndarray
    v: np.ndarray
    v_twice: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.v_twice is None:
            self.v_twice = np.concatenate((self.v, self.v))


def rk4_step(state: Kinematics, h: float, w1: np.ndarray, w2: np.ndarray, w4: np.ndarray, rot: Rotator,
             carried: bool | np.ndarray | None, same_mid: bool,
             w1_w2: np.ndarray | None = None) -> Kinematics:
    """One classical RK4 step of length ``h`` under the heading rates ``w1`` (t), ``w2`` (t + h/2,
    stages 2 and 3) and ``w4`` (t + h).

    ``carried`` says which rows take the carried cosine and sine of the new heading: True all, None
    none (a constant rate: the step turns by ``h w``, the stage-4 rotation, to rounding), or a mask.
    ``same_mid`` (``w2 is w1`` on every row) computes stage 3, equal to stage 2, once.
    ``w1_w2``, optional, is ``w1`` and ``w2`` end to end, when the caller has them so.
    """
    hh, h6 = _step_constants(h)
    x, y, g, cg, sg, v = state.x, state.y, state.g, state.cg, state.sg, state.v
    if same_mid:
        d2 = d3 = hh * w1
        sin_d, cos_d = _sincos_small(d2)
        c2, s2 = c3, s3 = _rotate(cg, sg, cos_d, sin_d)
    else:
        # Stages 2 and 3 end to end: one pass of the polynomials serves both (elementwise, so each
        # row's numbers are those of separate arrays).
        m = g.size
        d23 = hh * (np.concatenate((w1, w2)) if w1_w2 is None else w1_w2)
        sin_d23, cos_d23 = _sincos_small(d23)
        d2, d3 = d23[:m], d23[m:]
        c23, s23 = _rotate(np.concatenate((cg, cg)), np.concatenate((sg, sg)), cos_d23, sin_d23)
        c2, c3, s2, s3 = c23[:m], c23[m:], s23[:m], s23[m:]
        sin_d, cos_d = sin_d23[m:], cos_d23[m:]
    c4, s4 = _double(cg, sg, sin_d, cos_d)
    if rot.any_direct:
        rot.fix(g, d2, d3, [(c2, s2), (c4, s4)] if same_mid else [(c2, s2), (c3, s3), (c4, s4)])
    # The sums of RK4 in their order; a term that equals another (stages 2 and 3 of a constant rate,
    # the twice-used w2) is computed once and added twice.
    if same_mid:
        vc2 = vc3 = _TWO * (v * c2)
        vs2 = vs3 = _TWO * (v * s2)
    else:
        vc23, vs23 = _TWO * (state.v_twice * c23), _TWO * (state.v_twice * s23)
        vc2, vc3, vs2, vs3 = vc23[:m], vc23[m:], vs23[:m], vs23[m:]
    x = x + h6 * (v * cg + vc2 + vc3 + v * c4)
    y = y + h6 * (v * sg + vs2 + vs3 + v * s4)
    w2_twice = _TWO * w2
    g_new = g + h6 * (w1 + w2_twice + w2_twice + w4)
    if carried is None:
        cg, sg = c4, s4
    else:
        # The step turns by the stage-4 angle h w2 plus a small remainder.
        carried_c, carried_s = carry(g_new, c4, s4, (g_new - g) - _TWO * d3)
        if carried is True:
            cg, sg = carried_c, carried_s
        else:
            cg, sg = np.where(carried, carried_c, c4), np.where(carried, carried_s, s4)
    return Kinematics(x, y, g_new, cg, sg, v, state.v_twice)


@lru_cache(maxsize=8)
def _step_constants(h: float) -> tuple[np.ndarray, np.ndarray]:
    """``h / 2`` and ``h / 6`` as 0-d arrays (see _ONE), made once per step size."""
    return np.array(0.5 * h), np.array(h / 6.0)
