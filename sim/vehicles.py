"""Vehicle response models for the fake autopilot: what a real airframe does with a setpoint.

Both models integrate with a fixed step (``step(dt)``), hold no clock and use
no randomness, so a run is reproducible. Frames: local east/north/up about the
origin (the guidance frame's x = East, y = North); headings are NED (clockwise
from north, radians) because that is what the autopilot works in; the
``lateral_accel`` they report is in the guidance convention (positive turns
counter-clockwise, to the left), as the metrics want it.

Plane (ArduPlane-like, constant airspeed, no wind)
    the bank demand reaches the roll loop ``bank_delay_s`` late (a FIFO of
    whole steps), the bank follows it with a first-order lag ``bank_lag_s``, at
    most ``roll_rate_limit_deg_s``, the demand limited to ``roll_limit_deg``
    (ArduPlane ROLL_LIMIT_DEG); the turn is ``psi_dot = c g tan(phi) / v``, so
    the lateral acceleration is ``c g tan(phi)`` (to the right for positive
    bank) with ``c = turn_coordination`` (1: coordinated; the stock SITL plane
    turns at 0.74 of it). Identified from a real SITL engagement: delay 0.2 s,
    lag 0.02 s, c = 0.74. The demand comes from

    * a bank command (SET_ATTITUDE_TARGET);
    * the GUIDED heading loop of MAV_CMD_GUIDED_CHANGE_HEADING:
      ``phi_d = GUIDED_P x (course error)``, ``GUIDED_P`` = 5000 cdeg/rad =
      0.873 rad/rad (ArduPlane parameter default), limited to ``atan(p3 / g)``
      and to ROLL_LIMIT_DEG (ArduPlane ``mode_guided.cpp``);
    * LOITER: a clockwise circle of ``loiter_radius_m`` (WP_LOITER_RAD, default
      60 m, positive = clockwise) flown at the bank of a steady turn;
    * CRUISE: hold the course it had when the mode was entered.

    A demanded airspeed (DO_CHANGE_SPEED) is flown as ``eas2tas`` times as much
    ground speed.

Copter (ArduCopter / PX4 multicopter-like)
    acceleration demand ``a_d = a_ff + (v_sp - v) / velocity_lag_s + I - K_d a``
    (``I`` the integral of ``velocity_i_per_s2 (v_sp - v)``, frozen while
    limited, ``K_d = velocity_d_s`` on the achieved acceleration: PX4's PID
    velocity loop; both 0 for ArduCopter), its norm limited to
    ``accel_limit_m_s2`` (the lean-angle limit: ArduCopter ANGLE_MAX 30 deg
    gives g tan 30 = 5.7 m/s^2; PX4 MPC_ACC_HOR 3 m/s^2), optionally
    rate-limited by ``jerk_limit_m_s3`` (ArduCopter PSC_JERK_NE, 5 m/s^3 by
    default: a commanded acceleration arrives as a ramp). The attitude produces
    it ``accel_delay_s`` late through a first-order lag ``accel_lag_s``, and a
    linear drag ``-drag_per_s v`` acts on the airframe. Identified from real
    SITL engagements: ArduCopter delay 0.09 s, lag 0.045 s, velocity time
    constant 1.5 s; PX4 SIH P 2.2 /s, I 0.47 /s^2, D 0.2 s, drag 0.39 /s. Hold
    (LOITER, BRAKE, PX4 HOLD, or a timed-out GUIDED setpoint) is a position loop
    ``v_sp = pos_p (p_hold - p)`` (PSC_POSXY_P = 1 /s) onto the stopping point.
    Yaw follows a yaw-rate demand with a first-order lag, or a yaw demand by a
    proportional loop, both limited to ``yaw_rate_limit_deg_s``. Altitude is
    held unless the setpoint gives a climb rate.
"""

from __future__ import annotations

import math
from collections import deque

from companion.guidance.angles import wrap_angle
from sim.vehicle_params import (
    GRAVITY_M_S2,
    CopterParams,
    PlaneParams,
    parse_copter_params,
    parse_plane_params,
)

__all__ = [
    "GRAVITY_M_S2",
    "CopterParams",
    "PlaneParams",
    "CopterModel",
    "PlaneModel",
    "parse_copter_params",
    "parse_plane_params",
]


def _clip(x: float, limit: float) -> float:
    return -limit if x < -limit else (limit if x > limit else x)


class _Delay:
    """A transport delay of a whole number of fixed steps (a FIFO; no clock).

    The line starts full of ``fill`` (what the vehicle is doing at its first step), so a vehicle started
    in a steady state stays in it until the first demand has come through.
    """

    def __init__(self, delay_s: float) -> None:
        self.delay_s = delay_s
        self._line: deque = deque()
        self._steps = -1

    def __call__(self, value, dt: float, fill):
        steps = int(round(self.delay_s / dt))
        if steps <= 0:
            return value
        if steps != self._steps:
            self._steps = steps
            self._line = deque([fill] * steps, maxlen=steps)
        out = self._line[0]
        self._line.append(value)
        return out


class CopterModel:
    """Multicopter tracking a velocity setpoint (see the module docstring).

    State: position ``north, east, up`` (m), velocity ``vn, ve, vu`` (m/s),
    horizontal acceleration ``an, ae`` (m/s^2), ``yaw`` (NED, rad) and
    ``yaw_rate`` (rad/s).
    """

    def __init__(
        self, params: CopterParams, north: float, east: float, up: float, heading_rad: float, speed_m_s: float
    ) -> None:
        self.p = params
        self.north, self.east, self.up = north, east, up
        self.vn, self.ve, self.vu = speed_m_s * math.cos(heading_rad), speed_m_s * math.sin(heading_rad), 0.0
        self.an = self.ae = 0.0
        self.dem_n = self.dem_e = 0.0  # acceleration demand after the limits (jerk-limited state)
        self.att_n = self.att_e = 0.0  # acceleration the attitude produces (before drag)
        self._accel_delay = _Delay(params.accel_delay_s)
        self.vel_int_n = self.vel_int_e = 0.0  # velocity-loop integral (velocity_i_per_s2 > 0)
        self.yaw = wrap_angle(heading_rad)
        self.yaw_rate = 0.0
        self.saturated = False
        # demand
        self.mode = "hold"  # "hold" | "velocity"
        self.hold_n, self.hold_e = north, east
        self.hold_up = up
        self.v_sp = (0.0, 0.0)
        self.a_ff = (0.0, 0.0)
        self.vu_sp: float | None = None
        self.yaw_mode = "hold"  # "hold" | "rate" | "angle"
        self.yaw_sp = self.yaw
        self.yaw_rate_sp = 0.0

    # ----- demands ---------------------------------------------------------------------
    def command_velocity(
        self, vn: float, ve: float, vd: float | None = None, an: float = 0.0, ae: float = 0.0
    ) -> None:
        """Track a NED velocity (m/s) with an acceleration feed-forward (m/s^2)."""
        speed = math.hypot(vn, ve)
        if speed > self.p.max_speed_m_s:
            scale = self.p.max_speed_m_s / speed
            vn, ve = vn * scale, ve * scale
        self.mode = "velocity"
        self.v_sp = (vn, ve)
        self.a_ff = (an, ae)
        if vd is None:
            if self.vu_sp is not None:
                self.hold_up = self.up
            self.vu_sp = None
        else:
            self.vu_sp = _clip(-vd, self.p.climb_rate_limit_m_s)

    def command_brake(self) -> None:
        """Stop along the present course at ``brake_accel_m_s2`` (ArduCopter's velocity shaping when
        its velocity target is zeroed), then hold zero velocity."""
        self.mode = "brake"
        self.a_ff = (0.0, 0.0)
        if self.vu_sp is not None:
            self.hold_up = self.up
        self.vu_sp = None

    def command_hold(self, at_stopping_point: bool = True) -> None:
        """Hold position: at the stopping point of the current motion, as ArduCopter's LOITER/BRAKE do."""
        self.mode = "hold"
        if at_stopping_point:
            speed = math.hypot(self.vn, self.ve)
            stop = speed * self.p.velocity_lag_s + (speed * speed / (2.0 * self.p.accel_limit_m_s2))
            if speed > 1e-6:
                self.hold_n = self.north + self.vn / speed * stop
                self.hold_e = self.east + self.ve / speed * stop
            else:
                self.hold_n, self.hold_e = self.north, self.east
        if self.vu_sp is not None:
            self.hold_up = self.up
        self.vu_sp = None
        self.a_ff = (0.0, 0.0)

    def command_position(self, north: float, east: float, up: float | None = None) -> None:
        self.mode = "hold"
        self.hold_n, self.hold_e = north, east
        if up is not None:
            self.hold_up = up
        self.vu_sp = None
        self.a_ff = (0.0, 0.0)

    def command_yaw_rate(self, rate_rad_s: float) -> None:
        self.yaw_mode = "rate"
        self.yaw_rate_sp = rate_rad_s

    def command_yaw(self, yaw_rad: float) -> None:
        self.yaw_mode = "angle"
        self.yaw_sp = wrap_angle(yaw_rad)

    def command_yaw_hold(self) -> None:
        self.yaw_mode = "angle"
        self.yaw_sp = self.yaw

    # ----- dynamics --------------------------------------------------------------------
    def step(self, dt: float) -> None:
        p = self.p
        if self.mode == "brake":
            # kinematic stop along the present velocity at brake_accel_m_s2, fed forward
            # (the deceleration eases to zero as the speed does, jerk-limited: sqrt(2 J v))
            speed = math.hypot(self.vn, self.ve)
            jerk = p.jerk_limit_m_s3 if p.jerk_limit_m_s3 > 0.0 else 5.0 * p.brake_accel_m_s2
            decel = min(p.brake_accel_m_s2, math.sqrt(2.0 * jerk * speed))
            if speed > decel * dt and speed > 0.01:
                k = (speed - decel * dt) / speed
                vsn, vse = self.vn * k, self.ve * k
                ffn, ffe = -decel * self.vn / speed, -decel * self.ve / speed
            else:
                vsn = vse = ffn = ffe = 0.0
        elif self.mode == "velocity":
            vsn, vse = self.v_sp
            ffn, ffe = self.a_ff
        else:
            vsn = p.pos_p_per_s * (self.hold_n - self.north)
            vse = p.pos_p_per_s * (self.hold_e - self.east)
            s = math.hypot(vsn, vse)
            if s > p.hold_speed_m_s:
                vsn, vse = vsn * p.hold_speed_m_s / s, vse * p.hold_speed_m_s / s
            ffn = ffe = 0.0
        en, ee = vsn - self.vn, vse - self.ve
        # PID velocity loop (PX4 PositionControl::_velocityControl: P e + integral - D x measured
        # acceleration); with the default zero I and D gains the plain first-order loop
        dn = ffn + en / p.velocity_lag_s + self.vel_int_n - p.velocity_d_s * self.an
        de = ffe + ee / p.velocity_lag_s + self.vel_int_e - p.velocity_d_s * self.ae
        mag = math.hypot(dn, de)
        self.saturated = mag > p.accel_limit_m_s2
        if p.velocity_i_per_s2 > 0.0 and not self.saturated:
            self.vel_int_n += p.velocity_i_per_s2 * en * dt
            self.vel_int_e += p.velocity_i_per_s2 * ee * dt
        if self.saturated:
            dn, de = dn * p.accel_limit_m_s2 / mag, de * p.accel_limit_m_s2 / mag
        if p.jerk_limit_m_s3 > 0.0:
            jn, je = dn - self.dem_n, de - self.dem_e
            jm = math.hypot(jn, je)
            max_step = p.jerk_limit_m_s3 * dt
            if jm > max_step:
                jn, je = jn * max_step / jm, je * max_step / jm
            self.dem_n, self.dem_e = self.dem_n + jn, self.dem_e + je
        else:
            self.dem_n, self.dem_e = dn, de
        # attitude response: the demand arrives late and lagged
        late_n, late_e = self._accel_delay((self.dem_n, self.dem_e), dt, (self.att_n, self.att_e))
        if p.accel_lag_s > 0.0:
            k = 1.0 - math.exp(-dt / p.accel_lag_s)
            self.att_n += (late_n - self.att_n) * k
            self.att_e += (late_e - self.att_e) * k
        else:
            self.att_n, self.att_e = late_n, late_e
        self.an = self.att_n - p.drag_per_s * self.vn
        self.ae = self.att_e - p.drag_per_s * self.ve
        vn0, ve0 = self.vn, self.ve
        self.vn += self.an * dt
        self.ve += self.ae * dt
        self.north += 0.5 * (vn0 + self.vn) * dt
        self.east += 0.5 * (ve0 + self.ve) * dt
        # vertical: climb-rate demand or altitude hold
        vu_sp = (
            self.vu_sp
            if self.vu_sp is not None
            else _clip(p.pos_p_per_s * (self.hold_up - self.up), p.climb_rate_limit_m_s)
        )
        vu0 = self.vu
        self.vu += (vu_sp - self.vu) * (1.0 - math.exp(-dt / p.climb_lag_s))
        self.up += 0.5 * (vu0 + self.vu) * dt
        # yaw
        limit = math.radians(p.yaw_rate_limit_deg_s)
        if self.yaw_mode == "rate":
            rate_sp = _clip(self.yaw_rate_sp, limit)
        else:
            rate_sp = _clip(p.yaw_p_per_s * wrap_angle(self.yaw_sp - self.yaw), limit)
        self.yaw_rate += (rate_sp - self.yaw_rate) * (1.0 - math.exp(-dt / p.yaw_lag_s))
        self.yaw = wrap_angle(self.yaw + self.yaw_rate * dt)

    # ----- outputs ---------------------------------------------------------------------
    @property
    def ground_speed_m_s(self) -> float:
        return math.hypot(self.vn, self.ve)

    @property
    def course_ned_rad(self) -> float:
        """Course over ground (NED); the yaw when (almost) hovering."""
        if self.ground_speed_m_s < 0.05:
            return self.yaw
        return math.atan2(self.ve, self.vn)

    @property
    def lateral_accel(self) -> float:
        """Acceleration normal to the velocity, positive to the left (CCW), m/s^2."""
        speed = self.ground_speed_m_s
        if speed < 0.05:
            return 0.0
        # ENU cross product v x a (x = east, y = north): positive = turning CCW
        return (self.ve * self.an - self.vn * self.ae) / speed

    @property
    def attitude(self) -> tuple[float, float]:
        """Roll and pitch (rad) that produce the horizontal acceleration at the current yaw."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        a_fwd = self.an * c + self.ae * s
        a_right = -self.an * s + self.ae * c
        return math.atan2(a_right, GRAVITY_M_S2), -math.atan2(a_fwd, GRAVITY_M_S2)


class PlaneModel:
    """Constant-airspeed plane with a lagged, limited bank (see the module docstring).

    State: ``north, east, up`` (m), ``heading`` (NED course, rad), ``bank`` (rad, positive
    right wing down), ``airspeed`` (m/s).
    """

    def __init__(
        self,
        params: PlaneParams,
        north: float,
        east: float,
        up: float,
        heading_rad: float,
        airspeed_m_s: float,
    ) -> None:
        self.p = params
        self.north, self.east, self.up = north, east, up
        self.heading = wrap_angle(heading_rad)
        self.bank = 0.0
        self.bank_rate = 0.0
        self.airspeed = airspeed_m_s
        self.airspeed_sp = airspeed_m_s
        self.up_sp = up
        self.vu = 0.0
        self.saturated = False
        self.bank_demand = 0.0
        self.mode = "loiter"  # "loiter" | "course" | "bank" | "heading"
        self.course_sp = self.heading
        self.course_accel_limit = math.inf
        self.bank_sp = 0.0
        # 1 for a coordinated turn; below 1 when the rudder opposes the bank (crossed controls)
        self.turn_efficiency = 1.0
        self._bank_delay = _Delay(params.bank_delay_s)

    @property
    def roll_limit_rad(self) -> float:
        return math.radians(self.p.roll_limit_deg)

    # ----- demands ---------------------------------------------------------------------
    def command_bank(self, bank_rad: float) -> None:
        self.mode = "bank"
        self.bank_sp = bank_rad

    def command_course(self, course_ned_rad: float, max_lateral_accel_m_s2: float = math.inf) -> None:
        """GUIDED heading loop onto a course over ground, bank limited to atan(a_max / g)."""
        self.mode = "course"
        self.course_sp = wrap_angle(course_ned_rad)
        self.course_accel_limit = max_lateral_accel_m_s2 if max_lateral_accel_m_s2 > 0 else math.inf

    def command_hold_course(self) -> None:
        """CRUISE: hold the present course."""
        self.command_course(self.heading)

    def command_loiter(self) -> None:
        self.mode = "loiter"

    def command_airspeed(self, airspeed_m_s: float) -> None:
        demand = min(max(airspeed_m_s, self.p.min_airspeed_m_s), self.p.max_airspeed_m_s)
        self.airspeed_sp = demand * self.p.eas2tas

    def command_altitude(self, up_m: float) -> None:
        self.up_sp = up_m

    # ----- dynamics --------------------------------------------------------------------
    def _demand(self) -> tuple[float, float]:
        """Bank demand and the limit that applies to it."""
        limit = self.roll_limit_rad
        if self.mode == "bank":
            return self.bank_sp, limit
        if self.mode == "course":
            err = wrap_angle(self.course_sp - self.heading)
            cap = min(limit, math.atan(self.course_accel_limit / GRAVITY_M_S2))
            return _clip(self.p.guided_p * err, cap), limit
        # loiter: the bank of a steady turn at WP_LOITER_RAD, positive radius clockwise
        r = self.p.loiter_radius_m
        return math.copysign(math.atan(self.airspeed**2 / (GRAVITY_M_S2 * abs(r))), r), limit

    def step(self, dt: float) -> None:
        demand, limit = self._demand()
        self.saturated = abs(demand) >= limit
        demand = _clip(demand, limit)
        self.bank_demand = demand
        bank0 = self.bank
        late = self._bank_delay(demand, dt, self.bank)
        step = (late - self.bank) * (1.0 - math.exp(-dt / self.p.bank_lag_s))
        if self.p.roll_rate_limit_deg_s > 0.0:
            step = _clip(step, math.radians(self.p.roll_rate_limit_deg_s) * dt)
        self.bank += step
        self.bank_rate = (self.bank - bank0) / dt
        self.airspeed += (self.airspeed_sp - self.airspeed) * (1.0 - math.exp(-dt / self.p.speed_lag_s))
        # coordinated turn: psi_dot = g tan(phi) / v, positive bank turns right (clockwise)
        bank_mid = 0.5 * (bank0 + self.bank)
        psi_dot = self.turn_factor * GRAVITY_M_S2 * math.tan(bank_mid) / self.airspeed
        psi_mid = self.heading + 0.5 * psi_dot * dt
        self.north += self.airspeed * math.cos(psi_mid) * dt
        self.east += self.airspeed * math.sin(psi_mid) * dt
        self.heading = wrap_angle(self.heading + psi_dot * dt)
        self.vu = _clip(self.up_sp - self.up, self.p.climb_rate_limit_m_s)
        self.up += self.vu * dt

    # ----- outputs ---------------------------------------------------------------------
    @property
    def ground_speed_m_s(self) -> float:
        return self.airspeed

    @property
    def course_ned_rad(self) -> float:
        return self.heading

    @property
    def vn(self) -> float:
        return self.airspeed * math.cos(self.heading)

    @property
    def ve(self) -> float:
        return self.airspeed * math.sin(self.heading)

    @property
    def yaw(self) -> float:
        return self.heading

    @property
    def yaw_rate(self) -> float:
        return self.turn_factor * GRAVITY_M_S2 * math.tan(self.bank) / self.airspeed

    @property
    def turn_factor(self) -> float:
        """Achieved lateral acceleration over ``g tan(bank)``: the airframe's coordination times the
        crossed-controls factor."""
        return self.turn_efficiency * self.p.turn_coordination

    @property
    def lateral_accel(self) -> float:
        """g tan(bank), positive to the left (CCW): a right bank gives a negative value."""
        return -self.turn_factor * GRAVITY_M_S2 * math.tan(self.bank)

    @property
    def attitude(self) -> tuple[float, float]:
        return self.bank, 0.0
