"""Stand-alone target emitter: publishes a scenario's simulated target over MAVLink.

For running beside an autopilot that has no target of its own (real SITL, or
the fake autopilot with ``--target external``). The target is the scenario's
:class:`~sim.scenario.TargetTrajectory`, published as system ``sysid``
(default 2), component 1, as GLOBAL_POSITION_INT plus, if asked, FOLLOW_TARGET
or ADSB_VEHICLE (the same encoding as the fake autopilot's internal target).

Clock: the emitter follows the autopilot's simulated time. Every message from
system 1 that carries ``time_boot_ms`` re-anchors the clock; between them the
clock advances by wall time x the autopilot's measured rate (``speedup`` until it
is measured, see :class:`AutopilotClock`). Until an autopilot is heard, the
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
import socket
import sys
import time
from dataclasses import dataclass

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from companion.config import ConfigError  # noqa: E402
from companion.mavlink import units  # noqa: E402
from companion.mavlink.geodesy import GeodeticPoint, LocalFrame  # noqa: E402
from companion.mavlink.trust import (  # noqa: E402
    SignedParser,
    enable_signing,
    read_signing_key,
    signing_timestamp,
)
from sim.fake_autopilot import encode_target_messages  # noqa: E402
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
    """

    RATE_WINDOW_S = 0.2

    def __init__(self, speedup: float, wall_now: float) -> None:
        self.speedup = speedup
        self.rate = speedup
        self._anchor_sim = 0.0
        self._anchor_wall = wall_now
        self._ref: tuple[float, float] | None = None  # (sim, wall) at the start of the rate window
        self.following = False

    def now(self, wall_now: float) -> float:
        return self._anchor_sim + (wall_now - self._anchor_wall) * self.rate

    def anchor(self, sim_s: float, wall_now: float) -> None:
        if self._ref is None or sim_s < self._ref[0]:  # first anchor, or the autopilot's clock went back
            self._ref = (sim_s, wall_now)
            self.rate = self.speedup
        elif wall_now - self._ref[1] >= self.RATE_WINDOW_S:
            # Never faster than the nominal speedup (the autopilot's pacing aims at it; a burst that
            # catches up after a stall is not its rate), never slower than a tenth of it.
            ratio = (sim_s - self._ref[0]) / (wall_now - self._ref[1])
            self.rate = min(max(ratio, 0.1 * self.speedup), self.speedup)
            self._ref = (sim_s, wall_now)
        self._anchor_sim = sim_s
        self._anchor_wall = wall_now
        self.following = True


class ClientLink:
    """A MAVLink 2 client link: ``tcp:HOST:PORT``, ``udpout:HOST:PORT`` or ``udpin:HOST:PORT``.

    TCP reconnects by itself (every second) when the peer goes away, so the emitter
    survives an autopilot restart; UDP ``udpin`` answers the last sender.
    """

    RECONNECT_S = 1.0

    def __init__(self, url: str, sysid: int, signing_key: bytes | None = None) -> None:
        parts = url.split(":")
        if len(parts) != 3 or parts[0] not in ("tcp", "udpout", "udpin", "udp"):
            raise ConfigError(
                f"--connect {url!r}: expected tcp:HOST:PORT, udpout:HOST:PORT or udpin:HOST:PORT"
            )
        try:
            self.addr = (parts[1], int(parts[2]))
        except ValueError:
            raise ConfigError(f"--connect {url!r}: port must be an integer") from None
        self.kind = "udpin" if parts[0] == "udp" else parts[0]
        try:  # a name that does not resolve now will not later: say so instead of retrying for ever
            socket.getaddrinfo(self.addr[0], self.addr[1])
        except (socket.gaierror, OverflowError) as exc:
            raise ConfigError(f"--connect {url!r}: cannot resolve {self.addr[0]!r}: {exc}") from None
        self.url = url
        self.sock: socket.socket | None = None
        self.peer: tuple[str, int] | None = None
        self._next_try = 0.0
        self._out = bytearray()
        self.signing_key = signing_key
        self.rx = self._parser()
        self.mav = mavlink.MAVLink(self, srcSystem=sysid, srcComponent=1)
        if signing_key is not None:
            enable_signing(self.mav, signing_key, 0)
        if self.kind == "udpin":
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                self.sock.bind(self.addr)
            except OSError as exc:
                self.sock.close()
                raise ConfigError(f"--connect {url!r}: cannot listen: {exc.strerror or exc}") from None
        elif self.kind == "udpout":
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.peer = self.addr
        if self.sock is not None:
            self.sock.setblocking(False)

    @property
    def connected(self) -> bool:
        return self.sock is not None and (self.kind != "udpin" or self.peer is not None)

    def ensure(self, now: float) -> None:
        """(Re)connect a TCP link, at most once per second."""
        if self.kind != "tcp" or self.sock is not None or now < self._next_try:
            return
        self._next_try = now + self.RECONNECT_S
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        try:
            s.settimeout(0.5)
            s.connect(self.addr)
        except OSError:
            s.close()
            return
        s.setblocking(False)
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.sock = s
        self.rx = self._parser()

    def _parser(self) -> mavlink.MAVLink:
        rx = SignedParser(None)
        rx.robust_parsing = True
        if self.signing_key is not None:
            enable_signing(rx, self.signing_key, 0)
        return rx

    MAX_BACKLOG = 1 << 16  # bytes queued for a slow TCP peer; beyond that whole frames are dropped

    def _lost(self) -> None:
        if self.sock is not None:
            self.sock.close()
        self.sock = None
        self._out.clear()

    def write(self, buf: bytes) -> None:
        if self.sock is None:
            return
        if self.signing_key is not None:
            # the next frame's signing timestamp follows the wall clock (MAVLink signing)
            self.mav.signing.timestamp = max(self.mav.signing.timestamp, signing_timestamp())
        if self.kind == "tcp":
            # Whole frames only: a frame that does not fit is dropped (as a radio link would drop it), and
            # a partly sent one is finished first, so the peer never sees a cut frame.
            if len(self._out) <= self.MAX_BACKLOG:
                self._out += buf
            self.flush()
            return
        if self.peer is None:
            return
        try:
            self.sock.sendto(buf, self.peer)
        except OSError:
            pass  # a full buffer drops the sample; no listener yet (connection refused) is ignored

    def flush(self) -> None:
        """Send what the TCP peer will take now."""
        if self.kind != "tcp" or self.sock is None or not self._out:
            return
        try:
            sent = self.sock.send(self._out)
            del self._out[:sent]
        except (BlockingIOError, InterruptedError):
            pass
        except OSError:
            self._lost()  # peer gone: reconnect later

    def read(self) -> list:
        if self.sock is None:
            return []
        out = []
        while True:
            try:
                if self.kind == "tcp":
                    data = self.sock.recv(65536)
                    if not data:
                        self._lost()
                        break
                else:
                    data, addr = self.sock.recvfrom(65536)
                    if self.kind == "udpin":
                        self.peer = addr
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                if self.kind == "tcp":
                    self._lost()
                break
            out += [m for m in (self.rx.parse_buffer(data) or []) if m.get_type() != "BAD_DATA"]
        return out

    def fileno(self) -> int | None:
        return self.sock.fileno() if self.sock is not None else None

    def close(self) -> None:
        self._lost()


class TargetEmitter:
    def __init__(self, scenario: Scenario, params: EmitterParams, verbose: bool = False) -> None:
        self.scenario = scenario
        self.p = params
        self.verbose = verbose
        self.frame = LocalFrame(params.origin)
        self.trajectory = TargetTrajectory(scenario.target, scenario.run.step_s)
        self._stop = False
        self.sent = 0
        self.conn = None

    def stop(self) -> None:
        self._stop = True

    def _log(self, text: str) -> None:
        if self.verbose:
            print(f"[target] {text}", file=sys.stderr, flush=True)

    def run(self) -> int:
        if self.conn is None:
            self.conn = ClientLink(self.p.connect, self.p.sysid, self.p.signing_key)
        conn = self.conn
        clock = AutopilotClock(self.p.speedup, time.monotonic())
        period = 1.0 / self.p.rate_hz
        next_pub = 0.0
        dropout = self.scenario.faults.target_dropout_s
        was_connected = False
        try:
            while not self._stop:
                wall = time.monotonic()
                conn.ensure(wall)
                conn.flush()
                if conn.connected != was_connected:
                    was_connected = conn.connected
                    self._log(f"link {self.p.connect} {'up' if was_connected else 'down'}")
                sim = clock.now(wall)
                if self.p.duration_s is not None and sim >= self.p.duration_s:
                    break
                if sim + 1e-9 >= next_pub:
                    # the target's time: the autopilot's clock as estimated here, plus the offset if asked
                    t_target = max(0.0, sim + self.p.clock_offset_s)
                    if conn.connected and (dropout is None or not dropout[0] <= t_target < dropout[1]):
                        sample = self.trajectory.at(t_target)
                        # stamped with the time the state was computed for (time_boot_ms, timestamp)
                        for msg in encode_target_messages(
                            conn.mav,
                            self.frame,
                            sample,
                            int(round(t_target * 1000)),
                            self.p.form,
                            self.scenario.target.icao,
                        ):
                            conn.mav.send(msg)
                        self.sent += 1
                    next_pub += period
                    if next_pub < sim:
                        next_pub = sim + period
                wait = max(0.0, min(0.05, (next_pub - clock.now(time.monotonic())) / self.p.speedup))
                fd = conn.fileno()
                if fd is None:
                    time.sleep(wait)
                    continue
                try:
                    select.select([fd], [], [], wait)
                except (OSError, ValueError):
                    continue
                for msg in conn.read():
                    if msg.get_srcSystem() == AUTOPILOT_SYSID and msg.get_type() in _TIMED:
                        first = not clock.following
                        t_ap = units.ms_to_s(msg.time_boot_ms)
                        clock.anchor(t_ap, time.monotonic())
                        if first:
                            self._log(f"following the autopilot's clock at t = {t_ap:.2f} s")
                            next_pub = t_ap
                        elif next_pub > t_ap + 2.0 * period:
                            next_pub = t_ap  # the autopilot restarted or its clock jumped back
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
    emitter = TargetEmitter(scenario, params, verbose=args.verbose)
    # A bad --connect is refused before anything runs.
    emitter.conn = ClientLink(params.connect, params.sysid, params.signing_key)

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
