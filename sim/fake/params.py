"""The parameter protocol of the fake autopilot: PARAM_REQUEST_LIST / READ / SET answered by PARAM_VALUE.

The values are the firmware's (:meth:`sim.fake.firmware.base.Firmware.default_params`); some are live
(ArduCopter's GUID_TIMEOUT, PX4's COM_OF_LOSS_T): PARAM_SET changes what the firmware applies.
"""

from __future__ import annotations

import math
import struct

from sim.fake.wire import ENCODER, mavlink

__all__ = ["Parameters", "PARAM_MESSAGES"]

PARAM_MESSAGES = ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET")


def _name(msg) -> str:
    return msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode(errors="replace")


class Parameters:
    """name -> (value, MAV_PARAM_TYPE), in the order a ground station lists them.

    ``bytewise_int32``: INT32 parameters travel bytewise in the float field
    (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE, PX4); otherwise every value is cast to float.
    """

    def __init__(self, values: dict[str, tuple[float, int]], *, bytewise_int32: bool) -> None:
        self._values = dict(values)
        self.bytewise_int32 = bytewise_int32

    def __contains__(self, name: str) -> bool:
        return name in self._values

    def __iter__(self):
        return iter(self._values)

    def __len__(self) -> int:
        return len(self._values)

    def value(self, name: str) -> float:
        return self._values[name][0]

    def _param_value(self, name: str):
        names = list(self._values)
        value, ptype = self._values[name]
        if self.bytewise_int32 and ptype == mavlink.MAV_PARAM_TYPE_INT32:
            wire = struct.unpack("<f", struct.pack("<i", int(value)))[0]
        else:
            wire = float(value)
        return ENCODER.param_value_encode(name.encode(), wire, ptype, len(names), names.index(name))

    def handle(self, msg) -> list:
        """The PARAM_VALUE messages that answer a PARAM_REQUEST_LIST, PARAM_REQUEST_READ or PARAM_SET."""
        kind = msg.get_type()
        if kind == "PARAM_REQUEST_LIST":
            return [self._param_value(name) for name in self._values]
        if kind == "PARAM_REQUEST_READ":
            names = list(self._values)
            name = _name(msg)
            if msg.param_index >= 0 and msg.param_index < len(names):
                name = names[msg.param_index]
            return [self._param_value(name)] if name in self._values else []
        if kind == "PARAM_SET":
            name = _name(msg)
            if name not in self._values:
                return []
            _, ptype = self._values[name]
            value = msg.param_value
            if self.bytewise_int32 and ptype == mavlink.MAV_PARAM_TYPE_INT32:
                value = struct.unpack("<i", struct.pack("<f", value))[0]
            if math.isfinite(value):
                self._values[name] = (value, ptype)
            return [self._param_value(name)]
        return []
