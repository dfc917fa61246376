"""ArduCopter 4.x as the companion meets it: GUIDED velocity / acceleration / position setpoints,
GUID_TIMEOUT, the start-up trap, the POSITION_TARGET_LOCAL_NED echo."""

from __future__ import annotations

import math

from sim.fake.firmware.base import ArduPilotFirmware, FirmwareContext, FirmwareProfile
from sim.fake.wire import (
    ACCEPTED,
    ENCODER,
    F_ARMED,
    F_CUSTOM,
    F_GUIDED,
    F_MANUAL,
    F_STABILIZE,
    TM_ACC,
    TM_FORCE,
    TM_POS,
    TM_VEL,
    TM_YAW,
    TM_YAW_RATE,
    UNSUPPORTED,
    mavlink,
)
from sim.scenario import RunConfig
from sim.vehicles import CopterModel

__all__ = ["PROFILE", "ArduCopterFirmware"]

# ArduCopter mode numbers: ArduCopter/mode.h enum Mode::Number (STABILIZE 0, ALT_HOLD 2, GUIDED 4,
# LOITER 5, POSHOLD 16, BRAKE 17). HEARTBEAT type MAV_TYPE_QUADROTOR (2), autopilot
# MAV_AUTOPILOT_ARDUPILOTMEGA (3).
PROFILE = FirmwareProfile(
    "arducopter",
    mavlink.MAV_TYPE_QUADROTOR,
    mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
    "copter",
    {"STABILIZE": 0, "ALT_HOLD": 2, "GUIDED": 4, "LOITER": 5, "POSHOLD": 16, "BRAKE": 17},
    "GUIDED",
    "LOITER",
    (4 << 24) | (6 << 16) | (0 << 8) | 255,
)


class ArduCopterFirmware(ArduPilotFirmware):
    """ArduCopter 4.x GUIDED behaviour for the companion's messages."""

    def __init__(self, profile: FirmwareProfile, vehicle: CopterModel, ctx: FirmwareContext,
                 run: RunConfig) -> None:
        super().__init__(profile, vehicle, ctx, run)
        self.ekf_ready_s = run.ekf_ready_s
        self.last_setpoint_t: float | None = None
        self.setpoint_kind: str | None = None  # "velaccel" | "accel" | "pos" | "posvelaccel"
        self.timed_out = False
        self.initialised = run.ekf_ready_s <= 0.0
        self.changed_during_init = False
        self.vehicle.command_hold()
        self.vehicle.command_yaw_hold()

    def default_params(self) -> dict[str, tuple[float, int]]:
        v: CopterModel = self.vehicle
        # Parameters a ground station lists (names and defaults from the ArduCopter parameter docs);
        # GUID_TIMEOUT is live: PARAM_SET changes the timeout the fake applies.
        return {
            "SYSID_THISMAV": (1.0, mavlink.MAV_PARAM_TYPE_INT16),
            "GUID_TIMEOUT": (3.0, mavlink.MAV_PARAM_TYPE_REAL32),  # s, guided setpoint timeout
            "ANGLE_MAX": (3000.0, mavlink.MAV_PARAM_TYPE_INT16),  # cdeg
            "WPNAV_ACCEL": (250.0, mavlink.MAV_PARAM_TYPE_REAL32),  # cm/s^2
            "LOIT_SPEED": (v.p.hold_speed_m_s * 100.0, mavlink.MAV_PARAM_TYPE_REAL32),  # cm/s
            "PSC_JERK_NE": (v.p.jerk_limit_m_s3, mavlink.MAV_PARAM_TYPE_REAL32),  # m/s^3 (0 here = off)
            "PSC_POSXY_P": (v.p.pos_p_per_s, mavlink.MAV_PARAM_TYPE_REAL32),
            "FS_GCS_ENABLE": (0.0, mavlink.MAV_PARAM_TYPE_INT8),
        }

    def base_mode(self) -> int:
        # ArduCopter GCS_MAVLINK_Copter::base_mode(): STABILIZE_ENABLED always, GUIDED_ENABLED when the
        # position controller is active (every mode simulated here except STABILIZE / ALT_HOLD),
        # MANUAL_INPUT_ENABLED, SAFETY_ARMED when armed, CUSTOM_MODE_ENABLED.
        flags = F_STABILIZE | F_MANUAL | F_CUSTOM
        if self.mode not in ("STABILIZE", "ALT_HOLD"):
            flags |= F_GUIDED
        if self.armed:
            flags |= F_ARMED
        return flags

    def mode_requested(self, name: str) -> None:
        if not self.initialised:
            self.changed_during_init = True

    def on_mode_entered(self, name: str) -> None:
        v: CopterModel = self.vehicle
        self.setpoint_kind = None
        self.last_setpoint_t = None
        self.timed_out = False
        # GUIDED starts by holding the stopping point (ModeGuided::init -> pos_control_start); the other
        # simulated modes hold position too (LOITER/BRAKE/POSHOLD without stick input).
        v.command_hold()
        v.command_yaw_hold()

    def on_step(self, t: float) -> None:
        ready_s = self.ekf_ready_s
        if not self.initialised and t >= ready_s:
            self.initialised = True
            self.ctx.statustext(mavlink.MAV_SEVERITY_INFO, "EKF3 IMU0 is using GPS")
            if self.changed_during_init:
                # Start-up trap (observed in ArduCopter SITL): a mode accepted during initialisation is
                # replaced by STABILIZE when initialisation completes.
                self.enter_mode("STABILIZE", "initialisation complete")
        if (
            self.in_guided
            and self.setpoint_kind in ("velaccel", "accel")
            and not self.timed_out
            and self.last_setpoint_t is not None
            and t - self.last_setpoint_t > self.param("GUID_TIMEOUT")
        ):
            # ModeGuided::velaccel_control_run: after GUID_TIMEOUT (3 s default) without an update the
            # velocity and acceleration targets are zeroed and a yaw-rate target set to 0; the velocity
            # shaping brings the vehicle to a stop at the configured acceleration.
            self.timed_out = True
            v: CopterModel = self.vehicle
            v.command_brake()
            if v.yaw_mode == "rate":
                v.command_yaw_rate(0.0)
            self.ctx.log(f"GUID_TIMEOUT: no setpoint for {t - self.last_setpoint_t:.2f} s, stopping")

    def handle_vehicle_command(self, cmd: int, p: list[float], is_int: bool) -> int:
        if cmd == mavlink.MAV_CMD_DO_CHANGE_SPEED:  # 178: accepted (sets WPNAV speed; no effect on velocity)
            return ACCEPTED
        if cmd == mavlink.MAV_CMD_CONDITION_YAW:  # 115: p1 angle deg, p2 rate, p3 direction, p4 relative
            if self.in_guided:
                target = math.radians(p[0])
                if p[3] > 0.5:
                    target = self.vehicle.yaw + (target if p[2] >= 0 else -target)
                self.vehicle.command_yaw(target)
            return ACCEPTED
        if cmd == mavlink.MAV_CMD_GUIDED_CHANGE_HEADING:  # 43002: a plane command, not handled by Copter
            return UNSUPPORTED
        return UNSUPPORTED

    def handle_set_position_target_local_ned(self, msg) -> list:
        # ArduCopter GCS_MAVLINK_Copter::handle_message_set_position_target_local_ned.
        if not self.in_guided or not self.initialised:
            return []  # "exit if vehicle is not in Guided mode"
        v: CopterModel = self.vehicle
        frame = msg.coordinate_frame
        if frame not in (
            mavlink.MAV_FRAME_LOCAL_NED,
            mavlink.MAV_FRAME_LOCAL_OFFSET_NED,
            mavlink.MAV_FRAME_BODY_NED,
            mavlink.MAV_FRAME_BODY_OFFSET_NED,
        ):
            # unsupported frame (e.g. 4, LOCAL_ENU): "input is not valid so stop" -> mode_guided.init(true):
            # the position controller brings the vehicle to its stopping point at the configured
            # acceleration (observed: the copter stops and holds), as after GUID_TIMEOUT.
            self.on_mode_entered(self.mode)
            v.command_brake()
            return []
        mask = msg.type_mask
        pos_ignore = bool(mask & TM_POS)
        vel_ignore = bool(mask & TM_VEL)
        acc_ignore = bool(mask & TM_ACC)
        if mask & TM_FORCE and not acc_ignore:
            return []  # force inputs are not supported
        yaw_used = not mask & TM_YAW
        rate_used = not mask & TM_YAW_RATE
        vn, ve = self.setpoint_frame_to_ned(frame, msg.vx, msg.vy)
        an, ae = self.setpoint_frame_to_ned(frame, msg.afx, msg.afy) if not acc_ignore else (0.0, 0.0)
        if not pos_ignore:
            pn, pe = self.setpoint_frame_to_ned(frame, msg.x, msg.y)
            pd = msg.z
            if frame != mavlink.MAV_FRAME_LOCAL_NED:
                pn, pe, pd = pn + v.north, pe + v.east, pd - v.up
        if not pos_ignore and vel_ignore and acc_ignore:
            kind, echo = "pos", TM_VEL | TM_ACC | TM_YAW | TM_YAW_RATE  # 3576
            v.command_position(pn, pe, -pd)
        elif pos_ignore and not vel_ignore:
            kind, echo = "velaccel", TM_POS | TM_YAW | TM_YAW_RATE  # 3079
            v.command_velocity(vn, ve, msg.vz, an, ae)
        elif pos_ignore and vel_ignore and not acc_ignore:
            kind, echo = "accel", TM_POS | TM_VEL | TM_YAW | TM_YAW_RATE  # 3135
            # acceleration only: velocity target integrates the acceleration (ModeGuided::accel_control_run)
            v.command_velocity(v.vn + an * 0.1, v.ve + ae * 0.1, None, an, ae)
        elif not pos_ignore and not vel_ignore:
            kind, echo = "posvelaccel", TM_YAW | TM_YAW_RATE  # 3072
            v.command_velocity(
                vn + v.p.pos_p_per_s * (pn - v.north), ve + v.p.pos_p_per_s * (pe - v.east), msg.vz, an, ae
            )
        else:
            self.on_mode_entered(self.mode)  # "input is not valid so stop"
            return []
        if yaw_used:
            yaw = msg.yaw + (
                v.yaw if frame in (mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED) else 0.0
            )
            v.command_yaw(yaw)
        elif rate_used:
            v.command_yaw_rate(msg.yaw_rate)
        self.setpoint_kind = kind
        self.last_setpoint_t = self.ctx.sim_time
        self.timed_out = False
        # Accepted setpoints are not ACKed; the target is reported back as POSITION_TARGET_LOCAL_NED
        # (GCS_MAVLINK_Copter::send_position_target_local_ned: type_mask per guided submode).
        tgt_pos = (v.hold_n, v.hold_e, -v.hold_up) if kind == "pos" else (0.0, 0.0, 0.0)
        tgt_vel = (vn, ve, msg.vz) if kind in ("velaccel", "posvelaccel") else (0.0, 0.0, 0.0)
        return [
            ENCODER.position_target_local_ned_encode(
                self.ctx.time_boot_ms,
                mavlink.MAV_FRAME_LOCAL_NED,
                echo,
                *tgt_pos,
                *tgt_vel,
                an,
                ae,
                msg.afz if not acc_ignore else 0.0,
                0.0,
                0.0,
            )
        ]
