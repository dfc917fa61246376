"""The fake autopilot with a pymavlink client playing the companion.

Most tests drive the core in process (:class:`sim.fake.memory.InProcessFake`): MAVLink 2 bytes in
and out, simulated time stepped by the client while it waits (each wall second a socket test gave a
reply is ``speedup`` simulated seconds here), the client answering each position before the next step
as a companion in lockstep does. A few keep the shell on real loopback sockets (one per link kind, and
signing), in a background thread; the command-line tests start the fake as a separate process. Those
bound their time, use free loopback ports found at run time, and stop what they started in
``finally``.
"""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import deque
from pathlib import Path
from types import SimpleNamespace

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from companion.metrics import Metrics  # noqa: E402
from sim.fake.firmware.px4 import px4_custom_mode  # noqa: E402
from sim.fake.memory import InProcessFake  # noqa: E402
from sim.fake.server import FakeAutopilot  # noqa: E402
from sim.loopback import free_port  # noqa: E402
from sim.scenario import load_scenario  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = {
    "arducopter": ROOT / "configs/scenarios/arducopter-maneuvering.toml",
    "arduplane": ROOT / "configs/scenarios/arduplane-maneuvering.toml",
    "px4": ROOT / "configs/scenarios/px4-maneuvering.toml",
}
ENCLOSE = [sys.executable, "-m", "enclose"]

GUIDED = {"arducopter": 4, "arduplane": 15, "px4": px4_custom_mode(6)}
CRUISE = {"arducopter": 5, "arduplane": 12, "px4": px4_custom_mode(4, 3)}


class ClientHelpers:
    """What a companion-like client does with :meth:`recv` and its encoder ``self.m.mav``."""

    vehicle = None  # last GLOBAL_POSITION_INT of system 1
    heartbeat = None

    @staticmethod
    def _matches(msg, types: tuple[str, ...], src: int | None, cond) -> bool:
        return (
            msg.get_type() in types
            and (src is None or msg.get_srcSystem() == src)
            and (cond is None or cond(msg))
        )

    def _note(self, msg) -> None:
        if msg.get_srcSystem() == 1:
            if msg.get_type() == "GLOBAL_POSITION_INT":
                self.vehicle = msg
            elif msg.get_type() == "HEARTBEAT":
                self.heartbeat = msg

    def command(self, cmd: int, *params: float, use_int: bool = False, timeout: float = 3.0):
        p = list(params) + [0.0] * (7 - len(params))
        if use_int:
            self.m.mav.command_int_send(
                1, 1, 0, cmd, 0, 0, p[0], p[1], p[2], p[3], int(p[4]), int(p[5]), p[6]
            )
        else:
            self.m.mav.command_long_send(1, 1, cmd, 0, *p)
        ack = self.recv("COMMAND_ACK", timeout, cond=lambda a: a.command == cmd)
        assert ack is not None, f"no COMMAND_ACK for command {cmd}"
        return ack.result

    def sim_time_ms(self, timeout: float = 3.0) -> int:
        msg = self.recv("GLOBAL_POSITION_INT", timeout)
        assert msg is not None
        return msg.time_boot_ms

    def wait_sim(self, t_ms: int, timeout: float = 10.0) -> None:
        msg = self.recv("GLOBAL_POSITION_INT", timeout, cond=lambda g: g.time_boot_ms >= t_ms)
        assert msg is not None, f"simulated time did not reach {t_ms} ms"

    def mode(self, timeout: float = 3.0) -> int:
        hb = self.recv("HEARTBEAT", timeout)
        assert hb is not None
        return hb.custom_mode

    def velocity_setpoint(
        self,
        vn: float,
        ve: float,
        yaw_rate: float = 0.0,
        an: float = 0.0,
        ae: float = 0.0,
        mask: int = 1479,
        frame: int = 1,
    ) -> None:
        self.m.mav.set_position_target_local_ned_send(
            0, 1, 1, frame, mask, 0, 0, 0, vn, ve, 0, an, ae, 0, 0, yaw_rate
        )


class Client(ClientHelpers):
    """A companion-like MAVLink 2 client (system 1, component 191) on a socket."""

    def __init__(self, url: str, deadline_s: float = 5.0) -> None:
        end = time.monotonic() + deadline_s
        while True:
            try:
                self.m = mavutil.mavlink_connection(
                    url, source_system=1, source_component=191, dialect="ardupilotmega"
                )
                break
            except OSError:
                if time.monotonic() > end:
                    raise
                time.sleep(0.05)

    def close(self) -> None:
        self.m.close()

    def recv(self, types: str | tuple[str, ...], timeout: float = 3.0, src: int | None = 1, cond=None):
        types = (types,) if isinstance(types, str) else types
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            msg = self.m.recv_match(blocking=True, timeout=0.05)
            if msg is None:
                continue
            self._note(msg)
            if self._matches(msg, types, src, cond):
                return msg
        return None

    def drain(self, wall_s: float) -> list:
        out = []
        end = time.monotonic() + wall_s
        while time.monotonic() < end:
            msg = self.m.recv_match(blocking=True, timeout=0.02)
            if msg is not None:
                self._note(msg)
                out.append(msg)
        return out

    def read_queued(self) -> None:
        """Read what is already queued (a client thread behind on a busy machine catches up)."""
        end = time.monotonic() + 0.5
        while time.monotonic() < end:
            msg = self.m.recv_match(blocking=False)
            if msg is None:
                break
            self._note(msg)


class _ToFake:
    """The file a :class:`MemClient` encoder writes to: the bytes go to the in-process fake's link."""

    def __init__(self, fake: InProcessFake, link: int) -> None:
        self.fake, self.link = fake, link

    def write(self, buf: bytes) -> None:
        self.fake.receive(self.link, buf)


class MemClient(ClientHelpers):
    """The same client on a link of an in-process fake. Waiting steps simulated time: a ``timeout`` (wall
    seconds, as for :class:`Client`) is ``speedup`` times as many simulated seconds; every message is
    answered before the next step."""

    def __init__(self, fake: InProcessFake, link: int = 0, speedup: float = 20.0) -> None:
        self.fake = fake
        self.link = fake.connect(link)
        self.speedup = speedup
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.m = SimpleNamespace(mav=mavlink.MAVLink(_ToFake(fake, link), srcSystem=1, srcComponent=191))
        self._queue: deque = deque()

    def close(self) -> None:
        pass

    def _pull(self) -> None:
        for msg in self.parser.parse_buffer(self.link.take()) or []:
            if msg.get_type() != "BAD_DATA":
                self._queue.append(msg)

    def _messages(self, sim_s: float):
        """What arrives within ``sim_s`` simulated seconds from now (or until the run ends)."""
        core = self.fake.core
        t_end = core.sim_time + sim_s
        while True:
            self._pull()
            while self._queue:
                msg = self._queue.popleft()
                self._note(msg)
                yield msg
            if core.sim_time >= t_end - 1e-9 or not self.fake.step():
                return

    def recv(self, types: str | tuple[str, ...], timeout: float = 3.0, src: int | None = 1, cond=None):
        types = (types,) if isinstance(types, str) else types
        for msg in self._messages(timeout * self.speedup):
            if self._matches(msg, types, src, cond):
                return msg
        return None

    def drain(self, wall_s: float) -> list:
        return list(self._messages(wall_s * self.speedup))

    def read_queued(self) -> None:
        self._pull()
        while self._queue:
            self._note(self._queue.popleft())


class InProcess:
    """An in-process fake (one link, the client's) for ``profile`` and its scenario, or ``scenario``."""

    def __init__(self, profile: str, speedup: float = 20.0, duration: float = 60.0, scenario=None, **kw):
        scenario = scenario if scenario is not None else load_scenario(SCENARIOS[profile])
        self.fake = InProcessFake(profile, scenario, duration_s=duration, **kw)
        self.speedup = speedup

    def client(self) -> MemClient:
        return MemClient(self.fake, 0, self.speedup)

    def __enter__(self) -> InProcess:
        return self

    def __exit__(self, *exc) -> None:
        pass


# The scripted clients answer positions with setpoints, as a companion does: the fake runs in lockstep with
# them (sim.pacing) so that a busy machine, which delays the client thread, does not change what is flown.
# The fake's default wait (0.5 s); a client that stops streaming costs three of them (sim.pacing), within
# the 3 s the tests give a reply.
LOCKSTEP_S = 0.5


class FakeThread:
    """The fake autopilot in a background thread, listening on one TCP link (plus extra ones), in lockstep."""

    def __init__(
        self, profile: str, speedup: float = 20.0, duration: float = 60.0, extra_listen=(), **kw
    ) -> None:
        kw.setdefault("lockstep_timeout_s", LOCKSTEP_S)
        self.port = free_port()
        self.url = f"tcp:127.0.0.1:{self.port}"
        scenario = load_scenario(SCENARIOS[profile])
        self.ap = FakeAutopilot(
            profile,
            scenario,
            [f"tcpin:127.0.0.1:{self.port}", *extra_listen],
            speedup=speedup,
            duration_s=duration,
            **kw,
        )
        self.result = None
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        self.result = self.ap.run()

    def __enter__(self) -> FakeThread:
        self.thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.ap.request_stop()
        self.thread.join(timeout=5.0)
        self.ap.close()
        assert not self.thread.is_alive()


def engage(client: ClientHelpers, profile: str) -> None:
    """Put the vehicle in its guided mode the way a companion must (after the EKF is ready)."""
    client.wait_sim(4500)
    if profile == "px4":
        # PX4 wants the setpoint stream (> 2 Hz) running for about a second before OFFBOARD
        stream_setpoints(client, 1200, lambda cl: cl.velocity_setpoint(0.0, 0.0))
        client.velocity_setpoint(0.0, 0.0)
        assert client.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6) == mavlink.MAV_RESULT_ACCEPTED
    else:
        assert client.command(mavlink.MAV_CMD_DO_SET_MODE, 1, GUIDED[profile]) == mavlink.MAV_RESULT_ACCEPTED
    assert client.recv("HEARTBEAT", 3.0, cond=lambda h: h.custom_mode == GUIDED[profile]) is not None


def stream_setpoints(client: ClientHelpers, sim_ms: int, make, period_ms: int = 50) -> None:
    """Send ``make(client)`` every ``period_ms`` of simulated time for ``sim_ms``.

    The stream is timed from the fake's present: what is queued is read first, so that a client thread
    running behind on a busy machine does not time a shorter stream from positions of the past.
    """
    client.read_queued()
    t_end = (client.vehicle.time_boot_ms if client.vehicle is not None else client.sim_time_ms()) + sim_ms
    next_t = 0
    end = time.monotonic() + 30.0
    while time.monotonic() < end:
        g = client.recv("GLOBAL_POSITION_INT", 2.0)
        assert g is not None
        if g.time_boot_ms >= t_end:
            return
        if g.time_boot_ms >= next_t:
            make(client)
            next_t = g.time_boot_ms + period_ms
    raise AssertionError("setpoint stream did not finish")


# ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "profile, mav_type, autopilot, base_mode",
    [
        ("arducopter", 2, 3, 217),
        ("arduplane", 1, 3, 217),
        ("px4", 2, 12, 157),
    ],
)
def test_heartbeat_identifies_the_firmware(profile, mav_type, autopilot, base_mode):
    with InProcess(profile) as fake:
        c = fake.client()
        try:
            hb = c.recv("HEARTBEAT")
            assert hb is not None and hb.get_srcComponent() == 1
            assert (hb.type, hb.autopilot, hb.base_mode, hb.custom_mode) == (
                mav_type,
                autopilot,
                base_mode,
                CRUISE[profile],
            )
            assert hb.system_status == mavlink.MAV_STATE_ACTIVE
            # 1 Hz of simulated time
            t0 = c.vehicle.time_boot_ms if c.vehicle else c.sim_time_ms()
            hbs = [m for m in c.drain(0.3) if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1]
            span_s = (c.vehicle.time_boot_ms - t0) / 1000.0
            assert abs(len(hbs) - span_s) <= 1.5
        finally:
            c.close()


def test_ground_station_view_params_and_version():
    with InProcess("arducopter") as fake:
        c = fake.client()
        try:
            c.m.mav.param_request_list_send(1, 1)
            values = []
            end = time.monotonic() + 3.0
            while time.monotonic() < end:
                pv = c.recv("PARAM_VALUE", 0.5)
                if pv is None:
                    break
                values.append(pv)
                if len(values) == pv.param_count:
                    break
            names = {v.param_id for v in values}
            assert "GUID_TIMEOUT" in names and len(values) == values[0].param_count
            assert sorted(v.param_index for v in values) == list(range(values[0].param_count))
            gps = c.recv("GPS_RAW_INT")
            assert gps is not None and gps.fix_type == 3
            assert c.recv("SYS_STATUS") is not None and c.recv("ATTITUDE") is not None
            assert c.command(mavlink.MAV_CMD_REQUEST_MESSAGE, 148) == mavlink.MAV_RESULT_ACCEPTED
            ver = c.recv("AUTOPILOT_VERSION")
            assert ver is not None and ver.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        finally:
            c.close()


def test_command_acks_copter():
    with InProcess("arducopter") as fake:
        c = fake.client()
        try:
            c.wait_sim(4500)
            assert c.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 4) == mavlink.MAV_RESULT_ACCEPTED
            assert (
                c.command(mavlink.MAV_CMD_GUIDED_CHANGE_HEADING, 0, 90, 5, use_int=True)
                == mavlink.MAV_RESULT_UNSUPPORTED
            )
            assert c.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 99) == mavlink.MAV_RESULT_FAILED
            assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0) == mavlink.MAV_RESULT_FAILED  # flying
        finally:
            c.close()


def test_command_acks_plane_heading():
    with InProcess("arduplane") as fake:
        c = fake.client()
        try:
            c.wait_sim(1000)
            # outside GUIDED the heading command fails
            assert c.command(43002, 0, 90, 5, use_int=True) == mavlink.MAV_RESULT_FAILED
            assert c.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 15) == mavlink.MAV_RESULT_ACCEPTED
            assert c.command(43002, 0, 400, 5, use_int=True) == mavlink.MAV_RESULT_DENIED
            assert c.command(43002, 0, 90, 5, use_int=True) == mavlink.MAV_RESULT_ACCEPTED
            assert c.command(43002, 0, 90, 5) == mavlink.MAV_RESULT_ACCEPTED  # as COMMAND_LONG too
            assert c.command(43002, 2, 0, 0, use_int=True) == mavlink.MAV_RESULT_ACCEPTED  # release
            assert c.command(mavlink.MAV_CMD_DO_CHANGE_SPEED, 0, 20) == mavlink.MAV_RESULT_ACCEPTED
        finally:
            c.close()


def test_px4_offboard_needs_a_setpoint_stream():
    with InProcess("px4") as fake:
        c = fake.client()
        try:
            c.wait_sim(2500)
            assert c.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6) == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
            assert c.mode() == CRUISE["px4"]
            stream_setpoints(c, 1200, lambda cl: cl.velocity_setpoint(0.0, 0.0))
            c.velocity_setpoint(0.0, 0.0)
            assert c.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6) == mavlink.MAV_RESULT_ACCEPTED
            hb = c.recv("HEARTBEAT", cond=lambda h: h.custom_mode == px4_custom_mode(6))
            assert hb is not None and hb.base_mode == 145  # armed, custom, stabilize (PX4 SITL)
        finally:
            c.close()


def test_px4_offboard_loss_fails_safe_to_hold():
    with InProcess("px4") as fake:
        c = fake.client()
        try:
            engage(c, "px4")
            t_stop = c.sim_time_ms()
            texts = []
            hb = c.recv(
                ("HEARTBEAT", "STATUSTEXT"),
                3.0,
                cond=lambda h: (
                    h.get_type() == "STATUSTEXT"
                    and texts.append(h.text)
                    or h.get_type() == "HEARTBEAT"
                    and h.custom_mode == CRUISE["px4"]
                ),
            )
            assert hb is not None
            # COM_OF_LOSS_T = 1 s: HOLD within 1 s plus one heartbeat period, announced by STATUSTEXT
            assert c.vehicle.time_boot_ms - t_stop <= 2600
            assert any("offboard" in t.lower() for t in texts)
        finally:
            c.close()


def test_setpoints_ignored_outside_guided():
    with InProcess("arducopter") as fake:
        c = fake.client()
        try:
            c.wait_sim(6000)
            assert c.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 33, 50000) == mavlink.MAV_RESULT_ACCEPTED
            echoes = []

            def send(cl):
                cl.velocity_setpoint(5.0, 0.0)

            t_end = c.sim_time_ms() + 2000
            while True:
                g = c.recv(("GLOBAL_POSITION_INT", "POSITION_TARGET_LOCAL_NED"), 2.0)
                assert g is not None
                if g.get_type() == "POSITION_TARGET_LOCAL_NED":
                    echoes.append(g)
                    continue
                if g.time_boot_ms > t_end:
                    break
                send(c)
            assert not echoes
            assert math.hypot(c.vehicle.vx, c.vehicle.vy) < 30  # cm/s: still holding in LOITER
        finally:
            c.close()


def test_copter_guided_velocity_echo_and_timeout():
    with InProcess("arducopter") as fake:
        c = fake.client()
        try:
            engage(c, "arducopter")
            assert c.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 33, 50000) == mavlink.MAV_RESULT_ACCEPTED
            c.velocity_setpoint(5.0, 0.0, mask=1031, an=0.0, ae=1.0)
            echo = c.recv("POSITION_TARGET_LOCAL_NED")
            assert echo is not None and echo.type_mask == 3079 and abs(echo.vx - 5.0) < 1e-3
            assert abs(echo.afy - 1.0) < 1e-3
            stream_setpoints(c, 3000, lambda cl: cl.velocity_setpoint(5.0, 0.0))
            assert c.vehicle.vx > 400  # flying north near 5 m/s
            t_last = c.vehicle.time_boot_ms
            # GUID_TIMEOUT 3 s: still moving 2 s after the last setpoint, stopped well after 3 s
            c.wait_sim(t_last + 2000)
            assert c.vehicle.vx > 400
            c.wait_sim(t_last + 6500)
            assert abs(c.vehicle.vx) < 50
            assert c.mode() == 4  # the copter stays in GUIDED
        finally:
            c.close()


def test_copter_frame_4_stops_and_holds():
    with InProcess("arducopter") as fake:
        c = fake.client()
        try:
            engage(c, "arducopter")
            stream_setpoints(c, 2500, lambda cl: cl.velocity_setpoint(5.0, 0.0))
            c.velocity_setpoint(5.0, 0.0, frame=4)
            assert c.recv("POSITION_TARGET_LOCAL_NED", 0.3) is None  # no echo (and no ACK)
            t0 = c.vehicle.time_boot_ms
            c.wait_sim(t0 + 5000)
            assert math.hypot(c.vehicle.vx, c.vehicle.vy) < 50
        finally:
            c.close()


def test_set_message_interval_changes_the_rate():
    with InProcess("arducopter") as fake:
        c = fake.client()
        try:

            def measured_hz(wall_s: float) -> float:
                gs = [
                    m
                    for m in c.drain(wall_s)
                    if m.get_type() == "GLOBAL_POSITION_INT" and m.get_srcSystem() == 1
                ]
                span = (gs[-1].time_boot_ms - gs[0].time_boot_ms) / 1000.0
                return (len(gs) - 1) / span

            assert measured_hz(0.5) == pytest.approx(4.0, rel=0.15)  # scenario default
            assert c.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 33, 40000) == mavlink.MAV_RESULT_ACCEPTED
            assert measured_hz(0.5) == pytest.approx(25.0, rel=0.1)
            assert c.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 33, -1) == mavlink.MAV_RESULT_ACCEPTED
            c.drain(0.05)
            assert not [
                m for m in c.drain(0.3) if m.get_type() == "GLOBAL_POSITION_INT" and m.get_srcSystem() == 1
            ]
            assert c.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1000) == mavlink.MAV_RESULT_FAILED
        finally:
            c.close()


def test_arducopter_startup_trap():
    with InProcess("arducopter", speedup=5.0) as fake:
        c = fake.client()
        try:
            assert c.sim_time_ms() < 3000
            assert c.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 4) == mavlink.MAV_RESULT_ACCEPTED
            assert c.recv("HEARTBEAT", cond=lambda h: h.custom_mode == 4) is not None
            hb = c.recv("HEARTBEAT", 3.0, cond=lambda h: h.custom_mode == 0)  # dropped to STABILIZE
            assert hb is not None and c.vehicle.time_boot_ms >= 3700  # at ekf_ready_s = 4 s (GPI at 4 Hz)
            # asked again after initialisation, GUIDED sticks
            assert c.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 4) == mavlink.MAV_RESULT_ACCEPTED
            t = c.sim_time_ms()
            c.wait_sim(t + 2500)
            assert c.mode() == 4
        finally:
            c.close()


def _left_turn_copter(cl: Client) -> None:
    g = cl.vehicle
    psi = math.atan2(g.vy, g.vx)
    v = 6.0
    # velocity along the course, acceleration feed-forward 2 m/s^2 to the left of it, yaw rate -a/v
    an, ae = 2.0 * math.sin(psi), -2.0 * math.cos(psi)
    cl.velocity_setpoint(v * math.cos(psi), v * math.sin(psi), yaw_rate=-2.0 / v, an=an, ae=ae, mask=1031)


@pytest.mark.parametrize("profile", ["arducopter", "px4", "arduplane"])
def test_left_turn_decreases_ned_heading(profile):
    """Sign test at the fake level: a left-turn setpoint makes the NED course turn counter-clockwise."""
    with InProcess(profile) as fake:
        c = fake.client()
        try:
            engage(c, profile)
            assert c.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 33, 50000) == mavlink.MAV_RESULT_ACCEPTED
            if profile == "arduplane":
                # level the wings first (GUIDED starts in a clockwise loiter), then bank left 25 deg
                c.command(43002, 0, (c.vehicle.hdg / 100.0) % 360.0, 9.0, use_int=True)
                c.wait_sim(c.vehicle.time_boot_ms + 3000)
                c.command(43002, 2, 0, 0, use_int=True)
                course0 = math.atan2(c.vehicle.vy, c.vehicle.vx)
                roll = math.radians(-25.0)
                q = [math.cos(roll / 2), math.sin(roll / 2), 0.0, 0.0]
                stream_setpoints(
                    c, 3000, lambda cl: cl.m.mav.set_attitude_target_send(0, 1, 1, 132, q, 0, 0, 0, 0.6)
                )
            else:
                stream_setpoints(
                    c,
                    2000,
                    lambda cl: cl.velocity_setpoint(
                        4.0 * math.cos(math.radians(30)), 4.0 * math.sin(math.radians(30))
                    ),
                )
                course0 = math.atan2(c.vehicle.vy, c.vehicle.vx)
                stream_setpoints(c, 3000, _left_turn_copter)
            course1 = math.atan2(c.vehicle.vy, c.vehicle.vx)
            turned = math.remainder(course1 - course0, 2 * math.pi)
            assert turned < -math.radians(20), f"course changed by {math.degrees(turned):.1f} deg"
        finally:
            c.close()


def test_internal_target_as_system_2_with_dropout_and_follow_target():
    with InProcess("arducopter", target_as="follow_target") as fake:
        c = fake.client()
        try:
            msgs = c.drain(0.6)
            tg = [m for m in msgs if m.get_srcSystem() == 2 and m.get_type() == "GLOBAL_POSITION_INT"]
            ft = [m for m in msgs if m.get_srcSystem() == 2 and m.get_type() == "FOLLOW_TARGET"]
            assert tg and ft and tg[0].get_srcComponent() == 1
            span = (tg[-1].time_boot_ms - tg[0].time_boot_ms) / 1000.0
            assert (len(tg) - 1) / span == pytest.approx(10.0, rel=0.15)
            assert ft[0].est_capabilities & 3 == 3
        finally:
            c.close()


def test_pilot_mode_fault_and_dropout(tmp_path):
    text = SCENARIOS["arducopter"].read_text() + (
        '\n[faults]\ntarget_dropout_s = [6.0, 8.0]\npilot_mode_s = [[7.0, "LOITER"]]\n'
    )
    path = tmp_path / "faulty.toml"
    path.write_text(text)
    c = InProcess("arducopter", scenario=load_scenario(path), duration=30).client()
    try:
        engage(c, "arducopter")
        seen = []
        while c.vehicle is None or c.vehicle.time_boot_ms < 9500:
            m = c.recv(("GLOBAL_POSITION_INT", "HEARTBEAT"), 1.0, src=None)
            assert m is not None
            t_msg = (
                m.time_boot_ms
                if m.get_type() == "GLOBAL_POSITION_INT"
                else (c.vehicle.time_boot_ms if c.vehicle else 0)
            )
            seen.append((m.get_srcSystem(), m.get_type(), t_msg, getattr(m, "custom_mode", None)))
        target_times = [t for s, k, t, _ in seen if s == 2]
        assert target_times and not [t for t in target_times if 6100 <= t <= 7900]
        assert any(s == 1 and k == "HEARTBEAT" and cm == 5 and t >= 7000 for s, k, t, cm in seen)
    finally:
        c.close()


def _sim_json_keys() -> set[str]:
    from dataclasses import fields

    return {f.name for f in fields(Metrics)} | {"wall_time_s"}


def test_cli_run_with_duration_and_report(tmp_path):
    port = free_port()
    report = tmp_path / "report.json"
    proc = subprocess.Popen(
        ENCLOSE
        + [
            "fake-autopilot",
            "--profile",
            "arducopter",
            "--listen",
            f"tcpin:127.0.0.1:{port}",
            str(SCENARIOS["arducopter"]),
            "--speedup",
            "25",
            "--sim-seconds",
            "25",
            "--out",
            str(tmp_path),
            "--no-record",
        ],
        cwd=ROOT,
        start_new_session=True,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    try:
        c = Client(f"tcp:127.0.0.1:{port}", deadline_s=10.0)
        engage(c, "arducopter")
        stream_setpoints(c, 3000, lambda cl: cl.velocity_setpoint(3.0, 0.0))
        c.close()
        assert proc.wait(timeout=20) == 0
        data = json.loads(report.read_text())
        assert set(data) == _sim_json_keys()
        assert data["min_range_m"] > 0 and 0.0 <= data["saturated_fraction"] <= 1.0
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(5)


def test_cli_sigterm_exits_cleanly(tmp_path):
    port = free_port()
    report = tmp_path / "report.json"
    proc = subprocess.Popen(
        ENCLOSE
        + [
            "fake-autopilot",
            "--profile",
            "px4",
            "--listen",
            f"tcpin:127.0.0.1:{port}",
            str(SCENARIOS["px4"]),
            "--speedup",
            "10",
            "--out",
            str(tmp_path),
            "--no-record",
            "--no-wait",
        ],
        cwd=ROOT,
        start_new_session=True,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    try:
        c = Client(f"tcp:127.0.0.1:{port}", deadline_s=10.0)
        c.wait_sim(3000)
        c.close()
        os.killpg(proc.pid, signal.SIGTERM)
        assert proc.wait(timeout=10) == 0
        assert set(json.loads(report.read_text())) == _sim_json_keys()
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(5)


def test_bad_scenario_is_a_one_line_error(tmp_path, capsys):
    """About the message, so in-process (tests/test_cli_errors.py runs the executable's own refusals)."""
    from enclose.cli import main

    path = tmp_path / "bad.toml"
    path.write_text(SCENARIOS["arducopter"].read_text().replace("velocity_lag_s =", "velocity_lag ="))
    code = main(["fake-autopilot", "--profile", "arducopter", "--listen", f"tcpin:127.0.0.1:{free_port()}",
                 str(path)])
    err = capsys.readouterr().err
    assert code == 2
    assert "velocity_lag" in err and "Traceback" not in err
    code = main(["fake-autopilot", "--profile", "arduplane", "--listen", f"tcpin:127.0.0.1:{free_port()}",
                 str(SCENARIOS["arducopter"])])
    assert code == 2 and "copter" in capsys.readouterr().err


def test_plane_attitude_quaternion_yaw_crosses_the_controls():
    """ArduPlane feeds the quaternion's yaw to the rudder: the same bank turns far less (SITL trap)."""
    turned = {}
    for name, mask, yaw in (("yaw0", 0, 0.0), ("yaw_heading", 0, None)):
        with InProcess("arduplane") as fake:
            c = fake.client()
            try:
                engage(c, "arduplane")
                c.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 33, 50000)
                c.recv("GLOBAL_POSITION_INT")
                course0 = math.atan2(c.vehicle.vy, c.vehicle.vx)
                roll = math.radians(-30.0)

                def send(cl, roll=roll, yaw=yaw, mask=mask):
                    psi = math.radians(cl.vehicle.hdg / 100.0) if yaw is None else yaw
                    cr, sr, cy, sy = (
                        math.cos(roll / 2),
                        math.sin(roll / 2),
                        math.cos(psi / 2),
                        math.sin(psi / 2),
                    )
                    q = [cr * cy, sr * cy, -sr * sy, cr * sy]
                    cl.m.mav.set_attitude_target_send(0, 1, 1, mask, q, 0, 0, 0, 0.6)

                stream_setpoints(c, 4000, send)
                turned[name] = math.remainder(math.atan2(c.vehicle.vy, c.vehicle.vx) - course0, 2 * math.pi)
            finally:
                c.close()
    assert turned["yaw0"] < -math.radians(20)  # from a right-hand loiter bank to 30 deg left
    assert abs(turned["yaw_heading"]) < 0.3 * abs(turned["yaw0"])


def test_set_mode_message_and_px4_unsupported_frame_and_mission_count():
    with InProcess("arducopter") as fake:
        c = fake.client()
        try:
            c.wait_sim(4500)
            c.m.mav.set_mode_send(1, 1, 4)
            ack = c.recv(
                "COMMAND_ACK", cond=lambda a: a.command == 11
            )  # ArduPilot acks SET_MODE as command 11
            assert ack is not None and ack.result == 0
            c.m.mav.mission_request_list_send(1, 1)
            mc = c.recv("MISSION_COUNT")
            assert mc is not None and mc.count == 0
        finally:
            c.close()
    with InProcess("px4") as fake:
        c = fake.client()
        try:
            c.velocity_setpoint(1.0, 0.0, frame=9)  # BODY_OFFSET_NED: not handled by PX4
            st = c.recv("STATUSTEXT", cond=lambda s: "unsupported" in s.text)
            assert st is not None
        finally:
            c.close()


def test_tcpin_link_serves_a_client_and_a_new_connection_replaces_it():
    """The shell on a real TCP socket: a client is served; a second connection takes the port over (a
    restarted companion gets it back at once) and is served in turn."""
    with FakeThread("arducopter") as fake:
        first = Client(fake.url)
        try:
            hb = first.recv("HEARTBEAT")
            assert hb is not None and (hb.type, hb.autopilot, hb.custom_mode) == (2, 3, CRUISE["arducopter"])
            assert first.command(mavlink.MAV_CMD_REQUEST_MESSAGE, 148) == mavlink.MAV_RESULT_ACCEPTED
            second = Client(fake.url)
            try:
                assert second.recv("HEARTBEAT") is not None
                assert second.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 33, 50000) == 0
                t0 = second.sim_time_ms()
                gs = [m for m in second.drain(0.3) if m.get_type() == "GLOBAL_POSITION_INT"
                      and m.get_srcSystem() == 1]
                assert len(gs) >= 3 and all(m.time_boot_ms > t0 for m in gs)
            finally:
                second.close()
        finally:
            first.close()


def test_signed_links_answer_only_frames_signed_with_the_key():
    """``signing_key``: everything the fake sends is signed; unsigned or wrongly signed commands get no
    answer, commands signed with the key do."""
    key = bytes(range(32))
    with FakeThread("arducopter", signing_key=key) as fake:
        c = Client(fake.url)
        try:
            hb = c.recv("HEARTBEAT")
            assert hb is not None and hb.get_header().incompat_flags & mavlink.MAVLINK_IFLAG_SIGNED
            c.m.mav.command_long_send(1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0)
            assert c.recv("COMMAND_ACK", 0.5) is None  # unsigned: dropped (10 s simulated)
            c.m.setup_signing(bytes(32), sign_outgoing=True)
            c.m.mav.command_long_send(1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0)
            assert c.recv("COMMAND_ACK", 0.5) is None  # signed with another key: dropped
            c.m.setup_signing(key, sign_outgoing=True)
            assert c.command(mavlink.MAV_CMD_REQUEST_MESSAGE, 148) == mavlink.MAV_RESULT_ACCEPTED
            ver = c.recv("AUTOPILOT_VERSION")
            assert ver is not None and ver._signed  # checked against the key by the client
        finally:
            c.close()


def test_udpout_link_like_px4_sitl():
    """``--listen udpout:`` sends to a fixed port (PX4's 14540 style) and answers on its own port."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.1)
    port = sock.getsockname()[1]
    ap = FakeAutopilot("px4", load_scenario(SCENARIOS["px4"]), [f"udpout:127.0.0.1:{port}"], speedup=20.0,
                       duration_s=30.0)
    th = threading.Thread(target=ap.run, daemon=True)
    th.start()
    parser = mavlink.MAVLink(None)
    enc = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
    try:
        hb = src = None
        end = time.monotonic() + 3.0
        while time.monotonic() < end and hb is None:
            try:
                data, src = sock.recvfrom(65536)
            except TimeoutError:
                continue
            hb = next((m for m in parser.parse_buffer(data) or [] if m.get_type() == "HEARTBEAT"), None)
        assert hb is not None and hb.autopilot == mavlink.MAV_AUTOPILOT_PX4
        sock.sendto(enc.command_long_encode(1, 1, 511, 0, 33, 20000, 0, 0, 0, 0, 0).pack(enc), src)
        ack = None
        end = time.monotonic() + 3.0
        while time.monotonic() < end and ack is None:
            try:
                data, _ = sock.recvfrom(65536)
            except TimeoutError:
                continue
            ack = next((m for m in parser.parse_buffer(data) or [] if m.get_type() == "COMMAND_ACK"), None)
        assert ack is not None and ack.command == 511 and ack.result == 0
    finally:
        sock.close()
        ap.request_stop()
        th.join(5)
        ap.close()


def test_param_set_is_live_and_gcs_requests():
    """PARAM_SET GUID_TIMEOUT shortens the timeout; REQUEST_DATA_STREAM, GET_MESSAGE_INTERVAL, TIMESYNC."""
    with InProcess("arducopter") as fake:
        c = fake.client()
        try:
            c.m.mav.param_set_send(1, 1, b"GUID_TIMEOUT", 1.0, mavlink.MAV_PARAM_TYPE_REAL32)
            pv = c.recv("PARAM_VALUE", cond=lambda p: p.param_id == "GUID_TIMEOUT")
            assert pv is not None and pv.param_value == 1.0
            c.m.mav.request_data_stream_send(1, 1, mavlink.MAV_DATA_STREAM_POSITION, 10, 1)
            c.drain(0.2)
            assert c.command(mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, 33) == mavlink.MAV_RESULT_ACCEPTED
            mi = c.recv("MESSAGE_INTERVAL", cond=lambda m: m.message_id == 33)
            assert mi is not None and mi.interval_us == 100000
            c.m.mav.timesync_send(0, 12345)
            ts = c.recv("TIMESYNC", cond=lambda m: m.ts1 == 12345)
            assert ts is not None and ts.tc1 > 0
            engage(c, "arducopter")
            stream_setpoints(c, 1500, lambda cl: cl.velocity_setpoint(5.0, 0.0))
            t_last = c.vehicle.time_boot_ms
            c.wait_sim(t_last + 3500)  # 1 s timeout plus the stop, well before the default 3 s
            assert abs(c.vehicle.vx) < 50
        finally:
            c.close()


def test_px4_integer_parameters_are_bytewise():
    import struct

    with InProcess("px4") as fake:
        c = fake.client()
        try:
            c.m.mav.param_request_read_send(1, 1, b"MAV_SYS_ID", -1)
            pv = c.recv("PARAM_VALUE", cond=lambda p: p.param_id == "MAV_SYS_ID")
            assert pv is not None and pv.param_type == mavlink.MAV_PARAM_TYPE_INT32
            assert struct.unpack("<i", struct.pack("<f", pv.param_value))[0] == 1
        finally:
            c.close()


def test_px4_fixed_wing_attitude_offboard():
    """``--profile px4`` with a plane scenario: HEARTBEAT fixed wing, OFFBOARD after an attitude stream,
    a left bank flown as a left turn, loss of the stream -> HOLD."""
    c = InProcess("px4", scenario=load_scenario(SCENARIOS["arduplane"]), duration=60.0).client()
    roll = math.radians(-25.0)
    q = [math.cos(roll / 2), math.sin(roll / 2), 0.0, 0.0]

    def bank_left(cl):
        cl.m.mav.set_attitude_target_send(0, 1, 1, 0b00000111, q, 0, 0, 0, 0.6)

    try:
        hb = c.recv("HEARTBEAT")
        assert hb is not None and hb.type == mavlink.MAV_TYPE_FIXED_WING and hb.autopilot == 12
        c.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 33, 50000)
        assert c.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6) == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        stream_setpoints(c, 1200, bank_left)
        bank_left(c)
        assert c.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6) == mavlink.MAV_RESULT_ACCEPTED
        stream_setpoints(c, 1500, bank_left)  # the bank swings from the clockwise loiter to the left
        course0 = math.atan2(c.vehicle.vy, c.vehicle.vx)
        stream_setpoints(c, 2500, bank_left)
        turned = math.remainder(math.atan2(c.vehicle.vy, c.vehicle.vx) - course0, 2 * math.pi)
        assert turned < -math.radians(20), f"course changed by {math.degrees(turned):.1f} deg"
        assert c.recv("HEARTBEAT", 3.0, cond=lambda h: h.custom_mode == CRUISE["px4"]) is not None
    finally:
        c.close()


def test_ground_truth_does_not_depend_on_the_wall_clock():
    """Fixed steps: the same scenario at two speedups gives identical ground truth and metrics."""
    def run(speedup: float) -> dict:
        with FakeAutopilot("arduplane", load_scenario(SCENARIOS["arduplane"]),
                           [f"tcpin:127.0.0.1:{free_port()}"], speedup=speedup, duration_s=25.0,
                           wait_for_client=False) as ap:
            metrics = ap.run()
        metrics.pop("wall_time_s")
        return metrics

    assert run(100.0) == run(400.0)
