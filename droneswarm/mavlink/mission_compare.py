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
- each parameter comes back as sent (float32), truncated to an integer, not stored (0),
  as a sign or as a flag, depending on the command: NAV_WAYPOINT keeps its hold time in
  whole seconds (2.5 -> 2) and drops acceptance radius, pass radius and yaw; NAV_TAKEOFF
  drops its params (NaN yaw reads back 0); NAV_LAND keeps a whole abort altitude;
  LOITER_* keep whole seconds / turns, the radius as an integer or its sign, the
  cross-track choice as a flag; DO_CHANGE_SPEED keeps its floats. Those commands are
  checked exactly so (ARDUPILOT_PARAMS); for any other command (DO_*, CONDITION_*, ...)
  each parameter may come back in any of the five ways, and location fields are only
  compared where a position was sent.
`first_difference` applies those rules for ArduPilot profiles and names the first field
that does not match.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from types import MappingProxyType
from typing import Literal

from droneswarm.mavlink import enums as E
from droneswarm.mavlink.mission_items import MissionItemInt
from droneswarm.mavlink.profiles import AutopilotProfile

Outcome = Literal["f", "int", "zero", "sign", "bool"]
# how ArduPilot may give a parameter back: as the float32 sent, truncated to an integer,
# not stored (0), as the sign of the value (-1 / 1) or as a flag (0 / 1)
Rule = frozenset[Outcome]
F: Rule = frozenset({"f"})
INT: Rule = frozenset({"f", "int"})
DROP: Rule = frozenset({"f", "zero"})
RADIUS: Rule = frozenset({"f", "int", "sign"})
FLAG: Rule = frozenset({"f", "bool", "zero"})
ANY: Rule = frozenset({"f", "int", "zero", "sign", "bool"})

_INT_FRAMES = MappingProxyType(
    {
        E.MAV_FRAME_GLOBAL_INT: E.MAV_FRAME_GLOBAL,
        E.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: E.MAV_FRAME_GLOBAL_RELATIVE_ALT,
        E.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT: E.MAV_FRAME_GLOBAL_TERRAIN_ALT,
    }
)
_GLOBAL_FRAMES = frozenset({0, 3, 5, 6, 10, 11})
# measured per command (ArduCopter SITL); any other command: each param ANY
ARDUPILOT_PARAMS: Mapping[int, tuple[Rule, Rule, Rule, Rule]] = MappingProxyType(
    {
        E.MAV_CMD_NAV_WAYPOINT: (INT, DROP, DROP, DROP),
        E.MAV_CMD_NAV_LOITER_UNLIM: (DROP, DROP, RADIUS, DROP),
        18: (INT, DROP, RADIUS, FLAG),  # NAV_LOITER_TURNS
        E.MAV_CMD_NAV_LOITER_TIME: (INT, DROP, RADIUS, FLAG),
        E.MAV_CMD_NAV_RETURN_TO_LAUNCH: (DROP, DROP, DROP, DROP),
        E.MAV_CMD_NAV_LAND: (INT, DROP, DROP, FLAG),
        E.MAV_CMD_NAV_TAKEOFF: (DROP, DROP, DROP, DROP),
        E.MAV_CMD_DO_CHANGE_SPEED: (F, F, F, DROP),
    }
)
ALT_TOLERANCE_M = 0.01 + 1e-4  # centimetre truncation, then float32
_F32_REL = 1e-6


def _f32_equal(a: float, b: float) -> bool:
    if math.isnan(a) or math.isnan(b):
        return math.isnan(a) and math.isnan(b)
    return abs(a - b) <= _F32_REL * max(1.0, abs(a))


def _param_ok(rule: Rule, sent: float, got: float) -> bool:
    if math.isnan(sent):  # "unchanged": ArduPilot keeps no NaN
        return got == 0.0 or math.isnan(got)
    if _f32_equal(sent, got):
        return True
    return (
        ("zero" in rule and got == 0.0)
        or ("int" in rule and got == float(math.trunc(sent)))
        or ("sign" in rule and got == (-1.0 if sent < 0 else 1.0))
        or ("bool" in rule and got == float(sent != 0))
    )


def _ardupilot_difference(sent: MissionItemInt, got: MissionItemInt) -> str | None:
    if (sent.command, sent.autocontinue, sent.mission_type) != (
        got.command, got.autocontinue, got.mission_type
    ):  # fmt: skip
        return "command / autocontinue / mission_type"
    # a position was sent: ArduPilot stores it (int32 lat/lon, alt in cm); without one it
    # may keep parameters in the location fields (DO_MOUNT_CONTROL's mode in z)
    positional = sent.frame in _GLOBAL_FRAMES and (sent.x, sent.y) != (0, 0)
    frame = _INT_FRAMES.get(sent.frame, sent.frame)
    frames_ok = {sent.frame, frame} | (set() if positional else {E.MAV_FRAME_GLOBAL})
    if got.frame not in frames_ok:
        return f"frame (expected one of {sorted(frames_ok)})"
    if positional:
        if (got.x, got.y) != (sent.x, sent.y):
            return "x / y"
        if abs(got.z - sent.z) > ALT_TOLERANCE_M:
            return f"z (tolerance {ALT_TOLERANCE_M} m)"
    rules = ARDUPILOT_PARAMS.get(sent.command, (ANY, ANY, ANY, ANY))
    sent_p = (sent.param1, sent.param2, sent.param3, sent.param4)
    got_p = (got.param1, got.param2, got.param3, got.param4)
    for k, (rule, a, b) in enumerate(zip(rules, sent_p, got_p, strict=True), start=1):
        if not _param_ok(rule, a, b):
            return f"param{k} ({'/'.join(sorted(rule))})"
    return None


def first_difference(
    sent: MissionItemInt, got: MissionItemInt, profile: AutopilotProfile
) -> str | None:
    """None if `got` is `sent` as `profile`'s firmware stores it, else the field that differs."""
    if profile.family == "ardupilot":
        return _ardupilot_difference(sent, got)
    return None if sent.same_as(got) else "fields (float32 tolerance)"
