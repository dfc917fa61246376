"""The pure core of the fake autopilot: decoded messages in, messages to send out, simulated time by steps.

:class:`AutopilotCore` holds the vehicle, the firmware, the telemetry streams of each link, the target
and the ground truth. It owns no socket and reads no clock: the shell (:mod:`sim.fake.server`, or a
test) tells it which links have a peer (:meth:`~AutopilotCore.connect`,
:meth:`~AutopilotCore.set_connected`), hands it each message received (:meth:`~AutopilotCore.handle`)
and steps simulated time (:meth:`~AutopilotCore.step`); every call returns the :class:`Outgoing`
messages to send, in order.

Links are numbered in the order of the ``--listen`` URLs. Routing is ArduPilot's: a message from another
system or component is forwarded (its frame unchanged) to the other links with a peer.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from companion.config import ConfigError
from companion.mavlink.geodesy import LocalFrame
from sim.fake import convert
from sim.fake.firmware import FIRMWARE
from sim.fake.firmware.base import Firmware, FirmwareProfile
from sim.fake.params import PARAM_MESSAGES
from sim.fake.target import ExternalTarget, TargetPublisher
from sim.fake.target_codec import TARGET_MESSAGES
from sim.fake.telemetry import Streams, Telemetry
from sim.fake.truth import GroundTruth
from sim.fake.wire import (
    ACCEPTED,
    ENCODER,
    FAILED,
    MSG_AUTOPILOT_VERSION,
    MSG_GLOBAL_POSITION_INT,
    MSG_HOME_POSITION,
    RAW,
    TARGET,
    VEHICLE,
    VEHICLE_COMPID,
    VEHICLE_SYSID,
    Outgoing,
    mavlink,
)
from sim.scenario import Scenario, TargetTrajectory
from sim.vehicles import CopterModel, PlaneModel

__all__ = ["AutopilotCore", "LinkState", "TARGET_MODES", "TARGET_FORMS", "deliver"]

TARGET_MODES = ("internal", "external", "none")
TARGET_FORMS = ("global_position_int", "follow_target", "adsb")

# Commands about telemetry, answered here whatever the firmware (the messages they ask for follow the ACK).
_TELEMETRY_COMMANDS = frozenset({
    mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,  # 511: p1 msg id, p2 interval us (-1 off, 0 default)
    mavlink.MAV_CMD_GET_MESSAGE_INTERVAL,  # 510
    mavlink.MAV_CMD_REQUEST_MESSAGE,  # 512: p1 msg id
    mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,  # 520
    mavlink.MAV_CMD_GET_HOME_POSITION,  # 410
})


class LinkState:
    """What the core knows of one link: whether it has a peer, and its telemetry streams."""

    def __init__(self) -> None:
        self.connected = False
        self.streams = Streams()


def _addressed_to_us(msg) -> bool:
    ts = getattr(msg, "target_system", 0)
    tc = getattr(msg, "target_component", 0)
    return ts in (0, VEHICLE_SYSID) and tc in (0, VEHICLE_COMPID)


class AutopilotCore:
    """One simulated autopilot with ``n_links`` links (see the module docstring).

    ``target``: publish the scenario's target as system 2 (``internal``), take the truth from target
    messages forwarded by a publisher (``external``), or neither (``none``); ``target_as``: the extra
    message form of the internal target. ``log``: where event lines go (None: nowhere).
    """

    def __init__(
        self,
        profile: FirmwareProfile,
        scenario: Scenario,
        n_links: int,
        *,
        duration_s: float | None = None,
        target: str = "internal",
        target_as: str = "global_position_int",
        log: Callable[[str], None] | None = None,
    ) -> None:
        if duration_s is not None and not duration_s > 0:
            raise ConfigError(f"--sim-seconds must be positive, got {duration_s}")
        if target not in TARGET_MODES:
            raise ConfigError(f"--target must be internal, external or none; got {target!r}")
        if target_as not in TARGET_FORMS:
            raise ConfigError(
                f"--target-as must be global_position_int, follow_target or adsb; got {target_as!r}"
            )
        self.profile = profile
        self.scenario = scenario
        self.duration_s = float(duration_s if duration_s is not None else scenario.run.duration_s)
        self.dt = scenario.run.step_s
        self.n_steps = int(round(self.duration_s / self.dt))
        self.step_index = 0
        self.target_mode = target
        self._log = log
        self.frame = LocalFrame(scenario.origin)
        self.vehicle = self._make_vehicle()
        self.target_truth = TargetTrajectory(scenario.target, self.dt)
        self.target_sample = self.target_truth.at(0.0)
        self.links = [LinkState() for _ in range(n_links)]
        self._pending_text: list[tuple[int, str]] = []
        self.firmware: Firmware = FIRMWARE[profile.name](profile, self.vehicle, self, scenario.run)
        self._pilot_switches = list(scenario.faults.pilot_mode_s)
        for _, name in self._pilot_switches:
            if name not in profile.modes:
                raise ConfigError(
                    f"scenario faults.pilot_mode_s: mode {name!r} does not exist on {profile.name} "
                    f"(modes: {', '.join(profile.modes)})"
                )
        self.telemetry = Telemetry(
            profile, self.firmware, self.vehicle, self.frame, scenario.origin, scenario.run, self.dt
        )
        self.publisher = TargetPublisher(scenario, self.frame, target_as, self.dt, self.log)
        self.external = ExternalTarget(self.frame, scenario.target.icao, self.log)
        self.truth = GroundTruth(scenario.reference)
        self._truth_every = max(1, int(round(1.0 / (scenario.run.truth_rate_hz * self.dt))))
        self.started = False  # the simulated clock runs (after the first peer, or from the start)

    def _make_vehicle(self):
        s = self.scenario
        init = s.vehicle
        psi = math.radians(init.heading_deg)
        model = PlaneModel if self.profile.frame == "plane" else CopterModel
        return model(s.vehicle_params, init.north_m, init.east_m, init.altitude_m, psi, init.speed_m_s)

    # ----- the firmware's context -----
    @property
    def sim_time(self) -> float:
        return self.step_index * self.dt

    @property
    def time_boot_ms(self) -> int:
        return convert.boot_ms(self.sim_time)

    @property
    def finished(self) -> bool:
        """The run's duration is simulated."""
        return self.step_index >= self.n_steps

    def log(self, text: str) -> None:
        if self._log is not None:
            self._log(text)

    def statustext(self, severity: int, text: str) -> None:
        self._pending_text.append((severity, text))
        self.log(f"STATUSTEXT {text}")

    # ----- links -----
    def set_connected(self, link: int, connected: bool) -> None:
        self.links[link].connected = connected

    def connect(self, link: int) -> list[Outgoing]:
        """A peer appeared on ``link``: its streams start now; HOME_POSITION once the clock runs."""
        state = self.links[link]
        state.connected = True
        state.streams.reset(self.telemetry.default_streams(), self.sim_time)
        if self.started:
            return self._once(link, MSG_HOME_POSITION)
        return []

    def start_clock(self, announce: bool = True) -> list[Outgoing]:
        """Simulated time starts. ``announce``: the links with a peer restart their streams at 0 and are sent
        HOME_POSITION (the first client's arrival); without, the clock just runs (no waiting for a client)."""
        self.started = True
        out: list[Outgoing] = []
        if announce:
            for i, state in enumerate(self.links):
                if state.connected:
                    state.streams.reset(self.telemetry.default_streams(), 0.0)
                    out += self._once(i, MSG_HOME_POSITION)
        return out

    def _once(self, link: int, msg_id: int) -> list[Outgoing]:
        msg = self.telemetry.message(msg_id, self.sim_time)
        return [] if msg is None else [Outgoing(link, VEHICLE, msg)]

    # ----- receiving -----
    def handle(self, link: int, msg) -> list[Outgoing]:
        """A message received on ``link`` (decoded, signature checked); returns what to send."""
        kind = msg.get_type()
        out = self._route(link, msg)
        if self.target_mode == "external" and kind in TARGET_MESSAGES:
            self.external.take(msg, self.sim_time)
            return out
        reply: list = []
        if kind in ("COMMAND_LONG", "COMMAND_INT"):
            if _addressed_to_us(msg):
                reply = self._command(msg, kind, link)
        elif kind == "SET_MODE":
            if msg.target_system == VEHICLE_SYSID:
                ack_cmd, result = self.firmware.set_mode_message(msg.base_mode, msg.custom_mode)
                reply = [self._ack(ack_cmd, result, msg)]
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            if _addressed_to_us(msg):
                reply = self.firmware.handle_set_position_target_local_ned(msg)
        elif kind == "SET_ATTITUDE_TARGET":
            if _addressed_to_us(msg):
                reply = self.firmware.handle_set_attitude_target(msg)
        elif kind in PARAM_MESSAGES:
            if _addressed_to_us(msg):
                reply = self.firmware.params.handle(msg)
        elif kind == "REQUEST_DATA_STREAM":
            if _addressed_to_us(msg):
                self.telemetry.request_data_stream(self.links[link].streams, msg, self.sim_time)
        elif kind == "MISSION_REQUEST_LIST":
            # ground stations download the mission on connect: there is none (MISSION_COUNT 0)
            if _addressed_to_us(msg):
                reply = [ENCODER.mission_count_encode(
                    msg.get_srcSystem(), msg.get_srcComponent(), 0, getattr(msg, "mission_type", 0)
                )]
        elif kind == "TIMESYNC":
            if msg.tc1 == 0:  # a request: answer with our time (ns) and the sender's ts1
                reply = [ENCODER.timesync_encode(int(self.sim_time * 1e9), msg.ts1)]
        return out + [Outgoing(link, VEHICLE, m) for m in reply]

    def _route(self, link: int, msg) -> list[Outgoing]:
        """Route like ArduPilot: forward messages of other systems/components to the other links."""
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if src == (VEHICLE_SYSID, VEHICLE_COMPID):
            return []
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        if ts == VEHICLE_SYSID and tc == VEHICLE_COMPID:
            return []  # addressed to the autopilot itself: consumed here
        buf = bytes(msg.get_msgbuf())
        return [Outgoing(i, RAW, buf) for i, other in enumerate(self.links) if i != link and other.connected]

    @staticmethod
    def _ack(command: int, result: int, msg):
        # COMMAND_ACK only on the link the command arrived on, addressed to its sender
        return ENCODER.command_ack_encode(command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())

    def _command(self, msg, kind: str, link: int) -> list:
        if kind == "COMMAND_LONG":
            p = [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7]
        else:
            p = [msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z]
        cmd = msg.command
        follow: list = []
        if cmd in _TELEMETRY_COMMANDS:
            result = self._telemetry_command(cmd, p, link, follow)
        else:
            result = self.firmware.handle_command(cmd, p, kind == "COMMAND_INT")
        self.log(f"{kind} {cmd} p={[round(x, 3) for x in p[:4]]} -> result {result}")
        # messages a command asked for follow its ACK, as ArduPilot queues them
        return [self._ack(cmd, result, msg), *follow]

    def _telemetry_command(self, cmd: int, p: list[float], link: int, follow: list) -> int:
        streams = self.links[link].streams
        t = self.sim_time
        if cmd == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self.telemetry.set_message_interval(streams, int(p[0]), p[1], t)
        if cmd == mavlink.MAV_CMD_GET_MESSAGE_INTERVAL:
            follow.append(self.telemetry.message_interval(streams, int(p[0])))
            return ACCEPTED
        msg_id = {
            mavlink.MAV_CMD_REQUEST_MESSAGE: int(p[0]),
            mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: MSG_AUTOPILOT_VERSION,
            mavlink.MAV_CMD_GET_HOME_POSITION: MSG_HOME_POSITION,
        }[cmd]
        msg = self.telemetry.message(msg_id, t)
        if msg is not None:
            follow.append(msg)
        if cmd == mavlink.MAV_CMD_REQUEST_MESSAGE:
            return ACCEPTED if msg is not None else FAILED
        return ACCEPTED

    # ----- simulation -----
    def step(self) -> list[Outgoing]:
        """Advance simulated time by one step; returns the target publication, STATUSTEXTs and streams due."""
        self.vehicle.step(self.dt)
        self.step_index += 1
        t = self.sim_time
        if self.external.last is not None:
            self.target_sample = self.external.sample(t, self.target_sample)
        else:
            self.target_sample = self.target_truth.at(t)
        while self._pilot_switches and self._pilot_switches[0][0] <= t + 1e-9:
            _, name = self._pilot_switches.pop(0)
            if self.firmware.pilot_may_select(name):
                self.firmware.enter_mode(name, "pilot")
        self.firmware.on_step(t)
        if self.step_index % self._truth_every == 0:
            self.truth.sample(t, self.vehicle, self.target_sample, self.firmware.mode)
        out: list[Outgoing] = []
        connected = [i for i, state in enumerate(self.links) if state.connected]
        if self.target_mode == "internal" and self.publisher.due(t):
            per_link = self.publisher.messages(self.target_sample, t, len(connected))
            for i, msgs in zip(connected, per_link, strict=True):
                out += [Outgoing(i, TARGET, m) for m in msgs]
        for i in connected:
            for sev, text in self._pending_text:
                out.append(Outgoing(i, VEHICLE, ENCODER.statustext_encode(sev, text.encode()[:50])))
            for msg_id in self.links[i].streams.due(t):
                msg = self.telemetry.message(msg_id, t)
                if msg is not None:
                    out.append(Outgoing(i, VEHICLE, msg, position=msg_id == MSG_GLOBAL_POSITION_INT))
        self._pending_text.clear()
        return out

    # ----- results -----
    def metrics(self) -> dict | None:
        """Ground-truth metrics (the keys of ``enclose sim --json`` but the wall time); None before two
        samples exist."""
        return self.truth.metrics()

    def external_target_stats(self) -> dict:
        return self.external.stats()


def deliver(items: list[Outgoing], links, position_sent: Callable[[int, int], None] | None = None) -> None:
    """Send ``items`` on ``links`` (indexed by :attr:`Outgoing.link`; each with a ``vehicle`` and a
    ``target`` pymavlink encoder and ``write_raw``); ``position_sent(link, time_boot_ms)`` is told of
    each vehicle position of the telemetry stream."""
    for item in items:
        link = links[item.link]
        if item.sender == RAW:
            link.write_raw(item.message)
        elif item.sender == TARGET:
            link.target.send(item.message)
        else:
            link.vehicle.send(item.message)
            if item.position and position_sent is not None:
                position_sent(item.link, item.message.time_boot_ms)
