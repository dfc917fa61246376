"""The rate of a lockstep run (sim.fake.server): uncapped while the peer answers, capped with
``lockstep_capped``, on a loopback socket with a scripted peer that answers every position.

Both bounds are one-sided in the direction a busy machine cannot break: the capped run cannot finish
sooner than its simulated time over the speedup, and the uncapped run is given fifty times the wall time
it needs on an idle machine while a capped one would need more than that.
"""

from __future__ import annotations

import socket
import threading
import time

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from sim.fake.server import FakeAutopilot
from sim.loopback import ROOT, free_port
from sim.scenario import load_scenario

SCENARIO = ROOT / "configs" / "scenarios" / "arducopter-maneuvering.toml"


class _Writer:
    def __init__(self, sock: socket.socket) -> None:
        self.write = sock.sendall


def _answer_every_position(port: int, stop: threading.Event) -> None:
    """Connect, then answer each GLOBAL_POSITION_INT with a velocity setpoint stamped with its time."""
    deadline = time.monotonic() + 10.0
    while True:
        try:
            sock = socket.create_connection(("127.0.0.1", port), timeout=1.0)
            break
        except OSError:
            if time.monotonic() > deadline:
                return
            time.sleep(0.02)
    mav = mavlink2.MAVLink(_Writer(sock), srcSystem=255, srcComponent=190)
    sock.settimeout(0.1)
    with sock:
        while not stop.is_set():
            try:
                data = sock.recv(65536)
            except TimeoutError:
                continue
            except OSError:
                return
            if not data:
                return
            for msg in mav.parse_buffer(data) or []:
                if msg.get_type() == "GLOBAL_POSITION_INT":
                    mav.set_position_target_local_ned_send(msg.time_boot_ms, 1, 1, 1, 3527, 0, 0, 0,
                                                           0.0, 0.0, 0.0, 0, 0, 0, 0, 0)


def _fly(speedup: float, sim_s: float, capped: bool) -> tuple[float, dict]:
    port = free_port()
    stop = threading.Event()
    with FakeAutopilot("arducopter", load_scenario(SCENARIO), [f"tcpin:127.0.0.1:{port}"],
                       speedup=speedup, duration_s=sim_s, lockstep_timeout_s=0.5,
                       lockstep_capped=capped) as ap:
        peer = threading.Thread(target=_answer_every_position, args=(port, stop), daemon=True)
        peer.start()
        try:
            ap.run()
        finally:
            stop.set()
            peer.join(5.0)
        wall_s = time.monotonic() - ap.clock_start_wall
        return wall_s, ap.lockstep.stats()


def test_an_answering_peer_runs_simulated_time_past_the_speedup():
    wall_s, stats = _fly(speedup=0.2, sim_s=2.0, capped=False)  # capped: at least 10 s of wall time
    assert stats["answered"] >= 5, stats  # 4 Hz positions: the peer answered, the run was in lockstep
    assert wall_s < 5.0, f"2 s simulated took {wall_s:.2f} s of wall time: capped at x0.2?"


def test_lockstep_capped_keeps_the_speedup_as_a_cap():
    wall_s, stats = _fly(speedup=2.0, sim_s=2.0, capped=True)
    assert stats["answered"] >= 5, stats
    assert wall_s >= 1.0 - 0.02, f"2 s simulated in {wall_s:.2f} s of wall time: faster than x2"


def test_lockstep_capped_without_lockstep_is_a_one_line_error(capsys):
    from enclose.cli import main

    rc = main(["fake-autopilot", str(SCENARIO), "--profile", "arducopter", "--listen",
               f"tcpin:127.0.0.1:{free_port()}", "--lockstep-capped"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and err == ["enclose fake-autopilot: error: --lockstep-capped needs --lockstep"], err
