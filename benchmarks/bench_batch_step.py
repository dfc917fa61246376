"""Benchmark (not a test): the batch simulator's cost per step on small batches.

Flies a batch of ``--n`` engagements (default 10) of shapes (the shipped shape cases and case 3, known
curvature) and one of circles (the paper cases), each for ``--duration`` seconds, ``--repeats`` times,
and prints the median wall time per step (one RK4 step of the whole batch, law included). Small
batches at a fine step are where numpy's per-call overhead, not arithmetic, sets the cost.

    .venv/bin/python benchmarks/bench_batch_step.py [--n 10] [--duration 5] [--repeats 5]
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from companion.guidance.law import EnclosingLaw  # noqa: E402
from sim.batch import simulate_batch  # noqa: E402
from sim.cases import load_case, make_sim_config  # noqa: E402

CASES = ROOT / "configs" / "cases"


def _batch(names: list[str], n: int, duration_s: float, curvature: str | None):
    out = []
    for i in range(n):
        case = load_case(CASES / names[i % len(names)])
        law = case.law if curvature is None else dataclasses.replace(case.law, curvature=curvature)
        out.append(dataclasses.replace(case, law=law, sim=make_sim_config(case.sim.dt_s,
                                                                          case.sim.control_period_s,
                                                                          duration_s)))
    law = out[0].law
    return [dataclasses.replace(c, law=law) for c in out]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--n", type=int, default=10, help="engagements per batch")
    parser.add_argument("--duration", type=float, default=5.0, help="simulated seconds per run")
    parser.add_argument("--repeats", type=int, default=5, help="timed runs per batch")
    args = parser.parse_args()
    shape_names = sorted(p.name for p in CASES.glob("shape-*-known.toml")) + ["case3.toml"]
    batches = {"shape": _batch(shape_names, args.n, args.duration, "known"),
               "circle": _batch([f"case{i}.toml" for i in range(1, 5)], args.n, args.duration, None)}
    for name, cases in batches.items():
        sim = cases[0].sim
        steps = round(args.duration / sim.dt_s)
        times = []
        for _ in range(args.repeats):
            start = time.perf_counter()
            simulate_batch(cases, EnclosingLaw(cases[0].law))
            times.append(time.perf_counter() - start)
        median = statistics.median(times)
        print(f"{name:6s} n={len(cases)} dt={sim.dt_s * 1e3:g} ms steps={steps}: median {median:.3f} s, "
              f"{median / steps * 1e6:.1f} us/step (runs: {', '.join(f'{t:.3f}' for t in times)})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
