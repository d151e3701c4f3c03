"""The small PX4-style parameter set a sim vehicle serves over the PARAM protocol.

Values are float32 on the wire. INT32 parameters use PX4's bytewise encoding (the int's
four bytes reinterpreted as the float field), which is what MAVSDK expects from a PX4
autopilot and what AUTOPILOT_VERSION advertises (PARAM_ENCODE_BYTEWISE).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from droneswarm.mavlink.enums import MAV_PARAM_TYPE_INT32, MAV_PARAM_TYPE_REAL32


@dataclass
class Param:
    name: str
    value: float
    type: int = MAV_PARAM_TYPE_REAL32
    min_value: float = 0.0
    max_value: float = 1e6


def encode_value(p: Param) -> float:
    """The float field of PARAM_VALUE for p."""
    if p.type == MAV_PARAM_TYPE_INT32:
        return float(struct.unpack("<f", struct.pack("<i", int(p.value)))[0])
    return float(p.value)


def decode_value(wire: float, ptype: int) -> float:
    """PARAM_SET's float field -> the parameter value."""
    if ptype == MAV_PARAM_TYPE_INT32:
        return float(struct.unpack("<i", struct.pack("<f", wire))[0])
    return float(wire)


class ParamTable:
    """Ordered parameters: index and name lookup."""

    def __init__(self, sysid: int, cruise_speed_mps: float, max_speed_mps: float) -> None:
        items = [
            Param("MAV_SYS_ID", sysid, MAV_PARAM_TYPE_INT32, 1, 250),
            Param("MIS_TAKEOFF_ALT", 10.0, min_value=1.0, max_value=500.0),
            Param("MPC_XY_CRUISE", cruise_speed_mps, min_value=0.5, max_value=max_speed_mps),
            Param("MPC_XY_VEL_MAX", max_speed_mps, min_value=0.5, max_value=max_speed_mps),
            Param("MPC_LAND_SPEED", 0.7, min_value=0.2, max_value=3.0),
            Param("NAV_ACC_RAD", 2.0, min_value=0.05, max_value=200.0),
            Param("RTL_RETURN_ALT", 30.0, min_value=0.0, max_value=500.0),
            Param("COM_DISARM_LAND", 2.0, min_value=0.0, max_value=60.0),
        ]
        self._items = items
        self._by_name = {p.name: i for i, p in enumerate(items)}

    def __len__(self) -> int:
        return len(self._items)

    def index(self, name: str) -> int | None:
        return self._by_name.get(name)

    def at(self, index: int) -> Param:
        return self._items[index]

    def get(self, name: str) -> float:
        return self._items[self._by_name[name]].value

    def set(self, name: str, value: float) -> Param | None:
        """Set a parameter (clamped to its range, as PARAM_VALUE then reports); None if unknown."""
        i = self._by_name.get(name)
        if i is None:
            return None
        p = self._items[i]
        v = min(max(float(value), p.min_value), p.max_value)  # out of range: clamped
        p.value = float(int(v)) if p.type == MAV_PARAM_TYPE_INT32 else v
        return p
