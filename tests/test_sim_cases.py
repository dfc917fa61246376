"""The paper's four cases (tab:initcond) and the claims the paper makes about them."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from companion.guidance.kinematics import PlanarState, relative_state
from companion.guidance.law import Command
from sim.cases import load_case
from sim.engagement import SERIES, simulate

SETTLE_LIMIT_S = 5.0
RMS_LIMIT_M = 0.05


@pytest.fixture(scope="module")
def paper_runs(case_path):
    return {n: simulate(load_case(case_path(n))) for n in (1, 2, 3, 4)}


@pytest.mark.slow
@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_every_paper_case_converges(paper_runs, n):
    m = paper_runs[n].metrics()
    assert m.settle_time_s is not None and m.settle_time_s <= SETTLE_LIMIT_S, m
    assert m.rho_rms_m <= RMS_LIMIT_M, m
    # The command stays bounded and well defined throughout.
    a_p = paper_runs[n].a_P
    assert np.all(np.isfinite(a_p)) and np.max(np.abs(a_p)) <= 98.1


@pytest.mark.slow
def test_case_4_settles_on_the_circle_the_physics_demands(paper_runs):
    res, m = paper_runs[4], paper_runs[4].metrics()
    v_p, r_d = 40.0, 75.0
    assert abs(abs(m.mean_aP_last10_mps2) - v_p**2 / r_d) <= 0.01 * v_p**2 / r_d, m
    assert abs(abs(m.mean_sigma_last10_rad) - math.pi / 2) <= 0.01, m
    last = res.t >= res.t[-1] - 10.0
    # A steady circle needs r thetadot^2 + a_P sin(sigma) = 0, hence a_P sin(sigma) < 0.
    assert np.all(res.a_P[last] * np.sin(res.sigma[last]) < 0.0)


@pytest.mark.slow
@pytest.mark.parametrize("n", [3, 4])
def test_a_start_straight_at_the_target_passes_the_singularity(case_path, n):
    case = load_case(case_path(n))
    # Pursuer heading along the initial LOS: sigma_P(0) = 0, where B = 0.
    case = dataclasses.replace(case, engagement=dataclasses.replace(case.engagement, pursuer_heading_deg=0.0))
    res = simulate(case)
    assert res.sigma[0] == 0.0 and res.singular[0]
    assert res.singular.any() and not res.singular[res.t > 1.0].any()
    m = res.metrics()
    assert m.settle_time_s is not None and m.settle_time_s <= SETTLE_LIMIT_S, m
    assert m.rho_rms_m <= RMS_LIMIT_M, m


@pytest.mark.slow
@pytest.mark.parametrize("n", [1, 3])
def test_the_unknown_curvature_mode_converges(case_path, n):
    case = load_case(case_path(n))
    case = dataclasses.replace(case, law=dataclasses.replace(case.law, curvature="unknown"))
    m = simulate(case).metrics()
    assert m.settle_time_s is not None and m.settle_time_s <= SETTLE_LIMIT_S, m
    assert m.rho_rms_m <= RMS_LIMIT_M, m


def test_the_same_config_gives_the_same_result_bit_for_bit(case_path):
    first = simulate(load_case(case_path(1)), duration_s=5.0)
    second = simulate(load_case(case_path(1)), duration_s=5.0)
    for key in SERIES:
        assert np.array_equal(first.series[key], second.series[key]), key
    assert first.metrics() == second.metrics()


class Hold:
    def __init__(self, a_p):
        self.a_p = a_p

    def reset(self):
        pass

    def step(self, dt_s, rel, ref):
        return Command(self.a_p, self.a_p, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, False, False, False)


def test_rk4_flies_the_exact_circle_of_a_constant_turn(case_path):
    case = load_case(case_path(4))
    case = dataclasses.replace(case, sim=dataclasses.replace(case.sim, duration_s=10.0))
    a_p, v = 16.0, 40.0
    res = simulate(case, law=Hold(a_p))
    # Constant turn from (x0, y0) with heading g0: centre at distance v^2/a to the left.
    radius = v**2 / a_p
    g0 = res.pursuer_heading[0]
    cx = res.pursuer_x[0] - radius * math.sin(g0)
    cy = res.pursuer_y[0] + radius * math.cos(g0)
    dist = np.hypot(res.pursuer_x - cx, res.pursuer_y - cy)
    assert np.max(np.abs(dist - radius)) < 1e-9 * radius
    assert res.pursuer_heading[-1] == pytest.approx(g0 + a_p / v * res.t[-1], rel=1e-12)


@pytest.mark.slow
def test_the_simulator_polar_state_agrees_with_its_cartesian_state(paper_runs):
    res = paper_runs[1]
    i = 12345
    rel = relative_state(
        PlanarState(res.pursuer_x[i], res.pursuer_y[i], 40.0, res.pursuer_heading[i]),
        PlanarState(res.target_x[i], res.target_y[i], 20.0, res.target_heading[i]),
    )
    assert rel.range_m == res.range[i] and rel.look_angle_rad == res.sigma[i]


def test_a_coarser_control_period_holds_the_command(case_path):
    case = load_case(case_path(4))
    coarse = dataclasses.replace(case.sim, control_period_s=0.01, duration_s=30.0)
    case = dataclasses.replace(case, sim=coarse)
    res = simulate(case)
    assert res.t[1] - res.t[0] == pytest.approx(0.01)
    assert len(res.t) == 3001
    m = res.metrics()
    assert m.settle_time_s is not None and m.settle_time_s <= SETTLE_LIMIT_S
