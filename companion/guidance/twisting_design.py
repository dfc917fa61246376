"""The super-twisting half of the gain design (see :mod:`companion.guidance.tuning` for the procedure).

Levant's sufficient condition sizes ``alpha1``, ``alpha2`` from a bound ``C`` on the derivative of the
disturbance; the noise on S and the limit cycle that a lag and a delay cause cap ``alpha1``, and
:func:`certified_bound` says what bound the capped gains still cover. Pure arithmetic on floats or
numpy arrays.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["disturbance_rate_bound", "sta_gains", "certified_bound", "sta_limit_cycle"]

_BISECTIONS = 60


def disturbance_rate_bound(v: dict[str, Any], curvature: str) -> Any:
    """Bound ``C`` on ``|H2'|`` (m/s^3): the target's maneuver, plus the curvature term when unknown.

    ``"known"`` and ``"measured"`` leave only the target's maneuver to the super-twisting term.
    """
    thetadot = (v["speed"] + v["target_speed"]) / v["r_d"]
    bound = v["target_jerk"] + v["target_accel"] * (v["target_turn_rate"] + thetadot)
    if curvature == "unknown":
        # On the circle the pursuer's acceleration is normal to its velocity; the tangential part of
        # the relative acceleration is the target's (twice, to cover the pursuer's correction).
        thetaddot = (2.0 * v["target_accel"] + 2.0 * v["r_d_dot"] * thetadot) / v["r_d"]
        bound = (bound + v["r_d_dot"] * thetadot ** 2 + 2.0 * v["r_d"] * thetadot * thetaddot
                 + v["r_d_dddot"])
    return bound


def sta_gains(bound: Any, margin: float, alpha1_cap: Any) -> tuple[Any, Any, Any]:
    """``(alpha1, alpha2, certified C)`` by Levant's condition, alpha1 capped by the chatter rules."""
    factor = 4.0 * (margin + 1.0) / (margin - 1.0)   # alpha1^2 = factor C at alpha2 = margin C
    bound = np.maximum(bound, 1e-3)                  # a still target: keep the term alive, tiny
    alpha1 = np.minimum(np.sqrt(factor * bound), alpha1_cap)
    certified = alpha1 * alpha1 / factor
    return alpha1, margin * certified, certified


def certified_bound(alpha1: Any, alpha2: Any) -> Any:
    """The largest C with ``alpha2 > C`` and ``alpha1^2 >= 4 C (alpha2 + C) / (alpha2 - C)`` (Levant)."""
    # 4 C^2 + (4 alpha2 + alpha1^2) C - alpha1^2 alpha2 <= 0: the positive root.
    b = 4.0 * alpha2 + alpha1 * alpha1
    return (-b + np.sqrt(b * b + 16.0 * alpha1 * alpha1 * alpha2)) / 8.0


def sta_limit_cycle(tau: Any, delay: Any, gain: Any, kappa: float) -> Any:
    """Command amplitude (m/s^2) of the super-twisting limit cycle per unit ``alpha1^2``.

    A lag and a delay between command and response make the super-twisting loop oscillate
    (I. Boiko and L. Fridman, "Analysis of chattering in continuous sliding-mode controllers", IEEE
    TAC 50(9), 2005). Harmonic balance on ``S' = gain e^(-sT) / (tau s + 1) u``: the describing
    function of ``alpha1 |S|^(1/2) sign S + alpha2 int sign S`` at amplitude A and frequency omega is
    ``N = 1.1128 alpha1 / sqrt(A) - j 4 alpha2 / (pi A omega)``, and ``1 + N W(j omega) = 0`` with
    ``W = gain e^(-j omega T) / (j omega (1 + j tau omega))``. With ``alpha2 = kappa alpha1^2`` the
    frequency does not depend on alpha1 and the amplitude of the command scales with ``alpha1^2``.
    Let ``Phi = tan(atan(tau omega) + omega T)``; the phase balance gives ``sqrt(A) = 4 kappa
    alpha1 Phi / (3.496 omega)`` and the gain balance ``0.9727 gain sqrt(1 + Phi^2) / (kappa Phi^2) =
    sqrt(1 + tau^2 omega^2)``, solved for omega by bisection.
    """
    tau, delay, gain = (np.asarray(x, dtype=float) for x in (tau, delay, gain))
    shape = np.shape(tau + delay + gain)
    lo = np.full(shape, math.log(1e-4))
    hi = np.full(shape, math.log(1e4))

    def phi(w):
        return np.tan(np.minimum(np.arctan(tau * w) + w * delay, 0.5 * math.pi - 1e-9))

    for _ in range(_BISECTIONS):
        mid = 0.5 * (lo + hi)
        w = np.exp(mid)
        f = np.maximum(phi(w), 1e-150)  # no lag and no delay: no cycle (masked below)
        above = 0.9727 * gain * np.sqrt(1.0 + f * f) / (kappa * f * f) > np.sqrt(1.0 + (tau * w) ** 2)
        lo = np.where(above, mid, lo)
        hi = np.where(above, hi, mid)
    w = np.exp(0.5 * (lo + hi))
    amplitude_s = (4.0 * kappa * phi(w) / (3.496 * w)) ** 2
    command = amplitude_s * w * np.sqrt(1.0 + (tau * w) ** 2) / gain
    return np.where((tau > 0.0) | (delay > 0.0), command, 0.0)
