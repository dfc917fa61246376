"""End to end over loopback: fake autopilot, `enclose target` and `enclose run` as separate processes.

Each profile flies its maneuvering-target scenario in lockstep (caps: harness.LOCKSTEP_SPEEDUP). Asserted:

* convergence on the ground truth (the fake's report.json, computed from the true states): settle time
  (|rho| < 1 m from then on) and RMS |rho| over t >= 20 s within the bounds below;
* a setpoint stream a real firmware accepts (frames, masks, COMMAND_INT params; the fake's echoes/ACKs);
* the sign test: whenever the companion commands a left (a_P > 0) or right turn, the vehicle's course
  turns that way;
* PX4's OFFBOARD entry order (stream first, then the mode request);
* mode handling on a pilot mode change, and the stale-target behaviour (both ArduCopter).

Figures and logs go to $ENCLOSE_E2E_OUT (if set) or to pytest's temporary directory.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from harness import (
    LOCKSTEP_SPEEDUP,
    SCENARIOS,
    heartbeat_modes,
    run_engagement,
    scenario_with_faults,
    statustexts,
)

# Stated bounds (ground truth, lockstep, 20 Hz control). Measured values are in docs/companion.md.
# The RMS window starts at t = 20 s of the clock, which starts before ArduCopter's start-up trap (GUIDED
# is lost at 4 s and taken back at 5 s) and the copter's climb from hover to 8 m/s; in some runs the
# end of the approach transient (the steady turn is carried by the twisting integral w, which builds at
# alpha2 = 0.3 m/s^2 per s) still falls in the window: typical 0.15-0.3 m, worst seen 0.65 m.
BOUNDS = {
    "arducopter": {"settle_time_s": 40.0, "rho_rms_m": 1.0},
    "arduplane": {"settle_time_s": 45.0, "rho_rms_m": 0.6},
    "px4": {"settle_time_s": 40.0, "rho_rms_m": 0.6},
}
GUIDED = {"arducopter": lambda m: m == 4, "arduplane": lambda m: m == 15,
          "px4": lambda m: (m >> 16) & 0xFF == 6}
CONTROL_PERIOD_S = 0.05
SPEED = {"arducopter": 8.0, "arduplane": 22.0, "px4": 8.0}


@pytest.fixture(scope="module", params=sorted(BOUNDS))
def engagement(request, e2e_out):
    profile = request.param
    out = e2e_out(f"e2e-{profile}")
    result = run_engagement(profile, out, speedup=LOCKSTEP_SPEEDUP[profile])
    if result.csv_rows:
        from companion.observers import by_symbol
        from companion.plots import plot_engagement

        series = by_symbol({k: np.array([r[k] for r in result.csv_rows]) for k in result.csv_rows[0]})
        plot_engagement(series, out, profile, title=f"{profile} (fake autopilot, companion view)")
    return profile, result


def test_convergence_on_the_ground_truth(engagement):
    profile, result = engagement
    report, bounds = result.report, BOUNDS[profile]
    print(f"\n{profile}: settle {report['settle_time_s']} s, RMS |rho| {report['rho_rms_m']:.3f} m, "
          f"max |rho| {report['rho_max_m']:.3f} m (after 20 s), "
          f"saturated {report['saturated_fraction']:.3f}, "
          f"figures in {result.out_dir}")
    assert report["settle_time_s"] is not None, f"{profile} never settled: {report}"
    assert report["settle_time_s"] <= bounds["settle_time_s"], report
    assert report["rho_rms_m"] <= bounds["rho_rms_m"], report
    assert result.companion_rc == 0, result.companion_log[-2000:]


def _acks(result, command):
    return [s.message.result for s in result.capture.from_vehicle
            if s.message.get_type() == "COMMAND_ACK" and s.message.command == command]


def test_the_setpoint_stream_is_one_the_firmware_accepts(engagement):
    profile, result = engagement
    sent = [s.message for s in result.capture.to_vehicle]
    kinds = {m.get_type() for m in sent}
    assert "HEARTBEAT" in kinds
    hb = next(m for m in sent if m.get_type() == "HEARTBEAT")
    assert (hb.get_srcSystem(), hb.get_srcComponent(), hb.type, hb.autopilot) == (1, 191, 18, 8)
    for m in sent:
        if hasattr(m, "target_system") and m.get_type() != "HEARTBEAT":
            assert (m.target_system, m.target_component) == (1, 1), m
    assert all(r == 0 for r in _acks(result, 511)), "SET_MESSAGE_INTERVAL refused"
    if profile in ("arducopter", "px4"):
        sps = [m for m in sent if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
        assert len(sps) > 500
        # PX4: the velocity-hold stream before OFFBOARD is 1479, guidance adds the feed-forward (1031).
        allowed = {1031, 2055} if profile == "arducopter" else {1031, 1479}
        assert {m.coordinate_frame for m in sps} == {1}
        assert {m.type_mask for m in sps} <= allowed
        if profile == "px4":
            assert sum(m.type_mask == 1031 for m in sps) > 500
        for m in sps:
            values = (m.vx, m.vy, m.vz, m.afx, m.afy, m.afz, m.yaw_rate)
            assert all(math.isfinite(v) for v in values)
            assert math.hypot(m.vx, m.vy) < 15.0 and math.hypot(m.afx, m.afy) <= 5.0 + 1e-6
        if profile == "arducopter":
            echoes = [s.message for s in result.capture.from_vehicle
                      if s.message.get_type() == "POSITION_TARGET_LOCAL_NED"]
            # ArduCopter echoes each accepted velocity(+accel) setpoint with mask 3079.
            assert len(echoes) >= 0.9 * len([m for m in sps if m.type_mask != 1479])
            assert {e.type_mask for e in echoes} == {3079}
    else:
        cmds = [m for m in sent if m.get_type() == "COMMAND_INT" and m.command == 43002]
        assert len(cmds) > 500
        for m in cmds:
            assert m.frame == 0 and m.param1 == 0.0 and 0.0 <= m.param2 < 360.0 and m.param3 > 0.0
        acks = _acks(result, 43002)
        assert acks and all(r == 0 for r in acks), f"GUIDED_CHANGE_HEADING results {set(acks)}"
        assert _acks(result, 178) and all(r == 0 for r in _acks(result, 178))  # DO_CHANGE_SPEED


def _course_ned(result):
    pts = [(s.vehicle_t_s, math.atan2(s.message.vy, s.message.vx)) for s in result.capture.from_vehicle
           if s.message.get_type() == "GLOBAL_POSITION_INT" and s.message.get_srcSystem() == 1
           and s.vehicle_t_s is not None and math.hypot(s.message.vx, s.message.vy) > 200]
    t = np.array([p[0] for p in pts])
    return t, np.unwrap(np.array([p[1] for p in pts]))


def test_a_commanded_left_turn_is_flown_as_a_left_turn(engagement):
    """Sign test: a_P > 0 (left, CCW) must make the NED course decrease, a_P < 0 increase."""
    profile, result = engagement
    t, course = _course_ned(result)
    # Samples at cruise speed only: a hovering copter accelerating onto its velocity setpoint turns with
    # the setpoint's direction, not with a_P.
    rows = [r for r in result.csv_rows
            if abs(r["a_P_m_s2"]) > 0.5 and r["pursuer_speed_m_s"] > 0.75 * SPEED[profile]]
    lag = 0.3 if profile == "arduplane" else 0.1
    agree = {1: [0, 0], -1: [0, 0]}
    for r in rows:
        t0, t1 = r["t_s"] + lag, r["t_s"] + lag + 0.5
        if t1 > t[-1]:
            continue
        rate = (np.interp(t1, t, course) - np.interp(t0, t, course)) / (t1 - t0)
        sign = 1 if r["a_P_m_s2"] > 0 else -1
        agree[sign][0] += 1
        agree[sign][1] += int(rate * sign < 0)
    left, right = agree[1], agree[-1]
    assert left[0] >= 20, f"{profile}: too few left-turn commands to test ({left[0]})"
    assert left[1] / left[0] > 0.85, f"{profile}: left turns flown left in {left[1]}/{left[0]}"
    if right[0] >= 20:
        assert right[1] / right[0] > 0.85, f"{profile}: right turns flown right in {right[1]}/{right[0]}"


def _stamp(seen) -> float | None:
    """Vehicle time a companion message answers: its own time_boot_ms if it has one (setpoints carry the
    time of the position update they were computed from), else the last vehicle time seen by the proxy."""
    t = getattr(seen.message, "time_boot_ms", None)
    return t * 1e-3 if isinstance(t, int) and t > 0 else seen.vehicle_t_s


def _mode_at(modes, t):
    """(custom_mode of the last HEARTBEAT at or before t, time that mode began)."""
    current, since = None, None
    for tm, m in modes:
        if tm > t:
            break
        if m != current:
            current, since = m, tm
    return current, since


def test_no_guidance_setpoint_outside_the_guided_mode(engagement):
    """A guidance setpoint at vehicle time t needs the guided mode in the last HEARTBEAT before t, or a mode
    change less than one control period before t (the time it takes to see it)."""
    profile, result = engagement
    modes = heartbeat_modes(result.capture)
    is_guided = GUIDED[profile]
    guidance = {"arducopter": "SET_POSITION_TARGET_LOCAL_NED", "px4": "SET_POSITION_TARGET_LOCAL_NED",
                "arduplane": "COMMAND_INT"}[profile]
    first_guided = next(t for t, m in modes if is_guided(m))
    request = next(_stamp(s) for s in result.capture.to_vehicle
                   if s.message.get_type() == "COMMAND_LONG" and s.message.command == 176)
    checked = 0
    for s in result.capture.to_vehicle:
        t = _stamp(s)
        if s.message.get_type() != guidance or t is None:
            continue
        if profile == "px4" and t <= first_guided:
            assert t >= request - 2.0, f"setpoint stream at {t:.2f} s long before the OFFBOARD request"
            continue  # the stream PX4 needs before it accepts OFFBOARD
        mode, since = _mode_at(modes, t)
        assert mode is not None and (is_guided(mode) or t - since <= CONTROL_PERIOD_S + 0.011), \
            f"{profile}: {guidance} at {t:.2f} s while the mode was {mode} since {since:.2f} s"
        checked += 1
    assert checked > 100


def test_px4_offboard_entry_streams_before_the_mode_request(engagement):
    profile, result = engagement
    if profile != "px4":
        pytest.skip("PX4 only")
    sent = result.capture.to_vehicle
    requests = [s.vehicle_t_s for s in sent if s.message.get_type() == "COMMAND_LONG"
                and s.message.command == 176 and s.message.param2 == 6]
    assert requests
    stream = [_stamp(s) for s in sent if s.message.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
              and _stamp(s) < requests[0]]
    assert stream, "OFFBOARD requested without a setpoint stream"
    span = requests[0] - stream[0]
    assert span >= 1.0, f"stream only {span:.2f} s before the request"
    assert (len(stream) - 1) / span > 2.0, "stream slower than 2 Hz"
    modes = heartbeat_modes(result.capture)
    assert any(GUIDED["px4"](m) for _, m in modes)


def test_arducopter_with_the_target_from_a_separate_enclose_target_process(e2e_out):
    """`enclose target` on the fake's second link, forwarded to the companion's link by the autopilot.

    The ground truth is the fake's own copy of the scenario's target, which the emitter reproduces only as
    well as it follows the autopilot's clock; the bound on the truth is therefore looser than with the
    fake's internal target, and the companion's own view (what it was given) is checked as tightly.
    """
    out = e2e_out("e2e-arducopter-external-target")
    result = run_engagement("arducopter", out, external_target=True)
    from_target = [s for s in result.capture.from_vehicle
                   if s.message.get_type() == "GLOBAL_POSITION_INT" and s.message.get_srcSystem() == 2]
    assert len(from_target) > 500, "the target's messages were not forwarded to the companion's link"
    seen = [abs(r["rho_m"]) for r in result.csv_rows if r["t_s"] >= 40.0]
    rms_seen = math.sqrt(sum(x * x for x in seen) / len(seen))
    report = result.report
    print(f"\narducopter, external target: truth settle {report['settle_time_s']} s, "
          f"RMS {report['rho_rms_m']:.3f} m; companion's view RMS after 40 s {rms_seen:.3f} m")
    assert rms_seen < 0.5 and max(seen) < 1.5
    assert report["rho_rms_m"] < 2.0


# ----------------------------------------------------------------------------------------------------
# Faults (ArduCopter): a pilot mode change, and a target dropout
# ----------------------------------------------------------------------------------------------------

def test_passive_within_one_control_period_after_a_pilot_mode_change(e2e_out):
    out = e2e_out("e2e-pilot-mode")
    scenario = scenario_with_faults(SCENARIOS / "arducopter-maneuvering.toml", out,
                                    'pilot_mode_s = [[30.0, "LOITER"], [40.0, "GUIDED"]]', duration_s=55.0)
    result = run_engagement("arducopter", out, scenario=scenario, speedup=LOCKSTEP_SPEEDUP["arducopter"])
    sps = [_stamp(s) for s in result.capture.to_vehicle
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
    sps = [_stamp(s) for s in result.capture.to_vehicle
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


# ----------------------------------------------------------------------------------------------------
# The other encodings and target sources
# ----------------------------------------------------------------------------------------------------

def test_arduplane_turn_rate_mode_banks_the_right_way_and_encloses(e2e_out):
    """SET_ATTITUDE_TARGET (coordinated-turn bank, quaternion yaw 0): left = left bank; it encloses."""
    from harness import COMPANION_CONFIGS, config_variant

    out = e2e_out("e2e-arduplane-turn-rate")
    config = config_variant(COMPANION_CONFIGS / "fake-arduplane.toml", out,
                            {"control_mode": 'control_mode = "turn_rate"'})
    scenario = scenario_with_faults(SCENARIOS / "arduplane-maneuvering.toml", out, "", duration_s=70.0)
    result = run_engagement("arduplane", out, scenario=scenario, companion_config=config,
                            speedup=LOCKSTEP_SPEEDUP["arduplane"])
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
    # A functional test of the encoding; the precision bounds are on the heading-mode run above. Loose,
    # because at 10x a 150 ms host stall on a loaded machine holds one bank command for 1.5 s.
    assert result.report["rho_rms_m"] < 1.5


@pytest.mark.parametrize("source", ["adsb", "follow_target"])
def test_px4_with_an_adsb_or_follow_target_source_encloses(source, e2e_out):
    from harness import COMPANION_CONFIGS, config_variant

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
    from harness import COMPANION_CONFIGS, config_variant

    out = e2e_out("e2e-arducopter-heading")
    config = config_variant(COMPANION_CONFIGS / "fake-arducopter.toml", out,
                            {"control_mode": 'control_mode = "heading"'})
    scenario = scenario_with_faults(SCENARIOS / "arducopter-maneuvering.toml", out, "", duration_s=60.0)
    result = run_engagement("arducopter", out, scenario=scenario, companion_config=config,
                            speedup=LOCKSTEP_SPEEDUP["arducopter"])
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
    request = next(_stamp(s) for s in sent if s.message.get_type() == "COMMAND_LONG"
                   and s.message.command == 176 and s.message.param2 == 6)
    assert request - _stamp(att[0]) >= 1.0  # stream first
    print(f"\npx4 fixed wing: {result.report}")
    assert result.report["settle_time_s"] is not None and result.report["rho_rms_m"] < 0.6
