"""Plans for a drone whose local frame is offset and rotated: the rows it receives,
read the way its autopilot reads them, bring it to the intended world points."""

from __future__ import annotations

import math

import numpy as np
import pytest

from droneswarm.geo import GeoOrigin
from droneswarm.missions import (
    DroneFrame,
    MissionItem,
    MissionPlan,
    PlanningError,
    SafetyRules,
    check_plans,
    to_drone_frame,
)

WORLD = GeoOrigin(47.397742, 8.545594, 488.0)


def _transform(yaw_deg: float, t) -> np.ndarray:
    c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    m = np.eye(4)
    m[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    m[:3, 3] = t
    return m


def test_rows_in_the_drone_frame_reach_the_world_points() -> None:
    start_world = np.array([20.0, -10.0, 0.0])
    world_from_local = _transform(35.0, start_world)
    lat, lon, alt = WORLD.to_geodetic(start_world)
    frame = DroneFrame(world_from_local, GeoOrigin(lat, lon, alt))  # its EKF origin: its start
    targets = [np.array([80.0, 40.0, -25.0]), np.array([-30.0, 60.0, -25.0])]
    plan = MissionPlan(
        sysid=3,
        items=(
            MissionItem.takeoff([20.0, -10.0, -25.0]),
            *(MissionItem.waypoint(t) for t in targets),
            MissionItem.rtl(),
        ),
        origin=WORLD,
        home_m=start_world,
    )
    cleared = check_plans({3: plan}, SafetyRules())
    rows = cleared.upload_rows(3, frame)
    assert [r.command for r in rows] == [22, 16, 16, 20]  # no home row: the client adds it
    for row, want in zip(rows[1:3], targets, strict=True):
        # The autopilot: flat-earth offset from its origin, applied in its local axes.
        local = frame.origin.to_ned(row.x * 1e-7, row.y * 1e-7, frame.origin.alt_m)
        local[2] = -row.z
        world = world_from_local[:3, :3] @ local + world_from_local[:3, 3]
        assert np.allclose(world, want, atol=0.03)
    same = cleared.upload_rows(3, DroneFrame(np.eye(4), WORLD))
    assert [(r.x, r.y, r.z) for r in same] == [(r.x, r.y, r.z) for r in cleared.upload_rows(3)]
    local_plan = to_drone_frame(plan, frame)
    assert np.allclose(local_plan.home_m, 0.0, atol=1e-9)
    assert local_plan.path_length_m() == pytest.approx(plan.path_length_m())


def test_a_non_rigid_transform_is_refused() -> None:
    with pytest.raises(PlanningError, match="rigid"):
        DroneFrame(np.diag([2.0, 1.0, 1.0, 1.0]), WORLD)
    with pytest.raises(PlanningError, match=r"\(4, 4\)"):
        DroneFrame(np.eye(3), WORLD)
