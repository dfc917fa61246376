"""Link trust: key files, signing, pinned peers, junk, sequence order, the law's pace, fix gate, intervals."""

from __future__ import annotations

import os
import socket
import time

import pytest
from test_app import World, copter_config  # noqa: F401  (the in-process vehicle and its fixture)

from companion.config import ConfigError
from companion.mavlink.link import MavLink
from companion.mavlink.messages import Received, heartbeat_message, mavlink2
from companion.mavlink.trust import (
    FixGate,
    IntervalRequests,
    RateWatch,
    SequenceOrder,
    SignedParser,
    StepPacer,
    enable_signing,
    read_signing_key,
)
from companion.recording import NamedValuePublisher

KEY = bytes(range(32))
OTHER_KEY = bytes(range(100, 132))


def _write(path, data: bytes, mode: int = 0o600):
    path.write_bytes(data)
    os.chmod(path, mode)
    return path


# ----------------------------------------------------------------------------------------------- keys
def test_a_key_file_holds_32_raw_bytes_or_64_hex_digits(tmp_path):
    assert read_signing_key(_write(tmp_path / "raw", KEY)) == KEY
    assert read_signing_key(_write(tmp_path / "hex", (KEY.hex() + "\n").encode())) == KEY


@pytest.mark.parametrize("data,mode,words", [
    (KEY, 0o644, "open to group or others"),
    (KEY[:31], 0o600, "32-byte secret"),
    (b"zz" * 32, 0o600, "32-byte secret"),
])
def test_a_bad_key_file_is_one_config_error(tmp_path, data, mode, words):
    with pytest.raises(ConfigError, match=words):
        read_signing_key(_write(tmp_path / "key", data, mode))
    with pytest.raises(ConfigError, match="no such file"):
        read_signing_key(tmp_path / "missing")
    with pytest.raises(ConfigError, match="not a regular file"):
        read_signing_key(tmp_path)


# -------------------------------------------------------------------------------------------- signing
def _signed_sender(key: bytes, system: int = 1, link_id: int = 0) -> mavlink2.MAVLink:
    mav = mavlink2.MAVLink(None, srcSystem=system, srcComponent=1)
    enable_signing(mav, key, link_id)
    return mav


def test_a_forged_frame_with_a_future_timestamp_does_not_lock_out_the_real_sender():
    real = _signed_sender(KEY)
    forger = _signed_sender(OTHER_KEY)
    forger.signing.timestamp = real.signing.timestamp + 10**9  # far in the future, same stream (link 0, 1/1)
    hb = mavlink2.MAVLink_heartbeat_message(2, 3, 217, 4, 4, 3)
    forged = bytes(hb.pack(forger))
    genuine = bytes(hb.pack(real))

    ours = SignedParser(None)
    enable_signing(ours, KEY)
    ours.robust_parsing = True
    assert [m.get_type() for m in ours.parse_buffer(forged)] == ["BAD_DATA"]
    assert [m.get_type() for m in ours.parse_buffer(genuine)] == ["HEARTBEAT"]
    assert [m.get_type() for m in ours.parse_buffer(genuine)] == ["BAD_DATA"]  # the same frame again: replay

    # pymavlink's own check records the forged timestamp before checking the signature
    plain = mavlink2.MAVLink(None)
    enable_signing(plain, KEY)
    plain.robust_parsing = True
    plain.parse_buffer(forged)
    assert [m.get_type() for m in plain.parse_buffer(genuine)] == ["BAD_DATA"]


def _udp_link(**kwargs):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    return MavLink(f"udpin:127.0.0.1:{port}", **kwargs), ("127.0.0.1", port)


def _sock():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(0.3)
    return s


def _read_until(link, n, timeout_s=3.0):
    got, deadline = [], time.monotonic() + timeout_s
    while time.monotonic() < deadline and len(got) < n:
        got += link.poll(0.05)
    return got


def test_with_a_key_unsigned_and_wrongly_signed_frames_are_dropped_and_what_is_sent_is_signed():
    link, addr = _udp_link(signing_key=KEY)
    autopilot = _sock()
    try:
        hb = mavlink2.MAVLink_heartbeat_message(2, 3, 217, 4, 4, 3)
        autopilot.sendto(bytes(hb.pack(mavlink2.MAVLink(None, srcSystem=1, srcComponent=1))), addr)
        autopilot.sendto(bytes(hb.pack(_signed_sender(OTHER_KEY))), addr)
        good = _signed_sender(KEY)
        autopilot.sendto(bytes(hb.pack(good)), addr)
        got = _read_until(link, 1)
        time.sleep(0.1)
        got += link.poll(0.05)
        assert [r.message.get_type() for r in got] == ["HEARTBEAT"]
        assert got[0].message._signed
        assert (link.counts["unsigned"], link.counts["badsig"]) == (1, 1)
        link.send(heartbeat_message())
        data = autopilot.recv(1024)
        assert data[2] & mavlink2.MAVLINK_IFLAG_SIGNED
        check = SignedParser(None)
        enable_signing(check, KEY)
        assert check.parse_buffer(data)[0].get_type() == "HEARTBEAT"
    finally:
        link.close()
        autopilot.close()


def test_the_autopilot_is_pinned_by_its_first_heartbeat_and_an_impostor_is_never_answered():
    events = []
    link, addr = _udp_link(on_event=events.append)
    autopilot, impostor = _sock(), _sock()
    try:
        hb = mavlink2.MAVLink_heartbeat_message(2, 3, 217, 4, 4, 3)
        ap = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        fake = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        autopilot.sendto(bytes(hb.pack(ap)), addr)
        assert len(_read_until(link, 1)) == 1
        for _ in range(5):
            impostor.sendto(bytes(hb.pack(fake)), addr)
        autopilot.sendto(bytes(hb.pack(ap)), addr)
        got = _read_until(link, 1)
        time.sleep(0.1)
        got += link.poll(0.05)
        assert len(got) == 1 and link.counts["impostor"] == 5
        assert len(events) == 1 and "never answered" in events[0]
        link.send(heartbeat_message())
        assert autopilot.recv(1024)
        with pytest.raises(socket.timeout):
            impostor.recv(1024)
    finally:
        link.close()
        autopilot.close()
        impostor.close()


def test_garbage_datagrams_are_counted_and_do_not_swallow_the_next_frame():
    link, addr = _udp_link()
    sender = _sock()
    try:
        ap = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        hb = mavlink2.MAVLink_heartbeat_message(2, 3, 217, 4, 4, 3)
        unknown = bytes([0xFD, 4, 0, 0, 0, 1, 1, 0xFF, 0xFF, 0x7F, 1, 2, 3, 4, 0, 0])  # message id 0x7FFFFF
        for _ in range(3):
            sender.sendto(b"\xfd\x40" + b"x" * 10, addr)  # a frame header promising 64 more bytes
            sender.sendto(bytes(hb.pack(ap)), addr)
            sender.sendto(unknown, addr)
        got = _read_until(link, 3)
        time.sleep(0.1)
        got += link.poll(0.05)
        assert [r.message.get_type() for r in got] == ["HEARTBEAT"] * 3
        assert link.counts["junk"] == 3 and link.counts["bad"] >= 3
    finally:
        link.close()
        sender.close()


# ----------------------------------------------------------------------------------------------- pure
def test_sequence_order_sees_duplicates_and_overtaken_frames_across_the_wrap():
    order = SequenceOrder(reset_s=2.0)
    a = order.position(250, 0.0)
    b = order.position(3, 0.1)      # 9 ahead across the wrap
    assert b == a + 9
    assert order.position(3, 0.2) == b          # duplicate
    assert order.position(252, 0.3) < b         # overtaken (sent before 3)
    assert order.position(200, 5.0) > b         # after a silence the order restarts above everything


def test_the_pacer_keeps_the_mean_rate_at_most_the_configured_one_and_passes_a_jittered_stream():
    for input_hz in (25.0, 40.0, 100.0, 228.0):
        pacer = StepPacer(20.0)
        n = round(10.0 * input_hz)
        steps = sum(pacer.due(k / input_hz) for k in range(n))
        assert steps <= 10.0 * 20.0 + 1, (input_hz, steps)
        assert steps >= 10.0 * 20.0 * 0.9, (input_hz, steps)
    pacer = StepPacer(20.0)
    stamps = [0.05 * k + (0.008 if k % 2 else -0.008) for k in range(1, 200)]
    assert all(pacer.due(t) for t in stamps)


def test_the_fix_gate_bounds_the_implied_and_the_reported_speed():
    gate = FixGate(max_speed_m_s=24.0, margin_m=10.0)
    assert gate.plausible(0.05, 0.4, 8.0)
    assert gate.plausible(1.0, 33.0, 8.0)
    assert not gate.plausible(0.05, 10_000.0, 8.0)
    assert not gate.plausible(0.05, 0.4, 30.0)
    assert not gate.plausible(0.05, float("nan"), 8.0)


def test_interval_requests_go_one_at_a_time_and_each_ack_answers_the_outstanding_one():
    req = IntervalRequests(retry_s=1.0, max_attempts=3)
    req.add(33, 20.0, "GLOBAL_POSITION_INT")
    req.add(0, 10.0, "HEARTBEAT")
    first, _ = req.due(0.0)
    assert first.message_id == 33
    assert req.due(0.5) == (None, None)          # only one outstanding
    again, _ = req.due(1.0)                      # unanswered: retried
    assert again.message_id == 33
    req.on_ack(True, 1.1)
    assert req.confirmed == {33: 20.0}
    second, _ = req.due(1.1)
    assert second.message_id == 0
    assert req.on_ack(True, 1.2) is None and not req.pending
    assert req.on_ack(True, 1.3) is None         # a duplicated ACK answers nothing
    req.again(33, 20.0, "GLOBAL_POSITION_INT")
    for t in (2.0, 3.0, 4.0):
        assert req.due(t)[0].message_id == 33
    gone, note = req.due(5.0)
    assert gone is None and "not acknowledged after 3" in note and req.failed == {33: 3}


def test_the_rate_watch_flags_a_rate_below_70_percent():
    watch = RateWatch(20.0, window_s=2.0)
    results = [watch.update(k / 10.0) for k in range(50)]  # 10 Hz
    assert True in results and watch.low and abs(watch.rate_hz - 10.0) < 0.6
    results = [watch.update(5.0 + k / 20.0) for k in range(60)]
    assert results[-1] is not True and not watch.low


# -------------------------------------------------------------------------------------------- the companion
class _Sequenced(World):
    """The in-process vehicle with real sequence numbers, as one autopilot sends them."""

    def __init__(self, config, **kw):
        super().__init__(config, **kw)
        self._mav = {}

    def deliver(self, msg, system: int, component: int = 1) -> None:
        mav = self._mav.setdefault((system, component),
                                   mavlink2.MAVLink(None, srcSystem=system, srcComponent=component))
        parsed = mavlink2.MAVLink(None).parse_buffer(bytes(msg.pack(mav)))[0]
        mav.seq = (mav.seq + 1) % 256
        self.companion.handle(Received(parsed, self.t, "vehicle"))


def test_a_flood_of_positions_from_the_autopilot_does_not_make_the_law_step_faster(copter_config):  # noqa: F811
    world = _Sequenced(copter_config)
    extra = {"n": 0}

    def flood(w):
        if w.t > 10.0:
            for k in range(1, 10):  # nine more positions between two real ones, each with its own stamp
                w.t += 0.005 * k / 10.0
                w.deliver(w.position_message(w.x, w.y, w.gamma, w.v), 1)
                w.t -= 0.005 * k / 10.0
                extra["n"] += 1

    world.run(40.0, on_step=flood)
    steps = [r[0] for r in world.steps.rows if r[0] > 15.0]
    rate = (len(steps) - 1) / (steps[-1] - steps[0])
    assert extra["n"] > 4000 and 18.0 <= rate <= 20.0 * 1.1, rate
    late = [abs(r[11]) for r in world.steps.rows if r[0] > 30.0]
    assert max(late) < 1.5


def test_jumping_vehicle_fixes_are_rejected_counted_and_the_engagement_holds(copter_config):  # noqa: F811
    world = _Sequenced(copter_config)

    def jump(w):
        if w.t > 20.0:
            w.t += 0.025
            w.deliver(w.position_message(w.x + 10_000.0, w.y, w.gamma, w.v), 1)
            w.t -= 0.025

    world.run(50.0, on_step=jump)
    counts = world.companion.counts()
    assert counts["fix"] > 500
    late = [r for r in world.steps.rows if r[0] > 30.0]
    assert late and max(abs(r[11]) for r in late) < 1.0 and max(abs(r[1]) for r in late) < 200.0
    assert any("implausible vehicle fix" in text for text in world.statustexts())
    assert "fix" in world.companion.status_line(50.0)


def test_a_late_guided_heartbeat_does_not_turn_the_startup_drop_into_the_pilot(copter_config):  # noqa: F811
    world = _Sequenced(copter_config)
    world.run(3.0)
    assert world.companion.engagement.state == "engaged"
    mav = world._mav[(1, 1)]
    late = mavlink2.MAVLink_heartbeat_message(2, 3, world.base_mode, 4, 4, 3)
    late_frame = bytes(late.pack(mav))     # packed now (GUIDED), delivered after the drop
    mav.seq = (mav.seq + 1) % 256
    world.mode = 0                         # ArduCopter drops to STABILIZE
    world.run(3.2)
    world.companion.handle(Received(mavlink2.MAVLink(None).parse_buffer(late_frame)[0], world.t, "vehicle"))
    world.run(12.0)
    assert world.companion.counts()["hb"] >= 1
    assert world.companion.engagement.state == "engaged" and world.mode == 4
    assert not any("pilot selected" in text for text in world.statustexts())


def test_interval_requests_are_sent_one_at_a_time(copter_config):  # noqa: F811
    world = _Sequenced(copter_config)
    world.run(5.0)
    requests = [(t, int(m.param1)) for t, m in world.sent
                if m.get_type() == "COMMAND_LONG" and m.command == mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL]
    # World never ACKs SET_MESSAGE_INTERVAL: the position request is retried, alone, once a second
    assert [mid for _, mid in requests[:4]] == [33, 33, 33, 33]
    assert all(b - a >= 0.99 for (a, _), (b, _) in zip(requests, requests[1:], strict=False))


def test_after_the_vehicle_clock_goes_back_guidance_and_named_values_recover(copter_config):  # noqa: F811
    published = []
    world = _Sequenced(copter_config, observers=[NamedValuePublisher(published.append, named_value_hz=2.0)])
    world.run(40.0)
    before = len(published)
    assert before > 0
    world.t = 0.0  # the autopilot rebooted: time_boot_ms starts again
    world.run(30.0)
    assert any("vehicle time went back" in text for text in world.statustexts())
    late = [r for r in world.steps.rows if 20.0 < r[0] < 30.0]
    assert late, "no guidance step after the clock went back"
    assert len(published) > before + 4 * 15


def test_enclose_run_refuses_a_key_file_others_can_read_in_one_line(tmp_path, capsys):
    from enclose.cli import main
    from sim.link_faults import config_with_link_keys
    from sim.loopback import ROOT

    _write(tmp_path / "open.key", KEY, 0o644)
    config = config_with_link_keys(ROOT / "configs" / "companion" / "fake-arducopter.toml",
                                   tmp_path / "c.toml", signing_key_file="open.key")
    rc = main(["run", config, "--connect", "udpin:127.0.0.1:9", "--no-record", "--wall-seconds", "1"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1
    assert "signing_key_file" in err[0] and str(tmp_path / "open.key") in err[0] and "chmod 600" in err[0]


def test_the_target_is_locked_to_its_first_source(copter_config):  # noqa: F811
    world = _Sequenced(copter_config)
    world.run(20.0)
    before = len(world.steps.rows)
    for _ in range(20):  # the target's system id from another component, 500 m away
        world.deliver(world.position_message(world.tx + 500.0, world.ty, world.tgamma, world.tv, 10.0), 2, 7)
    world.run(25.0)
    assert world.companion.counts()["tgt"] == 20
    assert any("locked to system 2 component 1" in text for text in world.statustexts())
    assert max(r[9] for r in world.steps.rows[before:]) < 60.0  # range: the impostor was never used


def test_a_low_position_rate_is_reported_and_flagged(copter_config):  # noqa: F811
    world = _Sequenced(copter_config)
    world.run(20.0, period_s=0.1)  # 10 Hz against the 20 Hz requested; the requests are never ACKed
    texts = world.statustexts()
    assert any("not acknowledged after 10 requests" in text for text in texts)
    assert any("position rate 10.0 Hz, below 70 % of the 20 Hz requested" in text for text in texts)
    assert "RATE LOW" in world.companion.status_line(20.0)
