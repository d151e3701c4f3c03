"""Which drones a planner may use, read from a WorldModel snapshot."""

from __future__ import annotations

import numpy as np

from droneswarm.world import DroneEstimate, WorldModel


def usable_drones(
    world: WorldModel, *, include_faulty: bool = False, require_link: bool = True
) -> dict[int, DroneEstimate]:
    """Drones fit to fly a new plan: link up and not flagged faulty (unless asked), by sysid."""
    return {
        sysid: d
        for sysid, d in sorted(world.drones.items())
        if (include_faulty or not d.faulty) and (d.link_ok or not require_link)
    }


def positions_m(drones: dict[int, DroneEstimate]) -> dict[int, np.ndarray]:
    """sysid -> (3,) world NED position, for planners that take positions."""
    return {sysid: np.array(d.position_m, dtype=float) for sysid, d in drones.items()}
