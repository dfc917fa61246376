"""``enclose target``: publish a scenario's simulated target over MAVLink (:mod:`sim.target_emitter`)."""

from __future__ import annotations

from enclose.commands import removed_options


def register(sub) -> None:
    p = sub.add_parser(
        "target",
        help="publish a scenario's simulated target over MAVLink",
        description="Publish the scenario's target as another MAVLink system, following the "
        "autopilot's simulated clock (time_boot_ms of system 1) when one is heard.",
    )
    p.add_argument("scenario", metavar="SCENARIO", help="scenario file (configs/scenarios/*.toml)")
    p.add_argument(
        "--connect", required=True, metavar="URL", help="tcp:HOST:PORT, udpout:HOST:PORT or udpin:HOST:PORT"
    )
    p.add_argument(
        "--origin",
        required=True,
        metavar="LAT,LON,ALT",
        help="origin of the scenario's local frame (the autopilot's home); "
        "write --origin=LAT,LON,ALT when LAT is negative",
    )
    # dests "sysid", "form": the names sim.target_emitter.main_from_args reads.
    p.add_argument("--target-sysid", dest="sysid", type=int, default=2, metavar="N",
                   help="system id of the target (default 2)")
    p.add_argument(
        "--target-as",
        dest="form",
        choices=("global_position_int", "follow_target", "adsb"),
        default="global_position_int",
        help="message form besides GLOBAL_POSITION_INT (default: GLOBAL_POSITION_INT only)",
    )
    p.add_argument(
        "--rate",
        type=float,
        metavar="HZ",
        help="publish rate in Hz of simulated time (default: the scenario's target rate)",
    )
    p.add_argument(
        "--speedup",
        type=float,
        default=1.0,
        metavar="N",
        help="clock speed when no autopilot is heard (default 1)",
    )
    # dest "duration": the name sim.target_emitter.main_from_args reads (simulated seconds there too).
    p.add_argument("--sim-seconds", dest="duration", type=float, metavar="S",
                   help="stop after S simulated seconds")
    p.add_argument(
        "--clock-offset",
        type=float,
        default=0.0,
        metavar="S",
        help="publish the target S simulated seconds ahead of the autopilot's clock (negative: behind), "
        "as a target with a wrong clock or a late link would (default 0)",
    )
    p.add_argument("--signing-key", metavar="FILE",
                   help="MAVLink 2 signing key file (32 bytes, owner-readable only): sign what is sent, "
                   "drop what arrives unsigned or signed with another key")
    p.add_argument("-v", "--verbose", action="store_true")
    removed_options(p, {
        "--scenario": "give the scenario as the first argument: enclose target SCENARIO",
        "--duration": "simulated time is --sim-seconds S",
        "--sysid": "the target's system id is --target-sysid N",
        "--as": "the message form is --target-as FORM",
    })
    p.set_defaults(func=run)


def run(args) -> int:
    from sim.target_emitter import main_from_args

    return main_from_args(args)
