"""``enclose identify`` on recordings of the fake autopilot: it recovers the vehicle models' lag and delay.

Each profile flies its recorded-engagement scenario (configs/scenarios/sitl-PROFILE-recorded.toml) with
the recording's companion config, the fake recording the run (``--out``: every frame it sent and
received, stamped at sending and receipt). ``enclose identify --json`` on that log is compared with
what the model is:

* ArduPlane: bank demand -> ``bank_delay_s`` -> ``bank_lag_s`` -> ``turn_coordination`` g tan(bank);
* ArduCopter: acceleration demand -> ``accel_delay_s`` -> ``accel_lag_s``, gain 1 (feed-forward);

identified delay within 20 % (plus one 10 ms integration step) and lag + delay within 20 % of the
model's; gain within 5 %. PX4 has no single lag parameter (a PID velocity loop against drag): its
reference is the model's own response to a known excitation, fitted without any log, and the
identified gain and lag must be within 20 % of it.

``enclose identify`` places each setpoint on the vehicle's clock by its record time, interpolated between
the record times of the positions around it, as in a real telemetry log. The fake therefore runs its
lockstep capped at the profile's speedup (``--lockstep-capped``): uncapped, the steps between two
positions go out in one burst and a setpoint's record time no longer tells when in the interval it came
(measured: the plane's bank delay identified as 0.136 s of its 0.2 s).
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from harness import LOCKSTEP_SPEEDUP

from companion.identify import fit_response
from sim.loopback import record_engagement
from sim.scenario import load_scenario
from sim.vehicles import CopterModel

ROOT = Path(__file__).resolve().parents[2]
DURATION_S = {"arduplane": 90.0, "arducopter": 70.0, "px4": 70.0}
pytestmark = pytest.mark.paced  # recorded with the lockstep capped


def _identify(profile: str, tmp_path: Path) -> tuple[dict, object]:
    scenario = ROOT / "configs" / "scenarios" / f"sitl-{profile}-recorded.toml"
    record_engagement(tmp_path / "record", DURATION_S[profile], LOCKSTEP_SPEEDUP[profile], profile=profile,
                      scenario=scenario, lockstep=True, lockstep_capped=True,
                      companion_config=ROOT / "tests" / "data" / "sitl" / profile / "config.toml",
                      truth_dir=tmp_path / "fake")
    log = tmp_path / "fake" / f"fake-{profile}.tlog"
    out = subprocess.run([sys.executable, "-m", "enclose", "identify", str(log), "--json"],
                         capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout), load_scenario(scenario).vehicle_params


def _excitation_fit(params, speed_m_s: float = 8.0) -> dict:
    """The copter model flying a velocity path (no feed-forward) that turns with a known a(t)."""
    dt = 0.01
    t = np.arange(0.0, 120.0, dt)
    a = 0.8 * np.sin(0.35 * t) + 0.5 * np.sin(0.9 * t + 1.0) - 0.6
    model = CopterModel(params, 0.0, 0.0, 20.0, 0.0, speed_m_s)
    model.vel_int_n = params.drag_per_s * speed_m_s
    course, response = 0.0, np.empty_like(t)
    for k, ak in enumerate(a):
        course -= ak / speed_m_s * dt  # a left turn (a > 0) lowers the NED course
        model.command_velocity(speed_m_s * math.cos(course), speed_m_s * math.sin(course))
        model.step(dt)
        response[k] = model.lateral_accel
    f = fit_response(t[::2], a[::2], response[::2])
    return {"gain": f.gain, "lag_s": f.lag_s, "delay_s": f.delay_s}


@pytest.mark.parametrize("profile", ["arduplane", "arducopter"])
def test_identify_recovers_the_lag_and_delay(profile, tmp_path):
    fit, p = _identify(profile, tmp_path)
    if profile == "arduplane":
        gain, lag, delay = p.turn_coordination, p.bank_lag_s, p.bank_delay_s
    else:
        gain, lag, delay = 1.0, p.accel_lag_s, p.accel_delay_s
    assert abs(fit["delay_s"] - delay) <= 0.2 * delay + 0.01, fit
    assert abs(fit["lag_s"] + fit["delay_s"] - (lag + delay)) <= 0.2 * (lag + delay), fit
    assert abs(fit["gain"] / gain - 1.0) <= 0.05, fit


def test_identify_recovers_the_px4_response(tmp_path):
    fit, p = _identify("px4", tmp_path)
    ref = _excitation_fit(p)
    assert abs(fit["gain"] / ref["gain"] - 1.0) <= 0.2, (fit, ref)
    assert abs(fit["lag_s"] / ref["lag_s"] - 1.0) <= 0.2, (fit, ref)
    assert fit["delay_s"] <= ref["delay_s"] + 0.05, (fit, ref)
