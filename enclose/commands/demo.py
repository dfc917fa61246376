"""``enclose demo``: the whole system in one command, on loopback.

Starts three processes: the fake autopilot (``enclose fake-autopilot``, the
vehicle and the ground truth), the target (``enclose target``, a separate
MAVLink system on the fake's second link) and the companion (``enclose run
--engage``), runs the profile's maneuvering-target scenario at ``--speedup``,
then prints the ground-truth metrics from the fake's report and writes the
figures (from the companion's own CSV of guidance internals), the report and
every process's log to ``--out``.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from enclose.commands import removed_options
from enclose.commands.fake_autopilot import REPORT_NAME
from sim.loopback import free_port, wait_tcp_listening

ROOT = Path(__file__).resolve().parents[2]
PROFILES = ("arducopter", "arduplane", "px4")


def register(sub) -> None:
    p = sub.add_parser("demo", help="fake autopilot + target + companion on loopback, metrics and figures",
                       description=__doc__.split("\n\n", 1)[1])
    p.add_argument("--profile", choices=PROFILES, default="arducopter")
    p.add_argument("--speedup", type=float, default=10.0, metavar="N",
                   help="simulated seconds per wall second (default 10)")
    p.add_argument("--out", metavar="DIR", help="output folder (default: enclose-demo-<profile>)")
    p.add_argument("--sim-seconds", type=float, metavar="S",
                   help="simulated seconds (default: the scenario's)")
    p.add_argument("scenario", metavar="SCENARIO", nargs="?",
                   help="fake-autopilot scenario (default: configs/scenarios/<profile>-maneuvering.toml)")
    p.add_argument("config", metavar="CONFIG", nargs="?",
                   help="companion configuration (default: configs/companion/fake-<profile>.toml); its "
                        "[reference] should equal the scenario's")
    removed_options(p, {
        "--scenario": "give the scenario as the first argument: enclose demo [SCENARIO [CONFIG]]",
        "--config": "give the companion configuration after the scenario: enclose demo SCENARIO CONFIG",
        "--duration": "simulated time is --sim-seconds S",
    })
    p.set_defaults(func=run)
def run(args) -> int:
    from enclose.commands import UserError, output_folder
    from enclose.commands.sim import format_metrics_table
    from sim.scenario import load_scenario

    if not args.speedup > 0:
        raise UserError(f"--speedup must be positive, got {args.speedup}")
    if args.sim_seconds is not None and not args.sim_seconds > 0:
        raise UserError(f"--sim-seconds must be positive, got {args.sim_seconds}")
    scenario_path = Path(args.scenario).resolve() if getattr(args, "scenario", None) else \
        ROOT / "configs" / "scenarios" / f"{args.profile}-maneuvering.toml"
    config_path = Path(args.config).resolve() if getattr(args, "config", None) else \
        ROOT / "configs" / "companion" / f"fake-{args.profile}.toml"
    scenario = load_scenario(scenario_path)
    out = output_folder(args.out or f"enclose-demo-{args.profile}", "--out")
    duration = args.sim_seconds or scenario.run.duration_s
    vehicle_port, target_port = free_port(), free_port()
    enclose = [sys.executable, "-m", "enclose"]
    o = scenario.origin
    commands = {
        "fake-autopilot": enclose + [
            "fake-autopilot", str(scenario_path), "--profile", args.profile,
            "--listen", f"tcpin:127.0.0.1:{vehicle_port}", "--listen", f"tcpin:127.0.0.1:{target_port}",
            "--target", "external", "--speedup", f"{args.speedup:g}", "--sim-seconds", f"{duration:g}",
            "--out", str(out), "--no-record"],
        "companion": enclose + [
            "run", str(config_path), "--connect", f"tcp:127.0.0.1:{vehicle_port}", "--engage",
            "--csv", str(out / "companion.csv"), "--log", str(out / "companion.log"), "--out", str(out)],
        "target": enclose + [
            "target", str(scenario_path), "--connect", f"tcp:127.0.0.1:{target_port}",
            f"--origin={o.lat_deg},{o.lon_deg},{o.alt_m}", "--speedup", f"{args.speedup:g}"],
    }
    procs: dict[str, subprocess.Popen] = {}
    files = []
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    wall_limit = duration / args.speedup + 30.0
    start = time.monotonic()
    print(f"enclose demo: {args.profile} on {scenario.name}, {duration:g} s simulated at x{args.speedup:g} "
          f"(about {duration / args.speedup:.0f} s); output in {out}/", flush=True)
    try:
        for name in ("fake-autopilot", "companion", "target"):
            stdout = open(out / f"{name}.out", "w")
            stderr = open(out / f"{name}.err", "w")
            files += [stdout, stderr]
            procs[name] = subprocess.Popen(commands[name], stdout=stdout, stderr=stderr, cwd=ROOT, env=env,
                                           start_new_session=True)
            if name == "fake-autopilot" and not wait_tcp_listening(vehicle_port, 10.0):
                raise UserError(f"the fake autopilot did not start; see {out / 'fake-autopilot.err'}")
        try:
            procs["fake-autopilot"].wait(wall_limit)
        except subprocess.TimeoutExpired:
            raise UserError(
                f"the run did not finish within {wall_limit:.0f} s of wall time; see {out}/") from None
    except KeyboardInterrupt:
        print("enclose demo: interrupted", file=sys.stderr)
        return 130
    finally:
        for name in ("companion", "target", "fake-autopilot"):
            p = procs.get(name)
            if p is not None and p.poll() is None:
                try:
                    os.killpg(p.pid, signal.SIGINT)
                    p.wait(5.0)
                except (ProcessLookupError, subprocess.TimeoutExpired):
                    pass
            if p is not None and p.poll() is None:
                try:
                    os.killpg(p.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                p.wait(5.0)
        for f in files:
            f.close()
    wall = time.monotonic() - start
    report_path = out / REPORT_NAME
    if not report_path.exists():
        raise UserError(f"no ground-truth report was written; see {out}/fake-autopilot.err")
    report = json.loads(report_path.read_text())
    print(format_metrics_table(report, f"{args.profile}: ground truth from the fake autopilot "
                                       f"({duration:g} s simulated in {wall:.1f} s)"))
    figures = _plot(out, args.profile, scenario.reference)
    for path in figures:
        print(f"wrote {path}")
    for name in (REPORT_NAME, "companion.tlog", "companion.csv", "companion.log", "fake-autopilot.err",
                 "target.err"):
        if (out / name).exists():
            print(f"wrote {out / name}")
    return 0


def _plot(out: Path, profile: str, reference=None) -> list[Path]:
    import csv

    import numpy as np

    from companion.observers import by_symbol
    from companion.plots import plot_engagement

    path = out / "companion.csv"
    if not path.exists():
        return []
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    if len(rows) < 2:
        return []
    series = by_symbol({k: np.array([float(r[k]) for r in rows]) for k in rows[0]})
    return plot_engagement(series, out, profile, title=f"{profile} demo (companion view)",
                           reference=reference)
