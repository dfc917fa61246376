"""Loopback helpers for the processes that stand in for the world (demo, tests, benchmarks)."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

__all__ = ["free_port", "tcp_listening", "wait_tcp_listening", "record_engagement"]

ROOT = Path(__file__).resolve().parents[1]


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    """A port on 127.0.0.1 that is free now (TCP by default, ``socket.SOCK_DGRAM`` for UDP)."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def tcp_listening(port: int) -> bool:
    """True if something listens on TCP ``port`` (read from /proc; True if /proc cannot be read).

    Probing by connecting would count as a client, and the fake autopilot starts its clock at its
    first client.
    """
    try:
        rows = Path("/proc/net/tcp").read_text().splitlines()[1:]
    except OSError:
        return True
    return any(r.split()[3] == "0A" and int(r.split()[1].split(":")[1], 16) == port for r in rows)


def wait_tcp_listening(port: int, timeout_s: float) -> bool:
    """Poll :func:`tcp_listening` until it holds or ``timeout_s`` of wall time has passed."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if tcp_listening(port):
            return True
        time.sleep(0.02)
    return False


def stop_processes(procs, files=()) -> None:
    """Kill what is still running of ``procs`` (each started with ``start_new_session=True``, so its whole
    process group goes) and close ``files``: the one cleanup of every loopback run."""
    for p in procs:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait(5.0)
    for f in files:
        f.close()


def record_engagement(record_dir: Path, duration_s: float, speedup: float, *,
                      log_dir: Path | None = None, profile: str = "arducopter",
                      scenario: Path | None = None, companion_config: Path | None = None,
                      truth_dir: Path | None = None, lockstep: bool = False,
                      lockstep_capped: bool = False) -> Path:
    """Record one engagement: the fake autopilot and ``enclose run --engage`` on loopback.

    The fake (``profile``, default ArduCopter) flies ``scenario`` (default its maneuvering-target
    scenario) for ``duration_s`` simulated seconds at ``speedup``; the companion (``companion_config``,
    default configs/companion/fake-PROFILE.toml) records into ``record_dir`` and is stopped with SIGINT
    (a clean close of its logs) once the fake has finished. With ``truth_dir`` the fake records there
    too (``fake-PROFILE.tlog``, ``truth.csv``) and writes its report as ``report.json``. Standard error
    of both goes to ``fake.err`` and ``companion.err`` in ``log_dir`` if given, else nowhere. Returns
    the companion's telemetry log. Both processes are killed if anything goes wrong. ``lockstep`` runs the
    fake with ``--lockstep`` (docs/fake-autopilot.md), so a busy host does not change what is recorded;
    ``lockstep_capped`` adds ``--lockstep-capped``, for a recording whose record times must follow the
    vehicle's clock at ``speedup`` (uncapped, the steps between two positions go out in one burst).
    """
    record_dir.mkdir(parents=True, exist_ok=True)
    port = free_port()
    enclose = [sys.executable, "-m", "enclose"]
    env = dict(os.environ, PYTHONUNBUFFERED="1")

    files = []

    def stderr(name: str):
        if log_dir is None:
            return subprocess.DEVNULL
        files.append(open(log_dir / f"{name}.err", "w"))
        return files[-1]

    procs: list[subprocess.Popen] = []
    try:
        scenario = scenario or ROOT / "configs" / "scenarios" / f"{profile}-maneuvering.toml"
        companion_config = companion_config or ROOT / "configs" / "companion" / f"fake-{profile}.toml"
        extra = []
        if truth_dir is not None:
            extra = ["--out", str(truth_dir)]
        fake = subprocess.Popen(enclose + [
            "fake-autopilot", str(scenario), "--profile", profile, "--listen", f"tcpin:127.0.0.1:{port}",
            "--speedup", f"{speedup:g}", "--sim-seconds", f"{duration_s:g}",
            *extra, *(["--lockstep"] if lockstep else []),
            *(["--lockstep-capped"] if lockstep and lockstep_capped else [])],
            cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=stderr("fake"), start_new_session=True)
        procs.append(fake)
        if not wait_tcp_listening(port, 10.0):
            where = f"; see {log_dir / 'fake.err'}" if log_dir is not None else ""
            raise RuntimeError(f"the fake autopilot did not start{where}")
        companion = subprocess.Popen(enclose + [
            "run", str(companion_config),
            "--connect", f"tcp:127.0.0.1:{port}", "--engage", "--quiet", "--out", str(record_dir)],
            cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=stderr("companion"), start_new_session=True)
        procs.append(companion)
        fake.wait(duration_s / speedup + 60.0)
        os.killpg(companion.pid, signal.SIGINT)
        companion.wait(10.0)
    finally:
        stop_processes(procs, files)
    return record_dir / "companion.tlog"
