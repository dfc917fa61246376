"""The companion's configuration (``configs/companion/*.toml``): frozen dataclasses read by the strict reader.

One dataclass per table (``[link]``, ``[vehicle]``, ``[target]``, ``[engage]``, ``[stale]``, ``[log]``)
and :class:`CompanionConfig` holding them with the shared ``[reference]`` and ``[law]`` tables
(:mod:`companion.config`). Every value is checked for type and range where it is read
(:func:`parse_companion_config`), so a typo or a unit mistake is one clear line, never a vehicle flying it.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path

from companion.config import ConfigError, Table, parse_estimator, parse_law, parse_reference, read_toml
from companion.guidance.law import LawParams
from companion.guidance.reference import Reference
from companion.mavlink import units
from companion.mavlink.geodesy import GeodeticPoint
from companion.mavlink.profiles import CONTROL_MODES, PROFILES, Profile, Px4VelocityYawProfile, get_profile
from companion.mavlink.targets import TARGET_KINDS, TargetSourceConfig
from companion.mavlink.transport import LinkError, parse_connection

__all__ = [
    "LinkConfig", "VehicleConfig", "EngageConfig", "StaleConfig", "LogConfig", "CompanionConfig",
    "load_companion_config", "parse_companion_config", "BACKENDS", "COURSE_REFERENCES",
]

BACKENDS = ("pymavlink", "mavsdk")

# Accepted ranges of the physical quantities of a companion configuration: beyond them a value is a typo
# or a unit mistake (a fixed wing at 200 m/s, 10 g of lateral acceleration, a stream at 100 Hz).
MAX_RATE_HZ = 100.0
MAX_SPEED_M_S = 200.0
MAX_CLIMB_RATE_M_S = 50.0
MAX_LATERAL_ACCEL_M_S2 = 100.0
MAX_TIME_S = 600.0

# How the commanded course of the velocity encodings is referenced (companion.setpoints.CourseCommand).
COURSE_REFERENCES = ("measured", "integrated")

@dataclass(frozen=True)
class LinkConfig:
    """``[link]``: where the autopilot (and optionally the target) is, and our identity."""

    connect: str = "tcp:127.0.0.1:5762"
    target_connect: str = ""
    system_id: int = 1
    component_id: int = 191
    vehicle_system_id: int = 1
    vehicle_component_id: int = 1
    position_rate_hz: float = 20.0
    heartbeat_rate_hz: float = 10.0
    # MAVLink 2 signing secrets (32 bytes; see companion.mavlink.trust), relative to the configuration's
    # folder; empty: that link is not signed.
    signing_key_file: str = ""
    target_signing_key_file: str = ""
    # The autopilot edge: "pymavlink" (companion.mavlink.link) or "mavsdk" (PX4 only, the optional
    # extra; companion.mavlink.mavsdk_backend). The target always comes over a pymavlink link.
    backend: str = "pymavlink"


@dataclass(frozen=True)
class VehicleConfig:
    """``[vehicle]``: profile, control mode, speeds and limits of the encoding."""

    profile: str = "arducopter"
    control_mode: str = "turn_rate"
    speed_m_s: float = 8.0
    min_speed_m_s: float = 1.0
    max_course_lead_deg: float = 45.0
    course_reference: str = "measured"
    course_lead_s: float = 0.5
    altitude_hold: bool = True
    altitude_gain_per_s: float = 0.5
    max_climb_rate_m_s: float = 1.0
    lateral_accel_limit_m_s2: float | None = None
    cruise_thrust: float = 0.6
    pitch_trim_deg: float = 0.0
    guided_p_cdeg_per_rad: float = 5000.0
    roll_limit_deg: float = 65.0
    turn_coordination: float = 1.0
    accel_feedforward: bool = True
    # Speed keeping in the acceleration feed-forward (velocity encodings): along the course
    # speed_gain_per_s x (speed_m_s - measured speed), within what speed_accel_m_s2 leaves beside a_P
    # (|a_P, along| <= speed_accel_m_s2); 0: the vehicle's velocity loop alone keeps the speed.
    speed_accel_m_s2: float = 0.0
    speed_gain_per_s: float = 2.0
    speed_jerk_m_s3: float = 0.0  # > 0: the feed-forward eases off as a vehicle of that jerk limit must
    # A vehicle fix is implausible (rejected, counted) if it is farther from the last accepted one than
    # plausible_speed_m_s x dt + plausible_margin_m, or reports a faster speed; 0: 3 x speed_m_s.
    plausible_speed_m_s: float = 0.0
    plausible_margin_m: float = 10.0

    @property
    def max_plausible_speed_m_s(self) -> float:
        return self.plausible_speed_m_s if self.plausible_speed_m_s > 0 else 3.0 * self.speed_m_s


@dataclass(frozen=True)
class EngageConfig:
    """``[engage]``: who selects the guided mode, and how the companion confirms it."""

    engage: bool = False
    arm: bool = False
    confirm_s: float = 10.0
    retry_s: float = 1.0
    max_attempts: int = 20


@dataclass(frozen=True)
class StaleConfig:
    """``[stale]``: age limit of vehicle and target data (vehicle time) and what to do then."""

    limit_s: float = 1.0
    action: str = "default"


@dataclass(frozen=True)
class LogConfig:
    """``[log]``: the status line period and the engagement record (see ``docs/replay.md``).

    The record goes to ``dir / <start time formatted by folder>`` (UTC, ``time.strftime``): the
    telemetry log ``tlog``, the guidance internals ``csv`` and the event log ``events``.
    ``named_value_hz`` is the rate (vehicle time) of the NAMED_VALUE_FLOAT published for a ground
    station; 0 publishes none.
    """

    status_period_s: float = 1.0
    record: bool = True
    dir: str = "runs"
    folder: str = "%Y-%m-%dT%H-%M-%S"
    tlog: str = "companion.tlog"
    csv: str = "guidance.csv"
    events: str = "events.log"
    named_value_hz: float = 2.0


@dataclass(frozen=True)
class CompanionConfig:
    name: str
    link: LinkConfig
    vehicle: VehicleConfig
    target: TargetSourceConfig
    engage: EngageConfig
    stale: StaleConfig
    reference: Reference
    law: LawParams
    origin: GeodeticPoint | None = None
    status_period_s: float = 1.0
    description: str = ""
    log: LogConfig = LogConfig()

    def make_profile(self) -> Profile:
        v = self.vehicle
        if v.profile == "arduplane":
            return get_profile("arduplane", lateral_accel_limit_m_s2=v.lateral_accel_limit_m_s2,
                               cruise_thrust=v.cruise_thrust, pitch_trim_rad=math.radians(v.pitch_trim_deg),
                               guided_p_rad_per_rad=units.cdeg_to_rad(v.guided_p_cdeg_per_rad),
                               roll_limit_rad=math.radians(v.roll_limit_deg),
                               turn_coordination=v.turn_coordination)
        if v.profile == "px4_fw":
            return get_profile("px4_fw", cruise_thrust=v.cruise_thrust,
                               pitch_trim_rad=math.radians(v.pitch_trim_deg))
        if v.profile == "px4":
            if self.link.backend == "mavsdk":
                return Px4VelocityYawProfile()  # what MAVSDK's offboard plugin can carry
            return get_profile("px4", accel_feedforward=v.accel_feedforward)
        return get_profile(v.profile)

    @property
    def stale_action(self) -> str:
        if self.stale.action == "default":
            return PROFILES[self.vehicle.profile].default_stale_action
        return self.stale.action


def _parse_link(t: Table) -> LinkConfig:
    d = LinkConfig()
    cfg = LinkConfig(
        connect=t.string("connect", d.connect),
        target_connect=t.string("target_connect", d.target_connect),
        system_id=t.integer("system_id", d.system_id, minimum=1),
        component_id=t.integer("component_id", d.component_id, minimum=1),
        vehicle_system_id=t.integer("vehicle_system_id", d.vehicle_system_id, minimum=1),
        vehicle_component_id=t.integer("vehicle_component_id", d.vehicle_component_id, minimum=1),
        position_rate_hz=t.number("position_rate_hz", d.position_rate_hz, positive=True,
                                  maximum=MAX_RATE_HZ, unit="Hz"),
        heartbeat_rate_hz=t.number("heartbeat_rate_hz", d.heartbeat_rate_hz, positive=True,
                                   maximum=MAX_RATE_HZ, unit="Hz"),
        signing_key_file=t.string("signing_key_file", d.signing_key_file),
        target_signing_key_file=t.string("target_signing_key_file", d.target_signing_key_file),
        backend=t.string("backend", d.backend, choices=BACKENDS),
    )
    t.done()
    for key in ("system_id", "component_id", "vehicle_system_id", "vehicle_component_id"):
        if getattr(cfg, key) > 255:
            raise ConfigError(f"{t.where}.{key}: MAVLink ids are 1..255, got {getattr(cfg, key)}")
    for key in ("connect", "target_connect"):
        url = getattr(cfg, key)
        if url:
            try:
                parse_connection(url)
            except LinkError as exc:
                raise ConfigError(f"{t.where}.{key}: {exc}") from None
    return cfg


def _parse_vehicle(t: Table) -> VehicleConfig:
    d = VehicleConfig()
    cfg = VehicleConfig(
        profile=t.string("profile", d.profile, choices=tuple(PROFILES)),
        control_mode=t.string("control_mode", d.control_mode, choices=CONTROL_MODES),
        speed_m_s=t.number("speed_m_s", d.speed_m_s, positive=True, maximum=MAX_SPEED_M_S, unit="m/s"),
        min_speed_m_s=t.number("min_speed_m_s", d.min_speed_m_s, positive=True, maximum=MAX_SPEED_M_S,
                               unit="m/s"),
        max_course_lead_deg=t.number("max_course_lead_deg", d.max_course_lead_deg, positive=True),
        course_reference=t.string("course_reference", d.course_reference, choices=COURSE_REFERENCES),
        course_lead_s=t.number("course_lead_s", d.course_lead_s, minimum=0.0),
        altitude_hold=t.boolean("altitude_hold", d.altitude_hold),
        altitude_gain_per_s=t.number("altitude_gain_per_s", d.altitude_gain_per_s, minimum=0.0,
                                     maximum=10.0, unit="1/s"),
        max_climb_rate_m_s=t.number("max_climb_rate_m_s", d.max_climb_rate_m_s, minimum=0.0,
                                    maximum=MAX_CLIMB_RATE_M_S, unit="m/s"),
        lateral_accel_limit_m_s2=(t.number("lateral_accel_limit_m_s2", positive=True,
                                           maximum=MAX_LATERAL_ACCEL_M_S2, unit="m/s^2")
                                  if "lateral_accel_limit_m_s2" in t else d.lateral_accel_limit_m_s2),
        cruise_thrust=t.number("cruise_thrust", d.cruise_thrust, minimum=0.0),
        pitch_trim_deg=t.number("pitch_trim_deg", d.pitch_trim_deg),
        guided_p_cdeg_per_rad=t.number("guided_p_cdeg_per_rad", d.guided_p_cdeg_per_rad, positive=True),
        roll_limit_deg=t.number("roll_limit_deg", d.roll_limit_deg, positive=True, maximum=89.0, unit="deg"),
        turn_coordination=t.number("turn_coordination", d.turn_coordination, positive=True, maximum=1.0),
        accel_feedforward=t.boolean("accel_feedforward", d.accel_feedforward),
        speed_accel_m_s2=t.number("speed_accel_m_s2", d.speed_accel_m_s2, minimum=0.0,
                                  maximum=MAX_LATERAL_ACCEL_M_S2, unit="m/s^2"),
        speed_gain_per_s=t.number("speed_gain_per_s", d.speed_gain_per_s, positive=True, maximum=20.0,
                                  unit="1/s"),
        speed_jerk_m_s3=t.number("speed_jerk_m_s3", d.speed_jerk_m_s3, minimum=0.0, maximum=1000.0,
                                 unit="m/s^3"),
        plausible_speed_m_s=t.number("plausible_speed_m_s", d.plausible_speed_m_s, minimum=0.0),
        plausible_margin_m=t.number("plausible_margin_m", d.plausible_margin_m, minimum=0.0),
    )
    t.done()
    if cfg.max_course_lead_deg > 90.0:
        raise ConfigError(f"{t.where}.max_course_lead_deg: at most 90, got {cfg.max_course_lead_deg}")
    if cfg.course_lead_s > 2.0:
        raise ConfigError(f"{t.where}.course_lead_s: at most 2 s, got {cfg.course_lead_s}")
    if cfg.roll_limit_deg >= 85.0:
        raise ConfigError(f"{t.where}.roll_limit_deg: must be below 85 deg, got {cfg.roll_limit_deg}")
    if not 0.2 <= cfg.turn_coordination <= 1.5:
        raise ConfigError(f"{t.where}.turn_coordination: must lie in [0.2, 1.5], got {cfg.turn_coordination}")
    if cfg.cruise_thrust > 1.0:
        raise ConfigError(f"{t.where}.cruise_thrust: normalised thrust is 0..1, got {cfg.cruise_thrust}")
    if abs(cfg.pitch_trim_deg) > 30.0:
        raise ConfigError(f"{t.where}.pitch_trim_deg: |pitch| at most 30 deg, got {cfg.pitch_trim_deg}")
    if cfg.plausible_speed_m_s and cfg.plausible_speed_m_s < cfg.speed_m_s:
        raise ConfigError(f"{t.where}.plausible_speed_m_s: below the commanded speed {cfg.speed_m_s} m/s, "
                          f"got {cfg.plausible_speed_m_s}")
    return cfg


def _parse_target(t: Table) -> TargetSourceConfig:
    d = TargetSourceConfig()
    kwargs = dict(
        kind=t.string("kind", d.kind, choices=TARGET_KINDS),
        system_id=t.integer("system_id", d.system_id, minimum=1),
        icao_address=t.integer("icao_address", d.icao_address, minimum=0),
        link=t.string("link", d.link, choices=("any", "vehicle", "target")),
        filter_theta=t.number("filter_theta", d.filter_theta, positive=True),
        reset_gap_s=t.number("reset_gap_s", d.reset_gap_s, positive=True, maximum=MAX_TIME_S, unit="s"),
        latency_s=t.number("latency_s", d.latency_s, minimum=0.0),
        estimator=parse_estimator(t.table("estimator", required=False)),
    )
    t.done()
    try:
        return TargetSourceConfig(**kwargs)
    except ValueError as exc:
        raise ConfigError(f"{t.where}: {exc}") from None


def _parse_engage(t: Table) -> EngageConfig:
    d = EngageConfig()
    cfg = EngageConfig(
        engage=t.boolean("engage", d.engage),
        arm=t.boolean("arm", d.arm),
        confirm_s=t.number("confirm_s", d.confirm_s, minimum=0.0, maximum=MAX_TIME_S, unit="s"),
        retry_s=t.number("retry_s", d.retry_s, positive=True, maximum=MAX_TIME_S, unit="s"),
        max_attempts=t.integer("max_attempts", d.max_attempts, minimum=1, maximum=1000),
    )
    t.done()
    return cfg


def _parse_stale(t: Table) -> StaleConfig:
    d = StaleConfig()
    cfg = StaleConfig(
        limit_s=t.number("limit_s", d.limit_s, positive=True, maximum=MAX_TIME_S, unit="s"),
        action=t.string("action", d.action, choices=("default", "autopilot_timeout", "safe_command")),
    )
    t.done()
    return cfg


def _parse_log(t: Table) -> LogConfig:
    d = LogConfig()
    cfg = LogConfig(
        status_period_s=t.number("status_period_s", d.status_period_s, positive=True, maximum=MAX_TIME_S,
                                 unit="s"),
        record=t.boolean("record", d.record),
        dir=t.string("dir", d.dir),
        folder=t.string("folder", d.folder),
        tlog=t.string("tlog", d.tlog),
        csv=t.string("csv", d.csv),
        events=t.string("events", d.events),
        named_value_hz=t.number("named_value_hz", d.named_value_hz, minimum=0.0),
    )
    t.done()
    for key in ("folder", "tlog", "csv", "events"):
        if not getattr(cfg, key):
            raise ConfigError(f"{t.where}.{key}: must not be empty")
    for key in ("tlog", "csv", "events"):
        if "/" in getattr(cfg, key) or "\\" in getattr(cfg, key) or getattr(cfg, key) in (".", ".."):
            raise ConfigError(f"{t.where}.{key}: a file name inside the engagement folder, not a path")
    # The engagement folder stays inside [log] dir, whatever the start time formats to.
    folder = Path(cfg.folder)
    if folder.is_absolute() or ".." in folder.parts or "\\" in cfg.folder:
        raise ConfigError(f"{t.where}.folder: {cfg.folder!r} leaves the run folder [log] dir; give a name "
                          "(strftime pattern) inside it, without '..' or a leading '/'")
    if cfg.named_value_hz > 10.0:
        raise ConfigError(f"{t.where}.named_value_hz: at most 10 Hz (a ground-station plot), "
                          f"got {cfg.named_value_hz}")
    return cfg


def parse_companion_config(root: Table, name: str) -> CompanionConfig:
    link = _parse_link(root.table("link", required=False))
    vehicle = _parse_vehicle(root.table("vehicle", required=False))
    target = _parse_target(root.table("target", required=False))
    engage = _parse_engage(root.table("engage", required=False))
    stale = _parse_stale(root.table("stale", required=False))
    reference = parse_reference(root.table("reference"))
    law = parse_law(root.table("law", required=False))
    origin = None
    if "origin" in root:
        o = root.table("origin")
        origin = GeodeticPoint(o.number("lat_deg"), o.number("lon_deg"),
                               o.number("alt_m", 0.0, minimum=-1000.0, maximum=20_000.0, unit="m"))
        o.done()
        if not (-90.0 < origin.lat_deg < 90.0 and -180.0 <= origin.lon_deg <= 180.0):
            raise ConfigError(f"{o.where}: origin out of range: {origin}")
    log_cfg = _parse_log(root.table("log", required=False))
    status_period = log_cfg.status_period_s
    description = root.raw("description", "")
    if not isinstance(description, str):
        raise ConfigError(f"{root.where}.description: expected a string")
    root.done()
    if target.kind != "adsb" and target.system_id == link.vehicle_system_id:
        raise ConfigError(
            f"{root.where}: [target] system_id {target.system_id} is the vehicle's own system id; "
            "the target must be another MAVLink system"
        )
    if target.link == "target" and not link.target_connect:
        raise ConfigError(f"{root.where}: [target] link = 'target' needs [link] target_connect")
    if link.backend == "mavsdk":
        from companion.mavlink.mavsdk_backend import config_problem

        problem = config_problem(link, vehicle.profile, target)
        if problem:
            raise ConfigError(f"{root.where}: {problem}")
    if stale.limit_s * link.position_rate_hz < 2.0:
        raise ConfigError(
            f"{root.where}: [stale] limit_s = {stale.limit_s} s is shorter than two position updates at "
            f"{link.position_rate_hz} Hz; raise the limit or the rate"
        )
    return CompanionConfig(name, link, vehicle, target, engage, stale, reference, law, origin,
                           status_period, description, log_cfg)


def load_companion_config(path: str | Path) -> CompanionConfig:
    """Read and validate a companion configuration (``configs/companion/*.toml``).

    Key file paths are taken relative to the configuration's folder (the keys are read when the links
    are opened, :func:`companion.mavlink.trust.read_signing_key`).
    """
    config = parse_companion_config(read_toml(path), Path(path).stem)
    link = config.link
    names = ("signing_key_file", "target_signing_key_file")
    keys = {k: str(Path(path).parent / getattr(link, k)) for k in names
            if getattr(link, k) and not Path(getattr(link, k)).is_absolute()}
    return dataclasses.replace(config, link=dataclasses.replace(link, **keys)) if keys else config
