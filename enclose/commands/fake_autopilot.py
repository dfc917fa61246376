"""``enclose fake-autopilot``: a fake ArduCopter / ArduPlane / PX4 speaking MAVLink 2, for tests and demos."""

from __future__ import annotations

import json
import sys

from enclose.commands import removed_options

REPORT_NAME = "report.json"


def register(sub) -> None:
    p = sub.add_parser(
        "fake-autopilot",
        help="run a fake autopilot (ArduCopter, ArduPlane or PX4) over MAVLink",
        description="Simulate a vehicle and the scenario's target behind a MAVLink 2 endpoint that "
        "behaves like the chosen firmware. Simulated time runs at --speedup x wall time "
        "and starts when the first client connects.",
    )
    p.add_argument("--profile", required=True, choices=("arducopter", "arduplane", "px4"),
                   help="firmware to behave like; px4 with a plane scenario is a PX4 fixed wing")
    p.add_argument(
        "--listen",
        action="append",
        required=True,
        metavar="URL",
        help="tcpin:127.0.0.1:PORT or udpin:127.0.0.1:PORT; repeat for more links",
    )
    p.add_argument("scenario", metavar="SCENARIO", help="scenario file (configs/scenarios/*.toml)")
    p.add_argument(
        "--speedup", type=float, default=1.0, metavar="N", help="simulated seconds per wall second"
    )
    p.add_argument(
        "--sim-seconds", type=float, metavar="S", help="simulated seconds to run (default: the scenario's)"
    )
    p.add_argument(
        "--out",
        metavar="DIR",
        help=f"write in DIR the ground-truth metrics as JSON when the run ends ({REPORT_NAME}) and the "
        "recording: fake-PROFILE.tlog (every MAVLink frame sent and received on every link) and "
        "truth.csv (the true states of both vehicles at the ground-truth rate)",
    )
    p.add_argument("--no-record", action="store_true",
                   help=f"with --out: only {REPORT_NAME}, no fake-PROFILE.tlog or truth.csv")
    p.add_argument(
        "--target",
        choices=("internal", "external", "none"),
        default="internal",
        help="publish the scenario's target as system 2 (internal), or take it from 'enclose target' "
        "(external: the ground truth is the target it publishes), or none",
    )
    p.add_argument(
        "--target-as",
        choices=("global_position_int", "follow_target", "adsb"),
        default="global_position_int",
        help="message form of the internal target besides GLOBAL_POSITION_INT",
    )
    p.add_argument(
        "--no-wait",
        action="store_true",
        help="start the simulated clock at once instead of at the first client connection",
    )
    p.add_argument(
        "--signing-key",
        metavar="FILE",
        help="MAVLink 2 signing key file (32 bytes, owner-readable only): sign every frame sent and drop "
        "every frame received unsigned or signed with another key, on every link",
    )
    p.add_argument(
        "--lockstep",
        action="store_true",
        help="for tests on a busy machine: after each vehicle position, hold simulated time until the "
        "companion's setpoint arrives (or --lockstep-timeout passes); see docs/fake-autopilot.md",
    )
    p.add_argument(
        "--lockstep-timeout",
        type=float,
        default=None,
        metavar="S",
        help="with --lockstep: wall seconds one position is waited for (default 0.5)",
    )
    p.add_argument(
        "--lockstep-capped",
        action="store_true",
        help="with --lockstep: --speedup caps simulated time while the companion answers too (by default "
        "it runs as fast as the answers come); for a companion on MAVSDK, or wall-clock traffic beside it",
    )
    p.add_argument("-v", "--verbose", action="store_true", help="log events and a status line to stderr")
    p.add_argument(
        "--status-every",
        type=float,
        default=5.0,
        metavar="S",
        help="with -v: one status line per S simulated seconds (default 5)",
    )
    removed_options(p, {
        "--scenario": "give the scenario as the first argument: enclose fake-autopilot SCENARIO",
        "--duration": "simulated time is --sim-seconds S",
        "--report": f"the report is {REPORT_NAME} in --out DIR",
        "--log-dir": "the recording goes to --out DIR",
    })
    p.set_defaults(func=run)


def run(args) -> int:
    from enclose.commands import UserError, output_folder
    from sim.fake.server import FakeAutopilot, install_signal_handlers, write_report
    from sim.pacing import DEFAULT_TIMEOUT_S
    from sim.scenario import load_scenario

    if not args.status_every > 0:
        raise UserError(f"--status-every must be positive, got {args.status_every}")
    if args.lockstep_timeout is not None and not args.lockstep:
        raise UserError("--lockstep-timeout needs --lockstep")
    if args.lockstep_capped and not args.lockstep:
        raise UserError("--lockstep-capped needs --lockstep")
    if args.no_record and not args.out:
        raise UserError("--no-record needs --out")
    out = output_folder(args.out, "--out") if args.out else None
    scenario = load_scenario(args.scenario)
    key = None
    if args.signing_key:
        from companion.mavlink.trust import read_signing_key

        key = read_signing_key(args.signing_key, "--signing-key")
    with FakeAutopilot(
        args.profile,
        scenario,
        args.listen,
        speedup=args.speedup,
        duration_s=args.sim_seconds,
        target=args.target,
        target_as=args.target_as,
        verbose=args.verbose,
        status_every_s=args.status_every,
        wait_for_client=not args.no_wait,
        log_dir=out if out is not None and not args.no_record else None,
        signing_key=key,
        lockstep_timeout_s=(args.lockstep_timeout or DEFAULT_TIMEOUT_S) if args.lockstep else None,
        lockstep_capped=args.lockstep_capped,
    ) as ap:
        install_signal_handlers(ap)
        print(
            f"enclose fake-autopilot: {args.profile} on {', '.join(args.listen)}, scenario {scenario.name}, "
            f"{ap.duration_s:g} s at x{args.speedup:g}" + (
                (" (lockstep, capped)" if args.lockstep_capped else " (lockstep)") if args.lockstep else ""),
            file=sys.stderr,
            flush=True,
        )
        metrics = ap.run()
    if out is not None:
        write_report(out / REPORT_NAME, metrics)
    if metrics is None:
        print(
            "enclose fake-autopilot: run ended before two ground-truth samples; no metrics", file=sys.stderr
        )
    elif args.verbose:
        print(json.dumps(metrics), file=sys.stderr)
    return 0
