"""Benchmark (not a test): batch simulator against the scalar one on the paper-scale sweep's engagements.

Times ``--n`` engagements (default 10,000) of 60 s at a 10 ms control step
(the paper-scale sweep's ``[sim]``) through :func:`sim.batch.simulate_batch`, and
a sample of the same engagements through :func:`sim.engagement.simulate`, in
the same run. Reports medians over ``--repeats`` and the ratio of throughput
per engagement. By default the engagements keep ideal sensing (the paper's
assumption); ``--sensing`` keeps the sweep's drawn sensing imperfections. ``--sweep NAME`` draws
from another file of ``configs/sweeps/`` (``default``: the shipped multicopters, law every 50 ms),
``--tuned`` flies every engagement with its own tuned gains as ``enclose sweep`` does, and ``--law``
takes several laws, each timed in the same run.

    .venv/bin/python benchmarks/bench_batch.py [--n 10000] [--repeats 3] [--law sdre-ismc ...] [--sensing]
        [--sweep paper-scale] [--tuned]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import resource
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from companion.guidance.registry import LAW_NAMES, make_law  # noqa: E402
from companion.guidance.tuning import design_arrays  # noqa: E402
from sim.batch import simulate_batch  # noqa: E402
from sim.engagement import simulate  # noqa: E402
from sim.sensing import SensingConfig  # noqa: E402
from sim.sweep import draw_cases, load_sweep  # noqa: E402
from sim.sweep_tuning import design_inputs, tuned_params  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--n", type=int, default=10_000, help="engagements in the batch")
    parser.add_argument("--repeats", type=int, default=3, help="timed repeats of the batch run")
    parser.add_argument("--scalar-sample", type=int, default=30, help="engagements timed on the scalar path")
    parser.add_argument("--law", action="extend", nargs="+", choices=LAW_NAMES, metavar="NAME",
                        help="law(s) to time (default sdre-ismc)")
    parser.add_argument("--sweep", default="paper-scale", help="sweep file of configs/sweeps (stem)")
    parser.add_argument("--tuned", action="store_true", help="per-engagement tuned gains, as a sweep")
    parser.add_argument("--sensing", action="store_true", help="keep the drawn sensing imperfections")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()

    sweep = load_sweep(ROOT / "configs" / "sweeps" / f"{args.sweep}.toml")
    cases, drawn = draw_cases(sweep, args.n, args.seed)
    if not args.sensing:
        cases = [dataclasses.replace(c, sensing=SensingConfig()) for c in cases]
    if args.tuned and sweep.tune is None:
        parser.error(f"--tuned: {args.sweep} has no [tune] table")
    designed = design_arrays(design_inputs(sweep, drawn), sweep.tune.goals) if args.tuned else None
    results = [_bench_law(name, sweep, cases, drawn, designed, args) for name in (args.law or ["sdre-ismc"])]
    if args.json:
        print(json.dumps(results if len(results) > 1 else results[0]))
        return 0
    for out in results:
        print(f"{args.n} engagements of {out['duration_s']:g} s at a {1e3 * sweep.sim.dt_s:g} ms step, "
              f"law every "
              f"{1e3 * out['control_period_s']:g} ms ({out['control_steps']} law steps), sweep {args.sweep}, "
              f"law {out['law']}{' tuned' if args.tuned else ''}, sensing {out['sensing']}, "
              f"{args.workers} worker(s)")
        print(f"  batch wall time, median of {args.repeats}:  {out['batch_wall_s_median']:8.2f} s  "
              f"(runs: {', '.join(f'{t:.2f}' for t in out['batch_wall_s_all'])})")
        print(f"  batch CPU time (all processes):    {out['batch_cpu_s_median']:8.2f} s")
        print(f"  batch per engagement:              {out['batch_ms_per_engagement']:8.3f} ms")
        print(f"  scalar per engagement, median of {out['scalar_engagements_timed']}: "
              f"{out['scalar_ms_per_engagement_median']:8.3f} ms")
        print(f"  throughput ratio batch/scalar:     {out['throughput_ratio']:8.1f} x")
        print(f"  CPU time ratio scalar/batch:       {out['cpu_ratio']:8.1f} x "
              f"(scalar {out['scalar_cpu_ms_per_engagement_median']:.1f} ms of CPU per engagement)")
    return 0


def _cpu_s() -> float:
    """CPU seconds of this process and of its finished children (the batch's worker processes).

    On a machine shared with other work the wall time depends on the load; the CPU time much less.
    """
    own = resource.getrusage(resource.RUSAGE_SELF)
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def _bench_law(name, sweep, cases, drawn, designed, args) -> dict:
    law = make_law(name, sweep.law, sweep.baselines.get(name))
    params = tuned_params(sweep, drawn, name, law.params, designed) if designed is not None else None
    sim = cases[0].sim
    steps = int(round(sim.duration_s / sim.control_period_s))

    batch_times, batch_cpu = [], []
    for _ in range(args.repeats):
        cpu = _cpu_s()
        start = time.perf_counter()
        simulate_batch(cases, law, workers=args.workers, params=params)
        batch_times.append(time.perf_counter() - start)
        batch_cpu.append(_cpu_s() - cpu)

    scalar_times, scalar_cpu = [], []
    for i, case in enumerate(cases[: args.scalar_sample]):
        scalar_law = type(law)(params[i]) if params is not None else law
        scalar_law.reset()
        cpu = time.process_time()
        start = time.perf_counter()
        simulate(case, law=scalar_law)
        scalar_times.append(time.perf_counter() - start)
        scalar_cpu.append(time.process_time() - cpu)

    batch_median = statistics.median(batch_times)
    batch_per = batch_median / args.n
    scalar_per = statistics.median(scalar_times)
    return {
        "law": name,
        "sweep": args.sweep,
        "tuned": bool(args.tuned),
        "sensing": "drawn" if args.sensing else "ideal",
        "engagements": args.n,
        "duration_s": sim.duration_s,
        "control_period_s": sim.control_period_s,
        "control_steps": steps,
        "workers": args.workers,
        "batch_wall_s_median": batch_median,
        "batch_wall_s_all": batch_times,
        "batch_cpu_s_median": statistics.median(batch_cpu),
        "batch_ms_per_engagement": 1e3 * batch_per,
        "scalar_ms_per_engagement_median": 1e3 * scalar_per,
        "scalar_engagements_timed": len(scalar_times),
        "throughput_ratio": scalar_per / batch_per,
        "scalar_cpu_ms_per_engagement_median": 1e3 * statistics.median(scalar_cpu),
        "cpu_ratio": statistics.median(scalar_cpu) / (statistics.median(batch_cpu) / args.n),
    }


if __name__ == "__main__":
    sys.exit(main())
