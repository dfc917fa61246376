"""The batch simulator flies shapes r_d(phi, t) as the scalar simulator does (docs/shapes.md)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import test_batch

from companion.guidance.baselines import FeedbackLinearisingRangeLaw, LyapunovVectorFieldLaw
from companion.guidance.batch import BatchRelativeState
from companion.guidance.kinematics import PlanarState, relative_state
from companion.guidance.law import EnclosingLaw
from companion.guidance.reference import Reference, SinusoidTerm, SumOfSinusoids
from companion.guidance.shapes import ShapeReference, ellipse, racetrack, spline_through, superellipse
from sim.batch import simulate_batch
from sim.batch_reference import BatchReferences
from sim.cases import load_case, make_sim_config
from sim.engagement import simulate
from sim.sensing import SensingConfig

CASES = Path(__file__).resolve().parents[1] / "configs" / "cases"
# The batch forms phi from products of cosines and sines and the scalar path from angles, so the two
# round differently. Once S chatters about zero in the sliding regime a rounding difference can flip
# sign(S) at one step, a step of alpha2 dt in w, which the paper's stiff loop then carries: the paths
# part at the 1e-6 level (on case 3 too, a circle, whose arithmetic is the circle batch's own). Over the
# first 2.5 s, before any such flip in these cases (the first: 2.77 s, the turning ellipse in the unknown
# mode), states agree to STATE_TOL (m, rad) and a_P to ACCEL_TOL of its largest value; full runs agree
# in their metrics (test_full_runs_...).
STATE_TOL = 1e-7
ACCEL_TOL = 1e-6
KIDNEY = [(110.0, 0.0), (70.0, 75.0), (-20.0, 95.0), (-60.0, 40.0), (-95.0, -35.0), (-10.0, -80.0),
          (70.0, -60.0)]


def shape_cases(curvature: str, duration_s: float = 2.5):
    """The shipped shape cases of one curvature mode (ellipses fixed and turning, racetrack, spline),
    and case 3 (a circle) with that mode."""
    names = sorted(p.name for p in CASES.glob(f"shape-*-{curvature}.toml"))
    out = []
    for name in names + ["case3.toml"]:
        case = load_case(CASES / name)
        out.append(dataclasses.replace(case, law=dataclasses.replace(case.law, curvature=curvature),
                                       sim=make_sim_config(case.sim.dt_s, case.sim.control_period_s,
                                                           duration_s)))
    assert len(out) == 5 and len({c.law for c in out}) == 1
    return out


def assert_agree(cases, law_factory):
    test_batch.assert_agree(cases, law_factory, STATE_TOL, ACCEL_TOL)


SCALE = SumOfSinusoids(1.0, (SinusoidTerm(0.3, 0.1, 0.05),))
SHAPES = [ShapeReference(ellipse(120.0, 60.0), "fixed", 0.4),
          ShapeReference(ellipse(90.0, 70.0), "course", -1.1, SCALE),
          ShapeReference(superellipse(100.0, 70.0, 4.0), "fixed", 0.2, SCALE),
          ShapeReference(racetrack(120.0, 60.0, 30.0), "course", 0.7),
          ShapeReference(spline_through(KIDNEY), "fixed", 0.0)]


def assert_samples_equal(rows, n: int = 200, scalar_turn: bool = False) -> None:
    """BatchReferences(rows).sample against each row's own sample at random states (shape rows)."""
    rng = np.random.default_rng(1)
    p = [PlanarState(*rng.uniform(-300, 300, 2), 40.0, rng.uniform(-math.pi, math.pi)) for _ in range(n)]
    q = [PlanarState(*rng.uniform(-50, 50, 2), rng.uniform(0.0, 15.0), rng.uniform(-math.pi, math.pi))
         for _ in range(n)]
    turn = np.full(n, 0.07) if scalar_turn else rng.uniform(-0.2, 0.2, n)
    rel = BatchRelativeState.from_cartesian(
        np.array([s.x_m for s in p]), np.array([s.y_m for s in p]), np.cos([s.heading_rad for s in p]),
        np.sin([s.heading_rad for s in p]), np.array([s.speed_m_s for s in p]),
        np.array([s.x_m for s in q]), np.array([s.y_m for s in q]), np.cos([s.heading_rad for s in q]),
        np.sin([s.heading_rad for s in q]), np.array([s.speed_m_s for s in q]))
    got = BatchReferences(rows).sample(2.5, rel, 0.07 if scalar_turn else turn)
    for i in range(n):
        if not isinstance(rows[i], ShapeReference):
            continue
        want = rows[i].sample(2.5, relative_state(p[i], q[i]), q[i].heading_rad, turn[i])
        assert got.r_d_m[i] == pytest.approx(want.r_d_m, rel=1e-12)
        assert got.r_d_dot_m_s[i] == pytest.approx(want.r_d_dot_m_s, rel=1e-9, abs=1e-9)
        assert got.r_d_ddot_m_s2[i] == pytest.approx(want.r_d_ddot_m_s2, rel=1e-9, abs=1e-9)
        assert got.slope_ratio[i] == pytest.approx(math.tan(want.look_offset_rad), rel=1e-9, abs=1e-12)


def test_batch_references_equal_the_scalar_samples():
    """Every kind and both frames in one batch, a time scale, against ShapeReference.sample."""
    assert_samples_equal([SHAPES[i % len(SHAPES)] for i in range(200)])


def test_superellipse_arrays_evaluate_as_the_scalar_profile_does():
    """The array form of :meth:`SuperellipseProfile.evaluate`, ellipses and superellipses mixed."""
    from companion.guidance.shapes import superellipse_arrays

    profiles = [ellipse(120.0, 80.0), superellipse(100.0, 70.0, 4.0), ellipse(90.0, 90.0),
                superellipse(150.0, 60.0, 2.5)]
    phi = np.linspace(-math.pi, math.pi, 9)
    rows = [(p, x) for p in profiles for x in phi]
    a, b, n = (np.array([getattr(p, k) for p, _ in rows]) for k in ("semi_axis_x_m", "semi_axis_y_m",
                                                                   "exponent"))
    angles = np.array([x for _, x in rows])
    got = superellipse_arrays(a, b, n, np.cos(angles), np.sin(angles))
    for j, (p, x) in enumerate(rows):
        want = p.evaluate(float(x))
        for k in range(3):
            assert got[k][j] == pytest.approx(want[k], rel=1e-12, abs=1e-12), (p, x, k)


@pytest.mark.parametrize("frame", ["fixed", "course"])
def test_a_batch_of_one_frame_samples_as_the_scalar_references_do(frame):
    """The batch computes only the frame its rows share; a scalar turn rate is taken for every row."""
    shapes = [dataclasses.replace(ref, frame=frame) for ref in SHAPES]
    assert_samples_equal([shapes[i % len(shapes)] for i in range(60)], n=60)
    assert_samples_equal([shapes[i % len(shapes)] for i in range(60)], n=60, scalar_turn=True)


def test_shape_rows_between_circles_and_time_scales_of_several_frequencies():
    """Shape rows that are not consecutive (gathered), and scale signals whose frequencies differ."""
    other = SumOfSinusoids(1.0, (SinusoidTerm(0.2, 0.35, 0.0),))
    shapes = SHAPES + [ShapeReference(ellipse(100.0, 80.0), "course", 0.3, other)]
    circle = Reference.constant(150.0)
    assert_samples_equal([shapes[i % len(shapes)] if i % 3 else circle for i in range(60)], n=60)


@pytest.mark.parametrize("curvature", ["known", "unknown"])
def test_shape_cases_agree_with_the_scalar_simulator(curvature):
    """Fixed and turning frames, racetrack and spline, with a circle in the same batch."""
    assert_agree(shape_cases(curvature), lambda case: EnclosingLaw(case.law))


def test_the_measured_drift_mode_on_shapes_with_sensing_agrees_with_the_scalar_simulator():
    sensing = SensingConfig(position_noise_m=0.05, velocity_noise_m_s=0.02, telemetry_rate_hz=50.0,
                            delay_s=0.02, response_lag_s=0.03, seed=5)
    cases = [dataclasses.replace(case, law=dataclasses.replace(case.law, curvature="measured"),
                                 sensing=dataclasses.replace(sensing, seed=i),
                                 sim=make_sim_config(0.001, 0.005, 2.5))
             for i, case in enumerate(shape_cases("known"))]
    assert_agree(cases, lambda case: EnclosingLaw(case.law))


@pytest.mark.parametrize("factory", [lambda case: LyapunovVectorFieldLaw(),
                                     lambda case: FeedbackLinearisingRangeLaw()],
                         ids=["lyapunov-vf", "fblin-pd"])
def test_baselines_on_shapes_agree_with_the_scalar_simulator(factory):
    assert_agree(shape_cases("known"), factory)


def test_full_runs_on_shapes_agree_with_the_scalar_simulator_in_their_metrics():
    """Over 21 s (RMS |rho| from 20 s: just past it, as a sweep's shortest run) at the shape sweep's
    2 ms step (configs/sweeps/shapes.toml), the metrics a sweep reports agree, settle time to the sample."""
    cases = [dataclasses.replace(case, sim=make_sim_config(0.002, 0.002, 21.0))
             for case in shape_cases("known", 21.0)]
    batch = simulate_batch(cases).metrics
    for case, got in zip(cases, batch, strict=True):
        want = simulate(case).metrics()
        assert got.settle_time_s == pytest.approx(want.settle_time_s, abs=0.0011), case.name
        assert got.rho_rms_m == pytest.approx(want.rho_rms_m, rel=1e-4), case.name
        assert got.rho_max_m == pytest.approx(want.rho_max_m, rel=1e-4), case.name
        assert got.saturated_fraction == pytest.approx(want.saturated_fraction, abs=2e-3), case.name


def test_a_shape_sweep_flies_on_the_batch_path_as_the_scalar_path_does():
    from companion.guidance.registry import make_law
    from sim.sweep import draw_cases, load_sweep, run_scalar, run_sweep

    sweep = load_sweep(Path(__file__).resolve().parents[1] / "configs" / "sweeps" / "shapes.toml")
    sweep = dataclasses.replace(sweep, sim=make_sim_config(sweep.sim.dt_s, sweep.sim.control_period_s, 21.0))
    _, runs = run_sweep(sweep, 6, 7, ["sdre-ismc", "fblin-pd"], workers=1)
    cases, _ = draw_cases(sweep, 6, 7)
    assert {c.reference.frame for c in cases} == {"fixed", "course"}
    for law_runs in runs:
        assert law_runs.path == "batch", law_runs.name
        scalar = run_scalar(make_law(law_runs.name, sweep.law, sweep.baselines.get(law_runs.name)), cases)
        for got, want in zip(law_runs.metrics, scalar, strict=True):
            assert got.rho_rms_m == pytest.approx(want.rho_rms_m, rel=1e-4)
            assert got.settle_time_s == pytest.approx(want.settle_time_s, abs=0.0021)
