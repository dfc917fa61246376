"""End to end on a faulty, hostile UDP link: the fake ArduCopter -> FaultyProxy -> `enclose run`.

Each run flies the ArduCopter maneuvering scenario for 60 s of simulated time at 10x through
:class:`sim.link_faults.FaultyProxy` (seeded loss, duplication, reordering, forged positions) with
:class:`sim.link_faults.HostileSender` beside it. Asserted: no frame at all reaches a hostile sender;
the law steps within 10 % of its configured 20 Hz whatever floods in; the drops are counted in the
companion's exit summary; its record replays bit for bit; the engagement converges on the ground truth
within the bounds of the other ArduCopter end-to-end tests; with signing on both links it converges, and
with the wrong key the companion sends no setpoint. The runs over more seeds are in
benchmarks/link_probes.py.

The runs on a link that loses nothing hold the fake in lockstep with the companion (``--lockstep``:
simulated time waits for the setpoint answering each position), so a busy host does not change the loop
flown. A lossy or reordering link cannot be flown so (each position left unanswered would cost a lockstep
timeout): those runs are free-running at 10x, held to bounds with a margin over their measured spread.
"""

from __future__ import annotations

import socket
from pathlib import Path

import pytest

from sim.link_faults import Faults, config_with_link_keys, run_probe, write_key
from sim.loopback import ROOT, free_port

DURATION_S = 60.0  # the RMS window is t >= 20 s: a shorter run would be mostly the end of the approach
RATE_HZ = 20.0  # [link] position_rate_hz of configs/companion/fake-arducopter.toml
SETTLE_S, RMS_M = 40.0, 1.0  # the ArduCopter bounds of test_e2e_engagement.py
KEY, UNKNOWN_KEY = bytes(range(1, 33)), bytes(range(101, 133))
CONFIG = ROOT / "configs" / "companion" / "fake-arducopter.toml"


def _replayed_bit_for_bit(r: dict) -> None:
    rp = r["replay"]
    assert rp is not None and rp["setpoints_recorded"] == r["setpoints"] == rp["setpoints_matched"], rp
    assert rp["setpoints_recorded"] == 0 or rp["max_setpoint_rel_diff"] <= 1e-9, rp


def _converged(r: dict, settle_s: float = SETTLE_S) -> None:
    _replayed_bit_for_bit(r)
    rep = r["report"]
    assert rep.get("settle_time_s") is not None and rep["settle_time_s"] <= settle_s, rep
    assert rep["rho_rms_m"] <= RMS_M, rep


def _law_rate_within_10_percent(r: dict) -> None:
    rate = r["law_rate"]
    assert rate["max_1s_hz"] <= 1.1 * RATE_HZ, rate
    assert rate["mean_hz"] <= 1.1 * RATE_HZ, rate


def _signed(tmp: Path, companion_key: bytes, fake_key: bytes) -> dict:
    target_port = free_port(socket.SOCK_DGRAM)
    key = write_key(tmp / "companion.key", companion_key)
    path = config_with_link_keys(CONFIG, tmp / "signed.toml", signing_key_file=key,
                                 target_signing_key_file=key, target_connect=f"udpin:127.0.0.1:{target_port}")
    Path(path).write_text(Path(path).read_text().replace('link = "any"', 'link = "target"'))
    return {"companion_config": path, "fake_key": write_key(tmp / "fake.key", fake_key),
            "fake_listen_extra": (f"udpout:127.0.0.1:{target_port}",)}


@pytest.mark.paced  # hostile or forged traffic keeps the lockstep capped
def test_impostors_and_garbage_get_nothing_and_do_not_disturb_the_engagement(tmp_path):
    hostile = ({"kind": "autopilot", "offset_m": 283.0, "rate_hz": 100.0},
               {"kind": "target", "system_id": 2, "offset_m": 500.0, "rate_hz": 50.0},
               {"kind": "garbage", "rate_hz": 500.0})
    r = run_probe(tmp_path, hostile=hostile, duration_s=DURATION_S, lockstep=True)
    for h in r["hostile"]:
        assert h["sent"] > 100, h
        assert h["received"] == {}, h  # not one frame: setpoints go only to the pinned autopilot
    counts = r["counts"]
    assert counts["impostor"] > 100 and counts["junk"] > 100, counts
    assert "claims system 1 component 1" in r["events"] and "claims system 2 component 1" in r["events"]
    assert r["setpoints"] > 0
    _law_rate_within_10_percent(r)
    _converged(r)


@pytest.mark.paced  # hostile or forged traffic keeps the lockstep capped
def test_forged_jumps_and_a_position_flood_are_rejected_or_paced(tmp_path):
    r = run_probe(tmp_path, faults=Faults(jump_m=10_000.0, flood=9, seed=3), duration_s=DURATION_S,
                  lockstep=True)
    assert r["proxy"]["forged"] > 1000
    assert r["counts"]["fix"] > 300, r["counts"]
    assert "implausible vehicle fix rejected" in r["events"]
    _law_rate_within_10_percent(r)
    _converged(r)


@pytest.mark.paced  # free-running at 10x
@pytest.mark.parametrize("faults", [Faults(loss=0.2, seed=1), Faults(duplicate=0.3, reorder=0.3, seed=1)],
                         ids=["loss20", "dup30-reorder30"])
def test_a_lossy_or_duplicating_link_still_converges(tmp_path, faults):
    r = run_probe(tmp_path, faults=faults, duration_s=DURATION_S)
    assert "pilot selected" not in r["events"]
    _law_rate_within_10_percent(r)
    # Measured at 10x (benchmarks/link_probes.py --seeds 5, docs/companion.md): 20 % loss settles in
    # 17.0-25.0 s and 30 % duplication + reordering in 16.5-17.5 s, against 16-17 s on a clean link: the
    # 40 s of the other ArduCopter end-to-end tests is 1.6 times the worst, for a loaded host.
    _converged(r)


def test_signing_on_both_links_converges_and_the_wrong_key_sends_nothing(tmp_path):
    good = run_probe(tmp_path / "good", duration_s=DURATION_S, lockstep=True, **_signed(tmp_path, KEY, KEY))
    assert "vehicle link signed, target link signed" in good["events"]
    assert good["counts"]["unsigned"] == good["counts"]["badsig"] == 0
    # The target on a link of its own is stamped against a vehicle clock that arrives through the proxy:
    # the bounds of the separate-target test of test_e2e_engagement.py (truth RMS < 2 m; the companion's
    # own view < 0.5 m after 40 s).
    rep = good["report"]
    assert rep["rho_rms_m"] < 2.0 and good["own_rms_m"] < 0.5, (rep, good["own_rms_m"])
    _replayed_bit_for_bit(good)

    (tmp_path / "bad").mkdir()
    bad = run_probe(tmp_path / "bad", duration_s=10.0, **_signed(tmp_path / "bad", KEY, UNKNOWN_KEY))
    assert bad["setpoints"] == 0
    assert bad["counts"]["badsig"] > 100, bad["counts"]
    assert "autopilot found" not in bad["events"]
