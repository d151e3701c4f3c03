"""Autopilot profiles: how to fly one vehicle, chosen from its HEARTBEAT (autopilot, type).

Each autopilot family stores and commands the same things differently. A profile says,
for one firmware:
- its flight modes (modes.py) and how MAV_CMD_DO_SET_MODE carries them (ArduPilot: the
  mode number in param2; PX4: main and sub mode in param2 / param3);
- how to take off: ArduCopter only in GUIDED (NAV_TAKEOFF in another mode is FAILED),
  altitude relative to home; ArduPlane by its TAKEOFF mode; PX4 NAV_TAKEOFF in any
  mode, altitude AMSL; Rover and ArduSub do not take off;
- how to return and land (ArduPilot: the RTL / LAND mode; PX4: NAV_RETURN_TO_LAUNCH /
  NAV_LAND commands), and how to start a mission (MAV_CMD_MISSION_START; ArduPilot
  switches to AUTO itself, it cannot be armed in AUTO);
- where it can be armed (ArduCopter not in AUTO, RTL, LAND, BRAKE...: the profile's
  arm_mode, GUIDED, is chosen first; a mission then starts from the ground);
- whether mission seq 0 is home (ArduPilot) or the first item (PX4);
- which streams to ask for beyond the supervisor's (ArduPilot: EKF_STATUS_REPORT and
  HOME_POSITION, for readiness and homes), and whether REQUEST_DATA_STREAM is the
  fallback when SET_MESSAGE_INTERVAL is refused (ArduPilot before 4.0);
- which readiness reports it sends (EKF_STATUS_REPORT is ArduPilot's).

"generic" is any other autopilot: MAVLink-standard commands, PX4's conventions (it is
what the spec describes), no extra streams.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from functools import cache
from types import MappingProxyType
from typing import Literal

from droneswarm.mavlink import enums as E
from droneswarm.mavlink import modes

Family = Literal["ardupilot", "px4", "generic"]

_ARDUPILOT_EXTRA_RATES = MappingProxyType({"EKF_STATUS_REPORT": 1.0, "HOME_POSITION": 0.5})
_NONE: Mapping[str, float] = MappingProxyType({})
# ArduCopter modes whose allows_arming() is false (mode.h), so arming there is refused
_COPTER_UNARMABLE = frozenset(
    {"AUTO", "RTL", "LAND", "BRAKE", "CIRCLE", "SMART_RTL", "AUTO_RTL", "AVOID_ADSB",
     "FOLLOW", "AUTOROTATE"}
)  # fmt: skip


@dataclass(frozen=True, slots=True)
class AutopilotProfile:
    name: str  # "ArduCopter", "ArduPlane", "Rover", "ArduSub", "PX4", "generic"
    family: Family
    autopilot: int  # MAV_AUTOPILOT
    vehicle_type: int  # MAV_TYPE
    home_in_mission_seq0: bool
    takeoff_mode: str | None  # switch to this mode first (ArduCopter GUIDED, ArduPlane TAKEOFF)
    takeoff_by_command: bool  # NAV_TAKEOFF (False: the takeoff mode alone takes off)
    takeoff_alt_amsl: bool  # NAV_TAKEOFF param7 is AMSL (PX4), else above home
    can_take_off: bool
    rtl_mode: str | None  # None: MAV_CMD_NAV_RETURN_TO_LAUNCH
    land_mode: str | None  # None: MAV_CMD_NAV_LAND
    hold_mode: str
    arm_mode: str | None  # switch here before arming from a mode that cannot arm
    unarmable_modes: frozenset[str]  # ArduCopter: "Arm: AUTO mode not armable", RTL, LAND...
    extra_rates_hz: Mapping[str, float]  # streams asked for beyond the caller's
    data_stream_fallback: bool  # REQUEST_DATA_STREAM when SET_MESSAGE_INTERVAL is refused
    sends_ekf_status: bool  # EKF_STATUS_REPORT (ArduPilot) is part of readiness

    @property
    def mode_names(self) -> list[str]:
        if self.autopilot == modes.MAV_AUTOPILOT_ARDUPILOTMEGA:
            return sorted(modes.ardupilot_table(self.vehicle_type))
        return sorted(modes._PX4)

    def encode_mode(self, name: str) -> tuple[int, int]:
        """(base_mode, custom_mode); modes.UnknownModeError names the known modes."""
        return modes.encode_mode(self.autopilot, name, self.vehicle_type)

    def decode_mode(self, base_mode: int, custom_mode: int) -> str:
        return modes.decode_mode(self.autopilot, base_mode, custom_mode, self.vehicle_type)

    def set_mode_params(self, name: str) -> tuple[float, ...]:
        """MAV_CMD_DO_SET_MODE params for mode `name`."""
        base, custom = self.encode_mode(name)
        if self.autopilot == modes.MAV_AUTOPILOT_ARDUPILOTMEGA:
            return (float(base), float(custom))
        return (float(base), float((custom >> 16) & 0xFF), float((custom >> 24) & 0xFF))

    def takeoff_params(self, alt_m: float, home_alt_amsl_m: float | None) -> tuple[float, ...]:
        """MAV_CMD_NAV_TAKEOFF params to climb to alt_m above home."""
        nan = math.nan
        if not self.takeoff_alt_amsl:
            return (0.0, 0.0, 0.0, nan, 0.0, 0.0, alt_m)
        if home_alt_amsl_m is None:
            raise ValueError(f"{self.name} takes off to an AMSL altitude: home is not known")
        return (0.0, 0.0, 0.0, nan, nan, nan, home_alt_amsl_m + alt_m)


def _ardupilot(vehicle_type: int) -> AutopilotProfile:
    fw = modes.ardupilot_firmware(vehicle_type)
    common = dict(
        family="ardupilot", autopilot=E.MAV_AUTOPILOT_ARDUPILOTMEGA, vehicle_type=vehicle_type,
        home_in_mission_seq0=True, takeoff_alt_amsl=False, rtl_mode="RTL",
        extra_rates_hz=_ARDUPILOT_EXTRA_RATES, data_stream_fallback=True,
        sends_ekf_status=True,
    )  # fmt: skip
    if fw == "ArduPlane":
        return AutopilotProfile(
            name=fw, takeoff_mode="TAKEOFF", takeoff_by_command=False, can_take_off=True,
            land_mode="QLAND" if vehicle_type != E.MAV_TYPE_FIXED_WING else None,
            hold_mode="LOITER", arm_mode=None, unarmable_modes=frozenset(),
            **common,  # type: ignore[arg-type]
        )  # fmt: skip
    if fw in ("Rover", "ArduSub"):
        return AutopilotProfile(
            name=fw, takeoff_mode=None, takeoff_by_command=False, can_take_off=False,
            land_mode=None, hold_mode="HOLD" if fw == "Rover" else "POSHOLD",
            arm_mode=None, unarmable_modes=frozenset(), **common,  # type: ignore[arg-type]
        )  # fmt: skip
    return AutopilotProfile(
        name=fw, takeoff_mode="GUIDED", takeoff_by_command=True, can_take_off=True,
        land_mode="LAND", hold_mode="GUIDED", arm_mode="GUIDED",
        unarmable_modes=_COPTER_UNARMABLE, **common,  # type: ignore[arg-type]
    )  # fmt: skip


def _px4_like(name: str, family: Family, autopilot: int, vehicle_type: int) -> AutopilotProfile:
    return AutopilotProfile(
        name=name, family=family, autopilot=autopilot, vehicle_type=vehicle_type,
        home_in_mission_seq0=False, takeoff_mode=None, takeoff_by_command=True,
        takeoff_alt_amsl=True,
        can_take_off=vehicle_type not in (E.MAV_TYPE_GROUND_ROVER, E.MAV_TYPE_SURFACE_BOAT),
        rtl_mode=None, land_mode=None, hold_mode="GUIDED", arm_mode=None,
        unarmable_modes=frozenset(), extra_rates_hz=_NONE,
        data_stream_fallback=False, sends_ekf_status=False,
    )  # fmt: skip


@cache
def profile_for(autopilot: int, vehicle_type: int) -> AutopilotProfile:
    """The profile for a HEARTBEAT's (autopilot, type)."""
    if autopilot == E.MAV_AUTOPILOT_ARDUPILOTMEGA:
        return _ardupilot(vehicle_type)
    if autopilot == E.MAV_AUTOPILOT_PX4:
        return _px4_like("PX4", "px4", autopilot, vehicle_type)
    return _px4_like("generic", "generic", autopilot, vehicle_type)
