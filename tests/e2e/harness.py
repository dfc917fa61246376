"""End-to-end harness: fake autopilot, target emitter and companion as separate processes on loopback.

Every process runs in its own process group and is killed in ``finally``; ports are found at run time
(bind port 0 on 127.0.0.1); every wait is bounded. Between the companion and the fake autopilot sits a
recording TCP proxy: it forwards bytes both ways unchanged and decodes both streams, so a test sees every
message the companion sent, stamped with the vehicle time (``time_boot_ms``) last seen from the autopilot,
and every HEARTBEAT the autopilot sent.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from sim.loopback import free_port, wait_tcp_listening

ROOT = Path(__file__).resolve().parents[2]
ENCLOSE = [sys.executable, "-m", "enclose"]
SCENARIOS = ROOT / "configs" / "scenarios"
COMPANION_CONFIGS = ROOT / "configs" / "companion"

# The speedup of the lockstep runs, by the fake's profile: the rate of the stretches the fake runs free
# (before the companion answers, while it is silent), where a host delay is that many times longer in
# vehicle time, and so is the error of a stamp the proxy gives (the last vehicle time it saw). While the
# companion answers, lockstep holds simulated time until the setpoint answering each position arrives and
# is otherwise uncapped: the loop flown is the same at any rate, and the run goes as fast as the two
# processes answer each other (x25-35 of wall time on a two-core host). PX4 stays at 5x: at 20x on a
# loaded host its first OFFBOARD request was refused and the proxy stamped the request 3.2 s after the
# pre-OFFBOARD stream began, where the tests allow 2 s.
LOCKSTEP_SPEEDUP = {"arducopter": 20.0, "arduplane": 20.0, "px4": 5.0}

# Stated bounds (ground truth, lockstep, 20 Hz control). Measured values are in docs/companion.md;
# test_e2e_engagement.py holds each profile to them, the other modules borrow the ArduCopter ones.
# The RMS window starts at t = 20 s of the clock, which starts before ArduCopter's start-up trap (GUIDED
# is lost at 4 s and taken back at 5 s) and the copter's climb from hover to 8 m/s; in some runs the
# end of the approach transient (the steady turn is carried by the twisting integral w, which builds at
# alpha2 = 0.3 m/s^2 per s) still falls in the window: typical 0.15-0.3 m, worst seen 0.65 m.
BOUNDS = {
    "arducopter": {"settle_time_s": 40.0, "rho_rms_m": 1.0},
    "arduplane": {"settle_time_s": 45.0, "rho_rms_m": 0.6},
    "px4": {"settle_time_s": 40.0, "rho_rms_m": 0.6},
}
CONTROL_PERIOD_S = 0.05  # the companion configs' 20 Hz law


@dataclass
class Seen:
    """One decoded message passing the proxy."""

    host_s: float
    vehicle_t_s: float | None
    message: object


@dataclass
class Capture:
    to_vehicle: list[Seen] = field(default_factory=list)     # companion -> autopilot
    from_vehicle: list[Seen] = field(default_factory=list)   # autopilot -> companion (HEARTBEAT, positions)


class RecordingProxy:
    """TCP proxy 127.0.0.1:listen_port -> 127.0.0.1:upstream_port that decodes what passes."""

    def __init__(self, upstream_port: int) -> None:
        self.upstream_port = upstream_port
        self.server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.server.bind(("127.0.0.1", 0))
        self.server.listen(1)
        self.port = self.server.getsockname()[1]
        self.capture = Capture()
        self._raw: list[tuple[float, bool, bytes]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _pump(self, src: socket.socket, dst: socket.socket, from_vehicle: bool) -> None:
        # Forward at once and keep the raw bytes; decoding waits until the run is over so the proxy
        # takes no CPU from the processes under test. The host time is taken before forwarding: stamped
        # after, a thread kept from the GIL on a busy host could stamp a position later than the answer
        # the other direction's thread has already seen to it.
        while not self._stop.is_set():
            try:
                data = src.recv(65536)
            except OSError:
                break
            if not data:
                break
            host_s = time.monotonic()
            try:
                dst.sendall(data)
            except OSError:
                break
            self._raw.append((host_s, from_vehicle, data))
        for s in (src, dst):
            try:
                s.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass

    def decode(self) -> Capture:
        """Decode everything recorded, in arrival order, stamping vehicle time."""
        parsers = {True: mavlink2.MAVLink(None), False: mavlink2.MAVLink(None)}
        capture, vehicle_t = Capture(), None
        for host_s, from_vehicle, data in sorted(self._raw, key=lambda item: item[0]):
            for msg in parsers[from_vehicle].parse_buffer(data) or []:
                if msg.get_type() == "BAD_DATA":
                    continue
                if from_vehicle and msg.get_srcSystem() == 1 and msg.get_srcComponent() == 1:
                    t = getattr(msg, "time_boot_ms", None)
                    if isinstance(t, int):
                        vehicle_t = t * 1e-3
                sink = capture.from_vehicle if from_vehicle else capture.to_vehicle
                sink.append(Seen(host_s, vehicle_t, msg))
        self.capture = capture
        return capture

    def _run(self) -> None:
        self.server.settimeout(0.2)
        while not self._stop.is_set():
            try:
                client, _ = self.server.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            try:
                upstream = socket.create_connection(("127.0.0.1", self.upstream_port), timeout=5.0)
            except OSError:
                client.close()  # the autopilot has gone (end of run): refuse the companion's reconnect
                continue
            upstream.settimeout(None)
            client.settimeout(None)
            for sock in (client, upstream):
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            threading.Thread(target=self._pump, daemon=True, args=(client, upstream, False)).start()
            threading.Thread(target=self._pump, daemon=True, args=(upstream, client, True)).start()

    def close(self) -> None:
        self._stop.set()
        self.server.close()


class Processes:
    """Start processes in their own groups; kill every group on close."""

    def __init__(self, out_dir: Path) -> None:
        self.out_dir = out_dir
        self.procs: dict[str, subprocess.Popen] = {}
        self.files = []

    def start(self, name: str, args: list[str]) -> subprocess.Popen:
        out = open(self.out_dir / f"{name}.out", "w")
        err = open(self.out_dir / f"{name}.err", "w")
        self.files += [out, err]
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        p = subprocess.Popen(args, stdout=out, stderr=err, cwd=ROOT, env=env, start_new_session=True)
        self.procs[name] = p
        return p

    def stop(self, name: str, timeout_s: float = 5.0) -> int | None:
        p = self.procs[name]
        if p.poll() is None:
            try:
                os.killpg(p.pid, signal.SIGINT)
            except ProcessLookupError:
                pass
            try:
                p.wait(timeout_s)
            except subprocess.TimeoutExpired:
                pass
        return p.poll()

    def close(self) -> None:
        for p in self.procs.values():
            if p.poll() is None:
                try:
                    os.killpg(p.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                try:
                    p.wait(5.0)
                except subprocess.TimeoutExpired:
                    pass
        for f in self.files:
            f.close()


@dataclass
class RunResult:
    out_dir: Path
    report: dict
    capture: Capture
    csv_rows: list[dict]
    companion_log: str
    companion_rc: int | None
    replay: dict | None = None  # enclose replay --json of the companion's record


def scenario_with_faults(base: Path, out: Path, faults: str, duration_s: float | None = None) -> Path:
    """A copy of a scenario with a [faults] table (and optionally a shorter run)."""
    text = base.read_text()
    if duration_s is not None:
        import re

        text = re.sub(r"(?m)^duration_s = .*$", f"duration_s = {duration_s}", text, count=1)
    path = out / f"{base.stem}-faults.toml"
    path.write_text(text + "\n[faults]\n" + faults + "\n")
    return path


def config_variant(base: Path, out: Path, replacements: dict[str, str]) -> Path:
    """A copy of a companion config with whole lines replaced (key -> new line)."""
    import re

    text = base.read_text()
    for key, line in replacements.items():
        text, n = re.subn(rf"(?m)^{re.escape(key)} = .*$", line, text, count=1)
        if n != 1:
            raise KeyError(f"{key} not in {base}")
    path = out / f"{base.stem}-variant.toml"
    path.write_text(text)
    return path


def px4_fixed_wing_inputs(out: Path) -> tuple[Path, Path]:
    """``(companion config, scenario)`` of a PX4 fixed wing: the plane's config flying PX4's attitude
    offboard (bank + thrust, the autopilot's own timeout), on 60 s of the plane scenario (past the plane's
    45 s settle bound, 40 s of the RMS window)."""
    config = config_variant(COMPANION_CONFIGS / "fake-arduplane.toml", out, {
        "profile": 'profile = "px4_fw"', "control_mode": 'control_mode = "turn_rate"',
        "action": 'action = "autopilot_timeout"'})
    scenario = scenario_with_faults(SCENARIOS / "arduplane-maneuvering.toml", out, "", duration_s=60.0)
    return config, scenario


def run_engagement(profile: str, out_dir: Path, *, speedup: float = 10.0, scenario: Path | None = None,
                   companion_config: Path | None = None, external_target: bool = False,
                   extra_run_args: tuple[str, ...] = (), fake_args_extra: tuple[str, ...] = (),
                   wall_timeout_s: float = 120.0, lockstep: bool = True, capped: bool = False,
                   own_target_link: bool = False) -> RunResult:
    """One closed-loop engagement; returns the fake's report, what passed the proxy and the companion CSV.

    ``lockstep`` (the default): the fake autopilot holds simulated time after each vehicle position until
    the companion's setpoint arrives (``enclose fake-autopilot --lockstep``, docs/fake-autopilot.md), so
    the loop flown is the same on a busy machine as on an idle one; the wall time is then not fixed.
    ``capped``: ``speedup`` caps the lockstep stretches too (``--lockstep-capped``), for a companion whose
    answers do not follow its reading of the link in order (MAVSDK's telemetry threads).
    ``own_target_link``: the companion reads the fake's internal target from a second link of the fake
    (``--target-connect``), as the mavsdk backend needs.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    scenario = scenario or SCENARIOS / f"{profile}-maneuvering.toml"
    companion_config = companion_config or COMPANION_CONFIGS / f"fake-{profile}.toml"
    vehicle_port, target_port = free_port(), free_port()
    report = out_dir / "report.json"
    procs = Processes(out_dir)
    proxy = RecordingProxy(vehicle_port)
    try:
        fake_args = ENCLOSE + ["fake-autopilot", str(scenario), "--profile", profile,
                               "--listen", f"tcpin:127.0.0.1:{vehicle_port}",
                               "--speedup", str(speedup), "--out", str(out_dir), "--no-record"]
        if external_target:
            fake_args += ["--listen", f"tcpin:127.0.0.1:{target_port}", "--target", "external"]
        elif own_target_link:
            fake_args += ["--listen", f"tcpin:127.0.0.1:{target_port}"]
            extra_run_args = ("--target-connect", f"tcp:127.0.0.1:{target_port}", *extra_run_args)
        if lockstep:
            fake_args += ["--lockstep"] + (["--lockstep-capped"] if capped else [])
        fake_args += list(fake_args_extra)
        fake = procs.start("fake", fake_args)
        _wait_for_port(vehicle_port, 10.0)
        procs.start("companion", ENCLOSE + [
            "run", str(companion_config), "--connect", f"tcp:127.0.0.1:{proxy.port}",
            "--csv", str(out_dir / "companion.csv"), "--log", str(out_dir / "companion.log"),
            "--out", str(out_dir / "record"), *extra_run_args])
        if external_target:
            from sim.scenario import load_scenario

            o = load_scenario(scenario).origin
            _wait_for_port(target_port, 10.0)
            procs.start("target", ENCLOSE + [
                "target", str(scenario), "--connect", f"tcp:127.0.0.1:{target_port}",
                f"--origin={o.lat_deg},{o.lon_deg},{o.alt_m}", "--speedup", str(speedup)])
        try:
            fake.wait(wall_timeout_s)
        except subprocess.TimeoutExpired:
            raise AssertionError(
                f"the fake autopilot did not finish within {wall_timeout_s} s of wall time") from None
        companion_rc = procs.stop("companion")
        if external_target:
            procs.stop("target")
    finally:
        procs.close()
        proxy.close()
    proxy.decode()
    rows = []
    if (out_dir / "companion.csv").exists():
        with open(out_dir / "companion.csv", newline="") as fh:
            rows = [{k: float(v) for k, v in r.items()} for r in csv.DictReader(fh)]
    log = (out_dir / "companion.log").read_text() if (out_dir / "companion.log").exists() else ""
    if not report.exists():
        raise AssertionError(f"no report from the fake autopilot; see {out_dir}")
    replayed = replay_record(out_dir / "record")
    if replayed is not None and replayed["setpoints_recorded"] > 0 and not (
            replayed["max_setpoint_rel_diff"] is not None and replayed["max_setpoint_rel_diff"] <= 1e-9
            and replayed["setpoints_matched"] == replayed["setpoints_recorded"]):
        raise AssertionError(f"enclose replay does not reproduce the recorded setpoints: {replayed}")
    return RunResult(out_dir, json.loads(report.read_text()), proxy.capture, rows, log, companion_rc,
                     replayed)


def replay_record(folder: Path) -> dict | None:
    """``enclose replay --json`` of the companion's record in ``folder`` (None if there is none)."""
    import contextlib
    import io

    from enclose.cli import main

    tlog = folder / "companion.tlog"
    if not tlog.exists():
        return None
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        rc = main(["replay", str(tlog), "--json"])
    if rc != 0:
        raise AssertionError(f"enclose replay {tlog} failed with exit code {rc}")
    return json.loads(out.getvalue())




def _wait_for_port(port: int, timeout_s: float) -> None:
    if not wait_tcp_listening(port, timeout_s):
        raise AssertionError(f"nothing listening on 127.0.0.1:{port} after {timeout_s} s")


def statustexts(capture: Capture) -> list[tuple[float | None, str]]:
    """Texts the companion sent (chunks joined), with the vehicle time of their first chunk."""
    out, parts = [], {}
    for seen in capture.to_vehicle:
        m = seen.message
        if m.get_type() != "STATUSTEXT":
            continue
        text = m.text.decode() if isinstance(m.text, bytes) else m.text
        if m.id == 0:
            out.append((seen.vehicle_t_s, text))
        else:
            parts.setdefault(m.id, [seen.vehicle_t_s, ""])[1] += text
    return out + [tuple(v) for v in parts.values()]


def heartbeat_modes(capture: Capture) -> list[tuple[float, int]]:
    """(vehicle time, custom_mode) of every autopilot HEARTBEAT seen."""
    return [(s.vehicle_t_s, s.message.custom_mode) for s in capture.from_vehicle
            if s.message.get_type() == "HEARTBEAT" and s.message.get_srcSystem() == 1
            and s.message.get_srcComponent() == 1 and s.vehicle_t_s is not None]


def answer_stamp(seen) -> float | None:
    """Vehicle time a companion message answers: its own time_boot_ms if it has one (setpoints carry the
    time of the position update they were computed from), else the last vehicle time seen by the proxy."""
    t = getattr(seen.message, "time_boot_ms", None)
    return t * 1e-3 if isinstance(t, int) and t > 0 else seen.vehicle_t_s
