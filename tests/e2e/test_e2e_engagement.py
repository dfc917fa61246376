"""End to end over loopback: fake autopilot, `enclose target` and `enclose run` as separate processes.

Each profile flies its maneuvering-target scenario in lockstep (caps: harness.LOCKSTEP_SPEEDUP). Asserted:

* convergence on the ground truth (the fake's report.json, computed from the true states): settle time
  (|rho| < 1 m from then on) and RMS |rho| over t >= 20 s within the bounds below;
* a setpoint stream a real firmware accepts (frames, masks, COMMAND_INT params; the fake's echoes/ACKs);
* the sign test: whenever the companion commands a left (a_P > 0) or right turn, the vehicle's course
  turns that way;
* PX4's OFFBOARD entry order (stream first, then the mode request);
* ArduCopter with its target from a separate `enclose target` process.

Mode changes and stale data are in test_e2e_faults.py, the other encodings and target sources in
test_e2e_encodings.py (modules apart so that the two test workers share them).

Logs go to $ENCLOSE_E2E_OUT (if set; then with the figures of each profile's engagement) or to pytest's
temporary directory.
"""

from __future__ import annotations

import math
import os

import numpy as np
import pytest
from harness import (
    BOUNDS,
    CONTROL_PERIOD_S,
    LOCKSTEP_SPEEDUP,
    answer_stamp,
    heartbeat_modes,
    run_engagement,
)

GUIDED = {"arducopter": lambda m: m == 4, "arduplane": lambda m: m == 15,
          "px4": lambda m: (m >> 16) & 0xFF == 6}
SPEED = {"arducopter": 8.0, "arduplane": 22.0, "px4": 8.0}


@pytest.fixture(scope="module", params=sorted(BOUNDS))
def engagement(request, e2e_out):
    profile = request.param
    out = e2e_out(f"e2e-{profile}")
    result = run_engagement(profile, out, speedup=LOCKSTEP_SPEEDUP[profile])
    # The figures are for a look afterwards, so only where they are kept; companion.plots has tests of its
    # own (test_replay, test_cli_sim), and drawing them costs about 2 s a profile.
    if result.csv_rows and os.environ.get("ENCLOSE_E2E_OUT"):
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
    request = next(answer_stamp(s) for s in result.capture.to_vehicle
                   if s.message.get_type() == "COMMAND_LONG" and s.message.command == 176)
    checked = 0
    for s in result.capture.to_vehicle:
        t = answer_stamp(s)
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
    stream = [answer_stamp(s) for s in sent if s.message.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
              and answer_stamp(s) < requests[0]]
    assert stream, "OFFBOARD requested without a setpoint stream"
    span = requests[0] - stream[0]
    assert span >= 1.0, f"stream only {span:.2f} s before the request"
    assert (len(stream) - 1) / span > 2.0, "stream slower than 2 Hz"
    modes = heartbeat_modes(result.capture)
    assert any(GUIDED["px4"](m) for _, m in modes)


@pytest.mark.paced  # the emitter runs its own clock, and the fake keeps the speedup as a cap
def test_arducopter_with_the_target_from_a_separate_enclose_target_process(e2e_out):
    """`enclose target` on the fake's second link, forwarded to the companion's link by the autopilot.

    The ground truth is the fake's own copy of the scenario's target, which the emitter reproduces only as
    well as it follows the autopilot's clock; the bound on the truth is therefore looser than with the
    fake's internal target, and the companion's own view (what it was given) is checked as tightly.
    The fake and the emitter both keep the copter's lockstep speedup as a cap (the emitter runs its own
    clock at it).
    """
    out = e2e_out("e2e-arducopter-external-target")
    result = run_engagement("arducopter", out, speedup=LOCKSTEP_SPEEDUP["arducopter"], external_target=True)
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
