"""End to end over loopback with the mavsdk backend: `enclose run --backend mavsdk` beside the fake PX4.

MAVSDK owns the vehicle link (through the harness's recording proxy, so every frame PX4 receives is seen);
the companion reads the fake's internal target from a second link of the fake. Lockstep as in the other
end-to-end tests: MAVSDK stamps its setpoints with its own clock, which is later than the vehicle's, so
any setpoint answers the position waited for (MAVSDK's re-sends too: they come only while the companion
is silent, at 20 Hz of wall time). The positions, the flight mode and the vehicle time reach the
companion through MAVSDK's own threads, a host-time delay after the frames that carry them, so an answer
does not follow the fake's last position as it does with the pymavlink edge: every run here keeps the
PX4 speedup as a cap in lockstep too (``capped=True``, ``--lockstep-capped``), which bounds that delay in
vehicle time. (Uncapped, one fixed-wing run in four on a loaded host never settled, and a pilot's
POSCTL was answered with four more setpoints.)
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from harness import (
    BOUNDS,
    CONTROL_PERIOD_S,
    LOCKSTEP_SPEEDUP,
    SCENARIOS,
    heartbeat_modes,
    run_engagement,
    scenario_with_faults,
    statustexts,
)

from companion.mavlink.mavsdk_backend import mavsdk_available
from companion.mavlink.profiles import TYPE_MASK_VEL_YAW

pytestmark = [pytest.mark.skipif(mavsdk_available() is not None, reason=str(mavsdk_available())),
              pytest.mark.paced]  # every run keeps the PX4 speedup as a cap

BACKEND = ("--backend", "mavsdk")
OFFBOARD = 6 << 16


def _run(out: Path, **kwargs):
    return run_engagement("px4", out, speedup=LOCKSTEP_SPEEDUP["px4"], extra_run_args=BACKEND,
                          own_target_link=True, capped=True, **kwargs)


def _setpoints(result):
    return [s for s in result.capture.to_vehicle if s.message.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]


def _fresh(setpoints):
    """The setpoints whose content changed (MAVSDK's re-sends repeat the last one)."""
    out, last = [], None
    for s in setpoints:
        key = (s.message.vx, s.message.vy, s.message.vz, s.message.yaw)
        if key != last:
            out.append(s)
        last = key
    return out


@pytest.fixture(scope="module")
def engagement(e2e_out):
    # 60 s of the PX4 scenario, as the ADS-B and FOLLOW_TARGET runs: past the 40 s settle bound, with
    # 40 s of the RMS window.
    out = e2e_out("e2e-px4-mavsdk")
    return _run(out, scenario=scenario_with_faults(SCENARIOS / "px4-maneuvering.toml", out, "",
                                                   duration_s=60.0))


def test_mavsdk_backend_converges_on_the_ground_truth(engagement):
    report = engagement.report
    print(f"\npx4 via mavsdk: settle {report['settle_time_s']} s, RMS |rho| {report['rho_rms_m']:.3f} m")
    # The bounds of the pymavlink PX4 test.
    bounds = BOUNDS["px4"]
    assert report["settle_time_s"] is not None and report["settle_time_s"] < bounds["settle_time_s"]
    assert report["rho_rms_m"] < bounds["rho_rms_m"]
    assert "backend mavsdk" in engagement.companion_log
    assert "autopilot system 1 discovered" in engagement.companion_log


def test_px4_receives_velocity_ned_and_yaw_from_mavsdk_at_the_law_rate(engagement):
    sent = [s.message for s in engagement.capture.to_vehicle]
    hb = next(m for m in sent if m.get_type() == "HEARTBEAT")
    # MAVSDK's own heartbeat as a companion computer, with the configured ids.
    assert (hb.get_srcSystem(), hb.get_srcComponent(), hb.type) == (1, 191, 18)
    sps = _setpoints(engagement)
    assert {s.message.coordinate_frame for s in sps} == {1}  # MAV_FRAME_LOCAL_NED
    assert {s.message.type_mask for s in sps} == {TYPE_MASK_VEL_YAW}  # velocity + yaw (2503)
    assert not [m for m in sent if m.get_type() == "SET_ATTITUDE_TARGET"]
    for s in sps:
        m = s.message
        assert all(math.isfinite(v) for v in (m.vx, m.vy, m.vz, m.yaw)) and math.hypot(m.vx, m.vy) < 15.0
    modes = heartbeat_modes(engagement.capture)
    on = next(t for t, m in modes if (m >> 16) & 0xFF == 6)
    engaged = [s.vehicle_t_s for s in _fresh(sps) if s.vehicle_t_s is not None and s.vehicle_t_s > on + 1.0]
    span = engaged[-1] - engaged[0]
    rate_hz = (len(engaged) - 1) / span
    print(f"\nmask {TYPE_MASK_VEL_YAW}, frame 1: {len(sps)} setpoints at PX4, {rate_hz:.1f} Hz of vehicle "
          "time while engaged")
    assert 19.0 < rate_hz < 21.0  # one per vehicle position (20 Hz)
    # Every setpoint the companion computed reached PX4 (the recorded ones are the companion's); MAVSDK's
    # re-sends of the last one, while the companion is silent, only add to them.
    assert len(sps) >= engagement.replay["setpoints_recorded"]
    # MAVSDK's offboard start: DO_SET_MODE OFFBOARD, after the pre-OFFBOARD stream; every interval accepted.
    requests = [s for s in engagement.capture.to_vehicle if s.message.get_type() == "COMMAND_LONG"
                and s.message.command == 176 and int(s.message.param2) == 6]
    assert requests
    before = [s.vehicle_t_s for s in sps
              if s.vehicle_t_s is not None and s.vehicle_t_s < requests[0].vehicle_t_s]
    assert before and requests[0].vehicle_t_s - before[0] >= 1.0
    acks = [s.message.result for s in engagement.capture.from_vehicle
            if s.message.get_type() == "COMMAND_ACK" and s.message.command == 511]
    assert acks and all(r == 0 for r in acks)


def test_replay_of_a_mavsdk_engagement_reproduces_its_setpoints(engagement):
    replayed = engagement.replay
    assert replayed["setpoints_recorded"] > 1000  # 20 Hz for most of the 60 s
    assert replayed["setpoints_matched"] == replayed["setpoints_recorded"]
    assert replayed["max_setpoint_rel_diff"] == 0.0


def test_mavsdk_stream_stops_at_a_pilot_mode_change(e2e_out):
    """The pilot takes POSCTL: nothing more reaches PX4 and the companion does not take OFFBOARD back (PX4
    would not let the pilot select OFFBOARD again without a stream either, with either backend)."""
    out = e2e_out("e2e-px4-mavsdk-pilot")
    scenario = scenario_with_faults(SCENARIOS / "px4-maneuvering.toml", out,
                                    'pilot_mode_s = [[30.0, "POSCTL"]]', duration_s=45.0)
    result = _run(out, scenario=scenario)
    modes = heartbeat_modes(result.capture)
    left = next(t for t, m in modes if t >= 29.9 and m != OFFBOARD)
    assert left < 30.2 and not [t for t, m in modes if t > left and m == OFFBOARD]
    stamps = [s.vehicle_t_s for s in _setpoints(result) if s.vehicle_t_s is not None]
    assert [t for t in stamps if 20.0 < t < left], "no guidance before the pilot took over"
    # The companion stops at the first HEARTBEAT in another mode and MAVSDK stops re-sending when it sees
    # it: nothing reaches PX4 after one control period (and the capture's 10 ms of resolution).
    late = [t for t in stamps if t > left + CONTROL_PERIOD_S + 0.011]
    assert not late, f"setpoints after the pilot took over ({left:.2f} s): {late[:5]}"
    texts = [text for _, text in statustexts(result.capture)]
    assert any("pilot selected POSCTL" in text for text in texts), texts
    requests = [s.vehicle_t_s for s in result.capture.to_vehicle
                if s.message.get_type() == "COMMAND_LONG" and s.message.command == 176]
    assert not [t for t in requests if t >= left], "OFFBOARD or HOLD requested while the pilot flew"


def test_mavsdk_stream_ends_on_stale_data_and_guidance_resumes(e2e_out):
    out = e2e_out("e2e-px4-mavsdk-stale")
    scenario = scenario_with_faults(SCENARIOS / "px4-maneuvering.toml", out,
                                    "target_dropout_s = [40.0, 45.0]", duration_s=60.0)
    result = _run(out, scenario=scenario)
    limit_s, timeout_s = 1.0, 1.0  # [stale] limit_s; COM_OF_LOSS_T (Px4Profile.setpoint_timeout_s)
    sps = _setpoints(result)
    fresh = [s.vehicle_t_s for s in _fresh(sps) if s.vehicle_t_s is not None]
    # A setpoint carries the vehicle time of the position it answers. The target's return at 45 s
    # reaches the companion on its own link, the positions through MAVSDK's threads a host delay later,
    # so the first answer on the returned target may carry the time of a position before 45 s (one
    # period seen on a loaded host). 1 s of vehicle time is 0.2 s of wall time at the 5x cap.
    returned_s = 45.0 - 1.0
    last = max(t for t in fresh if t < returned_s)
    # The companion's own setpoints stop within the stale limit of the last target fix (before 40 s).
    assert 40.0 < last <= 40.0 + limit_s + CONTROL_PERIOD_S + 0.011
    # It never steps on a stale target: every guidance row ran on a fix within the limit.
    ages = [r["target_age_s"] for r in result.csv_rows]
    assert ages and max(ages) <= limit_s + CONTROL_PERIOD_S, f"stepped on a stale target: {max(ages):.3f} s"
    # MAVSDK re-sends the last setpoint until the companion has been silent for COM_OF_LOSS_T of vehicle
    # time, then ends the stream and asks for Hold: what PX4 itself does when a pymavlink stream stops.
    stream = [s.vehicle_t_s for s in sps if s.vehicle_t_s is not None and last < s.vehicle_t_s < returned_s]
    assert not stream or max(stream) <= last + timeout_s + 2 * CONTROL_PERIOD_S + 0.011
    modes = heartbeat_modes(result.capture)
    hold = [t for t, m in modes if last < t < 46.0 and m != OFFBOARD]
    assert hold, "PX4 never left OFFBOARD while the companion was silent"
    assert any(t > 46.0 for t in fresh), "guidance did not resume"
    assert any(t > 46.0 and m == OFFBOARD for t, m in modes), "OFFBOARD not taken back"
    assert any("MAVSDK offboard stopped" in line for line in result.companion_log.splitlines())
    rows = [abs(r["rho_m"]) for r in result.csv_rows if r["t_s"] >= 55.0]
    assert rows and max(rows) < 1.0, f"not re-converged: max |rho| after 55 s = {max(rows):.2f} m"


def test_px4_fixed_wing_attitude_through_mavsdk_offboard_encloses(e2e_out):
    """PX4 fixed wing through ``Offboard.set_attitude``: the same SET_ATTITUDE_TARGET (mask 7) as the
    pymavlink path (test_e2e_engagement.test_px4_fixed_wing_attitude_encoding_encloses), same bounds."""
    from harness import px4_fixed_wing_inputs

    out = e2e_out("e2e-px4-fixed-wing-mavsdk")
    config, scenario = px4_fixed_wing_inputs(out)
    result = _run(out, scenario=scenario, companion_config=config)
    sent = result.capture.to_vehicle
    att = [s for s in sent if s.message.get_type() == "SET_ATTITUDE_TARGET"]
    assert len(att) > 500 and {s.message.type_mask for s in att} == {7}
    assert not _setpoints(result)
    rolls = [abs(s.message.q[1]) for s in att]  # the bank is in the quaternion: some turn is commanded
    assert max(rolls) > 0.05
    print(f"\npx4 fixed wing via mavsdk: {result.report}")
    assert result.report["settle_time_s"] is not None and result.report["rho_rms_m"] < 0.6
    assert result.replay["setpoints_matched"] == result.replay["setpoints_recorded"] > 500
