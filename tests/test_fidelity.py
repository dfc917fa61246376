"""The calibrated fake vehicle models against real SITL recordings (trimmed copies in tests/data/sitl/).

Each recording's setpoints are flown open loop through the fake's vehicle model (sim/fidelity.py) and
its lateral acceleration compared with the one recorded. Over the steady engagement (from 25 s after
the first setpoint to the end of the copy) the calibrated model must hold:

* RMS error at most 10 % of the recorded response's RMS,
* least-squares gain from the model's to the recorded response within 5 % of 1,
* best-aligning lag within 0.05 s,
* mean ground speed within 5 % of the recorded one;

and the ArduCopter model also its entry (3-25 s: the saturated reversals of the command) within 15 %.
The models as they were before calibration fail each of these sets (ArduPlane: 33 % RMS and gain
0.76; ArduCopter: 0.10 s of lag and 21 % over the entry; PX4: 26 % RMS, gain 0.80, 19 % too fast), so
the test says something about the models.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from sim.fidelity import UNCALIBRATED, load_recording, replay_open_loop
from sim.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data" / "sitl"
PROFILES = ("arduplane", "arducopter", "px4")


def _calibrated(profile: str):
    return load_scenario(ROOT / "configs" / "scenarios" / f"sitl-{profile}-recorded.toml").vehicle_params


@pytest.fixture(scope="module", params=PROFILES)
def recording(request):
    return request.param, load_recording(DATA / request.param / "companion.tlog")


def _violations(profile, recording, params) -> list[str]:
    t0, t1 = recording.span_s
    r = replay_open_loop(recording, params, start_s=t0 + 25.0, end_s=t1 - 1.0)
    bad = []
    if r.rms_error_m_s2 > 0.10 * r.recorded_rms_m_s2:
        bad.append(f"RMS error {r.rms_error_m_s2:.3f} > 10 % of {r.recorded_rms_m_s2:.3f} m/s^2")
    if abs(r.gain - 1.0) > 0.05:
        bad.append(f"gain {r.gain:.3f}")
    if abs(r.best_lag_s) > 0.05:
        bad.append(f"best lag {r.best_lag_s:+.2f} s")
    if abs(r.model_speed_m_s / r.recorded_speed_m_s - 1.0) > 0.05:
        bad.append(f"speed {r.model_speed_m_s:.2f} vs {r.recorded_speed_m_s:.2f} m/s")
    if profile == "arducopter":
        e = replay_open_loop(recording, params, start_s=t0 + 3.0, end_s=t0 + 25.0)
        if e.rms_error_m_s2 > 0.15 * e.recorded_rms_m_s2:
            bad.append(f"entry RMS error {e.rms_error_m_s2:.3f} > 15 % of {e.recorded_rms_m_s2:.3f} m/s^2")
    return bad


def test_calibrated_model_reproduces_the_recording(recording):
    profile, rec = recording
    assert _violations(profile, rec, _calibrated(profile)) == []


def test_uncalibrated_model_fails_the_same_tolerance(recording):
    profile, rec = recording
    assert _violations(profile, rec, UNCALIBRATED[profile]) != []


def test_replay_is_deterministic():
    rec = load_recording(DATA / "px4" / "companion.tlog")
    t0, _ = rec.span_s
    a = replay_open_loop(rec, _calibrated("px4"), start_s=t0 + 5.0, end_s=t0 + 15.0)
    b = replay_open_loop(rec, _calibrated("px4"), start_s=t0 + 5.0, end_s=t0 + 15.0)
    assert (a.model_m_s2 == b.model_m_s2).all()


def test_window_outside_the_recording_is_refused():
    rec = load_recording(DATA / "px4" / "companion.tlog")
    _, t1 = rec.span_s
    with pytest.raises(ValueError, match="outside the recording"):
        replay_open_loop(rec, _calibrated("px4"), start_s=t1 + 10.0, end_s=t1 + 20.0)
