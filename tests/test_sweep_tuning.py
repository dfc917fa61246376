"""Sweeps that tune every law per engagement: per-engagement gains in the batch, the design inputs, errors."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from companion.guidance.registry import make_law
from enclose.cli import main
from sim.batch import simulate_batch
from sim.engagement import simulate
from sim.sweep import draw_cases, load_sweep
from sim.sweep_tuning import design_inputs, tuned_params

ROOT = Path(__file__).resolve().parents[1]
SWEEPS = ROOT / "configs" / "sweeps"
TOL = 1e-9


def _short(sweep, duration_s: float):
    return dataclasses.replace(sweep, sim=dataclasses.replace(sweep.sim, duration_s=duration_s))


@pytest.mark.parametrize("law_name", ["sdre-ismc", "fblin-pd", "lyapunov-vf"])
def test_per_engagement_gains_in_the_batch_agree_with_the_scalar_law(law_name):
    sweep = _short(load_sweep(SWEEPS / "multicopter.toml"), 8.0)
    cases, drawn = draw_cases(sweep, 3, seed=2)
    base = make_law(law_name, sweep.law, sweep.baselines.get(law_name))
    params = tuned_params(sweep, drawn, law_name, base.params)
    assert len({p for p in params}) == 3          # three engagements, three tunings
    batch = simulate_batch(cases, base, record=True, params=params)
    for j, case in enumerate(cases):
        scalar = simulate(case, law=type(base)(params[j]))
        diff = np.max(np.abs(scalar.series["rho"] - batch.series["rho"][:, j]))
        assert diff <= TOL, f"{law_name} case {j}: rho differs by {diff:.3g} m"
        scale = max(1.0, float(np.max(np.abs(scalar.a_P))))
        assert np.max(np.abs(scalar.a_P - batch.series["a_P"][:, j])) <= TOL * scale
        assert np.array_equal(scalar.saturated, batch.series["saturated"][:, j])


def test_every_law_is_tuned_for_the_lag_each_run_draws():
    sweep = load_sweep(SWEEPS / "multicopter.toml")
    _, drawn = draw_cases(sweep, 2, seed=0)
    # Two engagements alike in everything but the response lag.
    same = {k: np.array([v[0], v[0]]) for k, v in drawn.items()}
    same["response_lag_s"] = np.array([0.2, 0.6])
    fb = tuned_params(sweep, same, "fblin-pd", make_law("fblin-pd", sweep.law).params)
    vf = tuned_params(sweep, same, "lyapunov-vf", make_law("lyapunov-vf", sweep.law).params)
    law = tuned_params(sweep, same, "sdre-ismc", sweep.law)
    assert fb[1].omega_n_rad_s < fb[0].omega_n_rad_s
    assert vf[1].heading_gain_rad_s < vf[0].heading_gain_rad_s
    assert law[1].q1 < law[0].q1 and law[1].alpha1 < law[0].alpha1
    assert all(p.a_max_m_s2 == same["a_max_m_s2"][0] for p in (*fb, *vf, *law))


@pytest.mark.parametrize("sweep_name", ["multicopter", "fixed-wing", "default"])
def test_each_engagement_of_an_array_design_is_designed_as_if_alone(sweep_name):
    """The design searches its candidates for all engagements as one array: no engagement's gains may
    depend on the others drawn beside it, to the last bit."""
    from companion.guidance.tuning import design_arrays

    sweep = load_sweep(SWEEPS / f"{sweep_name}.toml")
    _, drawn = draw_cases(sweep, 12, seed=5)
    inputs = design_inputs(sweep, drawn)
    together = design_arrays(inputs, sweep.tune.goals)
    for j in (0, 5, 11):
        alone = design_arrays({k: (v[j:j + 1] if np.ndim(v) else v) for k, v in inputs.items()},
                              sweep.tune.goals)
        for key, value in together.items():
            assert np.asarray(alone[key])[0] == np.asarray(value)[j], (sweep_name, j, key)
    assert len(set(together["bandwidth"].tolist())) > 1  # the draws differ, and so do their designs


def test_the_drawn_circle_leaves_the_vehicle_its_share_of_a_max():
    sweep = load_sweep(SWEEPS / "multicopter.toml")
    _, drawn = draw_cases(sweep, 400, seed=1)
    fastest = drawn["pursuer_speed_m_s"] + drawn["target_speed_m_s"]
    turn = fastest ** 2 / (drawn["r_d_constant_m"] - drawn["r_d_amplitude_m"])
    assert np.all(turn <= sweep.max_turn_fraction * drawn["a_max_m_s2"] * (1.0 + 1e-12))
    assert np.all(drawn["a_max_m_s2"] >= 3.0) and np.all(drawn["a_max_m_s2"] <= 5.0)
    inputs = design_inputs(sweep, drawn)
    # The delay the design sees includes half the telemetry and half the control period.
    assert np.all(inputs["delay"] > drawn["delay_s"] + 0.5 / drawn["telemetry_rate_hz"])


@pytest.mark.parametrize("old, new, message", [
    ("[tune]\n", "[untuned]\n", "need a [tune] table"),
    ("max_turn_fraction = 0.6", "max_turn_fraction = 1.5", "max_turn_fraction: must be in (0, 1]"),
    ("phase_margin_deg = 45.0", "phase_margin_deg = 95.0", "phase_margin_deg must be in (0, 90)"),
])
def test_a_bad_tuned_sweep_is_one_clear_line(tmp_path, capsys, old, new, message):
    text = (SWEEPS / "multicopter.toml").read_text()
    assert old in text
    path = tmp_path / "bad.toml"
    path.write_text(text.replace(old, new))
    assert main(["sweep", str(path), "--n", "2"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0]
