"""The target filter: convergence and consistency, the gate, re-acquisition, prediction, bad input."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from companion.config import ConfigError, Table, parse_estimator
from companion.guidance.estimation import (
    CLOCK_BACK_S,
    EstimatorParams,
    TargetFilter,
    chi2_quantile,
)


def cv_fixes(rate_hz, duration_s, noise_m, *, v=(3.0, -1.0), p0=(10.0, 20.0), seed=0, velocity_noise=None):
    """(t, x, y, velocity or None, true x, true y) of a constant-velocity target measured with noise."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(int(duration_s * rate_hz)):
        t = k / rate_hz
        x, y = p0[0] + v[0] * t, p0[1] + v[1] * t
        zv = None
        if velocity_noise is not None:
            dv = velocity_noise * rng.standard_normal(2)
            zv = (v[0] + dv[0], v[1] + dv[1])
        out.append((t, x + noise_m * rng.standard_normal(), y + noise_m * rng.standard_normal(), zv, x, y))
    return out


def weaving_fixes(rate_hz, duration_s, accel_m_s2, *, speed=20.0, with_velocity=True, seed=1):
    """A constant-speed target turning with a(t) = accel sin(0.2 t), 1 m / 0.3 m/s noise."""
    rng = np.random.default_rng(seed)
    x = y = heading = 0.0
    dt = 1.0 / rate_hz
    out = []
    for k in range(int(duration_s * rate_hz)):
        t = k * dt
        for _ in range(10):
            h = dt / 10
            heading += accel_m_s2 * math.sin(0.2 * t) / speed * h
            x += speed * math.cos(heading) * h
            y += speed * math.sin(heading) * h
        vel = None
        if with_velocity:
            vel = (speed * math.cos(heading) + 0.3 * rng.standard_normal(),
                   speed * math.sin(heading) + 0.3 * rng.standard_normal())
        out.append((t + dt, x + rng.standard_normal(), y + rng.standard_normal(), vel))
    return out


# ----------------------------------------------------------------------------------------------------
# Convergence, consistency, prediction
# ----------------------------------------------------------------------------------------------------

def test_it_converges_on_a_constant_velocity_target_from_positions_alone():
    # q sized for a target that barely accelerates (the default is sized for 2 m/s^2 weaves).
    f = TargetFilter(EstimatorParams(accel_psd_m2_s3=0.01, position_noise_m=1.0))
    nees = []
    for t, x, y, _, tx, ty in cv_fixes(2.0, 120.0, 1.0):
        assert f.update(t, x, y).outcome in ("started", "accepted")
        e = f.predict(t)
        if t >= 30.0:
            # Normalised estimation error squared of the position: chi-square with 2 dof if consistent.
            nees.append(((e.x_m - tx) ** 2 + (e.y_m - ty) ** 2) / e.sigma_position_m ** 2)
    e = f.predict(120.0)
    assert math.hypot(e.vx_m_s - 3.0, e.vy_m_s + 1.0) < 3.0 * e.sigma_velocity_m_s
    assert e.sigma_velocity_m_s < 0.3 and e.sigma_position_m < 1.0  # below the noise of one fix
    # A constant velocity is a special case of the model: the filter is consistent (somewhat pessimistic,
    # as no acceleration is there to fill its process noise).
    assert 0.5 < np.mean(nees) < 2.0
    assert f.accepted == 240 and f.rejected == 0


def test_a_measured_velocity_is_used_and_tightens_the_estimate():
    with_v, without = TargetFilter(), TargetFilter()
    for t, x, y, zv, *_ in cv_fixes(2.0, 20.0, 1.0, velocity_noise=0.3):
        with_v.update(t, x, y, zv)
        without.update(t, x, y)
    a, b = with_v.predict(19.5), without.predict(19.5)  # at the last fix
    assert a.sigma_velocity_m_s < 0.5 * b.sigma_velocity_m_s
    assert a.sigma_position_m < b.sigma_position_m
    assert math.hypot(a.vx_m_s - 3.0, a.vy_m_s + 1.0) < 3.0 * a.sigma_velocity_m_s


def test_prediction_extrapolates_the_mean_and_grows_the_covariance_without_changing_the_filter():
    q = 1.0
    f = TargetFilter(EstimatorParams(accel_psd_m2_s3=q))
    for t, x, y, zv, *_ in cv_fixes(10.0, 10.0, 0.5, velocity_noise=0.2):
        f.update(t, x, y, zv)
    t0 = f.last_update_s
    now = f.predict(t0)
    later = f.predict(t0 + 2.0)
    assert later.x_m == pytest.approx(now.x_m + 2.0 * now.vx_m_s, abs=1e-12)
    assert later.y_m == pytest.approx(now.y_m + 2.0 * now.vy_m_s, abs=1e-12)
    assert later.age_s == pytest.approx(2.0) and now.age_s == 0.0
    # Velocity variance grows by q dt exactly; the position's by at least q dt^3 / 3.
    assert later.sigma_velocity_m_s ** 2 == pytest.approx(now.sigma_velocity_m_s ** 2 + q * 2.0, rel=1e-9)
    assert later.sigma_position_m ** 2 >= now.sigma_position_m ** 2 + q * 8.0 / 3.0
    assert f.predict(t0) == now  # predicting changed nothing


def test_the_default_gate_keeps_a_target_weaving_at_2_m_s2_at_every_rate():
    for rate in (1.0, 2.0, 10.0, 20.0):
        for with_velocity in (True, False):
            f = TargetFilter()
            fixes = weaving_fixes(rate, 120.0, 2.0, with_velocity=with_velocity)
            outcomes = [f.update(*fix).outcome for fix in fixes]
            # The gate passes 99.99 % of fixes that fit the model; a few refusals are the gate's own rate.
            assert outcomes.count("rejected") <= max(1, len(fixes) // 1000), (rate, with_velocity)


def test_the_chi_square_quantile_matches_scipy():
    from scipy import stats  # the oracle; imported here, not by every worker collecting the suite

    for p in (0.5, 0.99, 0.9999, 0.999999):
        for dof in (2, 4, 6):
            assert chi2_quantile(p, dof) == pytest.approx(stats.chi2.ppf(p, dof), rel=1e-9)
    with pytest.raises(ValueError):
        chi2_quantile(0.99, 3)


# ----------------------------------------------------------------------------------------------------
# The gate and re-acquisition
# ----------------------------------------------------------------------------------------------------

def _tracked(rate=10.0, duration=10.0):
    f = TargetFilter()
    fixes = cv_fixes(rate, duration, 1.0, velocity_noise=0.3)
    for t, x, y, zv, *_ in fixes:
        f.update(t, x, y, zv)
    return f, fixes[-1][0]


def test_the_gate_rejects_a_10_km_outlier_and_tracking_goes_on():
    f, t = _tracked()
    before = f.predict(t + 0.1)
    result = f.update(t + 0.1, 10_000.0, 10_000.0, (3.0, -1.0))
    assert result.outcome == "rejected" and result.nis > result.gate
    assert result.distance_m > 9_000.0
    assert f.predict(t + 0.1) == before._replace(rejected=1)  # the track did not move
    assert f.last_update_s == t  # nor did its age
    for k in range(2, 30):
        tk = t + 0.1 * k
        assert f.update(tk, 10.0 + 3.0 * tk, 20.0 - tk, (3.0, -1.0)).outcome == "accepted"
    e = f.predict(t + 2.9)
    assert math.hypot(e.x_m - (10.0 + 3.0 * (t + 2.9)), e.y_m - (20.0 - (t + 2.9))) < 1.0
    assert (f.rejected, f.reacquisitions) == (1, 0)


def test_scattered_outliers_never_capture_the_track():
    f, t = _tracked()
    rng = np.random.default_rng(3)
    for k in range(1, 11):  # ten in a row, each kilometres from the others
        x, y = rng.uniform(-20_000, 20_000, 2)
        assert f.update(t + 0.1 * k, x, y, (3.0, -1.0)).outcome == "rejected"
    assert f.reacquisitions == 0 and f.consecutive_rejects == 10
    tk = t + 1.1
    assert f.update(tk, 10.0 + 3.0 * tk, 20.0 - tk, (3.0, -1.0)).outcome == "accepted"


def test_a_target_that_really_jumped_is_reacquired_after_consistent_fixes():
    params = EstimatorParams(reacquire_after=3)
    f = TargetFilter(params)
    for t, x, y, zv, *_ in cv_fixes(10.0, 10.0, 1.0, velocity_noise=0.3):
        f.update(t, x, y, zv)
    t0 = f.last_update_s
    jump = 200.0  # e.g. the tracker switched to another vehicle, or its position re-converged
    outcomes = []
    for k in range(1, 6):
        tk = t0 + 0.1 * k
        outcomes.append(f.update(tk, 10.0 + 3.0 * tk + jump, 20.0 - tk, (3.0, -1.0)))
    assert [r.outcome for r in outcomes] == ["rejected", "rejected", "reacquired", "accepted", "accepted"]
    assert outcomes[2].distance_m == pytest.approx(jump, abs=5.0)
    e = f.predict(t0 + 0.5)
    assert abs(e.x_m - (10.0 + 3.0 * (t0 + 0.5) + jump)) < 2.0 and f.reacquisitions == 1


def test_a_track_lost_over_a_long_gap_starts_again_from_the_next_fix():
    params = EstimatorParams(max_position_sigma_m=20.0)
    f, t = TargetFilter(params), 0.0
    for t, x, y, zv, *_ in cv_fixes(10.0, 5.0, 1.0, velocity_noise=0.3):
        f.update(t, x, y, zv)
    # q t^3 / 3 > 20^2 after about 11 s: a fix after 30 s starts a new track wherever it is.
    result = f.update(t + 30.0, 5_000.0, 0.0, (0.0, 0.0))
    assert result.outcome == "started" and f.restarts == 1
    assert f.predict(t + 30.0).x_m == 5_000.0


# ----------------------------------------------------------------------------------------------------
# Time and bad input
# ----------------------------------------------------------------------------------------------------

def test_a_late_fix_is_dropped_and_a_clock_that_went_back_restarts_the_track():
    f, t = _tracked()
    state = f.predict(t)
    assert f.update(t - 0.2, 0.0, 0.0).outcome == "late"
    assert f.predict(t) == state and f.late == 1
    assert f.update(t, 10.0 + 3.0 * t, 20.0 - t).outcome == "accepted"  # the same instant is not late
    result = f.update(t - CLOCK_BACK_S - 0.5, 1.0, 2.0, (0.0, 0.0))  # autopilot reboot: a new time base
    assert result.outcome == "started" and f.last_update_s == t - CLOCK_BACK_S - 0.5 and f.restarts == 1


@pytest.mark.parametrize("bad", [
    (math.nan, 1.0, 2.0, None), (5.0, math.inf, 2.0, None), (5.0, 1.0, math.nan, None),
    (5.0, 1.0, 2.0, (math.nan, 0.0)), (5.0, 1.0, 2.0, (0.0, -math.inf)),
])
def test_non_finite_input_is_rejected_and_changes_nothing(bad):
    f, t = _tracked()
    state = f.predict(t)
    assert f.update(*bad).outcome == "invalid"
    assert f.invalid == 1 and f.predict(t) == state
    assert f.predict(math.nan) is None
    assert TargetFilter().update(*bad).outcome == "invalid"  # nor does it start a track


def test_without_a_measured_velocity_the_filter_is_ready_only_after_two_fixes():
    f = TargetFilter()
    f.update(0.0, 1.0, 2.0)
    assert f.initialised and not f.ready
    f.update(0.5, 2.0, 2.0)
    assert f.ready
    g = TargetFilter()
    g.update(0.0, 1.0, 2.0, (1.0, 0.0))
    assert g.ready


# ----------------------------------------------------------------------------------------------------
# Parameters
# ----------------------------------------------------------------------------------------------------

def test_the_defaults_are_the_cv_filter():
    p = parse_estimator(Table({}, "target.estimator"))
    assert p == EstimatorParams() and p.kind == "cv"


@pytest.mark.parametrize("table, message", [
    ({"kind": "imm"}, "kind: must be one of cv, none"),
    ({"accel_psd_m2_s3": 0.0}, "accel_psd_m2_s3: must be > 0"),
    ({"position_noise_m": -1.0}, "position_noise_m: must be > 0"),
    ({"gate_probability": 1.0}, "gate_probability must be in [0.5, 1)"),
    ({"reacquire_after": 1}, "reacquire_after: must be >= 2"),
    ({"max_position_sigma_m": 2.0}, "must exceed 3 x position_noise_m"),
    ({"gate": 0.99}, "unknown key(s) 'gate'"),
])
def test_bad_estimator_parameters_are_one_clear_error(table, message):
    with pytest.raises(ConfigError) as info:
        parse_estimator(Table(table, "cfg.toml.target.estimator"))
    assert message in str(info.value) and "target.estimator" in str(info.value)


def test_bad_target_latency_in_a_companion_config_is_one_clear_error(tmp_path):
    from companion.companion_config import load_companion_config

    configs = Path(__file__).resolve().parents[1] / "configs" / "companion"
    text = (configs / "fake-arducopter.toml").read_text()
    for line, message in (("latency_s = -0.2", "latency_s: must be >= 0"),
                          ("latency_s = 9.0", "latency_s must be in [0, 5] s"),
                          ('[target.estimator]\nkind = "kalman"', "kind: must be one of cv, none")):
        path = tmp_path / "bad.toml"
        path.write_text(text.replace('link = "any"\n', f'link = "any"\n{line}\n', 1))
        with pytest.raises(ConfigError, match=re.escape(message)):
            load_companion_config(path)
