"""End to end, the other encodings and target sources (see harness.py): ArduPlane's turn-rate bank,
ArduCopter's heading mode, PX4 fixed wing's attitude offboard, PX4 with an ADS-B or FOLLOW_TARGET source.

Each is flown in lockstep and checked for the messages the firmware accepts and for enclosing the target
on the ground truth. Logs go to $ENCLOSE_E2E_OUT (if set) or to pytest's temporary directory.
"""

from __future__ import annotations

import math

import pytest
from harness import (
    BOUNDS,
    COMPANION_CONFIGS,
    LOCKSTEP_SPEEDUP,
    SCENARIOS,
    answer_stamp,
    config_variant,
    run_engagement,
    scenario_with_faults,
)


def _fly_control_mode(out, profile: str, control_mode: str, duration_s: float):
    """The profile's maneuvering scenario, ``duration_s`` long, with its companion config in another
    ``control_mode``."""
    config = config_variant(COMPANION_CONFIGS / f"fake-{profile}.toml", out,
                            {"control_mode": f'control_mode = "{control_mode}"'})
    scenario = scenario_with_faults(SCENARIOS / f"{profile}-maneuvering.toml", out, "", duration_s=duration_s)
    return run_engagement(profile, out, scenario=scenario, companion_config=config,
                          speedup=LOCKSTEP_SPEEDUP[profile])


def test_arduplane_turn_rate_mode_banks_the_right_way_and_encloses(e2e_out):
    """SET_ATTITUDE_TARGET (coordinated-turn bank, quaternion yaw 0): left = left bank; it encloses."""
    result = _fly_control_mode(e2e_out("e2e-arduplane-turn-rate"), "arduplane", "turn_rate", 70.0)
    sent = [s.message for s in result.capture.to_vehicle if s.message.get_type() == "SET_ATTITUDE_TARGET"]
    assert len(sent) > 500 and {m.type_mask for m in sent} == {7}
    for m in sent:
        w, x, y, z = m.q
        yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        assert abs(yaw) < 1e-6 and 0.0 <= m.thrust <= 1.0
    rows = {int(round(r["t_s"] * 1000)): r for r in result.csv_rows}
    for m in sent:
        r = rows.get(m.time_boot_ms)
        if r is not None and abs(r["a_P_m_s2"]) > 0.3:
            roll = math.atan2(2 * (m.q[0] * m.q[1] + m.q[2] * m.q[3]), 1 - 2 * (m.q[1] ** 2 + m.q[2] ** 2))
            assert roll * r["a_P_m_s2"] < 0  # left turn (a_P > 0) = negative NED roll
    print(f"\narduplane turn_rate: report {result.report}")
    # A functional test of the encoding; the precision bounds are on the heading-mode run of
    # test_e2e_engagement.py. Loose, because where the fake runs free a 150 ms host stall on a loaded
    # machine holds one bank command for seconds of simulated time.
    assert result.report["rho_rms_m"] < 1.5


@pytest.mark.parametrize("source", ["adsb", "follow_target"])
def test_px4_with_an_adsb_or_follow_target_source_encloses(source, e2e_out):
    from sim.scenario import load_scenario

    out = e2e_out(f"e2e-px4-{source}")
    icao = load_scenario(SCENARIOS / "px4-maneuvering.toml").target.icao
    config = config_variant(COMPANION_CONFIGS / "fake-px4.toml", out, {
        "kind": f'kind = "{source}"\nicao_address = {icao}', })
    scenario = scenario_with_faults(SCENARIOS / "px4-maneuvering.toml", out, "", duration_s=60.0)
    result = run_engagement("px4", out, scenario=scenario, companion_config=config,
                            fake_args_extra=("--target-as", source), speedup=LOCKSTEP_SPEEDUP["px4"])
    kinds = {s.message.get_type() for s in result.capture.from_vehicle}
    assert ("ADSB_VEHICLE" if source == "adsb" else "FOLLOW_TARGET") in kinds
    report = result.report
    print(f"\npx4 with {source}: settle {report['settle_time_s']}, RMS {report['rho_rms_m']:.3f} m")
    assert result.report["settle_time_s"] is not None and result.report["rho_rms_m"] < 0.6


def test_arducopter_heading_mode_is_accepted_and_encloses(e2e_out):
    """Heading mode (type_mask 2055: velocity + acceleration + yaw): ArduCopter echoes it and flies it."""
    result = _fly_control_mode(e2e_out("e2e-arducopter-heading"), "arducopter", "heading", 60.0)
    sps = [s.message for s in result.capture.to_vehicle
           if s.message.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
    assert len(sps) > 500 and {m.type_mask for m in sps} == {2055}
    for m in sps:  # the nose points along the commanded velocity (NED yaw of the course)
        assert abs(math.remainder(math.atan2(m.vy, m.vx) - m.yaw, 2 * math.pi)) < 1e-5
    echoes = [s for s in result.capture.from_vehicle if s.message.get_type() == "POSITION_TARGET_LOCAL_NED"]
    assert len(echoes) >= 0.9 * len(sps)
    print(f"\narducopter heading mode: {result.report}")
    assert result.report["settle_time_s"] is not None
    assert result.report["rho_rms_m"] < BOUNDS["arducopter"]["rho_rms_m"]


def test_px4_fixed_wing_attitude_encoding_encloses(e2e_out):
    """PX4 fixed wing (the fake's px4 profile on the plane scenario): SET_ATTITUDE_TARGET bank + thrust,
    streamed before OFFBOARD is requested."""
    from harness import px4_fixed_wing_inputs

    out = e2e_out("e2e-px4-fixed-wing")
    config, scenario = px4_fixed_wing_inputs(out)
    result = run_engagement("px4", out, scenario=scenario, companion_config=config,
                            speedup=LOCKSTEP_SPEEDUP["px4"])
    sent = result.capture.to_vehicle
    att = [s for s in sent if s.message.get_type() == "SET_ATTITUDE_TARGET"]
    assert len(att) > 500 and {s.message.type_mask for s in att} == {7}
    request = next(answer_stamp(s) for s in sent if s.message.get_type() == "COMMAND_LONG"
                   and s.message.command == 176 and s.message.param2 == 6)
    assert request - answer_stamp(att[0]) >= 1.0  # stream first
    print(f"\npx4 fixed wing: {result.report}")
    assert result.report["settle_time_s"] is not None and result.report["rho_rms_m"] < 0.6
