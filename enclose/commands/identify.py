"""``enclose identify LOG [CONFIG]``: the vehicle's effective lateral response, fitted from a telemetry log.

Fits gain, first-order lag and transport delay of the lateral acceleration the vehicle achieved
(ground speed x measured course rate) against the one the companion commanded (its setpoints, its
GUIDED_CHANGE_HEADING commands, the autopilot's setpoint echoes or its a_P named values, the first the
log holds). Reads the companion's own log (enclose run), the fake autopilot's recording and a
ground-station (MAVProxy-style) log. ``--json`` prints ``gain``, ``lag_s``, ``delay_s``, which
``enclose tune`` takes. See companion/identify.py for the model and the sources.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

from enclose.commands import removed_options


def register(sub) -> None:
    p = sub.add_parser("identify", help="fit the vehicle's lateral gain, lag and delay from a log",
                       description=__doc__.split("\n\n", 1)[1])
    p.add_argument("log", metavar="LOG", help="telemetry log (.tlog)")
    p.add_argument("config", metavar="CONFIG", nargs="?",
                   help="companion configuration: its [link] vehicle_system_id names the vehicle")
    p.add_argument("--vehicle-sysid", type=int, metavar="N", help="the vehicle's system id (default 1)")
    p.add_argument("--order", type=int, choices=(1, 2), default=1,
                   help="1: one lag (default); 2: two lags in cascade")
    p.add_argument("--skip", type=float, default=20.0, metavar="S",
                   help="seconds at the start of the commanded span simulated but not scored: the "
                        "engagement's entry (default 20)")
    p.add_argument("--max-delay", type=float, default=1.5, metavar="S", help="largest delay searched")
    p.add_argument("--truth", action="store_true",
                   help="achieved response from HIL_STATE_QUATERNION (PX4 SIH ground truth) when present")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    removed_options(p, {"--config": "give the configuration after the log: enclose identify LOG CONFIG"})
    p.set_defaults(func=run)


def _vehicle_sysid(args) -> int:
    from enclose.commands import UserError

    if args.vehicle_sysid is not None:
        if not 1 <= args.vehicle_sysid <= 255:
            raise UserError(f"--vehicle-sysid: MAVLink system ids are 1..255, got {args.vehicle_sysid}")
        return args.vehicle_sysid
    if args.config:
        from companion.companion_config import load_companion_config

        if not Path(args.config).is_file():
            raise UserError(f"{args.config}: no such file")
        return load_companion_config(args.config).link.vehicle_system_id
    return 1


def format_fit(fit: dict, log: str) -> str:
    lines = [f"lateral response of {log}",
             f"  commanded: {fit['command_source']}; achieved: {fit['response_source']} "
             "(ground speed x course rate)",
             "  model: a = K x(t - d), lag x' + x = u" + (" (two lags)" if fit["order"] == 2 else "")]
    rows = [("gain K", f"{fit['gain']:.3f}", ""), ("lag", f"{fit['lag_s']:.3f}", "s"),
            ("delay d", f"{fit['delay_s']:.3f}", "s")]
    if fit["order"] == 2:
        rows.append(("second lag", f"{fit['lag2_s']:.3f}", "s"))
    rows += [("fit RMS error", f"{fit['fit_rms_m_s2']:.3f}", "m/s^2"),
             ("response RMS", f"{fit['response_rms_m_s2']:.3f}", "m/s^2"),
             ("samples", str(fit["samples"]), f"over {fit['span_s']:.1f} s"),
             ("median ground speed", f"{fit['speed_m_s']:.2f}", "m/s")]
    lines += [f"  {name:<22} {value:>10} {unit}".rstrip() for name, value, unit in rows]
    return "\n".join(lines)


def run(args) -> int:
    import numpy as np

    from companion.identify import IdentifyError, fit_response, lateral_series
    from companion.tlog import LogFormatError, scan_tlog
    from enclose.commands import UserError

    for name, value in (("--skip", args.skip), ("--max-delay", args.max_delay)):
        if not (math.isfinite(value) and value >= 0.0):
            raise UserError(f"{name}: must be >= 0, got {value}")
    sysid = _vehicle_sysid(args)
    try:
        index = scan_tlog(args.log)
        series = lateral_series(index, vehicle_sysid=sysid, truth=args.truth)
        fit = fit_response(series.t_s, series.command_m_s2, series.response_m_s2, order=args.order,
                           max_delay_s=args.max_delay, skip_s=args.skip,
                           speed_m_s=float(np.median(series.speed_m_s)),
                           command_source=series.command_source, response_source=series.response_source)
    except (LogFormatError, IdentifyError) as exc:
        raise UserError(str(exc)) from None
    out = fit.as_dict()
    if args.json:
        print(json.dumps(out))
    else:
        print(format_fit(out, args.log))
    sys.stdout.flush()
    return 0
