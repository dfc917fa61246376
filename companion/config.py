"""TOML configuration -> frozen, validated dataclasses.

Every table is read strictly: an unknown key is an error naming the file, the
table and the keys that are allowed, so a typo never silently falls back to a
default. Values are checked for type and range where they are read.

A case file (``configs/cases/*.toml``) has the tables

``[engagement]``  initial geometry and speeds,
``[reference]``   desired range ``r_d(t)``,
``[maneuver]``    target lateral acceleration ``a_T(t)``,
``[law]``         :class:`~companion.guidance.law.LawParams`,
``[sim]``         integration step, control period and duration,
``[sensing]``     optional: noise, telemetry rate, delay, drops and response
                  lag (:class:`~sim.sensing.SensingConfig`); ideal without it.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from companion.guidance.law import LawParams
from companion.guidance.reference import Reference, ReferenceError, SinusoidTerm, SumOfSinusoids
from sim.sensing import SensingConfig

__all__ = [
    "ConfigError",
    "Table",
    "EngagementConfig",
    "SimConfig",
    "CaseConfig",
    "load_case",
    "parse_case",
    "read_toml",
    "parse_law",
    "parse_reference",
    "parse_maneuver",
    "parse_sensing",
]


class ConfigError(ValueError):
    """A configuration file that cannot be used, with the reason and where."""


class Table:
    """A TOML table read key by key; :meth:`done` rejects the keys nobody asked for."""

    def __init__(self, data: Any, where: str) -> None:
        if not isinstance(data, dict):
            raise ConfigError(f"{where}: expected a table, got {type(data).__name__}")
        self._data = dict(data)
        self._seen: set[str] = set()
        self.where = where

    def __contains__(self, key: str) -> bool:
        return key in self._data

    def _get(self, key: str, default: Any, required: bool) -> Any:
        self._seen.add(key)
        if key in self._data:
            return self._data[key]
        if required:
            raise ConfigError(f"{self.where}: missing required key '{key}'")
        return default

    def number(self, key: str, default: float | None = None, *, required: bool = False,
               minimum: float | None = None, positive: bool = False) -> float:
        value = self._get(key, default, required or default is None)
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{self.where}.{key}: expected a number, got {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise ConfigError(f"{self.where}.{key}: must be finite, got {value!r}")
        if positive and not value > 0:
            raise ConfigError(f"{self.where}.{key}: must be > 0, got {value!r}")
        if minimum is not None and value < minimum:
            raise ConfigError(f"{self.where}.{key}: must be >= {minimum}, got {value!r}")
        return value

    def string(self, key: str, default: str | None = None, *, choices: tuple[str, ...] = ()) -> str:
        value = self._get(key, default, default is None)
        if not isinstance(value, str):
            raise ConfigError(f"{self.where}.{key}: expected a string, got {value!r}")
        if choices and value not in choices:
            raise ConfigError(f"{self.where}.{key}: must be one of {', '.join(choices)}; got {value!r}")
        return value

    def boolean(self, key: str, default: bool) -> bool:
        value = self._get(key, default, False)
        if not isinstance(value, bool):
            raise ConfigError(f"{self.where}.{key}: expected true or false, got {value!r}")
        return value

    def integer(self, key: str, default: int | None = None, *, minimum: int | None = None) -> int:
        value = self._get(key, default, default is None)
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{self.where}.{key}: expected an integer, got {value!r}")
        if minimum is not None and value < minimum:
            raise ConfigError(f"{self.where}.{key}: must be >= {minimum}, got {value!r}")
        return value

    def numbers(self, key: str, length: int, default: tuple[float, ...] | None = None) -> tuple[float, ...]:
        value = self._get(key, default, default is None)
        if (
            not isinstance(value, list | tuple) or len(value) != length
            or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)
        ):
            raise ConfigError(f"{self.where}.{key}: expected a list of {length} numbers, got {value!r}")
        out = tuple(float(v) for v in value)
        if not all(math.isfinite(v) for v in out):
            raise ConfigError(f"{self.where}.{key}: values must be finite, got {value!r}")
        return out

    def table(self, key: str, *, required: bool = True) -> "Table":
        value = self._get(key, {}, required)
        return Table(value, f"{self.where}.{key}" if self.where else key)

    def tables(self, key: str) -> list["Table"]:
        value = self._get(key, [], False)
        if not isinstance(value, list):
            raise ConfigError(f"{self.where}.{key}: expected an array of tables, got {value!r}")
        return [Table(v, f"{self.where}.{key}[{i}]") for i, v in enumerate(value)]

    def raw(self, key: str, default: Any = None) -> Any:
        return self._get(key, default, False)

    def done(self) -> None:
        unknown = sorted(set(self._data) - self._seen)
        if unknown:
            allowed = ", ".join(sorted(self._seen)) or "none"
            raise ConfigError(
                f"{self.where}: unknown key(s) {', '.join(repr(k) for k in unknown)} (allowed: {allowed})"
            )


def read_toml(path: str | Path) -> Table:
    path = Path(path)
    try:
        with path.open("rb") as fh:
            data = tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such configuration file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    return Table(data, str(path))


@dataclass(frozen=True)
class EngagementConfig:
    """Initial geometry of the paper's section Simulations.

    The target starts at ``target_position_m``; the pursuer starts
    ``initial_range_m`` from it with the LOS (pursuer -> target) at
    ``initial_los_angle_deg``. Angles counter-clockwise from +x.
    """

    pursuer_speed_m_s: float
    target_speed_m_s: float
    initial_range_m: float
    initial_los_angle_deg: float
    pursuer_heading_deg: float
    target_heading_deg: float
    target_position_m: tuple[float, float] = (0.0, 0.0)


@dataclass(frozen=True)
class SimConfig:
    """Fixed RK4 step, control period (a multiple of the step) and duration, all in seconds."""

    dt_s: float
    control_period_s: float
    duration_s: float

    @property
    def steps_per_control(self) -> int:
        return int(round(self.control_period_s / self.dt_s))


@dataclass(frozen=True)
class CaseConfig:
    name: str
    engagement: EngagementConfig
    reference: Reference
    maneuver: SumOfSinusoids
    law: LawParams
    sim: SimConfig
    sensing: SensingConfig = field(default_factory=SensingConfig)


def _terms(table: Table, sin_key: str, cos_key: str) -> tuple[SinusoidTerm, ...]:
    terms = []
    for term in table.tables("terms"):
        terms.append(
            SinusoidTerm(
                term.number("omega_rad_s"), term.number(sin_key, 0.0), term.number(cos_key, 0.0)
            )
        )
        term.done()
    return tuple(terms)


def parse_reference(table: Table) -> Reference:
    """``[reference]``: ``r_d(t) = constant_m + sum of terms`` (``omega_rad_s``, ``sin_m``, ``cos_m``)."""
    signal = SumOfSinusoids(table.number("constant_m", positive=True), _terms(table, "sin_m", "cos_m"))
    table.done()
    try:
        return Reference(signal)
    except ReferenceError as exc:
        raise ConfigError(f"{table.where}: {exc}") from None


def parse_maneuver(table: Table) -> SumOfSinusoids:
    """``[maneuver]``: ``kind`` = none | constant | paper | sinusoids."""
    from sim.maneuvers import NO_MANEUVER, constant_maneuver, paper_maneuver

    kind = table.string("kind", "none", choices=("none", "constant", "paper", "sinusoids"))
    if kind == "none":
        maneuver = NO_MANEUVER
    elif kind == "constant":
        maneuver = constant_maneuver(table.number("constant_m_s2"))
    elif kind == "paper":
        maneuver = paper_maneuver()
    else:
        maneuver = SumOfSinusoids(
            table.number("constant_m_s2", 0.0), _terms(table, "sin_m_s2", "cos_m_s2")
        )
    table.done()
    return maneuver


def parse_law(table: Table) -> LawParams:
    """``[law]``: the keys of :class:`LawParams`, with ``q = [q1, q2]`` and ``L = [l1, l2]``."""
    defaults = LawParams()
    kwargs: dict[str, Any] = {}
    q = table.numbers("q", 2, (defaults.q1, defaults.q2))
    ell = table.numbers("L", 2, (defaults.l1, defaults.l2))
    kwargs.update(q1=q[0], q2=q[1], l1=ell[0], l2=ell[1])
    for f in fields(LawParams):
        if f.name in ("q1", "q2", "l1", "l2"):
            continue
        default = getattr(defaults, f.name)
        if isinstance(default, str):
            kwargs[f.name] = table.string(f.name, default)
        else:
            kwargs[f.name] = table.number(f.name, default)
    table.done()
    try:
        return LawParams(**kwargs)
    except ValueError as exc:
        raise ConfigError(f"{table.where}: {exc}") from None


def parse_sensing(table: Table) -> SensingConfig:
    """``[sensing]``: the keys of :class:`~sim.sensing.SensingConfig`; every key defaults to ideal."""
    defaults = SensingConfig()
    kwargs: dict[str, Any] = {}
    for f in fields(SensingConfig):
        default = getattr(defaults, f.name)
        if f.name == "seed":
            kwargs[f.name] = table.integer(f.name, default, minimum=0)
        else:
            kwargs[f.name] = table.number(f.name, default, minimum=0.0)
    table.done()
    try:
        return SensingConfig(**kwargs)
    except ValueError as exc:
        raise ConfigError(f"{table.where}: {exc}") from None


def parse_engagement(table: Table) -> EngagementConfig:
    cfg = EngagementConfig(
        pursuer_speed_m_s=table.number("pursuer_speed_m_s", positive=True),
        target_speed_m_s=table.number("target_speed_m_s", minimum=0.0),
        initial_range_m=table.number("initial_range_m", positive=True),
        initial_los_angle_deg=table.number("initial_los_angle_deg"),
        pursuer_heading_deg=table.number("pursuer_heading_deg"),
        target_heading_deg=table.number("target_heading_deg", 0.0),
        target_position_m=table.numbers("target_position_m", 2, (0.0, 0.0)),
    )
    table.done()
    return cfg


def parse_sim(table: Table) -> SimConfig:
    dt = table.number("dt_s", positive=True)
    period = table.number("control_period_s", dt, positive=True)
    duration = table.number("duration_s", positive=True)
    table.done()
    return make_sim_config(dt, period, duration, table.where)


def make_sim_config(dt: float, period: float, duration: float, where: str = "sim") -> SimConfig:
    ratio = period / dt
    if ratio < 1.0 - 1e-9 or abs(ratio - round(ratio)) > 1e-6:
        raise ConfigError(
            f"{where}: control_period_s ({period} s) must be an integer multiple of dt_s ({dt} s)"
        )
    if duration < period:
        raise ConfigError(f"{where}: duration_s ({duration} s) is shorter than one control period")
    return SimConfig(dt, period, duration)


def parse_case(root: Table, name: str) -> CaseConfig:
    engagement = parse_engagement(root.table("engagement"))
    reference = parse_reference(root.table("reference"))
    maneuver = parse_maneuver(root.table("maneuver", required=False))
    law = parse_law(root.table("law", required=False))
    sim = parse_sim(root.table("sim"))
    sensing = parse_sensing(root.table("sensing", required=False))
    root.raw("description", "")
    root.done()
    if engagement.target_speed_m_s == 0.0 and (maneuver.constant != 0.0 or maneuver.terms):
        raise ConfigError(
            f"{root.where}: a still target (target_speed_m_s = 0) cannot maneuver; set [maneuver] kind = 'none'"
        )
    if engagement.target_speed_m_s >= engagement.pursuer_speed_m_s:
        raise ConfigError(
            f"{root.where}: the paper assumes v_P > v_T; got v_P = {engagement.pursuer_speed_m_s} m/s, "
            f"v_T = {engagement.target_speed_m_s} m/s"
        )
    return CaseConfig(name, engagement, reference, maneuver, law, sim, sensing)


def load_case(path: str | Path) -> CaseConfig:
    """Read and validate a case file; raises :class:`ConfigError` with a clear message."""
    return parse_case(read_toml(path), Path(path).stem)
