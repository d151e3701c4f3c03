"""The mission data model: MissionItem and MissionPlan in world terms (NED metres).

A MissionPlan is what a planner produces and validation checks: a drone's ordered items
with positions in the swarm's world frame (NED at `origin`) and the drone's launch point
`home_m`. `to_mission_items` turns it into MISSION_ITEM_INT rows for the mission protocol
and the file formats; `from_mission_items` reads such rows back.

Conventions (MAVLink, checked against PX4 and ArduCopter):
- Positional items use MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: x, y = lat, lon in degE7 from
  `origin.to_geodetic`, z = altitude in metres above home (home_m[2] - position_m[2]).
- RTL and DO_CHANGE_SPEED use MAV_FRAME_MISSION with x = y = z = 0.
- Yaw (param4 of TAKEOFF / WAYPOINT / LAND) is NaN: "keep the current heading".
- ArduPilot: seq 0 is the home position (MAV_CMD_NAV_WAYPOINT, frame 0 = MAV_FRAME_GLOBAL,
  z = home altitude AMSL); the plan's items follow from seq 1. PX4 has no home item.
- The first row is marked current = 1 (as QGroundControl and MAVSDK write them).
- `speed_mps` belongs to CHANGE_SPEED items only; a planner puts one before the legs it
  governs. `acceptance_radius_m` applies to WAYPOINT items only.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import IntEnum
from typing import Literal

import numpy as np

from droneswarm.geo import GeoOrigin
from droneswarm.mavlink import mission_items as mi
from droneswarm.mavlink.mission_items import MissionItemInt
from droneswarm.missions.errors import MissionFormatError, PlanningError

Autopilot = Literal["px4", "ardupilot"]
AUTOPILOTS: tuple[Autopilot, ...] = ("px4", "ardupilot")


class MissionCommand(IntEnum):
    """The MAV_CMD numbers droneswarm plans with."""

    WAYPOINT = mi.MAV_CMD_NAV_WAYPOINT
    LOITER_TIME = mi.MAV_CMD_NAV_LOITER_TIME
    RTL = mi.MAV_CMD_NAV_RETURN_TO_LAUNCH
    LAND = mi.MAV_CMD_NAV_LAND
    TAKEOFF = mi.MAV_CMD_NAV_TAKEOFF
    CHANGE_SPEED = mi.MAV_CMD_DO_CHANGE_SPEED


_NEEDS_POSITION = {MissionCommand.TAKEOFF, MissionCommand.WAYPOINT, MissionCommand.LOITER_TIME}
_NO_POSITION = {MissionCommand.RTL, MissionCommand.CHANGE_SPEED}
_REL_FRAMES = (mi.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mi.MAV_FRAME_GLOBAL_RELATIVE_ALT)
_ABS_FRAMES = (mi.MAV_FRAME_GLOBAL, 5)  # MAV_FRAME_GLOBAL, MAV_FRAME_GLOBAL_INT


def vector3(value: object, name: str) -> np.ndarray:
    """A finite (3,) float array, read-only; PlanningError naming `name` otherwise."""
    a = np.array(value, dtype=float)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise PlanningError(f"{name} must be a finite (3,) NED position in metres, got {a!r}")
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class MissionItem:
    """One mission step. position_m: (3,) world NED metres, or None where the command has none."""

    command: MissionCommand
    position_m: np.ndarray | None = None
    hold_s: float = 0.0
    acceptance_radius_m: float = 0.0
    speed_mps: float | None = None

    def __post_init__(self) -> None:
        try:
            cmd = MissionCommand(int(self.command))
        except ValueError:
            raise PlanningError(f"command {self.command!r} is not a supported MAV_CMD") from None
        object.__setattr__(self, "command", cmd)
        if self.position_m is not None:
            object.__setattr__(self, "position_m", vector3(self.position_m, "position_m"))
        if cmd in _NEEDS_POSITION and self.position_m is None:
            raise PlanningError(f"{cmd.name} needs a position_m")
        if cmd in _NO_POSITION and self.position_m is not None:
            raise PlanningError(f"{cmd.name} takes no position_m")
        if not (math.isfinite(self.hold_s) and self.hold_s >= 0.0):
            raise PlanningError(f"hold_s must be >= 0, got {self.hold_s}")
        if not (math.isfinite(self.acceptance_radius_m) and self.acceptance_radius_m >= 0.0):
            raise PlanningError(f"acceptance_radius_m must be >= 0, got {self.acceptance_radius_m}")
        if cmd is MissionCommand.CHANGE_SPEED:
            if self.speed_mps is None or not (self.speed_mps > 0 and math.isfinite(self.speed_mps)):
                raise PlanningError(f"CHANGE_SPEED needs speed_mps > 0, got {self.speed_mps}")
        elif self.speed_mps is not None:
            raise PlanningError(f"speed_mps belongs to CHANGE_SPEED items, not {cmd.name}")

    # Constructors a planner reads well with.
    @classmethod
    def takeoff(cls, position_m: object) -> MissionItem:
        return cls(MissionCommand.TAKEOFF, np.asarray(position_m, dtype=float))

    @classmethod
    def waypoint(
        cls, position_m: object, hold_s: float = 0.0, acceptance_radius_m: float = 0.0
    ) -> MissionItem:
        pos = np.asarray(position_m, dtype=float)
        return cls(MissionCommand.WAYPOINT, pos, hold_s, acceptance_radius_m)

    @classmethod
    def loiter(cls, position_m: object, hold_s: float) -> MissionItem:
        return cls(MissionCommand.LOITER_TIME, np.asarray(position_m, dtype=float), hold_s)

    @classmethod
    def land(cls, position_m: object | None = None) -> MissionItem:
        pos = None if position_m is None else np.asarray(position_m, dtype=float)
        return cls(MissionCommand.LAND, pos)

    @classmethod
    def rtl(cls) -> MissionItem:
        return cls(MissionCommand.RTL)

    @classmethod
    def change_speed(cls, speed_mps: float) -> MissionItem:
        return cls(MissionCommand.CHANGE_SPEED, speed_mps=float(speed_mps))

    def same_as(self, other: MissionItem, tol_m: float = 0.05) -> bool:
        """Equal up to tol_m in position (degE7 rounding is ~1 cm) and 1e-3 in scalars."""
        if self.command is not other.command:
            return False
        if (self.position_m is None) != (other.position_m is None):
            return False
        if self.position_m is not None and other.position_m is not None:
            if float(np.max(np.abs(self.position_m - other.position_m))) > tol_m:
                return False
        a = (self.hold_s, self.acceptance_radius_m, self.speed_mps or 0.0)
        b = (other.hold_s, other.acceptance_radius_m, other.speed_mps or 0.0)
        return all(abs(x - y) <= 1e-3 * max(1.0, abs(x)) for x, y in zip(a, b, strict=True))


@dataclass(frozen=True)
class Leg:
    """A straight piece of the flown path, attributed to the item it flies to."""

    item_index: int
    start_m: np.ndarray  # (3,)
    end_m: np.ndarray  # (3,)
    speed_mps: float | None  # the last CHANGE_SPEED before it, None for the vehicle's default
    hold_s: float  # time spent at end_m

    @property
    def length_m(self) -> float:
        return float(np.linalg.norm(self.end_m - self.start_m))


@dataclass(frozen=True, eq=False)
class MissionPlan:
    """One drone's mission. items: ordered MissionItems; home_m: (3,) world NED launch point."""

    sysid: int
    items: tuple[MissionItem, ...]
    origin: GeoOrigin
    home_m: np.ndarray
    start_m: np.ndarray | None = None  # (3,) where the drone is now; None: on the ground at home

    def __post_init__(self) -> None:
        if not 1 <= int(self.sysid) <= 255:
            raise PlanningError(f"sysid must be 1..255, got {self.sysid}")
        object.__setattr__(self, "items", tuple(self.items))
        for i, item in enumerate(self.items):
            if not isinstance(item, MissionItem):
                raise PlanningError(f"drone {self.sysid} item {i}: not a MissionItem: {item!r}")
        object.__setattr__(self, "home_m", vector3(self.home_m, "home_m"))
        if self.start_m is not None:
            object.__setattr__(self, "start_m", vector3(self.start_m, "start_m"))

    def waypoints_m(self) -> np.ndarray:
        """(N, 3) world NED positions of the items that have one, in order."""
        pts = [it.position_m for it in self.items if it.position_m is not None]
        return np.array(pts, dtype=float).reshape(-1, 3)

    def legs(self) -> list[Leg]:
        """The flown path as straight legs, from start_m (default: on the ground at home).

        TAKEOFF climbs vertically over home to its altitude, then flies to its position;
        RTL flies level to above home, then descends; LAND flies level to above its
        position (none: where the drone is), then descends to home altitude (flat ground).
        Items after RTL or LAND are not flown.
        """
        legs: list[Leg] = []
        here = (self.home_m if self.start_m is None else self.start_m).copy()
        speed: float | None = None

        def go(index: int, to: np.ndarray, hold_s: float = 0.0) -> None:
            nonlocal here
            legs.append(Leg(index, here, to, speed, hold_s))
            here = to

        for i, it in enumerate(self.items):
            cmd = it.command
            if cmd is MissionCommand.CHANGE_SPEED:
                speed = it.speed_mps
            elif cmd is MissionCommand.TAKEOFF and it.position_m is not None:
                go(i, np.array([here[0], here[1], it.position_m[2]]))
                go(i, it.position_m.copy())
            elif cmd is MissionCommand.RTL:
                go(i, np.array([self.home_m[0], self.home_m[1], here[2]]))
                go(i, self.home_m.copy())
                break
            elif cmd is MissionCommand.LAND:
                target = it.position_m if it.position_m is not None else here
                go(i, np.array([target[0], target[1], here[2]]))
                go(i, np.array([target[0], target[1], self.home_m[2]]))
                break
            elif it.position_m is not None:
                go(i, it.position_m.copy(), it.hold_s)
        return [leg for leg in legs if leg.length_m > 0.0 or leg.hold_s > 0.0]

    def path_m(self) -> np.ndarray:
        """(M, 3) vertices of the flown path (see `legs`), home first."""
        legs = self.legs()
        if not legs:
            return self.home_m.reshape(1, 3).copy()
        return np.array([legs[0].start_m] + [leg.end_m for leg in legs])

    def path_length_m(self) -> float:
        """Length in metres of the flown path from home (see `legs`)."""
        return float(sum(leg.length_m for leg in self.legs()))

    def duration_s(self, default_speed_mps: float = 5.0) -> float:
        """Estimated flight time: each leg at its CHANGE_SPEED (else default), plus holds."""
        if not default_speed_mps > 0:
            raise PlanningError(f"default_speed_mps must be > 0, got {default_speed_mps}")
        return float(
            sum(
                leg.length_m / (leg.speed_mps or default_speed_mps) + leg.hold_s
                for leg in self.legs()
            )
        )

    def total_hold_s(self) -> float:
        return float(sum(it.hold_s for it in self.items))

    def same_as(self, other: MissionPlan, tol_m: float = 0.05) -> bool:
        return (
            self.sysid == other.sysid
            and len(self.items) == len(other.items)
            and float(np.max(np.abs(self.home_m - other.home_m))) <= tol_m
            and all(a.same_as(b, tol_m) for a, b in zip(self.items, other.items, strict=True))
        )

    # --- MISSION_ITEM_INT rows -------------------------------------------------------------
    def home_geodetic(self) -> tuple[float, float, float]:
        """Home as (lat_deg, lon_deg, alt_m AMSL)."""
        return self.origin.to_geodetic(self.home_m)

    def to_mission_items(self, autopilot: Autopilot = "px4") -> list[MissionItemInt]:
        """MISSION_ITEM_INT rows for `autopilot` (see the module docstring for conventions)."""
        if autopilot not in AUTOPILOTS:
            raise PlanningError(f"autopilot must be one of {AUTOPILOTS}, got {autopilot!r}")
        rows: list[dict[str, float | int]] = []
        if autopilot == "ardupilot":
            lat, lon, alt = self.home_geodetic()
            rows.append(
                dict(
                    frame=mi.MAV_FRAME_GLOBAL,
                    command=mi.MAV_CMD_NAV_WAYPOINT,
                    x=_deg_e7(lat),
                    y=_deg_e7(lon),
                    z=alt,
                )
            )
        rows.extend(self._row(it) for it in self.items)
        return [
            MissionItemInt(seq=seq, current=int(seq == 0), **row)  # type: ignore[arg-type]
            for seq, row in enumerate(rows)
        ]

    def _row(self, it: MissionItem) -> dict[str, float | int]:
        cmd = it.command
        nan = math.nan
        if cmd is MissionCommand.RTL:
            return dict(frame=mi.MAV_FRAME_MISSION, command=int(cmd))
        if cmd is MissionCommand.CHANGE_SPEED:
            return dict(
                frame=mi.MAV_FRAME_MISSION,
                command=int(cmd),
                param1=1.0,
                param2=float(it.speed_mps or 0.0),
                param3=-1.0,
            )
        params: dict[str, float] = {"param4": nan}
        if cmd is MissionCommand.WAYPOINT:
            params.update(param1=it.hold_s, param2=it.acceptance_radius_m)
        elif cmd is MissionCommand.LOITER_TIME:
            params = {"param1": it.hold_s}
        row: dict[str, float | int] = dict(
            frame=mi.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, command=int(cmd), **params
        )
        if it.position_m is not None:
            lat, lon, _ = self.origin.to_geodetic(it.position_m)
            row.update(x=_deg_e7(lat), y=_deg_e7(lon), z=float(self.home_m[2] - it.position_m[2]))
        return row

    @classmethod
    def from_mission_items(
        cls,
        items: Sequence[MissionItemInt],
        *,
        sysid: int,
        origin: GeoOrigin,
        home_m: object | None = None,
    ) -> MissionPlan:
        """Read rows back. An ArduPilot home row at seq 0 (frame 0/5, NAV_WAYPOINT) sets home;
        without one, `home_m` (3,) is required to resolve relative altitudes."""
        rows = list(items)
        for i, row in enumerate(rows):
            if row.seq != i:
                raise MissionFormatError(f"mission item {i}: seq is {row.seq}, expected {i}")
        if rows and rows[0].frame in _ABS_FRAMES and rows[0].command == mi.MAV_CMD_NAV_WAYPOINT:
            h = rows.pop(0)
            home = origin.to_ned(h.x * 1e-7, h.y * 1e-7, h.z)
        elif home_m is None:
            raise PlanningError(
                "home_m is required to read a mission without an ArduPilot home item at seq 0"
            )
        else:
            home = vector3(home_m, "home_m")
        home_amsl_m = origin.alt_m - float(home[2])
        plan_items = []
        for r in rows:
            try:
                plan_items.append(_item_from_row(r, origin, home_amsl_m))
            except PlanningError as e:
                raise MissionFormatError(f"mission item {r.seq}: {e}") from e
        return cls(sysid=sysid, items=tuple(plan_items), origin=origin, home_m=home)


def _deg_e7(deg: float) -> int:
    return int(round(deg * 1e7))


def _item_from_row(r: MissionItemInt, origin: GeoOrigin, home_amsl_m: float) -> MissionItem:
    try:
        cmd = MissionCommand(r.command)
    except ValueError:
        names = ", ".join(f"{c.name}={c.value}" for c in MissionCommand)
        raise MissionFormatError(
            f"mission item {r.seq}: command {r.command} is not supported ({names})"
        ) from None
    if cmd is MissionCommand.RTL:
        return MissionItem.rtl()
    if cmd is MissionCommand.CHANGE_SPEED:
        return MissionItem.change_speed(r.param2)
    pos: np.ndarray | None = None
    if not (cmd is MissionCommand.LAND and r.x == 0 and r.y == 0):
        if r.frame in _REL_FRAMES:
            alt_amsl = home_amsl_m + r.z
        elif r.frame in _ABS_FRAMES:
            alt_amsl = r.z
        else:
            raise MissionFormatError(
                f"mission item {r.seq}: frame {r.frame} is not a global frame (0, 3, 5, 6)"
            )
        pos = origin.to_ned(r.x * 1e-7, r.y * 1e-7, alt_amsl)
    if cmd is MissionCommand.WAYPOINT:
        return MissionItem.waypoint(pos, _num(r.param1), _num(r.param2))
    if cmd is MissionCommand.LOITER_TIME:
        return MissionItem.loiter(pos, _num(r.param1))
    if cmd is MissionCommand.TAKEOFF:
        return MissionItem.takeoff(pos)
    return MissionItem.land(pos)


def _num(v: float) -> float:
    return 0.0 if math.isnan(v) else float(v)
