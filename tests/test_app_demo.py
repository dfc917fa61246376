"""`enclose demo` runs the three processes, prints the ground truth and writes figures and logs."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_the_demo_prints_metrics_and_writes_figures_and_logs(tmp_path):
    out = tmp_path / "demo"
    proc = subprocess.run(
        [sys.executable, "-m", "enclose", "demo", "--profile", "arducopter", "--speedup", "20",
         "--sim-seconds", "30", "--out", str(out)], cwd=ROOT, capture_output=True, text=True, timeout=90)
    assert proc.returncode == 0, proc.stderr
    assert "settle_time_s" in proc.stdout and "rho_rms_m" in proc.stdout
    for name in ("report.json", "companion.csv", "companion.log", "arducopter_trajectory.png",
                 "arducopter_rho_aP.png", "arducopter_sigma_S.png", "arducopter_target_frame.png",
                 "fake-autopilot.err", "target.err"):
        assert (out / name).exists(), name
