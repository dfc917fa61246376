"""The firmwares the fake autopilot reproduces, one module each, and how a profile name picks one."""

from __future__ import annotations

import dataclasses

from companion.config import ConfigError
from sim.fake.firmware import arducopter, arduplane, px4
from sim.fake.firmware.base import Firmware, FirmwareProfile
from sim.fake.wire import mavlink
from sim.scenario import Scenario

__all__ = ["PROFILES", "FIRMWARE", "profile_for"]

PROFILES: dict[str, FirmwareProfile] = {
    "arducopter": arducopter.PROFILE,
    "arduplane": arduplane.PROFILE,
    "px4": px4.PROFILE,
}

FIRMWARE: dict[str, type[Firmware]] = {
    "arducopter": arducopter.ArduCopterFirmware,
    "arduplane": arduplane.ArduPlaneFirmware,
    "px4": px4.PX4Firmware,
}


def profile_for(name: str, scenario: Scenario) -> FirmwareProfile:
    """The identity ``name`` has flying ``scenario``'s vehicle; a :class:`ConfigError` if it cannot."""
    if name not in PROFILES:
        raise ConfigError(f"unknown profile {name!r}; choose one of {', '.join(PROFILES)}")
    profile = PROFILES[name]
    if name == "px4" and scenario.vehicle.frame == "plane":
        # PX4 fixed wing: same firmware logic, HEARTBEAT type MAV_TYPE_FIXED_WING (1), attitude offboard
        profile = dataclasses.replace(profile, mav_type=mavlink.MAV_TYPE_FIXED_WING, frame="plane")
    if scenario.vehicle.frame != profile.frame:
        raise ConfigError(
            f"scenario {scenario.name!r} describes a {scenario.vehicle.frame}, but profile {name} "
            f"simulates a {profile.frame}"
        )
    return profile
