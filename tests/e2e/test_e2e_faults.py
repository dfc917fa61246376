"""End to end, ArduCopter under faults: a pilot's mode change and a target dropout (see harness.py).

Asserted: the companion is passive within one control period of the pilot taking the mode, does not fight
the pilot, and resumes when GUIDED comes back; on a stale target its setpoints stop within the stale limit,
the report goes out, and guidance resumes and re-converges. Logs go to $ENCLOSE_E2E_OUT (if set)
or to pytest's temporary directory.
"""

from __future__ import annotations

import pytest
from harness import (
    CONTROL_PERIOD_S,
    LOCKSTEP_SPEEDUP,
    SCENARIOS,
    answer_stamp,
    heartbeat_modes,
    run_engagement,
    scenario_with_faults,
    statustexts,
)


def test_passive_within_one_control_period_after_a_pilot_mode_change(e2e_out):
    out = e2e_out("e2e-pilot-mode")
    scenario = scenario_with_faults(SCENARIOS / "arducopter-maneuvering.toml", out,
                                    'pilot_mode_s = [[30.0, "LOITER"], [40.0, "GUIDED"]]', duration_s=55.0)
    result = run_engagement("arducopter", out, scenario=scenario, speedup=LOCKSTEP_SPEEDUP["arducopter"])
    sps = [answer_stamp(s) for s in result.capture.to_vehicle
           if s.message.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
    modes = heartbeat_modes(result.capture)
    left = next(t for t, m in modes if t >= 29.9 and m == 5)
    back = next(t for t, m in modes if t >= left and m == 4)
    late = [t for t in sps if 30.0 + CONTROL_PERIOD_S + 0.011 < t < back]
    assert not late, f"setpoints after the pilot took over at 30 s (LOITER seen {left:.2f} s): {late[:5]}"
    assert any(t > back for t in sps), "no guidance after the pilot selected GUIDED again"
    texts = [text for _, text in statustexts(result.capture)]
    assert any("pilot selected LOITER" in text for text in texts), texts
    # the companion did not fight the pilot: no GUIDED request while in LOITER
    requests = [s.vehicle_t_s for s in result.capture.to_vehicle
                if s.message.get_type() == "COMMAND_LONG" and s.message.command == 176]
    assert not [t for t in requests if left <= t < back]


@pytest.mark.paced  # free-running at 10x
def test_stale_target_stops_setpoints_reports_and_recovers(e2e_out):
    out = e2e_out("e2e-stale-target")
    scenario = scenario_with_faults(SCENARIOS / "arducopter-maneuvering.toml", out,
                                    "target_dropout_s = [40.0, 45.0]", duration_s=80.0)
    # 10x, not the lockstep cap: the fake runs free while the target is stale, and the report's bound
    # below has one vehicle period (0.05 s) for the proxy's stamp of the STATUSTEXT.
    result = run_engagement("arducopter", out, scenario=scenario, speedup=10.0)
    target_fixes = [s.vehicle_t_s for s in result.capture.from_vehicle
                    if s.message.get_type() == "GLOBAL_POSITION_INT" and s.message.get_srcSystem() == 2
                    and s.vehicle_t_s is not None]
    gaps = [(b - a, a, b) for a, b in zip(target_fixes, target_fixes[1:], strict=False)]
    gap, last_before, first_after = max(gaps)
    assert 4.0 < gap < 6.0 and 38.0 < last_before < 41.0, \
        f"dropout not as configured: {gap:.2f} s from {last_before}"
    sps = [answer_stamp(s) for s in result.capture.to_vehicle
           if s.message.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
    limit = 1.0
    in_gap = [t for t in sps if last_before + limit + CONTROL_PERIOD_S + 0.011 < t < first_after]
    assert not in_gap, f"setpoints while the target was stale (last fix {last_before:.2f} s): {in_gap[:5]}"
    assert any(last_before < t <= last_before + limit + CONTROL_PERIOD_S + 0.011 for t in sps)
    assert any(t > first_after for t in sps), "guidance did not resume"
    texts = statustexts(result.capture)
    stale = [t for t, text in texts if "target stale" in text]
    # Reported at the first update older than the limit; the capture stamps it with the vehicle time it
    # last saw, one vehicle period (0.05 s) of resolution. 1e-9: the bound is met with equality in floats.
    report_bound = last_before + limit + CONTROL_PERIOD_S + 0.05 + 1e-9
    assert stale and last_before + limit - 0.1 <= stale[0] <= report_bound
    assert any("resumes" in text for _, text in texts)
    late = [abs(r["rho_m"]) for r in result.csv_rows if r["t_s"] >= 65.0]
    assert late and max(late) < 1.0, f"not re-converged: max |rho| after 65 s = {max(late):.2f} m"
