"""``enclose bench``: closed-form against scipy Riccati backend on one law step.

Records a case-3 trajectory once, then drives two fresh law objects (one per
backend) along the same recorded relative states, timing every step with
``perf_counter_ns``. Reports the median step time of each, their ratio, and
the largest relative difference in ``a_P`` between the two.

The relative difference is ``|a_closed - a_scipy| / max(|a_scipy|, 0.01 a_max)``:
where the command crosses zero a pure ratio measures nothing but the solvers'
absolute rounding (about 1e-7 m/s^2 here), so it is taken relative to 1 % of
the saturation limit there.
"""

from __future__ import annotations

import dataclasses
import json
import statistics
import time
from pathlib import Path

from companion.guidance.law import EnclosingLaw
from enclose.commands import removed_options
from sim.cases import load_case

DEFAULT_CASE = Path(__file__).resolve().parents[2] / "configs" / "cases" / "case3.toml"


def register(sub) -> None:
    p = sub.add_parser("bench", help="time one law step: closed-form vs scipy Riccati backend",
                       description=__doc__.split("\n\n", 1)[1])
    p.add_argument("--steps", type=int, metavar="N", default=10_000, help="law steps per backend (>= 10000)")
    p.add_argument("case", metavar="CASE", nargs="?", default=str(DEFAULT_CASE),
                   help="case file whose trajectory is used (default: configs/cases/case3.toml)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    removed_options(p, {"--case": "give the case file as the first argument: enclose bench CASE"})
    p.set_defaults(func=run)


def relative_diff(a: float, b: float, floor: float) -> float:
    """``|a - b| / max(|b|, floor)`` with ``floor > 0``."""
    return abs(a - b) / max(abs(b), floor)


def record_inputs(case, steps: int):
    """The relative states and references of a closed-loop run, one per control step."""
    from companion.guidance.kinematics import PlanarState, relative_state
    from sim.engagement import simulate

    period = case.sim.control_period_s
    result = simulate(case, duration_s=steps * period)
    s = result.series
    inputs = []
    for i in range(min(steps, len(s["t"]))):
        p = PlanarState(s["pursuer_x"][i], s["pursuer_y"][i], case.engagement.pursuer_speed_m_s,
                        s["pursuer_heading"][i])
        q = PlanarState(s["target_x"][i], s["target_y"][i], case.engagement.target_speed_m_s,
                        s["target_heading"][i])
        inputs.append((relative_state(p, q), case.reference.at(float(s["t"][i]))))
    return period, inputs


def time_backend(params, period, inputs):
    law = EnclosingLaw(params)
    step = law.step
    clock = time.perf_counter_ns
    times, accels = [], []
    for rel, ref in inputs:
        t0 = clock()
        cmd = step(period, rel, ref)
        times.append(clock() - t0)
        accels.append(cmd.lateral_accel_m_s2)
    return statistics.median(times) / 1000.0, accels


def run(args) -> int:
    from enclose.commands import UserError

    if args.steps < 10_000:
        raise UserError(f"--steps must be at least 10000, got {args.steps}")
    case = load_case(args.case)
    period, inputs = record_inputs(case, args.steps)
    closed = dataclasses.replace(case.law, riccati="closed_form")
    scipy_params = dataclasses.replace(case.law, riccati="scipy")
    us_closed, a_closed = time_backend(closed, period, inputs)
    us_scipy, a_scipy = time_backend(scipy_params, period, inputs)
    floor = 0.01 * case.law.a_max_m_s2
    max_rel = max(relative_diff(a, b, floor) for a, b in zip(a_closed, a_scipy))
    out = {
        "step_us_closed": us_closed,
        "step_us_scipy": us_scipy,
        "ratio": us_scipy / us_closed,
        "max_rel_diff_aP": max_rel,
    }
    if args.json:
        print(json.dumps(out))
    else:
        print(f"law step along {len(inputs)} steps of {case.name} (median of per-step times)")
        print(f"  closed-form backend  {us_closed:10.2f} us")
        print(f"  scipy backend        {us_scipy:10.2f} us")
        print(f"  ratio scipy/closed   {out['ratio']:10.1f}")
        print(f"  max rel diff in a_P  {max_rel:10.3g}  (relative to max(|a_P|, {floor:g} m/s^2))")
    return 0
