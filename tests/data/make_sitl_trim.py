"""Make the trimmed copies of the real SITL recordings under tests/data/sitl/ (run from the repo root).

    python tests/data/make_sitl_trim.py SOURCE [--out tests/data/sitl] [--span 60]

SOURCE holds one folder per profile (arducopter, arduplane, px4), each with ``companion/companion.tlog``,
``companion/config.toml`` and ``metrics.json`` as recorded beside real SITL. For each profile this
keeps, from the companion's log, the first ``--span`` seconds (wall time of the log, times the run's
speed-up) from one second before the companion's first setpoint: the vehicle's GLOBAL_POSITION_INT
and PARAM_VALUE and the setpoints the companion sent
(SET_POSITION_TARGET_LOCAL_NED, MAV_CMD_GUIDED_CHANGE_HEADING), each record unchanged (timestamp and
frame), so the copy reads back through companion.tlog like the original. The config and the metrics
are copied as they are.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from companion.tlog import TlogWriter, scan_tlog  # noqa: E402

PROFILES = ("arducopter", "arduplane", "px4")
GUIDED_CHANGE_HEADING = 43002


def trim(src: Path, dst: Path, span_s: float) -> int:
    index = scan_tlog(src)
    own = (index.sysid == 1) & (index.compid != 1)
    commands = own & index.of_types({"SET_POSITION_TARGET_LOCAL_NED"})
    heading = own & index.of_types({"COMMAND_INT", "COMMAND_LONG"})
    keep_heading = np.zeros(len(index), dtype=bool)
    rows = np.flatnonzero(heading)
    for i, entry in zip(rows, index.messages(heading), strict=True):
        keep_heading[i] = entry.message.command == GUIDED_CHANGE_HEADING
    commands |= keep_heading
    if not commands.any():
        raise SystemExit(f"{src}: no setpoints of the companion")
    speedup = 1.0
    metrics = src.parent.parent / "metrics.json"
    if metrics.is_file():
        speedup = float(json.loads(metrics.read_text()).get("speedup", 1.0))
    first = int(index.timestamp_us[commands].min())
    start = first - int(1e6 / speedup)
    end = first + int(span_s * 1e6 / speedup)
    vehicle = index.of_types({"GLOBAL_POSITION_INT", "PARAM_VALUE"}) & (index.sysid == 1)
    vehicle &= index.compid == 1
    ts = index.timestamp_us.astype(np.int64)
    keep = (vehicle | commands) & (ts >= start) & (ts <= end)
    dst.parent.mkdir(parents=True, exist_ok=True)
    dst.unlink(missing_ok=True)
    with TlogWriter(dst) as out:
        out.write_batch([(index.frame(i), int(index.timestamp_us[i])) for i in np.flatnonzero(keep)])
    return int(keep.sum())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("source", type=Path)
    ap.add_argument("--out", type=Path, default=ROOT / "tests" / "data" / "sitl")
    ap.add_argument("--span", type=float, default=60.0, help="seconds of vehicle time kept")
    args = ap.parse_args()
    for profile in PROFILES:
        folder = args.source / profile
        n = trim(folder / "companion" / "companion.tlog", args.out / profile / "companion.tlog", args.span)
        shutil.copyfile(folder / "companion" / "config.toml", args.out / profile / "config.toml")
        shutil.copyfile(folder / "metrics.json", args.out / profile / "metrics.json")
        size = (args.out / profile / "companion.tlog").stat().st_size
        print(f"{profile}: {n} records, {size / 1024:.0f} kB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
