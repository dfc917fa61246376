"""Parameters of the fake autopilot's vehicle models, and their scenario ``[vehicle]`` keys.

Every value is checked when the dataclass is built; a scenario's mistake is a ConfigError naming the
file, table and key. :mod:`sim.vehicles` holds the models and describes what each parameter does;
docs/fake-autopilot.md gives the values identified from real SITL engagements.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from companion.config import ConfigError, Table

__all__ = ["GRAVITY_M_S2", "CopterParams", "PlaneParams", "parse_copter_params", "parse_plane_params"]

GRAVITY_M_S2 = 9.80665  # standard gravity; ArduPilot GRAVITY_MSS


def _require(ok: bool, field: str, message: str, value) -> None:
    if not ok:
        raise ConfigError(f"{field}: {message}, got {value!r}")


def _check_positive(obj, names: tuple[str, ...]) -> None:
    for name in names:
        value = getattr(obj, name)
        _require(
            isinstance(value, int | float) and math.isfinite(value) and value > 0, name, "must be > 0", value
        )


@dataclass(frozen=True)
class CopterParams:
    """Velocity-tracking multicopter.

    Attributes
    ----------
    velocity_lag_s : float
        Time constant of the velocity loop (ArduCopter PSC_VELXY_P = 2 gives about 0.5 s).
    accel_limit_m_s2 : float
        Horizontal acceleration limit (lean-angle limit), m/s^2.
    jerk_limit_m_s3 : float
        Jerk limit (PSC_JERK_NE); 0 = none.
    max_speed_m_s : float
        Horizontal velocity setpoints are clipped to this.
    pos_p_per_s : float
        Position-hold gain (PSC_POSXY_P).
    hold_speed_m_s : float
        Speed limit while holding (LOIT_SPEED, 12.5 m/s default).
    yaw_lag_s, yaw_rate_limit_deg_s, yaw_p_per_s : float
        Yaw-rate lag, rate limit and the yaw loop gain.
    climb_lag_s, climb_rate_limit_m_s : float
        Vertical velocity lag and limit (PILOT_SPEED_UP 2.5 m/s).
    accel_delay_s, accel_lag_s : float
        Transport delay and first-order lag from the (limited, jerk-limited) acceleration demand to the
        acceleration achieved: the attitude loop's response (ArduCopter ATC_INPUT_TC and the rate loops,
        PX4's attitude and rate controllers). 0 = none.
    velocity_i_per_s2, velocity_d_s : float
        Integral gain of the velocity loop and its derivative gain on the measured acceleration
        (PX4 MPC_XY_VEL_I_ACC 0.4, MPC_XY_VEL_D_ACC 0.2; ``1 / velocity_lag_s`` is MPC_XY_VEL_P_ACC);
        0 = a plain proportional loop. The integral is frozen while the acceleration is limited.
    brake_accel_m_s2 : float
        Deceleration of a stop commanded by zeroing the velocity target (ArduCopter WPNAV_ACCEL,
        2.5 m/s^2): the velocity shaping brakes kinematically, not at the loop's time constant.
    drag_per_s : float
        Linear drag the velocity loop does not fully cancel: ``-drag_per_s x v`` is added to the
        achieved acceleration, so a loop without integral action flies below its setpoint speed.
    """

    velocity_lag_s: float = 0.5
    accel_limit_m_s2: float = 5.0
    jerk_limit_m_s3: float = 0.0
    max_speed_m_s: float = 20.0
    pos_p_per_s: float = 1.0
    hold_speed_m_s: float = 12.5
    yaw_lag_s: float = 0.2
    yaw_rate_limit_deg_s: float = 90.0
    yaw_p_per_s: float = 2.0
    climb_lag_s: float = 0.5
    climb_rate_limit_m_s: float = 2.5
    accel_delay_s: float = 0.0
    accel_lag_s: float = 0.0
    drag_per_s: float = 0.0
    velocity_i_per_s2: float = 0.0
    velocity_d_s: float = 0.0
    brake_accel_m_s2: float = 2.5

    def __post_init__(self) -> None:
        _check_positive(
            self,
            (
                "velocity_lag_s",
                "accel_limit_m_s2",
                "max_speed_m_s",
                "pos_p_per_s",
                "hold_speed_m_s",
                "yaw_lag_s",
                "yaw_rate_limit_deg_s",
                "yaw_p_per_s",
                "climb_lag_s",
                "climb_rate_limit_m_s",
                "brake_accel_m_s2",
            ),
        )
        for name in ("accel_delay_s", "accel_lag_s", "drag_per_s", "velocity_i_per_s2", "velocity_d_s"):
            value = getattr(self, name)
            _require(math.isfinite(value) and 0.0 <= value <= 5.0, name, "must lie in [0, 5]", value)
        _require(
            math.isfinite(self.jerk_limit_m_s3) and self.jerk_limit_m_s3 >= 0.0,
            "jerk_limit_m_s3",
            "must be >= 0 (0 = no jerk limit)",
            self.jerk_limit_m_s3,
        )
        _require(
            self.accel_limit_m_s2 <= 3.0 * GRAVITY_M_S2,
            "accel_limit_m_s2",
            "is beyond any multicopter (at most 3 g)",
            self.accel_limit_m_s2,
        )


@dataclass(frozen=True)
class PlaneParams:
    """Constant-airspeed fixed wing with a lagged, limited bank.

    Attributes
    ----------
    airspeed_m_s : float
        Cruise airspeed (AIRSPEED_CRUISE); equals ground speed (no wind).
    min_airspeed_m_s, max_airspeed_m_s : float
        Envelope for DO_CHANGE_SPEED (AIRSPEED_MIN, AIRSPEED_MAX).
    bank_lag_s : float
        First-order bank lag.
    roll_limit_deg : float
        ROLL_LIMIT_DEG.
    guided_p : float
        GUIDED_P in rad of bank per rad of course error.
    loiter_radius_m : float
        WP_LOITER_RAD; positive circles clockwise as ArduPlane does.
    speed_lag_s : float
        Airspeed lag after a speed change.
    climb_rate_limit_m_s : float
        Vertical speed used to reach a new altitude.
    bank_delay_s : float
        Transport delay from the bank demand to the roll loop (0 = none): ArduPlane's roll controller,
        servos and airframe answer a demand about 0.2-0.3 s late, with little further lag.
    eas2tas : float
        Ground speed flown per m/s of airspeed demanded (DO_CHANGE_SPEED): the true-to-equivalent
        airspeed ratio at the flight altitude, and any steady overshoot of the speed loop (no wind).
    roll_rate_limit_deg_s : float
        Largest roll rate (0 = none): a bank reversal takes at least twice the bank over this.
    turn_coordination : float
        Achieved lateral acceleration over ``g tan(bank)``; 1 for a perfectly coordinated turn. The stock
        SITL plane turns at about 0.75 of it (sideslip, no rudder coordination).
    """

    airspeed_m_s: float = 22.0
    min_airspeed_m_s: float = 9.0
    max_airspeed_m_s: float = 30.0
    bank_lag_s: float = 0.6
    roll_limit_deg: float = 45.0
    guided_p: float = 0.873
    loiter_radius_m: float = 60.0
    speed_lag_s: float = 2.0
    climb_rate_limit_m_s: float = 3.0
    bank_delay_s: float = 0.0
    turn_coordination: float = 1.0
    roll_rate_limit_deg_s: float = 0.0
    eas2tas: float = 1.0

    def __post_init__(self) -> None:
        _check_positive(
            self,
            (
                "airspeed_m_s",
                "min_airspeed_m_s",
                "max_airspeed_m_s",
                "bank_lag_s",
                "roll_limit_deg",
                "guided_p",
                "speed_lag_s",
                "climb_rate_limit_m_s",
            ),
        )
        _require(
            math.isfinite(self.bank_delay_s) and 0.0 <= self.bank_delay_s <= 5.0,
            "bank_delay_s", "must lie in [0, 5]", self.bank_delay_s,
        )
        _require(
            math.isfinite(self.turn_coordination) and 0.1 <= self.turn_coordination <= 1.0,
            "turn_coordination", "must lie in [0.1, 1]", self.turn_coordination,
        )
        _require(
            math.isfinite(self.roll_rate_limit_deg_s) and self.roll_rate_limit_deg_s >= 0.0,
            "roll_rate_limit_deg_s", "must be >= 0 (0 = no limit)", self.roll_rate_limit_deg_s,
        )
        _require(
            math.isfinite(self.eas2tas) and 0.8 <= self.eas2tas <= 1.5, "eas2tas", "must lie in [0.8, 1.5]",
            self.eas2tas,
        )
        _require(self.roll_limit_deg < 85.0, "roll_limit_deg", "must be below 85 deg", self.roll_limit_deg)
        _require(
            self.min_airspeed_m_s <= self.airspeed_m_s <= self.max_airspeed_m_s,
            "airspeed_m_s",
            "must lie in [min_airspeed_m_s, max_airspeed_m_s]",
            self.airspeed_m_s,
        )
        _require(
            math.isfinite(self.loiter_radius_m) and abs(self.loiter_radius_m) >= 1.0,
            "loiter_radius_m",
            "|radius| must be at least 1 m",
            self.loiter_radius_m,
        )


def parse_copter_params(table: Table) -> CopterParams:
    """The copter keys of a scenario's ``[vehicle]`` table (defaults from :class:`CopterParams`)."""
    d = CopterParams()
    return _build(
        table,
        CopterParams,
        velocity_lag_s=table.number("velocity_lag_s", d.velocity_lag_s, positive=True),
        accel_limit_m_s2=table.number("accel_limit_m_s2", d.accel_limit_m_s2, positive=True),
        jerk_limit_m_s3=table.number("jerk_limit_m_s3", d.jerk_limit_m_s3, minimum=0.0),
        max_speed_m_s=table.number("max_speed_m_s", d.max_speed_m_s, positive=True),
        pos_p_per_s=table.number("pos_p_per_s", d.pos_p_per_s, positive=True),
        hold_speed_m_s=table.number("hold_speed_m_s", d.hold_speed_m_s, positive=True),
        yaw_lag_s=table.number("yaw_lag_s", d.yaw_lag_s, positive=True),
        yaw_rate_limit_deg_s=table.number("yaw_rate_limit_deg_s", d.yaw_rate_limit_deg_s, positive=True),
        yaw_p_per_s=table.number("yaw_p_per_s", d.yaw_p_per_s, positive=True),
        climb_lag_s=table.number("climb_lag_s", d.climb_lag_s, positive=True),
        climb_rate_limit_m_s=table.number("climb_rate_limit_m_s", d.climb_rate_limit_m_s, positive=True),
        accel_delay_s=table.number("accel_delay_s", d.accel_delay_s, minimum=0.0),
        accel_lag_s=table.number("accel_lag_s", d.accel_lag_s, minimum=0.0),
        drag_per_s=table.number("drag_per_s", d.drag_per_s, minimum=0.0),
        velocity_i_per_s2=table.number("velocity_i_per_s2", d.velocity_i_per_s2, minimum=0.0),
        velocity_d_s=table.number("velocity_d_s", d.velocity_d_s, minimum=0.0),
        brake_accel_m_s2=table.number("brake_accel_m_s2", d.brake_accel_m_s2, positive=True),
    )


def parse_plane_params(table: Table) -> PlaneParams:
    """The plane keys of a scenario's ``[vehicle]`` table (defaults from :class:`PlaneParams`)."""
    d = PlaneParams()
    return _build(
        table,
        PlaneParams,
        airspeed_m_s=table.number("airspeed_m_s", d.airspeed_m_s, positive=True),
        min_airspeed_m_s=table.number("min_airspeed_m_s", d.min_airspeed_m_s, positive=True),
        max_airspeed_m_s=table.number("max_airspeed_m_s", d.max_airspeed_m_s, positive=True),
        bank_lag_s=table.number("bank_lag_s", d.bank_lag_s, positive=True),
        roll_limit_deg=table.number("roll_limit_deg", d.roll_limit_deg, positive=True),
        guided_p=table.number("guided_p", d.guided_p, positive=True),
        loiter_radius_m=table.number("loiter_radius_m", d.loiter_radius_m),
        speed_lag_s=table.number("speed_lag_s", d.speed_lag_s, positive=True),
        climb_rate_limit_m_s=table.number("climb_rate_limit_m_s", d.climb_rate_limit_m_s, positive=True),
        bank_delay_s=table.number("bank_delay_s", d.bank_delay_s, minimum=0.0),
        turn_coordination=table.number("turn_coordination", d.turn_coordination, positive=True),
        roll_rate_limit_deg_s=table.number("roll_rate_limit_deg_s", d.roll_rate_limit_deg_s, minimum=0.0),
        eas2tas=table.number("eas2tas", d.eas2tas, positive=True),
    )


def _build(table: Table, cls, **kwargs):
    try:
        return cls(**kwargs)
    except ConfigError as exc:
        raise ConfigError(f"{table.where}.{exc}") from None
