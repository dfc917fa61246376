"""Fuzzing the companion's input path: hostile bytes through the real decode and handling, setpoints checked.

One :class:`FuzzRig` is one companion (:class:`companion.loop.Companion`, a shipped configuration) behind a
real :class:`companion.mavlink.link.MavLink` given an in-memory transport instead of a socket: every
datagram given to :meth:`FuzzRig.feed` goes through the link's own read (MAVLink 2 parsing, bad-frame
counting), then :meth:`Companion.handle` and :meth:`Companion.tick`, as the live loop
(:func:`companion.loop.run_loop`) does, but without its last-resort ``except``: an exception escapes to
the caller. Every message the companion sends goes through the link's packing and is checked by
:class:`SetpointCheck`: finite fields, and the setpoints within the configuration's limits.

The rig flies a vehicle on a circle about a slow target so that the law runs (``drive``), and the hostile
input is mixed in: random bytes, and *mutated valid frames* of every message type the companion reads
(:data:`FUZZ_TYPES`), re-framed with a correct checksum so that the mutation reaches the decoders
instead of being dropped as a bad CRC (:func:`reframe`), from the vehicle's, the target's or another
system's identity. Used by ``tests/test_fuzz.py`` (hypothesis, a few seconds) and by
``benchmarks/fuzz_inputs.py`` (millions of frames).
"""

from __future__ import annotations

import dataclasses
import math
import random
import struct
from typing import Any

from companion.companion_config import CompanionConfig
from companion.loop import Companion
from companion.mavlink import units
from companion.mavlink.geodesy import GeodeticPoint, LocalFrame
from companion.mavlink.link import MavLink
from companion.mavlink.messages import mavlink2
from companion.mavlink.transport import Transport

__all__ = ["FUZZ_TYPES", "FuzzRig", "SetpointCheck", "SetpointViolation", "reframe", "mutate",
           "guided_mode", "sample_frames"]

# Every message type the companion reads (Companion.handle, targets.decode_target, the vehicle clock) and the
# common telemetry that arrives beside them.
FUZZ_TYPES = (
    "HEARTBEAT", "GLOBAL_POSITION_INT", "COMMAND_ACK", "HOME_POSITION", "FOLLOW_TARGET", "ADSB_VEHICLE",
    "ATTITUDE", "SYS_STATUS", "STATUSTEXT", "POSITION_TARGET_LOCAL_NED", "NAMED_VALUE_FLOAT",
    "LOCAL_POSITION_NED", "GPS_RAW_INT", "EKF_STATUS_REPORT", "COMMAND_LONG", "SET_POSITION_TARGET_LOCAL_NED",
    "TIMESYNC", "SYSTEM_TIME",
)

ORIGIN = GeodeticPoint(-35.363261, 149.165230, 584.0)
_IDS = ((1, 1), (2, 1), (1, 191), (3, 1), (255, 190))  # vehicle, target, the companion itself, others


def guided_mode(profile: str) -> int:
    """HEARTBEAT custom_mode of the guided mode of a companion profile."""
    return {"arducopter": 4, "arduplane": 15, "px4": 6 << 16, "px4_fw": 6 << 16}[profile]


class SetpointViolation(AssertionError):
    """A message from the companion with a non-finite field or a setpoint beyond its limits."""


class SetpointCheck:
    """Checks every message the companion sends; counts setpoints (see the module docstring)."""

    def __init__(self, config: CompanionConfig) -> None:
        v, law = config.vehicle, config.law
        self.speed_max = max(v.speed_m_s, v.min_speed_m_s) * (1 + 1e-6) + 1e-6
        # a_P within the law's limit; with speed keeping, a_P and the along-course part together
        # within [vehicle] speed_accel_m_s2 (companion.setpoints.along_course_accel).
        self.accel_max = max(law.a_max_m_s2, v.speed_accel_m_s2) * (1 + 1e-6) + 1e-6
        # The GUIDED_CHANGE_HEADING limit the profile sends (from the roll limit unless configured).
        lateral = getattr(config.make_profile(), "lateral_accel_limit_m_s2", v.lateral_accel_limit_m_s2)
        self.lateral_limit = (lateral if lateral is not None else math.inf) * (1 + 1e-6) + 1e-6
        self.climb_max = v.max_climb_rate_m_s * (1 + 1e-6) + 1e-6
        self.yaw_rate_max = law.a_max_m_s2 / v.min_speed_m_s * (1 + 1e-6) + 1e-6
        self.setpoints = 0
        self.messages = 0
        self.sent: list[Any] = []  # the last messages sent (at most 100)

    def __call__(self, msg: Any) -> None:
        self.messages += 1
        self.sent.append(msg)
        if len(self.sent) > 100:
            del self.sent[:50]
        for name in msg.fieldnames:
            value = getattr(msg, name)
            values = value if isinstance(value, list | tuple) else (value,)
            for x in values:
                if isinstance(x, float) and not math.isfinite(x):
                    raise SetpointViolation(f"{msg.get_type()}.{name} = {x!r}: {msg}")
        kind = msg.get_type()
        if kind == "SET_POSITION_TARGET_LOCAL_NED":
            self.setpoints += 1
            self._limit(msg, math.hypot(msg.vx, msg.vy), self.speed_max, "horizontal speed")
            self._limit(msg, math.hypot(msg.afx, msg.afy), self.accel_max, "horizontal acceleration")
            self._limit(msg, abs(msg.vz), self.climb_max, "climb rate")
            self._limit(msg, abs(msg.yaw_rate), self.yaw_rate_max, "yaw rate")
        elif kind == "SET_ATTITUDE_TARGET":
            self.setpoints += 1
            self._limit(msg, abs(math.sqrt(sum(q * q for q in msg.q)) - 1.0), 1e-6, "quaternion norm - 1")
            if not 0.0 <= msg.thrust <= 1.0:
                raise SetpointViolation(f"thrust {msg.thrust} outside 0..1: {msg}")
        elif kind == "COMMAND_INT" and msg.command == mavlink2.MAV_CMD_GUIDED_CHANGE_HEADING:
            self.setpoints += 1
            if not 0.0 <= msg.param2 < 360.0:
                raise SetpointViolation(f"heading {msg.param2} outside [0, 360): {msg}")
            self._limit(msg, msg.param3, self.lateral_limit, "heading-change acceleration")

    @staticmethod
    def _limit(msg: Any, value: float, limit: float, what: str) -> None:
        if not value <= limit:
            raise SetpointViolation(f"{what} {value!r} above {limit!r}: {msg}")


class _MemoryTransport(Transport):
    """The link's transport, in memory: datagrams queued by the rig, bytes written are dropped."""

    def __init__(self) -> None:
        self.inbox: list[tuple[bytes, Any]] = []
        self.bytes_written = 0

    def fileobjs(self) -> list[Any]:
        return []

    def read(self) -> list[tuple[bytes, Any]]:
        out, self.inbox = self.inbox, []
        return out

    def write(self, data: bytes, peer: Any = None) -> bool:
        self.bytes_written += len(data)
        return True

    def close(self) -> None:
        pass


def reframe(frame: bytes, payload: bytes | None = None, *, seq: int | None = None,
            ids: tuple[int, int] | None = None) -> bytes:
    """A MAVLink 2 frame with another payload, sequence or sender, and a correct checksum.

    ``frame``: an unsigned MAVLink 2 frame of a known message id (its CRC_EXTRA is looked up).
    """
    msgid = frame[7] | frame[8] << 8 | frame[9] << 16
    body = bytes(frame[10:10 + frame[1]]) if payload is None else bytes(payload[:255])
    header = bytearray(frame[:10])
    header[1] = len(body)
    header[2] = 0  # no signature follows
    if seq is not None:
        header[4] = seq & 0xFF
    if ids is not None:
        header[5], header[6] = ids
    crc = mavlink2.x25crc(bytes(header[1:]) + body)
    crc.accumulate(bytes([mavlink2.mavlink_map[msgid].crc_extra]))
    return bytes(header) + body + struct.pack("<H", crc.crc)


def mutate(frame: bytes, rng: random.Random) -> bytes:
    """One mutation of a valid frame: payload bytes flipped/replaced/extended/truncated (checksum made
    valid again), special float values written into the payload, the sender changed, or the raw frame
    damaged (checksum left broken), cut, or doubled."""
    payload = bytearray(frame[10:10 + frame[1]])
    choice = rng.random()
    if choice < 0.30:
        for _ in range(rng.randint(1, 4)):
            if payload:
                payload[rng.randrange(len(payload))] = rng.randrange(256)
        return reframe(frame, bytes(payload), ids=rng.choice(_IDS))
    if choice < 0.50:
        specials = (math.nan, math.inf, -math.inf, 1e38, -1e38, 3.4e38, 1e-45, 0.0, -0.0)
        for _ in range(rng.randint(1, 3)):
            if len(payload) >= 4:
                at = rng.randrange(len(payload) - 3)
                payload[at:at + 4] = struct.pack("<f", rng.choice(specials))
        return reframe(frame, bytes(payload))
    if choice < 0.62:
        for _ in range(rng.randint(1, 2)):
            if len(payload) >= 4:
                at = rng.randrange(len(payload) - 3)
                payload[at:at + 4] = struct.pack("<I", rng.choice((0, 1, 0x7FFFFFFF, 0x80000000, 0xFFFFFFFF)))
        return reframe(frame, bytes(payload), ids=rng.choice(_IDS))
    if choice < 0.72:
        cut = rng.randrange(len(payload) + 1)
        extra = bytes(rng.randrange(256) for _ in range(rng.randrange(8)))
        return reframe(frame, bytes(payload[:cut]) + extra, seq=rng.randrange(256))
    if choice < 0.82:
        raw = bytearray(frame)
        raw[rng.randrange(len(raw))] ^= 1 << rng.randrange(8)
        return bytes(raw)
    if choice < 0.92:
        return frame[:rng.randrange(1, len(frame))]
    return frame + frame[:rng.randrange(len(frame) + 1)]


def sample_frames() -> dict[str, bytes]:
    """One valid, plausible frame of every :data:`FUZZ_TYPES` type (the mutation seeds)."""
    enc = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    m = mavlink2
    msgs = [
        m.MAVLink_heartbeat_message(2, 3, 217, 4, 4, 3),
        m.MAVLink_global_position_int_message(123_456, -353632610, 1491652300, 604_000, 20_000, 800, 10, 0,
                                              9000),
        m.MAVLink_command_ack_message(511, 0),
        m.MAVLink_home_position_message(-353632610, 1491652300, 584_000, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0),
        m.MAVLink_follow_target_message(123_456, 7, -353632610, 1491652300, 594.0, [1.0, 2.0, 0.0],
                                        [0.1, 0.0, 0.0], [1, 0, 0, 0], [0, 0, 0], [0, 0, 0], 0),
        m.MAVLink_adsb_vehicle_message(0xABCDE, -353632610, 1491652300, 1, 594_000, 9000, 200, 0, b"TGT",
                                       0, 1, 1 | 2 | 4 | 8, 0),
        m.MAVLink_attitude_message(123_456, 0.1, 0.0, 1.5, 0.0, 0.0, 0.2),
        m.MAVLink_sys_status_message(1, 1, 1, 200, 12600, 1000, 100, 0, 0, 0, 0, 0, 0),
        m.MAVLink_statustext_message(4, b"PreArm: fuzz", 0, 0),
        m.MAVLink_position_target_local_ned_message(123_456, 1, 3079, 0, 0, 0, 8.0, 0, 0, 0.5, 0, 0, 0, 0),
        m.MAVLink_named_value_float_message(123_456, b"rho", 0.25),
        m.MAVLink_local_position_ned_message(123_456, 10.0, 20.0, -20.0, 8.0, 0.0, 0.0),
        m.MAVLink_gps_raw_int_message(123_456_000, 3, -353632610, 1491652300, 604_000, 121, 200, 800, 9000,
                                      10),
        m.MAVLink_ekf_status_report_message(831, 0.02, 0.02, 0.02, 0.02, 0.0),
        m.MAVLink_command_long_message(1, 191, 176, 0, 1, 4, 0, 0, 0, 0, 0),
        m.MAVLink_set_position_target_local_ned_message(123_456, 1, 1, 1, 1031, 0, 0, 0, 8, 0, 0, 0, 0, 0, 0,
                                                        0.1),
        m.MAVLink_timesync_message(0, 123),
        m.MAVLink_system_time_message(1_700_000_000_000_000, 123_456),
    ]
    out = {msg.get_type(): bytes(msg.pack(enc)) for msg in msgs}
    assert set(out) == set(FUZZ_TYPES)
    return out


class FuzzRig:
    """One companion behind an in-memory link; :meth:`drive` flies it, :meth:`feed` hands it datagrams."""

    def __init__(self, config: CompanionConfig, *, target_form: str | None = None,
                 icao: int = 0xABCDE) -> None:
        if target_form is not None:
            config = dataclasses.replace(config, target=dataclasses.replace(
                config.target, kind=target_form, icao_address=icao if target_form == "adsb" else 0))
        self.config = config
        self.form = config.target.kind
        self.icao = icao
        self.check = SetpointCheck(config)
        self.host_s = 1_800_000_000.0
        self._memory = _MemoryTransport()
        self.link = MavLink("udpin:127.0.0.1:14550", name="vehicle", system_id=config.link.system_id,
                            component_id=config.link.component_id,
                            peer_system_id=config.link.vehicle_system_id, clock=lambda: self.host_s,
                            transport=self._memory)

        def send(msg: Any) -> None:
            self.check(msg)
            self.link.send(msg)

        self.companion = Companion(config, send, host_clock=lambda: self.host_s)
        self.frames = 0
        self._vehicle = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        self._target = mavlink2.MAVLink(None, srcSystem=config.target.system_id, srcComponent=1)
        self._frame = LocalFrame(ORIGIN)
        self.mode = guided_mode(config.vehicle.profile)  # the HEARTBEAT custom_mode drive() sends
        self._t_ms = 1000
        self._k = 0

    def feed(self, datagram: bytes) -> None:
        """One datagram through the link's read, the companion's handling and its housekeeping."""
        self.frames += 1
        self._memory.inbox.append((datagram, ("127.0.0.1", 14550)))
        for received in self.link.read():
            self.companion.handle(received)
        self.companion.tick(self.host_s)

    def drive(self, periods: int = 1, period_s: float = 0.05) -> None:
        """Valid traffic: the vehicle on a 35 m circle about a target walking north, in the guided mode."""
        for _ in range(periods):
            self._k += 1
            self._t_ms += int(round(period_s * 1000))
            self.host_s += period_s
            t = self._t_ms / 1000.0
            if self._k % 5 == 1:
                self.feed(bytes(self._vehicle.heartbeat_encode(2, 3, 217, self.mode, 4).pack(self._vehicle)))
            tn = 0.5 * t
            for msg in self._target_messages(0.0, tn, 0.5, math.pi / 2):
                self.feed(bytes(msg.pack(self._target)))
            w = 8.0 / 35.0
            east, north = 35.0 * math.cos(w * t), tn + 35.0 * math.sin(w * t)
            ve, vn = -8.0 * math.sin(w * t), 0.5 + 8.0 * math.cos(w * t)
            geo = self._frame.to_geodetic(east, north, 20.0)
            heading = math.atan2(ve, vn) % (2 * math.pi)
            pos = self._vehicle.global_position_int_encode(
                self._t_ms & 0xFFFFFFFF, units.deg_to_deg_e7(geo.lat_deg), units.deg_to_deg_e7(geo.lon_deg),
                units.m_to_mm(geo.alt_m), units.m_to_mm(20.0), units.m_s_to_cm_s(vn), units.m_s_to_cm_s(ve),
                0, units.rad_to_cdeg(heading))
            self.feed(bytes(pos.pack(self._vehicle)))

    def _target_messages(self, east: float, north: float, speed: float, heading: float) -> list:
        from sim.fake.target_codec import encode_target_messages
        from sim.scenario import TargetSample

        sample = TargetSample(self._t_ms / 1000.0, east, north, 10.0, speed, heading, 0.0)
        msgs = encode_target_messages(self._target, self._frame, sample, self._t_ms, self.form, self.icao)
        return msgs
