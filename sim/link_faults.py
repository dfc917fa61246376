"""A faulty UDP link and hostile senders on loopback, for tests and benchmarks of the companion's link trust.

:class:`FaultyProxy` stands between an autopilot that pushes to it (``udpout``) and a companion that
listens (``udpin``): every datagram in either direction is dropped, duplicated, held back behind the
next ones (reordered) and delayed by a seeded random generator, so a run is reproducible. It can also
forge, as a man in the middle of an unsigned link can: a copy of every vehicle position moved by
``jump_m`` (an implausible jump), or ``flood`` extra positions between real ones (a position flood).

:class:`HostileSender` is a second sender on the companion's port: an impostor claiming the
autopilot's identity (HEARTBEAT in the guided mode and positions ``offset_m`` away, optionally signed
with its own key), a second target with the target's system id, or garbage datagrams. It counts what
the companion sends back to it (nothing, if the companion pins its peers).

Everything is bound to 127.0.0.1, runs in one daemon thread per object and stops on :meth:`close`.
"""

from __future__ import annotations

import heapq
import math
import os
import random
import select
import socket
import threading
import time
from dataclasses import dataclass

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from companion.mavlink import units  # noqa: E402
from companion.mavlink.geodesy import GeodeticPoint, LocalFrame  # noqa: E402
from companion.mavlink.trust import enable_signing  # noqa: E402

__all__ = ["Faults", "FaultyProxy", "HostileSender"]

FLOOD_GAP_MAX_MS = 100  # forged floods span at most this much vehicle time after a real position


@dataclass(frozen=True)
class Faults:
    """Probabilities per datagram (each direction) and the forgeries of vehicle positions."""

    loss: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0     # held back until the next datagram or two have gone
    delay_s: float = 0.0     # uniform extra delay in [0, delay_s] of wall time
    jump_m: float = 0.0      # forge a copy of each vehicle position this far east or west (alternately)
    flood: int = 0           # forge this many extra positions after each real one (moved along its velocity)
    seed: int = 0


class FaultyProxy:
    """UDP proxy: autopilot -> ``port`` -> companion at ``companion_port``, and the replies back."""

    def __init__(self, companion_port: int, faults: Faults, vehicle_sysid: int = 1,
                 speedup: float = 1.0) -> None:
        self.faults = faults
        self.speedup = speedup  # simulated seconds per wall second: forged positions go out at their time
        self.companion = ("127.0.0.1", companion_port)
        self.vehicle_sysid = vehicle_sysid
        self.rng = random.Random(faults.seed)
        self.up = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)     # faces the autopilot
        self.up.bind(("127.0.0.1", 0))
        self.port = self.up.getsockname()[1]
        self.down = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)   # faces the companion
        self.down.bind(("127.0.0.1", 0))
        self.autopilot: tuple[str, int] | None = None
        self.counts = {"forwarded": 0, "dropped": 0, "duplicated": 0, "reordered": 0, "forged": 0,
                       "superseded": 0}
        self._queue: list[tuple[float, int, socket.socket, tuple[str, int], bytes]] = []
        self._held: dict[int, list[tuple[socket.socket, tuple[str, int], bytes]]] = {0: [], 1: []}
        self._n = 0
        self._parser = mavlink.MAVLink(None)
        self._parser.robust_parsing = True
        self._forger = mavlink.MAVLink(None, srcSystem=vehicle_sysid, srcComponent=1)
        self._last_position: tuple[int, object] | None = None
        self._newest_real_ms = -1  # the newest real vehicle position seen (time_boot_ms)
        self._forged_ms: dict[int, int] = {}  # queued forged positions: queue number -> stamp (ms)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    # ----- the faults
    def _schedule(self, direction: int, sock: socket.socket, dest: tuple[str, int], data: bytes) -> None:
        f, rng = self.faults, self.rng
        if rng.random() < f.loss:
            self.counts["dropped"] += 1
            return
        copies = 2 if rng.random() < f.duplicate else 1
        self.counts["duplicated"] += copies - 1
        held = self._held[direction]
        if rng.random() < f.reorder:
            self.counts["reordered"] += 1
            held.append((sock, dest, data))  # goes out after the next datagram of this direction
            return
        now = time.monotonic()
        for _ in range(copies):
            self._push(now + rng.uniform(0.0, f.delay_s), sock, dest, data)
        for item in held:
            self._push(now + rng.uniform(0.0, f.delay_s) + 1e-4, *item)
        held.clear()

    def _push(self, at: float, sock: socket.socket, dest: tuple[str, int], data: bytes) -> int:
        self._n += 1
        heapq.heappush(self._queue, (at, self._n, sock, dest, data))
        return self._n

    def _forgeries(self, data: bytes) -> list[tuple[float, int, bytes]]:
        """Forged positions: wall-clock delay after the real one they are made from, stamp (ms), frame."""
        f = self.faults
        if not (f.jump_m or f.flood):
            return []
        out = []
        for m in self._parser.parse_buffer(data) or []:
            if m.get_type() != "GLOBAL_POSITION_INT" or m.get_srcSystem() != self.vehicle_sysid:
                continue
            last, self._last_position = self._last_position, (m.time_boot_ms, m)
            self._newest_real_ms = max(self._newest_real_ms, m.time_boot_ms)
            if f.jump_m:
                sign = 1.0 if (m.time_boot_ms // 50) % 2 else -1.0
                forged = self._position(m, m.time_boot_ms + 25, 0.0, sign * f.jump_m)
                # Sent right behind the real one: on a starved host a copy held back to its stamp would be
                # overtaken by the next real position and only ever be seen as an old one.
                out.append((0.0, m.time_boot_ms + 25, forged))
            if f.flood and last is not None:
                # Plausible and right: the vehicle moved along its reported velocity to each new stamp.
                # Between the positions of a steady stream: after a stall of the autopilot (a starved
                # host) the gap is long, and copies spread over it would be stamped up to seconds ahead of
                # the real positions still to come, which would then look like a clock that went back.
                gap = min(m.time_boot_ms - last[0], FLOOD_GAP_MAX_MS)
                for k in range(1, f.flood + 1):
                    dt_ms = (k * gap) // (f.flood + 1)
                    if dt_ms > 0:
                        dt_s = units.ms_to_s(dt_ms)
                        forged = self._position(m, m.time_boot_ms + dt_ms, units.cm_s_to_m_s(m.vx) * dt_s,
                                                units.cm_s_to_m_s(m.vy) * dt_s)
                        out.append((dt_s / self.speedup, m.time_boot_ms + dt_ms, forged))
        self.counts["forged"] += len(out)
        return out

    def _position(self, m, time_boot_ms: int, north_m: float, east_m: float) -> bytes:
        """``m`` moved ``north_m``, ``east_m`` and stamped ``time_boot_ms``."""
        here = GeodeticPoint(units.deg_e7_to_deg(m.lat), units.deg_e7_to_deg(m.lon), units.mm_to_m(m.alt))
        p = LocalFrame(here).to_geodetic(east_m, north_m, 0.0)
        msg = mavlink.MAVLink_global_position_int_message(
            time_boot_ms, units.deg_to_deg_e7(p.lat_deg), units.deg_to_deg_e7(p.lon_deg), m.alt,
            m.relative_alt, m.vx, m.vy, m.vz, m.hdg)
        return bytes(msg.pack(self._forger))

    # ----- the loop
    def _run(self) -> None:
        while not self._stop.is_set():
            timeout = 0.02
            if self._queue:
                timeout = max(0.0, min(timeout, self._queue[0][0] - time.monotonic()))
            try:
                ready, _, _ = select.select([self.up, self.down], [], [], timeout)
            except (OSError, ValueError):
                return
            for sock in ready:
                try:
                    data, addr = sock.recvfrom(65535)
                except OSError:
                    continue
                if sock is self.up:
                    self.autopilot = addr
                    self._schedule(0, self.down, self.companion, data)
                    now = time.monotonic()
                    for delay_s, stamp_ms, forged in self._forgeries(data):
                        n = self._push(now + delay_s, self.down, self.companion, forged)
                        self._forged_ms[n] = stamp_ms
                elif self.autopilot is not None:
                    self._schedule(1, self.up, self.autopilot, data)
            now = time.monotonic()
            while self._queue and self._queue[0][0] <= now:
                _, n, sock, dest, data = heapq.heappop(self._queue)
                if self._forged_ms.pop(n, self._newest_real_ms) < self._newest_real_ms:
                    # A forger slips its copies in between real positions: one still queued when a newer
                    # real one has gone (this thread was descheduled) is not sent.
                    self.counts["superseded"] += 1
                    continue
                try:
                    sock.sendto(data, dest)
                    self.counts["forwarded"] += 1
                except OSError:
                    pass

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.up.close()
        self.down.close()


class HostileSender:
    """A second sender on the companion's listening port (see the module docstring).

    ``kind``: ``"autopilot"`` (HEARTBEAT in custom mode ``guided_mode`` and positions ``offset_m`` north
    of ``origin``, as system ``system_id`` component 1), ``"target"`` (positions only, as the target's
    system id) or ``"garbage"`` (random datagrams, half of them shaped like MAVLink 2 frames of unknown
    message ids). ``rate_hz`` datagrams per second of wall time; ``speedup`` scales the stamps.
    """

    def __init__(self, companion_port: int, kind: str, *, origin: GeodeticPoint | None = None,
                 offset_m: float = 283.0, system_id: int = 1, guided_mode: int = 4, rate_hz: float = 100.0,
                 speedup: float = 1.0, signing_key: bytes | None = None, seed: int = 1) -> None:
        if kind not in ("autopilot", "target", "garbage"):
            raise ValueError(f"unknown kind {kind!r}")
        self.kind = kind
        self.dest = ("127.0.0.1", companion_port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.frame = LocalFrame(origin) if origin is not None else None
        self.offset_m = offset_m
        self.guided_mode = guided_mode
        self.period_s = 1.0 / rate_hz
        self.speedup = speedup
        self.rng = random.Random(seed)
        self.mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=1)
        if signing_key is not None:
            enable_signing(self.mav, signing_key, 0)
        self._rx = mavlink.MAVLink(None)
        self._rx.robust_parsing = True
        self.sent = 0
        self.received: dict[str, int] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    @property
    def setpoints_received(self) -> int:
        return sum(n for k, n in self.received.items() if k.startswith("SET_"))

    def _datagram(self, t_s: float, k: int) -> bytes:
        if self.kind == "garbage":
            n = self.rng.randint(16, 120)
            junk = bytearray(self.rng.getrandbits(8) for _ in range(n))
            if k % 2:
                # MAVLink 2 header: magic, length, flags 0, seq, system, component, a message id nobody has
                junk[:10] = bytes([0xFD, n - 12, 0, 0, k & 0xFF, 1, 1, 0xFF, 0xFF, 0x7F])
            return bytes(junk)
        t_ms = int(t_s * 1000)
        if self.kind == "autopilot" and k % 10 == 0:
            msg = mavlink.MAVLink_heartbeat_message(
                mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_SAFETY_ARMED,
                self.guided_mode, mavlink.MAV_STATE_ACTIVE, 3)
        else:
            p = self.frame.to_geodetic(0.0, self.offset_m, 20.0)
            msg = mavlink.MAVLink_global_position_int_message(
                t_ms, units.deg_to_deg_e7(p.lat_deg), units.deg_to_deg_e7(p.lon_deg), units.m_to_mm(p.alt_m),
                units.m_to_mm(20.0), 800, 0, 0, 0)
        return bytes(msg.pack(self.mav))

    def _run(self) -> None:
        start = time.monotonic()
        k = 0
        while not self._stop.is_set():
            now = time.monotonic()
            try:
                self.sock.sendto(self._datagram((now - start) * self.speedup, k), self.dest)
                self.sent += 1
            except OSError:
                pass
            k += 1
            while True:
                try:
                    data = self.sock.recv(65535)
                except OSError:
                    break
                for m in self._rx.parse_buffer(data) or []:
                    self.received[m.get_type()] = self.received.get(m.get_type(), 0) + 1
            self._stop.wait(max(0.0, start + k * self.period_s - time.monotonic()))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.sock.close()


# ------------------------------------------------------------------------------------------------
# One probe run: the fake ArduCopter -> FaultyProxy -> enclose run (udpin), hostile senders beside it.
# ------------------------------------------------------------------------------------------------

def config_with_link_keys(base: os.PathLike | str, out: os.PathLike | str, **link_keys: str) -> str:
    """A copy of a companion configuration with extra ``[link]`` keys (values written as TOML strings)."""
    from pathlib import Path

    lines = Path(base).read_text().splitlines()
    at = lines.index("[link]") + 1
    lines[at:at] = [f'{k} = "{v}"' for k, v in link_keys.items()]
    path = Path(out)
    path.write_text("\n".join(lines) + "\n")
    return str(path)


def write_key(path: os.PathLike | str, key: bytes) -> str:
    """A signing key file readable by its owner only."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as fh:
        fh.write(key)
    return str(path)


def law_rate(rows: list[dict]) -> dict:
    """Guidance steps per second of vehicle time: the mean over the run and the busiest 1 s window."""
    t = sorted(r["t"] for r in rows)
    if len(t) < 2:
        return {"steps": len(t), "mean_hz": None, "max_1s_hz": None}
    busiest, j = 0, 0
    for i in range(len(t)):
        while t[i] - t[j] >= 1.0 - 1e-6:
            j += 1
        busiest = max(busiest, i - j + 1)
    return {"steps": len(t), "mean_hz": (len(t) - 1) / (t[-1] - t[0]), "max_1s_hz": float(busiest)}


def run_probe(out_dir, *, faults: Faults = Faults(), hostile: tuple[dict, ...] = (), speedup: float = 10.0,
              duration_s: float | None = None, fake_key: str | None = None,
              companion_config: str | None = None, fake_listen_extra: tuple[str, ...] = (),
              wall_timeout_s: float = 120.0, lockstep: bool = False) -> dict:
    """Fly the fake ArduCopter's maneuvering scenario through a :class:`FaultyProxy` with hostile senders.

    ``hostile``: keyword arguments of :class:`HostileSender` (without the port). Returns the fake's
    ground-truth report, the companion's counters (its exit summary), its law rate, what every hostile
    sender received, and the proxy's counts. ``lockstep``: the fake waits for the companion's answer to
    each position (``--lockstep``, :mod:`sim.pacing`), so a busy host does not change the loop flown; on a
    link that loses or holds back datagrams it waits out a timeout for each unanswered position. Every
    process is killed if anything goes wrong.
    """
    import csv
    import json
    import re
    import signal
    import subprocess
    import sys
    from pathlib import Path

    from sim.loopback import ROOT, free_port, stop_processes
    from sim.scenario import load_scenario

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    scenario = ROOT / "configs" / "scenarios" / "arducopter-maneuvering.toml"
    config = companion_config or str(ROOT / "configs" / "companion" / "fake-arducopter.toml")
    origin = load_scenario(scenario).origin
    enclose = [sys.executable, "-m", "enclose"]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proxy = FaultyProxy(0, faults, speedup=speedup)
    # The companion's port is taken after the proxy's own (bound to port 0, which may be handed a port
    # just released), and taken again if something else binds it before the companion does.
    taken = {proxy.port, proxy.down.getsockname()[1]}

    def pick_port() -> int:
        port = free_port(socket.SOCK_DGRAM)
        while port in taken:
            port = free_port(socket.SOCK_DGRAM)
        taken.add(port)
        proxy.companion = ("127.0.0.1", port)
        return port

    companion_port = pick_port()
    senders: list[HostileSender] = []
    procs: list[subprocess.Popen] = []
    files = []

    def start(name: str, args: list[str]) -> subprocess.Popen:
        files.append(open(out / f"{name}.err", "w"))
        p = subprocess.Popen(args, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=files[-1],
                             start_new_session=True)
        procs.append(p)
        return p

    report = out / "report.json"
    for name in ("events.log", "guidance.csv", "report.json"):
        (out / name).unlink(missing_ok=True)  # a folder used before: only this run's files are read
    try:
        for attempt in range(3):
            companion = start("companion", enclose + [
                "run", config, "--connect", f"udpin:127.0.0.1:{companion_port}", "--quiet",
                "--out", str(out / "record"), "--csv", str(out / "guidance.csv"),
                "--log", str(out / "events.log")])
            deadline = time.monotonic() + 20.0
            while time.monotonic() < deadline and not (out / "events.log").exists() \
                    and companion.poll() is None:
                time.sleep(0.05)  # the companion listens once it has opened its record
            if companion.poll() is None or attempt == 2 \
                    or "cannot listen" not in (out / "companion.err").read_text():
                break
            procs.remove(companion)
            companion_port = pick_port()
        # The fake writes its report as report.json in --out.
        fake_args = ["fake-autopilot", str(scenario), "--profile", "arducopter",
                     "--listen", f"udpout:127.0.0.1:{proxy.port}",
                     "--speedup", f"{speedup:g}", "--out", str(out), "--no-record"]
        if duration_s is not None:
            fake_args += ["--sim-seconds", f"{duration_s:g}"]
        if fake_key is not None:
            fake_args += ["--signing-key", fake_key]
        if lockstep:
            fake_args += ["--lockstep"]
            if hostile or faults.jump_m or faults.flood or faults.delay_s:
                # Hostile and forged traffic is timed by the wall clock x speedup: the rate stays capped
                # so that it meets the engagement in the proportion it was set up for.
                fake_args += ["--lockstep-capped"]
        for url in fake_listen_extra:
            fake_args += ["--listen", url]
        fake = start("fake", enclose + fake_args)
        # The hostile senders join an engagement in progress: pinning is trust on first use, and only
        # signing stops a sender that speaks before the autopilot (docs/companion.md).
        deadline = time.monotonic() + 30.0
        while hostile and time.monotonic() < deadline and fake.poll() is None \
                and "autopilot found" not in (out / "events.log").read_text():
            time.sleep(0.05)
        for spec in hostile:
            senders.append(HostileSender(companion_port, origin=origin, speedup=speedup, **spec))
        try:
            fake.wait(wall_timeout_s)
        except subprocess.TimeoutExpired:
            raise RuntimeError(
                f"the fake autopilot did not finish within {wall_timeout_s:g} s; see {out}") from None
        for s in senders:
            s.close()
        os.killpg(procs[0].pid, signal.SIGINT)
        procs[0].wait(20.0)
    finally:
        for s in senders:
            s.close()
        proxy.close()
        stop_processes(procs, files)
    events = (out / "events.log").read_text() if (out / "events.log").exists() else ""
    found = re.findall(r"(\d+) guidance setpoints sent; dropped: ([^;]*);", events)
    counts = {}
    setpoints = None
    if found:
        setpoints = int(found[-1][0])
        counts = {k: int(v) for k, v in (item.rsplit(" ", 1) for item in found[-1][1].split(", "))}
    rows = []
    if (out / "guidance.csv").exists():
        with open(out / "guidance.csv", newline="") as fh:
            rows = [{"t": float(r["t_s"]), "rho": float(r["rho_m"])} for r in csv.DictReader(fh)]
    late = [r["rho"] ** 2 for r in rows if r["t"] >= 40.0]
    return {
        "report": json.loads(report.read_text()) if report.exists() else {},
        "replay": _replay(out / "record" / "companion.tlog"),
        "setpoints": setpoints,
        "counts": counts,
        "law_rate": law_rate(rows),
        # the companion's own view: RMS of its rho (guidance CSV) over t >= 40 s
        "own_rms_m": math.sqrt(sum(late) / len(late)) if late else None,
        "hostile": [{"kind": s.kind, "sent": s.sent, "received": dict(s.received),
                     "setpoints_received": s.setpoints_received} for s in senders],
        "proxy": dict(proxy.counts),
        "events": events,
    }


def _replay(tlog) -> dict | None:
    """``enclose replay --json`` of a record (None if there is none): the setpoints it reproduces."""
    import contextlib
    import io
    import json

    from enclose.cli import main

    if not tlog.exists():
        return None
    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(io.StringIO()):
        rc = main(["replay", str(tlog), "--json"])
    if rc != 0:
        return None
    r = json.loads(out.getvalue())
    return {k: r.get(k) for k in ("setpoints_recorded", "setpoints_matched", "max_setpoint_rel_diff")}
