"""The shipped per-vehicle gains give a stable range-error loop once the vehicle's lag is included.

The vehicle each table was designed for is read from its ``# Produced by: enclose tune ...`` comment
(response gain, lag, delay, rates), so these checks follow the table rather than a second copy of the
figures. Two checks per ``configs/companion/fake-*.toml``:

1. Linearised loop, as the SDC model sees it. On the enclosing circle (``sigma_P = +-pi/2``,
   ``thetadot ~ v_P / r_d``) the SDC model of the range error is ``rho'' = thetadot^2 rho + s a`` with
   ``s = sin(sigma_P)``. The applied acceleration ``a`` follows ``gain`` times the command through a
   first-order lag ``tau`` plus the delay and holds (as one more lag here), and the nominal command is
   ``a_cmd = -(k_rho rho + k_rhodot rhodot)`` from the closed-form Riccati solution. The closed-loop
   poles of that third-order system must lie in the left half plane, well damped. (The design itself
   uses the circle's true linearisation ``rho'' = -thetadot^2 rho + s a`` and the exact delay:
   tests/test_tuning.py.)
2. Planar simulation with the lag, the response gain and the airframe's acceleration limit, against
   the scenario's target and reference: |rho| must settle.
"""

from __future__ import annotations

import math
import re
import shlex
from pathlib import Path

import numpy as np
import pytest

from companion.companion_config import load_companion_config
from companion.guidance.kinematics import PlanarState, relative_state
from companion.guidance.law import EnclosingLaw, LawParams
from companion.guidance.riccati import solve_closed_form
from enclose.cli import build_parser
from enclose.commands.tune import inputs
from sim.scenario import TargetTrajectory, load_scenario

ROOT = Path(__file__).resolve().parents[1]

# profile: the airframe's acceleration limit in m/s^2 (the [law] a_max sits below it)
AIRFRAME_LIMIT = {"arducopter": 5.0, "arduplane": 9.8, "px4": 3.0}
PROFILES = sorted(AIRFRAME_LIMIT)
PAPER = LawParams()


def described_vehicle(profile: str):
    """The description the shipped table was designed for, from its ``Produced by`` command."""
    text = (ROOT / "configs" / "companion" / f"fake-{profile}.toml").read_text()
    match = re.search(r"^# Produced by: enclose tune (.*)$", text, re.MULTILINE)
    assert match, f"fake-{profile}.toml: no 'Produced by: enclose tune' comment"
    vehicle, _ = inputs(build_parser().parse_args(["tune", *shlex.split(match.group(1))]))
    return vehicle


def closed_loop_poles(law: LawParams, v_p: float, r_d: float, tau_s: float, delay_s: float,
                      gain: float = 1.0) -> np.ndarray:
    """Poles of the linearised range-error loop with a first-order actuator lag (see the module docstring)."""
    thetadot = v_p / r_d
    a = thetadot * thetadot
    s = 1.0
    sol = solve_closed_form(a, s, 0.0, law.lam, law.q1, law.q2, law.r_weight)
    tau = tau_s + delay_s
    # x = [rho, rhodot, a_applied]
    m = np.array([
        [0.0, 1.0, 0.0],
        [a, 0.0, s],
        [-gain * sol.k_rho / tau, -gain * sol.k_rhodot / tau, -1.0 / tau],
    ])
    return np.linalg.eigvals(m)


def test_the_papers_weights_put_a_pole_near_minus_50():
    poles = closed_loop_poles(PAPER, 40.0, 75.0, 0.0 + 1e-6, 0.0)
    assert min(p.real for p in poles if abs(p.real) < 1e5) == pytest.approx(-50.0, rel=0.05)


@pytest.mark.parametrize("profile", PROFILES)
def test_the_shipped_gains_are_stable_with_the_vehicle_lag(profile):
    cfg = load_companion_config(ROOT / "configs" / "companion" / f"fake-{profile}.toml")
    v = described_vehicle(profile)
    r_d = cfg.reference.at(0.0).r_d_m
    assert (v.speed_m_s, v.r_d_m) == (cfg.vehicle.speed_m_s, r_d)
    assert cfg.law.a_max_m_s2 == pytest.approx(v.a_max_m_s2 / v.gain, rel=1e-3)
    poles = closed_loop_poles(cfg.law, cfg.vehicle.speed_m_s, r_d, v.lag_s, v.effective_delay_s, v.gain)
    assert all(p.real < -0.2 for p in poles), f"{profile}: poles {poles}"
    damping = min(-p.real / abs(p) for p in poles)
    assert damping > 0.4, f"{profile}: damping ratio {damping:.2f}"
    # The paper's weights with the same lag leave a barely damped oscillation near 10 rad/s, with a range
    # gain well over an order of magnitude stiffer: the reason the gains are per vehicle.
    paper = closed_loop_poles(PAPER, cfg.vehicle.speed_m_s, r_d, v.lag_s, v.effective_delay_s, v.gain)
    assert min(-p.real / abs(p) for p in paper) < damping / 3.0
    a = (cfg.vehicle.speed_m_s / r_d) ** 2
    paper_gain = solve_closed_form(a, 1.0, 0.0, PAPER.lam, PAPER.q1, PAPER.q2, PAPER.r_weight).k_rho
    shipped_gain = solve_closed_form(a, 1.0, 0.0, cfg.law.lam, cfg.law.q1, cfg.law.q2, cfg.law.r_weight).k_rho
    assert paper_gain > 20.0 * shipped_gain


def planar_with_lag(profile: str, duration_s: float = 100.0):
    """Pursuer with a first-order lag and limit on its lateral acceleration, the scenario's target."""
    cfg = load_companion_config(ROOT / "configs" / "companion" / f"fake-{profile}.toml")
    scenario = load_scenario(ROOT / "configs" / "scenarios" / f"{profile}-maneuvering.toml")
    v = described_vehicle(profile)
    tau, gain, a_lim = v.lag_s, v.gain, AIRFRAME_LIMIT[profile]
    law = EnclosingLaw(cfg.law)
    target = TargetTrajectory(scenario.target, 0.01)
    v = cfg.vehicle.speed_m_s
    x, y = scenario.vehicle.east_m, scenario.vehicle.north_m
    gamma = math.pi / 2 - math.radians(scenario.vehicle.heading_deg)
    a_applied, h, period = 0.0, 0.01, 1.0 / cfg.link.position_rate_hz
    n = int(round(period / h))
    t, out = 0.0, []
    for _ in range(int(duration_s / period)):
        ts = target.at(t)
        rel = relative_state(PlanarState(x, y, v, gamma),
                             PlanarState(ts.east_m, ts.north_m, ts.speed_m_s, ts.heading_rad))
        cmd = law.step(period, rel, cfg.reference.at(t))
        out.append((t, cmd.range_error_m))
        for _ in range(n):
            a_applied += (gain * cmd.lateral_accel_m_s2 - a_applied) * h / tau
            a_applied = max(-a_lim, min(a_lim, a_applied))
            x += v * math.cos(gamma) * h
            y += v * math.sin(gamma) * h
            gamma += a_applied / v * h
            t += h
    return np.array(out)


@pytest.mark.parametrize("profile", PROFILES)
def test_a_planar_engagement_with_the_lag_settles(profile):
    run = planar_with_lag(profile)
    late = run[run[:, 0] >= 40.0, 1]
    rms = np.sqrt(np.mean(late ** 2))
    assert rms < 0.5, f"{profile}: RMS rho after 40 s = {rms:.2f} m"
    assert np.max(np.abs(late)) < 1.5
