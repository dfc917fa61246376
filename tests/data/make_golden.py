"""Regenerate the golden engagement record in tests/data/golden/ (run by hand; never by the tests).

    python tests/data/make_golden.py [--duration 30] [--speedup 5]

Runs the fake ArduCopter (its maneuvering-target scenario, the target published by the fake as system 2)
and ``enclose run --engage`` against it on loopback for ``--duration`` simulated seconds, with recording
on, and keeps from the companion's record folder what replay needs: ``companion.tlog``, ``config.toml``
and ``run.json``, and ``guidance.csv`` (the live guidance series, which replay must reproduce).
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path

from sim.loopback import record_engagement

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
    try:
        record_engagement(tmp / "record", args.duration, args.speedup, log_dir=tmp)
    except RuntimeError as exc:
        raise SystemExit(str(exc)) from None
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
