"""Plans in a drone's own frame, for drones whose local frame is not the world frame.

A GPS-denied drone navigates in its local NED frame (origin where it started, yaw maybe
offset) and reads a mission's lat/lon as flat-earth offsets from its own origin
(`DroneFrame.origin`, the geodetic point it believes its local origin is at; with no
heading reference it applies them in its local axes). The swarm knows that frame as
`DroneEstimate.world_from_local` (4x4). To send it to world point W, the mission must
hold L = local_from_world W written around the drone's origin: `to_drone_frame` does that
to every position of a plan (home and start included). With an identity transform and
the world origin it changes nothing.

Validate in the world frame (geofence, separation are world notions), then convert for
upload: `UploadablePlans.upload_rows(sysid, frame)`.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from droneswarm.geo import GeoOrigin
from droneswarm.missions.errors import PlanningError
from droneswarm.missions.model import MissionPlan


@dataclass(frozen=True)
class DroneFrame:
    """world_from_local: (4, 4) homogeneous, local NED -> world NED; origin: the geodetic
    point the drone's autopilot takes as its local origin (its EKF origin / home)."""

    world_from_local: np.ndarray
    origin: GeoOrigin

    def __post_init__(self) -> None:
        t = np.array(self.world_from_local, dtype=float)
        if t.shape != (4, 4) or not np.all(np.isfinite(t)):
            raise PlanningError(
                f"world_from_local must be a finite (4, 4) transform, got {t.shape}"
            )
        if not np.allclose(t[3], [0, 0, 0, 1]) or not np.allclose(
            t[:3, :3] @ t[:3, :3].T, np.eye(3), atol=1e-6
        ):
            raise PlanningError(
                "world_from_local must be a rigid transform (rotation + translation)"
            )
        t.setflags(write=False)
        object.__setattr__(self, "world_from_local", t)

    def local_m(self, world_m: np.ndarray) -> np.ndarray:
        """(3,) world NED -> (3,) the drone's local NED."""
        r, p = self.world_from_local[:3, :3], self.world_from_local[:3, 3]
        return np.asarray(r.T @ (np.asarray(world_m, dtype=float) - p))


def to_drone_frame(plan: MissionPlan, frame: DroneFrame) -> MissionPlan:
    """The same plan with positions in the drone's local frame around frame.origin."""
    items = tuple(
        it if it.position_m is None else replace(it, position_m=frame.local_m(it.position_m))
        for it in plan.items
    )
    start = None if plan.start_m is None else frame.local_m(plan.start_m)
    return MissionPlan(
        sysid=plan.sysid,
        items=items,
        origin=frame.origin,
        home_m=frame.local_m(plan.home_m),
        start_m=start,
    )
