"""Fuzzing (hypothesis): hostile MAVLink input through the companion's real decode and handling, and hostile
configuration files through the loader.

Input path (:mod:`sim.fuzz`): an engaged companion behind a real link gets random datagrams and valid
frames of every type it reads with arbitrary payloads (checksums correct, so the payload reaches the
decoders), interleaved with valid traffic. Nothing may escape ``Companion.handle``, every message it
sends must have finite fields and every setpoint must be within the configuration's limits, and the law
must still be flying after the valid traffic resumes. Configuration: random TOML-ish text and valid
configurations with one value replaced, removed or added may only ever raise ``ConfigError``.

Run briefly here (a few seconds); ``python benchmarks/fuzz_inputs.py --frames 1000000`` runs the input
path at length.
"""

from __future__ import annotations

import copy
import math
import random
import tomllib
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from companion.companion_config import load_companion_config, parse_companion_config
from companion.config import ConfigError, Table, read_toml
from companion.mavlink import units
from sim.fuzz import FUZZ_TYPES, FuzzRig, mutate, reframe, sample_frames

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = sorted((ROOT / "configs" / "companion").glob("fake-*.toml"))
SEEDS = sample_frames()
IDS = st.sampled_from([(1, 1), (2, 1), (1, 191), (7, 1), (255, 190)])
FUZZ = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _engaged_rig(profile: str = "arducopter", form: str | None = None) -> FuzzRig:
    rig = FuzzRig(load_companion_config(ROOT / "configs" / "companion" / f"fake-{profile}.toml"),
                  target_form=form)
    rig.drive(40)
    assert rig.companion.engagement.commanding and rig.check.setpoints > 20
    return rig


def _still_flies(rig: FuzzRig) -> None:
    """After the hostile input, valid traffic brings the law back (setpoints flow again)."""
    before = rig.check.setpoints
    rig.drive(60)
    assert rig.check.setpoints > before, "the companion stopped commanding after the fuzz input"


RIGS = st.sampled_from([("arducopter", None), ("arduplane", None), ("px4", None), ("px4", "adsb"),
                        ("arducopter", "follow_target")])


@FUZZ
@given(rig_kind=RIGS, datagrams=st.lists(st.binary(min_size=1, max_size=300), min_size=1, max_size=30))
def test_random_datagrams_never_raise_nor_produce_a_bad_setpoint(rig_kind, datagrams):
    rig = _engaged_rig(*rig_kind)
    for i, data in enumerate(datagrams):
        rig.feed(data)
        if i % 3 == 2:
            rig.drive(1)
    _still_flies(rig)


@FUZZ
@given(rig_kind=RIGS, frames=st.lists(
    st.tuples(st.sampled_from(FUZZ_TYPES), st.binary(max_size=64), IDS), min_size=1, max_size=30))
def test_valid_frames_with_any_payload_never_raise_nor_produce_a_bad_setpoint(rig_kind, frames):
    rig = _engaged_rig(*rig_kind)
    for i, (kind, payload, ids) in enumerate(frames):
        rig.feed(reframe(SEEDS[kind], payload, ids=ids, seq=i))
        rig.drive(1)
    _still_flies(rig)


@FUZZ
@given(rig_kind=RIGS, seed=st.integers(0, 2**32 - 1), count=st.integers(1, 200))
def test_mutated_frames_of_every_type_never_raise_nor_produce_a_bad_setpoint(rig_kind, seed, count):
    rig = _engaged_rig(*rig_kind)
    rng = random.Random(seed)
    seeds = list(SEEDS.values())
    for i in range(count):
        rig.feed(mutate(rng.choice(seeds), rng))
        if i % 4 == 3:
            rig.drive(1)
    _still_flies(rig)


def test_the_mutation_seeds_cover_every_type_the_companion_reads():
    from companion.replay import REPLAY_TYPES

    read = {"GLOBAL_POSITION_INT", "HEARTBEAT", "COMMAND_ACK", "HOME_POSITION", "FOLLOW_TARGET",
            "ADSB_VEHICLE"}
    assert read <= set(FUZZ_TYPES) and read <= REPLAY_TYPES
    timed = {t for t in FUZZ_TYPES if t in REPLAY_TYPES}
    assert {"ATTITUDE", "POSITION_TARGET_LOCAL_NED", "NAMED_VALUE_FLOAT", "LOCAL_POSITION_NED"} <= timed
    parser = __import__("pymavlink.dialects.v20.ardupilotmega", fromlist=["MAVLink"]).MAVLink(None)
    for kind, frame in SEEDS.items():
        (msg,) = parser.parse_buffer(frame)
        assert msg.get_type() == kind
        (again,) = parser.parse_buffer(reframe(frame, seq=9, ids=(2, 1)))
        assert again.get_type() == kind and again.get_srcSystem() == 2


def test_a_position_with_an_absurd_velocity_never_becomes_a_fast_hold_setpoint():
    """PX4's pre-OFFBOARD velocity hold copies the measured velocity, never faster than the set speed;
    a fix reporting an impossible speed is rejected and counted, not flown."""
    rig = FuzzRig(load_companion_config(ROOT / "configs" / "companion" / "fake-px4.toml"))
    rig.mode = 3 << 16  # POSCTL: the companion streams the hold before it asks for OFFBOARD
    rig.drive(10)
    assert rig.companion.engagement.state == "prestream"

    def fix_at(t_ms: int, vx_cm_s: int, vy_cm_s: int) -> bytes:
        # Where drive() would put the vehicle (a plausible position), with the given velocity.
        t, w = t_ms / 1000.0, 8.0 / 35.0
        geo = rig._frame.to_geodetic(35.0 * math.cos(w * t), 0.5 * t + 35.0 * math.sin(w * t), 20.0)
        return bytes(rig._vehicle.global_position_int_encode(
            t_ms, units.deg_to_deg_e7(geo.lat_deg), units.deg_to_deg_e7(geo.lon_deg), 604_000, 20_000,
            vx_cm_s, vy_cm_s, 0, 9000).pack(rig._vehicle))

    rig.check.sent.clear()
    rejected = rig.companion.counts()["fix"]
    rig.feed(fix_at(rig._t_ms + 50, 32767, -32768))  # 463 m/s: not a multicopter
    assert rig.companion.counts()["fix"] == rejected + 1
    assert not [m for m in rig.check.sent if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]

    rig.check.sent.clear()
    rig.feed(fix_at(rig._t_ms + 100, 1414, -1414))  # 20 m/s: plausible, faster than the set 8 m/s
    (hold,) = [m for m in rig.check.sent if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
    assert hold.time_boot_ms == rig._t_ms + 100
    assert math.hypot(hold.vx, hold.vy) == pytest.approx(8.0)  # the direction kept, the speed bounded
    assert math.atan2(hold.vy, hold.vx) == pytest.approx(math.atan2(-1414, 1414))


# ----------------------------------------------------------------------------------------------------
# The configuration loader
# ----------------------------------------------------------------------------------------------------

VALID = {p.name: tomllib.loads(p.read_text()) for p in CONFIGS}

VALUES = st.one_of(
    st.none(), st.booleans(), st.integers(), st.integers(-(2**70), 2**70),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0, -1, 1e-300, 1e300, 1e308, 256, 2**63]),
    st.text(max_size=20), st.sampled_from(["../../x", "/etc", "%Y/../../x", "udpout:no-such-host.invalid:1",
                                           "tcp:127.0.0.1:0", "", "heading", "adsb", "px4"]),
    st.lists(st.one_of(st.integers(), st.floats(), st.text(max_size=5)), max_size=4),
    st.dictionaries(st.text(max_size=8), st.integers(), max_size=3),
)


def _paths(data, prefix=()):
    for key, value in data.items():
        yield (*prefix, key)
        if isinstance(value, dict):
            yield from _paths(value, (*prefix, key))


@pytest.mark.slow
@settings(max_examples=150, deadline=None)
@given(name=st.sampled_from(sorted(VALID)), pick=st.integers(0, 10_000), value=VALUES,
       action=st.sampled_from(["replace", "delete", "add"]))
def test_a_valid_config_with_one_value_changed_loads_or_is_a_config_error(name, pick, value, action):
    data = copy.deepcopy(VALID[name])
    paths = list(_paths(data))
    path = paths[pick % len(paths)]
    parent = data
    for key in path[:-1]:
        parent = parent[key]
    if action == "replace":
        parent[path[-1]] = value
    elif action == "delete":
        del parent[path[-1]]
    else:
        parent[f"{path[-1]}_x"] = value
    try:
        config = parse_companion_config(Table(data, name), "fuzz")
    except ConfigError as exc:
        assert str(exc) and "\n" not in str(exc)
        return
    assert 1.0 <= config.reference.minimum_m and math.isfinite(config.vehicle.speed_m_s)


TOMLISH = st.lists(st.one_of(
    st.sampled_from(["[link]", "[vehicle]", "[reference]", "[law]", "[log]", "[[terms]]", "[target]",
                     "[stale]",
                     "constant_m = 35.0", "q = [1, 2]", "terms = [{ omega_rad_s = 1.0, sin_m = 1e9 }]",
                     'folder = "../x"', "limit_s = 0.001", "position_rate_hz = 1e9", "a.b.c = 1",
                     'connect = "serial:/dev/null"', "x = 1979-05-27T07:32:00Z", "y = inf", "z = nan",
                     "w = 0x7fffffffffffffff", '"\\u0000" = 1', "[reference.terms]", "= =", "[[law]]"]),
    st.text(max_size=30)), max_size=12)


@pytest.fixture(scope="module")
def config_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("fuzz-configs")


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(lines=TOMLISH, raw=st.binary(max_size=40))
def test_random_tomlish_text_is_a_config_or_a_config_error(config_dir, lines, raw):
    path = config_dir / "fuzz.toml"
    path.write_bytes("\n".join(lines).encode("utf-8", "surrogatepass") + b"\n" + raw)
    try:
        load_companion_config(path)
    except ConfigError as exc:
        assert str(exc) and "\n" not in str(exc).strip("\n")
    try:
        read_toml(path)
    except ConfigError:
        pass
