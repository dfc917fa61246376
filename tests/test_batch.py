"""The batch simulator and the vectorised pieces agree with their scalar counterparts."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from companion.guidance.baselines import FeedbackLinearisingRangeLaw, LyapunovVectorFieldLaw
from companion.guidance.batch import make_batch_law
from companion.guidance.law import EnclosingLaw
from companion.guidance.riccati import closed_form_gains_batch, solve_closed_form, solve_scipy
from companion.metrics import MetricsAccumulator
from sim.batch import simulate_batch
from sim.cases import load_case, make_sim_config
from sim.engagement import simulate
from sim.sensing import SensingConfig

CASES = Path(__file__).resolve().parents[1] / "configs" / "cases"
TOL = 1e-9
STATE_SERIES = ("pursuer_x", "pursuer_y", "pursuer_heading", "target_x", "target_y", "target_heading",
                "range", "rho")


def paper_cases(duration_s: float = 8.0):
    out = []
    for i in range(1, 5):
        case = load_case(CASES / f"case{i}.toml")
        out.append(dataclasses.replace(case, sim=make_sim_config(case.sim.dt_s, case.sim.control_period_s,
                                                                 duration_s)))
    return out


def assert_agree(cases, law_factory, state_tol=TOL, relative_tol=TOL):
    """States to ``state_tol`` (m, rad); command and metrics to ``relative_tol`` relative to max(1, their
    magnitude)."""
    batch = simulate_batch(cases, law_factory(cases[0]), record=True)
    for j, case in enumerate(cases):
        scalar = simulate(case, law=law_factory(case))
        for key in STATE_SERIES:
            diff = np.max(np.abs(scalar.series[key] - batch.series[key][:, j]))
            assert diff <= state_tol, f"{case.name} {key}: {diff:.3g}"
        scale = max(1.0, float(np.max(np.abs(scalar.a_P))))
        diff = np.max(np.abs(scalar.a_P - batch.series["a_P"][:, j]))
        assert diff <= relative_tol * scale, f"{case.name} a_P: {diff:.3g}"
        assert np.array_equal(scalar.saturated, batch.series["saturated"][:, j]), case.name
        expected, got = scalar.metrics().as_dict(), batch.metrics[j].as_dict()
        for key, value in expected.items():
            if value is None:
                assert got[key] is None, f"{case.name} {key}"
            else:
                assert abs(got[key] - value) <= relative_tol * max(1.0, abs(value)), f"{case.name} {key}"


def test_closed_form_gains_batch_equals_the_scalar_closed_form_bit_for_bit():
    rng = np.random.default_rng(0)
    n = 2000
    a = rng.uniform(0.0, 0.5, n)
    s = rng.uniform(0.01, 1.0, n) * rng.choice([-1.0, 1.0], n)
    c = rng.uniform(-1e3, 1e3, n)
    k_rho, k_rhodot, k_eta = closed_form_gains_batch(a, s, c, 0.01, 1e8, 1e8, 4e4)
    for i in range(n):
        sol = solve_closed_form(a[i], s[i], c[i], 0.01, 1e8, 1e8, 4e4)
        assert (k_rho[i], k_rhodot[i], k_eta[i]) == (sol.k_rho, sol.k_rhodot, sol.k_eta)
    for i in range(0, n, 200):  # and against scipy's solver, the oracle
        sol = solve_scipy(a[i], s[i], c[i], 0.01, 1e8, 1e8, 4e4)
        assert np.allclose([k_rho[i], k_rhodot[i], k_eta[i]], [sol.k_rho, sol.k_rhodot, sol.k_eta],
                           rtol=1e-8, atol=0.0)


def test_closed_form_gains_batch_names_a_singular_element():
    from companion.guidance.riccati import RiccatiError

    with pytest.raises(RiccatiError, match="B = 0"):
        closed_form_gains_batch(np.array([0.1, 0.1]), np.array([0.5, 0.0]), np.zeros(2), 0.01, 1e8, 1e8, 4e4)


def test_metrics_accumulator_equals_compute_metrics():
    result = simulate(paper_cases(30.0)[0])
    s = result.series
    acc = MetricsAccumulator(1, float(s["t"][0]), float(s["t"][-1]))
    for i in range(s["t"].size):
        acc.add(s["t"][i], s["rho"][i:i + 1], s["a_P"][i:i + 1], np.sin(s["sigma"][i:i + 1]),
                np.cos(s["sigma"][i:i + 1]), s["saturated"][i:i + 1], s["range"][i:i + 1])
    streamed = acc.finish()[0].as_dict()
    for key, value in result.metrics().as_dict().items():
        assert streamed[key] == pytest.approx(value, rel=1e-12, abs=1e-15), key


@pytest.mark.slow
def test_paper_cases_enclosing_law_agrees_with_the_scalar_simulator():
    assert_agree(paper_cases(), lambda case: EnclosingLaw(case.law))


def test_the_law_without_its_entry_phase_agrees_with_the_scalar_simulator():
    """``entry_mode = "off"``: one gain row a step, no hand-over row (the straight starts of cases 3 and 4
    pass the singular look angle on the guard alone)."""
    cases = [dataclasses.replace(case, law=dataclasses.replace(case.law, entry_mode="off"),
                                 sim=make_sim_config(0.001, 0.001, 3.0)) for case in paper_cases()]
    assert_agree(cases, lambda case: EnclosingLaw(case.law))


@pytest.mark.slow
@pytest.mark.parametrize("factory", [lambda case: LyapunovVectorFieldLaw(),
                                     lambda case: FeedbackLinearisingRangeLaw()],
                         ids=["lyapunov-vf", "fblin-pd"])
def test_paper_cases_baselines_agree_with_the_scalar_simulator(factory):
    assert_agree(paper_cases(), factory)


@pytest.mark.slow
def test_sensing_lag_and_sub_steps_agree_with_the_scalar_simulator():
    sensing = [SensingConfig(position_noise_m=0.05, velocity_noise_m_s=0.02, telemetry_rate_hz=50.0,
                             delay_s=0.02, drop_probability=0.05, seed=3),
               SensingConfig(response_lag_s=0.05),
               SensingConfig(telemetry_rate_hz=20.0, delay_s=0.01, response_lag_s=0.02, seed=9),
               SensingConfig()]
    cases = [dataclasses.replace(case, sensing=s, sim=make_sim_config(0.001, 0.005, 8.0))
             for case, s in zip(paper_cases(), sensing, strict=True)]
    assert_agree(cases, lambda case: FeedbackLinearisingRangeLaw())
    assert_agree(cases, lambda case: LyapunovVectorFieldLaw())
    assert_agree(cases, lambda case: EnclosingLaw(case.law))


@pytest.mark.parametrize("lags_s", [(0.0, 0.0), (0.05, 0.0), (0.05, 0.02)], ids=["no-lag", "some", "all"])
def test_a_batch_of_still_targets_agrees_with_the_scalar_simulator(lags_s):
    """Still targets only: the batch integrates the pursuers alone, each with or without its lag."""
    still = [dataclasses.replace(case, engagement=dataclasses.replace(case.engagement, target_speed_m_s=0.0),
                                 sensing=SensingConfig(response_lag_s=lags_s[i % 2]),
                                 sim=make_sim_config(0.001, 0.005, 3.0))
             for i, case in enumerate(paper_cases())]
    assert_agree(still, lambda case: EnclosingLaw(case.law))


@pytest.mark.slow
def test_the_measured_drift_mode_agrees_with_the_scalar_simulator():
    cases = [dataclasses.replace(case, law=dataclasses.replace(case.law, curvature="measured"))
             for case in paper_cases()]
    assert_agree(cases, lambda case: EnclosingLaw(case.law))
    lagged = [dataclasses.replace(case, sensing=SensingConfig(telemetry_rate_hz=20.0, delay_s=0.01,
                                                              response_lag_s=0.05, seed=4),
                                  sim=make_sim_config(0.001, 0.005, 8.0)) for case in cases]
    assert_agree(lagged, lambda case: EnclosingLaw(case.law))


@pytest.mark.slow
def test_results_do_not_depend_on_the_number_of_workers():
    cases = paper_cases(3.0)
    one = simulate_batch(cases, workers=1).metrics
    two = simulate_batch(cases, workers=2).metrics
    assert [m.as_dict() for m in one] == [m.as_dict() for m in two]


def test_batch_refuses_what_it_cannot_vectorise():
    case = paper_cases(3.0)[0]
    with pytest.raises(ValueError, match="closed-form"):
        make_batch_law(EnclosingLaw(dataclasses.replace(case.law, riccati="scipy")), 2)
    with pytest.raises(TypeError, match="no vectorised version"):
        simulate_batch([case], law=object())
    other = dataclasses.replace(case, sim=make_sim_config(0.002, 0.002, 3.0))
    with pytest.raises(ValueError, match="share dt"):
        simulate_batch([case, other])
