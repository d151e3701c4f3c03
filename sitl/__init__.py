"""sitl: the bundled simulated fleet that droneswarm flies against.

Each simulated vehicle is a MAVLink 2 system (PX4 flavour) on its own UDP port on
127.0.0.1; see sitl.fleet for the port layout and sitl.scenario for what a run contains.
"""

from sitl.fleet import SimFleet
from sitl.scenario import Scenario, ScenarioError, default_scenario_path, load_scenario

__all__ = ["Scenario", "ScenarioError", "SimFleet", "default_scenario_path", "load_scenario"]
