"""Write a whole fleet's plans into a folder: one .plan and one WPL file per drone, and
one GeoJSON of every path.

Files: drone_<sysid>.plan (firmwareType of that drone's autopilot), drone_<sysid>.waypoints
(QGC WPL 110, home at seq 0 as MAVProxy `wp load` expects, for any autopilot),
plans.geojson. Existing files of those names are replaced.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np

from droneswarm.missions.formats.geojson import write_geojson
from droneswarm.missions.formats.qgc_plan import write_plan
from droneswarm.missions.formats.wpl import wpl_rows, write_wpl
from droneswarm.missions.model import Autopilot, MissionPlan


def export_plans(
    out_dir: str | Path,
    plans: Mapping[int, MissionPlan],
    autopilot: Autopilot | Mapping[int, Autopilot] = "px4",
    *,
    geofence_ned_m: np.ndarray | None = None,
    cruise_speed_mps: float = 5.0,
    hover_speed_mps: float = 5.0,
) -> list[Path]:
    """Write every plan's files into out_dir (created if missing); returns the paths.
    autopilot: one for all, or per sysid (from each vehicle's HEARTBEAT)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths: list[Path] = []
    for sysid in sorted(plans):
        plan = plans[sysid]
        ap = autopilot if isinstance(autopilot, str) else autopilot.get(sysid, "px4")
        paths.append(
            write_plan(
                out / f"drone_{sysid}.plan",
                plan,
                ap,
                geofence_ned_m=geofence_ned_m,
                cruise_speed_mps=cruise_speed_mps,
                hover_speed_mps=hover_speed_mps,
            )
        )
        paths.append(write_wpl(out / f"drone_{sysid}.waypoints", wpl_rows(plan)))
    paths.append(write_geojson(out / "plans.geojson", plans))
    return paths
