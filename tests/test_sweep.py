"""``enclose sweep``: JSON summary, reproducibility, outputs and clear errors."""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path

import pytest

from enclose.cli import main
from sim.sweep import SUMMARY_KEYS, draw_cases, load_sweep

ROOT = Path(__file__).resolve().parents[1]
# The paper-scale sweep: its 40 m/s pursuer and 50-300 m ranges are what the draws below check.
DEFAULT = ROOT / "configs" / "sweeps" / "paper-scale.toml"


def short_sweep(tmp_path: Path, extra: str = "", duration: float = 21.0, base: Path = DEFAULT) -> Path:
    """A sweep (the paper-scale one unless told), shortened to just over the 20 s steady-state window."""
    text = base.read_text().replace("duration_s = 60.0", f"duration_s = {duration}")
    path = tmp_path / "short.toml"
    path.write_text(text + extra)
    return path


def run_json(capsys, *args) -> dict:
    assert main(["sweep", *map(str, args), "--json"]) == 0
    return json.loads(capsys.readouterr().out)


@pytest.mark.slow
def test_json_has_one_summary_per_law_and_the_same_seed_gives_the_same_numbers(tmp_path, capsys):
    config = short_sweep(tmp_path, base=ROOT / "configs" / "sweeps" / "default.toml")  # a 20 Hz law
    first = run_json(capsys, config, "--n", 6, "--seed", 3)
    assert set(first) == {"sdre-ismc", "lyapunov-vf", "fblin-pd", "wall_time_s"}
    for name in ("sdre-ismc", "lyapunov-vf", "fblin-pd"):
        assert list(first[name]) == list(SUMMARY_KEYS)
        assert first[name]["n"] == 6
        assert 0.0 <= first[name]["failure_rate"] <= 1.0
        assert first[name]["rho_rms_m_p50"] > 0.0
    assert first["wall_time_s"] > 0.0
    # The same seed gives the same numbers, with one law selected as with all three (a law's runs do
    # not depend on which others fly); another seed gives others.
    second = run_json(capsys, config, "--n", 6, "--seed", 3, "--law", "sdre-ismc")
    assert set(second) == {"sdre-ismc", "wall_time_s"} and second["sdre-ismc"] == first["sdre-ismc"]
    other = run_json(capsys, config, "--n", 6, "--seed", 4, "--law", "fblin-pd")
    assert other["fblin-pd"] != first["fblin-pd"]


@pytest.mark.slow
def test_law_selection_and_outputs(tmp_path, capsys):
    out = tmp_path / "out"
    config = short_sweep(tmp_path)
    result = run_json(capsys, config, "--n", 4, "--seed", 1, "--law", "fblin-pd", "--out", out)
    assert set(result) == {"fblin-pd", "wall_time_s"}
    names = ("runs.csv", "summary.csv", "hist_settle_time.png", "hist_rho_rms.png", "scatter_outcomes.png")
    for name in names:
        assert (out / name).stat().st_size > 0, name
    rows = list(csv.DictReader((out / "runs.csv").open()))
    assert len(rows) == 4 and {r["law"] for r in rows} == {"fblin-pd"}
    assert {r["path"] for r in rows} == {"batch"}
    # The raw table carries what was drawn next to what came out.
    assert float(rows[0]["initial_range_m"]) >= 50.0 and rows[0]["rho_rms_m"] != ""


def test_the_draws_follow_the_config_ranges():
    sweep = load_sweep(DEFAULT)
    cases, drawn = draw_cases(sweep, 200, seed=0)
    assert all(50.0 <= c.engagement.initial_range_m <= 300.0 for c in cases)
    assert all(c.engagement.target_speed_m_s < c.engagement.pursuer_speed_m_s == 40.0 for c in cases)
    assert all(0.0 <= c.sensing.delay_s <= 0.1 for c in cases)
    assert 0.6 < drawn["maneuvering"].mean() < 0.8
    assert len({c.sensing.seed for c in cases}) == 200
    again, _ = draw_cases(sweep, 200, seed=0)
    assert again == cases


@pytest.mark.parametrize("extra, message", [
    ("[typo]\nx = 1\n", "unknown key(s) 'typo'"),
    ("", "sim.duration_s: a sweep scores RMS |rho| over t >= 20 s"),
])
def test_a_bad_sweep_config_gives_a_clear_error(tmp_path, capsys, extra, message):
    config = short_sweep(tmp_path, extra, duration=21.0 if extra else 10.0)
    assert main(["sweep", str(config), "--n", "2", "--json"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("enclose sweep: error: ") and message in err


@pytest.mark.parametrize("old, new, message", [
    ("target_speed_m_s = [0.0, 20.0]", "target_speed_m_s = [0.0, 45.0]", "v_P > v_T"),
    ("initial_range_m = [50.0, 300.0]", "initial_range_m = [300.0, 50.0]", "low 300.0 is above high 50.0"),
    ("amplitude_m = [0.0, 15.0]", "amplitude_m = [0.0, 60.0]", "r_d(t) must stay positive"),
    ('circulation = "auto"', "heading_gain = 2.0", "lyapunov-vf: unknown parameter(s) heading_gain"),
    ("delay_s = [0.0, 0.1]", "delay_s = 'soon'", "sensing.delay_s: expected a number or [low, high]"),
])
def test_bad_values_name_the_key(tmp_path, capsys, old, new, message):
    path = tmp_path / "bad.toml"
    path.write_text(DEFAULT.read_text().replace(old, new))
    assert main(["sweep", str(path), "--n", "2"]) == 2
    assert message in capsys.readouterr().err


def test_bad_arguments_are_user_errors(tmp_path, capsys):
    assert main(["sweep", str(DEFAULT), "--n", "0"]) == 2
    assert "--n must be at least 1" in capsys.readouterr().err
    assert main(["sweep", str(tmp_path / "missing.toml"), "--n", "2"]) == 2
    assert "no such configuration file" in capsys.readouterr().err


@pytest.mark.slow
def test_a_law_without_a_vectorised_path_runs_through_the_scalar_simulator(tmp_path, capsys):
    # The scipy Riccati backend is not vectorised: the sweep flies it one engagement at a
    # time, and it reproduces the closed-form backend's batch results (the two backends'
    # gains agree to about 1e-8 relative, hence not to the last bit). One engagement of the default
    # sweep (a 20 Hz law): each step costs two scipy Riccati solves, and the path and the agreement are
    # per engagement.
    config = short_sweep(tmp_path, base=ROOT / "configs" / "sweeps" / "default.toml")
    scipy_config = tmp_path / "scipy.toml"
    scipy_config.write_text(config.read_text().replace('riccati = "closed_form"', 'riccati = "scipy"'))
    out = tmp_path / "out"
    slow = run_json(capsys, scipy_config, "--n", 1, "--seed", 5, "--law", "sdre-ismc", "--out", out)
    rows = list(csv.DictReader((out / "runs.csv").open()))
    assert len(rows) == 1 and rows[0]["path"] == "scalar"
    fast = run_json(capsys, config, "--n", 1, "--seed", 5, "--law", "sdre-ismc")
    for key in ("rho_rms_m_p50", "rho_rms_m_p95", "saturated_fraction_mean"):
        assert slow["sdre-ismc"][key] == pytest.approx(fast["sdre-ismc"][key], rel=1e-6), key


def test_a_small_sweep_stays_in_one_process():
    # A second process repeats the batch's per-step overhead: it pays only for hundreds of runs.
    from sim.sweep import MIN_RUNS_PER_WORKER, default_workers

    assert default_workers(1) == default_workers(6) == default_workers(MIN_RUNS_PER_WORKER - 1) == 1
    cores = os.cpu_count() or 1
    assert default_workers(2 * MIN_RUNS_PER_WORKER) == min(2, cores)
    assert default_workers(10**6) == cores


class _FailingLaw:
    """A law that raises ``error`` at its first step."""

    def __init__(self, error: Exception) -> None:
        self.error = error

    def reset(self) -> None:
        pass

    def step(self, dt_s, rel, ref):
        raise self.error


def test_the_scalar_path_counts_a_guidance_error_as_a_failed_run_and_lets_a_bug_through():
    from companion.guidance.errors import GuidanceError
    from sim.sweep import run_scalar

    cases, _ = draw_cases(load_sweep(DEFAULT), 2, seed=0)
    assert run_scalar(_FailingLaw(GuidanceError("no solution")), cases) == [None, None]
    with pytest.raises(ValueError, match="a bug"):
        run_scalar(_FailingLaw(ValueError("a bug")), cases)
