"""Engagement metrics: one definition for every tool."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.metrics import compute_metrics


def _metrics(t, rho, a_p=None, sigma=None, sat=None, rng=None):
    n = len(t)
    return compute_metrics(
        np.asarray(t, float), np.asarray(rho, float),
        np.zeros(n) if a_p is None else np.asarray(a_p, float),
        np.zeros(n) if sigma is None else np.asarray(sigma, float),
        np.zeros(n, bool) if sat is None else np.asarray(sat, bool),
        np.full(n, 100.0) if rng is None else np.asarray(rng, float),
    )


def test_settle_time_is_the_first_instant_after_the_last_excursion():
    t = np.arange(0.0, 30.0, 0.5)
    rho = np.where(t < 4.0, 5.0, 0.1)
    rho[t == 10.0] = -1.0  # |rho| = 1 counts as outside the open band
    assert _metrics(t, rho).settle_time_s == 10.5


def test_a_run_ending_outside_the_band_never_settles():
    t = np.arange(0.0, 30.0, 0.5)
    rho = np.zeros_like(t)
    rho[-1] = 2.0
    assert _metrics(t, rho).settle_time_s is None


def test_rms_and_max_use_only_the_steady_window():
    t = np.arange(0.0, 40.0, 1.0)
    rho = np.where(t < 20.0, 50.0, np.where(t % 2 == 0, 0.3, -0.4))
    m = _metrics(t, rho)
    assert m.rho_max_m == pytest.approx(0.4)
    assert m.rho_rms_m == pytest.approx(math.sqrt((0.09 + 0.16) / 2))


def test_energy_integrates_the_held_command():
    t = np.array([0.0, 1.0, 3.0, 4.0])
    a_p = np.array([2.0, 3.0, 1.0, 100.0])  # the last sample is held for no time
    assert _metrics(t, np.zeros(4), a_p=a_p).energy_m2ps3 == pytest.approx(4 * 1 + 9 * 2 + 1 * 1)


def test_the_mean_look_angle_is_circular():
    t = np.arange(0.0, 30.0, 1.0)
    sigma = np.where(t % 2 == 0, math.pi - 0.1, -math.pi + 0.1)
    # Angles straddling +-pi average near pi, where an arithmetic mean would give about 0.
    assert abs(_metrics(t, np.zeros_like(t), sigma=sigma).mean_sigma_last10_rad) > math.pi - 0.1


def test_saturation_share_and_min_range_are_reported():
    t = np.arange(0.0, 10.0, 1.0)
    m = _metrics(t, np.zeros(10), sat=[1, 1, 0, 0, 0, 0, 0, 0, 0, 0], rng=np.linspace(80, 60, 10))
    assert m.saturated_fraction == 0.2 and m.min_range_m == 60.0
    assert m.rho_rms_m is None  # a 10 s run has no steady window
