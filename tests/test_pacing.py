"""Lockstep pacing of the fake autopilot (sim.pacing): when simulated time waits, and for how long."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from sim.pacing import MISSES_BEFORE_FREE, Lockstep


def _setpoint(time_boot_ms: int):
    return mavlink2.MAVLink_set_position_target_local_ned_message(
        time_boot_ms, 1, 1, 1, 1031, 0, 0, 0, 8.0, 0, 0, 0.5, 0, 0, 0, 0.1)


def _heading_command():
    return mavlink2.MAVLink_command_int_message(1, 1, 0, 43002, 0, 0, 0, 90.0, 22.0, 0, 0, 0, 0)


def test_a_peer_that_never_answered_is_not_waited_for():
    ls = Lockstep(0.25)
    ls.position_sent("vehicle", 1000, wall_s=0.0)
    assert not ls.holding(0.0)


def test_after_an_answer_the_next_position_holds_until_its_setpoint_arrives():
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


def test_a_setpoint_without_a_time_stamp_answers_the_position():
    ls = Lockstep(0.25)
    ls.received("vehicle", _heading_command(), wall_s=0.0)
    ls.position_sent("vehicle", 1000, wall_s=0.1)
    assert ls.holding(0.1)
    ls.received("vehicle", _heading_command(), wall_s=0.11)
    assert not ls.holding(0.11)


def test_a_setpoint_stamped_zero_counts_as_unstamped():
    ls = Lockstep(0.25)
    ls.received("vehicle", _setpoint(0), wall_s=0.0)
    ls.position_sent("vehicle", 1000, wall_s=0.1)
    ls.received("vehicle", _setpoint(0), wall_s=0.12)
    assert not ls.holding(0.12)


def test_a_wait_ends_at_the_timeout_and_a_peer_silent_three_times_then_runs_free():
    ls = Lockstep(0.25)
    ls.received("vehicle", _setpoint(950), wall_s=0.0)
    wall = 1.0
    for k in range(MISSES_BEFORE_FREE):
        ls.position_sent("vehicle", 1000 + 50 * k, wall_s=wall)
        assert ls.holding(wall + 0.2), "a late answer is still waited for"
        assert not ls.holding(wall + 0.25)
        wall += 0.3
    assert ls.timeouts == MISSES_BEFORE_FREE
    ls.position_sent("vehicle", 2000, wall_s=wall)
    assert not ls.holding(wall), "a peer that stopped answering (pilot mode, stale data) is not waited for"
    ls.received("vehicle", _setpoint(2000), wall_s=wall + 0.01)
    ls.position_sent("vehicle", 2050, wall_s=wall + 0.05)
    assert ls.holding(wall + 0.05), "answering again brings the lockstep back"


def test_one_answer_between_timeouts_keeps_the_peer_in_lockstep():
    ls = Lockstep(0.25)
    ls.received("vehicle", _setpoint(950), wall_s=0.0)
    for k in range(2 * MISSES_BEFORE_FREE):
        ls.position_sent("vehicle", 1000 + 50 * k, wall_s=k)
        if k % 2:
            ls.received("vehicle", _setpoint(1000 + 50 * k), wall_s=k + 0.1)
        else:
            assert not ls.holding(k + 0.3)
    ls.position_sent("vehicle", 9000, wall_s=100.0)
    assert ls.holding(100.0)


def test_links_are_independent_and_a_lost_peer_is_forgotten():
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


def test_the_timeout_must_be_positive():
    with pytest.raises(ValueError, match="timeout"):
        Lockstep(0.0)


def test_locked_while_some_peer_answers_and_not_after_it_stops():
    ls = Lockstep(0.25)
    assert not ls.locked
    ls.received("target", mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3), wall_s=0.0)
    assert not ls.locked, "a peer that only talks does not pace simulated time"
    ls.received("vehicle", _setpoint(950), wall_s=0.0)
    assert ls.locked
    for k in range(MISSES_BEFORE_FREE):
        ls.position_sent("vehicle", 1000 + 50 * k, wall_s=k)
        ls.holding(k + 0.3)
    assert not ls.locked, "three timeouts: the wall clock paces simulated time again"
