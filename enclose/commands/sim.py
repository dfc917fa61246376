"""``enclose sim CONFIG``: run one planar engagement and print its metrics."""

from __future__ import annotations

import dataclasses
import json
import time

from companion.metrics import Metrics
from companion.progress import ProgressBar
from enclose.commands import removed_options
from sim.cases import load_case, make_sim_config

METRIC_UNITS = {
    "settle_time_s": "s", "rho_rms_m": "m", "rho_max_m": "m", "final_aP_mps2": "m/s^2",
    "final_sigma_rad": "rad", "mean_aP_last10_mps2": "m/s^2", "mean_sigma_last10_rad": "rad",
    "energy_m2ps3": "m^2/s^3", "saturated_fraction": "-", "min_range_m": "m", "wall_time_s": "s",
}


def register(sub) -> None:
    p = sub.add_parser("sim", help="simulate one planar engagement from a case file",
                       description="Simulate one planar engagement and print its metrics.")
    p.add_argument("config", metavar="CONFIG", help="case file, e.g. configs/cases/case1.toml")
    p.add_argument("--sim-seconds", type=float, metavar="S", help="simulated seconds (overrides the file)")
    p.add_argument("--dt", type=float, metavar="S",
                   help="RK4 step; also the control period when the file does not set one")
    p.add_argument("--out", metavar="DIR", help="write the paper-style PNG figures in DIR")
    p.add_argument("--json", action="store_true", help="print one JSON object of metrics")
    p.add_argument("--csv", metavar="FILE", help="write the time series as CSV")
    p.add_argument("--law", default="sdre-ismc", metavar="NAME",
                   help="guidance law: sdre-ismc (default), lyapunov-vf or fblin-pd; the baselines fly "
                        "under the case's a_max_m_s2")
    removed_options(p, {"--duration": "simulated time is --sim-seconds S",
                        "--plot": "figures go to --out DIR"})
    p.set_defaults(func=run)


def format_metrics_table(metrics: dict[str, float | None], title: str) -> str:
    lines = [title, "-" * len(title)]
    for key, value in metrics.items():
        shown = "never" if value is None and key == "settle_time_s" else (
            "n/a" if value is None else f"{value:.6g}")
        lines.append(f"{key:<24} {shown:>14} {METRIC_UNITS.get(key, '')}")
    return "\n".join(lines)


def metrics_with_wall_time(metrics: Metrics, wall_time_s: float) -> dict[str, float | None]:
    out = metrics.as_dict()
    out["wall_time_s"] = wall_time_s
    return out


def run(args) -> int:
    from enclose.commands import UserError, output_file, output_folder
    from sim.engagement import simulate

    if args.out:
        output_folder(args.out, "--out")
    if args.csv:
        output_file(args.csv, "--csv")

    case = load_case(args.config)
    if args.dt is not None or args.sim_seconds is not None:
        dt = args.dt if args.dt is not None else case.sim.dt_s
        if not dt > 0:
            raise UserError(f"--dt must be positive, got {dt}")
        period = dt if case.sim.control_period_s == case.sim.dt_s else case.sim.control_period_s
        duration = args.sim_seconds if args.sim_seconds is not None else case.sim.duration_s
        if not duration > 0:
            raise UserError(f"--sim-seconds must be positive, got {duration}")
        case = dataclasses.replace(case, sim=make_sim_config(dt, period, duration, "command line"))
    from companion.guidance.registry import LAW_NAMES, make_law

    if args.law not in LAW_NAMES:
        raise UserError(f"--law must be one of {', '.join(LAW_NAMES)}, got {args.law!r}")
    law = make_law(args.law, case.law)
    start = time.perf_counter()
    result = simulate(case, law=law, progress=ProgressBar(f"sim {case.name}"))
    wall = time.perf_counter() - start
    metrics = metrics_with_wall_time(result.metrics(), wall)
    if args.csv:
        result.to_csv(args.csv)
    paths = []
    if args.out:
        from companion.plots import plot_engagement

        paths = plot_engagement(result.series, args.out, case.name, title=case.name,
                                reference=case.reference)
    if args.json:
        print(json.dumps(metrics))
    else:
        print(format_metrics_table(metrics, f"{case.name}: {case.sim.duration_s:g} s simulated, "
                                             f"dt {case.sim.dt_s:g} s, control every "
                                             f"{case.sim.control_period_s:g} s"))
        for path in paths:
            print(f"wrote {path}")
        if args.csv:
            print(f"wrote {args.csv}")
    return 0
