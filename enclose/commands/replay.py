"""``enclose replay LOG [CONFIG]``: run the companion again on a recorded engagement.

Feeds the log's messages to the same companion as the live loop, with the receipt times the log
recorded, and reports what it commanded: with the configuration of the run (``config.toml`` beside a
log written by ``enclose run``, or CONFIG) the recorded setpoints are reproduced and the largest
difference is reported; with another configuration it is what the law would have commanded along the
recorded path: open loop, since the vehicle did not fly those commands. Reads MAVLink telemetry logs
(.tlog of enclose run, MAVProxy, QGroundControl) and ArduPilot DataFlash logs (.bin); see
docs/replay.md for the fields read.
"""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

from enclose.commands import removed_options


def register(sub) -> None:
    p = sub.add_parser("replay", help="replay a recorded engagement through the companion",
                       description=__doc__.split("\n\n", 1)[1])
    p.add_argument("log", metavar="LOG", help="telemetry log (.tlog) or DataFlash log (.bin)")
    p.add_argument("config", metavar="CONFIG", nargs="?",
                   help="companion configuration (default: config.toml beside the log, as enclose run "
                        "records it)")
    p.add_argument("--vehicle-sysid", type=int, metavar="N",
                   help="the vehicle's system id ([link] vehicle_system_id)")
    p.add_argument("--target-sysid", type=int, metavar="N",
                   help="the target's system id ([target] system_id)")
    p.add_argument("--engaged", choices=("auto", "log", "always"), default="auto",
                   help="log: follow the recorded modes as the companion did; always: run the law at every "
                        "vehicle update; auto (default): log if the log holds the companion's setpoints")
    p.add_argument("--out", metavar="DIR",
                   help="write the paper-style figures of the longest engagement in DIR")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--csv", metavar="FILE", help="write the recomputed guidance series (one row per step)")
    removed_options(p, {"--config": "give the configuration after the log: enclose replay LOG CONFIG",
                        "--plot": "figures go to --out DIR"})
    p.set_defaults(func=run)


def _config(args):
    from companion.companion_config import load_companion_config
    from enclose.commands import UserError

    log = Path(args.log)
    beside = log.parent / "config.toml"
    if args.config:
        path = Path(args.config)
    elif beside.is_file():
        path = beside
    else:
        raise UserError(f"no config.toml beside {log}: give the companion configuration after the log "
                        "(enclose replay LOG CONFIG)")
    if not path.exists():
        raise UserError(f"{path}: no such file")
    config = load_companion_config(path)
    # The run's command-line choices (--engage, --arm) are part of what the companion did.
    run_file = log.parent / "run.json"
    if run_file.is_file():
        try:
            run = json.loads(run_file.read_text())
            config = dataclasses.replace(
                config, engage=dataclasses.replace(
                    config.engage, engage=bool(run.get("engage", config.engage.engage)),
                    arm=bool(run.get("arm", config.engage.arm))),
                link=dataclasses.replace(config.link, target_connect=str(run.get("target_connect") or ""),
                                         backend=str(run.get("backend") or config.link.backend)))
        except (ValueError, AttributeError):
            pass
    link, target = config.link, config.target
    for name, value in (("--vehicle-sysid", args.vehicle_sysid), ("--target-sysid", args.target_sysid)):
        if value is not None and not 1 <= value <= 255:
            raise UserError(f"{name}: MAVLink system ids are 1..255, got {value}")
    if args.vehicle_sysid is not None:
        link = dataclasses.replace(link, vehicle_system_id=args.vehicle_sysid)
    if args.target_sysid is not None:
        target = dataclasses.replace(target, system_id=args.target_sysid)
    return dataclasses.replace(config, link=link, target=target), path


def format_summary(summary: dict, config_path: Path) -> str:
    from companion.metrics import Metrics
    from enclose.commands.sim import format_metrics_table

    s = summary
    lines = [f"replay of {s['log']} ({s['format']}) with {config_path}"]
    if s["open_loop"]:
        lines.append("OPEN LOOP: the vehicle flew the recorded path, not these commands; the series is what "
                     "the law would have commanded along it")
    else:
        lines.append("reproduction: the recomputed setpoints are those recorded")
    rows = [
        ("duration", f"{s['duration_s']:.3f}", "s"),
        ("messages read", s["messages"], ""),
        ("bad frames skipped", s["bad_frames"], f"({s['skipped_bytes']} bytes)"),
        ("truncated at the end", "yes" if s["truncated"] else "no", ""),
        ("out-of-order timestamps", s["out_of_order"], ""),
        ("unknown message ids", s["unknown_frames"], ""),
        ("engagements found", s["engagements"], f"(engaged: {s['engaged_from']})"),
        ("guidance steps", s["guidance_steps"], ""),
        ("setpoints recorded", s["setpoints_recorded"], ""),
        ("setpoints recomputed", s["setpoints_recomputed"], f"({s['setpoints_matched']} paired, "
                                                            f"{s['setpoints_bit_exact']} bit-exact)"),
        ("max setpoint rel. diff", "n/a" if s["max_setpoint_rel_diff"] is None
         else f"{s['max_setpoint_rel_diff']:.3g}", ""),
    ]
    lines += [f"{name:<24} {str(value):>14} {unit}".rstrip() for name, value, unit in rows]
    keys = [f.name for f in dataclasses.fields(Metrics)]
    title = "metrics of the longest engagement (logged positions, r_d of the config)"
    lines.append(format_metrics_table({k: s[k] for k in keys}, title))
    for note in s["notes"]:
        lines.append(f"note: {note}")
    return "\n".join(lines)


def run(args) -> int:
    from companion.progress import ProgressBar
    from companion.replay import check_log, replay
    from companion.tlog import LogFormatError
    from enclose.commands import UserError, output_file, output_folder

    try:
        check_log(args.log)
    except LogFormatError as exc:
        raise UserError(str(exc)) from None
    config, config_path = _config(args)
    if args.out:
        output_folder(args.out, "--out")
    if args.csv:
        output_file(args.csv, "--csv")
    csv_file = None
    try:
        if args.csv:
            try:
                Path(args.csv).parent.mkdir(parents=True, exist_ok=True)
                csv_file = open(args.csv, "w", encoding="utf-8", newline="")
            except OSError as exc:
                raise UserError(f"--csv {args.csv}: {exc.strerror or exc}") from None
        bar = ProgressBar(f"replay {Path(args.log).name}")
        try:
            result = replay(args.log, config, engaged=args.engaged, csv_file=csv_file, progress=bar)
        except LogFormatError as exc:
            raise UserError(str(exc)) from None
    finally:
        if csv_file is not None:
            csv_file.close()
    summary = result.summary()
    summary["config"] = str(config_path)
    paths = []
    if args.out:
        seg = result.main_segment()
        if seg is None or seg[1] - seg[0] < 2:
            summary["notes"].append("no engagement with two guidance steps or more: no figures")
        else:
            from companion.observers import by_symbol
            from companion.plots import plot_engagement

            name = Path(args.log).stem
            title = f"{name} replay" + (" (open loop)" if result.open_loop else "")
            paths = [str(p) for p in plot_engagement(by_symbol(result.series(seg)), args.out, name,
                                                     title=title, reference=config.reference)]
    summary["figures"] = paths
    if args.json:
        print(json.dumps(summary))
    else:
        print(format_summary(summary, config_path))
        for p in paths + ([args.csv] if args.csv else []):
            print(f"wrote {p}")
    sys.stdout.flush()
    return 0
