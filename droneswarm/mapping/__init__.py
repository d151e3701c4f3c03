"""droneswarm.mapping: local submaps and their robust pose-graph merge in GTSAM.

Each drone keeps a LocalMap (keyframes, odometry edges, tag observations) and ships a
compact Submap (full or delta, exactly once); a MapMerger aligns the drones' unknown
frames from shared tags and closures (PCM consensus + closed-form Umeyama fit), solves
one factor graph (batch LM or ISAM2), rejects the constraints that disagree, and returns a
MergeResult with poses, frames, landmarks and marginal covariances. NED metres.

Merging two submaps:

    from droneswarm.mapping import LocalMap, MapMerger, MappingConfig
    merger = MapMerger(MappingConfig())
    for local_map in (map_a, map_b):  # LocalMap(drone_id, config) fed with odometry + tags
        merger.add_submap(local_map.submap().to_bytes())  # bytes cross the radio link
    result = merger.optimize()  # result.world_from_local[b], result.landmarks_world[tag]
"""

from droneswarm.mapping.config import MappingConfig
from droneswarm.mapping.errors import MappingError
from droneswarm.mapping.g2o import PoseGraphData, read_g2o
from droneswarm.mapping.local_map import LocalMap
from droneswarm.mapping.merger import MapMerger
from droneswarm.mapping.results import ConstraintReport, MergeResult
from droneswarm.mapping.submap import EdgeKind, Submap

__all__ = [
    "ConstraintReport",
    "EdgeKind",
    "LocalMap",
    "MapMerger",
    "MappingConfig",
    "MappingError",
    "MergeResult",
    "PoseGraphData",
    "Submap",
    "read_g2o",
]
