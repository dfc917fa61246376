"""Lockstep pacing of the fake autopilot (sim.pacing): when simulated time waits, and for how long."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from sim.pacing import Lockstep


def _setpoint(time_boot_ms: int):
    return mavlink2.MAVLink_set_position_target_local_ned_message(
        time_boot_ms, 1, 1, 1, 1031, 0, 0, 0, 8.0, 0, 0, 0.5, 0, 0, 0, 0.1)


def _heading_command():
    return mavlink2.MAVLink_command_int_message(1, 1, 0, 43002, 0, 0, 0, 90.0, 22.0, 0, 0, 0, 0)


def test_that_a_peer_that_never_answered_is_not_waited_for():
    ls = Lockstep(0.25)
    ls.position_sent("vehicle", 1000, wall_s=0.0)
    assert not ls.holding(0.0)


def test_that_after_an_answer_the_next_position_holds_until_its_setpoint_arrives():
    ls = Lockstep(0.25)
    ls.received("vehicle", _setpoint(950), wall_s=0.0)
    ls.position_sent("vehicle", 1000, wall_s=1.0)
    assert ls.holding(1.01) and ls.release_s() == pytest.approx(1.25)
    ls.received("vehicle", mavlink2.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3), wall_s=1.02)
    assert ls.holding(1.02), "a HEARTBEAT is no answer"
    ls.received("vehicle", _setpoint(950), wall_s=1.03)
    assert ls.holding(1.03), "the answer to an older position does not release a newer one"
    ls.received("vehicle", _setpoint(1000), wall_s=1.04)
    assert not ls.holding(1.04)
    assert ls.stats() == {"answered": 1, "timeouts": 0, "waited_s": pytest.approx(0.04)}


def test_that_a_setpoint_without_a_time_stamp_answers_the_position():
    ls = Lockstep(0.25)
    ls.received("vehicle", _heading_command(), wall_s=0.0)
    ls.position_sent("vehicle", 1000, wall_s=0.1)
    assert ls.holding(0.1)
    ls.received("vehicle", _heading_command(), wall_s=0.11)
    assert not ls.holding(0.11)


def test_that_a_setpoint_stamped_zero_counts_as_unstamped():
    ls = Lockstep(0.25)
    ls.received("vehicle", _setpoint(0), wall_s=0.0)
    ls.position_sent("vehicle", 1000, wall_s=0.1)
    ls.received("vehicle", _setpoint(0), wall_s=0.12)
    assert not ls.holding(0.12)


def test_that_a_wait_ends_at_the_timeout_and_the_silent_peer_then_runs_free():
    ls = Lockstep(0.25)
    ls.received("vehicle", _setpoint(950), wall_s=0.0)
    ls.position_sent("vehicle", 1000, wall_s=1.0)
    assert ls.holding(1.2)
    assert not ls.holding(1.25)
    assert ls.timeouts == 1
    ls.position_sent("vehicle", 1050, wall_s=1.3)
    assert not ls.holding(1.3), "a peer that stopped answering (pilot mode, stale data) is not waited for"
    ls.received("vehicle", _setpoint(1050), wall_s=1.31)
    ls.position_sent("vehicle", 1100, wall_s=1.35)
    assert ls.holding(1.35), "answering again brings the lockstep back"


def test_that_links_are_independent_and_a_lost_peer_is_forgotten():
    ls = Lockstep(0.25)
    ls.received("vehicle", _setpoint(950), wall_s=0.0)
    ls.position_sent("target", 1000, wall_s=1.0)  # the target emitter's link never answers
    assert not ls.holding(1.0)
    ls.position_sent("vehicle", 1000, wall_s=1.0)
    assert ls.holding(1.0)
    ls.forget("vehicle")
    assert not ls.holding(1.0)
    ls.position_sent("vehicle", 1050, wall_s=1.1)
    assert not ls.holding(1.1)


def test_that_the_timeout_must_be_positive():
    with pytest.raises(ValueError, match="timeout"):
        Lockstep(0.0)
