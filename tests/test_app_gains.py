"""The shipped per-vehicle gains give a stable range-error loop once the vehicle's lag is included.

Two checks per ``configs/companion/fake-*.toml``:

1. Linearised loop. On the enclosing circle (``sigma_P = +-pi/2``, ``thetadot ~ v_P / r_d``) the range
   error obeys ``rho'' = thetadot^2 rho + s a`` with ``s = sin(sigma_P)``. The applied acceleration ``a``
   follows the command through a first-order lag ``tau`` (bank lag of a plane, velocity/lean lag of a
   copter) plus half a control period (zero-order hold), and the nominal command is
   ``a_cmd = -(k_rho rho + k_rhodot rhodot)`` from the closed-form Riccati solution. The closed-loop
   poles of that third-order system must lie in the left half plane.
2. Planar simulation with the lag and the acceleration limit, against the scenario's target and
   reference: |rho| must settle.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from companion.app import load_companion_config
from companion.guidance.kinematics import PlanarState, relative_state
from companion.guidance.law import EnclosingLaw, LawParams
from companion.guidance.riccati import solve_closed_form
from sim.scenario import TargetTrajectory, load_scenario

ROOT = Path(__file__).resolve().parents[1]

# profile: (effective lateral lag in s, the vehicle's acceleration limit in m/s^2)
VEHICLES = {
    "arducopter": (0.4, 5.0),   # velocity loop 0.5 s with acceleration feed-forward, jerk-limited
    "arduplane": (0.6, 9.8),    # bank lag of the stock SITL plane; g tan(45 deg)
    "px4": (0.55, 3.0),         # MPC_XY_VEL_P_ACC = 1.8 1/s, MPC_ACC_HOR = 3 m/s^2, no feed-forward
}
PAPER = LawParams()


def closed_loop_poles(law: LawParams, v_p: float, r_d: float, tau_s: float, period_s: float) -> np.ndarray:
    """Poles of the linearised range-error loop with a first-order actuator lag (see the module docstring)."""
    thetadot = v_p / r_d
    a = thetadot * thetadot
    s = 1.0
    sol = solve_closed_form(a, s, 0.0, law.lam, law.q1, law.q2, law.r_weight)
    tau = tau_s + 0.5 * period_s
    # x = [rho, rhodot, a_applied]
    m = np.array([
        [0.0, 1.0, 0.0],
        [a, 0.0, s],
        [-sol.k_rho / tau, -sol.k_rhodot / tau, -1.0 / tau],
    ])
    return np.linalg.eigvals(m)


def test_that_the_papers_weights_put_a_pole_near_minus_50():
    poles = closed_loop_poles(PAPER, 40.0, 75.0, 0.0 + 1e-6, 0.0)
    assert min(p.real for p in poles if abs(p.real) < 1e5) == pytest.approx(-50.0, rel=0.05)


@pytest.mark.parametrize("profile", sorted(VEHICLES))
def test_that_the_shipped_gains_are_stable_with_the_vehicle_lag(profile):
    cfg = load_companion_config(ROOT / "configs" / "companion" / f"fake-{profile}.toml")
    tau, _ = VEHICLES[profile]
    r_d = cfg.reference.at(0.0).r_d_m
    poles = closed_loop_poles(cfg.law, cfg.vehicle.speed_m_s, r_d, tau, 1.0 / cfg.link.position_rate_hz)
    assert all(p.real < -0.2 for p in poles), f"{profile}: poles {poles}"
    damping = min(-p.real / abs(p) for p in poles)
    assert damping > 0.4, f"{profile}: damping ratio {damping:.2f}"
    # The paper's weights with the same lag leave an almost undamped oscillation near 10 rad/s (and would
    # command several g): the reason the gains are per vehicle.
    paper = closed_loop_poles(PAPER, cfg.vehicle.speed_m_s, r_d, tau, 1.0 / cfg.link.position_rate_hz)
    assert min(-p.real / abs(p) for p in paper) < 0.1


def planar_with_lag(profile: str, duration_s: float = 100.0):
    """Pursuer with a first-order lag and limit on its lateral acceleration, the scenario's target."""
    cfg = load_companion_config(ROOT / "configs" / "companion" / f"fake-{profile}.toml")
    scenario = load_scenario(ROOT / "configs" / "scenarios" / f"{profile}-maneuvering.toml")
    tau, a_lim = VEHICLES[profile]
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
        out.append((t, cmd.range_error))
        for _ in range(n):
            a_applied += (cmd.lateral_accel - a_applied) * h / tau
            a_applied = max(-a_lim, min(a_lim, a_applied))
            x += v * math.cos(gamma) * h
            y += v * math.sin(gamma) * h
            gamma += a_applied / v * h
            t += h
    return np.array(out)


@pytest.mark.parametrize("profile", sorted(VEHICLES))
def test_that_a_planar_engagement_with_the_lag_settles(profile):
    run = planar_with_lag(profile)
    late = run[run[:, 0] >= 40.0, 1]
    rms = np.sqrt(np.mean(late ** 2))
    assert rms < 0.5, f"{profile}: RMS rho after 40 s = {rms:.2f} m"
    assert np.max(np.abs(late)) < 1.5
