"""The fake autopilot's published target: late, noisy (seeded) and with an injected outlier, as configured."""

from __future__ import annotations

import numpy as np
import pytest
from test_fake_autopilot import SCENARIOS, InProcess

from companion.mavlink import units
from companion.mavlink.geodesy import LocalFrame
from sim.scenario import TargetTrajectory, load_scenario


def test_the_published_target_is_late_noisy_and_has_the_outlier_asked_for(tmp_path):
    base = SCENARIOS["arducopter"].read_text().replace("rate_hz = 10.0", "rate_hz = 2.0", 1)
    path = tmp_path / "late-noisy.toml"
    path.write_text(base + "\n[faults]\ntarget_delay_s = 0.3\ntarget_noise_m = 1.0\ntarget_noise_seed = 7\n"
                    "target_outliers_s = [3.0]\ntarget_outlier_m = 10000.0\n")
    scenario = load_scenario(path)
    fake = InProcess("arducopter", scenario=scenario, duration=12.0)
    c = fake.client()
    msgs = []
    while not fake.fake.core.finished:  # the whole run
        m = c.recv("GLOBAL_POSITION_INT", 0.5, src=2)
        if m is not None:
            msgs.append(m)
    assert len(msgs) >= 15
    frame, truth = LocalFrame(scenario.origin), TargetTrajectory(scenario.target, scenario.run.step_s)
    draws = np.random.default_rng(7).standard_normal((len(msgs) + 40, 2))  # one pair per publication
    outliers = 0
    for m in msgs:
        if m.time_boot_ms == 0:
            continue  # the publication at t = 0 carries the state at 0: there is no earlier one
        # Published every 0.5 s from t = 0, each carrying the state of 0.3 s earlier, stamped with its time.
        k = (m.time_boot_ms + 300) // 500
        assert m.time_boot_ms == 500 * k - 300
        e, n, _ = frame.to_local(units.deg_e7_to_deg(m.lat), units.deg_e7_to_deg(m.lon), units.mm_to_m(m.alt))
        s = truth.at(m.time_boot_ms / 1000.0)
        de, dn = e - s.east_m, n - s.north_m
        if k == 6:  # the publication at 3.0 s
            de -= 10_000.0
            outliers += 1
        assert (de, dn) == pytest.approx(tuple(draws[k]), abs=0.02)  # the seeded noise, to 1e-7 deg
    assert outliers == 1
