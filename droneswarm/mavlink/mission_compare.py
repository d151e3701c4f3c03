"""Does a mission item read back from a vehicle match the one uploaded, as that vehicle
stores it?

PX4 (and the sitl fleet) keep what they are sent, up to float32 rounding
(`MissionItemInt.same_as`). ArduPilot converts each item into its own packed storage
(AP_Mission::mavlink_int_to_mission_cmd) and back, which, measured against ArduCopter
SITL (master, 2025-07), does this:
- frames lose the _INT suffix (6 -> 3, 5 -> 0, 11 -> 10); items without a position
  (RTL, DO_CHANGE_SPEED, ...) read back in frame 0 with x = y = z = 0;
- lat / lon are int32 degE7, kept exactly; altitude is int32 centimetres, truncated
  (12.345 -> 12.34), so z matches within 1 cm;
- parameters are kept per command: NAV_WAYPOINT keeps its hold time in whole seconds
  (2.5 -> 2) and drops acceptance radius, pass radius and yaw; NAV_TAKEOFF and
  NAV_LAND drop theirs (NaN yaw reads back 0); LOITER_* keep whole seconds / turns and
  only the sign of the radius (5 -> 1); DO_CHANGE_SPEED keeps its floats.
`first_difference` applies those rules for ArduPilot profiles, so a read-back passes
exactly when the vehicle holds what it was meant to, and names the first field that is
not.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from types import MappingProxyType
from typing import Literal

from droneswarm.mavlink import enums as E
from droneswarm.mavlink.mission_items import MissionItemInt
from droneswarm.mavlink.profiles import AutopilotProfile

Rule = Literal["f", "int", "sign", "drop"]  # float32, truncated int, sign of, not stored
_FFFF: tuple[Rule, Rule, Rule, Rule] = ("f", "f", "f", "f")

_INT_FRAMES = MappingProxyType(
    {
        E.MAV_FRAME_GLOBAL_INT: E.MAV_FRAME_GLOBAL,
        E.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: E.MAV_FRAME_GLOBAL_RELATIVE_ALT,
        E.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT: E.MAV_FRAME_GLOBAL_TERRAIN_ALT,
    }
)
_POSITIONAL = frozenset({16, 17, 18, 19, 21, 22, 31, 82, 84, 85})  # NAV_* with a position
ARDUPILOT_PARAMS: Mapping[int, tuple[Rule, Rule, Rule, Rule]] = MappingProxyType(
    {
        E.MAV_CMD_NAV_WAYPOINT: ("int", "drop", "drop", "drop"),
        E.MAV_CMD_NAV_LOITER_UNLIM: ("drop", "drop", "sign", "drop"),
        18: ("int", "drop", "sign", "drop"),  # NAV_LOITER_TURNS
        E.MAV_CMD_NAV_LOITER_TIME: ("int", "drop", "sign", "drop"),
        E.MAV_CMD_NAV_RETURN_TO_LAUNCH: ("drop", "drop", "drop", "drop"),
        E.MAV_CMD_NAV_LAND: ("drop", "drop", "drop", "drop"),
        E.MAV_CMD_NAV_TAKEOFF: ("drop", "drop", "drop", "drop"),
        E.MAV_CMD_DO_CHANGE_SPEED: ("f", "f", "f", "drop"),
    }
)
ALT_TOLERANCE_M = 0.01 + 1e-4  # centimetre truncation, then float32
_F32_REL = 1e-6


def _f32_equal(a: float, b: float) -> bool:
    if math.isnan(a) or math.isnan(b):
        return math.isnan(a) and math.isnan(b)
    return abs(a - b) <= _F32_REL * max(1.0, abs(a))


def _param_ok(rule: Rule, sent: float, got: float) -> bool:
    if rule == "drop":  # not stored: reads back 0 (or, on other firmware, as sent)
        return got == 0.0 or _f32_equal(sent, got)
    if math.isnan(sent):
        return got == 0.0 or math.isnan(got)
    if rule == "int":
        return got == float(math.trunc(sent)) or _f32_equal(sent, got)
    if rule == "sign":
        return got == (-1.0 if sent < 0 else 1.0) or _f32_equal(sent, got)
    return _f32_equal(sent, got)


def _ardupilot_difference(sent: MissionItemInt, got: MissionItemInt) -> str | None:
    if (sent.command, sent.autocontinue, sent.mission_type) != (
        got.command, got.autocontinue, got.mission_type
    ):  # fmt: skip
        return "command / autocontinue / mission_type"
    positional = sent.command in _POSITIONAL
    frame = _INT_FRAMES.get(sent.frame, sent.frame)
    frames_ok = {sent.frame, frame} | (set() if positional else {E.MAV_FRAME_GLOBAL})
    if got.frame not in frames_ok:
        return f"frame (expected one of {sorted(frames_ok)})"
    zero_ok = not positional  # no position stored: x = y = z = 0 on read back
    if (got.x, got.y) != (sent.x, sent.y) and not (zero_ok and got.x == got.y == 0):
        return "x / y"
    if abs(got.z - sent.z) > ALT_TOLERANCE_M and not (zero_ok and got.z == 0.0):
        return f"z (tolerance {ALT_TOLERANCE_M} m)"
    rules = ARDUPILOT_PARAMS.get(sent.command, _FFFF)
    sent_p = (sent.param1, sent.param2, sent.param3, sent.param4)
    got_p = (got.param1, got.param2, got.param3, got.param4)
    for k, (rule, a, b) in enumerate(zip(rules, sent_p, got_p, strict=True), start=1):
        if not _param_ok(rule, a, b):
            return f"param{k} ({rule})"
    return None


def first_difference(
    sent: MissionItemInt, got: MissionItemInt, profile: AutopilotProfile
) -> str | None:
    """None if `got` is `sent` as `profile`'s firmware stores it, else the field that differs."""
    if profile.family == "ardupilot":
        return _ardupilot_difference(sent, got)
    return None if sent.same_as(got) else "fields (float32 tolerance)"
