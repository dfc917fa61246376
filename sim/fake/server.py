"""The fake autopilot's shell: its links (sockets), pacing against the wall clock, lockstep, recording.

It listens like SITL (``tcpin:`` / ``udpin:`` URLs, one peer per link; or ``udpout:``, pushing to a
fixed address as PX4 SITL does). Simulated time runs at ``speedup`` times wall time and is what
``time_boot_ms`` carries; it starts when the first client connects (SITL's clock also waits for its
first client), unless ``wait_for_client`` is false. Everything the autopilot does is the core's
(:class:`sim.fake.core.AutopilotCore`); this module moves bytes between it and the sockets
(:mod:`sim.fake.links`).

With ``log_dir`` the run is recorded: ``fake-<profile>.tlog`` holds every frame sent and received on every
link (wall-clock Unix timestamps), ``truth.csv`` the true states sampled for the report
(:data:`sim.fake.truth.TRUTH_COLUMNS`), flushed every half second of wall time.
"""

from __future__ import annotations

import json
import math
import os
import selectors
import signal
import socket
import sys
import time
from pathlib import Path
from typing import TextIO

from companion.config import ConfigError
from companion.mavlink.transport import LinkError
from companion.tlog import TlogWriter
from sim.fake.core import AutopilotCore, deliver
from sim.fake.firmware import profile_for
from sim.fake.links import Link
from sim.fake.truth import TRUTH_FLUSH_WALL_S, rho_m
from sim.fake.wire import Outgoing
from sim.pacing import Lockstep
from sim.scenario import Scenario

__all__ = ["FakeAutopilot", "install_signal_handlers", "write_report"]


class FakeAutopilot:
    """The fake autopilot process: links, pacing, lockstep and recording around an :class:`AutopilotCore`.

    Use as a context manager (``with FakeAutopilot(...) as ap: ap.run()``) or call :meth:`close`: it
    closes the sockets and the recording.

    Parameters
    ----------
    profile : str
        ``arducopter``, ``arduplane`` or ``px4``.
    scenario : Scenario
        The parsed scenario.
    listen : list of str
        ``tcpin:HOST:PORT`` / ``udpin:HOST:PORT`` / ``udpout:HOST:PORT`` URLs, one link each.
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
        and ``truth.csv`` (the true states at ``run.truth_rate_hz``, :data:`sim.fake.truth.TRUTH_COLUMNS`).
    signing_key : bytes or None
        MAVLink 2 signing secret (32 bytes) for every link: frames sent are signed, frames received
        unsigned or signed with another key are dropped.
    lockstep_timeout_s : float or None
        Lockstep pacing (:mod:`sim.pacing`): after a vehicle position, simulated time waits for the
        companion's setpoint, at most this long in wall time. None: free-running at ``speedup``.
        While a peer answers, simulated time runs as fast as its answers come; ``speedup`` paces only
        the free-running stretches.
    lockstep_capped : bool
        With lockstep: ``speedup`` caps simulated time while a peer answers too. For a peer whose
        answers do not follow from reading the link in order (a companion on MAVSDK, whose telemetry
        reaches it through MAVSDK's threads after a host-time delay), or traffic timed by the wall
        clock beside it (hostile senders, forged positions): the cap bounds what such a delay costs
        in simulated time.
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
        lockstep_capped: bool = False,
    ) -> None:
        self.profile = profile_for(profile, scenario)
        if not speedup > 0 or not math.isfinite(speedup):
            raise ConfigError(f"--speedup must be a positive number, got {speedup}")
        self.links: list[Link] = []
        self.tlog: TlogWriter | None = None
        self._csv: TextIO | None = None
        self.verbose = verbose
        self.log_stream = log_stream if log_stream is not None else sys.stderr
        self.core = AutopilotCore(
            self.profile, scenario, len(listen), duration_s=duration_s, target=target, target_as=target_as,
            log=self._log_line if verbose else None,
        )
        if not listen:
            raise ConfigError("at least one --listen URL is needed")
        if lockstep_timeout_s is not None and not (0 < lockstep_timeout_s <= 10.0):
            raise ConfigError(f"--lockstep-timeout must be in (0, 10] s, got {lockstep_timeout_s}")
        self.lockstep = Lockstep(lockstep_timeout_s) if lockstep_timeout_s is not None else None
        if lockstep_capped and self.lockstep is None:
            raise ConfigError("--lockstep-capped needs --lockstep")
        self.lockstep_capped = lockstep_capped
        self.scenario = scenario
        self.speedup = float(speedup)
        self.duration_s = self.core.duration_s
        self.status_every_s = status_every_s
        self.wait_for_client = wait_for_client
        self._stop = False
        self._stop_reason = ""
        self._next_status_t = 0.0
        self._csv_flushed = 0.0
        try:
            for i, url in enumerate(listen):
                link = Link(url, i, signing_key)
                link.on_connect = self._on_connect
                self.links.append(link)
                self.core.set_connected(i, link.connected)
        except LinkError as exc:
            self.close()
            raise ConfigError(f"--listen {exc}") from None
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

    def __enter__(self) -> FakeAutopilot:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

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
        self.core.truth.attach(self._csv)
        self._csv.flush()
        self._csv_flushed = time.monotonic()

    def _close_recording(self) -> None:
        if self._csv is not None:
            self.core.truth.attach(None)
            self._csv.close()
            self._csv = None
        if self.tlog is not None:
            for link in self.links:
                link.tlog = None
            self.tlog.close()
            self.tlog = None

    # ----- the core's clock and log -----
    @property
    def sim_time(self) -> float:
        return self.core.sim_time

    def _log_line(self, text: str) -> None:
        print(f"[fake {self.profile.name} t={self.core.sim_time:7.2f}] {text}", file=self.log_stream,
              flush=True)

    def log(self, text: str) -> None:
        self.core.log(text)

    # ----- moving messages -----
    def _send(self, items: list[Outgoing]) -> None:
        deliver(items, self.links, self._position_sent if self.lockstep is not None else None)

    def _position_sent(self, link: int, time_boot_ms: int) -> None:
        self.lockstep.position_sent(link, time_boot_ms, time.monotonic())

    def _on_connect(self, link: Link) -> None:
        self.log(f"link {link.url}: client connected")
        self._send(self.core.connect(link.index))

    def _step(self) -> None:
        self._send(self.core.step())
        if self.verbose and self.core.sim_time + 1e-9 >= self._next_status_t:
            self._next_status_t += self.status_every_s
            self._print_status()

    def _print_status(self) -> None:
        core = self.core
        v, s = core.vehicle, core.target_sample
        rng, _, rho = rho_m(self.scenario.reference, core.sim_time, v, s)
        wall = time.monotonic() - self.clock_start_wall if self.clock_start_wall else 0.0
        rate = core.sim_time / wall if wall > 0 else 0.0
        extra = ""
        if core.target_mode == "external":
            ext = core.external
            extra = f" target=external({ext.count} msgs)" if ext.last else " target=scenario(none yet)"
        print(
            f"[fake {self.profile.name}] t={core.sim_time:7.2f}s mode={core.firmware.mode:<9} "
            f"range={rng:7.1f}m rho={rho:+7.2f}m a_lat={v.lateral_accel:+6.2f}m/s^2 "
            f"speed={v.ground_speed_m_s:5.1f}m/s links={sum(lk.connected for lk in self.links)} "
            f"x{rate:4.1f}{extra}",
            file=self.log_stream,
            flush=True,
        )

    def _answer_paced(self) -> bool:
        """Lockstep with a peer answering: simulated time runs as fast as the answers come, uncapped.

        Every answer acts from the step after its position at any rate, so the cap would only add wall
        time. It stays with ``lockstep_capped`` and with an external target, whose emitter runs its own
        clock at ``speedup``.
        """
        return (self.lockstep is not None and self.lockstep.locked and not self.lockstep_capped
                and self.started_wall is not None and self.core.target_mode != "external")

    def request_stop(self, reason: str = "stop requested") -> None:
        self._stop = True
        self._stop_reason = reason

    # ----- main loop -----
    def run(self) -> dict | None:
        """Run until the duration is simulated (or a stop is requested); returns the metrics dict."""
        sel = selectors.DefaultSelector()
        registered: dict[socket.socket, Link] = {}
        core = self.core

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

        n_steps = core.n_steps
        wall_start = time.monotonic()
        if not self.wait_for_client:
            self.started_wall = self.clock_start_wall = wall_start
            core.start_clock(announce=False)
        lockstep = self.lockstep
        held = False
        try:
            while not self._stop and not core.finished:
                sync_selector()
                now = time.monotonic()
                if self.started_wall is None:
                    timeout = 0.05
                elif self._answer_paced() and not held:
                    timeout = 0.0
                else:
                    next_wall = self.started_wall + (core.step_index + 1) * core.dt / self.speedup
                    timeout = max(0.0, next_wall - now)
                    if held:  # waiting for the companion's answer: wake up for it, or at the timeout
                        timeout = max(timeout, lockstep.release_s() - now)
                for link in {key.data: None for key, _ in sel.select(timeout)}:
                    msgs = link.read()
                    core.set_connected(link.index, link.connected)
                    for msg in msgs:
                        if lockstep is not None:
                            lockstep.received(link.index, msg, time.monotonic())
                        self._send(core.handle(link.index, msg))
                if self.started_wall is None:
                    if any(lk.connected for lk in self.links):
                        self.started_wall = self.clock_start_wall = time.monotonic()
                        self.log("first client connected: simulated clock starts")
                        self._send(core.start_clock())
                    else:
                        continue
                if lockstep is not None:
                    for lk in self.links:
                        if not lk.connected:
                            lockstep.forget(lk.index)
                    now = time.monotonic()
                    was_held, held = held, lockstep.holding(now)
                    behind = now - (self.started_wall + core.step_index * core.dt / self.speedup)
                    if was_held and not held and behind > 0.0:
                        # Lockstep: the time spent waiting is not made up by a burst of steps; simulated
                        # time resumes at speedup from here.
                        self.started_wall += behind
                answer_paced = self._answer_paced()
                if answer_paced:
                    due = n_steps  # up to the next position, which holds until its answer
                else:
                    # catch up with the wall clock: the target step index is absolute, so no drift
                    # accumulates
                    due = int((time.monotonic() - self.started_wall) * self.speedup / core.dt)
                budget = 200  # at most this many steps before servicing the sockets again
                while (not held and core.step_index < min(due, n_steps) and budget > 0
                       and not self._stop):
                    self._step()
                    budget -= 1
                    if lockstep is not None and lockstep.holding(time.monotonic()):
                        held = True
                        break
                if answer_paced:
                    # Free running, should the answers stop, resumes at speedup from here.
                    self.started_wall = time.monotonic() - core.step_index * core.dt / self.speedup
                self._flush()
                if self._csv is not None and time.monotonic() - self._csv_flushed >= TRUTH_FLUSH_WALL_S:
                    self._csv.flush()
                    self._csv_flushed = time.monotonic()
        finally:
            self._flush()
            sel.close()
            self._close_recording()
        if self._stop_reason:
            self.log(self._stop_reason)
        if lockstep is not None:
            st = lockstep.stats()
            wall = time.monotonic() - self.clock_start_wall if self.clock_start_wall else 0.0
            print(f"[fake {self.profile.name}] lockstep: {st['answered']} positions answered, "
                  f"{st['timeouts']} timeouts, {st['waited_s']:.2f} s of wall time waiting; "
                  f"{core.sim_time:.2f} s simulated, x{core.sim_time / wall if wall > 0 else 0.0:.2f} "
                  "of wall time", file=self.log_stream, flush=True)
        if core.target_mode == "external":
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

    def _flush(self) -> None:
        for lk in self.links:
            lk.flush()
            self.core.set_connected(lk.index, lk.connected)

    def metrics(self) -> dict | None:
        """Ground-truth metrics with the keys of ``enclose sim --json``; None before two samples exist."""
        m = self.core.metrics()
        if m is None:
            return None
        m["wall_time_s"] = time.monotonic() - self.clock_start_wall if self.clock_start_wall else 0.0
        return m

    def external_target_stats(self) -> dict:
        """Messages taken from the external target and how their stamps compared with this clock."""
        return self.core.external_target_stats()

    @property
    def truth(self):
        return self.core.truth.columns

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
