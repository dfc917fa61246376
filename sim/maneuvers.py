"""Target lateral-acceleration profiles ``a_T(t)`` (m/s^2, positive turns CCW).

Every profile is a :class:`~companion.guidance.reference.SumOfSinusoids`:

* ``none``: ``a_T = 0``;
* ``constant``: ``a_T = c``;
* ``paper``: the paper's ``1.5 - 5 cos(0.2 pi t) sin(0.1 pi t)`` (tab:initcond),
  held as the identical ``1.5 + 2.5 sin(0.1 pi t) - 2.5 sin(0.3 pi t)``
  (``cos A sin B = [sin(B + A) + sin(B - A)] / 2``);
* ``sinusoids``: any constant plus sinusoid terms.
"""

from __future__ import annotations

import math

from companion.config import Table, parse_terms
from companion.guidance.reference import SinusoidTerm, SumOfSinusoids

__all__ = [
    "NO_MANEUVER", "paper_maneuver", "paper_maneuver_product_form", "constant_maneuver", "parse_maneuver",
]

NO_MANEUVER = SumOfSinusoids(0.0)


def constant_maneuver(a_t_m_s2: float) -> SumOfSinusoids:
    return SumOfSinusoids(float(a_t_m_s2))


def paper_maneuver() -> SumOfSinusoids:
    """The paper's maneuver ``1.5 - 5 cos(0.2 pi t) sin(0.1 pi t)`` as a sum of sinusoids."""
    return SumOfSinusoids(
        1.5,
        (SinusoidTerm(0.1 * math.pi, sin_coeff=2.5), SinusoidTerm(0.3 * math.pi, sin_coeff=-2.5)),
    )


def paper_maneuver_product_form(t_s: float) -> float:
    """The paper's maneuver exactly as printed, for checking :func:`paper_maneuver`."""
    return 1.5 - 5.0 * math.cos(0.2 * math.pi * t_s) * math.sin(0.1 * math.pi * t_s)


def parse_maneuver(table: Table) -> SumOfSinusoids:
    """``[maneuver]``: ``kind`` = none | constant | paper | sinusoids."""
    kind = table.string("kind", "none", choices=("none", "constant", "paper", "sinusoids"))
    if kind == "none":
        maneuver = NO_MANEUVER
    elif kind == "constant":
        maneuver = constant_maneuver(table.number("constant_m_s2"))
    elif kind == "paper":
        maneuver = paper_maneuver()
    else:
        maneuver = SumOfSinusoids(
            table.number("constant_m_s2", 0.0), parse_terms(table, "sin_m_s2", "cos_m_s2")
        )
    table.done()
    return maneuver
