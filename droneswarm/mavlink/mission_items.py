"""MissionItemInt: one item of the MAVLink mission protocol, as MISSION_ITEM_INT carries it.

This is the boundary between droneswarm.missions (plans in world terms) and the mission
protocol client in droneswarm.mavlink (upload, download, verify). x, y are lat/lon in
degE7 for global frames (or local metres * 1e4 for MAV_FRAME_LOCAL_*), z is metres.
"""

from __future__ import annotations

from dataclasses import dataclass

from droneswarm.mavlink.enums import (  # re-exported: missions/ reads them from here
    MAV_CMD_DO_CHANGE_SPEED as MAV_CMD_DO_CHANGE_SPEED,
)
from droneswarm.mavlink.enums import MAV_CMD_NAV_LAND as MAV_CMD_NAV_LAND
from droneswarm.mavlink.enums import MAV_CMD_NAV_LOITER_TIME as MAV_CMD_NAV_LOITER_TIME
from droneswarm.mavlink.enums import MAV_CMD_NAV_RETURN_TO_LAUNCH as MAV_CMD_NAV_RETURN_TO_LAUNCH
from droneswarm.mavlink.enums import MAV_CMD_NAV_TAKEOFF as MAV_CMD_NAV_TAKEOFF
from droneswarm.mavlink.enums import MAV_CMD_NAV_WAYPOINT as MAV_CMD_NAV_WAYPOINT
from droneswarm.mavlink.enums import MAV_FRAME_GLOBAL as MAV_FRAME_GLOBAL
from droneswarm.mavlink.enums import MAV_FRAME_GLOBAL_RELATIVE_ALT as MAV_FRAME_GLOBAL_RELATIVE_ALT
from droneswarm.mavlink.enums import (
    MAV_FRAME_GLOBAL_RELATIVE_ALT_INT as MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
)
from droneswarm.mavlink.enums import MAV_FRAME_MISSION as MAV_FRAME_MISSION
from droneswarm.mavlink.enums import MAV_MISSION_TYPE_MISSION as MAV_MISSION_TYPE_MISSION


@dataclass(frozen=True, slots=True)
class MissionItemInt:
    seq: int
    frame: int
    command: int
    current: int = 0
    autocontinue: int = 1
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int = 0
    y: int = 0
    z: float = 0.0
    mission_type: int = MAV_MISSION_TYPE_MISSION

    def same_as(self, other: MissionItemInt, tol: float = 1e-3) -> bool:
        """Equal up to float32 rounding of params and z (what a round trip over the wire keeps)."""
        ints = (self.seq, self.frame, self.command, self.x, self.y, self.mission_type)
        oints = (other.seq, other.frame, other.command, other.x, other.y, other.mission_type)
        if ints != oints or self.autocontinue != other.autocontinue:
            return False
        fa = (self.param1, self.param2, self.param3, self.param4, self.z)
        fb = (other.param1, other.param2, other.param3, other.param4, other.z)
        for a, b in zip(fa, fb, strict=True):
            if a != a and b != b:  # both NaN ("unchanged" params)
                continue
            if abs(a - b) > tol * max(1.0, abs(a)):
                return False
        return True
