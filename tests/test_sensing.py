"""Sensing and actuation models: ideal by default, each imperfection doing what it says."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from companion.config import ConfigError
from companion.guidance.kinematics import PlanarState
from sim.cases import load_case, make_sim_config
from sim.engagement import simulate
from sim.sensing import BatchSensor, FirstOrderLag, SensingConfig, Sensor, random_streams

CASES = Path(__file__).resolve().parents[1] / "configs" / "cases"
PERIOD = 0.01


def short_case(name: str = "case1", duration_s: float = 5.0, **sensing):
    case = load_case(CASES / f"{name}.toml")
    return dataclasses.replace(case, sim=make_sim_config(0.001, 0.001, duration_s),
                               sensing=SensingConfig(**sensing))


def write_case(tmp_path: Path, sensing_table: str) -> Path:
    text = (CASES / "case1.toml").read_text() + "\n" + sensing_table
    path = tmp_path / "case_sensing.toml"
    path.write_text(text)
    return path


def moving_states(k: int) -> tuple[PlanarState, PlanarState]:
    """A deterministic pair of true states that changes every control step."""
    t = k * PERIOD
    return (PlanarState(10.0 * t, -3.0 + t * t, 40.0, 0.3 + 0.1 * t),
            PlanarState(100.0 + 5.0 * t, 2.0 * t, 20.0, 1.0 - 0.05 * t))


def true_row(k: int) -> np.ndarray:
    p, q = moving_states(k)
    def velocity(s: PlanarState) -> tuple[float, float]:
        return s.speed_m_s * math.cos(s.heading_rad), s.speed_m_s * math.sin(s.heading_rad)

    return np.array([p.x_m, p.y_m, *velocity(p), q.x_m, q.y_m, *velocity(q)])


def test_no_sensing_table_and_an_all_default_table_are_bit_identical(tmp_path):
    base = simulate(load_case(CASES / "case1.toml"), duration_s=3.0)
    explicit = simulate(load_case(write_case(tmp_path, "[sensing]\nposition_noise_m = 0.0\nseed = 7\n")),
                        duration_s=3.0)
    assert load_case(CASES / "case1.toml").sensing == SensingConfig()
    for key, values in base.series.items():
        assert np.array_equal(values, explicit.series[key]), key


def test_sensing_table_is_parsed_strictly(tmp_path):
    case = load_case(write_case(tmp_path, "[sensing]\ndelay_s = 0.05\ntelemetry_rate_hz = 20\nseed = 3\n"))
    assert (case.sensing.delay_s, case.sensing.telemetry_rate_hz, case.sensing.seed) == (0.05, 20.0, 3)
    with pytest.raises(ConfigError, match=r"sensing: unknown key\(s\) 'delay'"):
        load_case(write_case(tmp_path, "[sensing]\ndelay = 0.05\n"))
    with pytest.raises(ConfigError, match=r"sensing.position_noise_m: must be >= 0"):
        load_case(write_case(tmp_path, "[sensing]\nposition_noise_m = -1.0\n"))
    with pytest.raises(ConfigError, match="drop_probability must be < 1"):
        load_case(write_case(tmp_path, "[sensing]\ndrop_probability = 1.0\n"))
    with pytest.raises(ConfigError, match=r"sensing.seed: expected an integer"):
        load_case(write_case(tmp_path, "[sensing]\nseed = 1.5\n"))


def test_delay_shifts_the_reports_by_whole_control_steps():
    # 35 ms at a 10 ms loop: a report is first usable 4 steps after it was taken.
    sensor = Sensor(SensingConfig(delay_s=0.035), PERIOD)
    for k in range(30):
        p, q = sensor.observe(k, *moving_states(k))
        source = max(0, k - 4)
        assert p.x_m == moving_states(source)[0].x_m and q.y_m == moving_states(source)[1].y_m


def test_telemetry_rate_samples_and_holds():
    sensor = Sensor(SensingConfig(telemetry_rate_hz=25.0), PERIOD)  # one report every 4 steps
    seen = [sensor.observe(k, *moving_states(k))[0].x_m for k in range(40)]
    expected = [moving_states(4 * (k // 4))[0].x_m for k in range(40)]
    assert seen == expected


def test_dropped_messages_hold_the_last_report_and_follow_the_drop_stream():
    config = SensingConfig(drop_probability=0.3, seed=11)
    sensor = Sensor(config, PERIOD)
    seen = [sensor.observe(k, *moving_states(k))[0].x_m for k in range(400)]
    uniforms = random_streams(11)[0].random(400)
    held, expected = moving_states(0)[0].x_m, []
    for k in range(400):
        if k == 0 or not uniforms[k] < 0.3:
            held = moving_states(k)[0].x_m
        expected.append(held)
    assert seen == expected
    delivered = 1 + int(np.count_nonzero(uniforms[1:] >= 0.3))
    assert len(set(seen)) == delivered and 0.6 * 400 < delivered < 0.8 * 400


def test_noise_has_the_configured_spread_and_is_reproducible():
    config = SensingConfig(position_noise_m=0.5, velocity_noise_m_s=0.2, seed=5)
    p_true, q_true = moving_states(0)
    errors = []
    for _ in range(2):
        sensor = Sensor(config, PERIOD)
        run = []
        for k in range(4000):
            p, q = sensor.observe(k, p_true, q_true)
            vx_error = p.speed_m_s * math.cos(p.heading_rad) - p_true.speed_m_s * math.cos(p_true.heading_rad)
            run.append((p.x_m - p_true.x_m, q.y_m - q_true.y_m, vx_error))
        errors.append(np.array(run))
    assert np.array_equal(errors[0], errors[1])
    std = errors[0].std(axis=0)
    assert std[0] == pytest.approx(0.5, rel=0.05) and std[1] == pytest.approx(0.5, rel=0.05)
    assert std[2] == pytest.approx(0.2, rel=0.05)
    other = Sensor(dataclasses.replace(config, seed=6), PERIOD).observe(0, p_true, q_true)[0].x_m
    assert other != p_true.x_m + errors[0][0, 0]


def test_batch_sensor_sees_exactly_what_the_scalar_sensor_sees():
    configs = [SensingConfig(position_noise_m=0.3, velocity_noise_m_s=0.1, telemetry_rate_hz=30.0,
                             delay_s=0.02, drop_probability=0.2, seed=1),
               SensingConfig(),
               SensingConfig(telemetry_rate_hz=7.0, delay_s=0.1, drop_probability=0.5, seed=2)]
    scalar = [Sensor(c, PERIOD) for c in configs]
    batch = BatchSensor(configs, PERIOD, block=16)  # small blocks: several refills
    for k in range(300):
        true = np.stack([true_row(k)] * 3, axis=1)  # (8, N): one row per report field
        measured = batch.observe(k, true)
        for j, sensor in enumerate(scalar):
            p, q = sensor.observe(k, *moving_states(k))
            if configs[j].ideal_measurement:
                assert np.array_equal(measured[:, j], true[:, j])
                continue
            positions = (measured[0, j], measured[1, j], measured[4, j], measured[5, j])
            assert positions == (p.x_m, p.y_m, q.x_m, q.y_m)
            assert math.hypot(measured[2, j], measured[3, j]) == pytest.approx(p.speed_m_s, rel=1e-15)


def test_first_order_lag_is_exact_exponential():
    lag = FirstOrderLag(0.2, 0.001)
    applied = [lag.stages(10.0)[2] for _ in range(200)]  # 0.2 s = one time constant
    assert applied[-1] == pytest.approx(10.0 * (1.0 - math.exp(-1.0)), rel=1e-12)
    a0, mid, end = FirstOrderLag(0.2, 0.001).stages(10.0)
    assert (a0, mid, end) == (0.0, pytest.approx(10.0 * (1 - math.exp(-0.0025))),
                              pytest.approx(10.0 * (1 - math.exp(-0.005))))


def test_response_lag_slows_the_turn():
    ideal = simulate(short_case(duration_s=1.0))
    lagged = simulate(short_case(duration_s=1.0, response_lag_s=0.2))
    # Same first command; the lagged pursuer has turned less after one step.
    assert lagged.a_P[0] == ideal.a_P[0]
    turned_ideal = abs(ideal.pursuer_heading[1] - ideal.pursuer_heading[0])
    turned_lagged = abs(lagged.pursuer_heading[1] - lagged.pursuer_heading[0])
    assert turned_lagged < 0.01 * turned_ideal


def test_metrics_use_the_true_state_while_the_law_sees_noise():
    result = simulate(short_case(position_noise_m=2.0, seed=4))
    true_range = np.hypot(result.target_x - result.pursuer_x, result.target_y - result.pursuer_y)
    assert np.max(np.abs(result.range - true_range)) < 1e-12
    assert np.max(np.abs(result.rho - (result.range - result.r_d))) < 1e-12
    ideal = simulate(short_case())
    assert not np.array_equal(result.a_P, ideal.a_P)


def test_sensing_config_validation():
    with pytest.raises(ValueError, match="seed"):
        SensingConfig(seed=-1)
    with pytest.raises(ValueError, match="delay_s"):
        SensingConfig(delay_s=math.nan)
    assert SensingConfig().ideal and not SensingConfig(response_lag_s=0.1).ideal
    assert SensingConfig(response_lag_s=0.1).ideal_measurement
