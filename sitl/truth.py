"""Ground truth of a running fleet: what only the simulator knows, for tests and scoring.

Nothing here is sent over MAVLink. The supervisor's demo uses it to print errors against
truth (landmark error, trajectory error, target track error).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from droneswarm.geo import GeoOrigin
from sitl.vehicle import SimVehicle
from sitl.world import TargetMotion, World


class GroundTruth:
    """Read-only views of the world and of each vehicle's true state."""

    def __init__(self, world: World, origin: GeoOrigin, vehicles: Mapping[int, SimVehicle]):
        self._world = world
        self._vehicles = vehicles
        self.origin = origin

    @property
    def tags(self) -> dict[int, np.ndarray]:
        """tag id -> (3,) world NED position (copies)."""
        return {i: p.copy() for i, p in self._world.tags.items()}

    @property
    def tag_size_m(self) -> float:
        return self._world.tag_size_m

    @property
    def targets(self) -> dict[int, TargetMotion]:
        return dict(self._world.targets)

    def target_position_m(self, target_id: int, time_us: int) -> np.ndarray:
        """(3,) world NED position of a target at sim time time_us."""
        return self._world.targets[target_id].position_m(time_us / 1e6)

    def _v(self, sysid: int) -> SimVehicle:
        try:
            return self._vehicles[sysid]
        except KeyError:
            raise KeyError(f"no vehicle with sysid {sysid}") from None

    def world_from_local(self, sysid: int) -> np.ndarray:
        """(4,4) the vehicle's local odometry frame (yaw offset, origin) into the world."""
        return self._v(sysid).odom.world_from_local.copy()

    def position_world_m(self, sysid: int) -> np.ndarray:
        """(3,) the vehicle's true world NED position now."""
        return self._v(sysid).position_world_m

    def yaw_world_rad(self, sysid: int) -> float:
        return float(self._v(sysid).mc.yaw_rad)

    def odometry_error_m(self, sysid: int) -> np.ndarray:
        """(3,) local-frame estimate minus truth (the accumulated drift) now."""
        return self._v(sysid).odom.offset_m.copy()

    def trajectory(self, sysid: int) -> tuple[np.ndarray, np.ndarray]:
        """(times_us (N,), world NED positions (N,3)), sampled every 100 ms of sim time."""
        v = self._v(sysid)
        times = np.array(v.traj_times_us, dtype=np.int64)
        pos = np.array(v.traj_positions_m, dtype=float).reshape(-1, 3)
        return times, pos
