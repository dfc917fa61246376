"""Telemetry of the fake autopilot: the messages that report the vehicle, and their streams per link.

Every link has its own :class:`Streams` (message id -> interval and next due time, in simulated
seconds), started from :meth:`Telemetry.default_streams` when a peer appears and changed by
MAV_CMD_SET_MESSAGE_INTERVAL and, on ArduPilot, REQUEST_DATA_STREAM.
"""

from __future__ import annotations

from companion.mavlink.geodesy import GeodeticPoint, LocalFrame
from sim.fake import convert
from sim.fake.firmware.base import Firmware, FirmwareProfile
from sim.fake.wire import (
    ACCEPTED,
    DENIED,
    ENCODER,
    FAILED,
    MSG_ATTITUDE,
    MSG_AUTOPILOT_VERSION,
    MSG_EKF_STATUS_REPORT,
    MSG_EXTENDED_SYS_STATE,
    MSG_GLOBAL_POSITION_INT,
    MSG_GPS_RAW_INT,
    MSG_HEARTBEAT,
    MSG_HOME_POSITION,
    MSG_LOCAL_POSITION_NED,
    MSG_SYS_STATUS,
    mavlink,
)
from sim.scenario import RunConfig

__all__ = ["STREAMABLE", "Streams", "Telemetry"]

# Messages MAV_CMD_GET_MESSAGE_INTERVAL knows of (the firmware's own status message included, whichever
# firmware); MAV_CMD_SET_MESSAGE_INTERVAL accepts the common ones and the firmware's own.
STREAMABLE = (
    MSG_HEARTBEAT,
    MSG_SYS_STATUS,
    MSG_GPS_RAW_INT,
    MSG_ATTITUDE,
    MSG_LOCAL_POSITION_NED,
    MSG_GLOBAL_POSITION_INT,
    MSG_EKF_STATUS_REPORT,
    MSG_HOME_POSITION,
    MSG_EXTENDED_SYS_STATE,
)
_COMMON_STREAMABLE = frozenset(STREAMABLE) - {MSG_EKF_STATUS_REPORT, MSG_EXTENDED_SYS_STATE}

# MAV_DATA_STREAM groups per ArduPilot's GCS_MAVLINK stream table: EXTENDED_STATUS (2) SYS_STATUS,
# GPS_RAW_INT, EKF_STATUS_REPORT; POSITION (6) GLOBAL_POSITION_INT, LOCAL_POSITION_NED; EXTRA1 (10)
# ATTITUDE; ALL (0) every group.
_DATA_STREAM_GROUPS = {
    2: (MSG_SYS_STATUS, MSG_GPS_RAW_INT, MSG_EKF_STATUS_REPORT),
    6: (MSG_GLOBAL_POSITION_INT, MSG_LOCAL_POSITION_NED),
    10: (MSG_ATTITUDE,),
}


class Streams:
    """The telemetry streams of one link: message id -> [interval_s, next_due_s], in the order they began."""

    def __init__(self) -> None:
        self.schedule: dict[int, list[float]] = {}

    def reset(self, rates_hz: dict[int, float], t: float) -> None:
        """Start every stream of ``rates_hz`` (positive rates only) at simulated time ``t``."""
        self.schedule = {mid: [1.0 / hz, t] for mid, hz in rates_hz.items() if hz > 0}

    def set(self, msg_id: int, interval_s: float, t: float) -> None:
        self.schedule[msg_id] = [interval_s, t]

    def stop(self, msg_id: int) -> None:
        self.schedule.pop(msg_id, None)

    def interval_s(self, msg_id: int) -> float | None:
        sched = self.schedule.get(msg_id)
        return None if sched is None else sched[0]

    def due(self, t: float) -> list[int]:
        """The streams due at ``t``, each then scheduled one interval on (or from ``t`` if that is past)."""
        out = []
        for msg_id, sched in self.schedule.items():
            if t + 1e-9 >= sched[1]:
                out.append(msg_id)
                sched[1] += sched[0]
                if sched[1] < t:
                    sched[1] = t + sched[0]
        return out


class Telemetry:
    """The messages reporting the vehicle, and the stream requests of a ground station or companion."""

    def __init__(
        self, profile: FirmwareProfile, firmware: Firmware, vehicle, frame: LocalFrame, origin: GeodeticPoint,
        run: RunConfig, step_s: float,
    ) -> None:
        self.profile = profile
        self.firmware = firmware
        self.vehicle = vehicle
        self.frame = frame
        self.origin = origin
        self.run = run
        self.ekf_ready_s = run.ekf_ready_s
        self.step_s = step_s

    def default_streams(self) -> dict[int, float]:
        """Default stream rates (Hz of simulated time) per message id for a new link."""
        r = self.run
        streams = {
            MSG_HEARTBEAT: 1.0,  # 1 Hz: MAVLink heartbeat microservice
            MSG_GLOBAL_POSITION_INT: r.position_rate_hz,
            MSG_LOCAL_POSITION_NED: r.position_rate_hz,
            MSG_ATTITUDE: r.attitude_rate_hz,
            MSG_SYS_STATUS: r.status_rate_hz,
            MSG_GPS_RAW_INT: r.status_rate_hz,
        }
        streams.update(self.firmware.own_streams(r))
        return streams

    def set_message_interval(self, streams: Streams, msg_id: int, interval_us: float, t: float) -> int:
        """MAV_CMD_SET_MESSAGE_INTERVAL: -1 stops the stream, 0 restores its default rate."""
        if msg_id not in _COMMON_STREAMABLE and msg_id not in self.firmware.own_streams(self.run):
            return FAILED
        if interval_us == -1:
            streams.stop(msg_id)
            return ACCEPTED
        if interval_us == 0:
            hz = self.default_streams().get(msg_id, 0.0)
            if hz > 0:
                streams.set(msg_id, 1.0 / hz, t)
            else:
                streams.stop(msg_id)
            return ACCEPTED
        if interval_us < 0:
            return DENIED
        streams.set(msg_id, max(interval_us * 1e-6, self.step_s), t)  # no faster than the simulation step
        return ACCEPTED

    def message_interval(self, streams: Streams, msg_id: int):
        """MESSAGE_INTERVAL answering MAV_CMD_GET_MESSAGE_INTERVAL (0: not available, -1: disabled)."""
        interval = streams.interval_s(msg_id)
        if msg_id not in STREAMABLE:
            interval_us = 0
        elif interval is not None:
            interval_us = int(round(interval * 1e6))
        else:
            interval_us = -1
        return ENCODER.message_interval_encode(msg_id, interval_us)

    def request_data_stream(self, streams: Streams, msg, t: float) -> None:
        """REQUEST_DATA_STREAM, honoured by ArduPilot only."""
        if not self.firmware.honours_request_data_stream:
            return
        ids = (
            [i for g in _DATA_STREAM_GROUPS.values() for i in g]
            if msg.req_stream_id == 0
            else _DATA_STREAM_GROUPS.get(msg.req_stream_id, ())
        )
        for mid in ids:
            if msg.start_stop and msg.req_message_rate > 0:
                streams.set(mid, 1.0 / msg.req_message_rate, t)
            elif not msg.start_stop:
                streams.stop(mid)

    def message(self, msg_id: int, t: float):
        """The message ``msg_id`` reporting the vehicle at simulated time ``t``; None if not one of these."""
        v = self.vehicle
        fw = self.firmware
        t_ms = convert.boot_ms(t)
        mav = ENCODER
        ekf_ready = t >= self.ekf_ready_s
        if msg_id == MSG_HEARTBEAT:
            return mav.heartbeat_encode(
                self.profile.mav_type,
                self.profile.autopilot,
                fw.base_mode(),
                fw.custom_mode,
                fw.system_status(),
            )
        if msg_id in (MSG_GLOBAL_POSITION_INT, MSG_GPS_RAW_INT):
            geo = self.frame.to_geodetic(v.east, v.north, v.up)
            lat, lon = convert.deg_e7(geo.lat_deg), convert.deg_e7(geo.lon_deg)
            if msg_id == MSG_GLOBAL_POSITION_INT:
                return mav.global_position_int_encode(
                    t_ms,
                    lat,
                    lon,
                    convert.mm(geo.alt_m),
                    convert.mm(v.up),
                    convert.cm_s(v.vn),
                    convert.cm_s(v.ve),
                    convert.cm_s(-v.vu),
                    convert.heading_cdeg(v.yaw),
                )
            # GPS_RAW_INT: fix_type 3 (GPS_FIX_TYPE_3D_FIX), 10 satellites, eph/epv in cm
            return mav.gps_raw_int_encode(
                int(t * 1e6),
                mavlink.GPS_FIX_TYPE_3D_FIX,
                lat,
                lon,
                convert.mm(geo.alt_m),
                121,
                200,
                min(convert.cm_s(v.ground_speed_m_s), 65534),
                convert.heading_cdeg(v.course_ned_rad),
                10,
            )
        if msg_id == MSG_LOCAL_POSITION_NED:
            return mav.local_position_ned_encode(t_ms, v.north, v.east, -v.up, v.vn, v.ve, -v.vu)
        if msg_id == MSG_ATTITUDE:
            roll, pitch = v.attitude
            roll_rate = getattr(v, "bank_rate", 0.0)
            return mav.attitude_encode(t_ms, roll, pitch, convert.wrap_pi(v.yaw), roll_rate, 0.0, v.yaw_rate)
        if msg_id == MSG_SYS_STATUS:
            # sensors: 3D gyro, accel, mag, abs pressure, GPS, rate/attitude/position control, motors,
            # AHRS (healthy once the EKF is ready). Battery: 12.6 V, 100 %.
            sensors = (
                mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
                | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
                | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
                | mavlink.MAV_SYS_STATUS_SENSOR_GPS
                | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
                | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
                | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
                | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
                | mavlink.MAV_SYS_STATUS_AHRS
            )
            health = sensors if ekf_ready else sensors & ~mavlink.MAV_SYS_STATUS_AHRS
            # ArduPilot reports the geofence healthy when no fence is present or breached; ground
            # stations (MAVProxy's fence module) read a missing bit as a breach.
            health |= mavlink.MAV_SYS_STATUS_GEOFENCE
            return mav.sys_status_encode(sensors, sensors, health, 200, 12600, 1000, 100, 0, 0, 0, 0, 0, 0)
        if msg_id == MSG_EKF_STATUS_REPORT:
            # EKF_STATUS_FLAGS (ardupilotmega.xml): attitude 1, vel horiz 2, vel vert 4, pos horiz rel 8,
            # pos horiz abs 16, pos vert abs 32, const pos mode 128, pred pos horiz rel 256 / abs 512.
            flags = (1 | 2 | 4 | 8 | 16 | 32 | 256 | 512) if ekf_ready else (1 | 128)
            return mav.ekf_status_report_encode(flags, 0.02, 0.02, 0.02, 0.02, 0.0)
        if msg_id == MSG_EXTENDED_SYS_STATE:
            # Not a VTOL (MAV_VTOL_STATE_UNDEFINED); the simulated vehicle is always flying.
            return mav.extended_sys_state_encode(
                mavlink.MAV_VTOL_STATE_UNDEFINED, mavlink.MAV_LANDED_STATE_IN_AIR
            )
        if msg_id == MSG_HOME_POSITION:
            o = self.origin
            return mav.home_position_encode(
                convert.deg_e7(o.lat_deg),
                convert.deg_e7(o.lon_deg),
                convert.mm(o.alt_m),
                0.0,
                0.0,
                0.0,
                [1.0, 0.0, 0.0, 0.0],
                0.0,
                0.0,
                0.0,
                int(t * 1e6),
            )
        if msg_id == MSG_AUTOPILOT_VERSION:
            caps = (
                mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
                | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
            )
            if fw.params_bytewise:
                caps |= mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
            else:
                caps |= mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
            return mav.autopilot_version_encode(
                caps, self.profile.flight_sw_version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0x0F4E0001
            )
        return None
