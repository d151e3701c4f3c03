"""Result types of a merge: per-constraint decisions and the merged map."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class ConstraintReport:
    """One provisional inter-robot constraint and what the merge decided.

    kind "closure": edge `item` of drone_id's submap to other_drone's keyframe;
    kind "landmark": drone_id's observations of tag `item` (a tag other drones saw too).
    status: "accepted", "rejected" or "pending" (a key not received yet).
    chi2: its normalised squared residual at the final estimate (nan when not evaluated).
    """

    kind: str
    drone_id: int
    item: int
    other_drone: int
    status: str
    reason: str = ""
    chi2: float = float("nan")

    @property
    def accepted(self) -> bool:
        return self.status == "accepted"


@dataclass
class MergeResult:
    """The merged map. Poses are (4, 4) world NED; covariances in GTSAM tangent order.

    world_from_local[d] (4, 4) maps drone d's local odometry frame into the world, taken at
    its latest keyframe (where the drone is now). landmark_cov[t] (3, 3) m^2;
    latest_pose_cov[d] (6, 6) (Pose2: (3, 3)) for the latest keyframe of each drone;
    observed_pose_cov[d][k] the same for each keyframe k of drone d that holds a tag
    observation (what the world model weighs that drone's observations with).
    frame_reasons[d]: why drone d's frame is not known (or was ambiguous), when it is so.
    converged = False with poses: LM hit its cap (message says what was tried).
    """

    world_from_local: dict[int, np.ndarray] = field(default_factory=dict)
    frame_known: dict[int, bool] = field(default_factory=dict)
    frame_reasons: dict[int, str] = field(default_factory=dict)  # why not known / in doubt
    keyframe_poses_world: dict[int, np.ndarray] = field(default_factory=dict)
    keyframe_times_us: dict[int, np.ndarray] = field(default_factory=dict)
    landmarks_world: dict[int, np.ndarray] = field(default_factory=dict)
    landmark_cov: dict[int, np.ndarray] = field(default_factory=dict)
    latest_pose_cov: dict[int, np.ndarray] = field(default_factory=dict)
    observed_pose_cov: dict[int, dict[int, np.ndarray]] = field(default_factory=dict)
    constraints: list[ConstraintReport] = field(default_factory=list)
    rejected_closures_per_drone: dict[int, int] = field(default_factory=dict)
    converged: bool = True
    message: str = ""
    incremental: bool = False
    iterations: int = 0
    final_error: float = float("nan")
    wall_time_s: float = 0.0

    def accepted(self) -> list[ConstraintReport]:
        return [c for c in self.constraints if c.status == "accepted"]

    def rejected(self) -> list[ConstraintReport]:
        return [c for c in self.constraints if c.status == "rejected"]
