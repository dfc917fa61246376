"""ArduPlane 4.x as the companion meets it: GUIDED with SET_ATTITUDE_TARGET bank demands (and the
quaternion-yaw trap), the guided slew commands, loiter."""

from __future__ import annotations

import math

from sim.fake import convert
from sim.fake.firmware.base import ArduPilotFirmware, FirmwareContext, FirmwareProfile
from sim.fake.wire import (
    ACCEPTED,
    DENIED,
    F_ARMED,
    F_CUSTOM,
    F_GUIDED,
    F_MANUAL,
    F_STABILIZE,
    FAILED,
    UNSUPPORTED,
    mavlink,
)
from sim.scenario import RunConfig
from sim.vehicles import PlaneModel

__all__ = ["PROFILE", "ArduPlaneFirmware"]

# ArduPlane mode numbers: ArduPlane/mode.h (MANUAL 0, CIRCLE 1, STABILIZE 2, FBWA 5, CRUISE 7,
# LOITER 12, GUIDED 15). HEARTBEAT type MAV_TYPE_FIXED_WING (1).
PROFILE = FirmwareProfile(
    "arduplane",
    mavlink.MAV_TYPE_FIXED_WING,
    mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
    "plane",
    {"MANUAL": 0, "CIRCLE": 1, "STABILIZE": 2, "FBWA": 5, "CRUISE": 7, "LOITER": 12, "GUIDED": 15},
    "GUIDED",
    "LOITER",
    (4 << 24) | (6 << 16) | (0 << 8) | 255,
)


class ArduPlaneFirmware(ArduPilotFirmware):
    """ArduPlane 4.x GUIDED behaviour for the companion's messages."""

    ATTITUDE_TIMEOUT_S = 3.0  # ModeGuided::update: an external roll demand is used for 3 s after its message

    def __init__(self, profile: FirmwareProfile, vehicle: PlaneModel, ctx: FirmwareContext,
                 run: RunConfig) -> None:
        super().__init__(profile, vehicle, ctx, run)
        self.heading_active = False
        self.last_attitude_t: float | None = None
        self.vehicle.command_loiter()

    def default_params(self) -> dict[str, tuple[float, int]]:
        v: PlaneModel = self.vehicle
        return {
            "SYSID_THISMAV": (1.0, mavlink.MAV_PARAM_TYPE_INT16),
            "ROLL_LIMIT_DEG": (v.p.roll_limit_deg, mavlink.MAV_PARAM_TYPE_REAL32),
            # GUIDED_P is in centidegrees of bank per radian of course error (5000 = 0.873 rad/rad)
            "GUIDED_P": (math.degrees(v.p.guided_p) * 100.0, mavlink.MAV_PARAM_TYPE_REAL32),
            "AIRSPEED_CRUISE": (v.p.airspeed_m_s, mavlink.MAV_PARAM_TYPE_REAL32),
            "AIRSPEED_MIN": (v.p.min_airspeed_m_s, mavlink.MAV_PARAM_TYPE_INT16),
            "AIRSPEED_MAX": (v.p.max_airspeed_m_s, mavlink.MAV_PARAM_TYPE_INT16),
            "WP_LOITER_RAD": (v.p.loiter_radius_m, mavlink.MAV_PARAM_TYPE_INT16),
        }

    def base_mode(self) -> int:
        # ArduPlane GCS_MAVLINK_Plane::base_mode(): GUIDED_ENABLED | STABILIZE_ENABLED in the navigation
        # modes (GUIDED, LOITER, CIRCLE), STABILIZE_ENABLED in the stabilised ones (CRUISE, FBWA,
        # STABILIZE), MANUAL_INPUT_ENABLED except in MANUAL, SAFETY_ARMED, CUSTOM_MODE_ENABLED.
        if self.mode == "MANUAL":
            flags = F_MANUAL
        elif self.mode in ("GUIDED", "LOITER", "CIRCLE"):
            flags = F_GUIDED | F_STABILIZE | F_MANUAL
        else:
            flags = F_STABILIZE | F_MANUAL
        flags |= F_CUSTOM
        if self.armed:
            flags |= F_ARMED
        return flags

    def on_mode_entered(self, name: str) -> None:
        v: PlaneModel = self.vehicle
        self.heading_active = False
        self.last_attitude_t = None
        v.turn_efficiency = 1.0
        if name in ("GUIDED", "LOITER", "CIRCLE"):
            v.command_loiter()  # GUIDED starts by loitering about the current location
        else:
            v.command_hold_course()  # CRUISE / FBWA / STABILIZE / MANUAL (no stick input): wings level

    def on_step(self, t: float) -> None:
        v: PlaneModel = self.vehicle
        if (
            self.in_guided
            and self.last_attitude_t is not None
            and t - self.last_attitude_t >= self.ATTITUDE_TIMEOUT_S
        ):
            self.last_attitude_t = None
            v.turn_efficiency = 1.0
            if self.heading_active:
                v.mode = "course"
            else:
                v.command_loiter()
            self.ctx.log("SET_ATTITUDE_TARGET older than 3 s: back to guided navigation")

    def handle_vehicle_command(self, cmd: int, p: list[float], is_int: bool) -> int:
        v: PlaneModel = self.vehicle
        # MAV_CMD_GUIDED_CHANGE_HEADING (43002): ArduPlane handle_command_int_guided_slew_commands
        if cmd == mavlink.MAV_CMD_GUIDED_CHANGE_HEADING:
            if not self.in_guided:
                return FAILED  # "command is only valid in guided mode"
            heading_type = int(round(p[0]))
            if heading_type == 2:  # HEADING_TYPE_DEFAULT: release heading control (observed ACCEPTED)
                self.heading_active = False
                if self.last_attitude_t is None:
                    v.command_loiter()
                return ACCEPTED
            if p[1] < 0.0 or p[1] >= 360.0:
                return DENIED  # "don't accept packets outside of [0-360] degree range"
            if heading_type not in (0, 1):  # 0 course over ground, 1 heading (same thing without wind)
                return DENIED
            self.heading_active = True
            accel_limit = max(p[2], 0.05)  # target_heading_accel_limit = MAX(param3, 0.05)
            if self.last_attitude_t is None:
                v.command_course(math.radians(p[1]), accel_limit)
            else:
                v.course_sp, v.course_accel_limit = convert.wrap_pi(math.radians(p[1])), accel_limit
            return ACCEPTED
        if cmd in (mavlink.MAV_CMD_DO_CHANGE_SPEED, mavlink.MAV_CMD_GUIDED_CHANGE_SPEED):
            # DO_CHANGE_SPEED (178): p1 speed type (0 airspeed), p2 m/s; GUIDED_CHANGE_SPEED (43000): p2 m/s
            if cmd == mavlink.MAV_CMD_GUIDED_CHANGE_SPEED and not self.in_guided:
                return FAILED
            if p[1] > 0.0:
                v.command_airspeed(p[1])
            return ACCEPTED
        if cmd == mavlink.MAV_CMD_GUIDED_CHANGE_ALTITUDE:  # 43001: p7 target altitude (m, above home here)
            if not self.in_guided:
                return FAILED
            v.command_altitude(p[6])
            return ACCEPTED
        return UNSUPPORTED

    def handle_set_attitude_target(self, msg) -> list:
        # ArduPlane GCS_MAVLINK_Plane::handle_set_attitude_target: only in GUIDED, no ACK.
        if not self.in_guided:
            return []
        roll, yaw = convert.roll_yaw_from_quaternion(tuple(msg.q))
        v: PlaneModel = self.vehicle
        v.command_bank(roll)
        # Observed trap: ArduPlane feeds the quaternion's yaw to the rudder. A quaternion carrying a yaw
        # (e.g. the current heading) with the yaw-rate bit not ignored crosses the controls: 30 deg of
        # bank and almost no turn. Yaw 0, or type_mask 132, turns normally.
        crossed = (
            abs(yaw) > math.radians(1.0)
            and not msg.type_mask & mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
        )
        v.turn_efficiency = 0.1 if crossed else 1.0
        self.last_attitude_t = self.ctx.sim_time
        return []

    def handle_set_position_target_local_ned(self, msg) -> list:
        # ArduPlane uses only z of SET_POSITION_TARGET_LOCAL_NED, and only in MAV_FRAME_LOCAL_OFFSET_NED
        # (7); horizontal position and velocity are ignored (observed in SITL).
        if (
            self.in_guided
            and msg.coordinate_frame == mavlink.MAV_FRAME_LOCAL_OFFSET_NED
            and not msg.type_mask & 4
        ):
            self.vehicle.command_altitude(self.vehicle.up - msg.z)
        return []
