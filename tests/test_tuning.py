"""Gain design (companion/guidance/tuning.py) and ``enclose tune``.

The design's predictions are checked against independent computations: the Riccati closed form, the
eigenvalues of the loop discretised with its delay as a shift register, and a time-domain simulation
of the linearised loop. Every shipped [law] table must be what its recorded ``enclose tune`` command
prints.
"""

from __future__ import annotations

import dataclasses
import math
import re
import shlex
from pathlib import Path

import numpy as np
import pytest
from scipy.linalg import expm

from companion.companion_config import load_companion_config
from companion.guidance.riccati import solve_closed_form
from companion.guidance.tuning import (
    DesignGoals,
    VehicleSensing,
    design,
    range_loop_margins,
    range_loop_poles,
    sta_limit_cycle,
)
from enclose.cli import main
from enclose.commands.tune import parse_printed

ROOT = Path(__file__).resolve().parents[1]

VEHICLES = {
    "copter": VehicleSensing(speed_m_s=8.0, a_max_m_s2=4.0, r_d_m=35.0, lag_s=0.15, gain=1.02,
                             telemetry_rate_hz=10.0, control_rate_hz=20.0, position_noise_m=0.1,
                             velocity_noise_m_s=0.05, target_speed_max_m_s=3.0, target_accel_max_m_s2=0.5,
                             target_jerk_max_m_s3=0.1, target_turn_rate_max_rad_s=0.3),
    "slow-copter": VehicleSensing(speed_m_s=6.0, a_max_m_s2=3.0, r_d_m=30.0, lag_s=0.55, gain=0.68,
                                  delay_s=0.15, telemetry_rate_hz=5.0, control_rate_hz=20.0),
    "plane": VehicleSensing(speed_m_s=22.0, a_max_m_s2=9.0, r_d_m=180.0, lag_s=0.8, gain=0.72,
                            delay_s=0.05, telemetry_rate_hz=10.0, control_rate_hz=20.0),
}


def test_the_riccati_gains_at_zero_los_rate_are_the_double_integrators_lqr():
    q1, q2, r = 3.0, 0.7, 2.5
    sol = solve_closed_form(0.0, 1.0, 0.0, 0.01, q1, q2, r)
    assert sol.k_rho == pytest.approx(math.sqrt(q1 / r), rel=1e-12)
    assert sol.k_rhodot == pytest.approx(math.sqrt(2.0 * math.sqrt(q1 / r) + q2 / r), rel=1e-12)


def _loop_gains(d, v: VehicleSensing) -> tuple[float, float, float]:
    """``(a, k_rho, k_rhodot)`` of the designed law on the circle, from the Riccati closed form."""
    a = (v.speed_m_s / v.r_d_m) ** 2
    sol = solve_closed_form(a, 1.0, 0.0, d.law.lam, d.law.q1, d.law.q2, d.law.r_weight)
    return a, sol.k_rho, sol.k_rhodot


@pytest.mark.parametrize("name", sorted(VEHICLES))
def test_the_design_meets_its_margins(name):
    v = VEHICLES[name]
    goals = DesignGoals()
    d = design(v, goals)
    a, k_rho, k_rhodot = _loop_gains(d, v)
    margins = range_loop_margins(v.gain * k_rho, v.gain * k_rhodot, a, v.lag_s, v.effective_delay_s)
    _, pm, dm = (float(x) for x in margins)
    # The table is rounded to four figures; the margins hold to that rounding.
    assert math.degrees(pm) >= goals.phase_margin_deg - 0.2
    assert dm >= goals.delay_margin_factor * v.margin_delay_s
    assert all(p.real < 0.0 for p in d.report.poles)
    # The loop is sized to the vehicle, far from the paper's -50 rad/s.
    assert max(abs(p) for p in d.report.poles) < 10.0


def _discrete_loop_poles(k_rho, k_rhodot, a, gain, tau, delay, h):
    """Continuous-time equivalents ln(lambda)/h of the loop sampled at h, the delay as a shift register."""
    n_delay = int(round(delay / h))
    a_c = np.array([[0.0, 1.0, 0.0], [-a, 0.0, gain], [0.0, 0.0, -1.0 / tau]])
    b_c = np.array([0.0, 0.0, 1.0 / tau])
    m = expm(np.block([[a_c, b_c[:, None]], [np.zeros((1, 4))]]) * h)
    phi, gam = m[:3, :3], m[:3, 3]
    size = 3 + n_delay
    big = np.zeros((size, size))
    big[:3, :3] = phi
    k = np.array([-k_rho, -k_rhodot, 0.0])
    if n_delay == 0:
        big[:3, :3] += np.outer(gam, k)
    else:
        big[:3, 3 + n_delay - 1] = gam          # the oldest command is applied
        big[3, :3] = k                          # the newest command enters the register
        for i in range(1, n_delay):
            big[3 + i, 3 + i - 1] = 1.0
    lam = np.linalg.eigvals(big)
    lam = lam[np.abs(lam) > 1e-12]
    return np.log(lam.astype(complex)) / h


@pytest.mark.parametrize("name", sorted(VEHICLES))
def test_the_predicted_poles_are_those_of_the_discretised_delay_loop(name):
    v = VEHICLES[name]
    d = design(v)
    a, k_rho, k_rhodot = _loop_gains(d, v)
    h = 1e-3
    delay = round(v.effective_delay_s / h) * h
    predicted = range_loop_poles(k_rho, k_rhodot, a, v.gain, v.lag_s, delay)
    discrete = _discrete_loop_poles(k_rho, k_rhodot, a, v.gain, v.lag_s, delay, h)
    for p in predicted:
        nearest = discrete[np.argmin(np.abs(discrete - p))]
        assert abs(nearest - p) < 0.01 * max(1.0, abs(p)), (p, nearest)
    # Nothing of the sampled loop lies to the right of the predicted rightmost pole.
    assert max(discrete.real) == pytest.approx(max(p.real for p in predicted), abs=0.01)


@pytest.mark.parametrize("name", sorted(VEHICLES))
def test_a_simulated_impulse_response_decays_and_rings_as_the_dominant_poles_say(name):
    v = VEHICLES[name]
    d = design(v)
    a, k_rho, k_rhodot = _loop_gains(d, v)
    tau, delay, h = v.lag_s, v.effective_delay_s, 1e-3
    n_delay = int(round(delay / h))
    poles = range_loop_poles(k_rho, k_rhodot, a, v.gain, tau, n_delay * h)
    # Euler-free: the exact sampled plant (ZOH over h) with the command delayed by n_delay steps.
    a_c = np.array([[0.0, 1.0, 0.0], [-a, 0.0, v.gain], [0.0, 0.0, -1.0 / tau]])
    m = expm(np.block([[a_c, np.array([[0.0], [0.0], [1.0 / tau]])], [np.zeros((1, 4))]]) * h)
    phi, gam = m[:3, :3], m[:3, 3]
    x = np.array([0.0, 1.0, 0.0])                 # an impulse in rhodot
    queue = [0.0] * n_delay
    t_end = 12.0 / min(-p.real for p in poles)
    rho = []
    for _ in range(int(t_end / h)):
        u = -(k_rho * x[0] + k_rhodot * x[1])
        queue.append(u)
        x = phi @ x + gam * queue.pop(0)
        rho.append(x[0])
    rho = np.abs(np.array(rho))
    t = h * np.arange(1, rho.size + 1)
    slowest = max(poles, key=lambda p: p.real)
    # Late in the response only the slowest pole (pair) is left: the envelope decays at its rate.
    late = (t > 0.5 * t_end) & (rho > 1e-300)
    window = int(round((2.0 * math.pi / abs(slowest.imag) if abs(slowest.imag) > 1e-6 else 1.0) / h))
    env_t, env = [], []
    for start in range(np.flatnonzero(late)[0], rho.size - window, window):
        seg = rho[start:start + window]
        env_t.append(t[start + int(np.argmax(seg))])
        env.append(seg.max())
    slope = np.polyfit(env_t, np.log(env), 1)[0]
    assert slope == pytest.approx(slowest.real, rel=0.05)


def test_the_limit_cycle_amplitude_scales_with_lag_and_vanishes_without_it():
    kappa = 1.0 / 6.0
    small, large = (float(sta_limit_cycle(tau, 0.05, 1.0, kappa)) for tau in (0.2, 0.6))
    assert 0.0 < small < large
    assert float(sta_limit_cycle(0.0, 0.0, 1.0, kappa)) == 0.0


def test_noise_lowers_the_super_twisting_gain_and_the_report_says_what_is_certified():
    quiet = dataclasses.replace(VEHICLES["copter"], velocity_noise_m_s=0.0, lag_s=0.0, delay_s=0.0,
                                telemetry_rate_hz=0.0, control_rate_hz=1000.0)
    noisy = dataclasses.replace(quiet, velocity_noise_m_s=0.3)
    dq, dn = design(quiet), design(noisy)
    assert dn.law.alpha1 < dq.law.alpha1
    assert dn.report.certified_rate_bound_m_s3 < dn.report.disturbance_rate_bound_m_s3
    # Without noise and lag nothing caps the gains: Levant's condition is met for the whole bound.
    certified, needed = dq.report.certified_rate_bound_m_s3, dq.report.disturbance_rate_bound_m_s3
    assert certified == pytest.approx(needed, rel=1e-3)
    c, a1, a2 = dq.report.certified_rate_bound_m_s3, dq.law.alpha1, dq.law.alpha2
    assert a2 > c and a1 * a1 >= 4.0 * c * (a2 + c) / (a2 - c) * (1.0 - 1e-3)


def test_more_lag_gives_a_slower_loop_for_every_law():
    base = VEHICLES["copter"]
    fast, slow = design(base), design(dataclasses.replace(base, lag_s=0.6))
    assert slow.report.bandwidth_rad_s < fast.report.bandwidth_rad_s
    assert slow.fblin.omega_n_rad_s < fast.fblin.omega_n_rad_s
    assert slow.vector_field.heading_gain_rad_s < fast.vector_field.heading_gain_rad_s


def _shipped_tables():
    for path in sorted((ROOT / "configs" / "companion").glob("*.toml")):
        match = re.search(r"^# Produced by: enclose tune (.*)$", path.read_text(), re.MULTILINE)
        yield path, match


@pytest.mark.parametrize("path,match", list(_shipped_tables()), ids=lambda x: getattr(x, "name", ""))
def test_enclose_tune_reproduces_every_shipped_law_table(path, match, capsys):
    assert match is not None, f"{path.name}: no '# Produced by: enclose tune ...' comment in its [law] table"
    assert main(["tune", *shlex.split(match.group(1))]) == 0
    printed = capsys.readouterr().out
    assert parse_printed(printed) == load_companion_config(path).law
    assert f"# Produced by: enclose tune {match.group(1)}" in printed


@pytest.mark.parametrize("argv,message", [
    (["--speed-m-s", "8", "--a-max-m-s2", "4"], "--r-d-m"),
    (["--speed-m-s", "8", "--a-max-m-s2", "1", "--r-d-m", "35"], "v^2 / r_d"),
    (["--speed-m-s", "8", "--a-max-m-s2", "4", "--r-d-m", "35", "--lag-s", "-1"], "lag_s"),
])
def test_a_bad_description_is_one_clear_line(argv, message, capsys):
    assert main(["tune", *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0]


def test_the_identified_response_and_a_toml_table_feed_the_design(tmp_path, capsys):
    ident = tmp_path / "id.json"
    ident.write_text('{"lag_s": 0.42, "delay_s": 0.08, "gain": 0.8}')
    cfg = tmp_path / "v.toml"
    cfg.write_text("[tune]\nspeed_m_s = 8.0\na_max_m_s2 = 4.0\nr_d_m = 35.0\nlag_s = 0.1\n"
                   "phase_margin_deg = 50.0\n")
    assert main(["tune", str(cfg), "--identified", str(ident)]) == 0
    out = capsys.readouterr().out
    law = parse_printed(out)
    assert "lag 0.42 s, delay 0.08 s" in out and "gain 0.8," in out
    expected = design(VehicleSensing(speed_m_s=8.0, a_max_m_s2=4.0, r_d_m=35.0, lag_s=0.42, delay_s=0.08,
                                     gain=0.8), DesignGoals(phase_margin_deg=50.0)).law
    assert law == expected


@pytest.mark.parametrize("name", sorted(VEHICLES))
def test_the_measured_drift_design_gives_both_range_laws_the_same_loop(name):
    """curvature = "measured": the SDRE acts on the double integrator the feed-forward leaves, the loop
    of the feedback-linearising baseline, so the same bandwidth search gives both the same poles."""
    v = VEHICLES[name]
    goals = DesignGoals(curvature="measured")
    d = design(v, goals)
    assert d.law.curvature == "measured"
    sol = solve_closed_form(0.0, 1.0, 0.0, d.law.lam, d.law.q1, d.law.q2, d.law.r_weight)
    wn, zeta = d.fblin.omega_n_rad_s, d.fblin.zeta
    assert sol.k_rho == pytest.approx(wn * wn, rel=2e-3)
    assert sol.k_rhodot == pytest.approx(2.0 * zeta * wn, rel=2e-3)
    _, pm, dm = (float(x) for x in range_loop_margins(v.gain * sol.k_rho, v.gain * sol.k_rhodot, 0.0,
                                                       v.lag_s, v.effective_delay_s))
    assert math.degrees(pm) >= goals.phase_margin_deg - 0.2
    assert dm >= goals.delay_margin_factor * v.margin_delay_s
    assert all(p.real < 0.0 for p in d.report.poles)
    # Only the target's maneuver is left to the super-twisting term: a smaller bound than with the
    # curvature unknown, where the target maneuvers at all.
    unknown = design(v, DesignGoals(curvature="unknown"))
    if v.target_accel_max_m_s2 > 0.0:
        assert d.report.disturbance_rate_bound_m_s3 < unknown.report.disturbance_rate_bound_m_s3
    else:
        assert d.report.disturbance_rate_bound_m_s3 == unknown.report.disturbance_rate_bound_m_s3 == 0.0
