"""The command line: `enclose sim` and `enclose bench` as a user runs them (the JSON through the executable,
the rest in-process through :func:`enclose.cli.main`)."""

from __future__ import annotations

import csv
import dataclasses
import json
import subprocess
import sys

import pytest

from enclose.cli import main
from enclose.commands import bench
from sim.cases import load_case

METRIC_KEYS = {
    "settle_time_s", "rho_rms_m", "rho_max_m", "final_aP_mps2", "final_sigma_rad",
    "mean_aP_last10_mps2", "mean_sigma_last10_rad", "energy_m2ps3", "saturated_fraction",
    "min_range_m", "wall_time_s",
}


def enclose(*args, timeout=120):
    return subprocess.run([sys.executable, "-m", "enclose", *args], capture_output=True,
                          text=True, timeout=timeout)


def test_sim_json_prints_exactly_the_documented_keys(case_path):
    out = enclose("sim", str(case_path(4)), "--json", "--sim-seconds", "25")
    assert out.returncode == 0, out.stderr
    metrics = json.loads(out.stdout)
    assert set(metrics) == METRIC_KEYS
    assert metrics["settle_time_s"] <= 5.0 and metrics["rho_rms_m"] <= 0.05
    assert metrics["wall_time_s"] > 0


def test_sim_writes_the_series_and_three_figures(case_path, tmp_path, capsys):
    csv_path, plot_dir = tmp_path / "case3.csv", tmp_path / "figs"
    code = main(["sim", str(case_path(3)), "--sim-seconds", "2", "--dt", "0.002",
                 "--csv", str(csv_path), "--out", str(plot_dir)])
    out = capsys.readouterr()
    assert code == 0, out.err
    assert "settle_time_s" in out.out and "dt 0.002 s" in out.out
    with csv_path.open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 1001 and float(rows[1]["t"]) == pytest.approx(0.002)
    assert {"rho", "a_P", "sigma", "S", "w"} <= set(rows[0])
    pngs = sorted(p.name for p in plot_dir.glob("*.png"))
    assert pngs == ["case3_rho_aP.png", "case3_sigma_S.png", "case3_target_frame.png",
                    "case3_trajectory.png"]
    assert all((plot_dir / p).stat().st_size > 10_000 for p in pngs)


# The refusals are about the message: in-process (tests/test_cli_errors.py runs the executable's own).
def test_a_bad_config_is_one_line_and_exit_code_2(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("[engagement]\npursuer_speed_m_s = 40\n")
    assert main(["sim", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert err.strip().count("\n") == 0
    assert "missing required key" in err


def test_a_bad_override_is_refused(case_path, capsys):
    assert main(["sim", str(case_path(1)), "--dt", "-1"]) == 2
    assert "--dt must be positive" in capsys.readouterr().err


def test_bench_refuses_too_few_steps(capsys):
    assert main(["bench", "--steps", "100"]) == 2
    assert "at least 10000" in capsys.readouterr().err


def test_both_backends_agree_along_the_benchmark_trajectory(case_path):
    case = load_case(case_path(3))
    period, inputs = bench.record_inputs(case, 400)
    _, closed = bench.time_backend(dataclasses.replace(case.law, riccati="closed_form"), period, inputs)
    _, scipy = bench.time_backend(dataclasses.replace(case.law, riccati="scipy"), period, inputs)
    assert len(closed) == 400
    floor = 0.01 * case.law.a_max_m_s2
    assert max(bench.relative_diff(a, b, floor) for a, b in zip(closed, scipy)) < 1e-6
