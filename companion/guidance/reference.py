"""Enclosing geometry: the desired range ``r_d(t)`` and its first two derivatives.

The paper requires ``r_d`` to be C^2 with ``0 < r_d_min <= r_d`` (section Main
Results). This module offers a constant and any finite sum of sinusoids,

    r_d(t) = c0 + sum_i [ s_i sin(omega_i t) + c_i cos(omega_i t) ],

which covers the paper's ``75 + 2 sin t + 15 cos t`` (tab:initcond). The same
:class:`SumOfSinusoids` signal also describes target maneuvers in the simulator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction
from typing import NamedTuple

__all__ = ["SinusoidTerm", "SumOfSinusoids", "ReferenceSample", "Reference", "InvalidReferenceError"]


class InvalidReferenceError(ValueError):
    """An enclosing reference that the law cannot track (for example not positive)."""


@dataclass(frozen=True, slots=True)
class SinusoidTerm:
    """One term ``sin_coeff sin(omega t) + cos_coeff cos(omega t)``; omega in rad/s."""

    omega_rad_s: float
    sin_coeff: float = 0.0
    cos_coeff: float = 0.0

    @property
    def amplitude(self) -> float:
        return math.hypot(self.sin_coeff, self.cos_coeff)


@dataclass(frozen=True, slots=True)
class SumOfSinusoids:
    """``c0 + sum of SinusoidTerm``, with exact first and second time derivatives."""

    constant: float
    terms: tuple[SinusoidTerm, ...] = ()

    def __post_init__(self) -> None:
        values = [self.constant] + [
            v for t in self.terms for v in (t.omega_rad_s, t.sin_coeff, t.cos_coeff)
        ]
        if not all(math.isfinite(v) for v in values):
            raise InvalidReferenceError(f"sinusoid coefficients must be finite, got {self!r}")

    def value(self, t: float) -> float:
        out = self.constant
        for term in self.terms:
            wt = term.omega_rad_s * t
            out += term.sin_coeff * math.sin(wt) + term.cos_coeff * math.cos(wt)
        return out

    def derivatives(self, t: float) -> tuple[float, float, float]:
        """Value, first and second derivative at time ``t`` (s)."""
        v, d1, d2 = self.constant, 0.0, 0.0
        for term in self.terms:
            w = term.omega_rad_s
            sn, cs = math.sin(w * t), math.cos(w * t)
            a, b = term.sin_coeff, term.cos_coeff
            v += a * sn + b * cs
            d1 += w * (a * cs - b * sn)
            d2 -= w * w * (a * sn + b * cs)
        return v, d1, d2

    def infimum(self) -> float:
        """Greatest lower bound of the signal over all t >= 0.

        Exact for a constant or one frequency. For several frequencies that are
        all rational multiples of one base frequency the signal is periodic and
        its minimum over one period is found by dense sampling refined with a
        bounded scalar search. Otherwise (incommensurate frequencies) the signal
        comes arbitrarily close to ``c0 - sum |amplitude|``, which is returned.
        """
        terms = [t for t in self.terms if t.amplitude > 0.0]
        if not terms:
            return self.constant
        freqs = {abs(t.omega_rad_s) for t in terms}
        if 0.0 in freqs:
            # A zero-frequency term is a constant cos_coeff.
            constant = self.constant + sum(t.cos_coeff for t in terms if t.omega_rad_s == 0.0)
            return SumOfSinusoids(constant, tuple(t for t in terms if t.omega_rad_s != 0.0)).infimum()
        if len(freqs) == 1:
            return self.constant - math.hypot(
                sum(t.sin_coeff * math.copysign(1.0, t.omega_rad_s) for t in terms),
                sum(t.cos_coeff for t in terms),
            )
        base = _common_base_frequency(sorted(freqs))
        if base is None:
            return self.constant - sum(t.amplitude for t in terms)
        return _periodic_minimum(self, 2.0 * math.pi / base)


def _common_base_frequency(freqs: list[float], max_denominator: int = 1000) -> float | None:
    """Largest omega0 with every frequency an integer multiple of it, if one exists."""
    lowest = freqs[0]
    ratios = []
    for f in freqs:
        ratio = Fraction(f / lowest).limit_denominator(max_denominator)
        if abs(float(ratio) - f / lowest) > 1e-12 * (f / lowest):
            return None
        ratios.append(ratio)
    denominators = math.lcm(*(r.denominator for r in ratios))
    numerators = math.gcd(*(int(r * denominators) for r in ratios))
    return lowest * numerators / denominators


def _periodic_minimum(signal: SumOfSinusoids, period: float) -> float:
    from scipy.optimize import minimize_scalar

    highest = max(abs(t.omega_rad_s) for t in signal.terms)
    samples = max(2000, int(40 * highest * period / (2.0 * math.pi)))
    step = period / samples
    values = [signal.value(i * step) for i in range(samples)]
    best = min(range(samples), key=values.__getitem__)
    refined = minimize_scalar(
        signal.value, bounds=((best - 1) * step, (best + 1) * step), method="bounded",
        options={"xatol": 1e-10},
    )
    return min(values[best], float(refined.fun))


class ReferenceSample(NamedTuple):
    """``r_d`` (m), ``r_d'`` (m/s) and ``r_d''`` (m/s^2) at one instant.

    A shape that depends on the bearing (:mod:`companion.guidance.shapes`)
    changes the input gain of [eddot] to ``sin(sigma_P + delta) / cos(delta)``
    and gives ``delta`` (``look_offset_rad``) and ``1 / cos(delta)``
    (``gain_scale``); ``r_d''`` is then the part free of ``a_P`` and ``a_T``.
    A circle leaves them at 0 and 1: the paper's ``B = sin(sigma_P)``.
    """

    r_d_m: float
    r_d_dot_m_s: float
    r_d_ddot_m_s2: float
    look_offset_rad: float = 0.0
    gain_scale: float = 1.0


@dataclass(frozen=True, slots=True)
class Reference:
    """Desired enclosing range ``r_d(t)``; rejects a reference that is not positive.

    Raises
    ------
    InvalidReferenceError
        If ``inf_t r_d(t) <= 0``: the enclosing circle would collapse onto the
        target, which the paper's boundedness condition ``0 < r_d_min`` excludes.
    """

    signal: SumOfSinusoids

    def __post_init__(self) -> None:
        lowest = self.signal.infimum()
        if not lowest > 0.0:
            raise InvalidReferenceError(
                f"the desired range r_d(t) must stay positive, but its minimum is {lowest:.6g} m; "
                "raise the constant or shrink the sinusoid amplitudes"
            )

    @classmethod
    def constant(cls, r_d_m: float) -> Reference:
        return cls(SumOfSinusoids(float(r_d_m)))

    @property
    def minimum_m(self) -> float:
        return self.signal.infimum()

    def at(self, t_s: float) -> ReferenceSample:
        v, d1, d2 = self.signal.derivatives(t_s)
        return ReferenceSample(v, d1, d2)

    # The interface a bearing-dependent shape shares (companion.guidance.shapes.ShapeReference): a circle
    # does not depend on the bearing, the frame or the target's turn.
    frame = "fixed"
    orientation_rad = 0.0

    def sample(self, t_s: float, rel: object = None, target_heading_rad: float = 0.0,
               target_turn_rate_rad_s: float = 0.0) -> ReferenceSample:
        return self.at(t_s)

    def range_at(self, t_s: float, bearing_rad: float = 0.0, target_heading_rad: float = 0.0) -> float:
        return self.at(t_s).r_d_m

    def frame_angle(self, target_heading_rad: float) -> float:
        return 0.0
