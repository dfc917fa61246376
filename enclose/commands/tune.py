"""``enclose tune``: the [law] table for a vehicle and its link, with the loop it predicts.

The vehicle and sensing are given as options named after
:class:`~companion.guidance.tuning.VehicleSensing` (``--speed-m-s 8 --a-max-m-s2 4 --r-d-m 35
--lag-s 0.15 ...``), as a ``[tune]`` table of a TOML file (``CONFIG``: the same keys, and the
keys of :class:`~companion.guidance.tuning.DesignGoals`), and the response identified from a log
(``--identified FILE.json``: ``lag_s``, ``delay_s``, ``gain`` as ``enclose identify LOG --json``
prints them). Options override the identified file, which overrides the TOML table.

It prints a [law] table ready to paste into a companion config, preceded by comments: the command
line that produced it, the predicted closed-loop poles of the linearised range-error loop with the
lag and delay, its phase and delay margins, the super-twisting condition used and what it certifies,
and the baselines' gains from the same procedure.
"""

from __future__ import annotations

import dataclasses
import json
import shlex
from pathlib import Path
from typing import Any

from companion.config import ConfigError, read_toml
from companion.guidance.law import CURVATURE_MODES, LawParams
from companion.guidance.tuning import Design, DesignError, DesignGoals, VehicleSensing, design
from enclose.commands import removed_options

__all__ = ["register", "run", "format_design", "command_line"]

_REQUIRED = ("speed_m_s", "a_max_m_s2", "r_d_m")


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def register(sub) -> None:
    p = sub.add_parser("tune", help="design the [law] gains for a vehicle, its lag, delay and noise",
                       description=__doc__.split("\n\n", 1)[1])
    p.add_argument("config", metavar="CONFIG", nargs="?",
                   help="TOML file with a [tune] table of the keys below")
    p.add_argument("--identified", metavar="FILE", help="JSON with lag_s, delay_s, gain (enclose identify)")
    vehicle = p.add_argument_group("vehicle and sensing")
    for f in dataclasses.fields(VehicleSensing):
        vehicle.add_argument(_flag(f.name), dest=f.name, type=float, metavar="X",
                             help="required" if f.name in _REQUIRED else f"default {f.default}")
    goals = p.add_argument_group("design goals")
    for f in dataclasses.fields(DesignGoals):
        if isinstance(f.default, str):
            goals.add_argument(_flag(f.name), dest=f.name, choices=CURVATURE_MODES,
                               help=f"default {f.default}")
        else:
            goals.add_argument(_flag(f.name), dest=f.name, type=float, metavar="X",
                               help=f"default {f.default}")
    p.add_argument("--entry", action="append", default=[], metavar="KEY=VALUE",
                   help="an entry-phase key of [law] (entry_turn=approach, entry_accel_fraction=1, ...): "
                        "the entry is chosen, not designed, so it is set as given (repeatable)")
    removed_options(p, {"--config": "give the [tune] file as the first argument: enclose tune CONFIG"})
    p.set_defaults(func=run)


def entry_options(items: list[str]) -> dict[str, Any]:
    """``--entry KEY=VALUE`` options as LawParams fields (numbers where they parse, else text)."""
    from enclose.commands import UserError

    names = {f.name for f in dataclasses.fields(LawParams) if f.name.startswith("entry_")}
    out: dict[str, Any] = {}
    for item in items:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or key not in names:
            raise UserError(f"--entry {item}: expected KEY=VALUE with KEY one of {', '.join(sorted(names))}")
        try:
            out[key] = float(text)
        except ValueError:
            out[key] = text.strip()
    return out


def _from_toml(path: str) -> dict[str, Any]:
    root = read_toml(path)
    table = root.table("tune")
    names = {f.name for f in dataclasses.fields(VehicleSensing) + dataclasses.fields(DesignGoals)}
    out: dict[str, Any] = {}
    for name in sorted(names):
        if name in table:
            out[name] = table.string(name) if name == "curvature" else table.number(name)
    table.done()
    return out


def _from_identified(path: str) -> dict[str, Any]:
    from enclose.commands import UserError

    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError) as exc:
        raise UserError(f"--identified {path}: cannot read it as JSON ({exc})") from None
    out: dict[str, Any] = {}
    for key in ("lag_s", "delay_s", "gain"):
        if key in data:
            value = data[key]
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise UserError(f"--identified {path}: {key} must be a number, got {value!r}")
            out[key] = float(value)
    if not out:
        raise UserError(f"--identified {path}: none of lag_s, delay_s, gain in it")
    return out


def inputs(args) -> tuple[VehicleSensing, DesignGoals]:
    """The description and goals from the TOML table, the identified file and the options, in that order."""
    from enclose.commands import UserError

    values: dict[str, Any] = {}
    if args.config:
        values.update(_from_toml(args.config))
    if args.identified:
        values.update(_from_identified(args.identified))
    for f in dataclasses.fields(VehicleSensing) + dataclasses.fields(DesignGoals):
        given = getattr(args, f.name, None)
        if given is not None:
            values[f.name] = given
    missing = [_flag(n) for n in _REQUIRED if n not in values]
    if missing:
        raise UserError(f"need {', '.join(missing)} (or the same keys in the [tune] table of CONFIG)")
    vehicle_keys = {f.name for f in dataclasses.fields(VehicleSensing)}
    try:
        vehicle = VehicleSensing(**{k: v for k, v in values.items() if k in vehicle_keys})
        goals = DesignGoals(**{k: v for k, v in values.items() if k not in vehicle_keys})
    except DesignError as exc:
        raise UserError(str(exc)) from None
    return vehicle, goals


def command_line(argv: list[str]) -> str:
    return "enclose tune " + " ".join(shlex.quote(a) for a in argv)


def _num(x: float) -> str:
    return repr(float(x)) if x != int(x) or abs(x) >= 1e16 else f"{float(x):.1f}"


def _pole(p: complex) -> str:
    if abs(p.imag) < 1e-9 * max(1.0, abs(p)):
        return f"{p.real:.3g}"
    return f"{p.real:.3g} +- {abs(p.imag):.3g}j"


def format_design(d: Design, vehicle: VehicleSensing, goals: DesignGoals, cmd: str) -> str:
    r = d.report
    law = d.law
    poles = ", ".join(_pole(p) for p in r.poles if p.imag >= -1e-12)
    lines = [
        "[law]",
        f"# Produced by: {cmd}",
        f"# Vehicle {vehicle.speed_m_s:g} m/s, a_max {vehicle.a_max_m_s2:g} m/s^2, r_d {vehicle.r_d_m:g} m; "
        f"response gain {vehicle.gain:g}, lag {vehicle.lag_s:g} s, delay {vehicle.delay_s:g} s; telemetry "
        f"{vehicle.telemetry_rate_hz:g} Hz, control {vehicle.control_rate_hz:g} Hz.",
        f"# Range loop (companion/guidance/tuning.py): bandwidth {r.bandwidth_rad_s:.3g} rad/s, damping "
        f"{r.damping:.3g}, limited by {r.limited_by}; loop delay T = {r.effective_delay_s:.3g} s.",
        f"# Predicted closed-loop poles with the lag and delay (exact delay): {poles} rad/s.",
        f"# Phase margin {r.phase_margin_deg:.1f} deg (>= {goals.phase_margin_deg:g}) at "
        f"{r.crossover_rad_s:.3g} rad/s; delay margin {r.delay_margin_s:.3g} s "
        f"(>= {goals.delay_margin_factor:g} x "
        f"{vehicle.margin_delay_s:.3g} s).",
        f"# Super-twisting (Levant 1998: alpha2 > C, alpha1^2 >= 4 C (alpha2 + C) / (alpha2 - C)): "
        f"|H2'| <= {r.disturbance_rate_bound_m_s3:.3g} m/s^3 needed,",
        f"# {r.certified_rate_bound_m_s3:.3g} m/s^3 certified; chatter alpha1 sqrt(eps) = "
        f"{r.sta_chatter_m_s2:.3g} m/s^2, lag limit cycle {r.limit_cycle_m_s2:.3g} m/s^2; command noise "
        f"{r.command_noise_m_s2:.3g} m/s^2.",
        f"# Same procedure for the baselines: fblin-pd omega_n_rad_s = {d.fblin.omega_n_rad_s:g}, zeta = "
        f"{d.fblin.zeta:g}; lyapunov-vf heading_gain_rad_s = {d.vector_field.heading_gain_rad_s:g} "
        f"({r.heading_phase_margin_deg:.0f} deg).",
    ]
    for f in dataclasses.fields(LawParams):
        name = f.name
        if name in ("q2", "l2"):
            continue
        if name == "q1":
            lines.append(f"q = [{_num(law.q1)}, {_num(law.q2)}]")
        elif name == "l1":
            lines.append(f"L = [{_num(law.l1)}, {_num(law.l2)}]")
        else:
            value = getattr(law, name)
            lines.append(f'{name} = "{value}"' if isinstance(value, str) else f"{name} = {_num(value)}")
    return "\n".join(lines)


def run(args) -> int:
    import sys

    from enclose.commands import UserError

    vehicle, goals = inputs(args)
    entry = entry_options(getattr(args, "entry", None) or [])
    try:
        d = design(vehicle, goals)
        if entry:
            d = dataclasses.replace(d, law=dataclasses.replace(d.law, **entry))
    except (DesignError, ValueError) as exc:
        raise UserError(str(exc)) from None
    raw = list(getattr(args, "raw_argv", None) or sys.argv[1:])
    argv = raw[raw.index("tune") + 1:] if "tune" in raw else raw
    print(format_design(d, vehicle, goals, command_line(argv)))
    return 0


def parse_printed(text: str) -> LawParams:
    """The [law] table of :func:`format_design`'s output, parsed as a config would be."""
    import tomllib

    from companion.config import Table, parse_law

    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"not a [law] table: {exc}") from None
    return parse_law(Table(data.get("law", {}), "law"))
