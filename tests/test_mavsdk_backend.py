"""The mavsdk backend's pure parts: configuration, connection strings, the encoding it sends, mode mapping.

The parts that need the binding (its enums, a link opened on loopback) skip with the reason when the
optional extra is missing; the closed loop through MAVSDK is in tests/e2e/test_e2e_mavsdk.py.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from companion.companion_config import load_companion_config
from companion.config import ConfigError
from companion.mavlink import units
from companion.mavlink.mavsdk_backend import MavsdkLink, mavsdk_available, mavsdk_url
from companion.mavlink.profiles import (
    PX4_CUSTOM_MODE_OF_FLIGHT_MODE,
    TYPE_MASK_VEL_YAW,
    GuidanceSetpoint,
    Px4Profile,
    Px4VelocityYawProfile,
)
from enclose.cli import main

ROOT = Path(__file__).resolve().parents[1]
PX4 = ROOT / "configs" / "companion" / "fake-px4.toml"
COPTER = ROOT / "configs" / "companion" / "fake-arducopter.toml"
RATE, WITH_MAVSDK = "position_rate_hz = 20.0", 'position_rate_hz = 20.0\nbackend = "mavsdk"'
needs_mavsdk = pytest.mark.skipif(mavsdk_available() is not None, reason=str(mavsdk_available()))


def _variant(tmp_path, base: Path, old: str, new: str) -> Path:
    text = base.read_text()
    assert old in text
    path = tmp_path / "variant.toml"
    path.write_text(text.replace(old, new, 1))
    return path


def test_the_backend_is_pymavlink_unless_asked(tmp_path):
    assert load_companion_config(PX4).link.backend == "pymavlink"
    path = _variant(tmp_path, PX4, "position_rate_hz = 20.0", 'position_rate_hz = 20.0\nbackend = "mavsdk"')
    config = load_companion_config(path)
    assert config.link.backend == "mavsdk"
    # The law's setpoint through MAVSDK is velocity + yaw; the pymavlink one keeps the feed-forward.
    assert isinstance(config.make_profile(), Px4VelocityYawProfile)
    assert type(load_companion_config(PX4).make_profile()) is Px4Profile


@pytest.mark.parametrize("base, old, new, message", [
    (COPTER, "position_rate_hz = 20.0", 'position_rate_hz = 20.0\nbackend = "mavsdk"', "drives PX4"),
    (PX4, "position_rate_hz = 20.0", 'position_rate_hz = 20.0\nbackend = "mavlink"', "backend"),
    (PX4, "position_rate_hz = 20.0", 'position_rate_hz = 20.0\nbackend = "mavsdk"\nsigning_key_file = "k"',
     "does not sign"),
    (PX4, 'kind = "global_position_int"', 'kind = "adsb"\nicao_address = 1',
     "needs its own link"),
])
def test_what_the_mavsdk_backend_cannot_do_is_a_config_error(tmp_path, base, old, new, message):
    path = _variant(tmp_path, base, old, new)
    if "adsb" in new:
        path = _variant(tmp_path, path, RATE, WITH_MAVSDK)
    with pytest.raises(ConfigError, match=message):
        load_companion_config(path)


def test_run_with_the_mavsdk_backend_needs_the_target_link(capsys):
    rc = main(["run", str(PX4), "--backend", "mavsdk", "--wall-seconds", "1", "--no-record"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "--target-connect" in err[0], err


@pytest.mark.parametrize("ours, theirs", [
    ("udpin:127.0.0.1:14540", "udpin://127.0.0.1:14540"),
    ("udp:0.0.0.0:14540", "udpin://0.0.0.0:14540"),
    ("udpout:10.0.0.2:14557", "udpout://10.0.0.2:14557"),
    ("tcp:127.0.0.1:5760", "tcpout://127.0.0.1:5760"),
    ("tcpin:0.0.0.0:5760", "tcpin://0.0.0.0:5760"),
    ("/dev/ttyUSB0:921600", "serial:///dev/ttyUSB0:921600"),
])
def test_connection_strings_map_to_mavsdk_urls(ours, theirs):
    assert mavsdk_url(ours) == theirs


def test_the_mavsdk_encoding_is_velocity_ned_and_the_commanded_course_as_yaw():
    sp = GuidanceSetpoint(time_boot_ms=1234, course_rad=math.radians(30.0), measured_course_rad=0.0,
                          speed_m_s=8.0, lateral_accel_m_s2=2.0, climb_rate_m_s=0.5)
    (msg,) = Px4VelocityYawProfile().encode(sp, "turn_rate", 1, 1)
    assert TYPE_MASK_VEL_YAW == 2503
    assert (msg.get_type(), msg.coordinate_frame, msg.type_mask) == ("SET_POSITION_TARGET_LOCAL_NED", 1, 2503)
    # Guidance course 30 deg CCW from east = NED yaw 60 deg; 8 m/s along it; climb 0.5 m/s is down -0.5.
    assert msg.yaw == pytest.approx(math.radians(60.0), abs=1e-6)
    assert (msg.vx, msg.vy, msg.vz) == pytest.approx((8.0 * math.sin(math.radians(30.0)),
                                                      8.0 * math.cos(math.radians(30.0)), -0.5), abs=1e-5)
    assert (msg.afx, msg.afy, msg.yaw_rate) == (0.0, 0.0, 0.0)
    assert msg.time_boot_ms == 1234


def test_mavsdk_flight_modes_map_to_the_px4_custom_modes_the_profile_reads():
    px4 = Px4Profile()
    for name, custom in PX4_CUSTOM_MODE_OF_FLIGHT_MODE.items():
        assert px4.is_guided(custom) == (name == "OFFBOARD")
    assert PX4_CUSTOM_MODE_OF_FLIGHT_MODE["HOLD"] == Px4Profile.HOLD
    assert px4.mode_name(PX4_CUSTOM_MODE_OF_FLIGHT_MODE["POSCTL"]) == "POSCTL"
    assert px4.mode_name(PX4_CUSTOM_MODE_OF_FLIGHT_MODE["RETURN_TO_LAUNCH"]) == "RTL"


def test_degrees_for_mavsdk_come_from_units():
    assert units.rad_to_deg(math.pi / 2) == pytest.approx(90.0)
    assert units.deg_to_rad(units.rad_to_deg(0.3)) == pytest.approx(0.3)


@needs_mavsdk
def test_every_mapped_flight_mode_is_one_of_mavsdks():
    from mavsdk.plugins.telemetry import FlightMode

    names = {m.name for m in FlightMode}
    assert set(PX4_CUSTOM_MODE_OF_FLIGHT_MODE) <= names
    # Only UNKNOWN is not mapped (it reports no PX4 mode).
    assert names - set(PX4_CUSTOM_MODE_OF_FLIGHT_MODE) == {"UNKNOWN"}


@needs_mavsdk
def test_a_link_opens_on_loopback_and_stays_silent_until_an_autopilot_is_found():
    from sim.loopback import free_port

    link = MavsdkLink(f"udpin:127.0.0.1:{free_port()}", profile=Px4VelocityYawProfile())
    try:
        assert link.read() == [] and link.system is None and len(link.fds()) == 1
        # Nothing can be addressed yet: a setpoint is dropped, not raised.
        link.send(Px4VelocityYawProfile().hold_velocity(0, (0.0, 0.0, 0.0), 1, 1))
        assert link.mavsdk_setpoints == 0
    finally:
        link.close()
