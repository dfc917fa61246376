"""Stand-alone target emitter: publishes a scenario's simulated target over MAVLink.

For running beside an autopilot that has no target of its own (real SITL, or
the fake autopilot with ``--target external``). The target is the scenario's
:class:`~sim.scenario.TargetTrajectory`, published as system ``sysid``
(default 2), component 1, as GLOBAL_POSITION_INT plus, if asked, FOLLOW_TARGET
or ADSB_VEHICLE (the same encoding as the fake autopilot's internal target).

Clock: the emitter follows the autopilot's simulated time. Every message from
system 1 that carries ``time_boot_ms`` re-anchors the clock; between them the
clock advances by wall time x the autopilot's measured rate (``speedup`` until it
is measured), for at most a few of the autopilot's message intervals, so that an
autopilot that stops stops it too (see :class:`AutopilotClock`). Until an autopilot is heard, the
emitter runs its own clock from 0 at ``speedup``. The scenario's
``[faults] target_dropout_s`` window is honoured as well.

Each message is stamped with the simulated time its state was computed for:
GLOBAL_POSITION_INT ``time_boot_ms`` and FOLLOW_TARGET ``timestamp`` (ADSB_VEHICLE
has no time field; the GLOBAL_POSITION_INT sent with it carries the stamp).
``clock_offset_s`` shifts the published target's clock against the autopilot's,
as a target with a wrong clock (or a late link) would show it.
"""

from __future__ import annotations

import math
import os
import select
import signal
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from companion.config import ConfigError  # noqa: E402
from companion.mavlink import units  # noqa: E402
from companion.mavlink.geodesy import GeodeticPoint, LocalFrame  # noqa: E402
from companion.mavlink.transport import LinkError, PeerPolicy, open_transport, parse_connection  # noqa: E402
from companion.mavlink.trust import (  # noqa: E402
    SignedParser,
    enable_signing,
    read_signing_key,
    signing_timestamp,
)
from sim.fake.target_codec import encode_target_messages  # noqa: E402
from sim.scenario import Scenario, TargetTrajectory, load_scenario  # noqa: E402

__all__ = ["EmitterParams", "TargetEmitter", "AutopilotClock", "ClientLink", "parse_origin", "main_from_args"]

AUTOPILOT_SYSID = 1
# Messages of the autopilot that carry time_boot_ms (ms since boot, MAVLink common.xml)
_TIMED = ("GLOBAL_POSITION_INT", "ATTITUDE", "LOCAL_POSITION_NED", "POSITION_TARGET_LOCAL_NED")


def parse_origin(text: str) -> GeodeticPoint:
    """``LAT,LON,ALT`` in degrees, degrees, metres."""
    parts = text.split(",")
    try:
        if len(parts) != 3:
            raise ValueError
        lat, lon, alt = (float(p) for p in parts)
    except ValueError:
        raise ConfigError(
            f"--origin {text!r}: expected LAT,LON,ALT, e.g. -35.363261,149.165230,584"
        ) from None
    if not (-90.0 < lat < 90.0 and -180.0 <= lon <= 180.0 and math.isfinite(alt)):
        raise ConfigError(f"--origin {text!r}: out of range")
    return GeodeticPoint(lat, lon, alt)


@dataclass(frozen=True)
class EmitterParams:
    connect: str
    origin: GeodeticPoint
    sysid: int = 2
    form: str = "global_position_int"
    rate_hz: float = 10.0
    speedup: float = 1.0
    duration_s: float | None = None
    clock_offset_s: float = 0.0
    signing_key: bytes | None = None

    def __post_init__(self) -> None:
        if not 1 <= self.sysid <= 255:
            raise ConfigError(f"--target-sysid must be in 1..255, got {self.sysid}")
        if self.sysid == AUTOPILOT_SYSID:
            raise ConfigError("--target-sysid 1 is the autopilot's; the target needs a system id of its own")
        if self.form not in ("global_position_int", "follow_target", "adsb"):
            raise ConfigError(
                f"--target-as must be global_position_int, follow_target or adsb, got {self.form!r}")
        if not (self.rate_hz > 0 and math.isfinite(self.rate_hz)) or self.rate_hz > 100:
            raise ConfigError(f"--rate must be in (0, 100] Hz, got {self.rate_hz}")
        if not (self.speedup > 0 and math.isfinite(self.speedup)):
            raise ConfigError(f"--speedup must be positive, got {self.speedup}")
        if self.duration_s is not None and not self.duration_s > 0:
            raise ConfigError(f"--sim-seconds must be positive, got {self.duration_s}")
        if not math.isfinite(self.clock_offset_s):
            raise ConfigError(f"--clock-offset must be a number of seconds, got {self.clock_offset_s}")


class AutopilotClock:
    """Simulated time: anchored on the autopilot's ``time_boot_ms``, extrapolated between anchors.

    Between anchors the clock runs at the autopilot's measured rate (simulated seconds per wall second
    over the last :data:`RATE_WINDOW_S` of wall time or more, within 0.1 to 1 x ``speedup``),
    ``speedup`` until it is measured: an
    autopilot that runs slower than its nominal speedup (a fake autopilot in lockstep with a busy
    companion) is then not overtaken between two of its messages.

    It runs at most :attr:`horizon_s` of simulated time past the last anchor: a few of the autopilot's
    message intervals (:data:`HORIZON_INTERVALS` times their mean over the rate window), at least
    :data:`HORIZON_MIN_S`, and :data:`HORIZON_UNMEASURED_S` until measured. An autopilot that stops
    (paused, or a fake in lockstep waiting on a companion the host has not scheduled) then stops this
    clock too, instead of letting the emitter publish where the target will be seconds later: at 20x,
    half a second of wall time would otherwise put the target ten simulated seconds ahead of the
    vehicle, and the companion would take that position as the target's now.
    """

    RATE_WINDOW_S = 0.2
    HORIZON_INTERVALS = 4.0
    HORIZON_MIN_S = 0.2
    HORIZON_UNMEASURED_S = 1.0

    def __init__(self, speedup: float, wall_now: float) -> None:
        self.speedup = speedup
        self.rate = speedup
        self.horizon_s = self.HORIZON_UNMEASURED_S
        self._anchor_sim = 0.0
        self._anchor_wall = wall_now
        self._ref: tuple[float, float] | None = None  # (sim, wall) at the start of the rate window
        self._anchors_in_window = 0
        self.following = False

    def now(self, wall_now: float) -> float:
        ahead = (wall_now - self._anchor_wall) * self.rate
        return self._anchor_sim + (min(ahead, self.horizon_s) if self.following else ahead)

    def anchor(self, sim_s: float, wall_now: float) -> None:
        if self._ref is None or sim_s < self._ref[0]:  # first anchor, or the autopilot's clock went back
            self._ref = (sim_s, wall_now)
            self.rate = self.speedup
            self.horizon_s = self.HORIZON_UNMEASURED_S
            self._anchors_in_window = 0
        else:
            self._anchors_in_window += 1
            if wall_now - self._ref[1] >= self.RATE_WINDOW_S:
                # Never faster than the nominal speedup (the autopilot's pacing aims at it; a burst that
                # catches up after a stall is not its rate), never slower than a tenth of it.
                ratio = (sim_s - self._ref[0]) / (wall_now - self._ref[1])
                self.rate = min(max(ratio, 0.1 * self.speedup), self.speedup)
                interval = (sim_s - self._ref[0]) / self._anchors_in_window
                self.horizon_s = max(self.HORIZON_MIN_S, self.HORIZON_INTERVALS * interval)
                self._ref = (sim_s, wall_now)
                self._anchors_in_window = 0
        self._anchor_sim = sim_s
        self._anchor_wall = wall_now
        self.following = True

    def release(self, wall_now: float) -> None:
        """The autopilot's link went down: run on from the present estimate, unbounded, until heard again."""
        self._anchor_sim, self._anchor_wall = self.now(wall_now), wall_now
        self.following = False


class ClientLink:
    """A MAVLink 2 client link: ``tcp:HOST:PORT``, ``udpout:HOST:PORT`` or ``udpin:HOST:PORT``.

    The bytes travel over a :mod:`companion.mavlink.transport`: TCP connects without blocking and
    again at most once per second when the peer goes away (the emitter survives an autopilot
    restart), with a bounded backlog of whole frames; ``udpin`` answers the last sender. ``clock``
    is the monotonic clock the reconnections are timed on.
    """

    RECONNECT_S = 1.0
    MAX_BACKLOG = 1 << 16  # bytes queued for a slow TCP peer; beyond that whole frames are dropped

    def __init__(self, url: str, sysid: int, signing_key: bytes | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        scheme = url.split(":", 1)[0]
        if scheme not in ("tcp", "udpout", "udpin", "udp") or url.count(":") != 2:
            raise ConfigError(
                f"--connect {url!r}: expected tcp:HOST:PORT, udpout:HOST:PORT or udpin:HOST:PORT"
            )
        self.url = url
        self.signing_key = signing_key
        self.rx = self._parser()
        try:
            self.transport = open_transport(
                parse_connection(url), peer_policy=PeerPolicy.LAST_SENDER, connect_timeout_s=0.0,
                retry_s=self.RECONNECT_S, max_backlog_bytes=self.MAX_BACKLOG, clock=clock,
                on_connect=self._connected)
        except LinkError as exc:
            raise ConfigError(f"--connect: {exc}") from None
        self.mav = mavlink.MAVLink(self, srcSystem=sysid, srcComponent=1)
        if signing_key is not None:
            enable_signing(self.mav, signing_key, 0)

    def _connected(self) -> None:
        self.rx = self._parser()  # a new connection starts a new byte stream

    @property
    def connected(self) -> bool:
        return self.transport.connected

    def _parser(self) -> mavlink.MAVLink:
        rx = SignedParser(None)
        rx.robust_parsing = True
        if self.signing_key is not None:
            enable_signing(rx, self.signing_key, 0)
        return rx

    def write(self, buf: bytes) -> None:
        """File-like write for the encoder: one packed frame."""
        if self.signing_key is not None:
            # the next frame's signing timestamp follows the wall clock (MAVLink signing)
            self.mav.signing.timestamp = max(self.mav.signing.timestamp, signing_timestamp())
        self.transport.write(buf)

    def flush(self) -> None:
        """(Re)connect a TCP link if due, and send what the TCP peer will take now."""
        self.transport.flush()

    def read(self) -> list:
        out = []
        for data, _ in self.transport.read():
            out += [m for m in (self.rx.parse_buffer(data) or []) if m.get_type() != "BAD_DATA"]
        return out

    def fds(self) -> list[int]:
        return self.transport.fds()

    def close(self) -> None:
        self.transport.close()

    def __enter__(self) -> ClientLink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class TargetEmitter:
    """Publishes the scenario's target on a :class:`ClientLink` (``conn``, opened by :meth:`run` if None).

    ``clock`` is the monotonic wall clock (s) everything is timed on. :meth:`run` alternates
    :meth:`turn` (publish what is due) and :meth:`receive` (follow the autopilot's clock), waiting on
    the link between them; a test can call both itself, with times of its own.
    """

    def __init__(self, scenario: Scenario, params: EmitterParams, verbose: bool = False, *,
                 clock: Callable[[], float] = time.monotonic, conn: ClientLink | None = None) -> None:
        self.scenario = scenario
        self.p = params
        self.verbose = verbose
        self.frame = LocalFrame(params.origin)
        self.trajectory = TargetTrajectory(scenario.target, scenario.run.step_s)
        self.clock = clock
        self.conn = conn
        self.autopilot_clock: AutopilotClock | None = None
        self._stop = False
        self.sent = 0
        self._period_s = 1.0 / params.rate_hz
        self._next_pub = 0.0
        self._was_connected = False

    def stop(self) -> None:
        self._stop = True

    def _log(self, text: str) -> None:
        if self.verbose:
            print(f"[target] {text}", file=sys.stderr, flush=True)

    def _link(self) -> ClientLink:
        if self.conn is None:
            self.conn = ClientLink(self.p.connect, self.p.sysid, self.p.signing_key, clock=self.clock)
        return self.conn

    def turn(self, wall: float) -> float | None:
        """Publish the sample due at wall time ``wall``, if any.

        Returns the wall time (s) to wait before the next turn, or None once ``duration_s`` is simulated.
        """
        conn = self._link()
        if self.autopilot_clock is None:
            self.autopilot_clock = AutopilotClock(self.p.speedup, wall)
        clock = self.autopilot_clock
        conn.flush()
        if conn.connected != self._was_connected:
            self._was_connected = conn.connected
            self._log(f"link {self.p.connect} {'up' if self._was_connected else 'down'}")
            if not conn.connected:
                clock.release(wall)
        sim = clock.now(wall)
        if self.p.duration_s is not None and sim >= self.p.duration_s:
            return None
        if sim + 1e-9 >= self._next_pub:
            # the target's time: the autopilot's clock as estimated here, plus the offset if asked
            t_target = max(0.0, sim + self.p.clock_offset_s)
            dropout = self.scenario.faults.target_dropout_s
            if conn.connected and (dropout is None or not dropout[0] <= t_target < dropout[1]):
                sample = self.trajectory.at(t_target)
                # stamped with the time the state was computed for (time_boot_ms, timestamp)
                for msg in encode_target_messages(conn.mav, self.frame, sample, int(round(t_target * 1000)),
                                                  self.p.form, self.scenario.target.icao):
                    conn.mav.send(msg)
                self.sent += 1
            self._next_pub += self._period_s
            if self._next_pub < sim:
                self._next_pub = sim + self._period_s
        return max(0.0, min(0.05, (self._next_pub - clock.now(self.clock())) / self.p.speedup))

    def receive(self, messages: list, wall: float) -> None:
        """Follow the autopilot's clock on its messages that carry ``time_boot_ms``, received at ``wall``."""
        clock = self.autopilot_clock
        if clock is None:
            clock = self.autopilot_clock = AutopilotClock(self.p.speedup, wall)
        for msg in messages:
            if msg.get_srcSystem() == AUTOPILOT_SYSID and msg.get_type() in _TIMED:
                first = not clock.following
                t_ap = units.ms_to_s(msg.time_boot_ms)
                clock.anchor(t_ap, wall)
                if first:
                    self._log(f"following the autopilot's clock at t = {t_ap:.2f} s")
                    self._next_pub = t_ap
                elif self._next_pub > t_ap + 2.0 * self._period_s:
                    self._next_pub = t_ap  # the autopilot restarted or its clock jumped back

    def run(self) -> int:
        conn = self._link()
        try:
            while not self._stop:
                wait = self.turn(self.clock())
                if wait is None:
                    break
                fds = conn.fds()
                if not fds:
                    time.sleep(wait)
                    continue
                try:
                    select.select(fds, [], [], wait)
                except (OSError, ValueError):
                    continue
                self.receive(conn.read(), self.clock())
        finally:
            conn.close()
        self._log(f"published {self.sent} target samples")
        return 0


def main_from_args(args) -> int:
    scenario = load_scenario(args.scenario)
    params = EmitterParams(
        connect=args.connect,
        origin=parse_origin(args.origin),
        sysid=args.sysid,
        form=args.form,
        rate_hz=args.rate if args.rate is not None else scenario.target.rate_hz,
        speedup=args.speedup,
        duration_s=args.duration,
        clock_offset_s=args.clock_offset,
        signing_key=read_signing_key(args.signing_key, "--signing-key") if args.signing_key else None,
    )
    # A bad --connect is refused before anything runs.
    conn = ClientLink(params.connect, params.sysid, params.signing_key)
    emitter = TargetEmitter(scenario, params, verbose=args.verbose, conn=conn)

    def handler(_signum, _frame):
        emitter.stop()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
    print(
        f"enclose target: scenario {scenario.name} as system {params.sysid} ({params.form}) on "
        f"{params.connect} at {params.rate_hz:g} Hz",
        file=sys.stderr,
        flush=True,
    )
    return emitter.run()
