"""The PX4 vehicle link through MAVSDK (``[link] backend = "mavsdk"``): the same companion, another edge.

:class:`MavsdkLink` stands where :class:`~companion.mavlink.link.MavLink` stands for the vehicle: the
companion (:class:`companion.loop.Companion`), its engagement logic, estimator, recording and replay are
unchanged; they see :class:`~companion.mavlink.messages.Received` messages and send pymavlink messages.
This module turns MAVSDK's plugins into the former and the latter into MAVSDK calls:

=============================================  ==============================================================
companion side (pymavlink message)             MAVSDK
=============================================  ==============================================================
GLOBAL_POSITION_INT received                   ``MavlinkDirect.subscribe_message("GLOBAL_POSITION_INT")``:
                                               the frame ``Telemetry.position`` decodes, with its
                                               ``time_boot_ms`` (``Telemetry.Position`` carries no time
                                               stamp, and the law is stepped on the vehicle's clock)
HEARTBEAT received (mode, armed)               ``Telemetry.subscribe_flight_mode`` / ``subscribe_armed``
                                               (one per HEARTBEAT of the autopilot): custom_mode from
                                               :data:`~companion.mavlink.profiles.PX4_CUSTOM_MODE_OF_FLIGHT_MODE`
COMMAND_ACK, HOME_POSITION received            ``MavlinkDirect`` (the autopilot's own frames)
SET_POSITION_TARGET_LOCAL_NED sent             ``Offboard.set_velocity_ned(VelocityNedYaw)`` (mask 2503;
                                               the pre-OFFBOARD hold, mask 1479 with zero yaw rate, as the
                                               present yaw)
SET_ATTITUDE_TARGET sent (fixed wing)          ``Offboard.set_attitude(Attitude)`` (mask 7 either way)
DO_SET_MODE OFFBOARD                           ``Offboard.start()`` (after a first setpoint: the companion
                                               streams ``stream_before_engage_s`` before asking)
DO_SET_MODE HOLD (the safe command)            ``Offboard.stop()`` (ends the stream, requests Hold)
COMPONENT_ARM_DISARM                           ``Action.arm()``
SET_MESSAGE_INTERVAL GLOBAL_POSITION_INT       ``Telemetry.set_rate_position()``
anything else (STATUSTEXT, other intervals)    ``MavlinkDirect.send_message``
our HEARTBEAT                                  not sent: MAVSDK sends its own (companion computer)
=============================================  ==============================================================

The plugin calls that wait for the autopilot (start, stop, arm, set_rate) are made ``_async``: the loop
never blocks on them; their results come back as the autopilot's own COMMAND_ACK.

Offboard stream. MAVSDK re-sends the last setpoint at 20 Hz by itself until ``Offboard.stop()``, so PX4's
own offboard-loss failsafe (COM_OF_LOSS_T) never fires while the process lives. Where the pymavlink path
simply stops sending (stale data, ``stale.action = "autopilot_timeout"``) and PX4 flies the last setpoint
for COM_OF_LOSS_T before its failsafe, this link stops the plugin once the companion has sent no setpoint
for the profile's ``setpoint_timeout_s`` of vehicle time (of host time if no position arrives either)
while the vehicle is in OFFBOARD: the vehicle sees the same last setpoint for the same time, then Hold.
A pilot's mode change ends MAVSDK's re-sending by itself, and the companion stops at the first HEARTBEAT
in another mode, as with pymavlink.

mavsdk is an optional dependency (``pip install -e '.[mavsdk]'``): this module imports it only when a
link is opened, and :func:`mavsdk_available` says why it cannot be.
"""

from __future__ import annotations

import json
import math
import os
import queue
import threading
import time
from collections.abc import Callable
from typing import Any

from companion.mavlink import units
from companion.mavlink.messages import Received, mavlink2
from companion.mavlink.profiles import (
    PX4_CUSTOM_MODE_OF_FLIGHT_MODE,
    TYPE_MASK_VEL_YAW,
    TYPE_MASK_VEL_YAW_RATE,
    Px4Profile,
)
from companion.mavlink.transport import LinkError, parse_connection

__all__ = ["MavsdkLink", "mavsdk_available", "mavsdk_url", "config_problem", "REQUIREMENT"]

REQUIREMENT = "mavsdk>=4,<5"  # the native binding (pyproject extra "mavsdk")
_PROFILES = ("px4", "px4_fw")
# Frames the companion reads from the autopilot besides positions and modes.
_DIRECT_TYPES = ("GLOBAL_POSITION_INT", "COMMAND_ACK", "HOME_POSITION")


def mavsdk_available() -> str | None:
    """None if the mavsdk binding imports, else the reason (one line)."""
    try:
        import mavsdk  # noqa: F401
        from mavsdk.plugins.offboard import Offboard  # noqa: F401
    except ImportError as exc:
        return (f"the mavsdk backend needs the optional extra: pip install -e '.[mavsdk]' ({REQUIREMENT}); "
                f"import failed: {exc}")
    except OSError as exc:  # the bundled native library cannot be loaded on this machine
        return f"the mavsdk binding is installed but its native library does not load: {exc}"
    return None


def config_problem(link: Any, profile: str, target: Any) -> str | None:
    """What in a configuration the mavsdk backend cannot do (None: nothing)."""
    if profile not in _PROFILES:
        return (f"[link] backend = 'mavsdk' drives PX4 (profile px4 or px4_fw), not {profile!r}; use "
                "backend = 'pymavlink'")
    if link.signing_key_file:
        return ("[link] signing_key_file: the mavsdk backend does not sign the vehicle link; use backend = "
                "'pymavlink' for a signed link")
    if target.kind == "adsb" or target.link == "vehicle":
        return ("[target]: with backend = 'mavsdk' MAVSDK owns the vehicle link and passes on no other "
                "system's frames; the target needs its own link ([link] target_connect, [target] link = "
                "'any' or 'target', kind global_position_int or follow_target)")
    return None


def mavsdk_url(url: str) -> str:
    """Our connection string (``udpin:HOST:PORT``, ``tcp:HOST:PORT``, ...) as a MAVSDK connection URL."""
    spec = parse_connection(url)
    if spec.kind == "serial":
        return f"serial://{spec.device}:{spec.baud}"
    scheme = {"udpin": "udpin", "udpout": "udpout", "tcp": "tcpout", "tcpin": "tcpin"}[spec.kind]
    return f"{scheme}://{spec.host}:{spec.port}"


class _Encoder:
    """Packs the synthesized frames (pymavlink objects with a header and a buffer, as a link delivers)."""

    def __init__(self, system_id: int, component_id: int) -> None:
        self.mav = mavlink2.MAVLink(None, srcSystem=system_id, srcComponent=component_id)

    def frame(self, msg: Any) -> Any:
        msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        # What a parser would have produced: the packed buffer and the header fields read back.
        return self.mav.decode(msg.get_msgbuf())


class MavsdkLink:
    """The vehicle link over MAVSDK; polled like :class:`~companion.mavlink.link.MavLink`.

    ``mavsdk_module``: the ``mavsdk`` package (tests pass another implementation of the same calls).
    """

    COUNTERS = ("bad", "junk", "unsigned", "badsig", "impostor", "other")

    def __init__(self, url: str, *, profile: Px4Profile, name: str = "vehicle", system_id: int = 1,
                 component_id: int = 191, peer_system_id: int = 1, peer_component_id: int = 1,
                 clock: Callable[[], float] = time.monotonic, on_event: Callable[[str], None] | None = None,
                 mavsdk_module: Any = None) -> None:
        if mavsdk_module is None:
            reason = mavsdk_available()
            if reason:
                raise LinkError(reason)
            import mavsdk as mavsdk_module
        self._m = mavsdk_module
        self.name, self.url = name, url
        self.clock, self.on_event = clock, on_event
        self.signed = False
        self.counts = dict.fromkeys(self.COUNTERS, 0)
        self.profile = profile
        self.peer = (peer_system_id, peer_component_id)
        self._encoder = _Encoder(peer_system_id, peer_component_id)
        # What the companion sends is packed with our ids as a pymavlink link would, so the record holds
        # the companion's own frames (replay compares against them); MAVSDK puts its equivalent on the wire.
        self._own = mavlink2.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self._queue: queue.SimpleQueue[tuple[Any, float]] = queue.SimpleQueue()
        self._lock = threading.Lock()  # MAVSDK calls back from its own thread
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_r, False)
        os.set_blocking(self._wake_w, False)
        mavsdk_module.log_subscribe(self._on_log)
        # A companion computer (its HEARTBEAT: MAV_TYPE_ONBOARD_CONTROLLER) with our ids.
        cfg = mavsdk_module.Configuration.create_with_component_type(
            mavsdk_module.ComponentType.COMPANION_COMPUTER)
        cfg.system_id, cfg.component_id = system_id, component_id
        self._mavsdk = mavsdk_module.Mavsdk(cfg)
        result = self._mavsdk.add_any_connection(mavsdk_url(url))
        if getattr(result, "name", "SUCCESS") != "SUCCESS":
            self._mavsdk = None
            self._close_pipe()
            raise LinkError(f"{url}: MAVSDK cannot open the connection: {getattr(result, 'name', result)}")
        self.system = None
        self._flight_mode = None        # last Telemetry.FlightMode name
        self._armed = False
        self._heading_rad = 0.0          # yaw of the last position (the hold setpoint keeps it)
        self._last_setpoint_s: float | None = None   # host time of the companion's last setpoint
        self._vehicle_t_s: float | None = None       # time_boot_ms of the newest position, s
        self._last_setpoint_vehicle_s: float | None = None
        self._streaming = False          # the offboard plugin re-sends a setpoint
        self.mavsdk_setpoints = 0        # setpoints handed to the offboard plugin
        # Wall time from MAVSDK's callback to the loop's read of each frame (benchmarks set a list).
        self.queue_delays_s: list[float] | None = None
        self._reported: set[str] = set()

    # ------------------------------------------------------------------ discovery and callbacks
    def _discover(self) -> None:
        for system in self._mavsdk.get_systems():
            if system.get_system_id() == self.peer[0] and system.has_autopilot():
                self._attach(system)
                return

    def _attach(self, system: Any) -> None:
        from mavsdk.plugins.action import Action
        from mavsdk.plugins.mavlink_direct import MavlinkDirect
        from mavsdk.plugins.offboard import Offboard
        from mavsdk.plugins.telemetry import Telemetry

        self.system = system
        self.telemetry, self.offboard = Telemetry(system), Offboard(system)
        self.action, self.direct = Action(system), MavlinkDirect(system)
        for name in _DIRECT_TYPES:
            self.direct.subscribe_message(name, self._on_direct)
        self.telemetry.subscribe_flight_mode(self._on_flight_mode)
        self.telemetry.subscribe_armed(self._on_armed)
        self._event(f"MAVSDK {self._mavsdk.version()}: autopilot system {self.peer[0]} discovered")

    def _on_log(self, level: Any, text: str, _file: Any = None, _line: Any = None) -> bool:
        # MAVSDK's own log: warnings and errors become link events (each text once), the rest is dropped.
        if getattr(level, "name", "") in ("WARN", "WARNING", "ERR", "ERROR"):
            self._event(f"MAVSDK: {text}", once=f"log {text}")
        return True

    def _push(self, msg: Any) -> None:
        with self._lock:
            self._queue.put((self._encoder.frame(msg), time.monotonic()))
        try:
            os.write(self._wake_w, b"\0")
        except (BlockingIOError, OSError):
            pass  # the pipe is full: the poll is awake anyway

    def _on_direct(self, message: Any, _user: Any = None) -> None:
        if (message.system_id, message.component_id) != self.peer:
            return  # another system's frame on MAVSDK's link: the target is read from its own link
        try:
            fields = json.loads(message.fields_json)
            cls = mavlink2.mavlink_map[int(fields["message_id"])]
            msg = cls(*(_field(fields, name) for name in cls.fieldnames))
        except (ValueError, KeyError, TypeError) as exc:
            self.counts["bad"] += 1
            self._event(f"MAVSDK frame not understood ({message.message_name}): {exc}", once="bad")
            return
        if message.message_name == "GLOBAL_POSITION_INT":
            self._vehicle_t_s = units.ms_to_s(msg.time_boot_ms)
            if msg.hdg != 65535:
                self._heading_rad = units.cdeg_to_rad(msg.hdg)
        self._push(msg)

    def _heartbeat(self) -> Any:
        custom = PX4_CUSTOM_MODE_OF_FLIGHT_MODE.get(self._flight_mode or "", 0)
        base = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
            mavlink2.MAV_MODE_FLAG_SAFETY_ARMED if self._armed else 0)
        fixed_wing = self.profile.name == "px4_fw"
        mav_type = mavlink2.MAV_TYPE_FIXED_WING if fixed_wing else mavlink2.MAV_TYPE_QUADROTOR
        return mavlink2.MAVLink_heartbeat_message(mav_type, mavlink2.MAV_AUTOPILOT_PX4, base, custom,
                                                  mavlink2.MAV_STATE_ACTIVE, 3)

    def _on_flight_mode(self, mode: Any, _user: Any = None) -> None:
        self._flight_mode = getattr(mode, "name", str(mode))
        if self._flight_mode != "OFFBOARD":
            self._streaming = False  # MAVSDK stops re-sending when the vehicle leaves OFFBOARD
        self._push(self._heartbeat())

    def _on_armed(self, armed: bool, _user: Any = None) -> None:
        self._armed = bool(armed)

    def _event(self, text: str, once: str | None = None) -> None:
        if once is not None:
            if once in self._reported:
                return
            self._reported.add(once)
        if self.on_event is not None:
            self.on_event(f"{self.name} link: {text}")

    # ------------------------------------------------------------------ MessageSource side
    def fds(self) -> list[int]:
        return [self._wake_r]

    def read(self) -> list[Received]:
        if self.system is None and self._mavsdk is not None:
            self._discover()
        try:
            while os.read(self._wake_r, 4096):
                pass
        except (BlockingIOError, OSError):
            pass
        # Stamped when the loop reads them, as a pymavlink link stamps a socket read: one receipt time for
        # the batch, in order with the other link's (a record replays only monotonic receipts exactly).
        receipt, now = self.clock(), time.monotonic()
        out = []
        while True:
            try:
                msg, queued = self._queue.get_nowait()
            except queue.Empty:
                break
            out.append(Received(msg, receipt, self.name))
            if self.queue_delays_s is not None:
                self.queue_delays_s.append(now - queued)
        self._watch_stream()
        return out

    def poll(self, timeout_s: float) -> list[Received]:
        import select

        if timeout_s > 0:
            select.select(self.fds(), [], [], timeout_s)
        return self.read()

    def _watch_stream(self) -> None:
        """End MAVSDK's re-sending once the companion has stopped (see the module docstring)."""
        if not self._streaming or self._flight_mode != "OFFBOARD" or self._last_setpoint_s is None:
            return
        # Silent for the timeout in vehicle time (as PX4 counts it), or in host time when no position
        # arrives either (the autopilot's real-time rate).
        silent_s = self.clock() - self._last_setpoint_s
        if self._vehicle_t_s is not None and self._last_setpoint_vehicle_s is not None:
            silent_s = max(silent_s, self._vehicle_t_s - self._last_setpoint_vehicle_s)
        if silent_s > self.profile.setpoint_timeout_s:
            self._streaming = False
            self.offboard.stop_async(lambda result, _u=None: None)
            self._event(f"no setpoint for {silent_s:.1f} s: MAVSDK offboard stopped (stream ended, Hold "
                        "requested), as PX4's offboard-loss failsafe would")

    # ------------------------------------------------------------------ sending
    def send(self, message: Any) -> None:
        if self.system is None:
            return  # nothing discovered yet: nothing can be addressed
        message.pack(self._own)
        self._own.seq = (self._own.seq + 1) % 256
        mtype = message.get_type()
        if mtype == "HEARTBEAT":
            return  # MAVSDK sends the companion's heartbeat itself
        try:
            if mtype == "SET_POSITION_TARGET_LOCAL_NED":
                self._velocity(message)
            elif mtype == "SET_ATTITUDE_TARGET":
                self._attitude(message)
            elif mtype == "COMMAND_LONG" and self._command(message):
                pass
            else:
                self._direct_send(message)
        except (self._m.MavsdkError, LinkError) as exc:
            self._event(f"MAVSDK refused {mtype}: {exc}", once=f"refused {mtype}")

    def _setpoint_sent(self) -> None:
        self._last_setpoint_s = self.clock()
        self._last_setpoint_vehicle_s = self._vehicle_t_s
        self._streaming = True
        self.mavsdk_setpoints += 1

    def _velocity(self, msg: Any) -> None:
        from mavsdk.plugins.offboard import VelocityNedYaw

        if msg.coordinate_frame != mavlink2.MAV_FRAME_LOCAL_NED:
            raise LinkError(f"MAVSDK offboard takes LOCAL_NED velocity, not frame {msg.coordinate_frame}")
        if msg.type_mask == TYPE_MASK_VEL_YAW:
            yaw_rad = msg.yaw
        elif msg.type_mask == TYPE_MASK_VEL_YAW_RATE and msg.yaw_rate == 0.0:
            yaw_rad = self._heading_rad  # hold the present yaw
        else:
            self._event(f"setpoint mask {msg.type_mask} has no MAVSDK offboard equivalent: not sent",
                        once=f"mask {msg.type_mask}")
            return
        self.offboard.set_velocity_ned(VelocityNedYaw(msg.vx, msg.vy, msg.vz, units.rad_to_deg(yaw_rad)))
        self._setpoint_sent()

    def _attitude(self, msg: Any) -> None:
        from mavsdk.plugins.offboard import Attitude

        roll, pitch, yaw = units.euler_from_quaternion(tuple(msg.q))
        self.offboard.set_attitude(Attitude(units.rad_to_deg(roll), units.rad_to_deg(pitch),
                                            units.rad_to_deg(yaw), msg.thrust))
        self._setpoint_sent()

    def _command(self, msg: Any) -> bool:
        """A command MAVSDK has a plugin call for (True: done through it)."""
        ignore = lambda result, _u=None: None  # noqa: E731 - the autopilot's COMMAND_ACK is what counts
        if msg.command == mavlink2.MAV_CMD_DO_SET_MODE:
            main, sub = int(msg.param2), int(msg.param3)
            if main == Px4Profile.MAIN_OFFBOARD:
                self.offboard.start_async(ignore)
                return True
            if (main, sub) == (Px4Profile.MAIN_AUTO, Px4Profile.SUB_AUTO_LOITER):
                self._streaming = False
                self.offboard.stop_async(ignore)
                return True
            return False
        if msg.command == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM and msg.param1 == 1.0:
            self.action.arm_async(ignore)
            return True
        if msg.command == mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL \
                and int(msg.param1) == mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT and msg.param2 > 0:
            self.telemetry.set_rate_position_async(1e6 / msg.param2, ignore)
            return True
        return False

    def _direct_send(self, msg: Any) -> None:
        from mavsdk.plugins.mavlink_direct import MavlinkMessage

        fields = {k: v for k, v in msg.to_dict().items() if k != "mavpackettype"}
        for key, value in fields.items():
            if isinstance(value, float) and not math.isfinite(value):
                fields[key] = None  # JSON has no NaN; MAVSDK reads null as NaN
        self.direct.send_message(MavlinkMessage(
            msg.get_type(), 0, 0, getattr(msg, "target_system", 0), getattr(msg, "target_component", 0),
            json.dumps(fields)))

    def close(self) -> None:
        if self._mavsdk is not None:
            # Destroying MAVSDK ends its re-sending without a mode request: as at the exit of a pymavlink
            # run, PX4's own offboard-loss failsafe takes over after COM_OF_LOSS_T.
            self._streaming = False
            self._mavsdk.destroy()
            self._mavsdk = None
        self._close_pipe()

    def _close_pipe(self) -> None:
        for fd in (self._wake_r, self._wake_w):
            try:
                os.close(fd)
            except OSError:
                pass


def _field(fields: dict, name: str) -> Any:
    value = fields.get(name)
    if value is None:
        return math.nan if name in _FLOAT_FIELDS else 0
    if isinstance(value, str):
        return value.encode("utf-8")
    return value


# Fields MAVSDK writes as null when NaN (JSON has no NaN).
_FLOAT_FIELDS = frozenset({"param1", "param2", "param3", "param4", "param5", "param6", "param7", "x", "y",
                           "z", "approach_x", "approach_y", "approach_z", "q"})
