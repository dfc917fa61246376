"""Scenario files for the fake autopilot and the target emitter (``configs/scenarios/*.toml``).

A scenario says where the vehicle starts and how it responds, what the target
does, which desired range ``r_d(t)`` the ground truth is scored against, how
long the run lasts and which faults are injected. Tables (all read strictly:
an unknown key is an error):

``[origin]``     ``lat_deg``, ``lon_deg``, ``alt_m``: home, the origin of the local frame.
``[vehicle]``    ``frame`` ("copter" or "plane"), initial ``east_m``, ``north_m``,
                 ``altitude_m`` (above the origin), ``heading_deg`` (NED, clockwise from
                 north), ``speed_m_s``, and the response parameters of
                 :class:`~sim.vehicles.CopterParams` or :class:`~sim.vehicles.PlaneParams`.
``[target]``     ``east_m``, ``north_m``, ``altitude_m``, ``speed_m_s``, ``heading_deg``
                 (NED), ``rate_hz``, ``icao``, and ``[target.maneuver]`` as
                 :func:`sim.maneuvers.parse_maneuver` reads it (``a_T`` positive turns
                 counter-clockwise, i.e. to the left).
``[reference]``  the desired range, :func:`companion.config.parse_reference`.
``[run]``        ``duration_s``, ``step_s``, ``truth_rate_hz``, ``ekf_ready_s`` and the
                 default telemetry rates.
``[faults]``     optional ``target_dropout_s = [start, end]``,
                 ``pilot_mode_s = [[t, "MODE"], ...]``, and the imperfections of the
                 published target (internal target of the fake autopilot):
                 ``target_delay_s`` (each message carries the state of that long ago),
                 ``target_noise_m`` with ``target_noise_seed`` (Gaussian noise on each
                 published east and north position) and ``target_outliers_s = [t, ...]``
                 with ``target_outlier_m`` (the first message at or after each time is
                 displaced that far east).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from companion.config import ConfigError, Table, parse_reference, read_toml
from companion.guidance.reference import Reference, SumOfSinusoids
from companion.mavlink import units
from companion.mavlink.geodesy import GeodeticPoint
from sim.maneuvers import parse_maneuver

__all__ = [
    "VehicleInit",
    "TargetConfig",
    "RunConfig",
    "Faults",
    "Scenario",
    "load_scenario",
    "parse_scenario",
    "TargetTrajectory",
    "TargetSample",
]


@dataclass(frozen=True)
class VehicleInit:
    """Initial state of the pursuer in the local frame; heading NED (clockwise from north), degrees."""

    frame: str
    east_m: float
    north_m: float
    altitude_m: float
    heading_deg: float
    speed_m_s: float


@dataclass(frozen=True)
class TargetConfig:
    """The simulated target: a constant-speed unicycle turning with ``a_T(t)`` (positive = left)."""

    east_m: float
    north_m: float
    altitude_m: float
    speed_m_s: float
    heading_deg: float
    rate_hz: float
    icao: int
    maneuver: SumOfSinusoids


@dataclass(frozen=True)
class RunConfig:
    """Run length and simulator settings, all in simulated seconds / hertz of simulated time.

    ``ekf_ready_s`` scales down the time real ArduPilot needs to initialise its EKF
    (about 42 s in ArduCopter SITL): until then a GUIDED request is accepted and then
    dropped to STABILIZE when initialisation ends (the start-up trap).
    """

    duration_s: float
    step_s: float
    truth_rate_hz: float
    ekf_ready_s: float
    position_rate_hz: float
    attitude_rate_hz: float
    status_rate_hz: float

    def __post_init__(self) -> None:
        for name in ("duration_s", "step_s", "truth_rate_hz"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"{name}: must be > 0, got {value!r}")
        for name in ("ekf_ready_s", "position_rate_hz", "attitude_rate_hz", "status_rate_hz"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ConfigError(f"{name}: must be >= 0, got {value!r}")
        if self.step_s > 0.05:
            raise ConfigError(f"step_s: at most 0.05 s so the vehicle lags are resolved, got {self.step_s}")
        if self.truth_rate_hz * self.step_s > 1.0 + 1e-9:
            raise ConfigError(f"truth_rate_hz: cannot sample faster than the step ({1 / self.step_s:g} Hz)")


@dataclass(frozen=True)
class Faults:
    """Injected faults: a window without target messages, pilot mode switches at given times, and a
    late, noisy published target with outliers (see the module docstring)."""

    target_dropout_s: tuple[float, float] | None = None
    pilot_mode_s: tuple[tuple[float, str], ...] = ()
    target_delay_s: float = 0.0
    target_noise_m: float = 0.0
    target_noise_seed: int = 0
    target_outliers_s: tuple[float, ...] = ()
    target_outlier_m: float = 10_000.0


@dataclass(frozen=True)
class Scenario:
    name: str
    origin: GeodeticPoint
    vehicle: VehicleInit
    vehicle_params: object  # CopterParams or PlaneParams (sim.vehicles)
    target: TargetConfig
    reference: Reference
    run: RunConfig
    faults: Faults
    description: str = ""


def _parse_vehicle(table: Table):
    from sim.vehicles import parse_copter_params, parse_plane_params

    frame = table.string("frame", choices=("copter", "plane"))
    init = VehicleInit(
        frame=frame,
        east_m=table.number("east_m", 0.0),
        north_m=table.number("north_m", 0.0),
        altitude_m=table.number("altitude_m", minimum=1.0, default=50.0),
        heading_deg=table.number("heading_deg", 0.0),
        speed_m_s=table.number("speed_m_s", 0.0, minimum=0.0),
    )
    params = parse_copter_params(table) if frame == "copter" else parse_plane_params(table)
    table.done()
    if frame == "plane" and not params.min_airspeed_m_s <= init.speed_m_s <= params.max_airspeed_m_s:
        raise ConfigError(
            f"{table.where}: a plane flies at constant airspeed; speed_m_s ({init.speed_m_s}) must lie in "
            f"[min_airspeed_m_s, max_airspeed_m_s] = [{params.min_airspeed_m_s}, {params.max_airspeed_m_s}]"
        )
    return init, params


def _parse_target(table: Table) -> TargetConfig:
    icao = table.integer("icao", 0xE2E001, minimum=0)
    if icao > 0xFFFFFF:
        raise ConfigError(f"{table.where}.icao: an ICAO address has 24 bits, got {icao:#x}")
    cfg = TargetConfig(
        east_m=table.number("east_m", 0.0),
        north_m=table.number("north_m", 0.0),
        altitude_m=table.number("altitude_m", 0.0),
        speed_m_s=table.number("speed_m_s", minimum=0.0),
        heading_deg=table.number("heading_deg", 0.0),
        rate_hz=table.number("rate_hz", 10.0, positive=True),
        icao=icao,
        maneuver=parse_maneuver(table.table("maneuver", required=False)),
    )
    table.done()
    if cfg.speed_m_s == 0.0 and (cfg.maneuver.constant != 0.0 or cfg.maneuver.terms):
        raise ConfigError(f"{table.where}: a still target (speed_m_s = 0) cannot maneuver; use kind = 'none'")
    if cfg.rate_hz > 100.0:
        raise ConfigError(f"{table.where}.rate_hz: at most 100 Hz of simulated time, got {cfg.rate_hz}")
    return cfg


def _parse_run(table: Table) -> RunConfig:
    values = _read_run(table)
    try:
        cfg = RunConfig(**values)
    except ConfigError as exc:
        raise ConfigError(f"{table.where}.{exc}") from None
    table.done()
    return cfg


def _read_run(table: Table) -> dict:
    return dict(
        duration_s=table.number("duration_s", positive=True),
        step_s=table.number("step_s", 0.01, positive=True),
        truth_rate_hz=table.number("truth_rate_hz", 50.0, positive=True),
        ekf_ready_s=table.number("ekf_ready_s", 4.0, minimum=0.0),
        position_rate_hz=table.number("position_rate_hz", 4.0, minimum=0.0),
        attitude_rate_hz=table.number("attitude_rate_hz", 4.0, minimum=0.0),
        status_rate_hz=table.number("status_rate_hz", 1.0, minimum=0.0),
    )


def _parse_faults(table: Table) -> Faults:
    dropout = None
    if "target_dropout_s" in table:
        start, end = table.numbers("target_dropout_s", 2)
        if not 0.0 <= start < end:
            raise ConfigError(f"{table.where}.target_dropout_s: need 0 <= start < end, got [{start}, {end}]")
        dropout = (start, end)
    switches = []
    raw = table.raw("pilot_mode_s", [])
    if not isinstance(raw, list):
        raise ConfigError(f'{table.where}.pilot_mode_s: expected a list of [time, "MODE"] pairs')
    for i, item in enumerate(raw):
        if (
            not isinstance(item, list)
            or len(item) != 2
            or isinstance(item[0], bool)
            or not isinstance(item[0], int | float)
            or not isinstance(item[1], str)
            or item[0] < 0
        ):
            raise ConfigError(
                f'{table.where}.pilot_mode_s[{i}]: expected [time_s >= 0, "MODE"], got {item!r}'
            )
        switches.append((float(item[0]), item[1].upper()))
    delay = table.number("target_delay_s", 0.0, minimum=0.0)
    noise = table.number("target_noise_m", 0.0, minimum=0.0)
    seed = table.integer("target_noise_seed", 0, minimum=0)
    raw = table.raw("target_outliers_s", [])
    if not isinstance(raw, list) or not all(
        isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) and v >= 0 for v in raw
    ):
        raise ConfigError(f"{table.where}.target_outliers_s: expected a list of times >= 0, got {raw!r}")
    outlier_m = table.number("target_outlier_m", 10_000.0)
    table.done()
    if delay > 5.0:
        raise ConfigError(f"{table.where}.target_delay_s: at most 5 s, got {delay}")
    return Faults(dropout, tuple(sorted(switches)), delay, noise, seed,
                  tuple(sorted(float(v) for v in raw)), outlier_m)


def parse_scenario(root: Table, name: str) -> Scenario:
    o = root.table("origin")
    origin = GeodeticPoint(
        o.number("lat_deg", -35.363261), o.number("lon_deg", 149.165230), o.number("alt_m", 584.0)
    )
    o.done()
    if not (-90.0 < origin.lat_deg < 90.0 and -180.0 <= origin.lon_deg <= 180.0):
        raise ConfigError(f"{o.where}: origin out of range: {origin}")
    vehicle, params = _parse_vehicle(root.table("vehicle"))
    target = _parse_target(root.table("target"))
    reference = parse_reference(root.table("reference"))
    run = _parse_run(root.table("run"))
    faults = _parse_faults(root.table("faults", required=False))
    description = root.raw("description", "")
    if not isinstance(description, str):
        raise ConfigError(f"{root.where}.description: expected a string")
    root.done()
    return Scenario(name, origin, vehicle, params, target, reference, run, faults, description)


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file; raises :class:`ConfigError` with a clear message."""
    return parse_scenario(read_toml(path), Path(path).stem)


@dataclass(frozen=True, slots=True)
class TargetSample:
    """Target state at one instant: local east/north/up (m), speed (m/s), heading (rad, CCW from east)."""

    t_s: float
    east_m: float
    north_m: float
    up_m: float
    speed_m_s: float
    heading_rad: float
    lateral_accel_m_s2: float

    @property
    def velocity_en(self) -> tuple[float, float]:
        return self.speed_m_s * math.cos(self.heading_rad), self.speed_m_s * math.sin(self.heading_rad)


class TargetTrajectory:
    """The scenario's target as a deterministic function of simulated time.

    The heading is the exact integral of ``a_T / v_T`` (a sum of sinusoids has a
    closed-form integral); the position is the quadrature of the velocity by
    Simpson's rule on a fixed grid of ``step_s``, so the fake autopilot and the
    stand-alone emitter compute identical states at identical times. Queries
    may go forward or backward in time (backward resumes from the last checkpoint
    before ``t``, with the same result as integrating from t = 0).
    """

    CHECKPOINT_STEPS = 100  # a backward query resumes from the last checkpoint, not from t = 0

    def __init__(self, cfg: TargetConfig, step_s: float = 0.01) -> None:
        self.cfg = cfg
        self.step_s = step_s
        self._gamma0 = units.ned_heading_to_guidance(math.radians(cfg.heading_deg))
        self._k = 0
        self._e = cfg.east_m
        self._n = cfg.north_m
        # (east, north) after every CHECKPOINT_STEPS steps: resuming from one repeats exactly the
        # arithmetic of integrating from 0, so the state does not depend on the order of the queries
        self._checkpoints: list[tuple[float, float]] = [(self._e, self._n)]

    def heading(self, t: float) -> float:
        v = self.cfg.speed_m_s
        if v <= 0.0:
            return self._gamma0
        m = self.cfg.maneuver
        integral = m.constant * t
        for term in m.terms:
            w = term.omega_rad_s
            if w == 0.0:
                integral += term.cos_coeff * t
            else:
                integral += (
                    term.sin_coeff * (1.0 - math.cos(w * t)) / w + term.cos_coeff * math.sin(w * t) / w
                )
        return self._gamma0 + integral / v

    def _advance(self, t0: float, h: float) -> tuple[float, float]:
        v = self.cfg.speed_m_s
        g0, g1, g2 = self.heading(t0), self.heading(t0 + 0.5 * h), self.heading(t0 + h)
        de = v * h * (math.cos(g0) + 4.0 * math.cos(g1) + math.cos(g2)) / 6.0
        dn = v * h * (math.sin(g0) + 4.0 * math.sin(g1) + math.sin(g2)) / 6.0
        return de, dn

    def at(self, t: float) -> TargetSample:
        t = max(0.0, t)
        h = self.step_s
        k_goal = int(math.floor(t / h + 1e-9))
        if k_goal < self._k:
            c = min(k_goal // self.CHECKPOINT_STEPS, len(self._checkpoints) - 1)
            self._k = c * self.CHECKPOINT_STEPS
            self._e, self._n = self._checkpoints[c]
        every = self.CHECKPOINT_STEPS
        while self._k < k_goal:
            de, dn = self._advance(self._k * h, h)
            self._e += de
            self._n += dn
            self._k += 1
            if self._k % every == 0 and self._k // every == len(self._checkpoints):
                self._checkpoints.append((self._e, self._n))
        rest = t - self._k * h
        e, n = self._e, self._n
        if rest > 1e-12:
            de, dn = self._advance(self._k * h, rest)
            e, n = e + de, n + dn
        return TargetSample(
            t,
            e,
            n,
            self.cfg.altitude_m,
            self.cfg.speed_m_s,
            self.heading(t),
            self.cfg.maneuver.value(t) if self.cfg.speed_m_s > 0 else 0.0,
        )
