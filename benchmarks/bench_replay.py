"""Replay throughput against a plain pymavlink ``recv_match`` loop over one log (a benchmark, not a test).

    python benchmarks/bench_replay.py [--log FILE] [--repeats 5] [--duration 1000] [--speedup 20]

Without ``--log`` it first records one long engagement (the fake ArduCopter and ``enclose run --engage``
on loopback, ``--duration`` simulated seconds at ``--speedup``; about 100 messages per simulated second)
into ``out/bench-replay/record/`` and reuses it on later runs. Then, ``--repeats`` times each, in this
process:

* replay: :func:`companion.replay.replay` with the run's own configuration (read the log, rebuild the
  states, step the law at every vehicle update, compare the setpoints);
* baseline: ``mavutil.mavlink_connection(log)`` and ``recv_match()`` until the end, nothing else;
* for the breakdown, the reader alone: :func:`companion.tlog.scan_tlog` (every frame length- and
  CRC-checked, nothing decoded) and :func:`companion.tlog.read_tlog` over the types replay decodes;

and prints the median messages per second of each (messages = records in the log), the ratios, what
the companion itself costs per vehicle update (replay time less reading time, per guidance step), and
the replay's speed in vehicle time: seconds of the vehicle's clock (its GLOBAL_POSITION_INT
``time_boot_ms``) replayed per second.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pymavlink import mavutil  # noqa: E402

from companion.companion_config import load_companion_config  # noqa: E402
from companion.replay import REPLAY_TYPES, replay  # noqa: E402
from companion.tlog import read_tlog, scan_tlog  # noqa: E402
from sim.loopback import record_engagement  # noqa: E402


def recv_match_loop(path: Path) -> int:
    conn = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    n = 0
    while conn.recv_match() is not None:
        n += 1
    conn.close()
    return n


def vehicle_seconds(path: Path, system_id: int = 1) -> float:
    """The span of the vehicle's clock in the log: first to last GLOBAL_POSITION_INT ``time_boot_ms``."""
    index = scan_tlog(path)
    entries = list(index.messages(index.of_types({"GLOBAL_POSITION_INT"}) & (index.sysid == system_id)))
    return (entries[-1].message.time_boot_ms - entries[0].message.time_boot_ms) / 1000.0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--log", metavar="FILE", help="a companion telemetry log (default: record one)")
    ap.add_argument("--config", metavar="FILE",
                    help="companion configuration (default: config.toml beside the log)")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--duration", type=float, default=1000.0,
                    help="simulated seconds to record (default 1000)")
    ap.add_argument("--speedup", type=float, default=20.0, help="speed-up of the recording run (default 20)")
    args = ap.parse_args()
    if args.log:
        path = Path(args.log)
    else:
        path = ROOT / "out" / "bench-replay" / "record" / "companion.tlog"
        if not path.exists():
            print(f"recording {args.duration:g} s of engagement at x{args.speedup:g} into {path.parent} ...",
                  flush=True)
            path = record_engagement(path.parent, args.duration, args.speedup)
    config = load_companion_config(args.config or path.parent / "config.toml")
    replay_rates, baseline_rates, reader_rates, scan_rates = [], [], [], []
    replay_s, reader_s = [], []
    result = None
    for _ in range(args.repeats):
        start = time.perf_counter()
        result = replay(path, config, engaged="log")
        replay_s.append(time.perf_counter() - start)
        replay_rates.append(result.stats.records / replay_s[-1])
        start = time.perf_counter()
        n = recv_match_loop(path)
        baseline_rates.append(n / (time.perf_counter() - start))
        start = time.perf_counter()
        for _ in read_tlog(path, REPLAY_TYPES):
            pass
        reader_s.append(time.perf_counter() - start)
        reader_rates.append(result.stats.records / reader_s[-1])
        start = time.perf_counter()
        scan_tlog(path)
        scan_rates.append(result.stats.records / (time.perf_counter() - start))
    s = result.summary()
    steps = s["guidance_steps"]
    print(f"log {path}: {path.stat().st_size / 1e6:.1f} MB, {s['messages']} messages "
          f"({n} seen by recv_match), {s['duration_s']:.0f} s, {steps} guidance steps, "
          f"max setpoint rel. diff {s['max_setpoint_rel_diff']}")
    r, b = statistics.median(replay_rates), statistics.median(baseline_rates)
    print(f"replay (read, rebuild the states, law at every update, compare): median {r:,.0f} messages/s "
          f"over {args.repeats} runs (min {min(replay_rates):,.0f}, max {max(replay_rates):,.0f})")
    print(f"pymavlink recv_match loop (decode only):                          median {b:,.0f} messages/s "
          f"(min {min(baseline_rates):,.0f}, max {max(baseline_rates):,.0f})")
    d = statistics.median(reader_rates)
    print(f"reader alone (read_tlog of the replay types, CRC-checked):         median {d:,.0f} messages/s "
          f"({d / b:.2f}x recv_match)")
    sc = statistics.median(scan_rates)
    print(f"index alone (scan_tlog: every frame checked, none decoded):        median {sc:,.0f} messages/s "
          f"({sc / b:.2f}x recv_match)")
    if steps:
        companion_us = (statistics.median(replay_s) - statistics.median(reader_s)) / steps * 1e6
        budget_us = s["messages"] / steps / (5 * b) * 1e6
        print(f"companion per vehicle update (replay less reading, per guidance step): "
              f"{companion_us:.1f} us; 5x recv_match leaves {budget_us:.1f} us per update for reading and "
              f"companion together "
              f"({s['messages'] / steps:.2f} messages per update)")
    print(f"ratio replay / recv_match: {r / b:.2f}x (target >= 5x: {'met' if r / b >= 5 else 'NOT met'})")
    vehicle_s = vehicle_seconds(path, config.link.vehicle_system_id)
    replay_median_s = statistics.median(replay_s)
    print(f"replay speed: {vehicle_s / replay_median_s:,.0f}x real time ({vehicle_s:.0f} s of vehicle time "
          f"in a median {replay_median_s:.2f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
