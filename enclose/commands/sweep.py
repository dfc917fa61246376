"""``enclose sweep CONFIG``: Monte Carlo comparison of guidance laws on random engagements.

Draws ``--n`` engagements from the ranges of the sweep file (geometry, target
speed and maneuver, sensing imperfections) with ``--seed``, flies every law of
``--law`` over the same engagements, and prints one summary row per law:
failure rate (failures as defined in the file), percentiles of settle time and
RMS |rho|, mean saturation share. With ``--out DIR`` it also writes the raw
per-run table (``runs.csv``), the summary (``summary.csv``), histograms of
settle time and RMS |rho| and a scatter of the two (PNG). The same seed gives
the same numbers.

With ``--scheduler ADDRESS`` the runs are flown on a Dask cluster in chunks of
``--chunk`` engagements (``local``: a cluster of ``--workers`` processes on
this machine); the numbers are those of the single process, bit for bit. A
sweep file with a ``[grid]`` table runs one sub-sweep per cell of the grid and
prints, per cell and law, the failure rate and the RMS |rho| percentiles;
``--out`` then writes grid.csv and heat maps of both.
"""

from __future__ import annotations

import contextlib
import csv
import json
import math
import time
from pathlib import Path

import numpy as np

from companion.guidance.registry import LAW_NAMES
from companion.progress import ProgressBar

DEFAULT_SWEEP = Path(__file__).resolve().parents[2] / "configs" / "sweeps" / "default.toml"


def register(sub) -> None:
    p = sub.add_parser("sweep", help="Monte Carlo sweep: compare guidance laws on random engagements",
                       description=__doc__.split("\n\n", 1)[1])
    p.add_argument("config", metavar="CONFIG", nargs="?", default=str(DEFAULT_SWEEP),
                   help="sweep file (default: configs/sweeps/default.toml)")
    p.add_argument("--n", type=int, default=200, help="number of random engagements (default 200)")
    p.add_argument("--seed", type=int, default=0, metavar="N", help="seed of all random draws (default 0)")
    p.add_argument("--law", action="extend", nargs="+", choices=LAW_NAMES, metavar="NAME",
                   help=f"law(s) to fly: {', '.join(LAW_NAMES)} (default: all three)")
    p.add_argument("--out", metavar="DIR", help="write runs.csv, summary.csv and PNG figures here")
    p.add_argument("--json", action="store_true", help="print one JSON object keyed by law name")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="run on the Dask scheduler at ADDRESS (e.g. tcp://127.0.0.1:8786), or 'local' for a "
                        "cluster on this machine (needs the 'distributed' extra)")
    p.add_argument("--workers", type=int, metavar="N",
                   help="worker processes of --scheduler local (default: one per core)")
    p.add_argument("--chunk", type=int, metavar="N",
                   help="engagements per task with --scheduler (default: about four tasks per worker, law)")
    p.add_argument("--scheduler-timeout", type=float, metavar="S",
                   help="seconds to wait for the scheduler of --scheduler to answer (default 10)")
    p.set_defaults(func=run)


def _fmt(value, unit: str) -> str:
    """A summary cell: the value with its unit; a settle time that is never reached reads "never"."""
    if value is None:
        return "never" if unit == "s" else "n/a"
    return f"{value:.4g} {unit}"


def format_summary(summaries: dict[str, dict], n: int, seed: int, config: str) -> str:
    head = (f"{'law':<12} {'n':>6} {'fail':>7} {'settle p50':>11} {'settle p95':>11} "
            f"{'rms|rho| p50':>13} {'rms|rho| p95':>13} {'sat mean':>9}")
    lines = [f"sweep {config}: {n} engagements, seed {seed}", head, "-" * len(head)]
    for name, s in summaries.items():
        lines.append(
            f"{name:<12} {s['n']:>6d} {100 * s['failure_rate']:>6.1f}%"
            f" {_fmt(s['settle_time_s_p50'], 's'):>11} {_fmt(s['settle_time_s_p95'], 's'):>11}"
            f" {_fmt(s['rho_rms_m_p50'], 'm'):>13} {_fmt(s['rho_rms_m_p95'], 'm'):>13}"
            f" {100 * (s['saturated_fraction_mean'] or 0.0):>8.1f}%"
        )
    return "\n".join(lines)


def write_outputs(out_dir: str, drawn: dict[str, np.ndarray], runs, summaries: dict[str, dict]) -> list[Path]:
    """runs.csv (one row per run and law), summary.csv and three PNG figures."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    metric_keys = None
    runs_path = out / "runs.csv"
    with runs_path.open("w", newline="") as fh:
        writer = csv.writer(fh)
        for law in runs:
            for i, m in enumerate(law.metrics):
                values = m.as_dict() if m is not None else {}
                if metric_keys is None:
                    metric_keys = list(values) if values else []
                    writer.writerow(["run", "law", "path", "failed", *drawn.keys(), *metric_keys])
                row = [i, law.name, law.path, int(law.failed[i])]
                row += [_csv_value(drawn[k][i]) for k in drawn]
                row += ["" if values.get(k) is None else repr(float(values[k])) for k in metric_keys]
                writer.writerow(row)
    paths.append(runs_path)
    summary_path = out / "summary.csv"
    with summary_path.open("w", newline="") as fh:
        writer = csv.writer(fh)
        keys = list(next(iter(summaries.values())))
        writer.writerow(["law", *keys])
        for name, s in summaries.items():
            writer.writerow([name, *("" if s[k] is None else s[k] for k in keys)])
    paths.append(summary_path)
    paths += _plots(out, runs)
    return paths


def _csv_value(v) -> str:
    if isinstance(v, np.bool_ | bool):
        return str(int(v))
    if isinstance(v, np.integer | int):
        return str(int(v))
    return repr(float(v))


def _plots(out: Path, runs) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    series = {}
    for law in runs:
        settle = np.array([m.settle_time_s if m is not None and m.settle_time_s is not None else np.nan
                           for m in law.metrics])
        rho = np.array([m.rho_rms_m if m is not None and m.rho_rms_m is not None else np.nan
                        for m in law.metrics])
        series[law.name] = (settle, rho, law.failed)

    fig, ax = plt.subplots(figsize=(6.5, 4))
    finite = np.concatenate([s[np.isfinite(s)] for s, _, _ in series.values()] or [np.array([0.0])])
    bins = np.linspace(0.0, max(1.0, float(np.max(finite)) if finite.size else 1.0), 41)
    for name, (settle, _, _) in series.items():
        never = int(np.count_nonzero(~np.isfinite(settle)))
        ax.hist(settle[np.isfinite(settle)], bins=bins, histtype="step", lw=1.4,
                label=f"{name} ({never} never settle)")
    ax.set_xlabel("settle time (|rho| < 1 m to the end) [s]")
    ax.set_ylabel("runs")
    ax.set_title("Settle time")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    paths.append(out / "hist_settle_time.png")
    fig.savefig(paths[-1], dpi=120)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6.5, 4))
    positive = np.concatenate([r[np.isfinite(r) & (r > 0)] for _, r, _ in series.values()]
                              or [np.array([1.0])])
    lo = max(1e-6, float(np.min(positive))) if positive.size else 1e-3
    hi = max(lo * 10, float(np.max(positive))) if positive.size else 1.0
    bins = np.logspace(math.log10(lo), math.log10(hi), 41)
    for name, (_, rho, _) in series.items():
        ax.hist(np.clip(rho[np.isfinite(rho)], lo, hi), bins=bins, histtype="step", lw=1.4, label=name)
    ax.set_xscale("log")
    ax.set_xlabel("RMS |rho| over t >= 20 s [m]")
    ax.set_ylabel("runs")
    ax.set_title("Steady-state range error")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    paths.append(out / "hist_rho_rms.png")
    fig.savefig(paths[-1], dpi=120)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    for k, (name, (settle, rho, failed)) in enumerate(series.items()):
        shown = np.where(np.isfinite(settle), settle, np.nanmax(np.r_[finite, 0.0]) * 1.05 + 1.0)
        color = f"C{k}"
        ax.scatter(shown[~failed], np.clip(rho[~failed], lo, hi), s=8, color=color, alpha=0.6, label=name)
        ax.scatter(shown[failed], np.clip(rho[failed], lo, hi), s=14, color=color, marker="x", alpha=0.8)
    ax.set_yscale("log")
    ax.set_xlabel("settle time [s] (right edge: never settles)")
    ax.set_ylabel("RMS |rho| over t >= 20 s [m]")
    ax.set_title("Outcome of every run (x: failed)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    paths.append(out / "scatter_outcomes.png")
    fig.savefig(paths[-1], dpi=120)
    plt.close(fig)
    return paths


def _check_args(args) -> None:
    from enclose.commands import UserError

    if args.n < 1:
        raise UserError(f"--n must be at least 1, got {args.n}")
    if args.seed < 0:
        raise UserError(f"--seed must be non-negative, got {args.seed}")
    if args.chunk is not None and args.chunk < 1:
        raise UserError(f"--chunk must be at least 1, got {args.chunk}")
    if args.workers is not None and args.workers < 1:
        raise UserError(f"--workers must be at least 1, got {args.workers}")
    wait_s = args.scheduler_timeout
    if wait_s is not None and not (wait_s > 0 and math.isfinite(wait_s)):
        raise UserError(f"--scheduler-timeout must be a positive number of seconds, got {wait_s}")
    if args.scheduler is None and (args.chunk is not None or args.workers is not None
                                   or args.scheduler_timeout is not None):
        raise UserError("--chunk, --workers and --scheduler-timeout need --scheduler")
    if args.workers is not None and args.scheduler != "local":
        raise UserError("--workers sets the size of --scheduler local; a remote cluster has its own workers")


@contextlib.contextmanager
def sweep_runner(args, label: str):
    """A function ``(sweeps, n, seed, laws) -> [(drawn, runs), ...]``: here, or on the cluster of --scheduler.

    One sweep runs as :func:`sim.sweep.run_sweep` runs it; several (a grid's cells) are flown together.
    """
    from enclose.commands import UserError
    from sim.grid import run_cells
    from sim.sweep import run_sweep

    if args.scheduler is None:
        def local(sweeps, n, seed, laws):
            if len(sweeps) == 1:
                return [run_sweep(sweeps[0], n, seed, laws, progress=ProgressBar(label))]
            return run_cells(sweeps, n, seed, laws, progress=ProgressBar(label))

        yield local
        return
    from sim.distributed import DistributedUnavailable, SchedulerError, connect, run_sweeps_distributed

    try:
        # Unset, connect's own default (sim.distributed.CONNECT_TIMEOUT_S).
        timeout = {} if args.scheduler_timeout is None else {"timeout_s": args.scheduler_timeout}
        with connect(args.scheduler, workers=args.workers, **timeout) as client:
            yield lambda sweeps, n, seed, laws: run_sweeps_distributed(
                sweeps, n, seed, laws, client, chunk=args.chunk, progress=ProgressBar(label))
    except (DistributedUnavailable, SchedulerError) as exc:
        raise UserError(str(exc)) from None


def run(args) -> int:
    from enclose.commands import output_folder
    from sim.grid import load_grid
    from sim.sweep import load_sweep, summarise

    _check_args(args)
    laws = list(dict.fromkeys(args.law)) if args.law else list(LAW_NAMES)
    grid = load_grid(args.config)
    sweep = load_sweep(args.config) if grid is None else None
    if args.out:
        output_folder(args.out, "--out")
    if grid is not None:
        from enclose.commands.sweep_grid import run_grid_command

        with sweep_runner(args, f"grid {grid.name}") as runner:
            return run_grid_command(args, grid, laws, runner)
    with sweep_runner(args, f"sweep {sweep.name}") as runner:
        start = time.perf_counter()
        drawn, runs = runner([sweep], args.n, args.seed, laws)[0]
        wall = time.perf_counter() - start
    summaries = {law.name: summarise(law) for law in runs}
    paths = write_outputs(args.out, drawn, runs, summaries) if args.out else []
    if args.json:
        print(json.dumps({**summaries, "wall_time_s": wall}))
    else:
        print(format_summary(summaries, args.n, args.seed, args.config))
        paths_note = ", ".join(f"{law.name}: {law.path}" for law in runs)
        where = "" if args.scheduler is None else f" on {args.scheduler}"
        print(f"simulator per law: {paths_note}; wall time {wall:.2f} s{where}")
        for path in paths:
            print(f"wrote {path}")
    return 0
