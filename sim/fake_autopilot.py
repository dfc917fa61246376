"""A fake autopilot: a MAVLink 2 endpoint that behaves like ArduCopter, ArduPlane or PX4 for the companion.

It listens like SITL (``tcpin:`` / ``udpin:`` URLs, one peer per link; or
``udpout:``, pushing to a fixed address as PX4 SITL does), is system 1
component 1, simulates the pursuer with :mod:`sim.vehicles` (the ``px4``
profile with a plane scenario is a PX4 fixed wing), and optionally the
scenario's target, published as system 2. Simulated time runs at ``speedup``
times wall time and is what ``time_boot_ms`` carries; it starts when the first
client connects (SITL's clock also waits for its first client), unless
``wait_for_client`` is false.

Firmware behaviour reproduced (numbers and their sources are in the comments
next to the code, and in docs/fake-autopilot.md):

* HEARTBEAT at 1 Hz with the firmware's type, autopilot, base_mode, custom_mode;
* telemetry streams per link (GLOBAL_POSITION_INT, LOCAL_POSITION_NED, ATTITUDE,
  SYS_STATUS, GPS_RAW_INT, EKF_STATUS_REPORT on ArduPilot), rates changed by
  MAV_CMD_SET_MESSAGE_INTERVAL and, on ArduPilot, REQUEST_DATA_STREAM;
* COMMAND_LONG / COMMAND_INT answered by COMMAND_ACK on the arriving link only,
  with the result the firmware gives;
* mode changes (DO_SET_MODE, SET_MODE), arming;
* setpoints honoured only in GUIDED / OFFBOARD and only with the frames and
  type masks the firmware accepts; setpoint timeouts (GUID_TIMEOUT,
  COM_OF_LOSS_T with failsafe to HOLD); PX4's refusal of OFFBOARD without a
  setpoint stream; ArduCopter's start-up trap;
* routing: a message from another system/component is forwarded to the other links;
* ground-station support: PARAM_REQUEST_LIST / READ / SET, AUTOPILOT_VERSION,
  HOME_POSITION, MISSION_COUNT, TIMESYNC.

When the run ends (scenario duration or ``duration_s``) the ground-truth metrics
(:func:`companion.metrics.compute_metrics` on the true states) are returned and
optionally written as JSON. With an external target (``target="external"``) the
target's truth is the target as published: each target message forwarded is the
target's state at the simulated time it arrives, moved along its published velocity
until the next one (the scenario's target only until the first message).

With ``log_dir`` the run is recorded: ``fake-<profile>.tlog`` holds every frame sent
and received on every link (wall-clock Unix timestamps), ``truth.csv`` the true states
sampled for the report (:data:`TRUTH_COLUMNS`), flushed every half second of wall time.
"""

from __future__ import annotations

import dataclasses
import errno
import json
import math
import os
import selectors
import signal
import socket
import struct
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

os.environ.setdefault("MAVLINK20", "1")

import numpy as np  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from companion.config import ConfigError  # noqa: E402
from companion.guidance.angles import wrap_angle  # noqa: E402
from companion.guidance.kinematics import PlanarState, relative_state  # noqa: E402
from companion.mavlink import units  # noqa: E402
from companion.mavlink.geodesy import LocalFrame  # noqa: E402
from companion.mavlink.trust import SignedParser, enable_signing, signing_timestamp  # noqa: E402
from companion.metrics import compute_metrics  # noqa: E402
from companion.tlog import TlogWriter  # noqa: E402
from sim.pacing import Lockstep  # noqa: E402
from sim.scenario import Scenario, TargetSample, TargetTrajectory  # noqa: E402
from sim.vehicles import CopterModel, PlaneModel  # noqa: E402

__all__ = [
    "PROFILES",
    "TRUTH_COLUMNS",
    "FakeAutopilot",
    "PublishedTarget",
    "Link",
    "parse_listen_url",
    "encode_target_messages",
    "decode_target_message",
    "px4_custom_mode",
    "ArduCopterFirmware",
    "ArduPlaneFirmware",
    "PX4Firmware",
]

VEHICLE_SYSID = 1
VEHICLE_COMPID = 1  # MAV_COMP_ID_AUTOPILOT1
TARGET_SYSID = 2
TARGET_COMPID = 1

# MAV_RESULT (MAVLink common.xml)
ACCEPTED = mavlink.MAV_RESULT_ACCEPTED  # 0
TEMPORARILY_REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED  # 1
DENIED = mavlink.MAV_RESULT_DENIED  # 2
UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED  # 3
FAILED = mavlink.MAV_RESULT_FAILED  # 4

# MAV_MODE_FLAG (common.xml)
F_CUSTOM = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED  # 1
F_AUTO = mavlink.MAV_MODE_FLAG_AUTO_ENABLED  # 4
F_GUIDED = mavlink.MAV_MODE_FLAG_GUIDED_ENABLED  # 8
F_STABILIZE = mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED  # 16
F_MANUAL = mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED  # 64
F_ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED  # 128

# POSITION_TARGET_TYPEMASK bits (common.xml)
TM_POS = 1 | 2 | 4
TM_VEL = 8 | 16 | 32
TM_ACC = 64 | 128 | 256
TM_FORCE = 512
TM_YAW = 1024
TM_YAW_RATE = 2048

# Force-disarm magic number of MAV_CMD_COMPONENT_ARM_DISARM param2 (common.xml)
FORCE_DISARM_MAGIC = 21196

# Messages the fake can stream, by MAVLink message id.
MSG_HEARTBEAT = 0
MSG_SYS_STATUS = 1
MSG_GPS_RAW_INT = 24
MSG_ATTITUDE = 30
MSG_LOCAL_POSITION_NED = 32
MSG_GLOBAL_POSITION_INT = 33
MSG_AUTOPILOT_VERSION = 148
MSG_EKF_STATUS_REPORT = 193
MSG_HOME_POSITION = 242
MSG_EXTENDED_SYS_STATE = 245

# truth.csv (--out): one row per ground-truth sample (run.truth_rate_hz of simulated time), the samples
# the report is computed from. Positions in the local frame about the origin (east, north, up), altitude
# above the origin, courses NED in [0, 2 pi), lateral acceleration positive to the left, rho = range - r_d,
# sigma the look angle from the pursuer's course, mode the firmware's mode name, saturated 0 or 1.
TRUTH_COLUMNS = (
    "t_s",
    "time_boot_ms",
    "pursuer_east_m",
    "pursuer_north_m",
    "pursuer_alt_m",
    "pursuer_course_ned_rad",
    "pursuer_speed_m_s",
    "pursuer_lateral_accel_m_s2",
    "target_east_m",
    "target_north_m",
    "target_course_ned_rad",
    "target_speed_m_s",
    "range_m",
    "r_d_m",
    "rho_m",
    "sigma_rad",
    "mode",
    "saturated",
)
TRUTH_FLUSH_WALL_S = 0.5  # truth.csv reaches the operating system at least this often (wall time)


def px4_custom_mode(main_mode: int, sub_mode: int = 0) -> int:
    """PX4 custom_mode: main mode in bits 16-23, sub mode in bits 24-31 (PX4 px4_custom_mode.h)."""
    return (main_mode << 16) | (sub_mode << 24)


@dataclass(frozen=True)
class Profile:
    """Identity of one firmware as it appears in HEARTBEAT and AUTOPILOT_VERSION."""

    name: str
    mav_type: int
    autopilot: int
    frame: str  # vehicle model: "copter" or "plane"
    modes: dict  # mode name -> custom_mode
    guided_mode: str  # mode in which external setpoints are flown
    cruise_mode: str  # non-guided mode the vehicle starts in
    flight_sw_version: int  # AUTOPILOT_VERSION.flight_sw_version (major<<24 | minor<<16 | patch<<8 | type)


PROFILES: dict[str, Profile] = {
    # ArduCopter mode numbers: ArduCopter/mode.h enum Mode::Number (STABILIZE 0, ALT_HOLD 2, GUIDED 4,
    # LOITER 5, POSHOLD 16, BRAKE 17). HEARTBEAT type MAV_TYPE_QUADROTOR (2), autopilot
    # MAV_AUTOPILOT_ARDUPILOTMEGA (3).
    "arducopter": Profile(
        "arducopter",
        mavlink.MAV_TYPE_QUADROTOR,
        mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
        "copter",
        {"STABILIZE": 0, "ALT_HOLD": 2, "GUIDED": 4, "LOITER": 5, "POSHOLD": 16, "BRAKE": 17},
        "GUIDED",
        "LOITER",
        (4 << 24) | (6 << 16) | (0 << 8) | 255,
    ),
    # ArduPlane mode numbers: ArduPlane/mode.h (MANUAL 0, CIRCLE 1, STABILIZE 2, FBWA 5, CRUISE 7,
    # LOITER 12, GUIDED 15). HEARTBEAT type MAV_TYPE_FIXED_WING (1).
    "arduplane": Profile(
        "arduplane",
        mavlink.MAV_TYPE_FIXED_WING,
        mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
        "plane",
        {"MANUAL": 0, "CIRCLE": 1, "STABILIZE": 2, "FBWA": 5, "CRUISE": 7, "LOITER": 12, "GUIDED": 15},
        "GUIDED",
        "LOITER",
        (4 << 24) | (6 << 16) | (0 << 8) | 255,
    ),
    # PX4 main modes: px4_custom_mode.h (POSCTL 3, AUTO 4, OFFBOARD 6); HOLD = AUTO / AUTO_LOITER (sub 3).
    # HEARTBEAT autopilot MAV_AUTOPILOT_PX4 (12), type MAV_TYPE_QUADROTOR (2).
    "px4": Profile(
        "px4",
        mavlink.MAV_TYPE_QUADROTOR,
        mavlink.MAV_AUTOPILOT_PX4,
        "copter",
        {"POSCTL": px4_custom_mode(3), "OFFBOARD": px4_custom_mode(6), "HOLD": px4_custom_mode(4, 3)},
        "OFFBOARD",
        "HOLD",
        (1 << 24) | (15 << 16) | (0 << 8) | 0,
    ),
}


# ------------------------------------------------------------------------------------------------
# Links
# ------------------------------------------------------------------------------------------------


def parse_listen_url(url: str) -> tuple[str, str, int]:
    """``tcpin:HOST:PORT``, ``udpin:HOST:PORT`` or ``udpout:HOST:PORT`` -> (kind, host, port).

    ``udpout`` is how PX4 SITL talks: it sends to a fixed address (e.g. the offboard API port
    14540) from a port of its own and reads the replies there.
    """
    parts = url.split(":")
    if len(parts) != 3 or parts[0] not in ("tcpin", "udpin", "udpout"):
        raise ConfigError(f"--listen {url!r}: expected tcpin:HOST:PORT, udpin:HOST:PORT or udpout:HOST:PORT")
    try:
        port = int(parts[2])
    except ValueError:
        raise ConfigError(f"--listen {url!r}: port must be an integer") from None
    if not 0 < port < 65536:
        raise ConfigError(f"--listen {url!r}: port out of range")
    return parts[0], parts[1], port


class Link:
    """One listening MAVLink 2 endpoint with at most one peer, like a SITL serial port.

    Received bytes are parsed with the ardupilotmega dialect; outgoing messages
    are packed by two encoders, one for the vehicle (system 1) and one for the
    simulated target (system 2), each with its own sequence numbers.
    """

    MAX_BACKLOG = 1 << 20  # bytes queued for a slow TCP peer before dropping (like a full serial buffer)

    def __init__(self, url: str, index: int, signing_key: bytes | None = None) -> None:
        self.url = url
        self.signing_key = signing_key
        self.index = index
        self.kind, host, port = parse_listen_url(url)
        self.client: socket.socket | None = None
        self.peer: tuple[str, int] | None = None
        self._out = bytearray()
        if self.kind == "tcpin":
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self.sock.bind((host, port))
            self.sock.listen(1)
        elif self.kind == "udpin":
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.sock.bind((host, port))
        else:  # udpout: fixed destination, replies read on our own (ephemeral) port
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.sock.bind((host, 0))
            self.peer = (host, port)
        self.sock.setblocking(False)
        self.rx = self._parser()
        self.vehicle = mavlink.MAVLink(self, srcSystem=VEHICLE_SYSID, srcComponent=VEHICLE_COMPID)
        self.target = mavlink.MAVLink(self, srcSystem=TARGET_SYSID, srcComponent=TARGET_COMPID)
        if signing_key is not None:
            # MAVLink 2 signing as ArduPilot does it with a key set: everything sent is signed, unsigned or
            # wrongly signed frames are dropped.
            enable_signing(self.vehicle, signing_key, index)
            enable_signing(self.target, signing_key, index)
        self.streams: dict[int, list[float]] = {}  # msg id -> [interval_s, next_due_s]
        self.on_connect: Callable[[Link], None] | None = None
        self.seen: set[tuple[int, int]] = set()
        self.received = 0
        # Recording (--out): every frame sent or received on this link, stamped with wall-clock Unix
        # time as telemetry logs are; shared by all links of the fake.
        self.tlog: TlogWriter | None = None

    @property
    def connected(self) -> bool:
        return self.client is not None if self.kind == "tcpin" else self.peer is not None

    def fileobjs(self) -> list[socket.socket]:
        return [self.sock] + ([self.client] if self.client is not None else [])

    def _drop_client(self) -> None:
        if self.client is not None:
            try:
                self.client.close()
            except OSError:
                pass
        self.client = None
        self._out.clear()
        self.rx = self._parser()

    def _parser(self) -> mavlink.MAVLink:
        rx = SignedParser(None)
        rx.robust_parsing = True
        if self.signing_key is not None:
            enable_signing(rx, self.signing_key, self.index)
        return rx

    def read(self, fileobj: socket.socket) -> list:
        """Read what is available on ``fileobj``; returns the parsed messages."""
        data = b""
        if self.kind == "tcpin":
            if fileobj is self.sock:
                try:
                    conn, _ = self.sock.accept()
                except OSError:
                    return []
                # A new connection replaces the old one: a restarted client gets the port back at once.
                self._drop_client()
                conn.setblocking(False)
                conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                self.client = conn
                if self.on_connect:
                    self.on_connect(self)
                return []
            try:
                data = fileobj.recv(65536)
            except (BlockingIOError, InterruptedError):
                return []
            except OSError:
                data = b""
            if not data:
                self._drop_client()
                return []
        else:
            try:
                data, addr = self.sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError, ConnectionRefusedError):
                return []
            if self.kind == "udpin":
                first = self.peer is None
                self.peer = addr
                if first and self.on_connect:
                    self.on_connect(self)
        msgs = self.rx.parse_buffer(data) or []
        out = [m for m in msgs if m.get_type() != "BAD_DATA"]
        self.received += len(out)
        if self.tlog is not None and out:
            now = time.time()
            for m in out:
                self.tlog.write(m.get_msgbuf(), now)
        return out

    # file-like write for the pymavlink encoders
    def write(self, buf: bytes) -> None:
        if self.kind == "tcpin":
            if self.client is None:
                return
            if len(self._out) > self.MAX_BACKLOG:
                return
            self._out += buf
        elif self.peer is not None:
            try:
                self.sock.sendto(buf, self.peer)
            except OSError:
                return
        else:
            return
        if self.tlog is not None:  # one frame per call: pymavlink's send() writes each packed frame at once
            self.tlog.write(buf, time.time())

    def write_raw(self, buf: bytes) -> None:
        self.write(buf)

    def flush(self) -> None:
        if self.signing_key is not None:
            # Signing timestamps follow the wall clock, never going back (MAVLink signing).
            now = signing_timestamp()
            for mav in (self.vehicle, self.target):
                mav.signing.timestamp = max(mav.signing.timestamp, now)
        if self.kind != "tcpin" or self.client is None or not self._out:
            return
        try:
            sent = self.client.send(self._out)
            del self._out[:sent]
        except (BlockingIOError, InterruptedError):
            pass
        except OSError as exc:
            if exc.errno in (errno.EPIPE, errno.ECONNRESET, errno.ENOTCONN):
                self._drop_client()

    def close(self) -> None:
        self._drop_client()
        try:
            self.sock.close()
        except OSError:
            pass


# ------------------------------------------------------------------------------------------------
# Target messages (shared with the stand-alone emitter)
# ------------------------------------------------------------------------------------------------


# Two conversions companion.mavlink.units does not have yet; each is defined here once, for every use in
# the fake autopilot and the target emitter.


def encode_target_messages(
    mav: mavlink.MAVLink, frame: LocalFrame, sample: TargetSample, time_boot_ms: int, form: str, icao: int
) -> list:
    """The messages that publish one target sample: GLOBAL_POSITION_INT, plus FOLLOW_TARGET or ADSB_VEHICLE.

    ``form`` is ``global_position_int``, ``follow_target`` or ``adsb``.
    """
    geo = frame.to_geodetic(sample.east_m, sample.north_m, sample.up_m)
    v_e, v_n = sample.velocity_en
    psi = units.guidance_heading_to_ned(sample.heading_rad)
    lat, lon = units.deg_to_deg_e7(geo.lat_deg), units.deg_to_deg_e7(geo.lon_deg)
    time_boot_ms &= 0xFFFFFFFF
    msgs = [
        mav.global_position_int_encode(
            time_boot_ms,
            lat,
            lon,
            units.m_to_mm(geo.alt_m),
            units.m_to_mm(sample.up_m),
            units.m_s_to_cm_s(v_n),
            units.m_s_to_cm_s(v_e),
            0,
            units.ned_heading_to_cdeg(psi),
        )
    ]
    if form == "follow_target":
        # est_capabilities bits (FOLLOW_TARGET, common.xml): 1 position, 2 velocity, 4 acceleration,
        # 8 attitude + rates. Position and velocity are provided; acceleration from a_T along the normal.
        a = sample.lateral_accel_m_s2
        a_e, a_n = -a * math.sin(sample.heading_rad), a * math.cos(sample.heading_rad)
        msgs.append(
            mav.follow_target_encode(
                time_boot_ms,
                1 | 2 | 4,
                lat,
                lon,
                float(geo.alt_m),
                [v_n, v_e, 0.0],
                [a_n, a_e, 0.0],
                [1.0, 0.0, 0.0, 0.0],
                [0.0, 0.0, 0.0],
                [0.0, 0.0, 0.0],
                0,
            )
        )
    elif form == "adsb":
        # ADSB_FLAGS (common.xml): VALID_COORDS 1, VALID_ALTITUDE 2, VALID_HEADING 4, VALID_VELOCITY 8,
        # VALID_CALLSIGN 16, SIMULATED 64. altitude_type 1 = ADSB_ALTITUDE_TYPE_GEOMETRIC.
        msgs.append(
            mav.adsb_vehicle_encode(
                icao,
                lat,
                lon,
                1,
                units.m_to_mm(geo.alt_m),
                units.ned_heading_to_cdeg(psi),
                min(units.m_s_to_cm_s(sample.speed_m_s), 65535),
                0,
                b"TARGET",
                mavlink.ADSB_EMITTER_TYPE_NO_INFO,
                0,
                1 | 2 | 4 | 8 | 16 | 64,
                0,
            )
        )
    return msgs


@dataclass(frozen=True, slots=True)
class PublishedTarget:
    """One target state as a target message published it, in the local frame.

    ``stamp_s`` is the simulated time the publisher says the state is for (GLOBAL_POSITION_INT
    ``time_boot_ms``, FOLLOW_TARGET ``timestamp``), None for ADSB_VEHICLE, which has no time field.
    """

    east_m: float
    north_m: float
    up_m: float
    v_east_m_s: float
    v_north_m_s: float
    stamp_s: float | None
    heading_ned_rad: float | None  # reported heading, used when the target is still


# FOLLOW_TARGET.est_capabilities bits and ADSB_FLAGS (common.xml)
_FT_POS, _FT_VEL = 1, 2
_ADSB_COORDS, _ADSB_HEADING, _ADSB_VELOCITY = 1, 4, 8
_TARGET_MESSAGES = ("GLOBAL_POSITION_INT", "FOLLOW_TARGET", "ADSB_VEHICLE")


def decode_target_message(msg, frame: LocalFrame, icao: int) -> PublishedTarget | None:
    """The target state carried by a GLOBAL_POSITION_INT, FOLLOW_TARGET or ADSB_VEHICLE message.

    The inverse of :func:`encode_target_messages`. None for any other message, for a FOLLOW_TARGET
    without a position, and for an ADSB_VEHICLE of another ICAO address or without valid coordinates.
    A FOLLOW_TARGET without the velocity bit, or an ADSB_VEHICLE without valid heading and velocity,
    gives a still target.
    """
    kind = msg.get_type()
    if kind == "GLOBAL_POSITION_INT":
        e, n, u = frame.to_local(
            units.deg_e7_to_deg(msg.lat), units.deg_e7_to_deg(msg.lon), units.mm_to_m(msg.alt)
        )
        hdg = None if msg.hdg == 65535 else units.cdeg_to_rad(msg.hdg)  # UINT16_MAX: unknown
        v_e, v_n = units.ned_velocity_to_guidance(units.cm_s_to_m_s(msg.vx), units.cm_s_to_m_s(msg.vy))
        return PublishedTarget(e, n, u, v_e, v_n, units.ms_to_s(msg.time_boot_ms), hdg)
    if kind == "FOLLOW_TARGET":
        if not msg.est_capabilities & _FT_POS:
            return None
        e, n, u = frame.to_local(units.deg_e7_to_deg(msg.lat), units.deg_e7_to_deg(msg.lon), msg.alt)
        v_n, v_e = (msg.vel[0], msg.vel[1]) if msg.est_capabilities & _FT_VEL else (0.0, 0.0)
        return PublishedTarget(e, n, u, v_e, v_n, units.ms_to_s(msg.timestamp), None)
    if kind == "ADSB_VEHICLE":
        if msg.ICAO_address != icao or not msg.flags & _ADSB_COORDS:
            return None
        e, n, u = frame.to_local(
            units.deg_e7_to_deg(msg.lat), units.deg_e7_to_deg(msg.lon), units.mm_to_m(msg.altitude)
        )
        v_n = v_e = 0.0
        hdg = None
        if msg.flags & _ADSB_HEADING and msg.flags & _ADSB_VELOCITY:
            hdg = units.cdeg_to_rad(msg.heading)
            speed = units.cm_s_to_m_s(msg.hor_velocity)
            v_n, v_e = speed * math.cos(hdg), speed * math.sin(hdg)
        return PublishedTarget(e, n, u, v_e, v_n, None, hdg)
    return None


# ------------------------------------------------------------------------------------------------
# Firmware behaviour
# ------------------------------------------------------------------------------------------------


class Firmware:
    """Mode logic, command handling and setpoint handling common to the three profiles."""

    def __init__(self, ap: FakeAutopilot) -> None:
        self.ap = ap
        self.profile = ap.profile
        self.vehicle = ap.vehicle
        self.armed = True
        self.mode = self.profile.cruise_mode
        self.params: dict[str, tuple[float, int]] = {}  # name -> (value, MAV_PARAM_TYPE)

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
            self.ap.log(f"mode {self.mode} -> {name} ({reason})")
        self.mode = name
        self.on_mode_entered(name)

    def on_mode_entered(self, name: str) -> None:  # pragma: no cover - overridden
        raise NotImplementedError

    def request_mode(self, custom_mode: int, sub_mode: int | None = None) -> int:
        raise NotImplementedError

    def base_mode(self) -> int:
        raise NotImplementedError

    def system_status(self) -> int:
        return mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY

    def param(self, name: str) -> float:
        return self.params[name][0]

    # ----- per-step firmware logic -----
    def on_step(self, t: float) -> None:
        pass

    # ----- commands -----
    def handle_command(self, link: Link, cmd: int, p: list[float], is_int: bool, msg) -> int | None:
        """Result of a command, or None if the handler already sent its own ACK."""
        if cmd == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:  # 511: p1 msg id, p2 interval us (-1 off, 0 default)
            return self.ap.set_message_interval(link, int(p[0]), p[1])
        if cmd == mavlink.MAV_CMD_GET_MESSAGE_INTERVAL:  # 510
            return self.ap.get_message_interval(link, int(p[0]))
        if cmd == mavlink.MAV_CMD_REQUEST_MESSAGE:  # 512: p1 msg id
            return ACCEPTED if self.ap.send_once(link, int(p[0])) else FAILED
        if cmd == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:  # 520
            self.ap.send_once(link, MSG_AUTOPILOT_VERSION)
            return ACCEPTED
        if cmd == mavlink.MAV_CMD_GET_HOME_POSITION:  # 410
            self.ap.send_once(link, MSG_HOME_POSITION)
            return ACCEPTED
        if cmd == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:  # 400: p1 1 arm / 0 disarm, p2 21196 force
            return self.arm_disarm(p[0] > 0.5, int(round(p[1])) == FORCE_DISARM_MAGIC)
        if cmd == mavlink.MAV_CMD_DO_SET_MODE:  # 176: p1 base mode flags, p2 custom (main) mode, p3 sub mode
            if not int(p[0]) & F_CUSTOM:
                return UNSUPPORTED
            return self.request_mode(int(p[1]), int(p[2]))
        if cmd == mavlink.MAV_CMD_NAV_TAKEOFF:  # 22: the vehicle is already flying
            return FAILED
        return self.handle_vehicle_command(link, cmd, p, is_int, msg)

    def handle_vehicle_command(self, link: Link, cmd: int, p: list[float], is_int: bool, msg) -> int | None:
        return UNSUPPORTED  # ArduPilot and PX4 answer unknown commands with MAV_RESULT_UNSUPPORTED

    def arm_disarm(self, arm: bool, force: bool) -> int:
        if arm:
            self.armed = True
            return ACCEPTED
        if not force:
            # Both firmwares refuse to disarm a flying vehicle unless forced (ArduPilot AP_Arming,
            # PX4 Commander "Disarming denied: not landed").
            self.ap.statustext(mavlink.MAV_SEVERITY_CRITICAL, "Disarm: vehicle is flying")
            return FAILED
        self.armed = False
        return ACCEPTED

    # ----- setpoints -----
    def handle_set_position_target_local_ned(self, link: Link, msg) -> None:
        pass

    def handle_set_attitude_target(self, link: Link, msg) -> None:
        pass

    def setpoint_frame_to_ned(self, frame: int, x: float, y: float) -> tuple[float, float]:
        """Rotate a body-frame (forward/right) vector to north/east by the current yaw."""
        if frame in (mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED):
            c, s = math.cos(self.vehicle.yaw), math.sin(self.vehicle.yaw)
            return x * c - y * s, x * s + y * c
        return x, y


class ArduCopterFirmware(Firmware):
    """ArduCopter 4.x GUIDED behaviour for the companion's messages."""

    def __init__(self, ap: FakeAutopilot) -> None:
        super().__init__(ap)
        v: CopterModel = ap.vehicle
        # Parameters a ground station lists (names and defaults from the ArduCopter parameter docs);
        # GUID_TIMEOUT is live: PARAM_SET changes the timeout the fake applies.
        self.params = {
            "SYSID_THISMAV": (1.0, mavlink.MAV_PARAM_TYPE_INT16),
            "GUID_TIMEOUT": (3.0, mavlink.MAV_PARAM_TYPE_REAL32),  # s, guided setpoint timeout
            "ANGLE_MAX": (3000.0, mavlink.MAV_PARAM_TYPE_INT16),  # cdeg
            "WPNAV_ACCEL": (250.0, mavlink.MAV_PARAM_TYPE_REAL32),  # cm/s^2
            "LOIT_SPEED": (v.p.hold_speed_m_s * 100.0, mavlink.MAV_PARAM_TYPE_REAL32),  # cm/s
            "PSC_JERK_NE": (v.p.jerk_limit_m_s3, mavlink.MAV_PARAM_TYPE_REAL32),  # m/s^3 (0 here = off)
            "PSC_POSXY_P": (v.p.pos_p_per_s, mavlink.MAV_PARAM_TYPE_REAL32),
            "FS_GCS_ENABLE": (0.0, mavlink.MAV_PARAM_TYPE_INT8),
        }
        self.last_setpoint_t: float | None = None
        self.setpoint_kind: str | None = None  # "velaccel" | "accel" | "pos" | "posvelaccel"
        self.timed_out = False
        self.initialised = ap.scenario.run.ekf_ready_s <= 0.0
        self.changed_during_init = False
        self.vehicle.command_hold()
        self.vehicle.command_yaw_hold()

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

    def request_mode(self, custom_mode: int, sub_mode: int | None = None) -> int:
        name = self.mode_name(custom_mode)
        if name is None:
            return FAILED  # AP_Vehicle::set_mode fails for a mode that does not exist: MAV_RESULT_FAILED
        if not self.initialised:
            self.changed_during_init = True
        self.enter_mode(name, "GCS command")
        return ACCEPTED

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
        ready_s = self.ap.scenario.run.ekf_ready_s
        if not self.initialised and t >= ready_s:
            self.initialised = True
            self.ap.statustext(mavlink.MAV_SEVERITY_INFO, "EKF3 IMU0 is using GPS")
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
            self.ap.log(f"GUID_TIMEOUT: no setpoint for {t - self.last_setpoint_t:.2f} s, stopping")

    def handle_vehicle_command(self, link, cmd, p, is_int, msg):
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

    def handle_set_position_target_local_ned(self, link, msg) -> None:
        # ArduCopter GCS_MAVLINK_Copter::handle_message_set_position_target_local_ned.
        if not self.in_guided or not self.initialised:
            return  # "exit if vehicle is not in Guided mode"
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
            return
        mask = msg.type_mask
        pos_ignore = bool(mask & TM_POS)
        vel_ignore = bool(mask & TM_VEL)
        acc_ignore = bool(mask & TM_ACC)
        if mask & TM_FORCE and not acc_ignore:
            return  # force inputs are not supported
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
            return
        if yaw_used:
            yaw = msg.yaw + (
                v.yaw if frame in (mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED) else 0.0
            )
            v.command_yaw(yaw)
        elif rate_used:
            v.command_yaw_rate(msg.yaw_rate)
        self.setpoint_kind = kind
        self.last_setpoint_t = self.ap.sim_time
        self.timed_out = False
        # Accepted setpoints are not ACKed; the target is reported back as POSITION_TARGET_LOCAL_NED
        # (GCS_MAVLINK_Copter::send_position_target_local_ned: type_mask per guided submode).
        tgt_pos = (v.hold_n, v.hold_e, -v.hold_up) if kind == "pos" else (0.0, 0.0, 0.0)
        tgt_vel = (vn, ve, msg.vz) if kind in ("velaccel", "posvelaccel") else (0.0, 0.0, 0.0)
        link.vehicle.send(
            link.vehicle.position_target_local_ned_encode(
                self.ap.time_boot_ms,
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
        )


class ArduPlaneFirmware(Firmware):
    """ArduPlane 4.x GUIDED behaviour for the companion's messages."""

    ATTITUDE_TIMEOUT_S = 3.0  # ModeGuided::update: an external roll demand is used for 3 s after its message

    def __init__(self, ap: FakeAutopilot) -> None:
        super().__init__(ap)
        v: PlaneModel = ap.vehicle
        self.params = {
            "SYSID_THISMAV": (1.0, mavlink.MAV_PARAM_TYPE_INT16),
            "ROLL_LIMIT_DEG": (v.p.roll_limit_deg, mavlink.MAV_PARAM_TYPE_REAL32),
            # GUIDED_P is in centidegrees of bank per radian of course error (5000 = 0.873 rad/rad)
            "GUIDED_P": (math.degrees(v.p.guided_p) * 100.0, mavlink.MAV_PARAM_TYPE_REAL32),
            "AIRSPEED_CRUISE": (v.p.airspeed_m_s, mavlink.MAV_PARAM_TYPE_REAL32),
            "AIRSPEED_MIN": (v.p.min_airspeed_m_s, mavlink.MAV_PARAM_TYPE_INT16),
            "AIRSPEED_MAX": (v.p.max_airspeed_m_s, mavlink.MAV_PARAM_TYPE_INT16),
            "WP_LOITER_RAD": (v.p.loiter_radius_m, mavlink.MAV_PARAM_TYPE_INT16),
        }
        self.heading_active = False
        self.last_attitude_t: float | None = None
        self.vehicle.command_loiter()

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

    def request_mode(self, custom_mode: int, sub_mode: int | None = None) -> int:
        name = self.mode_name(custom_mode)
        if name is None:
            return FAILED
        self.enter_mode(name, "GCS command")
        return ACCEPTED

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
            self.ap.log("SET_ATTITUDE_TARGET older than 3 s: back to guided navigation")

    def handle_vehicle_command(self, link, cmd, p, is_int, msg):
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
                v.course_sp, v.course_accel_limit = wrap_angle(math.radians(p[1])), accel_limit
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

    def handle_set_attitude_target(self, link, msg) -> None:
        # ArduPlane GCS_MAVLINK_Plane::handle_set_attitude_target: only in GUIDED, no ACK.
        if not self.in_guided:
            return
        roll, _, yaw = units.euler_from_quaternion(tuple(msg.q))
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
        self.last_attitude_t = self.ap.sim_time

    def handle_set_position_target_local_ned(self, link, msg) -> None:
        # ArduPlane uses only z of SET_POSITION_TARGET_LOCAL_NED, and only in MAV_FRAME_LOCAL_OFFSET_NED
        # (7); horizontal position and velocity are ignored (observed in SITL).
        if (
            self.in_guided
            and msg.coordinate_frame == mavlink.MAV_FRAME_LOCAL_OFFSET_NED
            and not msg.type_mask & 4
        ):
            self.vehicle.command_altitude(self.vehicle.up - msg.z)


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

    def __init__(self, ap: FakeAutopilot) -> None:
        super().__init__(ap)
        p = ap.vehicle.p
        self.fixed_wing = isinstance(ap.vehicle, PlaneModel)
        # PX4 parameter names and defaults (PX4 parameter reference); COM_OF_LOSS_T is live.
        self.params = {
            "MAV_SYS_ID": (1, mavlink.MAV_PARAM_TYPE_INT32),
            "COM_OF_LOSS_T": (1.0, mavlink.MAV_PARAM_TYPE_REAL32),  # s, offboard loss timeout
            "COM_OBL_RC_ACT": (0, mavlink.MAV_PARAM_TYPE_INT32),  # 0: position mode (Hold without RC)
        }
        if self.fixed_wing:
            self.params.update(
                {
                    "FW_R_LIM": (p.roll_limit_deg, mavlink.MAV_PARAM_TYPE_REAL32),  # deg, roll limit
                    "FW_AIRSPD_TRIM": (p.airspeed_m_s, mavlink.MAV_PARAM_TYPE_REAL32),  # m/s
                    "NAV_LOITER_RAD": (p.loiter_radius_m, mavlink.MAV_PARAM_TYPE_REAL32),  # m
                }
            )
        else:
            self.params.update(
                {
                    "MPC_ACC_HOR": (p.accel_limit_m_s2, mavlink.MAV_PARAM_TYPE_REAL32),  # m/s^2
                    "MPC_XY_VEL_MAX": (p.max_speed_m_s, mavlink.MAV_PARAM_TYPE_REAL32),  # m/s
                    "MPC_JERK_AUTO": (p.jerk_limit_m_s3, mavlink.MAV_PARAM_TYPE_REAL32),  # m/s^3
                }
            )
        self.stream_since: float | None = None
        self.stream_last: float | None = None
        self.on_mode_entered(self.mode)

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
        t = self.ap.sim_time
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
            self.ap.statustext(
                mavlink.MAV_SEVERITY_CRITICAL, "Switching to this mode is currently not possible"
            )
            return TEMPORARILY_REJECTED
        if name == "OFFBOARD" and not self.offboard_available:
            self.ap.statustext(
                mavlink.MAV_SEVERITY_CRITICAL, "Switching to Offboard is currently not possible"
            )
            return TEMPORARILY_REJECTED
        self.enter_mode(name, "command")
        return ACCEPTED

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
            self.ap.statustext(mavlink.MAV_SEVERITY_CRITICAL, "Failsafe activated: offboard control lost")
            self.enter_mode("HOLD", "offboard loss failsafe")

    def _note_stream(self) -> None:
        t = self.ap.sim_time
        if self.stream_last is None or t - self.stream_last > self.STREAM_GAP_S:
            self.stream_since = t
        self.stream_last = t

    def handle_vehicle_command(self, link, cmd, p, is_int, msg):
        if cmd == mavlink.MAV_CMD_DO_CHANGE_SPEED:
            return ACCEPTED
        return UNSUPPORTED

    def handle_set_position_target_local_ned(self, link, msg) -> None:
        # PX4 MavlinkReceiver::handle_message_set_position_target_local_ned: frames LOCAL_NED (1) and
        # BODY_NED (8) only; every valid message feeds the offboard signal, flown only in OFFBOARD.
        frame = msg.coordinate_frame
        if frame not in (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_NED):
            self.ap.statustext(
                mavlink.MAV_SEVERITY_CRITICAL, f"SET_POSITION_TARGET_LOCAL_NED: frame {frame} unsupported"
            )
            return
        mask = msg.type_mask
        has_pos = (mask & TM_POS) != TM_POS
        has_vel = (mask & TM_VEL) != TM_VEL
        has_acc = (mask & TM_ACC) != TM_ACC
        if has_acc and mask & TM_FORCE:
            self.ap.statustext(
                mavlink.MAV_SEVERITY_CRITICAL, "SET_POSITION_TARGET_LOCAL_NED force not supported"
            )
            return
        if not (has_pos or has_vel or has_acc):
            return
        self._note_stream()
        if not self.in_guided or self.fixed_wing:
            return  # fixed-wing position/velocity offboard is not simulated (attitude offboard is)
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

    def handle_set_attitude_target(self, link, msg) -> None:
        # PX4 MavlinkReceiver::handle_message_set_attitude_target: an attitude setpoint feeds the offboard
        # signal; the attitude is used unless ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE (128) is set.
        # The multicopter model does not fly attitude setpoints; the fixed-wing one flies the roll.
        self._note_stream()
        if (
            self.fixed_wing
            and self.in_guided
            and not msg.type_mask & mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
        ):
            roll, _, _ = units.euler_from_quaternion(tuple(msg.q))
            self.vehicle.command_bank(roll)


FIRMWARE = {"arducopter": ArduCopterFirmware, "arduplane": ArduPlaneFirmware, "px4": PX4Firmware}


# ------------------------------------------------------------------------------------------------
# The endpoint
# ------------------------------------------------------------------------------------------------


class FakeAutopilot:
    """The fake autopilot process: links, clock, vehicle, target, ground truth.

    Parameters
    ----------
    profile : str
        ``arducopter``, ``arduplane`` or ``px4``.
    scenario : Scenario
        The parsed scenario.
    listen : list of str
        ``tcpin:HOST:PORT`` / ``udpin:HOST:PORT`` URLs, one link each.
    speedup : float
        Simulated seconds per wall second.
    duration_s : float or None
        Simulated seconds to run (default: the scenario's).
    target : {"internal", "external", "none"}
        Publish the scenario's target as system 2 (internal) or leave it to ``enclose target``.
    target_as : {"global_position_int", "follow_target", "adsb"}
        Extra message form for the internal target (GLOBAL_POSITION_INT is always sent).
    log_dir : path or None
        Record the run there: ``fake-<profile>.tlog`` (every frame sent and received on every link)
        and ``truth.csv`` (the true states at ``run.truth_rate_hz``, see :data:`TRUTH_COLUMNS`).
    signing_key : bytes or None
        MAVLink 2 signing secret (32 bytes) for every link: frames sent are signed, frames received
        unsigned or signed with another key are dropped.
    lockstep_timeout_s : float or None
        Lockstep pacing (:mod:`sim.pacing`): after a vehicle position, simulated time waits for the
        companion's setpoint, at most this long in wall time. None: free-running at ``speedup``.
    """

    def __init__(
        self,
        profile: str,
        scenario: Scenario,
        listen: list[str],
        *,
        speedup: float = 1.0,
        duration_s: float | None = None,
        target: str = "internal",
        target_as: str = "global_position_int",
        verbose: bool = False,
        status_every_s: float = 5.0,
        wait_for_client: bool = True,
        log_stream: TextIO | None = None,
        log_dir: str | os.PathLike | None = None,
        signing_key: bytes | None = None,
        lockstep_timeout_s: float | None = None,
    ) -> None:
        if profile not in PROFILES:
            raise ConfigError(f"unknown profile {profile!r}; choose one of {', '.join(PROFILES)}")
        self.profile = PROFILES[profile]
        if profile == "px4" and scenario.vehicle.frame == "plane":
            # PX4 fixed wing: same firmware logic, HEARTBEAT type MAV_TYPE_FIXED_WING (1), attitude offboard
            self.profile = dataclasses.replace(
                self.profile, mav_type=mavlink.MAV_TYPE_FIXED_WING, frame="plane"
            )
        if scenario.vehicle.frame != self.profile.frame:
            raise ConfigError(
                f"scenario {scenario.name!r} describes a {scenario.vehicle.frame}, but profile {profile} "
                f"simulates a {self.profile.frame}"
            )
        if not speedup > 0 or not math.isfinite(speedup):
            raise ConfigError(f"--speedup must be a positive number, got {speedup}")
        if duration_s is not None and not duration_s > 0:
            raise ConfigError(f"--sim-seconds must be positive, got {duration_s}")
        if target not in ("internal", "external", "none"):
            raise ConfigError(f"--target must be internal, external or none; got {target!r}")
        if target_as not in ("global_position_int", "follow_target", "adsb"):
            raise ConfigError(
                f"--target-as must be global_position_int, follow_target or adsb; got {target_as!r}"
            )
        if not listen:
            raise ConfigError("at least one --listen URL is needed")
        if lockstep_timeout_s is not None and not (0 < lockstep_timeout_s <= 10.0):
            raise ConfigError(f"--lockstep-timeout must be in (0, 10] s, got {lockstep_timeout_s}")
        self.lockstep = Lockstep(lockstep_timeout_s) if lockstep_timeout_s is not None else None
        self.scenario = scenario
        self.speedup = float(speedup)
        self.duration_s = float(duration_s if duration_s is not None else scenario.run.duration_s)
        self.target_mode = target
        self.target_as = target_as
        self.verbose = verbose
        self.status_every_s = status_every_s
        self.wait_for_client = wait_for_client
        self.log_stream = log_stream if log_stream is not None else sys.stderr
        self.frame = LocalFrame(scenario.origin)
        self.dt = scenario.run.step_s
        self.step_index = 0
        self.vehicle = self._make_vehicle()
        self.target_truth = TargetTrajectory(scenario.target, self.dt)
        self.target_sample = self.target_truth.at(0.0)
        # The published target's imperfections ([faults]): its own trajectory (queried in the past when
        # late, so the truth's is not disturbed), its noise stream and the outlier times still to come.
        faults = scenario.faults
        self._published_truth = TargetTrajectory(scenario.target, self.dt) if faults.target_delay_s else None
        self._target_noise = np.random.default_rng(faults.target_noise_seed)
        self._outliers = list(faults.target_outliers_s)
        self.links: list[Link] = []
        self._stop = False
        self._stop_reason = ""
        self._pending_text: list[tuple[int, str]] = []
        self._truth_rows: list[tuple] = []
        self._in_command = False
        self._deferred: list = []
        self.firmware: Firmware = FIRMWARE[profile](self)
        self._pilot_switches = list(scenario.faults.pilot_mode_s)
        for _, name in self._pilot_switches:
            if name not in self.profile.modes:
                raise ConfigError(
                    f"scenario faults.pilot_mode_s: mode {name!r} does not exist on {profile} "
                    f"(modes: {', '.join(self.profile.modes)})"
                )
        self._next_target_t = 0.0
        self._next_status_t = 0.0
        # External target (--target external): the last published state, the fake's simulated time when it
        # arrived, and the publisher's system id; statistics of its stamps against this clock.
        self._ext: tuple[float, PublishedTarget] | None = None
        self._ext_sysid: int | None = None
        self._ext_count = 0
        self._ext_stamp_sq = 0.0
        self._ext_stamp_max = 0.0
        self._ext_stamp_n = 0
        self._truth_every = max(1, int(round(1.0 / (scenario.run.truth_rate_hz * self.dt))))
        self.tlog: TlogWriter | None = None
        self._csv: TextIO | None = None
        self._csv_flushed = 0.0
        try:
            for i, url in enumerate(listen):
                link = Link(url, i, signing_key)
                link.on_connect = self._on_connect
                self.links.append(link)
        except OSError as exc:
            self.close()
            raise ConfigError(f"cannot listen on {url}: {exc}") from None
        self.started_wall: float | None = None  # origin of the pacing (moved by lockstep waits)
        self.clock_start_wall: float | None = None  # when the simulated clock started
        if log_dir is not None:
            try:
                self._open_recording(Path(log_dir))
            except OSError as exc:
                self.close()
                raise ConfigError(
                    f"--out {log_dir}: cannot write the recording: {exc.strerror or exc}"
                ) from None

    # ----- recording -----
    def _open_recording(self, log_dir: Path) -> None:
        """Create (replace) ``fake-<profile>.tlog`` and ``truth.csv`` in ``log_dir``."""
        log_dir.mkdir(parents=True, exist_ok=True)
        tlog_path = log_dir / f"fake-{self.profile.name}.tlog"
        tlog_path.unlink(missing_ok=True)  # TlogWriter appends; a new run starts a new log
        self.tlog = TlogWriter(tlog_path)
        for link in self.links:
            link.tlog = self.tlog
        self._csv = open(log_dir / "truth.csv", "w", encoding="utf-8", newline="")
        self._csv.write(",".join(TRUTH_COLUMNS) + "\n")
        self._csv.flush()
        self._csv_flushed = time.monotonic()

    def _close_recording(self) -> None:
        if self._csv is not None:
            self._csv.close()
            self._csv = None
        if self.tlog is not None:
            for link in self.links:
                link.tlog = None
            self.tlog.close()
            self.tlog = None

    # ----- construction -----
    def _make_vehicle(self):
        s = self.scenario
        init = s.vehicle
        psi = math.radians(init.heading_deg)
        if self.profile.frame == "plane":
            return PlaneModel(
                s.vehicle_params, init.north_m, init.east_m, init.altitude_m, psi, init.speed_m_s
            )
        return CopterModel(s.vehicle_params, init.north_m, init.east_m, init.altitude_m, psi, init.speed_m_s)

    def default_streams(self) -> dict[int, float]:
        """Default stream rates (Hz of simulated time) per message id for a new link."""
        r = self.scenario.run
        streams = {
            MSG_HEARTBEAT: 1.0,  # 1 Hz: MAVLink heartbeat microservice
            MSG_GLOBAL_POSITION_INT: r.position_rate_hz,
            MSG_LOCAL_POSITION_NED: r.position_rate_hz,
            MSG_ATTITUDE: r.attitude_rate_hz,
            MSG_SYS_STATUS: r.status_rate_hz,
            MSG_GPS_RAW_INT: r.status_rate_hz,
        }
        if self.profile.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA:
            streams[MSG_EKF_STATUS_REPORT] = r.status_rate_hz
        else:
            # PX4's mavlink module streams EXTENDED_SYS_STATE (landed state) on every link; MAVSDK's
            # telemetry asks for it at 1 Hz (SET_MESSAGE_INTERVAL 245) as soon as it finds the autopilot.
            streams[MSG_EXTENDED_SYS_STATE] = 1.0
        return streams

    def _on_connect(self, link: Link) -> None:
        t = self.sim_time
        link.streams = {mid: [1.0 / hz, t] for mid, hz in self.default_streams().items() if hz > 0}
        self.log(f"link {link.url}: client connected")
        if self.started_wall is not None:
            self.send_once(link, MSG_HOME_POSITION)

    # ----- time -----
    @property
    def sim_time(self) -> float:
        return self.step_index * self.dt

    @property
    def time_boot_ms(self) -> int:
        return units.s_to_ms(self.sim_time)

    # ----- logging -----
    def log(self, text: str) -> None:
        if self.verbose:
            print(
                f"[fake {self.profile.name} t={self.sim_time:7.2f}] {text}", file=self.log_stream, flush=True
            )

    def statustext(self, severity: int, text: str) -> None:
        self._pending_text.append((severity, text))
        self.log(f"STATUSTEXT {text}")

    # ----- streams and one-off messages -----
    def _message(self, link: Link, msg_id: int):
        v = self.vehicle
        fw = self.firmware
        t_ms = self.time_boot_ms
        mav = link.vehicle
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
            lat, lon = units.deg_to_deg_e7(geo.lat_deg), units.deg_to_deg_e7(geo.lon_deg)
            if msg_id == MSG_GLOBAL_POSITION_INT:
                return mav.global_position_int_encode(
                    t_ms,
                    lat,
                    lon,
                    units.m_to_mm(geo.alt_m),
                    units.m_to_mm(v.up),
                    units.m_s_to_cm_s(v.vn),
                    units.m_s_to_cm_s(v.ve),
                    units.m_s_to_cm_s(-v.vu),
                    units.ned_heading_to_cdeg(v.yaw),
                )
            # GPS_RAW_INT: fix_type 3 (GPS_FIX_TYPE_3D_FIX), 10 satellites, eph/epv in cm
            return mav.gps_raw_int_encode(
                int(self.sim_time * 1e6),
                mavlink.GPS_FIX_TYPE_3D_FIX,
                lat,
                lon,
                units.m_to_mm(geo.alt_m),
                121,
                200,
                min(units.m_s_to_cm_s(v.ground_speed_m_s), 65534),
                units.ned_heading_to_cdeg(v.course_ned_rad),
                10,
            )
        if msg_id == MSG_LOCAL_POSITION_NED:
            return mav.local_position_ned_encode(t_ms, v.north, v.east, -v.up, v.vn, v.ve, -v.vu)
        if msg_id == MSG_ATTITUDE:
            roll, pitch = v.attitude
            roll_rate = getattr(v, "bank_rate", 0.0)
            return mav.attitude_encode(t_ms, roll, pitch, wrap_angle(v.yaw), roll_rate, 0.0, v.yaw_rate)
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
            health = sensors if self.ekf_ready else sensors & ~mavlink.MAV_SYS_STATUS_AHRS
            # ArduPilot reports the geofence healthy when no fence is present or breached; ground
            # stations (MAVProxy's fence module) read a missing bit as a breach.
            health |= mavlink.MAV_SYS_STATUS_GEOFENCE
            return mav.sys_status_encode(sensors, sensors, health, 200, 12600, 1000, 100, 0, 0, 0, 0, 0, 0)
        if msg_id == MSG_EKF_STATUS_REPORT:
            # EKF_STATUS_FLAGS (ardupilotmega.xml): attitude 1, vel horiz 2, vel vert 4, pos horiz rel 8,
            # pos horiz abs 16, pos vert abs 32, const pos mode 128, pred pos horiz rel 256 / abs 512.
            flags = (1 | 2 | 4 | 8 | 16 | 32 | 256 | 512) if self.ekf_ready else (1 | 128)
            return mav.ekf_status_report_encode(flags, 0.02, 0.02, 0.02, 0.02, 0.0)
        if msg_id == MSG_EXTENDED_SYS_STATE:
            # Not a VTOL (MAV_VTOL_STATE_UNDEFINED); the simulated vehicle is always flying.
            return mav.extended_sys_state_encode(
                mavlink.MAV_VTOL_STATE_UNDEFINED, mavlink.MAV_LANDED_STATE_IN_AIR
            )
        if msg_id == MSG_HOME_POSITION:
            o = self.scenario.origin
            return mav.home_position_encode(
                units.deg_to_deg_e7(o.lat_deg),
                units.deg_to_deg_e7(o.lon_deg),
                units.m_to_mm(o.alt_m),
                0.0,
                0.0,
                0.0,
                [1.0, 0.0, 0.0, 0.0],
                0.0,
                0.0,
                0.0,
                int(self.sim_time * 1e6),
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
            if self.profile.autopilot == mavlink.MAV_AUTOPILOT_PX4:
                caps |= mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
            else:
                caps |= mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
            return mav.autopilot_version_encode(
                caps, self.profile.flight_sw_version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0x0F4E0001
            )
        return None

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

    def send_once(self, link: Link, msg_id: int) -> bool:
        msg = self._message(link, msg_id)
        if msg is None:
            return False
        self._send_or_defer(link, msg)
        return True

    def _send_or_defer(self, link: Link, msg) -> None:
        if self._in_command:
            self._deferred.append(msg)
        else:
            link.vehicle.send(msg)

    def set_message_interval(self, link: Link, msg_id: int, interval_us: float) -> int:
        if msg_id not in self.STREAMABLE or (
            msg_id == MSG_EKF_STATUS_REPORT and self.profile.autopilot != mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
        ) or (msg_id == MSG_EXTENDED_SYS_STATE and self.profile.autopilot != mavlink.MAV_AUTOPILOT_PX4):
            return FAILED
        if interval_us == -1:
            link.streams.pop(msg_id, None)
            return ACCEPTED
        if interval_us == 0:
            hz = self.default_streams().get(msg_id, 0.0)
            if hz > 0:
                link.streams[msg_id] = [1.0 / hz, self.sim_time]
            else:
                link.streams.pop(msg_id, None)
            return ACCEPTED
        if interval_us < 0:
            return DENIED
        interval = max(interval_us * 1e-6, self.dt)  # no faster than the simulation step
        link.streams[msg_id] = [interval, self.sim_time]
        return ACCEPTED

    def get_message_interval(self, link: Link, msg_id: int) -> int:
        if msg_id not in self.STREAMABLE:
            interval = 0  # MESSAGE_INTERVAL: 0 = not available
        elif msg_id in link.streams:
            interval = int(round(link.streams[msg_id][0] * 1e6))
        else:
            interval = -1  # -1 = stream disabled
        self._send_or_defer(link, link.vehicle.message_interval_encode(msg_id, interval))
        return ACCEPTED

    def _request_data_stream(self, link: Link, msg) -> None:
        # ArduPilot honours REQUEST_DATA_STREAM (MAVProxy uses it); MAV_DATA_STREAM groups per
        # GCS_MAVLINK stream table: EXTENDED_STATUS (2) SYS_STATUS, GPS_RAW_INT, EKF_STATUS_REPORT;
        # POSITION (6) GLOBAL_POSITION_INT, LOCAL_POSITION_NED; EXTRA1 (10) ATTITUDE; ALL (0).
        if self.profile.autopilot != mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA:
            return
        groups = {
            2: (MSG_SYS_STATUS, MSG_GPS_RAW_INT, MSG_EKF_STATUS_REPORT),
            6: (MSG_GLOBAL_POSITION_INT, MSG_LOCAL_POSITION_NED),
            10: (MSG_ATTITUDE,),
        }
        ids = (
            [i for g in groups.values() for i in g]
            if msg.req_stream_id == 0
            else groups.get(msg.req_stream_id, ())
        )
        for mid in ids:
            if msg.start_stop and msg.req_message_rate > 0:
                link.streams[mid] = [1.0 / msg.req_message_rate, self.sim_time]
            elif not msg.start_stop:
                link.streams.pop(mid, None)

    @property
    def ekf_ready(self) -> bool:
        return self.sim_time >= self.scenario.run.ekf_ready_s

    # ----- parameters -----
    def _param_value(self, link: Link, name: str) -> None:
        names = list(self.firmware.params)
        value, ptype = self.firmware.params[name]
        if self.profile.autopilot == mavlink.MAV_AUTOPILOT_PX4 and ptype == mavlink.MAV_PARAM_TYPE_INT32:
            # PX4 encodes integer parameters bytewise in the float field
            # (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE)
            wire = struct.unpack("<f", struct.pack("<i", int(value)))[0]
        else:
            wire = float(value)
        link.vehicle.send(
            link.vehicle.param_value_encode(name.encode(), wire, ptype, len(names), names.index(name))
        )

    def _handle_param(self, link: Link, msg) -> None:
        kind = msg.get_type()
        params = self.firmware.params
        if kind == "PARAM_REQUEST_LIST":
            for name in params:
                self._param_value(link, name)
        elif kind == "PARAM_REQUEST_READ":
            names = list(params)
            name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode(errors="replace")
            if msg.param_index >= 0 and msg.param_index < len(names):
                name = names[msg.param_index]
            if name in params:
                self._param_value(link, name)
        elif kind == "PARAM_SET":
            name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode(errors="replace")
            if name in params:
                _, ptype = params[name]
                value = msg.param_value
                if (
                    self.profile.autopilot == mavlink.MAV_AUTOPILOT_PX4
                    and ptype == mavlink.MAV_PARAM_TYPE_INT32
                ):
                    value = struct.unpack("<i", struct.pack("<f", value))[0]
                if math.isfinite(value):
                    params[name] = (value, ptype)
                self._param_value(link, name)

    # ----- receiving -----
    def _addressed_to_us(self, msg) -> bool:
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        return ts in (0, VEHICLE_SYSID) and tc in (0, VEHICLE_COMPID)

    def _route(self, link: Link, msg) -> None:
        """Route like ArduPilot: forward messages of other systems/components to the other links."""
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if src == (VEHICLE_SYSID, VEHICLE_COMPID):
            return
        link.seen.add(src)
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        if ts == VEHICLE_SYSID and tc == VEHICLE_COMPID:
            return  # addressed to the autopilot itself: consumed here
        buf = bytes(msg.get_msgbuf())
        for other in self.links:
            if other is not link and other.connected:
                other.write_raw(buf)

    def _take_external_target(self, msg) -> None:
        """With --target external: a target message forwarded from the emitter becomes the target's truth.

        The target is what was published: the state is taken as the target's at the simulated time it
        arrives here (the moment it is forwarded, the moment the companion is given it), then moved
        along its published velocity. The publisher's stamp is only compared with this clock (the
        statistics are logged with -v); a publisher is never trusted to know this clock better than it.
        """
        src = msg.get_srcSystem()
        if src == VEHICLE_SYSID:
            return
        kind = msg.get_type()
        if kind != "ADSB_VEHICLE":
            if self._ext_sysid is None:
                self._ext_sysid = src  # the first system publishing a target is the target
            elif src != self._ext_sysid:
                return
        fix = decode_target_message(msg, self.frame, self.scenario.target.icao)
        if fix is None:
            return
        t = self.sim_time
        if self._ext is None:
            self.log(f"external target: first {kind} from system {src}; the ground truth follows it")
        else:
            last = self._ext[1].stamp_s
            if fix.stamp_s is not None and last is not None and fix.stamp_s < last:
                return  # older than the state already taken (a late duplicate)
        self._ext = (t, fix)
        self._ext_count += 1
        if fix.stamp_s is not None:
            err = fix.stamp_s - t
            self._ext_stamp_n += 1
            self._ext_stamp_sq += err * err
            self._ext_stamp_max = max(self._ext_stamp_max, abs(err))

    def _external_sample(self, t: float) -> TargetSample:
        """The external target at simulated time ``t``: its last published state moved along its velocity."""
        t_r, fix = self._ext
        dt = t - t_r
        v_e, v_n = fix.v_east_m_s, fix.v_north_m_s
        speed = math.hypot(v_e, v_n)
        if speed > 1e-3:
            heading = math.atan2(v_n, v_e)  # guidance angle: CCW from east
        elif fix.heading_ned_rad is not None:
            heading = units.ned_heading_to_guidance(fix.heading_ned_rad)
        else:
            heading = self.target_sample.heading_rad
        return TargetSample(t, fix.east_m + v_e * dt, fix.north_m + v_n * dt, fix.up_m, speed, heading, 0.0)

    def external_target_stats(self) -> dict:
        """Messages taken from the external target and how their stamps compared with this clock."""
        n = self._ext_stamp_n
        return {
            "messages": self._ext_count,
            "system": self._ext_sysid,
            "stamp_error_rms_s": math.sqrt(self._ext_stamp_sq / n) if n else None,
            "stamp_error_max_s": self._ext_stamp_max if n else None,
        }

    def _handle(self, link: Link, msg) -> None:
        kind = msg.get_type()
        self._route(link, msg)
        if self.target_mode == "external" and kind in _TARGET_MESSAGES:
            self._take_external_target(msg)
            return
        if kind in ("COMMAND_LONG", "COMMAND_INT"):
            if not self._addressed_to_us(msg):
                return
            if kind == "COMMAND_LONG":
                p = [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7]
            else:
                p = [msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z]
            self._in_command = True
            try:
                result = self.firmware.handle_command(link, msg.command, p, kind == "COMMAND_INT", msg)
            finally:
                self._in_command = False
            self.log(f"{kind} {msg.command} p={[round(x, 3) for x in p[:4]]} -> result {result}")
            if result is not None:
                # COMMAND_ACK only on the link the command arrived on, addressed to its sender
                link.vehicle.send(
                    link.vehicle.command_ack_encode(
                        msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
                    )
                )
            # messages a command asked for follow its ACK, as ArduPilot queues them
            for deferred in self._deferred:
                link.vehicle.send(deferred)
            self._deferred.clear()
        elif kind == "SET_MODE":
            if msg.target_system != VEHICLE_SYSID:
                return
            if self.profile.autopilot == mavlink.MAV_AUTOPILOT_PX4:
                cm = msg.custom_mode
                result = (
                    self.firmware.request_mode((cm >> 16) & 0xFF, (cm >> 24) & 0xFF)
                    if msg.base_mode & F_CUSTOM
                    else UNSUPPORTED
                )
                ack_cmd = mavlink.MAV_CMD_DO_SET_MODE
            else:
                result = (
                    self.firmware.request_mode(msg.custom_mode) if msg.base_mode & F_CUSTOM else UNSUPPORTED
                )
                # GCS_MAVLINK::handle_set_mode answers with a COMMAND_ACK whose command is the message id (11)
                ack_cmd = mavlink.MAVLINK_MSG_ID_SET_MODE
            link.vehicle.send(
                link.vehicle.command_ack_encode(
                    ack_cmd, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
                )
            )
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            if self._addressed_to_us(msg):
                self.firmware.handle_set_position_target_local_ned(link, msg)
        elif kind == "SET_ATTITUDE_TARGET":
            if self._addressed_to_us(msg):
                self.firmware.handle_set_attitude_target(link, msg)
        elif kind in ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"):
            if self._addressed_to_us(msg):
                self._handle_param(link, msg)
        elif kind == "REQUEST_DATA_STREAM":
            if self._addressed_to_us(msg):
                self._request_data_stream(link, msg)
        elif kind == "MISSION_REQUEST_LIST":
            # ground stations download the mission on connect: there is none (MISSION_COUNT 0)
            if self._addressed_to_us(msg):
                link.vehicle.send(
                    link.vehicle.mission_count_encode(
                        msg.get_srcSystem(), msg.get_srcComponent(), 0, getattr(msg, "mission_type", 0)
                    )
                )
        elif kind == "TIMESYNC":
            if msg.tc1 == 0:  # a request: answer with our time (ns) and the sender's ts1
                link.vehicle.send(link.vehicle.timesync_encode(int(self.sim_time * 1e9), msg.ts1))

    # ----- simulation -----
    def _publish_target(self) -> None:
        s = self.target_sample
        faults = self.scenario.faults
        f = faults.target_dropout_s
        if f is not None and f[0] <= self.sim_time < f[1]:
            return
        stamp_ms = self.time_boot_ms
        if self._published_truth is not None:
            s = self._published_truth.at(self.sim_time - faults.target_delay_s)
            stamp_ms = max(0, int(round(s.t_s * 1000)))  # the time of the state it carries
        if faults.target_noise_m > 0.0:
            de, dn = faults.target_noise_m * self._target_noise.standard_normal(2)
            s = dataclasses.replace(s, east_m=s.east_m + de, north_m=s.north_m + dn)
        if self._outliers and self._outliers[0] <= self.sim_time + 1e-9:
            self._outliers.pop(0)
            s = dataclasses.replace(s, east_m=s.east_m + faults.target_outlier_m)
            self.log(f"target outlier published at {self.sim_time:.2f} s: {faults.target_outlier_m:g} m east")
        for link in self.links:
            if link.connected:
                for msg in encode_target_messages(
                    link.target, self.frame, s, stamp_ms, self.target_as, self.scenario.target.icao
                ):
                    link.target.send(msg)

    def _sample_truth(self) -> None:
        v = self.vehicle
        s = self.target_sample
        speed = v.ground_speed_m_s
        gamma_p = units.ned_heading_to_guidance(v.course_ned_rad)
        pursuer = PlanarState(v.east, v.north, max(speed, 1e-6), gamma_p)
        target = PlanarState(s.east_m, s.north_m, s.speed_m_s, s.heading_rad)
        t = self.sim_time
        rng = math.hypot(s.east_m - v.east, s.north_m - v.north)
        # rho against the shape: r_d at the true bearing of the vehicle seen from the target.
        r_d = self.scenario.reference.range_at(t, math.atan2(v.north - s.north_m, v.east - s.east_m),
                                               s.heading_rad)
        sigma = relative_state(pursuer, target).look_angle_rad if rng > 1e-6 else 0.0
        rho, a_p, sat = rng - r_d, v.lateral_accel, bool(v.saturated)
        self._truth_rows.append((t, rho, a_p, sigma, sat, rng))
        if self._csv is not None:
            two_pi = 2.0 * math.pi
            # repr: the shortest text that reads back as the same float, so metrics recomputed from the
            # file equal the report's
            row = (
                repr(t),
                str(self.time_boot_ms),
                repr(v.east),
                repr(v.north),
                repr(v.up),
                repr(v.course_ned_rad % two_pi),
                repr(speed),
                repr(a_p),
                repr(s.east_m),
                repr(s.north_m),
                repr(units.guidance_heading_to_ned(s.heading_rad) % two_pi),
                repr(s.speed_m_s),
                repr(rng),
                repr(r_d),
                repr(rho),
                repr(sigma),
                self.firmware.mode,
                "1" if sat else "0",
            )
            self._csv.write(",".join(row) + "\n")

    def _step(self) -> None:
        self.vehicle.step(self.dt)
        self.step_index += 1
        t = self.sim_time
        if self._ext is not None:
            self.target_sample = self._external_sample(t)
        else:
            self.target_sample = self.target_truth.at(t)
        while self._pilot_switches and self._pilot_switches[0][0] <= t + 1e-9:
            _, name = self._pilot_switches.pop(0)
            if (
                name == "OFFBOARD"
                and isinstance(self.firmware, PX4Firmware)
                and not self.firmware.offboard_available
            ):
                self.log("pilot asked for OFFBOARD without a setpoint stream: refused")
            else:
                self.firmware.enter_mode(name, "pilot")
        self.firmware.on_step(t)
        if self.step_index % self._truth_every == 0:
            self._sample_truth()
        if self.target_mode == "internal" and t + 1e-9 >= self._next_target_t:
            self._publish_target()
            self._next_target_t += 1.0 / self.scenario.target.rate_hz
            if self._next_target_t < t:
                self._next_target_t = t + 1.0 / self.scenario.target.rate_hz
        for link in self.links:
            if not link.connected:
                continue
            for sev, text in self._pending_text:
                link.vehicle.send(link.vehicle.statustext_encode(sev, text.encode()[:50]))
            for msg_id, sched in link.streams.items():
                if t + 1e-9 >= sched[1]:
                    msg = self._message(link, msg_id)
                    if msg is not None:
                        link.vehicle.send(msg)
                        if msg_id == MSG_GLOBAL_POSITION_INT and self.lockstep is not None:
                            self.lockstep.position_sent(link.index, msg.time_boot_ms, time.monotonic())
                    sched[1] += sched[0]
                    if sched[1] < t:
                        sched[1] = t + sched[0]
        self._pending_text.clear()
        if self.verbose and t + 1e-9 >= self._next_status_t:
            self._next_status_t += self.status_every_s
            self._print_status()

    def _print_status(self) -> None:
        v = self.vehicle
        s = self.target_sample
        rng = math.hypot(s.east_m - v.east, s.north_m - v.north)
        rho = rng - self.scenario.reference.range_at(
            self.sim_time, math.atan2(v.north - s.north_m, v.east - s.east_m), s.heading_rad)
        wall = time.monotonic() - self.clock_start_wall if self.clock_start_wall else 0.0
        rate = self.sim_time / wall if wall > 0 else 0.0
        extra = ""
        if self.target_mode == "external":
            extra = f" target=external({self._ext_count} msgs)" if self._ext else " target=scenario(none yet)"
        print(
            f"[fake {self.profile.name}] t={self.sim_time:7.2f}s mode={self.firmware.mode:<9} "
            f"range={rng:7.1f}m rho={rho:+7.2f}m a_lat={v.lateral_accel:+6.2f}m/s^2 "
            f"speed={v.ground_speed_m_s:5.1f}m/s links={sum(lk.connected for lk in self.links)} "
            f"x{rate:4.1f}{extra}",
            file=self.log_stream,
            flush=True,
        )

    def request_stop(self, reason: str = "stop requested") -> None:
        self._stop = True
        self._stop_reason = reason

    # ----- main loop -----
    def run(self) -> dict | None:
        """Run until the duration is simulated (or a stop is requested); returns the metrics dict."""
        sel = selectors.DefaultSelector()
        registered: dict[socket.socket, Link] = {}

        def sync_selector() -> None:
            wanted = {f: lk for lk in self.links for f in lk.fileobjs()}
            for f in list(registered):
                if f not in wanted or f.fileno() < 0:
                    try:
                        sel.unregister(f)
                    except (KeyError, ValueError):
                        pass
                    del registered[f]
            for f, lk in wanted.items():
                if f not in registered:
                    sel.register(f, selectors.EVENT_READ, lk)
                    registered[f] = lk

        n_steps = int(round(self.duration_s / self.dt))
        wall_start = time.monotonic()
        if not self.wait_for_client:
            self.started_wall = self.clock_start_wall = wall_start
        lockstep = self.lockstep
        held = False
        try:
            while not self._stop and self.step_index < n_steps:
                sync_selector()
                now = time.monotonic()
                if self.started_wall is None:
                    timeout = 0.05
                else:
                    next_wall = self.started_wall + (self.step_index + 1) * self.dt / self.speedup
                    timeout = max(0.0, next_wall - now)
                    if held:  # waiting for the companion's answer: wake up for it, or at the timeout
                        timeout = max(timeout, lockstep.release_s() - now)
                for key, _ in sel.select(timeout):
                    link: Link = key.data
                    for msg in link.read(key.fileobj):
                        if lockstep is not None:
                            lockstep.received(link.index, msg, time.monotonic())
                        self._handle(link, msg)
                if self.started_wall is None:
                    if any(lk.connected for lk in self.links):
                        self.started_wall = self.clock_start_wall = time.monotonic()
                        self.log("first client connected: simulated clock starts")
                        for lk in self.links:
                            if lk.connected:
                                lk.streams = {
                                    mid: [1.0 / hz, 0.0]
                                    for mid, hz in self.default_streams().items()
                                    if hz > 0
                                }
                                self.send_once(lk, MSG_HOME_POSITION)
                    else:
                        continue
                if lockstep is not None:
                    for lk in self.links:
                        if not lk.connected:
                            lockstep.forget(lk.index)
                    now = time.monotonic()
                    was_held, held = held, lockstep.holding(now)
                    behind = now - (self.started_wall + self.step_index * self.dt / self.speedup)
                    if was_held and not held and behind > 0.0:
                        # Lockstep: the time spent waiting is not made up by a burst of steps; simulated
                        # time resumes at speedup from here.
                        self.started_wall += behind
                # catch up with the wall clock: the target step index is absolute, so no drift accumulates
                due = int((time.monotonic() - self.started_wall) * self.speedup / self.dt)
                budget = 200  # at most this many steps before servicing the sockets again
                while (not held and self.step_index < min(due, n_steps) and budget > 0
                       and not self._stop):
                    self._step()
                    budget -= 1
                    if lockstep is not None and lockstep.holding(time.monotonic()):
                        held = True
                        break
                for lk in self.links:
                    lk.flush()
                if self._csv is not None and time.monotonic() - self._csv_flushed >= TRUTH_FLUSH_WALL_S:
                    self._csv.flush()
                    self._csv_flushed = time.monotonic()
        finally:
            for lk in self.links:
                lk.flush()
            sel.close()
            self._close_recording()
        if self._stop_reason:
            self.log(self._stop_reason)
        if lockstep is not None:
            st = lockstep.stats()
            wall = time.monotonic() - self.clock_start_wall if self.clock_start_wall else 0.0
            print(f"[fake {self.profile.name}] lockstep: {st['answered']} positions answered, "
                  f"{st['timeouts']} timeouts, {st['waited_s']:.2f} s of wall time waiting; "
                  f"{self.sim_time:.2f} s simulated, x{self.sim_time / wall if wall > 0 else 0.0:.2f} "
                  "of wall time", file=self.log_stream, flush=True)
        if self.target_mode == "external":
            st = self.external_target_stats()
            if st["messages"]:
                stamps = (
                    f"; stamps minus this clock: RMS {st['stamp_error_rms_s']:.3f} s, "
                    f"max {st['stamp_error_max_s']:.3f} s"
                    if st["stamp_error_rms_s"] is not None
                    else ""
                )
                self.log(f"external target: {st['messages']} messages from system {st['system']}{stamps}")
            else:
                self.log("external target: no target message arrived; the truth is the scenario's target")
        return self.metrics()

    def metrics(self) -> dict | None:
        """Ground-truth metrics with the keys of ``enclose sim --json``; None before two samples exist."""
        if len(self._truth_rows) < 2:
            return None
        cols = list(zip(*self._truth_rows, strict=True))
        t, rho, a_p, sigma, sat, rng = (np.asarray(c) for c in cols)
        m = compute_metrics(t, rho, a_p, sigma, sat, rng).as_dict()
        wall = time.monotonic() - self.clock_start_wall if self.clock_start_wall else 0.0
        m["wall_time_s"] = wall
        return m

    @property
    def truth(self) -> dict[str, np.ndarray]:
        names = ("t", "rho", "a_P", "sigma", "saturated", "range")
        cols = list(zip(*self._truth_rows, strict=True)) if self._truth_rows else [()] * len(names)
        return {n: np.asarray(c) for n, c in zip(names, cols, strict=True)}

    def close(self) -> None:
        self._close_recording()
        for lk in self.links:
            lk.close()


def install_signal_handlers(ap: FakeAutopilot) -> None:
    """SIGINT / SIGTERM end the run cleanly (the report is still written)."""

    def handler(signum, _frame):
        ap.request_stop(f"stopped by signal {signal.Signals(signum).name}")

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)


def write_report(path: str, metrics: dict | None) -> None:
    with open(path, "w", encoding="utf-8") as fh:
        json.dump(metrics if metrics is not None else {}, fh, indent=2)
        fh.write("\n")
