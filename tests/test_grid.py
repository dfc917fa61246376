"""Parameter grids: a sub-sweep per cell, cells flown together equal to each alone, table, heat maps."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from companion.config import ConfigError
from enclose.cli import main
from sim.grid import load_grid, run_cells
from sim.sweep import load_sweep, run_sweep

ROOT = Path(__file__).resolve().parents[1]
GRID = ROOT / "configs" / "sweeps" / "grid-default.toml"


def grid_file(tmp_path: Path, grid: str, duration: float = 21.0) -> Path:
    text = (ROOT / "configs" / "sweeps" / "default.toml").read_text()
    path = tmp_path / "grid.toml"
    path.write_text(text.replace("duration_s = 60.0", f"duration_s = {duration}") + "\n[grid]\n" + grid)
    return path


def test_every_cell_is_the_sweep_with_the_grid_values_set():
    grid = load_grid(GRID)
    assert [a.key for a in grid.axes] == ["tune.bandwidth_max_rad_s", "engagement.a_max_m_s2",
                                          "sensing.telemetry_rate_hz"]
    assert len(grid.cells) == 3 * 2 * 3
    base = load_sweep(ROOT / "configs" / "sweeps" / "default.toml")
    for (bandwidth, a_max, rate), cell in zip(grid.values, grid.cells, strict=True):
        assert cell.tune.goals.bandwidth_max_rad_s == bandwidth
        assert cell.a_max_m_s2 == (a_max, a_max)
        assert cell.sensing["telemetry_rate_hz"] == (rate, rate)
        # Everything the grid does not set is the base sweep's.
        assert cell.engagement == base.engagement and cell.law == base.law
    assert load_grid(ROOT / "configs" / "sweeps" / "default.toml") is None


@pytest.mark.slow
def test_cells_differ_only_in_what_the_grid_sets(tmp_path):
    grid = load_grid(grid_file(tmp_path, '"sensing.telemetry_rate_hz" = [5.0, 20.0]\n'))
    (low, high) = (run_sweep(c, 6, 2, ["fblin-pd"])[0] for c in grid.cells)
    for key in low:
        if key != "telemetry_rate_hz":
            assert (low[key] == high[key]).all(), key
    assert set(low["telemetry_rate_hz"]) == {5.0} and set(high["telemetry_rate_hz"]) == {20.0}


@pytest.mark.slow
def test_cells_flown_together_equal_each_cell_alone(tmp_path):
    axes = '"tune.bandwidth_max_rad_s" = [0.3, 1.2]\n"law.beta" = [0.5, 0.8]\n'
    grid = load_grid(grid_file(tmp_path, axes))
    laws = ["sdre-ismc", "fblin-pd"]
    together = run_cells(list(grid.cells), 4, 7, laws)
    for cell, (_, runs) in zip(grid.cells, together, strict=True):
        _, alone = run_sweep(cell, 4, 7, laws)
        for a, b in zip(alone, runs, strict=True):
            assert (a.name, a.path) == (b.name, b.path)
            assert a.metrics == b.metrics  # exactly


@pytest.mark.slow
def test_the_grid_command_prints_a_table_and_writes_csv_and_heat_maps(tmp_path, capsys):
    axes = '"engagement.a_max_m_s2" = [3.0, 5.0]\n"sensing.telemetry_rate_hz" = [5.0, 20.0]\n'
    config = grid_file(tmp_path, axes)
    out = tmp_path / "out"
    laws = ["--law", "fblin-pd", "lyapunov-vf"]
    assert main(["sweep", str(config), "--n", "3", *laws, "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "4 cells of 3 engagements" in text and text.count("fblin-pd") == 4
    rows = list(csv.DictReader((out / "grid.csv").open()))
    assert len(rows) == 8
    assert {(r["engagement.a_max_m_s2"], r["sensing.telemetry_rate_hz"]) for r in rows} == {
        ("3.0", "5.0"), ("3.0", "20.0"), ("5.0", "5.0"), ("5.0", "20.0")}
    assert all(0.0 <= float(r["failure_rate"]) <= 1.0 and float(r["rho_rms_m_p95"]) > 0.0 for r in rows)
    for name in ("grid_failure_rate.png", "grid_rho_rms_m_p95.png"):
        assert (out / name).stat().st_size > 10_000, name
    assert main(["sweep", str(config), "--n", "3", "--law", "fblin-pd", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["axes"] == ["engagement.a_max_m_s2", "sensing.telemetry_rate_hz"]
    by_cell = {tuple(c["values"].values()): c["fblin-pd"] for c in result["cells"]}
    assert len(by_cell) == 4
    in_csv = {(float(r["engagement.a_max_m_s2"]), float(r["sensing.telemetry_rate_hz"])): r["rho_rms_m_p95"]
              for r in rows if r["law"] == "fblin-pd"}
    assert in_csv == {k: str(v["rho_rms_m_p95"]) for k, v in by_cell.items()}


@pytest.mark.parametrize("grid, message", [
    ('"tune.bandwidth_max_rad_s" = []\n', "expected a non-empty list of values"),
    ('"bandwidth" = [1.0]\n', "name a key of another table"),
    ('"tune.bandwith_max_rad_s" = [1.0]\n', "unknown key(s) 'bandwith_max_rad_s'"),
    ('"engagement.a_max_m_s2" = [-1.0]\n', "a_max_m_s2: must be > 0"),
    ('"law.beta" = [0.5, 0.5]\n', "listed twice"),
    ('"law.beta" = [0.5]\n"law.lam" = [0.01]\n"law.eta0" = [1.0]\n"tune.damping" = [0.9]\n', "at most 3"),
])
def test_a_bad_grid_names_the_key(tmp_path, capsys, grid, message):
    config = grid_file(tmp_path, grid)
    with pytest.raises(ConfigError) as info:
        load_grid(config)
    assert message in str(info.value)
    assert main(["sweep", str(config), "--n", "2"]) == 2
    assert message in capsys.readouterr().err


@pytest.mark.slow
def test_a_grid_over_the_sim_step_is_refused_only_when_invalid(tmp_path):
    grid = load_grid(grid_file(tmp_path, '"sim.duration_s" = [21.0, 22.0]\n'))
    assert [c.sim.duration_s for c in grid.cells] == [21.0, 22.0]
    # Cells of different durations cannot share a batch; each flies alone and still gives its result.
    together = run_cells(list(grid.cells), 2, 1, ["fblin-pd"])
    for cell, (_, runs) in zip(grid.cells, together, strict=True):
        assert runs[0].metrics == run_sweep(cell, 2, 1, ["fblin-pd"])[1][0].metrics
