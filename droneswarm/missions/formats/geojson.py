"""GeoJSON export of plans: a LineString per drone's flown path, a Point per item.

Coordinates are [lon, lat] (RFC 7946 order, WGS-84 degrees); altitudes are properties
(alt_m above the drone's home, alt_amsl_m), since RFC 7946 heights are ellipsoidal.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from droneswarm.missions.model import MissionPlan


def _lonlat(plan: MissionPlan, p: np.ndarray) -> tuple[list[float], float]:
    lat, lon, alt = plan.origin.to_geodetic(p)
    return [round(lon, 8), round(lat, 8)], alt


def plans_to_geojson(plans: Mapping[int, MissionPlan]) -> dict[str, Any]:
    """A FeatureCollection for plans by sysid."""
    features: list[dict[str, Any]] = []
    for sysid in sorted(plans):
        plan = plans[sysid]
        coords = [_lonlat(plan, p)[0] for p in plan.path_m()]
        features.append(
            {
                "type": "Feature",
                "geometry": {"type": "LineString", "coordinates": coords},
                "properties": {
                    "sysid": sysid,
                    "kind": "path",
                    "length_m": round(plan.path_length_m(), 2),
                },
            }
        )
        for i, it in enumerate(plan.items):
            if it.position_m is None:
                continue
            lonlat, alt_amsl = _lonlat(plan, it.position_m)
            features.append(
                {
                    "type": "Feature",
                    "geometry": {"type": "Point", "coordinates": lonlat},
                    "properties": {
                        "sysid": sysid,
                        "kind": "item",
                        "index": i,
                        "command": it.command.name,
                        "command_id": int(it.command),
                        "hold_s": it.hold_s,
                        "alt_m": round(float(plan.home_m[2] - it.position_m[2]), 3),
                        "alt_amsl_m": round(alt_amsl, 3),
                    },
                }
            )
    return {"type": "FeatureCollection", "features": features}


def write_geojson(path: str | Path, plans: Mapping[int, MissionPlan]) -> Path:
    p = Path(path)
    p.write_text(json.dumps(plans_to_geojson(plans), indent=2) + "\n")
    return p
