"""The companion loop without sockets: decision objects with time passed in, and a small in-process world."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import pytest

from companion.companion_config import load_companion_config, parse_companion_config
from companion.config import ConfigError, Table
from companion.engagement import Engagement, StaleMonitor
from companion.guidance.errors import GuidanceError
from companion.loop import Companion
from companion.mavlink import units
from companion.mavlink.geodesy import GeodeticPoint, LocalFrame
from companion.mavlink.messages import Received, as_received_from, mavlink2
from companion.observers import StepLog
from companion.setpoints import CourseCommand

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs" / "companion"
ORIGIN = GeodeticPoint(-35.363261, 149.165230, 584.0)


# ---------------------------------------------------------------------------------------------------
# Engagement
# ---------------------------------------------------------------------------------------------------

def test_without_engage_the_companion_waits_for_the_pilot_and_never_requests():
    e = Engagement("GUIDED", engage=False)
    e.on_mode(False, 0.0)
    for k in range(100):
        d = e.decide(k * 0.05, data_fresh=True)
        assert not d.request_mode
    assert not e.commanding
    d = e.on_mode(True, 5.0)
    assert e.commanding and d.reset_law


def test_engage_requests_the_mode_once_data_is_fresh_and_retries():
    e = Engagement("GUIDED", engage=True, retry_s=1.0)
    e.on_mode(False, 0.0)
    assert not e.decide(0.0, data_fresh=False).request_mode
    assert e.decide(0.1, data_fresh=True).request_mode
    assert not e.decide(0.5, data_fresh=True).request_mode
    assert e.decide(1.2, data_fresh=True).request_mode  # not confirmed by HEARTBEAT: ask again
    assert e.attempts == 2


def test_an_early_drop_after_our_request_is_the_startup_trap_and_is_requested_again():
    e = Engagement("GUIDED", engage=True, confirm_s=6.0, retry_s=1.0)
    e.on_mode(False, 0.0)
    assert e.decide(0.0, True).request_mode
    e.on_mode(True, 0.2)
    assert e.commanding
    d = e.on_mode(False, 3.0, mode_name="STABILIZE")  # ArduCopter drops GUIDED when its EKF is ready
    assert not e.commanding and e.state == "waiting"
    assert "again" in d.messages[0]
    assert e.decide(3.0, True).request_mode  # at once: the drop says the initialisation is over
    e.on_ack(True, 3.0)
    assert not e.decide(3.5, True).request_mode  # then once per retry_s until HEARTBEAT shows it
    assert e.decide(4.1, True).request_mode


def test_a_late_mode_change_is_the_pilot_and_the_companion_stays_passive():
    e = Engagement("GUIDED", engage=True, confirm_s=6.0)
    e.on_mode(False, 0.0)
    e.decide(0.0, True)
    e.on_mode(True, 0.2)
    d = e.on_mode(False, 20.0, mode_name="LOITER")
    assert e.state == "pilot" and not e.commanding
    assert "pilot" in d.messages[0]
    for k in range(50):
        assert not e.decide(20.0 + 0.1 * k, True).request_mode
    d = e.on_mode(True, 30.0)
    assert e.commanding and d.reset_law


def test_px4_streams_before_requesting_offboard():
    e = Engagement("OFFBOARD", engage=True, stream_before_s=1.0)
    e.on_mode(False, 0.0)
    decisions = [e.decide(0.05 * k, True) for k in range(30)]
    first_request = next(k for k, d in enumerate(decisions) if d.request_mode)
    assert all(d.prestream for d in decisions[: first_request + 1])
    assert 0.05 * first_request >= 1.0 - 1e-9


def test_a_mode_lost_while_stale_is_taken_back_when_data_returns():
    e = Engagement("OFFBOARD", engage=True, confirm_s=1.0)
    e.on_mode(False, 0.0)
    e.decide(0.0, True)
    e.on_mode(True, 0.1)
    e.on_mode(False, 12.0, stale=True)  # COM_OF_LOSS_T failsafe to HOLD
    assert e.state == "waiting"
    assert not e.decide(12.5, False).request_mode
    e.on_fresh_again()
    assert e.decide(13.0, True).request_mode


def test_refused_requests_give_up_after_max_attempts():
    e = Engagement("GUIDED", engage=True, retry_s=1.0, max_attempts=3)
    e.on_mode(False, 0.0)
    requests = sum(e.decide(0.5 * k, True).request_mode for k in range(40))
    assert requests == 3 and e.state == "gave_up"


# ---------------------------------------------------------------------------------------------------
# Stale data and the commanded course
# ---------------------------------------------------------------------------------------------------

def test_stale_target_is_reported_once_and_fresh_again_once():
    s = StaleMonitor(1.0)
    msgs, fresh = s.update(0.0, 0.0, 0.0)
    assert fresh and s.fresh
    msgs, fresh = s.update(1.0, 0.05, 0.9)
    assert msgs == [] and s.fresh
    msgs, _ = s.update(1.2, 0.05, 1.1)
    assert len(msgs) == 1 and "target stale" in msgs[0] and not s.fresh
    msgs, _ = s.update(1.3, 0.05, 1.2)
    assert msgs == []
    msgs, fresh = s.update(2.0, 0.05, 0.0)
    assert fresh and "resumes" in msgs[0]


def test_a_vehicle_position_gap_is_stale():
    s = StaleMonitor(1.0)
    s.update(0.0, 0.0, 0.0)
    msgs, _ = s.update(2.0, 1.5, 0.1)
    assert "vehicle position stale" in msgs[0]


def test_the_commanded_course_turns_at_a_over_v_and_stays_near_the_measured_course():
    c = CourseCommand(math.radians(30.0))
    assert c.step(0.05, 2.0, 8.0, 0.3) == pytest.approx(0.3)
    assert c.step(0.05, 2.0, 8.0, 0.3) == pytest.approx(0.3 + 2.0 / 8.0 * 0.05)
    for _ in range(200):
        course = c.step(0.05, 4.0, 8.0, 0.3)  # vehicle not turning: lead is clamped
    assert course == pytest.approx(0.3 + math.radians(30.0))


def test_the_measured_course_reference_leads_by_a_over_v_times_lead_s_and_never_accumulates():
    c = CourseCommand(math.radians(30.0), "measured", 0.15)
    for _ in range(200):
        course = c.step(0.05, 2.0, 8.0, 0.3)  # vehicle not turning: the lead does not grow
    assert course == pytest.approx(0.3 + 2.0 / 8.0 * 0.15)
    assert c.step(0.05, -1.0, 8.0, -0.2) == pytest.approx(-0.2 - 1.0 / 8.0 * 0.15)  # right turn leads right
    assert c.step(0.05, 4.0, 1.0, 0.3) == pytest.approx(0.3 + math.radians(30.0))    # clipped at the limit


def test_the_measured_course_reference_wraps_across_pi():
    c = CourseCommand(math.radians(30.0), "measured", 0.5)
    course = c.step(0.05, 2.0, 8.0, math.pi - 0.01)   # lead 0.125 rad carries it past +pi
    assert course == pytest.approx(math.pi - 0.01 + 0.125 - 2.0 * math.pi)


def test_an_unknown_course_reference_is_refused():
    with pytest.raises(ValueError, match="course reference"):
        CourseCommand(0.5, "predicted", 0.1)


# ---------------------------------------------------------------------------------------------------
# Configuration
# ---------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("path", sorted(CONFIGS.glob("*.toml")), ids=lambda p: p.stem)
def test_every_shipped_companion_config_loads(path):
    cfg = load_companion_config(path)
    assert cfg.vehicle.profile in path.stem.replace("-", "_") or cfg.vehicle.profile in path.stem


def _table(**tables) -> Table:
    base = {"reference": {"constant_m": 40.0}}
    base.update(tables)
    return Table(base, "test.toml")


def test_an_unknown_key_is_a_config_error():
    with pytest.raises(ConfigError, match="unknown key"):
        parse_companion_config(_table(vehicle={"profile": "arducopter", "speeed_m_s": 3}), "t")


def test_the_encoding_keys_reach_the_profiles():
    plane = parse_companion_config(_table(vehicle={
        "profile": "arduplane", "control_mode": "heading", "guided_p_cdeg_per_rad": 4000.0,
        "roll_limit_deg": 50.0, "turn_coordination": 0.8}), "t").make_profile()
    assert plane.guided_p_rad_per_rad == pytest.approx(math.radians(40.0))
    assert plane.roll_limit_rad == pytest.approx(math.radians(50.0))
    assert plane.turn_coordination == 0.8
    assert plane.lateral_accel_limit_m_s2 == pytest.approx(9.80665 * math.tan(math.radians(50.0)))
    override = parse_companion_config(_table(vehicle={
        "profile": "arduplane", "lateral_accel_limit_m_s2": 9.8}), "t").make_profile()
    assert override.lateral_accel_limit_m_s2 == 9.8
    px4 = parse_companion_config(_table(vehicle={"profile": "px4", "accel_feedforward": False}), "t")
    assert px4.make_profile().accel_feedforward is False
    assert parse_companion_config(_table(vehicle={"profile": "px4"}), "t").make_profile().accel_feedforward
    v = parse_companion_config(_table(vehicle={"course_reference": "integrated", "course_lead_s": 0.3}),
                               "t").vehicle
    assert (v.course_reference, v.course_lead_s) == ("integrated", 0.3)


@pytest.mark.parametrize("key,value,match", [
    ("course_reference", "predicted", "course_reference"), ("course_lead_s", 3.0, "course_lead_s"),
    ("course_lead_s", -0.1, "course_lead_s"), ("roll_limit_deg", 88.0, "roll_limit_deg"),
    ("turn_coordination", 0.1, "turn_coordination"), ("guided_p_cdeg_per_rad", 0.0, "guided_p_cdeg_per_rad"),
    ("accel_feedforward", 1, "accel_feedforward"), ("lateral_accel_limit_m_s2", -1.0, "lateral_accel_limit"),
])
def test_a_bad_encoding_key_is_a_config_error(key, value, match):
    with pytest.raises(ConfigError, match=match):
        parse_companion_config(_table(vehicle={"profile": "arduplane", key: value}), "t")


def test_the_target_cannot_be_the_vehicle_itself():
    with pytest.raises(ConfigError, match="vehicle's own system id"):
        parse_companion_config(_table(target={"system_id": 1}), "t")


def test_a_bad_connection_string_is_a_config_error():
    with pytest.raises(ConfigError, match="connect"):
        parse_companion_config(_table(link={"connect": "tcp:localhost"}), "t")


def test_a_stale_limit_below_two_updates_is_rejected():
    with pytest.raises(ConfigError, match="two position updates"):
        parse_companion_config(_table(link={"position_rate_hz": 1.0}, stale={"limit_s": 1.0}), "t")


# ---------------------------------------------------------------------------------------------------
# A small in-process world: an ideal copter that flies the acceleration feed-forward
# ---------------------------------------------------------------------------------------------------

class World:
    """Ideal ArduCopter-like vehicle (GUIDED = 4, LOITER = 5) and a target, exchanging real messages."""

    def __init__(self, config, *, start_mode: int = 5, target_speed: float = 2.0, base_mode: int = 217,
                 engagement=None, observers=()):
        self.frame = LocalFrame(ORIGIN)
        self.t = 0.0
        self.mode = start_mode
        self.x, self.y, self.gamma, self.v = -80.0, 0.0, 0.0, 8.0
        self.tx, self.ty, self.tgamma, self.tv = 0.0, 0.0, math.pi / 2, target_speed
        self.a = 0.0
        self.sent: list[tuple[float, object]] = []
        self.target_on = True
        self.base_mode = base_mode
        self.steps = StepLog()
        self.companion = Companion(config, self.receive, host_clock=lambda: self.t, engagement=engagement,
                                   observers=[self.steps, *observers])

    def receive(self, msg) -> None:
        self.sent.append((self.t, msg))
        kind = msg.get_type()
        if kind == "COMMAND_LONG" and msg.command == mavlink2.MAV_CMD_DO_SET_MODE:
            self.mode = int(msg.param2)
            self.deliver(mavlink2.MAVLink_command_ack_message(msg.command, 0), 1)
        elif kind == "COMMAND_LONG" and msg.command == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM:
            self.base_mode |= 128
            self.deliver(mavlink2.MAVLink_command_ack_message(msg.command, 0), 1)
        elif kind == "SET_POSITION_TARGET_LOCAL_NED" and self.mode == 4:
            ax, ay = msg.afy, msg.afx  # NED (north, east) -> (east, north)
            self.a = -ax * math.sin(self.gamma) + ay * math.cos(self.gamma)

    def deliver(self, msg, system: int, component: int = 1) -> None:
        self.companion.handle(Received(as_received_from(msg, system, component), self.t, "vehicle"))

    def position_message(self, x, y, gamma, v, alt=20.0):
        p = self.frame.to_geodetic(x, y, alt)
        vn, ve = units.guidance_vector_to_ned(v * math.cos(gamma), v * math.sin(gamma))
        psi = units.guidance_heading_to_ned(gamma) % (2 * math.pi)
        return mavlink2.MAVLink_global_position_int_message(
            int(round(self.t * 1000)), units.deg_to_deg_e7(p.lat_deg), units.deg_to_deg_e7(p.lon_deg),
            units.m_to_mm(p.alt_m), units.m_to_mm(alt), units.m_s_to_cm_s(vn), units.m_s_to_cm_s(ve), 0,
            units.rad_to_cdeg(psi),
        )

    def run(self, duration_s: float, period_s: float = 0.05, on_step=None):
        h = 0.005
        n = int(round(period_s / h))
        k = 0
        while self.t < duration_s:
            self.deliver(mavlink2.MAVLink_heartbeat_message(2, 3, self.base_mode, self.mode, 4, 3), 1)
            if k % 2 == 0 and self.target_on:
                self.deliver(self.position_message(self.tx, self.ty, self.tgamma, self.tv, 10.0), 2)
            self.deliver(self.position_message(self.x, self.y, self.gamma, self.v), 1)
            self.companion.tick(self.t)
            if on_step is not None:
                on_step(self)
            for _ in range(n):
                self.x += self.v * math.cos(self.gamma) * h
                self.y += self.v * math.sin(self.gamma) * h
                self.gamma += self.a / self.v * h
                self.tx += self.tv * math.cos(self.tgamma) * h
                self.ty += self.tv * math.sin(self.tgamma) * h
                self.t += h
            k += 1

    def setpoints(self):
        return [(t, m) for t, m in self.sent if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]

    def statustexts(self):
        texts, parts = [], {}
        for _, m in self.sent:
            if m.get_type() != "STATUSTEXT":
                continue
            text = m.text.decode() if isinstance(m.text, bytes) else m.text
            if m.id == 0:
                texts.append(text)
            else:
                parts.setdefault(m.id, []).append(text)
        return texts + ["".join(p) for p in parts.values()]


@pytest.fixture
def copter_config():
    return load_companion_config(CONFIGS / "fake-arducopter.toml")


def test_the_in_process_loop_engages_and_converges_on_the_circle(copter_config):
    world = World(copter_config)
    world.run(80.0)
    assert world.mode == 4
    rows = world.steps.rows
    assert rows, "no guidance step ran"
    late = [abs(r[11]) for r in rows if r[0] > 60.0]
    assert max(late) < 1.0, f"|rho| after 60 s up to {max(late):.2f} m"


def test_the_observers_are_told_every_step_reset_and_event(copter_config):
    world = World(copter_config)
    world.run(20.0)
    steps = world.steps
    assert len(steps.rows) == world.companion.setpoints_sent == len(world.setpoints()) > 200
    # GUIDED on (our request): one reset before the first step, none while it flies on.
    assert steps.resets[-1] == 0 and steps.segments() == [(0, len(steps.rows))]
    assert any("guidance engaged" in text for _, text in steps.events)
    assert all(a[0] < b[0] for a, b in zip(steps.rows, steps.rows[1:]))


def test_an_engagement_policy_given_to_the_companion_decides_who_flies(copter_config):
    from companion.replay import AlwaysEngaged

    world = World(copter_config, engagement=AlwaysEngaged())  # the vehicle stays in LOITER
    world.run(10.0)
    assert world.mode == 5 and world.companion.engagement.state == "engaged"
    assert not [m for _, m in world.sent
                if m.get_type() == "COMMAND_LONG" and m.command == mavlink2.MAV_CMD_DO_SET_MODE]
    assert len(world.setpoints()) > 100  # flown in LOITER: the policy, not the HEARTBEAT, said so


class _FailingReference:
    """The configured reference, failing with ``error`` for vehicle times in [t_from, t_to)."""

    frame = "fixed"

    def __init__(self, reference, error, t_from: float, t_to: float = math.inf) -> None:
        self.reference, self.error, self.t_from, self.t_to = reference, error, t_from, t_to

    def sample(self, t_s, rel=None, target_heading_rad=0.0, target_turn_rate_rad_s=0.0):
        if self.t_from <= t_s < self.t_to:
            raise self.error
        return self.reference.sample(t_s, rel, target_heading_rad, target_turn_rate_rad_s)


def test_a_defined_guidance_failure_skips_the_step_and_the_law_starts_afresh(copter_config):
    failing = _FailingReference(copter_config.reference, GuidanceError("no reference here"), 10.0, 10.5)
    world = World(dataclasses.replace(copter_config, reference=failing))
    world.run(15.0)
    times = [r[0] for r in world.steps.rows]
    assert not [t for t in times if 10.0 <= t < 10.5]
    assert [t for t in times if t < 10.0] and [t for t in times if t >= 10.5]
    skipped = [t for t, text in world.steps.events if text.startswith("guidance step skipped: no reference")]
    assert len(skipped) == 10  # 0.5 s at 20 Hz


def test_a_defect_raising_value_error_is_not_taken_for_a_skipped_step(copter_config):
    failing = _FailingReference(copter_config.reference, ValueError("math domain error"), 10.0)
    world = World(dataclasses.replace(copter_config, reference=failing))
    with pytest.raises(ValueError, match="math domain error") as caught:
        world.run(15.0)
    assert not isinstance(caught.value, GuidanceError)
    assert 9.9 <= world.t <= 10.1
    assert not any("guidance step skipped" in text for _, text in world.steps.events)


def test_no_setpoint_is_sent_before_guided_and_none_after_the_pilot_leaves(copter_config):
    world = World(copter_config)
    switch = {"done": False}

    def pilot(w):
        if w.t >= 30.0 and not switch["done"]:
            w.mode = 5
            switch["done"] = True
            switch["t"] = w.t

    world.run(40.0, on_step=pilot)
    sps = world.setpoints()
    first_guided = next(t for t, m in world.sent if m.get_type() == "COMMAND_LONG")
    assert all(t >= first_guided for t, _ in sps)
    after = [t for t, _ in sps if t > switch["t"]]
    assert not after, f"setpoints after the pilot took over at {switch['t']:.2f}: {after[:3]}"
    assert any("pilot selected LOITER" in text for text in world.statustexts())


def test_a_stale_target_stops_setpoints_reports_and_recovers(copter_config):
    world = World(copter_config)

    def dropout(w):
        w.target_on = not (30.0 <= w.t < 35.0)

    world.run(60.0, on_step=dropout)
    sps = [t for t, _ in world.setpoints()]
    in_gap = [t for t in sps if 30.0 + 1.0 + 0.05 + 1e-6 < t < 35.0]
    assert not in_gap, f"setpoints while the target was stale: {in_gap[:3]}"
    assert any(30.9 < t < 31.1 for t in sps), "setpoints stopped before the stale limit"
    assert any(t > 35.2 for t in sps), "no recovery after the target returned"
    texts = world.statustexts()
    assert any("target stale" in text for text in texts)
    assert any("resumes" in text for text in texts)


def test_a_malformed_position_is_dropped_without_a_traceback(copter_config):
    world = World(copter_config)
    bad = mavlink2.MAVLink_global_position_int_message(100, 0, 0, 0, 0, 0, 0, 0, 65535)
    world.deliver(bad, 1)
    assert world.companion.last_fix is None


def test_after_our_own_safe_command_the_companion_takes_the_mode_back_when_data_returns():
    e = Engagement("GUIDED", engage=True, confirm_s=5.0)
    e.on_mode(False, 0.0)
    e.decide(0.0, True)
    e.on_mode(True, 0.1)
    e.relinquish(20.0)                       # stale data: we sent LOITER
    assert not e.commanding
    e.on_mode(False, 20.1, mode_name="LOITER")
    assert e.state == "waiting"              # not "pilot": it was our own command
    assert not e.decide(21.0, False).request_mode
    e.on_fresh_again()
    assert e.decide(22.0, True).request_mode


def test_after_our_safe_command_a_vehicle_still_in_guided_is_resumed():
    e = Engagement("GUIDED", engage=False)
    e.on_mode(True, 0.0)
    e.relinquish(10.0)
    e.on_fresh_again()
    d = e.decide(11.0, True)
    assert e.commanding and d.reset_law


@pytest.mark.parametrize("arm", [False, True])
def test_the_companion_arms_only_when_told_to(copter_config, arm):
    import dataclasses

    cfg = dataclasses.replace(copter_config, engage=dataclasses.replace(copter_config.engage, arm=arm))
    world = World(cfg, base_mode=217 & ~128)  # disarmed
    world.run(5.0)
    arm_commands = [m for _, m in world.sent
                    if m.get_type() == "COMMAND_LONG" and m.command == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM]
    if arm:
        assert arm_commands and arm_commands[0].param1 == 1.0 and world.base_mode & 128
    else:
        assert not arm_commands and not world.base_mode & 128
