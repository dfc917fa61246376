"""Case files (``configs/cases/*.toml``) -> frozen, validated dataclasses for the simulator.

A case file has the tables

``[engagement]``  initial geometry and speeds,
``[reference]``   desired range ``r_d(t)`` (:func:`companion.config.parse_reference`),
``[maneuver]``    target lateral acceleration ``a_T(t)`` (:func:`sim.maneuvers.parse_maneuver`),
``[law]``         :class:`~companion.guidance.law.LawParams` (:func:`companion.config.parse_law`),
``[sim]``         integration step, control period and duration,
``[sensing]``     optional: noise, telemetry rate, delay, drops and response
                  lag (:class:`~sim.sensing.SensingConfig`); ideal without it.

Tables are read strictly (:class:`companion.config.Table`): unknown keys are errors.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from companion.config import ConfigError, Table, parse_law, parse_reference, read_toml
from companion.guidance.law import LawParams
from companion.guidance.reference import Reference, SumOfSinusoids
from sim.maneuvers import parse_maneuver
from sim.sensing import SensingConfig

__all__ = [
    "EngagementConfig", "SimConfig", "CaseConfig", "load_case", "parse_case", "make_sim_config",
    "parse_sensing",
]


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
            f"{root.where}: a still target (target_speed_m_s = 0) cannot maneuver; "
            "set [maneuver] kind = 'none'"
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
