"""``enclose run CONFIG``: the companion, beside a real or fake autopilot.

Connects to the autopilot (``--connect`` or ``[link] connect``), optionally to a
second link carrying the target (``--target-connect``), and runs the
enclosing law on every vehicle position update. One status line per second
on standard output; events on standard error. Every run is recorded in its
own folder (``[log] dir``/start time, or ``--out``): ``companion.tlog``
(every MAVLink frame received and sent), ``guidance.csv`` (the guidance
internals, one row per step) and ``events.log``; ``--csv`` and ``--log``
put the last two elsewhere, ``--no-record`` writes only those asked for.
Ctrl-C (SIGINT) or SIGTERM stops it cleanly: the links are closed and the
files flushed; no further setpoint is sent, so the autopilot's own setpoint
timeout takes over.
"""

from __future__ import annotations

import dataclasses
import gc
import json
import math
import signal
import sys
import time
from pathlib import Path

from enclose.commands import removed_options


def register(sub) -> None:
    p = sub.add_parser("run", help="run the companion beside an autopilot",
                       description=__doc__.split("\n\n", 1)[1])
    p.add_argument("config", metavar="CONFIG",
                   help="companion configuration, e.g. configs/companion/sitl-arducopter.toml")
    p.add_argument("--connect", metavar="URL", help="autopilot link (overrides [link] connect)")
    p.add_argument("--target-connect", metavar="URL", help="second link carrying the target")
    p.add_argument("--backend", choices=("pymavlink", "mavsdk"),
                   help="autopilot edge (overrides [link] backend; mavsdk: PX4 through MAVSDK's offboard "
                        "plugin, the optional extra; the target then needs its own link)")
    p.add_argument("--engage", action="store_true", help="request the guided/offboard mode (engage = true)")
    p.add_argument("--arm", action="store_true", help="arm the vehicle if it is disarmed (never otherwise)")
    p.add_argument("--out", metavar="DIR",
                   help="record this run in DIR (default: [log] dir / start time, e.g. "
                        "runs/2026-12-13T05-12-03)")
    p.add_argument("--no-record", action="store_true",
                   help="no telemetry log; the CSV and event log only where --csv / --log ask")
    p.add_argument("--csv", metavar="FILE", help="write the guidance internals here, one row per step "
                                                "(default: guidance.csv in the record folder)")
    p.add_argument("--log", metavar="FILE",
                   help="write the event log here (default: events.log in the record folder)")
    p.add_argument("--latency", metavar="FILE", help="write receipt->sent latencies (JSON) at exit")
    p.add_argument("--wall-seconds", type=float, metavar="S", help="stop after S seconds of wall time")
    p.add_argument("--quiet", action="store_true", help="no status line")
    removed_options(p, {
        "--config": "give the configuration as the first argument: enclose run CONFIG",
        "--log-dir": "the record folder is --out DIR",
        "--duration": "wall-clock time is --wall-seconds S",
    })
    p.set_defaults(func=run)


def run(args) -> int:
    from companion.companion_config import load_companion_config
    from companion.mavlink.link import LinkSet, MavLink
    from companion.mavlink.transport import LinkError
    from companion.mavlink.trust import read_signing_key
    from enclose.commands import UserError, output_file, output_folder

    config = load_companion_config(args.config)
    link_cfg = config.link
    if args.connect:
        link_cfg = dataclasses.replace(link_cfg, connect=args.connect)
    if args.target_connect:
        link_cfg = dataclasses.replace(link_cfg, target_connect=args.target_connect)
    if args.backend:
        link_cfg = dataclasses.replace(link_cfg, backend=args.backend)
    if link_cfg.backend == "mavsdk":
        from companion.mavlink.mavsdk_backend import config_problem

        problem = config_problem(link_cfg, config.vehicle.profile, config.target)
        if problem or not link_cfg.target_connect:
            raise UserError(f"{args.config}: " + (
                problem or "the mavsdk backend takes the target from its own link: give --target-connect URL "
                "or [link] target_connect"))
    engage = dataclasses.replace(config.engage, engage=config.engage.engage or args.engage,
                                 arm=config.engage.arm or args.arm)
    config = dataclasses.replace(config, link=link_cfg, engage=engage)
    if args.wall_seconds is not None and not (args.wall_seconds > 0 and math.isfinite(args.wall_seconds)):
        raise UserError(f"--wall-seconds must be a positive number of seconds, got {args.wall_seconds}")
    # Every output is checked before the links open, so a mistake never ends a run at its exit.
    for option in ("latency", "csv", "log"):
        if getattr(args, option):
            output_file(getattr(args, option), f"--{option}")
    if args.out and not args.no_record:
        output_folder(args.out, "--out", create=False)
    # Keys are read before anything is opened: a missing or open-to-all key file is a one-line error.
    vehicle_key = (read_signing_key(link_cfg.signing_key_file, "[link] signing_key_file")
                   if link_cfg.signing_key_file else None)
    target_key = (read_signing_key(link_cfg.target_signing_key_file, "[link] target_signing_key_file")
                  if link_cfg.target_signing_key_file else None)

    stop = {"flag": False, "signal": None}

    def on_signal(signum, _frame):
        stop["flag"], stop["signal"] = True, signum

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)

    # The links open first: a link that cannot be opened leaves nothing behind (no empty record folder).
    ids = dict(system_id=link_cfg.system_id, component_id=link_cfg.component_id)
    # With a separate target link each link carries one party (the target's system there, and not on the
    # vehicle link when the target is taken from its own link only): a record then says by the system id
    # which link a frame came in on, as replay assumes.
    split = bool(link_cfg.target_connect) and config.target.kind != "adsb"
    target_only = frozenset({config.target.system_id}) if split else None
    vehicle_drop = target_only if split and config.target.link == "target" else frozenset()
    try:
        if link_cfg.backend == "mavsdk":
            from companion.mavlink.mavsdk_backend import MavsdkLink

            vehicle = MavsdkLink(link_cfg.connect, profile=config.make_profile(),
                                 peer_system_id=link_cfg.vehicle_system_id,
                                 peer_component_id=link_cfg.vehicle_component_id, **ids)
        else:
            vehicle = MavLink(link_cfg.connect, name="vehicle", peer_system_id=link_cfg.vehicle_system_id,
                              peer_component_id=link_cfg.vehicle_component_id, signing_key=vehicle_key,
                              signing_link_id=0, drop_systems=vehicle_drop, **ids)
    except LinkError as exc:
        raise UserError(str(exc)) from None
    target = None
    if link_cfg.target_connect:
        try:
            # The target's own link answers (our HEARTBEAT) only the target's pinned address.
            target = MavLink(link_cfg.target_connect, name="target",
                             peer_system_id=config.target.system_id, pin_by_heartbeat=False,
                             signing_key=target_key, signing_link_id=1, only_systems=target_only, **ids)
        except LinkError as exc:
            vehicle.close()
            raise UserError(str(exc)) from None
    links = LinkSet(vehicle, target)
    try:
        return _run(args, config, links, stop)
    finally:
        links.close()


def _run(args, config, links, stop) -> int:
    from companion.loop import Companion, run_loop
    from companion.mavlink.messages import heartbeat_message
    from companion.observers import GuidanceCsv
    from companion.recording import (
        NamedValuePublisher,
        RecordClock,
        Recorder,
        RecordingSource,
        engagement_folder,
    )
    from enclose.commands import UserError, output_folder

    link_cfg, engage = config.link, config.engage
    target = links.target
    clock = RecordClock()
    lc = config.log
    record = lc.record and not args.no_record
    folder = None
    if record:
        folder = Path(args.out) if args.out else engagement_folder(lc.dir, lc.folder, clock())
        output_folder(folder, "--out" if args.out else "[log] dir")
    tlog_path = folder / lc.tlog if folder is not None else None
    csv_path = args.csv or (folder / lc.csv if folder is not None else None)
    events_path = args.log or (folder / lc.events if folder is not None else None)
    try:
        recorder = Recorder(tlog_path, csv_path, events_path, clock)
    except OSError as exc:
        raise UserError(f"cannot write the record: {exc}") from None
    if folder is not None:
        # What replay needs to run the same companion again: the configuration and the command-line choices.
        try:
            config_text = Path(args.config).read_text(encoding="utf-8")
            (folder / "config.toml").write_text(config_text, encoding="utf-8")
            (folder / "run.json").write_text(json.dumps({
                "config": str(args.config), "engage": engage.engage, "arm": engage.arm,
                "connect": link_cfg.connect, "target_connect": link_cfg.target_connect,
                "backend": link_cfg.backend,
                "start_unix_s": clock(), "tlog": lc.tlog}, indent=1) + "\n", encoding="utf-8")
        except OSError as exc:
            recorder.close()
            raise UserError(f"cannot write the record in {folder}: {exc.strerror or exc}") from None

    def log(line: str) -> None:
        print(line, file=sys.stderr, flush=True)
        recorder.event(line)

    def status(line: str) -> None:
        if not args.quiet:
            print(line, flush=True)
        recorder.event(line)

    try:
        for link in links.links:
            link.clock = clock  # receipt times on the record clock: replay sees the same numbers

        def send(message) -> None:
            links.send(message)
            recorder.sent(message)

        def send_all(_message) -> None:
            # Our HEARTBEAT on every link, each packed (and recorded) with that link's sequence number.
            for link in links.links:
                beat = heartbeat_message()
                link.send(beat)
                recorder.sent(beat)

        observers = []
        if lc.named_value_hz > 0:
            observers.append(NamedValuePublisher(send, lc.named_value_hz))
        if recorder.csv_file is not None:
            observers.append(GuidanceCsv(recorder.csv_file))
        companion = Companion(config, send, send_all=send_all, log=log, status=status,
                              record_latency=bool(args.latency), host_clock=clock, observers=observers,
                              link_counts=lambda: _link_counts(links.links))
        for link in links.links:
            link.on_event = companion.report
        if recorder.paths:
            log("enclose run: recording " + ", ".join(str(p) for p in recorder.paths))
        log(f"enclose run: {config.name}, profile {config.vehicle.profile} ({config.vehicle.control_mode}), "
            f"backend {link_cfg.backend}, "
            f"autopilot {link_cfg.connect}" + (f", target {link_cfg.target_connect}" if target else "")
            + (", engage" if engage.engage else ", waiting for the pilot") + (", arm" if engage.arm else "")
            + "".join(f", {link.name} link signed" for link in links.links if link.signed))
        deadline = time.monotonic() + args.wall_seconds if args.wall_seconds else None
        # The loop allocates many short-lived message objects; move what exists now out of the collector's
        # way and collect the young generation less often, so a collection does not land between a
        # position message and its setpoint every few periods.
        gc.collect()
        gc.freeze()
        gc.set_threshold(50_000, 50, 100)
        run_loop(companion, RecordingSource(links, recorder), host_clock=clock,
                 should_stop=lambda: stop["flag"] or (deadline is not None and time.monotonic() >= deadline))
        reason = {signal.SIGINT: "interrupted (SIGINT)", signal.SIGTERM: "terminated (SIGTERM)"}.get(
            stop["signal"], "duration reached")
        log(f"enclose run: {reason}; {companion.setpoints_sent} guidance setpoints sent; "
            f"{companion.summary()}; stopping")
        if args.latency and companion.latencies is not None:
            with open(args.latency, "w", encoding="utf-8") as fh:
                json.dump(companion.latencies, fh)
    finally:
        recorder.close()
    return 0


def _link_counts(links) -> dict[str, int]:
    """The drop counters of every link, summed."""
    total: dict[str, int] = {}
    for link in links:
        for key, n in link.counts.items():
            total[key] = total.get(key, 0) + n
    return total
