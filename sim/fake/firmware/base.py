"""What the three firmwares have in common: identity, mode logic, the generic commands, the hooks.

A firmware is given its vehicle model and a :class:`FirmwareContext` (the simulated clock, the event log,
the STATUSTEXT queue) and touches nothing else: command handlers return the MAV_RESULT, setpoint
handlers return the messages to send back on the link the setpoint came in on (ArduCopter's
POSITION_TARGET_LOCAL_NED echo), and the core sends them. What differs between firmwares and is not a
handler is declared here as a hook with a default (:meth:`Firmware.pilot_may_select`,
:meth:`Firmware.set_mode_message`, :meth:`Firmware.own_streams`, :attr:`Firmware.params_bytewise`,
:attr:`Firmware.honours_request_data_stream`); :class:`ArduPilotFirmware` holds what ArduCopter and
ArduPlane share.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

from sim.fake.params import Parameters
from sim.fake.wire import (
    ACCEPTED,
    F_CUSTOM,
    FAILED,
    FORCE_DISARM_MAGIC,
    MSG_EKF_STATUS_REPORT,
    UNSUPPORTED,
    mavlink,
)
from sim.scenario import RunConfig

__all__ = ["FirmwareProfile", "FirmwareContext", "Firmware", "ArduPilotFirmware"]


@dataclass(frozen=True)
class FirmwareProfile:
    """Identity of one firmware as it appears in HEARTBEAT and AUTOPILOT_VERSION."""

    name: str
    mav_type: int
    autopilot: int
    frame: str  # vehicle model: "copter" or "plane"
    modes: dict  # mode name -> custom_mode
    guided_mode: str  # mode in which external setpoints are flown
    cruise_mode: str  # non-guided mode the vehicle starts in
    flight_sw_version: int  # AUTOPILOT_VERSION.flight_sw_version (major<<24 | minor<<16 | patch<<8 | type)


class FirmwareContext(Protocol):
    """What a firmware sees of the autopilot around it."""

    @property
    def sim_time(self) -> float: ...

    @property
    def time_boot_ms(self) -> int: ...

    def log(self, text: str) -> None: ...

    def statustext(self, severity: int, text: str) -> None:
        """Queue a STATUSTEXT for every link; it goes out with the next step."""


class Firmware:
    """Mode logic, command handling and setpoint handling common to the three profiles."""

    #: PX4 encodes integer parameters bytewise in PARAM_VALUE's float field; ArduPilot casts them.
    params_bytewise = False
    #: ArduPilot honours REQUEST_DATA_STREAM (MAVProxy uses it); PX4 ignores it.
    honours_request_data_stream = False

    def __init__(self, profile: FirmwareProfile, vehicle, ctx: FirmwareContext, run: RunConfig) -> None:
        self.profile = profile
        self.vehicle = vehicle
        self.ctx = ctx
        self.armed = True
        self.mode = self.profile.cruise_mode
        self.params = Parameters(self.default_params(), bytewise_int32=self.params_bytewise)

    def default_params(self) -> dict[str, tuple[float, int]]:
        """name -> (value, MAV_PARAM_TYPE) as a ground station lists them."""
        return {}

    # ----- modes -----
    @property
    def custom_mode(self) -> int:
        return self.profile.modes[self.mode]

    def mode_name(self, custom_mode: int) -> str | None:
        for name, number in self.profile.modes.items():
            if number == custom_mode:
                return name
        return None

    @property
    def in_guided(self) -> bool:
        return self.mode == self.profile.guided_mode

    def enter_mode(self, name: str, reason: str) -> None:
        if name != self.mode:
            self.ctx.log(f"mode {self.mode} -> {name} ({reason})")
        self.mode = name
        self.on_mode_entered(name)

    def on_mode_entered(self, name: str) -> None:  # pragma: no cover - overridden
        raise NotImplementedError

    def request_mode(self, custom_mode: int, sub_mode: int | None = None) -> int:
        raise NotImplementedError

    def pilot_may_select(self, name: str) -> bool:
        """Whether a pilot's switch to mode ``name`` (scenario faults.pilot_mode_s) takes effect."""
        return True

    def set_mode_message(self, base_mode: int, custom_mode: int) -> tuple[int, int]:
        """SET_MODE: (the command id its COMMAND_ACK carries, the result)."""
        raise NotImplementedError

    def base_mode(self) -> int:
        raise NotImplementedError

    def system_status(self) -> int:
        return mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY

    def param(self, name: str) -> float:
        return self.params.value(name)

    # ----- telemetry -----
    def own_streams(self, run: RunConfig) -> dict[int, float]:
        """Streams (msg id -> Hz of simulated time) this firmware adds to the common telemetry of a link."""
        return {}

    # ----- per-step firmware logic -----
    def on_step(self, t: float) -> None:
        pass

    # ----- commands -----
    def handle_command(self, cmd: int, p: list[float], is_int: bool) -> int:
        """MAV_RESULT of a command the core does not answer itself (telemetry requests)."""
        if cmd == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:  # 400: p1 1 arm / 0 disarm, p2 21196 force
            return self.arm_disarm(p[0] > 0.5, int(round(p[1])) == FORCE_DISARM_MAGIC)
        if cmd == mavlink.MAV_CMD_DO_SET_MODE:  # 176: p1 base mode flags, p2 custom (main) mode, p3 sub mode
            if not int(p[0]) & F_CUSTOM:
                return UNSUPPORTED
            return self.request_mode(int(p[1]), int(p[2]))
        if cmd == mavlink.MAV_CMD_NAV_TAKEOFF:  # 22: the vehicle is already flying
            return FAILED
        return self.handle_vehicle_command(cmd, p, is_int)

    def handle_vehicle_command(self, cmd: int, p: list[float], is_int: bool) -> int:
        return UNSUPPORTED  # ArduPilot and PX4 answer unknown commands with MAV_RESULT_UNSUPPORTED

    def arm_disarm(self, arm: bool, force: bool) -> int:
        if arm:
            self.armed = True
            return ACCEPTED
        if not force:
            # Both firmwares refuse to disarm a flying vehicle unless forced (ArduPilot AP_Arming,
            # PX4 Commander "Disarming denied: not landed").
            self.ctx.statustext(mavlink.MAV_SEVERITY_CRITICAL, "Disarm: vehicle is flying")
            return FAILED
        self.armed = False
        return ACCEPTED

    # ----- setpoints: each returns the messages to send back on the arriving link -----
    def handle_set_position_target_local_ned(self, msg) -> list:
        return []

    def handle_set_attitude_target(self, msg) -> list:
        return []

    def setpoint_frame_to_ned(self, frame: int, x: float, y: float) -> tuple[float, float]:
        """Rotate a body-frame (forward/right) vector to north/east by the current yaw."""
        if frame in (mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED):
            c, s = math.cos(self.vehicle.yaw), math.sin(self.vehicle.yaw)
            return x * c - y * s, x * s + y * c
        return x, y


class ArduPilotFirmware(Firmware):
    """What ArduCopter and ArduPlane share beyond the base: SET_MODE, EKF_STATUS_REPORT, data streams."""

    honours_request_data_stream = True

    def request_mode(self, custom_mode: int, sub_mode: int | None = None) -> int:
        name = self.mode_name(custom_mode)
        if name is None:
            return FAILED  # AP_Vehicle::set_mode fails for a mode that does not exist: MAV_RESULT_FAILED
        self.mode_requested(name)
        self.enter_mode(name, "GCS command")
        return ACCEPTED

    def mode_requested(self, name: str) -> None:
        """A ground station's request for mode ``name`` (which exists) is about to be granted."""

    def set_mode_message(self, base_mode: int, custom_mode: int) -> tuple[int, int]:
        result = self.request_mode(custom_mode) if base_mode & F_CUSTOM else UNSUPPORTED
        # GCS_MAVLINK::handle_set_mode answers with a COMMAND_ACK whose command is the message id (11)
        return mavlink.MAVLINK_MSG_ID_SET_MODE, result

    def own_streams(self, run: RunConfig) -> dict[int, float]:
        return {MSG_EKF_STATUS_REPORT: run.status_rate_hz}
