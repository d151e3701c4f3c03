"""QGroundControl .plan files (JSON): fileType "Plan" version 1, mission version 2.

Written as QGroundControl writes them: SimpleItems {autoContinue, command, doJumpId,
frame, params[7], type} with AMSLAltAboveTerrain / Altitude / AltitudeMode on positional
items, params 5-7 = lat, lon (degrees), alt; NaN params as null; plannedHomePosition
[lat, lon, alt AMSL]; geoFence and rallyPoints version 2. QGroundControl stores frames
without the _INT suffix, so rows in MAV_FRAME_GLOBAL_RELATIVE_ALT_INT (6) are written as
MAV_FRAME_GLOBAL_RELATIVE_ALT (3) and read back as 6 (same meaning, same numbers).
ArduPilot (firmwareType 3): the home row at seq 0 is not an item of the file; it is the
plannedHomePosition, and reading puts it back at seq 0 (frame 0). MAVSDK's
`import_qgroundcontrol_mission` reads these files (tests/missions check it does).
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from droneswarm.geo import GeoOrigin
from droneswarm.jsonfile import read_json_object
from droneswarm.mavlink import mission_items as mi
from droneswarm.mavlink.mission_items import MissionItemInt
from droneswarm.missions.errors import MissionFormatError
from droneswarm.missions.formats._coords import xy_from_file, xy_to_file
from droneswarm.missions.model import Autopilot, MissionPlan

FIRMWARE_TYPE: dict[Autopilot, int] = {"px4": 12, "ardupilot": 3}  # MAV_AUTOPILOT
VEHICLE_MULTIROTOR = 2  # MAV_TYPE_QUADROTOR, as QGroundControl writes for multicopters
_TO_FILE_FRAME = {mi.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: mi.MAV_FRAME_GLOBAL_RELATIVE_ALT, 5: 0}
_FROM_FILE_FRAME = {mi.MAV_FRAME_GLOBAL_RELATIVE_ALT: mi.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT}
_AUTOPILOT_OF: dict[int, Autopilot] = {v: k for k, v in FIRMWARE_TYPE.items()}
_ALT_MODE = {mi.MAV_FRAME_GLOBAL_RELATIVE_ALT: 1, mi.MAV_FRAME_GLOBAL: 2}  # relative, AMSL


@dataclass(frozen=True)
class QgcPlan:
    """A read .plan: rows (ArduPilot: home at seq 0), home (lat, lon, alt AMSL) and extras."""

    items: list[MissionItemInt]
    home: tuple[float, float, float] | None
    autopilot: Autopilot | None  # from firmwareType; None when neither PX4 nor ArduPilot
    cruise_speed_mps: float | None = None
    hover_speed_mps: float | None = None
    geofence_polygons: list[list[tuple[float, float]]] = field(default_factory=list)


def _is_home_row(r: MissionItemInt) -> bool:
    return r.seq == 0 and r.frame in (0, 5) and r.command == mi.MAV_CMD_NAV_WAYPOINT


def _num(v: float) -> float | None:
    return None if math.isnan(v) else float(v)


def items_to_qgc(
    items: Sequence[MissionItemInt],
    home: tuple[float, float, float],
    autopilot: Autopilot,
    *,
    cruise_speed_mps: float = 5.0,
    hover_speed_mps: float = 5.0,
    geofence_polygons: Sequence[Sequence[tuple[float, float]]] = (),
) -> dict[str, Any]:
    """The .plan JSON document for rows; home: (lat_deg, lon_deg, alt_m AMSL)."""
    rows = list(items)
    if autopilot == "ardupilot" and rows and _is_home_row(rows[0]):
        h = rows.pop(0)
        home = (h.x / 1e7, h.y / 1e7, float(h.z))
    out_items = []
    for k, r in enumerate(rows):
        frame = _TO_FILE_FRAME.get(r.frame, r.frame)
        params = [
            _num(r.param1),
            _num(r.param2),
            _num(r.param3),
            _num(r.param4),
            xy_to_file(frame, r.x),
            xy_to_file(frame, r.y),
            _num(r.z),
        ]
        item: dict[str, Any] = {
            "autoContinue": bool(r.autocontinue),
            "command": r.command,
            "doJumpId": k + 1,
            "frame": frame,
            "params": params,
            "type": "SimpleItem",
        }
        if frame in _ALT_MODE:
            item.update(
                AMSLAltAboveTerrain=None, Altitude=float(r.z), AltitudeMode=_ALT_MODE[frame]
            )
        out_items.append(item)
    fence = [
        {"inclusion": True, "polygon": [[lat, lon] for lat, lon in poly], "version": 1}
        for poly in geofence_polygons
    ]
    return {
        "fileType": "Plan",
        "geoFence": {"circles": [], "polygons": fence, "version": 2},
        "groundStation": "droneswarm",
        "mission": {
            "cruiseSpeed": cruise_speed_mps,
            "firmwareType": FIRMWARE_TYPE[autopilot],
            "globalPlanAltitudeMode": 1,
            "hoverSpeed": hover_speed_mps,
            "items": out_items,
            "plannedHomePosition": [home[0], home[1], home[2]],
            "vehicleType": VEHICLE_MULTIROTOR,
            "version": 2,
        },
        "rallyPoints": {"points": [], "version": 2},
        "version": 1,
    }


def plan_to_qgc(
    plan: MissionPlan,
    autopilot: Autopilot = "px4",
    *,
    cruise_speed_mps: float = 5.0,
    hover_speed_mps: float = 5.0,
    geofence_ned_m: np.ndarray | None = None,
) -> dict[str, Any]:
    """The .plan document for a MissionPlan; geofence_ned_m: (N, 2) world NED polygon."""
    polys = []
    if geofence_ned_m is not None:
        fence = np.asarray(geofence_ned_m, dtype=float).reshape(-1, 2)
        polys = [[plan.origin.to_geodetic(np.array([n, e, 0.0]))[:2] for n, e in fence]]
    return items_to_qgc(
        plan.to_mission_items(autopilot),
        plan.home_geodetic(),
        autopilot,
        cruise_speed_mps=cruise_speed_mps,
        hover_speed_mps=hover_speed_mps,
        geofence_polygons=polys,
    )


def write_plan(
    path: str | Path, plan: MissionPlan, autopilot: Autopilot = "px4", **kwargs: Any
) -> Path:
    """Write `plan` as a .plan file (keyword arguments as in plan_to_qgc); returns the path."""
    p = Path(path)
    p.write_text(json.dumps(plan_to_qgc(plan, autopilot, **kwargs), indent=4) + "\n")
    return p


def read_plan(path: str | Path) -> QgcPlan:
    """Read a .plan file into MISSION_ITEM_INT rows; MissionFormatError naming the field."""
    p = Path(path)
    return parse_plan(read_json_object(p, "plan", MissionFormatError), str(p))


def parse_plan(doc: Any, name: str = "<plan>") -> QgcPlan:
    def bad(field_: str, why: str) -> MissionFormatError:
        return MissionFormatError(f"{name}: {field_}: {why}")

    if not isinstance(doc, dict) or doc.get("fileType") != "Plan":
        raise bad("fileType", 'must be "Plan"')
    if doc.get("version") != 1:
        raise bad("version", f"must be 1, got {doc.get('version')!r}")
    mission = doc.get("mission")
    if not isinstance(mission, dict):
        raise bad("mission", "missing or not an object")
    if mission.get("version") != 2:
        raise bad("mission.version", f"must be 2, got {mission.get('version')!r}")
    fw = mission.get("firmwareType")
    autopilot = _AUTOPILOT_OF.get(fw) if isinstance(fw, int) else None
    home = None
    hp = mission.get("plannedHomePosition")
    if hp is not None:
        if not (isinstance(hp, list) and len(hp) == 3 and all(_is_num(v) for v in hp)):
            raise bad("mission.plannedHomePosition", f"must be [lat, lon, alt], got {hp!r}")
        home = (float(hp[0]), float(hp[1]), float(hp[2]))
    raw_items = mission.get("items")
    if not isinstance(raw_items, list):
        raise bad("mission.items", "missing or not a list")
    rows = [_parse_item(it, f"mission.items[{k}]", bad) for k, it in enumerate(raw_items)]
    if autopilot == "ardupilot" and home is not None:
        rows.insert(
            0,
            MissionItemInt(
                seq=0,
                frame=mi.MAV_FRAME_GLOBAL,
                command=mi.MAV_CMD_NAV_WAYPOINT,
                x=int(round(home[0] * 1e7)),
                y=int(round(home[1] * 1e7)),
                z=home[2],
            ),
        )
    rows = [dataclasses.replace(r, seq=k, current=int(k == 0)) for k, r in enumerate(rows)]
    fences = []
    for k, poly in enumerate((doc.get("geoFence") or {}).get("polygons") or []):
        pts = poly.get("polygon") if isinstance(poly, dict) else None
        if not isinstance(pts, list) or not all(isinstance(q, list) and len(q) == 2 for q in pts):
            raise bad(f"geoFence.polygons[{k}].polygon", "must be a list of [lat, lon]")
        fences.append([(float(q[0]), float(q[1])) for q in pts])
    return QgcPlan(
        rows,
        home,
        autopilot,
        _opt(mission.get("cruiseSpeed")),
        _opt(mission.get("hoverSpeed")),
        fences,
    )


def _parse_item(it: Any, where: str, bad: Any) -> MissionItemInt:
    if not isinstance(it, dict):
        raise bad(where, "not an object")
    if it.get("type") != "SimpleItem":
        raise bad(f"{where}.type", f"{it.get('type')!r} is not supported (only SimpleItem)")
    for key in ("command", "frame", "params", "autoContinue"):
        if key not in it:
            raise bad(where, f"missing {key!r}")
    params = it["params"]
    if not (isinstance(params, list) and len(params) == 7):
        raise bad(f"{where}.params", "must be a list of 7 numbers or nulls")
    if not all(v is None or _is_num(v) for v in params):
        raise bad(f"{where}.params", f"must be numbers or nulls, got {params!r}")
    if not (isinstance(it["command"], int) and isinstance(it["frame"], int)):
        raise bad(where, "command and frame must be integers")
    f = [math.nan if v is None else float(v) for v in params]
    file_frame = it["frame"]
    frame = _FROM_FILE_FRAME.get(file_frame, file_frame)
    x = 0 if params[4] is None else xy_from_file(file_frame, f[4])
    y = 0 if params[5] is None else xy_from_file(file_frame, f[5])
    return MissionItemInt(
        seq=0,
        frame=frame,
        command=it["command"],
        autocontinue=int(bool(it["autoContinue"])),
        param1=f[0],
        param2=f[1],
        param3=f[2],
        param4=f[3],
        x=x,
        y=y,
        z=0.0 if math.isnan(f[6]) else f[6],
    )


def read_plan_as_mission(path: str | Path, *, sysid: int, origin: GeoOrigin) -> MissionPlan:
    """Read a .plan into a MissionPlan in the world frame at `origin`."""
    q = read_plan(path)
    if q.home is None and not (q.items and _is_home_row(q.items[0])):
        raise MissionFormatError(
            f"{path}: mission.plannedHomePosition: missing (needed for relative altitudes)"
        )
    home_m = None if q.home is None else origin.to_ned(*q.home)
    try:
        return MissionPlan.from_mission_items(q.items, sysid=sysid, origin=origin, home_m=home_m)
    except MissionFormatError as e:
        raise MissionFormatError(f"{path}: {e}") from e


def _is_num(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _opt(v: Any) -> float | None:
    return float(v) if _is_num(v) else None
