"""Protocol result codes (MAV_RESULT, MAV_MISSION_RESULT) as IntEnums, plus a TIMEOUT marker.

Why IntEnums: errors carry the vehicle's answer so callers branch on it
(`except CommandError as e: if e.result == CommandResult.DENIED`); an IntEnum compares
equal to the raw protocol int as well. TIMEOUT (-1) is not a protocol value: it marks
"the vehicle never answered".
"""

from __future__ import annotations

from enum import IntEnum

from droneswarm.mavlink.dialect import load_dialect


class CommandResult(IntEnum):
    TIMEOUT = -1
    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4
    IN_PROGRESS = 5
    CANCELLED = 6
    COMMAND_LONG_ONLY = 7
    COMMAND_INT_ONLY = 8
    COMMAND_UNSUPPORTED_MAV_FRAME = 9

    @classmethod
    def coerce(cls, value: int) -> CommandResult | int:
        try:
            return cls(value)
        except ValueError:
            return value


class MissionResult(IntEnum):
    TIMEOUT = -1
    ACCEPTED = 0
    ERROR = 1
    UNSUPPORTED_FRAME = 2
    UNSUPPORTED = 3
    NO_SPACE = 4
    INVALID = 5
    INVALID_PARAM1 = 6
    INVALID_PARAM2 = 7
    INVALID_PARAM3 = 8
    INVALID_PARAM4 = 9
    INVALID_PARAM5_X = 10
    INVALID_PARAM6_Y = 11
    INVALID_PARAM7 = 12
    INVALID_SEQUENCE = 13
    DENIED = 14
    OPERATION_CANCELLED = 15

    @classmethod
    def coerce(cls, value: int) -> MissionResult | int:
        try:
            return cls(value)
        except ValueError:
            return value


def command_name(command: int) -> str:
    """MAV_CMD id -> its name from the dialect ("MAV_CMD_COMPONENT_ARM_DISARM"), or "MAV_CMD n"."""
    entry = load_dialect().enums.get("MAV_CMD", {}).get(command)
    return entry.name if entry is not None else f"MAV_CMD {command}"
