"""Engagement metrics: one definition for the simulator, the fake autopilot and replay.

All metrics read a time series of samples taken at the control instants, with
the command held until the next sample (zero-order hold).
:class:`MetricsAccumulator` computes the same metrics for many engagements at
once, sample by sample, without storing the series (the batch simulator's
path); it follows :func:`compute_metrics` definition by definition and agrees
with it to rounding.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

__all__ = ["Metrics", "compute_metrics", "MetricsAccumulator", "saturated_reversals", "SETTLE_BAND_M",
           "STEADY_FROM_S", "LAST_WINDOW_S", "ENTRY_WINDOW_S"]

SETTLE_BAND_M = 1.0
STEADY_FROM_S = 20.0
LAST_WINDOW_S = 10.0
ENTRY_WINDOW_S = 20.0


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


def saturated_reversals(t_s: np.ndarray, a_p_m_s2: np.ndarray, saturated: np.ndarray,
                        window_s: float = ENTRY_WINDOW_S) -> int:
    """Reversals of a saturated command over the first ``window_s`` seconds (from the first sample).

    Take, in time order, the samples with ``t < t[0] + window_s`` whose command saturated (the
    ``saturated`` flag); a reversal is a pair of successive ones whose ``a_P`` have opposite signs.
    Unsaturated samples between the two do not break the pair, so a command that swings from one
    limit to the other through intermediate values counts as much as one that jumps. A bang-bang
    at the control rate gives one reversal per step; a law that saturates once each way, zero or one.
    """
    t = np.asarray(t_s, dtype=float)
    if t.size == 0:
        return 0
    sat = np.asarray(saturated, dtype=bool) & (t < t[0] + window_s)
    signs = np.sign(np.asarray(a_p_m_s2, dtype=float)[sat])
    signs = signs[signs != 0.0]
    return int(np.count_nonzero(signs[1:] != signs[:-1]))


class MetricsAccumulator:
    """:func:`compute_metrics` for ``n_runs`` engagements on one shared time grid, streamed.

    Call :meth:`add` once per sample, in time order, with arrays of one value
    per run; :meth:`finish` returns one :class:`Metrics` per run. The look angle
    is passed as its sine and cosine (the batch simulator never forms the
    angle); the final look angle is ``atan2`` of the last pair, in (-pi, pi].
    Sums are accumulated sample by sample where :func:`compute_metrics` uses
    numpy's pairwise sums, so the two agree to rounding, not bit for bit.

    Parameters
    ----------
    n_runs : int
        Number of engagements.
    t_first_s, t_last_s : float
        Times of the first and last samples (they fix the steady-state and
        last-window masks exactly as :func:`compute_metrics` does).
    """

    def __init__(self, n_runs: int, t_first_s: float, t_last_s: float) -> None:
        if n_runs < 1:
            raise ValueError(f"need at least one run, got {n_runs}")
        if not t_last_s > t_first_s:
            raise ValueError("need at least two samples to compute engagement metrics")
        self.n_runs = n_runs
        self._steady_from = t_first_s + STEADY_FROM_S
        self._last_from = t_last_s - LAST_WINDOW_S
        self._t_first = t_first_s
        zeros = np.zeros(n_runs)
        self._samples = 0
        self._prev_t: float | None = None
        self._prev_a2 = zeros.copy()
        self._energy = zeros.copy()
        self._settle = np.full(n_runs, float(t_first_s))
        self._outside_pending = np.zeros(n_runs, dtype=bool)
        self._steady_count = 0
        self._steady_sq = zeros.copy()
        self._steady_max = zeros.copy()
        self._last_count = 0
        self._last_a = zeros.copy()
        self._last_sin = zeros.copy()
        self._last_cos = zeros.copy()
        self._saturated = np.zeros(n_runs, dtype=np.int64)
        self._min_range = np.full(n_runs, np.inf)
        self._final = (zeros.copy(), zeros.copy(), zeros.copy())

    def add(self, t_s: float, rho_m: np.ndarray, a_p_m_s2: np.ndarray, sin_sigma: np.ndarray,
            cos_sigma: np.ndarray, saturated: np.ndarray, range_m: np.ndarray) -> None:
        """One sample of every run at time ``t_s``."""
        t = float(t_s)
        abs_rho = np.abs(rho_m)
        if self._prev_t is not None:
            self._energy += self._prev_a2 * (t - self._prev_t)
        self._prev_t = t
        self._prev_a2 = a_p_m_s2 * a_p_m_s2
        # Settle time: the sample after the last one outside the band (t_first if none).
        outside = abs_rho >= SETTLE_BAND_M
        # Was outside, now inside: one comparison, and copyto (a boolean index costs a few times more).
        np.copyto(self._settle, t, where=self._outside_pending > outside)
        self._outside_pending = outside
        if t >= self._steady_from:
            self._steady_count += 1
            self._steady_sq += rho_m * rho_m
            np.maximum(self._steady_max, abs_rho, out=self._steady_max)
        if t >= self._last_from:
            self._last_count += 1
            self._last_a += a_p_m_s2
            self._last_sin += sin_sigma
            self._last_cos += cos_sigma
        self._saturated += saturated
        np.minimum(self._min_range, range_m, out=self._min_range)
        # References, not copies: only the last sample's are read, and the caller
        # hands fresh arrays each sample.
        self._final = (a_p_m_s2, sin_sigma, cos_sigma)
        self._samples += 1

    def finish(self) -> list[Metrics]:
        """One :class:`Metrics` per run, in run order."""
        if self._samples < 2:
            raise ValueError("need at least two samples to compute engagement metrics")
        final_a, final_sin, final_cos = (np.asarray(v, dtype=float) for v in self._final)
        final_sigma = np.arctan2(final_sin, final_cos)
        if self._steady_count:
            rms = np.sqrt(self._steady_sq / self._steady_count)
        n = self._last_count
        mean_sigma = np.arctan2(self._last_sin / n, self._last_cos / n)
        out = []
        for i in range(self.n_runs):
            out.append(Metrics(
                settle_time_s=None if self._outside_pending[i] else float(self._settle[i]),
                rho_rms_m=float(rms[i]) if self._steady_count else None,
                rho_max_m=float(self._steady_max[i]) if self._steady_count else None,
                final_aP_mps2=float(final_a[i]),
                final_sigma_rad=float(final_sigma[i]),
                mean_aP_last10_mps2=float(self._last_a[i] / n),
                mean_sigma_last10_rad=float(mean_sigma[i]),
                energy_m2ps3=float(self._energy[i]),
                saturated_fraction=float(self._saturated[i] / self._samples),
                min_range_m=float(self._min_range[i]),
            ))
        return out
