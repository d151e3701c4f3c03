"""The world pipeline: per-drone records -> a pure world build -> an immutable WorldModel.

    droneswarm.world          the model types (WorldModel, DroneEstimate, LandmarkEstimate,
                              TargetEstimate): a leaf, imported by every layer that reads a
                              world model (missions, logs) without pulling in the build
    droneswarm.world.records  DroneRecord / DroneInputs: what one drone contributed so far
    droneswarm.world.build    build_world: the world model as a pure function of the inputs
"""

from droneswarm.world.model import DroneEstimate, LandmarkEstimate, TargetEstimate, WorldModel

__all__ = ["DroneEstimate", "LandmarkEstimate", "TargetEstimate", "WorldModel"]
