"""Scenarios of any fleet size: the default field with N drones on a grid.

For scaling runs (4, 16, 64, ... drones) that keep the default world (tags, target,
survey) and vary only the fleet. Vehicle specs cycle through the base scenario's own
vehicles, so a 64-drone fleet has the same mix of GPS, liar and GPS-denied drones as
the 4-drone one (set `faults=False` for honest GPS drones with clean links).
"""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path
from typing import Any

from sitl.scenario import Scenario, ScenarioError, default_scenario_path, load_scenario

MAX_VEHICLES = 250  # sysids 1..250


def grid_fleet(
    n: int,
    base: str | Path | dict[str, Any] | None = None,
    *,
    faults: bool = True,
    spacing_m: float = 5.0,
) -> Scenario:
    """The base scenario (default.json) with n vehicles, sysids 1..n, on a grid.

    The grid starts where the base's first vehicle starts and runs east, spacing_m apart,
    in rows of ceil(sqrt(n)) going south (so no drone starts on another).
    """
    if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= MAX_VEHICLES:
        raise ScenarioError(f"n: expected 1..{MAX_VEHICLES} vehicles, got {n!r}")
    if base is None:
        base = default_scenario_path()
    data = copy.deepcopy(base) if isinstance(base, dict) else json.loads(Path(base).read_text())
    templates = data.get("vehicles") or [{"sysid": 1}]
    origin = templates[0].get("start_ned_m", [0.0, 0.0, 0.0])
    side = math.ceil(math.sqrt(n))
    vehicles = []
    for i in range(n):
        v = copy.deepcopy(templates[i % len(templates)])
        if not faults:
            v = {k: val for k, val in v.items() if k in ("start_yaw_deg", "camera", "limits")}
            if "camera" in v:
                v["camera"] = {
                    k: val
                    for k, val in v["camera"].items()
                    if k not in ("bias_m", "bias_frame", "reported_std_m")
                }
        v["sysid"] = i + 1
        v["start_ned_m"] = [
            origin[0] - spacing_m * (i // side),
            origin[1] + spacing_m * (i % side),
            origin[2],
        ]
        vehicles.append(v)
    data["vehicles"] = vehicles
    data["name"] = f"{data.get('name', 'scenario')}-{n}"
    return load_scenario(data)
