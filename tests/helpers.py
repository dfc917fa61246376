"""Helpers shared by test modules: a constant-turn stand-in law and the finite-difference check of rho.

Imported as ``helpers`` (pytest puts tests/ on sys.path for the modules and the conftest in it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from companion.guidance.law import Command, LawParams
from sim.cases import CaseConfig, EngagementConfig, SimConfig
from sim.engagement import simulate
from sim.maneuvers import paper_maneuver

FD_STEP_S = 1e-3  # central differences at 1 ms: truncation ~ h^2 |rho''''| / 12, round-off ~ 4 eps r / h^2
MIN_RANGE_M = 5.0  # samples nearer the target than this are left out: r appears in a denominator


class ConstantTurn:
    """A stand-in law holding a constant lateral acceleration (a smooth trajectory)."""

    def __init__(self, a_p: float) -> None:
        self.a_p = a_p

    def reset(self) -> None:
        pass

    def step(self, dt_s, rel, ref) -> Command:
        return Command(self.a_p, self.a_p, 0.0, 0.0, 0.0, rel.range_m - ref.r_d_m,
                       rel.range_rate_m_s - ref.r_d_dot_m_s, 1.0, False, False, False)


@dataclass(frozen=True)
class RhoDifferences:
    """Central differences of rho at the inner samples of a run (``inner``), with the mask ``keep`` of
    those farther than MIN_RANGE_M from the target."""

    inner: slice
    keep: np.ndarray
    rho_ddot_m_s2: np.ndarray
    rho_dot_m_s: np.ndarray

    def max_error(self, fd: np.ndarray, predicted: np.ndarray) -> float:
        """Largest |fd - predicted| over the kept samples (``predicted`` over the whole run)."""
        return float(np.max(np.abs(fd - predicted[self.inner])[self.keep]))


def fly_constant_turn(name: str, a_p: float, los_deg: float, pursuer_heading_deg: float,
                      target_heading_deg: float, reference, duration_s: float = 3.0):
    """``(case, result, differences)``: 3 s at a 1 ms step of a 40 m/s pursuer holding ``a_p`` against the
    paper's maneuvering 20 m/s target, 300 m away."""
    case = CaseConfig(
        name=name,
        engagement=EngagementConfig(40.0, 20.0, 300.0, los_deg, pursuer_heading_deg, target_heading_deg),
        reference=reference, maneuver=paper_maneuver(), law=LawParams(),
        sim=SimConfig(FD_STEP_S, FD_STEP_S, duration_s),
    )
    res = simulate(case, law=ConstantTurn(a_p))
    rho, h = res.rho, res.t[1] - res.t[0]
    inner = slice(1, len(res.t) - 1)
    diffs = RhoDifferences(inner, res.range[inner] > MIN_RANGE_M,
                           (rho[2:] - 2.0 * rho[1:-1] + rho[:-2]) / h**2, (rho[2:] - rho[:-2]) / (2 * h))
    return case, res, diffs
