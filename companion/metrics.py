"""Engagement metrics: one definition for the simulator, the fake autopilot and replay.

All metrics read a time series of samples taken at the control instants, with
the command held until the next sample (zero-order hold).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

__all__ = ["Metrics", "compute_metrics", "SETTLE_BAND_M", "STEADY_FROM_S", "LAST_WINDOW_S"]

SETTLE_BAND_M = 1.0
STEADY_FROM_S = 20.0
LAST_WINDOW_S = 10.0


@dataclass(frozen=True)
class Metrics:
    """Summary of one engagement. Keys are those of ``enclose sim --json``.

    Attributes
    ----------
    settle_time_s : float or None
        First time after which ``|rho| < 1 m`` holds to the end; None if never.
    rho_rms_m, rho_max_m : float or None
        RMS and maximum of ``|rho|`` over samples with ``t >= 20 s``; None if
        the run is shorter.
    final_aP_mps2, final_sigma_rad : float
        Last commanded ``a_P`` and last look angle.
    mean_aP_last10_mps2, mean_sigma_last10_rad : float
        Mean ``a_P`` and circular mean of ``sigma_P`` over the last 10 s.
    energy_m2ps3 : float
        Control energy ``int a_P^2 dt`` with the command held between samples.
    saturated_fraction : float
        Fraction of control steps whose command saturated.
    min_range_m : float
        Smallest range over the run.
    """

    settle_time_s: float | None
    rho_rms_m: float | None
    rho_max_m: float | None
    final_aP_mps2: float
    final_sigma_rad: float
    mean_aP_last10_mps2: float
    mean_sigma_last10_rad: float
    energy_m2ps3: float
    saturated_fraction: float
    min_range_m: float

    def as_dict(self) -> dict[str, float | None]:
        return asdict(self)


def _settle_time(t: np.ndarray, rho: np.ndarray) -> float | None:
    outside = np.flatnonzero(np.abs(rho) >= SETTLE_BAND_M)
    if outside.size == 0:
        return float(t[0])
    last = int(outside[-1])
    if last + 1 >= t.size:
        return None
    return float(t[last + 1])


def compute_metrics(
    t_s: np.ndarray,
    rho_m: np.ndarray,
    a_p_m_s2: np.ndarray,
    sigma_rad: np.ndarray,
    saturated: np.ndarray,
    range_m: np.ndarray,
) -> Metrics:
    """Metrics of one engagement from its sampled series (all arrays of one length)."""
    t = np.asarray(t_s, dtype=float)
    if t.size < 2:
        raise ValueError("need at least two samples to compute engagement metrics")
    rho = np.asarray(rho_m, dtype=float)
    a_p = np.asarray(a_p_m_s2, dtype=float)
    sigma = np.asarray(sigma_rad, dtype=float)
    steady = t >= t[0] + STEADY_FROM_S
    if np.any(steady):
        rho_rms = float(np.sqrt(np.mean(rho[steady] ** 2)))
        rho_max = float(np.max(np.abs(rho[steady])))
    else:
        rho_rms = rho_max = None
    last = t >= t[-1] - LAST_WINDOW_S
    hold = np.diff(t)
    return Metrics(
        settle_time_s=_settle_time(t, rho),
        rho_rms_m=rho_rms,
        rho_max_m=rho_max,
        final_aP_mps2=float(a_p[-1]),
        final_sigma_rad=float(sigma[-1]),
        mean_aP_last10_mps2=float(np.mean(a_p[last])),
        mean_sigma_last10_rad=float(
            math.atan2(np.mean(np.sin(sigma[last])), np.mean(np.cos(sigma[last])))
        ),
        energy_m2ps3=float(np.sum(a_p[:-1] ** 2 * hold)),
        saturated_fraction=float(np.mean(np.asarray(saturated, dtype=bool))),
        min_range_m=float(np.min(range_m)),
    )
