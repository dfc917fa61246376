"""The generated decoder against pymavlink's own decoding, on every message type of the recorded logs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.tlog import BY_PYMAVLINK, GENERATED, scan_tlog
from companion.tlog.decode import same_message

DATA = Path(__file__).resolve().parent / "data"
LOGS = sorted(DATA.rglob("*.tlog"))


def test_the_recorded_logs_are_found_with_the_types_they_hold():
    assert {p.parent.name for p in LOGS} >= {"golden", "arducopter", "arduplane", "px4"}
    types = set()
    for path in LOGS:
        index = scan_tlog(path)
        types |= set(index.msgid[index.known].tolist())
    assert len(types) == 16  # the golden log's 14, PARAM_VALUE and COMMAND_INT of the SITL logs


@pytest.mark.parametrize("path", LOGS, ids=lambda p: p.parent.name)
def test_every_message_type_in_a_recorded_log_decodes_as_pymavlink_decodes_it(path):
    index = scan_tlog(path)
    ids = sorted(set(index.msgid[index.known].tolist()))
    assert len(ids) >= 2
    parser = mavlink.MAVLink(None)
    for msgid in ids:
        rows = np.flatnonzero(index.msgid == msgid)
        assert GENERATED[msgid].vectorised, f"{mavlink.mavlink_map[msgid].msgname} fell back to pymavlink"
        ours = GENERATED[msgid].decode(index, rows)
        theirs = BY_PYMAVLINK[msgid].decode(index, rows)
        assert len(ours) == len(theirs) == len(rows)
        for a, b, i in zip(ours, theirs, rows.tolist()):
            assert a.timestamp_us == b.timestamp_us == int(index.timestamp_us[i])
            # field by field, in order, floats bit for bit, header included
            assert same_message(a.message, b.message), (a.message, b.message)
            assert same_message(a.message, parser.decode(bytearray(index.frame(i))))
            for name in a.message.get_fieldnames():
                assert repr(getattr(a.message, name)) == repr(getattr(b.message, name))


def test_same_message_tells_a_differing_field():
    a = mavlink.MAVLink_heartbeat_message(2, 3, 217, 4, 4, 3)
    b = mavlink.MAVLink_heartbeat_message(2, 3, 217, 5, 4, 3)
    c = mavlink.MAVLink_attitude_message(1, 0.0, 0.1, 0.2, 0.0, 0.0, 0.0)
    d = mavlink.MAVLink_attitude_message(1, -0.0, 0.1, 0.2, 0.0, 0.0, 0.0)
    assert same_message(a, mavlink.MAVLink_heartbeat_message(2, 3, 217, 4, 4, 3))
    assert not same_message(a, b) and not same_message(c, d)  # -0.0 is not 0.0 bit for bit
