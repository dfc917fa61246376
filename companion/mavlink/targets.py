"""Target sources: GLOBAL_POSITION_INT of a system, FOLLOW_TARGET, or ADSB_VEHICLE of an ICAO address.

Only the configured source is listened to; every other message is ignored.
Each accepted message becomes a :class:`TargetFix` in the local guidance frame
(x = East, y = North, metres about the fixed origin), stamped with the
*vehicle's* time at receipt: the target's own clock (another system's boot
time, or none at all for ADS-B) is never compared with the vehicle's.

Velocity
--------
GLOBAL_POSITION_INT always carries a velocity. FOLLOW_TARGET carries one when
bit 1 (VEL) of ``est_capabilities`` is set, and is used only when bit 0 (POS)
is set (common.xml FOLLOW_TARGET: "bit positions for tracker reporting
capabilities (POS = 0, VEL = 1, ACCEL = 2, ATT + RATES = 3)"). ADSB_VEHICLE is
used only with ADSB_FLAGS_VALID_COORDS; its course and horizontal speed only
when both ADSB_FLAGS_VALID_HEADING and ADSB_FLAGS_VALID_VELOCITY are set.
The fixes feed the target estimator (``[target.estimator]``,
:class:`~companion.guidance.estimation.TargetFilter`: a constant-velocity Kalman
filter with an outlier gate) and the law runs on its prediction to the vehicle's
instant. With ``kind = "none"`` there is no filter: the last fix is extrapolated at
its velocity, estimated from the positions by :class:`AlphaBetaFilter` where the
source gives none.

Latency. A fix is stamped with the vehicle time at its receipt minus
``latency_s``, the known transport delay of the target's link (default 0: the
receipt time); the estimator then predicts it forward to the vehicle's instant.

The alpha-beta filter is the critically damped alpha-beta (g-h) filter with discount
factor ``theta``: ``alpha = 1 - theta^2``, ``beta = (1 - theta)^2``. It tracks
a constant velocity without bias; for a target accelerating at ``a`` it lags,
in steady state, by a velocity error of ``a * T * (alpha - beta/2) / beta``
(T = update interval), i.e. the estimate is the true velocity of about
``T (alpha - beta/2) / beta`` seconds earlier: 0.25 s at 10 Hz with the
default ``theta = 0.5``. A new track (first fix, or a fix after a gap longer
than ``reset_gap_s``) restarts the filter from two-point differences.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, NamedTuple

from companion.guidance.estimation import EstimatorParams, TargetEstimate, TargetFilter, UpdateResult
from companion.guidance.kinematics import PlanarState
from companion.mavlink import units
from companion.mavlink.geodesy import LocalFrame
from companion.mavlink.messages import Received, mavlink2

__all__ = [
    "TARGET_KINDS", "TargetSourceConfig", "TargetFix", "AlphaBetaFilter", "VehicleClock",
    "TargetTracker", "decode_target",
]

TARGET_KINDS = ("global_position_int", "follow_target", "adsb")

# FOLLOW_TARGET.est_capabilities bit positions (common.xml).
FOLLOW_TARGET_POS = 1 << 0
FOLLOW_TARGET_VEL = 1 << 1
# ADSB_FLAGS (common.xml).
ADSB_VALID_COORDS = mavlink2.ADSB_FLAGS_VALID_COORDS        # 1
ADSB_VALID_HEADING = mavlink2.ADSB_FLAGS_VALID_HEADING      # 4
ADSB_VALID_VELOCITY = mavlink2.ADSB_FLAGS_VALID_VELOCITY    # 8

_MESSAGE_OF_KIND = {"global_position_int": "GLOBAL_POSITION_INT", "follow_target": "FOLLOW_TARGET",
                    "adsb": "ADSB_VEHICLE"}


@dataclass(frozen=True, slots=True)
class TargetSourceConfig:
    """Which messages are the target.

    Attributes
    ----------
    kind : {"global_position_int", "follow_target", "adsb"}
    system_id : int
        MAVLink system id of the target (GLOBAL_POSITION_INT, FOLLOW_TARGET).
    icao_address : int
        ICAO address (ADSB_VEHICLE); the sender's system id is not checked,
        as ADS-B reports are relayed by the autopilot or a receiver.
    link : {"any", "vehicle", "target"}
        Only messages arriving on that link count.
    filter_theta : float
        Discount factor of the velocity filter, in (0, 1).
    reset_gap_s : float
        A gap between fixes longer than this starts a new track of the alpha-beta filter.
    latency_s : float
        Known delay of the target's fixes (s): a fix is the target's state this long before its receipt.
    estimator : EstimatorParams
        The target filter (``kind = "none"``: none).
    """

    kind: str = "global_position_int"
    system_id: int = 2
    icao_address: int = 0
    link: str = "any"
    filter_theta: float = 0.5
    reset_gap_s: float = 1.0
    latency_s: float = 0.0
    estimator: EstimatorParams = EstimatorParams()

    def __post_init__(self) -> None:
        if self.kind not in TARGET_KINDS:
            raise ValueError(f"target kind must be one of {', '.join(TARGET_KINDS)}, got {self.kind!r}")
        if self.link not in ("any", "vehicle", "target"):
            raise ValueError(f"target link must be any, vehicle or target, got {self.link!r}")
        if not 0.0 < self.filter_theta < 1.0:
            raise ValueError(f"filter_theta must be in (0, 1), got {self.filter_theta!r}")
        if not 1 <= self.system_id <= 255:
            raise ValueError(f"target system_id must be in 1..255, got {self.system_id!r}")
        if not 0 <= self.icao_address <= 0xFFFFFF:
            raise ValueError(f"icao_address must be a 24-bit number, got {self.icao_address!r}")
        if not self.reset_gap_s > 0.0:
            raise ValueError(f"reset_gap_s must be > 0, got {self.reset_gap_s!r}")
        if not (math.isfinite(self.latency_s) and 0.0 <= self.latency_s <= 5.0):
            raise ValueError(f"latency_s must be in [0, 5] s, got {self.latency_s!r}")


class TargetFix(NamedTuple):
    """One target position (and velocity if the source gave a valid one), guidance frame."""

    t_s: float
    x_m: float
    y_m: float
    velocity_m_s: tuple[float, float] | None


class _Geo(NamedTuple):
    lat_deg: float
    lon_deg: float
    alt_m: float
    velocity_ned: tuple[float, float] | None


def _ok(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


def _valid_lat_lon(lat: float, lon: float) -> bool:
    return -90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0 and not (lat == 0.0 and lon == 0.0)


def decode_target(message: Any, config: TargetSourceConfig) -> _Geo | None:
    """The target's geodetic position and NED velocity (None if not given) from a matching message.

    Returns None for a message that is not the configured target, or that
    the source's own flags mark unusable.
    """
    try:
        mtype = message.get_type()
        if mtype != _MESSAGE_OF_KIND[config.kind]:
            return None
        if config.kind == "global_position_int":
            if message.get_srcSystem() != config.system_id:
                return None
            lat, lon = units.deg_e7_to_deg(message.lat), units.deg_e7_to_deg(message.lon)
            vel = (units.cm_s_to_m_s(message.vx), units.cm_s_to_m_s(message.vy))
            alt = units.mm_to_m(message.alt)
        elif config.kind == "follow_target":
            if message.get_srcSystem() != config.system_id:
                return None
            caps = int(message.est_capabilities)
            if not caps & FOLLOW_TARGET_POS:
                return None
            lat, lon = units.deg_e7_to_deg(message.lat), units.deg_e7_to_deg(message.lon)
            alt = float(message.alt)  # FOLLOW_TARGET.alt is a float in metres
            vel = (float(message.vel[0]), float(message.vel[1])) if caps & FOLLOW_TARGET_VEL else None
        else:
            if int(message.ICAO_address) != config.icao_address:
                return None
            flags = int(message.flags)
            if not flags & ADSB_VALID_COORDS:
                return None
            lat, lon = units.deg_e7_to_deg(message.lat), units.deg_e7_to_deg(message.lon)
            alt = units.mm_to_m(message.altitude)
            vel = None
            if flags & ADSB_VALID_HEADING and flags & ADSB_VALID_VELOCITY:
                course = units.cdeg_to_rad(message.heading)  # course over ground, clockwise from north
                speed = units.cm_s_to_m_s(message.hor_velocity)
                vel = (speed * math.cos(course), speed * math.sin(course))
        if not (_ok(lat, lon, alt) and _valid_lat_lon(lat, lon)):
            return None
        if vel is not None and not _ok(*vel):
            vel = None
        return _Geo(lat, lon, alt, vel)
    except (AttributeError, TypeError, ValueError, IndexError):
        return None


class AlphaBetaFilter:
    """Critically damped alpha-beta filter of a planar position; see the module docstring for its lag."""

    __slots__ = ("alpha", "beta", "reset_gap_s", "_t", "_x", "_y", "_vx", "_vy", "_n")

    def __init__(self, theta: float = 0.5, reset_gap_s: float = 1.0) -> None:
        if not 0.0 < theta < 1.0:
            raise ValueError(f"theta must be in (0, 1), got {theta!r}")
        self.alpha = 1.0 - theta * theta
        self.beta = (1.0 - theta) ** 2
        self.reset_gap_s = reset_gap_s
        self.reset()

    def reset(self) -> None:
        self._t = None
        self._x = self._y = self._vx = self._vy = 0.0
        self._n = 0

    @property
    def ready(self) -> bool:
        """True once a velocity estimate exists (two fixes)."""
        return self._n >= 2

    def update(self, t_s: float, x_m: float, y_m: float) -> None:
        if self._t is None or t_s - self._t > self.reset_gap_s or t_s < self._t:
            self._t, self._x, self._y, self._vx, self._vy, self._n = t_s, x_m, y_m, 0.0, 0.0, 1
            return
        dt = t_s - self._t
        if dt < 1e-4:
            # Two fixes at one vehicle instant: keep the newer position, no velocity information.
            self._x, self._y = x_m, y_m
            return
        if self._n == 1:
            self._vx, self._vy = (x_m - self._x) / dt, (y_m - self._y) / dt
            self._x, self._y, self._t, self._n = x_m, y_m, t_s, 2
            return
        px, py = self._x + self._vx * dt, self._y + self._vy * dt
        rx, ry = x_m - px, y_m - py
        self._x, self._y = px + self.alpha * rx, py + self.alpha * ry
        self._vx += self.beta / dt * rx
        self._vy += self.beta / dt * ry
        self._t = t_s
        self._n += 1

    def state(self) -> tuple[float, float, float, float, float] | None:
        """(t, x, y, vx, vy) of the last update, or None before two fixes."""
        if not self.ready:
            return None
        return self._t, self._x, self._y, self._vx, self._vy


class VehicleClock:
    """The vehicle's time (``time_boot_ms``, s) at a host receipt instant.

    Every autopilot message carrying ``time_boot_ms`` is observed with its
    receipt time; between them the vehicle time is interpolated at the
    measured ratio of vehicle to host time (the autopilot may run faster than
    real time), by at most ``max_interpolation_s`` of vehicle time. The host
    clock never sets the time, it only places a receipt between two vehicle
    messages.
    """

    __slots__ = ("max_interpolation_s", "_boot", "_receipt", "_rate")

    def __init__(self, max_interpolation_s: float = 0.5) -> None:
        self.max_interpolation_s = max_interpolation_s
        self._boot: float | None = None
        self._receipt = 0.0
        self._rate = 1.0

    @property
    def known(self) -> bool:
        return self._boot is not None

    def observe(self, time_boot_s: float, receipt_s: float) -> None:
        if self._boot is not None:
            if time_boot_s < self._boot - 1.0:
                self._rate = 1.0  # the autopilot rebooted
            else:
                d_host = receipt_s - self._receipt
                d_boot = time_boot_s - self._boot
                if d_host > 2e-3 and d_boot > 0.0:
                    ratio = min(max(d_boot / d_host, 0.01), 1000.0)
                    self._rate += 0.1 * (ratio - self._rate)
            if time_boot_s < self._boot and time_boot_s >= self._boot - 1.0:
                return  # an older message arriving late does not move the clock back
        self._boot, self._receipt = time_boot_s, receipt_s

    def at(self, receipt_s: float, *, capped: bool = True) -> float | None:
        """Vehicle time at ``receipt_s``; None before any vehicle message."""
        if self._boot is None:
            return None
        ahead = max(0.0, receipt_s - self._receipt) * self._rate
        if capped:
            ahead = min(ahead, self.max_interpolation_s)
        return self._boot + ahead


class TargetTracker:
    """Turns the configured target messages into a target state at any vehicle time.

    Parameters
    ----------
    config : TargetSourceConfig
    frame : LocalFrame or None
        Local frame about the fixed origin; may be set later with
        :meth:`set_frame` (fixes before that are dropped).

    Attributes
    ----------
    estimator : TargetFilter or None
        The target filter (None with ``[target.estimator] kind = "none"``).
    last_update : UpdateResult or None
        What the estimator did with the last fix.
    """

    def __init__(self, config: TargetSourceConfig, frame: LocalFrame | None = None) -> None:
        self.config = config
        self.frame = frame
        self.filter = AlphaBetaFilter(config.filter_theta, config.reset_gap_s)
        self.estimator = TargetFilter(config.estimator) if config.estimator.kind != "none" else None
        self.last_update: UpdateResult | None = None
        self.last_fix: TargetFix | None = None
        self.accepted = 0
        self.rejected = 0
        # The source is locked to the (link, system, component) of the first accepted fix: the same
        # target (or ICAO address) from anywhere else is counted and ignored.
        self.source: tuple[str, int, int] | None = None
        self.foreign = 0

    def set_frame(self, frame: LocalFrame) -> None:
        self.frame = frame

    def reset(self) -> None:
        """Forget the track (the vehicle clock its fixes are stamped with went back)."""
        self.filter.reset()
        if self.estimator is not None:
            self.estimator.reset()
        self.last_update = None
        self.last_fix = None

    def handle(self, received: Received, t_vehicle_s: float | None) -> TargetFix | None:
        """Consume one message; returns the new fix if it was the target's, else None.

        The fix is returned whether or not the estimator accepted it (see :attr:`last_update`).
        """
        cfg = self.config
        if cfg.link != "any" and received.link != cfg.link:
            return None
        geo = decode_target(received.message, cfg)
        if geo is None:
            mtype = getattr(received.message, "get_type", lambda: "")()
            if mtype == _MESSAGE_OF_KIND[cfg.kind]:
                self.rejected += 1
            return None
        if self.frame is None or t_vehicle_s is None:
            return None
        msg = received.message
        source = (received.link, msg.get_srcSystem(), msg.get_srcComponent())
        if self.source is None:
            self.source = source
        elif source != self.source:
            self.foreign += 1
            return None
        east, north, _ = self.frame.to_local(geo.lat_deg, geo.lon_deg, geo.alt_m)
        velocity = None
        if geo.velocity_ned is not None:
            velocity = units.ned_velocity_to_guidance(*geo.velocity_ned)
        fix = TargetFix(t_vehicle_s - cfg.latency_s, east, north, velocity)
        if self.estimator is not None:
            self.last_update = self.estimator.update(fix.t_s, east, north, velocity)
        else:
            self.filter.update(fix.t_s, east, north)
        self.last_fix = fix
        self.accepted += 1
        return fix

    @property
    def gate_rejected(self) -> int:
        """Fixes the target estimator's outlier gate rejected (0 without an estimator)."""
        return self.estimator.rejected if self.estimator is not None else 0

    def age_s(self, t_vehicle_s: float) -> float:
        """Vehicle time since the last fix the estimate holds (inf before any)."""
        if self.estimator is not None:
            last = self.estimator.last_update_s
            return math.inf if last is None else t_vehicle_s - last
        if self.last_fix is None:
            return math.inf
        return t_vehicle_s - self.last_fix.t_s

    def estimate_at(self, t_vehicle_s: float) -> TargetEstimate | None:
        """The target at ``t_vehicle_s``, with its age and 1-sigmas; None without enough data.

        Without an estimator the last fix is extrapolated at its velocity (or the alpha-beta estimate);
        the 1-sigmas are then unknown (nan).
        """
        if self.estimator is not None:
            return self.estimator.predict(t_vehicle_s) if self.estimator.ready else None
        fix = self.last_fix
        if fix is None:
            return None
        if fix.velocity_m_s is not None:
            vx, vy = fix.velocity_m_s
            t0, x0, y0 = fix.t_s, fix.x_m, fix.y_m
        else:
            est = self.filter.state()
            if est is None:
                return None
            t0, x0, y0, vx, vy = est
        dt = t_vehicle_s - t0
        return TargetEstimate(t_vehicle_s, x0 + vx * dt, y0 + vy * dt, vx, vy, t_vehicle_s - fix.t_s,
                              math.nan, math.nan, 0)

    def state_at(self, t_vehicle_s: float) -> PlanarState | None:
        """Target state predicted to ``t_vehicle_s`` (see :meth:`estimate_at`); None without enough data."""
        est = self.estimate_at(t_vehicle_s)
        return est.planar_state() if est is not None else None
