"""Swarm with real-vehicle URLs and a field file (here the bundled fleet stands in for
the vehicles): homes from HOME_POSITION, the geofence derived from the field, refused
before any upload when a home is outside it, each drone's mission convention."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from droneswarm.geo import GeoOrigin
from droneswarm.missions.fence import FenceError
from droneswarm.missions.field import load_field
from droneswarm.missions.geometry import contains
from droneswarm.settings import SwarmSettings
from droneswarm.swarm.swarm import FleetSpec, Swarm
from sitl.fleet import SimFleet
from sitl.scenario import load_scenario, scenario_path

ORIGIN = GeoOrigin(47.397742, 8.545594, 488.0)  # the tiny scenario's


def field_file(tmp_path: Path, ne_m: list[list[float]]) -> Path:
    ring = [
        [lon, lat] for lat, lon, _ in (ORIGIN.to_geodetic(np.array([n, e, 0.0])) for n, e in ne_m)
    ]
    p = tmp_path / "field.geojson"
    p.write_text(json.dumps({"type": "Polygon", "coordinates": [ring + ring[:1]]}))
    return p


@pytest.mark.timeout(60)
async def test_field_fence_and_homes_over_connect(tmp_path: Path) -> None:
    settings = SwarmSettings().override(["fly.geofence_margin_m=10"])
    async with SimFleet(load_scenario(scenario_path("tiny")), speedup=25, base_port=0,
                        seed=2) as fleet:  # fmt: skip
        far = field_file(tmp_path, [[100.0, 0.0], [130.0, 0.0], [130.0, 30.0], [100.0, 30.0]])
        async with Swarm(FleetSpec(connect=tuple(fleet.urls), field=far), settings) as sw:
            with pytest.raises(FenceError, match=r"drone 1 home is 9\d\.\d m outside") as info:
                await sw.ready(timeout_s=30.0)
            assert set(info.value.outside) == {1, 2}
        near = field_file(tmp_path, [[5.0, 0.0], [35.0, 0.0], [35.0, 30.0], [5.0, 30.0]])
        async with Swarm(FleetSpec(connect=tuple(fleet.urls), field=near), settings) as sw:
            await sw.ready(timeout_s=30.0)
            assert sw.polygon_m is not None and sw.fence_m is not None
            # the field in the world frame (NED at the first GPS fix), edges 30 m long
            assert sw.polygon_m == pytest.approx(load_field(near).to_ned(sw.origin))
            assert np.linalg.norm(sw.polygon_m[1] - sw.polygon_m[0]) == pytest.approx(
                30.0, abs=0.01
            )
            homes = np.array([sw.homes_m[s][:2] for s in (1, 2)])
            assert contains(sw.fence_m, homes).all()
            assert sw.rules().geofence_ned_m == pytest.approx(sw.fence_m)
            assert sw.autopilots() == {1: "px4", 2: "px4"}  # the bundled fleet is PX4-like
