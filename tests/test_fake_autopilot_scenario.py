"""Scenario files: the shipped ones load, and mistakes are clear ConfigErrors."""

from __future__ import annotations

from pathlib import Path

import pytest

from companion.config import ConfigError
from sim.fake.core import AutopilotCore
from sim.fake.firmware import profile_for
from sim.scenario import load_scenario
from sim.vehicles import GRAVITY_M_S2

ROOT = Path(__file__).resolve().parents[1]
COPTER = ROOT / "configs/scenarios/arducopter-maneuvering.toml"


@pytest.mark.parametrize("name", ["arducopter", "arduplane", "px4"])
def test_shipped_scenarios_load_and_fit_their_vehicle(name):
    s = load_scenario(ROOT / f"configs/scenarios/{name}-maneuvering.toml")
    assert 90.0 <= s.run.duration_s <= 120.0
    r_d = s.reference.minimum_m
    if s.vehicle.frame == "plane":
        p = s.vehicle_params
        import math

        tightest = p.airspeed_m_s**2 / (GRAVITY_M_S2 * math.tan(math.radians(p.roll_limit_deg)))
        assert r_d > 3.0 * tightest  # margin for the target's motion
        assert s.target.speed_m_s < 0.4 * p.airspeed_m_s
    else:
        assert 8.0**2 / r_d < 0.7 * s.vehicle_params.accel_limit_m_s2
        assert s.target.speed_m_s <= 2.5


def _with(tmp_path, old: str, new: str) -> Path:
    """The copter scenario with ``old`` replaced by ``new``; ``old = ""`` appends ``new``."""
    path = tmp_path / "s.toml"
    text = COPTER.read_text()
    assert old in text
    path.write_text(text.replace(old, new) if old else text + "\n" + new + "\n")
    return path


@pytest.mark.parametrize("old, new, match", [
    ("velocity_lag_s = 1.5", "velocity_lag_s = 1.5\nbank_lag_s = 0.6", "bank_lag_s"),
    ("speed_m_s = 2.0", "speed_m_s = -2.0", "speed_m_s"),
    ("", "[faults]\ntarget_dropout_s = [5.0, 2.0]", "start < end"),
    ("", "[faults]\npilot_mode_s = [[1.0, 5]]", "expected \\[time_s"),
    ("", "[faults]\ntarget_drop_s = [1.0, 2.0]", "unknown key"),
    ("icao = 0xE2E001", "icao = 0x1E2E001", "ICAO"),
    ("constant_m = 35.0", "constant_m = -1.0", "constant_m"),
])
def test_scenario_mistakes_are_config_errors(tmp_path, old, new, match):
    with pytest.raises(ConfigError, match=match):
        load_scenario(_with(tmp_path, old, new))


def test_pilot_mode_must_exist_on_the_profile(tmp_path):
    path = _with(tmp_path, "", '[faults]\npilot_mode_s = [[1.0, "HOLD"]]')
    scenario = load_scenario(path)
    with pytest.raises(ConfigError, match="HOLD"):
        AutopilotCore(profile_for("arducopter", scenario), scenario, 1)
