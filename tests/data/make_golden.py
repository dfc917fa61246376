"""Regenerate the golden engagement record in tests/data/golden/ (run by hand; never by the tests).

    python tests/data/make_golden.py [--duration 30] [--speedup 5]

Runs the fake ArduCopter (its maneuvering-target scenario, the target published by the fake as system 2)
and ``enclose run --engage`` against it on loopback for ``--duration`` simulated seconds, with recording
on, and keeps from the companion's record folder what replay needs: ``companion.tlog``, ``config.toml``
and ``run.json``, and ``guidance.csv`` (the live guidance series, which replay must reproduce).
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

from sim.loopback import free_port, wait_tcp_listening

ROOT = Path(__file__).resolve().parents[2]
GOLDEN = Path(__file__).resolve().parent / "golden"
KEEP = ("companion.tlog", "config.toml", "run.json", "guidance.csv")






def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=24.0, help="simulated seconds (default 24)")
    ap.add_argument("--speedup", type=float, default=5.0,
                    help="simulated seconds per wall second (default 5)")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="enclose-golden-"))
    port = free_port()
    enclose = [sys.executable, "-m", "companion.cli"]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    scenario = ROOT / "configs" / "scenarios" / "arducopter-maneuvering.toml"
    config = ROOT / "configs" / "companion" / "fake-arducopter.toml"
    procs = []
    try:
        fake = subprocess.Popen(enclose + [
            "fake-autopilot", "--profile", "arducopter", "--scenario", str(scenario),
            "--listen", f"tcpin:127.0.0.1:{port}", "--speedup", f"{args.speedup:g}",
            "--duration", f"{args.duration:g}"],
            cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=open(tmp / "fake.err", "w"),
            start_new_session=True)
        procs.append(fake)
        if not wait_tcp_listening(port, 10.0):
            raise SystemExit(f"the fake autopilot did not start; see {tmp / 'fake.err'}")
        companion = subprocess.Popen(enclose + [
            "run", "--config", str(config), "--connect", f"tcp:127.0.0.1:{port}", "--engage", "--quiet",
            "--log-dir", str(tmp / "record")],
            cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=open(tmp / "companion.err", "w"),
            start_new_session=True)
        procs.append(companion)
        fake.wait(args.duration / args.speedup + 30.0)
        os.killpg(companion.pid, signal.SIGINT)
        companion.wait(10.0)
    finally:
        for p in procs:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait(5.0)
    if GOLDEN.exists():
        shutil.rmtree(GOLDEN)
    GOLDEN.mkdir(parents=True)
    for name in KEEP:  # the fake's own recording is not kept: the folder stays small
        shutil.copy(tmp / "record" / name, GOLDEN / name)
    for path in sorted(GOLDEN.rglob("*")):
        if path.is_file():
            print(f"wrote {path.relative_to(ROOT)} ({path.stat().st_size} bytes)")
    shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
