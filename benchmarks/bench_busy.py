"""The e2e engagement on a busy machine, free-running against lockstep (a benchmark, not a test).

Starts ``--busy`` CPU-bound processes (``python -c 'while 1: pass'``), then flies the ArduCopter
heading-mode engagement of ``tests/e2e`` (maneuvering scenario, 60 s at 10x, through the harness's
recording proxy) ``--runs`` times with the fake autopilot free-running and ``--runs`` times in lockstep
(``enclose fake-autopilot --lockstep``), and prints settle time and RMS |rho| of the ground truth of
each run, with the lockstep statistics of the fake. The busy processes are stopped at the end.

Usage: ``python benchmarks/bench_busy.py [--busy 2] [--runs 3] [--mode both|free|lockstep]``
"""

from __future__ import annotations

import argparse
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "e2e"))

from harness import COMPANION_CONFIGS, SCENARIOS, config_variant, run_engagement, scenario_with_faults  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--busy", type=int, default=2, help="CPU-bound processes beside the run (default 2)")
    ap.add_argument("--runs", type=int, default=3, help="runs per mode (default 3)")
    ap.add_argument("--mode", choices=("both", "free", "lockstep"), default="both")
    args = ap.parse_args()
    busy = [subprocess.Popen([sys.executable, "-c", "while 1: pass"], start_new_session=True)
            for _ in range(args.busy)]
    modes = ("free", "lockstep") if args.mode == "both" else (args.mode,)
    try:
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp)
            config = config_variant(COMPANION_CONFIGS / "fake-arducopter.toml", out,
                                    {"control_mode": 'control_mode = "heading"'})
            scenario = scenario_with_faults(SCENARIOS / "arducopter-maneuvering.toml", out, "",
                                            duration_s=60.0)
            print(f"arducopter heading mode, 60 s at x10, {args.busy} busy processes beside, "
                  f"load average {os.getloadavg()[0]:.1f}")
            for mode in modes:
                for i in range(args.runs):
                    run_dir = out / f"{mode}-{i}"
                    start = time.monotonic()
                    result = run_engagement("arducopter", run_dir, scenario=scenario, companion_config=config,
                                            lockstep=mode == "lockstep")
                    wall = time.monotonic() - start
                    r = result.report
                    err = (run_dir / "fake.err").read_text()
                    stats = re.search(r"lockstep: (.*)", err)
                    settle = "never" if r["settle_time_s"] is None else f"{r['settle_time_s']:.2f} s"
                    print(f"{mode:<9} run {i}: settle {settle:>8}, RMS |rho| {r['rho_rms_m']:.3f} m, "
                          f"wall {wall:5.1f} s" + (f" | {stats.group(1)}" if stats else ""), flush=True)
    finally:
        for p in busy:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
    return 0


if __name__ == "__main__":
    sys.exit(main())
