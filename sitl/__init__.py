"""sitl: the bundled simulated fleet that droneswarm flies against.

Each simulated vehicle is a MAVLink 2 system (PX4 flavour) on its own UDP port on
127.0.0.1; see sitl.fleet for the port layout and sitl.scenario for what a run contains.
`SimFleet` is imported lazily, so reading a scenario does not load OpenCV and MAVLink.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from sitl.scenario import Scenario, ScenarioError, default_scenario_path, load_scenario

if TYPE_CHECKING:
    from sitl.fleet import SimFleet

__all__ = ["Scenario", "ScenarioError", "SimFleet", "default_scenario_path", "load_scenario"]


def __getattr__(name: str) -> Any:
    if name == "SimFleet":
        from sitl.fleet import SimFleet

        return SimFleet
    raise AttributeError(f"module 'sitl' has no attribute {name!r}")
