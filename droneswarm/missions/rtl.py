"""Coming home: the end of every plan, and a plan that only returns each drone to launch."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Literal

import numpy as np

from droneswarm.geo import GeoOrigin
from droneswarm.missions.model import MissionItem, MissionPlan, vector3

Ending = Literal["rtl", "land", "none"]
ENDINGS: tuple[Ending, ...] = ("rtl", "land", "none")


def ending_items(end: Ending, home_m: np.ndarray) -> list[MissionItem]:
    """RTL (the autopilot flies home and lands), LAND at home, or nothing (hold there)."""
    if end == "rtl":
        return [MissionItem.rtl()]
    if end == "land":
        return [MissionItem.land(home_m)]
    return []


def plan_rtl(
    homes_m: Mapping[int, object],
    origin: GeoOrigin,
    starts_m: Mapping[int, object] | None = None,
) -> dict[int, MissionPlan]:
    """One plan per drone holding a single RTL item. homes_m / starts_m: sysid -> (3,) NED."""
    plans: dict[int, MissionPlan] = {}
    for sysid, home in sorted(homes_m.items()):
        start = None if starts_m is None or sysid not in starts_m else starts_m[sysid]
        plans[sysid] = MissionPlan(
            sysid=sysid,
            items=(MissionItem.rtl(),),
            origin=origin,
            home_m=vector3(home, f"homes_m[{sysid}]"),
            start_m=None if start is None else vector3(start, f"starts_m[{sysid}]"),
        )
    return plans
