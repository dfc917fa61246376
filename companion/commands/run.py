"""``enclose run --config FILE``: the companion, beside a real or fake autopilot.

Connects to the autopilot (``--connect`` or ``[link] connect``), optionally to a
second link carrying the target (``--target-connect``), and runs the
enclosing law on every vehicle position update. One status line per second
on standard output; events on standard error (and in ``--log``). Ctrl-C
(SIGINT) or SIGTERM stops it cleanly: the links are closed and the files
flushed; no further setpoint is sent, so the autopilot's own setpoint
timeout takes over.
"""

from __future__ import annotations

import dataclasses
import gc
import json
import signal
import sys
import time


def register(sub) -> None:
    p = sub.add_parser("run", help="run the companion beside an autopilot",
                       description=__doc__.split("\n\n", 1)[1])
    p.add_argument("--config", required=True,
                   help="companion configuration, e.g. configs/companion/sitl-arducopter.toml")
    p.add_argument("--connect", metavar="URL", help="autopilot link (overrides [link] connect)")
    p.add_argument("--target-connect", metavar="URL", help="second link carrying the target")
    p.add_argument("--engage", action="store_true", help="request the guided/offboard mode (engage = true)")
    p.add_argument("--arm", action="store_true", help="arm the vehicle if it is disarmed (never otherwise)")
    p.add_argument("--csv", metavar="FILE", help="write the guidance internals, one row per step")
    p.add_argument("--log", metavar="FILE", help="also write the event log here")
    p.add_argument("--latency", metavar="FILE", help="write receipt->sent latencies (JSON) at exit")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds of wall time")
    p.add_argument("--quiet", action="store_true", help="no status line")
    p.set_defaults(func=run)


def run(args) -> int:
    from companion.app import Companion, load_companion_config, run_loop
    from companion.commands import UserError
    from companion.mavlink.link import LinkError, LinkSet, MavLink

    config = load_companion_config(args.config)
    link_cfg = config.link
    if args.connect:
        link_cfg = dataclasses.replace(link_cfg, connect=args.connect)
    if args.target_connect:
        link_cfg = dataclasses.replace(link_cfg, target_connect=args.target_connect)
    engage = dataclasses.replace(config.engage, engage=config.engage.engage or args.engage,
                                 arm=config.engage.arm or args.arm)
    config = dataclasses.replace(config, link=link_cfg, engage=engage)
    if args.duration is not None and not args.duration > 0:
        raise UserError(f"--duration must be positive, got {args.duration}")

    stop = {"flag": False, "signal": None}

    def on_signal(signum, _frame):
        stop["flag"], stop["signal"] = True, signum

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)

    log_file = open(args.log, "w", encoding="utf-8") if args.log else None
    csv_file = open(args.csv, "w", encoding="utf-8", newline="") if args.csv else None

    def log(line: str) -> None:
        print(line, file=sys.stderr, flush=True)
        if log_file is not None:
            log_file.write(line + "\n")
            log_file.flush()

    def status(line: str) -> None:
        if not args.quiet:
            print(line, flush=True)
        if log_file is not None:
            log_file.write(line + "\n")

    links = None
    try:
        try:
            ids = dict(system_id=link_cfg.system_id, component_id=link_cfg.component_id,
                       peer_system_id=link_cfg.vehicle_system_id)
            vehicle = MavLink(link_cfg.connect, name="vehicle", **ids)
            target = None
            if link_cfg.target_connect:
                target = MavLink(link_cfg.target_connect, name="target", **ids)
        except LinkError as exc:
            raise UserError(str(exc)) from None
        links = LinkSet(vehicle, target)
        companion = Companion(config, links.send, send_all=lambda m: links.send_heartbeat(), log=log,
                              status=status, csv_file=csv_file, record_latency=bool(args.latency))
        log(f"enclose run: {config.name}, profile {config.vehicle.profile} ({config.vehicle.control_mode}), "
            f"autopilot {link_cfg.connect}" + (f", target {link_cfg.target_connect}" if target else "")
            + (", engage" if engage.engage else ", waiting for the pilot") + (", arm" if engage.arm else ""))
        deadline = time.monotonic() + args.duration if args.duration else None
        # The loop allocates many short-lived message objects; move what exists now out of the collector's
        # way and collect the young generation less often, so a collection does not land between a
        # position message and its setpoint every few periods.
        gc.collect()
        gc.freeze()
        gc.set_threshold(50_000, 50, 100)
        run_loop(companion, links,
                 should_stop=lambda: stop["flag"] or (deadline is not None and time.monotonic() >= deadline))
        reason = {signal.SIGINT: "interrupted (SIGINT)", signal.SIGTERM: "terminated (SIGTERM)"}.get(
            stop["signal"], "duration reached")
        log(f"enclose run: {reason}; {companion.setpoints_sent} guidance setpoints sent; stopping")
        if args.latency and companion.latencies is not None:
            with open(args.latency, "w", encoding="utf-8") as fh:
                json.dump(companion.latencies, fh)
    finally:
        if links is not None:
            links.close()
        if csv_file is not None:
            csv_file.close()
        if log_file is not None:
            log_file.close()
    return 0
