"""Autopilot profiles: mode numbers, type masks and setpoint encoding, one class per firmware.

This module owns every number the companion puts in a setpoint or a mode
command; each is cited where it is defined. Signs and unit scalings go
through :mod:`companion.mavlink.units` (the NED yaw rate of a lateral
acceleration, the course in degrees of a guidance angle), so a positive
lateral acceleration (a left, counter-clockwise turn) is a left turn in every
encoding: negative NED yaw rate, negative NED roll, decreasing NED course.

=============  ======================================  ============================================
profile        turn-rate mode                          heading mode
=============  ======================================  ============================================
arducopter     SET_POSITION_TARGET_LOCAL_NED frame 1,  same, mask 2055 (velocity + acceleration +
               mask 1031 (velocity + acceleration +    yaw): yaw = commanded course
               yaw rate)
arduplane      SET_ATTITUDE_TARGET, mask 7 (attitude   COMMAND_INT MAV_CMD_GUIDED_CHANGE_HEADING
               + thrust), roll = bank for a (below),   (43002), frame 0, p1 = 0 (course over
               quaternion yaw 0                        ground), p2 = measured course + bank / GUIDED_P
                                                       (deg, [0, 360)), p3 = g tan(ROLL_LIMIT_DEG)
px4            SET_POSITION_TARGET_LOCAL_NED frame 1,  (same as turn-rate)
(multicopter)  mask 1031 (velocity + acceleration
               feed-forward + yaw rate); 1479 without
               the feed-forward
px4_fw         SET_ATTITUDE_TARGET, mask 7, roll =     (same as turn-rate)
(fixed wing)   atan(-a/g), yaw = current heading
=============  ======================================  ============================================

Sources: MAVLink common.xml (POSITION_TARGET_TYPEMASK, ATTITUDE_TARGET_TYPEMASK,
MAV_FRAME, MAV_CMD_DO_SET_MODE, MAV_CMD_DO_CHANGE_SPEED), ardupilotmega.xml
(MAV_CMD_GUIDED_CHANGE_HEADING, HEADING_TYPE), ArduCopter ``mode.h`` and
ArduPlane ``mode.h`` (``Mode::Number``), ArduCopter ``GCS_Mavlink.cpp``
(``handle_message_set_position_target_local_ned``: which ignore-bit
combinations it flies), ArduPlane ``mode_guided.cpp`` / ``GCS_Mavlink.cpp``
(the GUIDED heading loop, SET_ATTITUDE_TARGET in GUIDED), PX4
``px4_custom_mode.h`` (main and sub modes), PX4 ``mavlink_receiver.cpp``
(``handle_message_set_position_target_local_ned``: every field whose ignore
bit is clear goes into the trajectory setpoint) and ``PositionControl.cpp``
(``_velocityControl``: the acceleration setpoint is added to the velocity
loop's output, a feed-forward), and the PX4 offboard-mode guide (setpoint
stream > 2 Hz before OFFBOARD; COM_OF_LOSS_T).

The ArduPlane bank for a lateral acceleration ``a`` is
``atan(a / (turn_coordination g))`` limited to ROLL_LIMIT_DEG:
``turn_coordination`` is the lateral acceleration the airframe actually gets
per ``g tan(bank)`` (1 for an ideal level coordinated turn; the stock
ArduPlane SITL plane gets about 0.74, measured from its own bank angle and
course rate).

Size: some 520 lines, because this is the one module that owns every firmware's mode numbers and type
masks; six small profile classes side by side are easier to check against the firmware than six files.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar, NamedTuple

from companion.mavlink import units
from companion.mavlink.messages import command_int, command_long, mavlink2

__all__ = [
    "GuidanceSetpoint", "Profile", "ArduCopterProfile", "ArduPlaneProfile", "Px4Profile",
    "Px4FixedWingProfile", "PROFILES", "get_profile", "CONTROL_MODES", "STANDARD_GRAVITY_M_S2",
    "TYPE_MASK_VEL_ACCEL_YAW_RATE", "TYPE_MASK_VEL_ACCEL_YAW", "TYPE_MASK_VEL_YAW_RATE", "TYPE_MASK_VEL_YAW",
    "Px4VelocityYawProfile", "PX4_CUSTOM_MODE_OF_FLIGHT_MODE",
    "ATTITUDE_MASK_ATTITUDE_THRUST", "ARDUPLANE_GUIDED_P_RAD_PER_RAD", "ARDUPLANE_ROLL_LIMIT_RAD",
    "coordinated_turn_roll_ned_rad", "arduplane_bank_rad", "arduplane_course_lead_rad",
]

STANDARD_GRAVITY_M_S2 = 9.80665
CONTROL_MODES = ("turn_rate", "heading")

# --- POSITION_TARGET_TYPEMASK (common.xml): a set bit means "ignore this field" -------------------
_X, _Y, _Z = 1, 2, 4            # POSITION_TARGET_TYPEMASK_X/Y/Z_IGNORE
_VX, _VY, _VZ = 8, 16, 32       # ..._VX/VY/VZ_IGNORE
_AX, _AY, _AZ = 64, 128, 256    # ..._AX/AY/AZ_IGNORE
_YAW, _YAW_RATE = 1024, 2048    # ..._YAW_IGNORE, ..._YAW_RATE_IGNORE
_POSITION = _X | _Y | _Z
_ACCEL = _AX | _AY | _AZ

# Velocity + acceleration feed-forward + yaw rate: ignore position and yaw. 1031 is flown by ArduCopter
# (velocity-plus-acceleration submode, echoed as POSITION_TARGET_LOCAL_NED mask 3079).
TYPE_MASK_VEL_ACCEL_YAW_RATE = _POSITION | _YAW                 # 1031
# Velocity + acceleration feed-forward + yaw: ignore position and yaw rate. ArduCopter's handler flies
# any mask with position ignored and velocity used (set_velaccel), with yaw taken when YAW_IGNORE is clear.
TYPE_MASK_VEL_ACCEL_YAW = _POSITION | _YAW_RATE                 # 2055
# Velocity + yaw rate, acceleration ignored (1479): the PX4 velocity setpoint without feed-forward, which
# PX4 SIH flies with its velocity loop's lag (about 0.47 s, 0.68 of the turn asked for). PX4 takes 1031 as
# well: MavlinkReceiver fills each trajectory-setpoint field whose ignore bit is clear, and
# PositionControl::_velocityControl adds the acceleration setpoint to the velocity PID's output.
TYPE_MASK_VEL_YAW_RATE = _POSITION | _ACCEL | _YAW              # 1479
# Velocity + yaw angle (2503): what MAVSDK's Offboard.set_velocity_ned puts on the wire (VelocityNedYaw;
# MAVSDK has no NED velocity with a yaw rate and no velocity with an acceleration feed-forward).
TYPE_MASK_VEL_YAW = _POSITION | _ACCEL | _YAW_RATE              # 2503

# --- ATTITUDE_TARGET_TYPEMASK (common.xml) ----------------------------------------------------------
# bit 1/2/3 ignore body roll/pitch/yaw rate, bit 7 (64) ignore throttle, bit 8 (128) ignore attitude.
ATTITUDE_MASK_ATTITUDE_THRUST = (
    mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
    | mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
    | mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
)  # 7: attitude quaternion and thrust are used

MAV_FRAME_LOCAL_NED = mavlink2.MAV_FRAME_LOCAL_NED  # 1 (common.xml MAV_FRAME)
MAV_FRAME_GLOBAL = mavlink2.MAV_FRAME_GLOBAL        # 0: frame of GUIDED_CHANGE_HEADING as SITL accepts it

# MAV_MODE_FLAG_CUSTOM_MODE_ENABLED (common.xml MAV_MODE_FLAG): DO_SET_MODE p1 = 1, p2 = custom mode.
_CUSTOM_MODE_ENABLED = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED  # 1

# ArduPlane GUIDED heading loop (mode_guided.cpp): bank demand = GUIDED_P x course error, GUIDED_P =
# 5000 centidegrees of bank per radian of error (default) = 0.873 rad/rad, limited to atan(p3 / g) and
# to ROLL_LIMIT_DEG (65 deg in the stock plane.parm; also the value ArduPlane SITL reports).
ARDUPLANE_GUIDED_P_RAD_PER_RAD = math.radians(50.0)
ARDUPLANE_ROLL_LIMIT_RAD = math.radians(65.0)

# MAV_CMD_GUIDED_CHANGE_HEADING (ardupilotmega.xml, 43002): p1 HEADING_TYPE, 0 = course over ground.
MAV_CMD_GUIDED_CHANGE_HEADING = mavlink2.MAV_CMD_GUIDED_CHANGE_HEADING
HEADING_TYPE_COURSE_OVER_GROUND = mavlink2.HEADING_TYPE_COURSE_OVER_GROUND  # 0


class GuidanceSetpoint(NamedTuple):
    """What the companion wants the vehicle to do now, in guidance-frame terms.

    ===========================  ======  ===========================================================
    attribute                    unit    meaning
    ===========================  ======  ===========================================================
    time_boot_ms                 ms      vehicle time of the position update that produced it
    course_rad                   rad     commanded course, guidance frame (CCW from east)
    measured_course_rad          rad     the vehicle's course over ground now, guidance frame
    speed_m_s                    m/s     commanded ground speed (> 0)
    lateral_accel_m_s2           m/s^2   a_P, positive turns left (CCW)
    climb_rate_m_s               m/s     vertical speed wanted, positive up (altitude hold)
    heading_ned_rad              rad     vehicle yaw (NED), for encodings that carry a yaw
    along_accel_m_s2             m/s^2   acceleration along the commanded course (speed keeping),
                                         added to the acceleration feed-forward of the velocity
                                         encodings; 0 leaves the speed to the vehicle's velocity loop
    ===========================  ======  ===========================================================
    """

    time_boot_ms: int
    course_rad: float
    measured_course_rad: float
    speed_m_s: float
    lateral_accel_m_s2: float
    climb_rate_m_s: float = 0.0
    heading_ned_rad: float = 0.0
    along_accel_m_s2: float = 0.0


def coordinated_turn_roll_ned_rad(lateral_accel_m_s2: float, speed_m_s: float) -> float:
    """Bank angle (NED roll, positive right wing down) of a level coordinated turn with that acceleration.

    A level coordinated turn at speed v and NED yaw rate psi_dot has
    ``tan(phi) = v psi_dot / g``; the sign flip from a lateral acceleration to
    a NED yaw rate is :func:`units.lateral_accel_to_ned_yaw_rate`, so a left
    turn (a > 0) banks left (phi < 0). The result is ``atan(-a / g)`` with
    magnitude ``atan(|a| / g)``.
    """
    yaw_rate = units.lateral_accel_to_ned_yaw_rate(lateral_accel_m_s2, speed_m_s)
    return math.atan(speed_m_s * yaw_rate / STANDARD_GRAVITY_M_S2)


def arduplane_bank_rad(lateral_accel_m_s2: float, roll_limit_rad: float = ARDUPLANE_ROLL_LIMIT_RAD,
                       turn_coordination: float = 1.0) -> float:
    """Bank angle that gives the lateral acceleration ``a`` on ArduPlane, signed as ``a`` (left positive).

    A level coordinated turn gets ``g tan(bank)``; an airframe that gets only
    ``turn_coordination`` of it needs ``atan(a / (turn_coordination g))``. The
    result is limited to the roll limit, beyond which ArduPlane clips the
    demand anyway.
    """
    bank = math.atan(lateral_accel_m_s2 / (turn_coordination * STANDARD_GRAVITY_M_S2))
    return max(-roll_limit_rad, min(roll_limit_rad, bank))


def arduplane_course_lead_rad(lateral_accel_m_s2: float,
                              guided_p_rad_per_rad: float = ARDUPLANE_GUIDED_P_RAD_PER_RAD,
                              roll_limit_rad: float = ARDUPLANE_ROLL_LIMIT_RAD,
                              turn_coordination: float = 1.0) -> float:
    """Course lead (guidance frame, positive CCW) that makes ArduPlane bank for ``a`` at once.

    ArduPlane's GUIDED heading loop banks ``GUIDED_P x course error``; asking
    for the measured course plus ``bank / GUIDED_P`` (:func:`arduplane_bank_rad`)
    therefore demands the bank of the wanted acceleration at once, and the
    lead is never larger than the one at which the roll limit clips. A fixed
    small lead, or a lead from an integrated course command, gets only part of
    the acceleration asked for.
    """
    return arduplane_bank_rad(lateral_accel_m_s2, roll_limit_rad, turn_coordination) / guided_p_rad_per_rad


class Profile:
    """One autopilot family: what "guided" is, how to ask for it, how to encode a setpoint.

    Subclasses set the class attributes and implement :meth:`encode`.
    """

    name: ClassVar[str]
    autopilot: ClassVar[int]                 # HEARTBEAT.autopilot expected (MAV_AUTOPILOT)
    guided_label: ClassVar[str]
    mode_names: ClassVar[dict[int, str]]
    stream_before_engage_s: ClassVar[float] = 0.0   # PX4: setpoints must flow before OFFBOARD
    default_stale_action: ClassVar[str] = "autopilot_timeout"
    setpoint_timeout_s: ClassVar[float] = 3.0       # the autopilot's own setpoint timeout
    safe_custom_mode: ClassVar[int]          # the custom mode :meth:`safe_mode_request` asks for
    # True: the setpoint commands [vehicle] speed_m_s (and the speed-keeping feed-forward); False: the
    # vehicle flies its own speed (an airspeed set once, a cruise thrust) and the setpoint carries the
    # measured one.
    commands_speed: ClassVar[bool]

    def is_guided(self, custom_mode: int) -> bool:
        raise NotImplementedError

    def mode_name(self, custom_mode: int) -> str:
        return self.mode_names.get(custom_mode, f"mode {custom_mode}")

    def mode_request(self, target_system: int, target_component: int) -> Any:
        raise NotImplementedError

    def safe_mode_request(self, target_system: int, target_component: int) -> Any:
        raise NotImplementedError

    def encode(self, sp: GuidanceSetpoint, control_mode: str, target_system: int,
               target_component: int) -> list[Any]:
        raise NotImplementedError

    def engage_messages(self, target_system: int, target_component: int, speed_m_s: float) -> list[Any]:
        """Messages sent once when guidance (re)starts, besides the setpoints (e.g. airspeed)."""
        return []

    def hold_velocity(self, time_boot_ms: int, velocity_ned_m_s: tuple[float, float, float],
                      target_system: int, target_component: int) -> Any | None:
        """The setpoint streamed for ``stream_before_engage_s`` before the guided mode is requested.

        None: this autopilot needs no stream before its guided mode (``stream_before_engage_s = 0``).
        """
        return None

    def arm_request(self, target_system: int, target_component: int) -> Any:
        # MAV_CMD_COMPONENT_ARM_DISARM (400): p1 = 1 arm.
        return command_long(target_system, target_component, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)


def _check_control_mode(control_mode: str) -> None:
    if control_mode not in CONTROL_MODES:
        raise ValueError(f"control mode must be one of {CONTROL_MODES}, got {control_mode!r}")


def _velocity_accel_ned(sp: GuidanceSetpoint) -> tuple[float, float, float, float]:
    """Velocity along the commanded course; a_P along its left normal plus the along-course
    acceleration, both (north, east)."""
    c, s = math.cos(sp.course_rad), math.sin(sp.course_rad)
    vx, vy = sp.speed_m_s * c, sp.speed_m_s * s
    # Left normal of the course in the guidance frame: (-sin, cos); a_P > 0 points left.
    ax = -sp.lateral_accel_m_s2 * s + sp.along_accel_m_s2 * c
    ay = sp.lateral_accel_m_s2 * c + sp.along_accel_m_s2 * s
    vn, ve = units.guidance_vector_to_ned(vx, vy)
    an, ae = units.guidance_vector_to_ned(ax, ay)
    return vn, ve, an, ae


class _ArduPilotProfile(Profile):
    """What ArduCopter and ArduPlane share: a custom-mode number for GUIDED and one for LOITER."""

    GUIDED: ClassVar[int]
    LOITER: ClassVar[int]

    def is_guided(self, custom_mode: int) -> bool:
        return custom_mode == self.GUIDED

    def mode_request(self, target_system: int, target_component: int) -> Any:
        # MAV_CMD_DO_SET_MODE (176): p1 = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, p2 = custom mode.
        return command_long(target_system, target_component, mavlink2.MAV_CMD_DO_SET_MODE,
                            _CUSTOM_MODE_ENABLED, self.GUIDED)

    def safe_mode_request(self, target_system: int, target_component: int) -> Any:
        return command_long(target_system, target_component, mavlink2.MAV_CMD_DO_SET_MODE,
                            _CUSTOM_MODE_ENABLED, self.LOITER)


class ArduCopterProfile(_ArduPilotProfile):
    """ArduCopter in GUIDED (custom mode 4), velocity + acceleration setpoints in MAV_FRAME_LOCAL_NED."""

    name = "arducopter"
    autopilot = mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA  # 3
    guided_label = "GUIDED"
    # ArduCopter mode.h Mode::Number
    GUIDED = 4
    LOITER = 5
    safe_custom_mode = LOITER
    commands_speed = True
    mode_names = {0: "STABILIZE", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER", 6: "RTL",
                  9: "LAND", 16: "POSHOLD", 17: "BRAKE"}
    default_stale_action = "autopilot_timeout"   # GUID_TIMEOUT (3 s): velocity/accel zeroed, copter holds
    setpoint_timeout_s = 3.0

    def encode(self, sp: GuidanceSetpoint, control_mode: str, target_system: int,
               target_component: int) -> list[Any]:
        _check_control_mode(control_mode)
        vn, ve, an, ae = _velocity_accel_ned(sp)
        vd = -sp.climb_rate_m_s  # NED z is down
        if control_mode == "turn_rate":
            mask, yaw, yaw_rate = TYPE_MASK_VEL_ACCEL_YAW_RATE, 0.0, units.lateral_accel_to_ned_yaw_rate(
                sp.lateral_accel_m_s2, sp.speed_m_s)
        else:
            mask, yaw, yaw_rate = TYPE_MASK_VEL_ACCEL_YAW, units.guidance_heading_to_ned(sp.course_rad), 0.0
        return [mavlink2.MAVLink_set_position_target_local_ned_message(
            sp.time_boot_ms, target_system, target_component, MAV_FRAME_LOCAL_NED, mask,
            0.0, 0.0, 0.0, vn, ve, vd, an, ae, 0.0, yaw, yaw_rate,
        )]


class ArduPlaneProfile(_ArduPilotProfile):
    """ArduPlane in GUIDED (custom mode 15): course or attitude targets, airspeed by DO_CHANGE_SPEED."""

    name = "arduplane"
    autopilot = mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA  # 3
    guided_label = "GUIDED"
    # ArduPlane mode.h Mode::Number
    GUIDED = 15
    LOITER = 12
    safe_custom_mode = LOITER
    commands_speed = False  # the airspeed goes once at engagement (DO_CHANGE_SPEED), not per setpoint
    mode_names = {0: "MANUAL", 2: "STABILIZE", 5: "FBWA", 6: "FBWB", 7: "CRUISE", 10: "AUTO", 11: "RTL",
                  12: "LOITER", 13: "TAKEOFF", 15: "GUIDED"}
    # A plane in GUIDED keeps flying its last course or attitude when setpoints stop (no GUID_TIMEOUT
    # on the heading command): the safe default is to command LOITER.
    default_stale_action = "safe_command"
    setpoint_timeout_s = math.inf

    def __init__(self, lateral_accel_limit_m_s2: float | None = None, cruise_thrust: float = 0.6,
                 pitch_trim_rad: float = 0.0,
                 guided_p_rad_per_rad: float = ARDUPLANE_GUIDED_P_RAD_PER_RAD,
                 roll_limit_rad: float = ARDUPLANE_ROLL_LIMIT_RAD,
                 turn_coordination: float = 1.0) -> None:
        # GUIDED_CHANGE_HEADING p3 caps the bank at atan(p3 / g); by default the roll limit's own
        # acceleration, so that the vehicle's ROLL_LIMIT_DEG is the only bank limit.
        self.lateral_accel_limit_m_s2 = (
            STANDARD_GRAVITY_M_S2 * math.tan(roll_limit_rad) if lateral_accel_limit_m_s2 is None
            else lateral_accel_limit_m_s2
        )
        self.cruise_thrust = cruise_thrust
        self.pitch_trim_rad = pitch_trim_rad
        self.guided_p_rad_per_rad = guided_p_rad_per_rad
        self.roll_limit_rad = roll_limit_rad
        self.turn_coordination = turn_coordination

    def engage_messages(self, target_system: int, target_component: int, speed_m_s: float) -> list[Any]:
        # MAV_CMD_DO_CHANGE_SPEED (178): p1 = 0 airspeed, p2 = m/s, p3 = -1 throttle unchanged.
        return [command_long(target_system, target_component, mavlink2.MAV_CMD_DO_CHANGE_SPEED,
                             0.0, speed_m_s, -1.0)]

    def heading_command(self, sp: GuidanceSetpoint, target_system: int, target_component: int) -> Any:
        lead = arduplane_course_lead_rad(sp.lateral_accel_m_s2, self.guided_p_rad_per_rad,
                                         self.roll_limit_rad, self.turn_coordination)
        course_deg = units.course_deg_from_guidance(sp.measured_course_rad + lead)
        return command_int(
            target_system, target_component, MAV_FRAME_GLOBAL, MAV_CMD_GUIDED_CHANGE_HEADING,
            HEADING_TYPE_COURSE_OVER_GROUND, course_deg, self.lateral_accel_limit_m_s2,
        )

    def encode(self, sp: GuidanceSetpoint, control_mode: str, target_system: int,
               target_component: int) -> list[Any]:
        _check_control_mode(control_mode)
        if control_mode == "heading":
            return [self.heading_command(sp, target_system, target_component)]
        # The coordinated-turn roll of a / turn_coordination (its NED sign from units), clipped at the limit.
        roll = coordinated_turn_roll_ned_rad(sp.lateral_accel_m_s2 / self.turn_coordination, sp.speed_m_s)
        roll = max(-self.roll_limit_rad, min(self.roll_limit_rad, roll))
        # Quaternion yaw 0: ArduPlane feeds the quaternion's yaw to the rudder, so the current heading
        # there would cross the controls.
        q = units.quaternion_from_euler(roll, self.pitch_trim_rad, 0.0)
        return [mavlink2.MAVLink_set_attitude_target_message(
            sp.time_boot_ms, target_system, target_component, ATTITUDE_MASK_ATTITUDE_THRUST, q,
            0.0, 0.0, 0.0, self.cruise_thrust,
        )]


class Px4Profile(Profile):
    """PX4 multicopter in OFFBOARD (main mode 6): velocity, acceleration feed-forward and yaw rate, LOCAL_NED.

    ``accel_feedforward = False`` sends the velocity + yaw-rate setpoint (mask
    1479) that leaves the turn to PX4's velocity loop alone.
    """

    name = "px4"
    autopilot = mavlink2.MAV_AUTOPILOT_PX4  # 12
    guided_label = "OFFBOARD"
    # px4_custom_mode.h: custom_mode = main_mode << 16 | sub_mode << 24.
    MAIN_AUTO, MAIN_OFFBOARD = 4, 6
    SUB_AUTO_LOITER = 3          # AUTO sub mode LOITER ("Hold")
    OFFBOARD = MAIN_OFFBOARD << 16
    HOLD = (MAIN_AUTO << 16) | (SUB_AUTO_LOITER << 24)
    safe_custom_mode = HOLD
    commands_speed = True
    mode_names = {1 << 16: "MANUAL", 2 << 16: "ALTCTL", 3 << 16: "POSCTL", OFFBOARD: "OFFBOARD",
                  HOLD: "HOLD", (4 << 16) | (4 << 24): "MISSION", (4 << 16) | (5 << 24): "RTL",
                  (4 << 16) | (6 << 24): "LAND", 7 << 16: "STABILIZED"}
    # PX4 offboard guide: the vehicle must receive setpoints at > 2 Hz before OFFBOARD is accepted;
    # PX4 SITL accepted DO_SET_MODE after about one second of a 20 Hz stream.
    stream_before_engage_s = 1.5   # margin over "about a second": PX4 counts from the first setpoint it got
    default_stale_action = "autopilot_timeout"   # COM_OF_LOSS_T (1 s), then the COM_OBL_RC_ACT failsafe
    setpoint_timeout_s = 1.0

    def is_guided(self, custom_mode: int) -> bool:
        return (custom_mode >> 16) & 0xFF == self.MAIN_OFFBOARD

    def mode_name(self, custom_mode: int) -> str:
        main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
        fallback = self.mode_names.get(main << 16, f"main {main} sub {sub}")
        return self.mode_names.get((main << 16) | (sub << 24), fallback)

    def mode_request(self, target_system: int, target_component: int) -> Any:
        # MAV_CMD_DO_SET_MODE: p1 = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, p2 = main mode, p3 = sub mode.
        return command_long(target_system, target_component, mavlink2.MAV_CMD_DO_SET_MODE,
                            _CUSTOM_MODE_ENABLED, self.MAIN_OFFBOARD, 0.0)

    def safe_mode_request(self, target_system: int, target_component: int) -> Any:
        return command_long(target_system, target_component, mavlink2.MAV_CMD_DO_SET_MODE,
                            _CUSTOM_MODE_ENABLED, self.MAIN_AUTO, self.SUB_AUTO_LOITER)

    def __init__(self, accel_feedforward: bool = True) -> None:
        self.accel_feedforward = accel_feedforward

    def encode(self, sp: GuidanceSetpoint, control_mode: str, target_system: int,
               target_component: int) -> list[Any]:
        _check_control_mode(control_mode)
        vn, ve, an, ae = _velocity_accel_ned(sp)
        yaw_rate = units.lateral_accel_to_ned_yaw_rate(sp.lateral_accel_m_s2, sp.speed_m_s)
        if self.accel_feedforward:
            mask = TYPE_MASK_VEL_ACCEL_YAW_RATE
        else:
            mask, an, ae = TYPE_MASK_VEL_YAW_RATE, 0.0, 0.0
        return [mavlink2.MAVLink_set_position_target_local_ned_message(
            sp.time_boot_ms, target_system, target_component, MAV_FRAME_LOCAL_NED, mask,
            0.0, 0.0, 0.0, vn, ve, -sp.climb_rate_m_s, an, ae, 0.0, 0.0, yaw_rate,
        )]

    def hold_velocity(self, time_boot_ms: int, velocity_ned_m_s: tuple[float, float, float],
                      target_system: int, target_component: int) -> Any:
        """A setpoint that keeps the present velocity: the stream PX4 needs before OFFBOARD."""
        vn, ve, _ = velocity_ned_m_s
        return mavlink2.MAVLink_set_position_target_local_ned_message(
            time_boot_ms, target_system, target_component, MAV_FRAME_LOCAL_NED, TYPE_MASK_VEL_YAW_RATE,
            0.0, 0.0, 0.0, vn, ve, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
        )


class Px4VelocityYawProfile(Px4Profile):
    """PX4 multicopter driven through MAVSDK's offboard plugin: velocity NED + yaw (mask 2503).

    The yaw is the commanded course (a multicopter flies its velocity whatever its yaw, as ArduCopter's
    ``heading`` encoding). No acceleration feed-forward: PX4 turns with its velocity loop's lag, as with
    mask 1479. The pre-OFFBOARD hold keeps mask 1479 with a zero yaw rate, which the MAVSDK backend sends as
    the vehicle's present yaw (holding it).
    """

    def __init__(self) -> None:
        super().__init__(accel_feedforward=False)

    def encode(self, sp: GuidanceSetpoint, control_mode: str, target_system: int,
               target_component: int) -> list[Any]:
        _check_control_mode(control_mode)
        vn, ve, _, _ = _velocity_accel_ned(sp)
        return [mavlink2.MAVLink_set_position_target_local_ned_message(
            sp.time_boot_ms, target_system, target_component, MAV_FRAME_LOCAL_NED, TYPE_MASK_VEL_YAW,
            0.0, 0.0, 0.0, vn, ve, -sp.climb_rate_m_s, 0.0, 0.0, 0.0,
            units.guidance_heading_to_ned(sp.course_rad), 0.0,
        )]


# MAVSDK Telemetry.FlightMode (by name) -> PX4 custom_mode (px4_custom_mode.h: main << 16 | sub << 24),
# the inverse of MAVSDK's own table; FlightMode.UNKNOWN is 0 (no PX4 mode).
PX4_CUSTOM_MODE_OF_FLIGHT_MODE = {
    "MANUAL": 1 << 16, "ALTCTL": 2 << 16, "POSCTL": 3 << 16, "ACRO": 5 << 16, "OFFBOARD": 6 << 16,
    "STABILIZED": 7 << 16, "RATTITUDE": 8 << 16, "READY": (4 << 16) | (1 << 24),
    "TAKEOFF": (4 << 16) | (2 << 24), "HOLD": (4 << 16) | (3 << 24), "MISSION": (4 << 16) | (4 << 24),
    "RETURN_TO_LAUNCH": (4 << 16) | (5 << 24), "LAND": (4 << 16) | (6 << 24),
    "FOLLOW_ME": (4 << 16) | (8 << 24),
}


class Px4FixedWingProfile(Px4Profile):
    """PX4 fixed wing in OFFBOARD: SET_ATTITUDE_TARGET with the coordinated-turn bank and a cruise thrust."""

    name = "px4_fw"
    commands_speed = False  # an attitude setpoint at cruise thrust: the plane flies its own speed

    def __init__(self, cruise_thrust: float = 0.6, pitch_trim_rad: float = 0.0) -> None:
        super().__init__(accel_feedforward=False)
        self.cruise_thrust = cruise_thrust
        self.pitch_trim_rad = pitch_trim_rad

    def encode(self, sp: GuidanceSetpoint, control_mode: str, target_system: int,
               target_component: int) -> list[Any]:
        _check_control_mode(control_mode)
        roll = coordinated_turn_roll_ned_rad(sp.lateral_accel_m_s2, sp.speed_m_s)
        # PX4's fixed-wing attitude controller takes roll and pitch from the quaternion and coordinates
        # yaw itself; the current heading keeps the quaternion a true attitude.
        q = units.quaternion_from_euler(roll, self.pitch_trim_rad, sp.heading_ned_rad)
        return [mavlink2.MAVLink_set_attitude_target_message(
            sp.time_boot_ms, target_system, target_component, ATTITUDE_MASK_ATTITUDE_THRUST, q,
            0.0, 0.0, 0.0, self.cruise_thrust,
        )]

    def hold_velocity(self, time_boot_ms: int, velocity_ned_m_s: tuple[float, float, float],
                      target_system: int, target_component: int) -> Any:
        """Wings level at cruise thrust: the pre-OFFBOARD stream of a plane."""
        q = units.quaternion_from_euler(0.0, self.pitch_trim_rad, 0.0)
        return mavlink2.MAVLink_set_attitude_target_message(
            time_boot_ms, target_system, target_component, ATTITUDE_MASK_ATTITUDE_THRUST, q,
            0.0, 0.0, 0.0, self.cruise_thrust,
        )


PROFILES: dict[str, type[Profile]] = {
    "arducopter": ArduCopterProfile, "arduplane": ArduPlaneProfile, "px4": Px4Profile,
    "px4_fw": Px4FixedWingProfile,
}


def get_profile(name: str, **options: Any) -> Profile:
    """A profile by name with its options (the plane profiles' and PX4's; ArduCopter takes none)."""
    try:
        cls = PROFILES[name]
    except KeyError:
        raise ValueError(f"unknown profile {name!r}; choose one of {', '.join(PROFILES)}") from None
    return cls(**options)
