"""Benchmark (not a test): batch simulator against the scalar one on the paper-scale sweep's engagements.

Times ``--n`` engagements (default 10,000) of 60 s at a 10 ms control step
(the paper-scale sweep's ``[sim]``) through :func:`sim.batch.simulate_batch`, and
a sample of the same engagements through :func:`sim.engagement.simulate`, in
the same run. Reports medians over ``--repeats`` and the ratio of throughput
per engagement. By default the engagements keep ideal sensing (the paper's
assumption); ``--sensing`` keeps the sweep's drawn sensing imperfections.

    .venv/bin/python benchmarks/bench_batch.py [--n 10000] [--repeats 3] [--law sdre-ismc] [--sensing]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from companion.guidance.registry import LAW_NAMES, make_law  # noqa: E402
from sim.batch import simulate_batch  # noqa: E402
from sim.engagement import simulate  # noqa: E402
from sim.sensing import SensingConfig  # noqa: E402
from sim.sweep import draw_cases, load_sweep  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--n", type=int, default=10_000, help="engagements in the batch")
    parser.add_argument("--repeats", type=int, default=3, help="timed repeats of the batch run")
    parser.add_argument("--scalar-sample", type=int, default=30, help="engagements timed on the scalar path")
    parser.add_argument("--law", default="sdre-ismc", choices=LAW_NAMES)
    parser.add_argument("--sensing", action="store_true", help="keep the drawn sensing imperfections")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()

    sweep = load_sweep(ROOT / "configs" / "sweeps" / "paper-scale.toml")
    cases, _ = draw_cases(sweep, args.n, args.seed)
    if not args.sensing:
        cases = [dataclasses.replace(c, sensing=SensingConfig()) for c in cases]
    law = make_law(args.law, sweep.law, sweep.baselines.get(args.law))
    sim = cases[0].sim
    steps = int(round(sim.duration_s / sim.control_period_s))

    batch_times = []
    for _ in range(args.repeats):
        start = time.perf_counter()
        simulate_batch(cases, law, workers=args.workers)
        batch_times.append(time.perf_counter() - start)

    scalar_times = []
    for case in cases[: args.scalar_sample]:
        law.reset()
        start = time.perf_counter()
        simulate(case, law=law)
        scalar_times.append(time.perf_counter() - start)

    batch_median = statistics.median(batch_times)
    batch_per = batch_median / args.n
    scalar_per = statistics.median(scalar_times)
    out = {
        "law": args.law,
        "sensing": "drawn" if args.sensing else "ideal",
        "engagements": args.n,
        "duration_s": sim.duration_s,
        "control_period_s": sim.control_period_s,
        "control_steps": steps,
        "workers": args.workers,
        "batch_wall_s_median": batch_median,
        "batch_wall_s_all": batch_times,
        "batch_ms_per_engagement": 1e3 * batch_per,
        "scalar_ms_per_engagement_median": 1e3 * scalar_per,
        "scalar_engagements_timed": len(scalar_times),
        "throughput_ratio": scalar_per / batch_per,
    }
    if args.json:
        print(json.dumps(out))
        return 0
    print(f"{args.n} engagements of {sim.duration_s:g} s at a {1e3 * sim.control_period_s:g} ms step "
          f"({steps} steps), law {args.law}, sensing {out['sensing']}, {args.workers} worker(s)")
    print(f"  batch wall time, median of {args.repeats}:  {batch_median:8.2f} s  "
          f"(runs: {', '.join(f'{t:.2f}' for t in batch_times)})")
    print(f"  batch per engagement:              {1e3 * batch_per:8.3f} ms")
    print(f"  scalar per engagement, median of {len(scalar_times)}: {1e3 * scalar_per:8.3f} ms")
    print(f"  throughput ratio batch/scalar:     {out['throughput_ratio']:8.1f} x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
