"""Tests against a real ArduPilot or PX4 SITL; skipped unless one is named by the environment.

ENCLOSE_SITL_URL      connection string of the SITL, e.g. tcp:127.0.0.1:5762 (ArduPilot) or
                      udpin:127.0.0.1:14540 (PX4)
ENCLOSE_SITL_PROFILE  arducopter, arduplane or px4
ENCLOSE_SITL_ENGAGE   set to 1 to also let the companion engage and fly for ENCLOSE_SITL_SECONDS
                      (default 60) against a target published by `enclose target`; the vehicle must be
                      armed and airborne (see README.md in this folder)

Every test bounds its time; the engage test kills the processes it starts.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from companion.companion_config import load_companion_config
from companion.mavlink.link import MavLink
from companion.mavlink.messages import mavlink2, set_message_interval
from companion.mavlink.profiles import get_profile

ROOT = Path(__file__).resolve().parents[2]
URL = os.environ.get("ENCLOSE_SITL_URL")
PROFILE = os.environ.get("ENCLOSE_SITL_PROFILE", "arducopter")

pytestmark = pytest.mark.skipif(not URL, reason="no SITL: set ENCLOSE_SITL_URL (and ENCLOSE_SITL_PROFILE)")


@pytest.fixture
def link():
    lk = MavLink(URL, system_id=1, component_id=191)
    try:
        yield lk
    finally:
        lk.close()


def _collect(lk, seconds, predicate=None):
    got, deadline = [], time.monotonic() + seconds
    while time.monotonic() < deadline:
        got += lk.poll(0.05)
        if predicate is not None and predicate(got):
            break
    return got


def test_the_sitl_is_the_autopilot_of_the_profile(link):
    profile = get_profile(PROFILE)
    got = _collect(link, 10.0, lambda g: any(r.message.get_type() == "HEARTBEAT"
                                             and r.message.get_srcComponent() == 1 for r in g))
    hbs = [r.message for r in got
           if r.message.get_type() == "HEARTBEAT" and r.message.get_srcComponent() == 1]
    assert hbs, f"no autopilot HEARTBEAT on {URL} within 10 s"
    assert hbs[0].get_srcSystem() == 1 and hbs[0].autopilot == profile.autopilot


def test_set_message_interval_raises_the_position_rate(link):
    _collect(link, 5.0, lambda g: any(r.message.get_type() == "HEARTBEAT" for r in g))
    link.send(set_message_interval(1, 1, mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 20.0))
    got = _collect(link, 3.0)
    acks = [r.message for r in got if r.message.get_type() == "COMMAND_ACK" and r.message.command == 511]
    assert acks and acks[0].result == mavlink2.MAV_RESULT_ACCEPTED
    t = [r.message.time_boot_ms for r in got if r.message.get_type() == "GLOBAL_POSITION_INT"
         and r.message.get_srcSystem() == 1]
    assert len(t) > 10
    rate = (len(t) - 1) / ((t[-1] - t[0]) * 1e-3)
    assert rate > 10.0, f"GLOBAL_POSITION_INT at {rate:.1f} Hz of vehicle time"


@pytest.mark.skipif(os.environ.get("ENCLOSE_SITL_ENGAGE") != "1", reason="set ENCLOSE_SITL_ENGAGE=1 to fly")
def test_the_companion_engages_and_commands_the_sitl(tmp_path):
    seconds = float(os.environ.get("ENCLOSE_SITL_SECONDS", "60"))
    config = ROOT / "configs" / "companion" / f"sitl-{PROFILE}.toml"
    cfg = load_companion_config(config)
    target_url = os.environ.get("ENCLOSE_SITL_TARGET_URL")
    procs = []
    try:
        companion = subprocess.Popen(
            [sys.executable, "-m", "enclose", "run", str(config), "--connect", URL,
             "--engage",
             "--csv", str(tmp_path / "companion.csv"), "--log", str(tmp_path / "companion.log"),
             "--wall-seconds", str(seconds)], cwd=ROOT, start_new_session=True,
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        procs.append(companion)
        if target_url:
            scenario = ROOT / "configs" / "scenarios" / f"{PROFILE}-maneuvering.toml"
            origin = os.environ.get("ENCLOSE_SITL_ORIGIN", "-35.363261,149.165230,584")
            procs.append(subprocess.Popen(
                [sys.executable, "-m", "enclose", "target", str(scenario), "--connect",
                 target_url, f"--origin={origin}", "--target-sysid", str(cfg.target.system_id)], cwd=ROOT,
                start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        companion.wait(seconds + 30.0)
        assert companion.returncode == 0
        log = (tmp_path / "companion.log").read_text()
        assert "guidance engaged" in log, log[-3000:]
        rows = (tmp_path / "companion.csv").read_text().splitlines()
        assert len(rows) > 10 * seconds / 2, "fewer guidance steps than half the run at 10 Hz"
    finally:
        for p in procs:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGINT)
                try:
                    p.wait(10.0)
                except subprocess.TimeoutExpired:
                    os.killpg(p.pid, signal.SIGKILL)
