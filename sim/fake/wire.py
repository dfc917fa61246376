"""The fake autopilot's own MAVLink numbers, and what its core hands to the shell to send.

These are defined here from the MAVLink XML (common.xml, ardupilotmega.xml), not imported from the
companion: the fake is the independent side of every end-to-end test, so a wrong number on the
companion's side must meet a right one here (docs/fake-autopilot.md, "What the fake shares with the
companion"). pymavlink's generated dialect supplies the field layout and the enum names.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

__all__ = [
    "mavlink",
    "ENCODER",
    "VEHICLE",
    "TARGET",
    "RAW",
    "Outgoing",
]

VEHICLE_SYSID = 1
VEHICLE_COMPID = 1  # MAV_COMP_ID_AUTOPILOT1
TARGET_SYSID = 2
TARGET_COMPID = 1

# MAV_RESULT (MAVLink common.xml)
ACCEPTED = mavlink.MAV_RESULT_ACCEPTED  # 0
TEMPORARILY_REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED  # 1
DENIED = mavlink.MAV_RESULT_DENIED  # 2
UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED  # 3
FAILED = mavlink.MAV_RESULT_FAILED  # 4

# MAV_MODE_FLAG (common.xml)
F_CUSTOM = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED  # 1
F_AUTO = mavlink.MAV_MODE_FLAG_AUTO_ENABLED  # 4
F_GUIDED = mavlink.MAV_MODE_FLAG_GUIDED_ENABLED  # 8
F_STABILIZE = mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED  # 16
F_MANUAL = mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED  # 64
F_ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED  # 128

# POSITION_TARGET_TYPEMASK bits (common.xml)
TM_POS = 1 | 2 | 4
TM_VEL = 8 | 16 | 32
TM_ACC = 64 | 128 | 256
TM_FORCE = 512
TM_YAW = 1024
TM_YAW_RATE = 2048

# Force-disarm magic number of MAV_CMD_COMPONENT_ARM_DISARM param2 (common.xml)
FORCE_DISARM_MAGIC = 21196

# Messages the fake can stream, by MAVLink message id.
MSG_HEARTBEAT = 0
MSG_SYS_STATUS = 1
MSG_GPS_RAW_INT = 24
MSG_ATTITUDE = 30
MSG_LOCAL_POSITION_NED = 32
MSG_GLOBAL_POSITION_INT = 33
MSG_AUTOPILOT_VERSION = 148
MSG_EKF_STATUS_REPORT = 193
MSG_HOME_POSITION = 242
MSG_EXTENDED_SYS_STATE = 245

# Builds message objects; packing (sequence numbers, system ids, signing) is the shell's per link and
# sender. pymavlink's *_encode methods only construct the message, so one instance serves every caller.
ENCODER = mavlink.MAVLink(None, srcSystem=VEHICLE_SYSID, srcComponent=VEHICLE_COMPID)

# Who sends an outgoing message: the vehicle (system 1), the simulated target (system 2), or the bytes
# of a frame forwarded unchanged from another link.
VEHICLE = "vehicle"
TARGET = "target"
RAW = "raw"


@dataclass(frozen=True, slots=True)
class Outgoing:
    """One message for the link with index ``link``, sent as ``sender`` (:data:`VEHICLE`, :data:`TARGET`)
    or, for :data:`RAW`, ``message`` is the frame's bytes.

    ``position``: a vehicle position of the telemetry stream, the one lockstep pacing waits on.
    """

    link: int
    sender: str
    message: Any
    position: bool = False
