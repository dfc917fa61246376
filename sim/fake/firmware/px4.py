"""PX4 as the companion meets it: OFFBOARD (multicopter setpoints, fixed-wing attitude), the setpoint
stream it wants before OFFBOARD, the offboard-loss failsafe, bytewise integer parameters."""

from __future__ import annotations

from sim.fake import convert
from sim.fake.firmware.base import Firmware, FirmwareContext, FirmwareProfile
from sim.fake.wire import (
    ACCEPTED,
    F_ARMED,
    F_AUTO,
    F_CUSTOM,
    F_GUIDED,
    F_MANUAL,
    F_STABILIZE,
    MSG_EXTENDED_SYS_STATE,
    TEMPORARILY_REJECTED,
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

__all__ = ["PROFILE", "PX4Firmware", "px4_custom_mode"]


def px4_custom_mode(main_mode: int, sub_mode: int = 0) -> int:
    """PX4 custom_mode: main mode in bits 16-23, sub mode in bits 24-31 (PX4 px4_custom_mode.h)."""
    return (main_mode << 16) | (sub_mode << 24)


# PX4 main modes: px4_custom_mode.h (POSCTL 3, AUTO 4, OFFBOARD 6); HOLD = AUTO / AUTO_LOITER (sub 3).
# HEARTBEAT autopilot MAV_AUTOPILOT_PX4 (12), type MAV_TYPE_QUADROTOR (2); with a plane scenario
# MAV_TYPE_FIXED_WING (1), attitude offboard (:func:`sim.fake.firmware.profile_for`).
PROFILE = FirmwareProfile(
    "px4",
    mavlink.MAV_TYPE_QUADROTOR,
    mavlink.MAV_AUTOPILOT_PX4,
    "copter",
    {"POSCTL": px4_custom_mode(3), "OFFBOARD": px4_custom_mode(6), "HOLD": px4_custom_mode(4, 3)},
    "OFFBOARD",
    "HOLD",
    (1 << 24) | (15 << 16) | (0 << 8) | 0,
)


class PX4Firmware(Firmware):
    """PX4 OFFBOARD behaviour for the companion's messages.

    Multicopter (the ``px4`` profile with a copter scenario): velocity / position / acceleration
    setpoints by SET_POSITION_TARGET_LOCAL_NED. Fixed wing (a plane scenario): attitude offboard by
    SET_ATTITUDE_TARGET, the roll of the quaternion flown as the bank demand (PX4's fixed-wing
    attitude controller makes a coordinated turn; the quaternion's yaw is not fed to the rudder);
    HOLD loiters.
    """

    STREAM_GAP_S = 0.5  # the offboard stream must run above 2 Hz (PX4 offboard-mode documentation)
    STREAM_WARMUP_S = 1.0  # ... for about a second before OFFBOARD is accepted

    params_bytewise = True  # MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE

    def __init__(self, profile: FirmwareProfile, vehicle, ctx: FirmwareContext, run: RunConfig) -> None:
        self.fixed_wing = profile.frame == "plane"
        super().__init__(profile, vehicle, ctx, run)
        self.stream_since: float | None = None
        self.stream_last: float | None = None
        self.on_mode_entered(self.mode)

    def default_params(self) -> dict[str, tuple[float, int]]:
        p = self.vehicle.p
        # PX4 parameter names and defaults (PX4 parameter reference); COM_OF_LOSS_T is live.
        params = {
            "MAV_SYS_ID": (1, mavlink.MAV_PARAM_TYPE_INT32),
            "COM_OF_LOSS_T": (1.0, mavlink.MAV_PARAM_TYPE_REAL32),  # s, offboard loss timeout
            "COM_OBL_RC_ACT": (0, mavlink.MAV_PARAM_TYPE_INT32),  # 0: position mode (Hold without RC)
        }
        if self.fixed_wing:
            params.update(
                {
                    "FW_R_LIM": (p.roll_limit_deg, mavlink.MAV_PARAM_TYPE_REAL32),  # deg, roll limit
                    "FW_AIRSPD_TRIM": (p.airspeed_m_s, mavlink.MAV_PARAM_TYPE_REAL32),  # m/s
                    "NAV_LOITER_RAD": (p.loiter_radius_m, mavlink.MAV_PARAM_TYPE_REAL32),  # m
                }
            )
        else:
            params.update(
                {
                    "MPC_ACC_HOR": (p.accel_limit_m_s2, mavlink.MAV_PARAM_TYPE_REAL32),  # m/s^2
                    "MPC_XY_VEL_MAX": (p.max_speed_m_s, mavlink.MAV_PARAM_TYPE_REAL32),  # m/s
                    "MPC_JERK_AUTO": (p.jerk_limit_m_s3, mavlink.MAV_PARAM_TYPE_REAL32),  # m/s^3
                }
            )
        return params

    def base_mode(self) -> int:
        # PX4 get_mavlink_navigation_mode(): CUSTOM_MODE_ENABLED, SAFETY_ARMED; auto modes (HOLD) add
        # AUTO | GUIDED | STABILIZE. OFFBOARD: base_mode 145 (armed, custom, stabilize) as PX4 main SITL
        # reports it; POSCTL: MANUAL_INPUT | STABILIZE | GUIDED.
        flags = F_CUSTOM | (F_ARMED if self.armed else 0)
        if self.mode == "HOLD":
            flags |= F_AUTO | F_GUIDED | F_STABILIZE
        elif self.mode == "OFFBOARD":
            flags |= F_STABILIZE
        else:
            flags |= F_MANUAL | F_STABILIZE | F_GUIDED
        return flags

    @property
    def offboard_available(self) -> bool:
        t = self.ctx.sim_time
        return (
            self.stream_last is not None
            and self.stream_since is not None
            and t - self.stream_last <= self.STREAM_GAP_S
            and t - self.stream_since >= self.STREAM_WARMUP_S
        )

    def request_mode(self, custom_mode: int, sub_mode: int | None = None) -> int:
        # DO_SET_MODE p2 = main mode, p3 = sub mode. Commander::handle_command: a refused transition is
        # answered MAV_RESULT_TEMPORARILY_REJECTED.
        main = custom_mode & 0xFF
        name = self.mode_name(px4_custom_mode(main, int(sub_mode or 0) & 0xFF)) or self.mode_name(
            px4_custom_mode(main)
        )
        if name is None or name == "POSCTL":
            # no RC / manual control in this simulation: modes that need it are refused
            self.ctx.statustext(
                mavlink.MAV_SEVERITY_CRITICAL, "Switching to this mode is currently not possible"
            )
            return TEMPORARILY_REJECTED
        if name == "OFFBOARD" and not self.offboard_available:
            self.ctx.statustext(
                mavlink.MAV_SEVERITY_CRITICAL, "Switching to Offboard is currently not possible"
            )
            return TEMPORARILY_REJECTED
        self.enter_mode(name, "command")
        return ACCEPTED

    def pilot_may_select(self, name: str) -> bool:
        if name == self.profile.guided_mode and not self.offboard_available:
            self.ctx.log("pilot asked for OFFBOARD without a setpoint stream: refused")
            return False
        return True

    def set_mode_message(self, base_mode: int, custom_mode: int) -> tuple[int, int]:
        # PX4 reads SET_MODE's custom_mode as main mode (bits 16-23) and sub mode (bits 24-31) and answers
        # with the COMMAND_ACK of MAV_CMD_DO_SET_MODE.
        result = (
            self.request_mode((custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF)
            if base_mode & F_CUSTOM
            else UNSUPPORTED
        )
        return mavlink.MAV_CMD_DO_SET_MODE, result

    def own_streams(self, run: RunConfig) -> dict[int, float]:
        # PX4's mavlink module streams EXTENDED_SYS_STATE (landed state) on every link; MAVSDK's
        # telemetry asks for it at 1 Hz (SET_MESSAGE_INTERVAL 245) as soon as it finds the autopilot.
        return {MSG_EXTENDED_SYS_STATE: 1.0}

    def on_mode_entered(self, name: str) -> None:
        v = self.vehicle
        if self.fixed_wing:
            v.command_loiter()  # HOLD loiters about the current position; OFFBOARD waits for a setpoint
            return
        v.command_hold()
        v.command_yaw_hold()

    def on_step(self, t: float) -> None:
        if self.in_guided and (
            self.stream_last is None or t - self.stream_last > self.param("COM_OF_LOSS_T")
        ):
            # Offboard loss after COM_OF_LOSS_T: failsafe action COM_OBL_RC_ACT (0 = position mode,
            # which without RC falls back to Hold).
            self.ctx.statustext(mavlink.MAV_SEVERITY_CRITICAL, "Failsafe activated: offboard control lost")
            self.enter_mode("HOLD", "offboard loss failsafe")

    def _note_stream(self) -> None:
        t = self.ctx.sim_time
        if self.stream_last is None or t - self.stream_last > self.STREAM_GAP_S:
            self.stream_since = t
        self.stream_last = t

    def handle_vehicle_command(self, cmd: int, p: list[float], is_int: bool) -> int:
        if cmd == mavlink.MAV_CMD_DO_CHANGE_SPEED:
            return ACCEPTED
        return UNSUPPORTED

    def handle_set_position_target_local_ned(self, msg) -> list:
        # PX4 MavlinkReceiver::handle_message_set_position_target_local_ned: frames LOCAL_NED (1) and
        # BODY_NED (8) only; every valid message feeds the offboard signal, flown only in OFFBOARD.
        frame = msg.coordinate_frame
        if frame not in (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_NED):
            self.ctx.statustext(
                mavlink.MAV_SEVERITY_CRITICAL, f"SET_POSITION_TARGET_LOCAL_NED: frame {frame} unsupported"
            )
            return []
        mask = msg.type_mask
        has_pos = (mask & TM_POS) != TM_POS
        has_vel = (mask & TM_VEL) != TM_VEL
        has_acc = (mask & TM_ACC) != TM_ACC
        if has_acc and mask & TM_FORCE:
            self.ctx.statustext(
                mavlink.MAV_SEVERITY_CRITICAL, "SET_POSITION_TARGET_LOCAL_NED force not supported"
            )
            return []
        if not (has_pos or has_vel or has_acc):
            return []
        self._note_stream()
        if not self.in_guided or self.fixed_wing:
            return []  # fixed-wing position/velocity offboard is not simulated (attitude offboard is)
        v: CopterModel = self.vehicle
        vn, ve = self.setpoint_frame_to_ned(frame, msg.vx, msg.vy)
        an, ae = self.setpoint_frame_to_ned(frame, msg.afx, msg.afy) if has_acc else (0.0, 0.0)
        if has_vel:
            vd = None if mask & 32 else msg.vz
            if has_pos:
                pn, pe = self.setpoint_frame_to_ned(frame, msg.x, msg.y)
                vn += v.p.pos_p_per_s * (pn - v.north)
                ve += v.p.pos_p_per_s * (pe - v.east)
            v.command_velocity(vn, ve, vd, an, ae)
        elif has_pos:
            pn, pe = self.setpoint_frame_to_ned(frame, msg.x, msg.y)
            v.command_position(pn, pe, None if mask & 4 else -msg.z)
        else:
            v.command_velocity(v.vn + 0.1 * an, v.ve + 0.1 * ae, None, an, ae)
        if not mask & TM_YAW:
            v.command_yaw(msg.yaw)
        elif not mask & TM_YAW_RATE:
            v.command_yaw_rate(msg.yaw_rate)
        elif v.yaw_mode == "rate":
            v.command_yaw_hold()
        return []

    def handle_set_attitude_target(self, msg) -> list:
        # PX4 MavlinkReceiver::handle_message_set_attitude_target: an attitude setpoint feeds the offboard
        # signal; the attitude is used unless ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE (128) is set.
        # The multicopter model does not fly attitude setpoints; the fixed-wing one flies the roll.
        self._note_stream()
        if (
            self.fixed_wing
            and self.in_guided
            and not msg.type_mask & mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
        ):
            roll, _ = convert.roll_yaw_from_quaternion(tuple(msg.q))
            self.vehicle.command_bank(roll)
        return []
