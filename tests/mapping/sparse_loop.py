"""A seeded sparse 2D loop with one wrong closure (as gtsam's pose2example splits).

Eleven poses, 1 m steps with two left turns; two true closures (3 -> 10, 5 -> 9) and one
wrong one, 0 -> 7, whose measurement is the true relative pose moved by `offset`
(x_m, y_m, yaw_rad). Split among three robots in id order (4 / 3 / 4 poses), every pair of
robots is linked by odometry and shares at most one closure: a closure there is the only
edge that closes its cycle, so it bends the estimate that holds it towards itself.
"""

from __future__ import annotations

import numpy as np

from droneswarm.mapping.g2o import PoseGraphData
from droneswarm.mapping.geometry import inverse, yaw_pose

WRONG = (0, 7)  # the wrong closure's vertices


def sparse_loop(offset: tuple[float, float, float], seed: int = 0, sigma_m: float = 0.03,
                sigma_rad: float = 0.03, stated_factor: float = 25.0
                ) -> tuple[PoseGraphData, PoseGraphData]:
    """(clean, with the wrong closure): the same vertices (composed odometry) and edges,
    noise sigma_m / sigma_rad, stated covariance stated_factor times the true one."""
    rng = np.random.default_rng(seed)
    turns_rad = {3: np.pi / 2, 7: np.pi / 2}
    true = [yaw_pose(np.zeros(3), 0.0)]
    for i in range(10):
        true.append(true[-1] @ yaw_pose(np.r_[1.0, 0.0, 0.0], turns_rad.get(i, 0.0)))
    cov = stated_factor * np.diag([sigma_m**2, sigma_m**2, sigma_rad**2])

    def measure(i: int, j: int) -> np.ndarray:
        noise = yaw_pose(np.r_[rng.normal(0.0, sigma_m, 2), 0.0], rng.normal(0.0, sigma_rad))
        return np.asarray(inverse(true[i]) @ true[j] @ noise)

    edges = [(i, i + 1, measure(i, i + 1), cov) for i in range(10)]
    edges += [(3, 10, measure(3, 10), cov), (5, 9, measure(5, 9), cov)]
    a, b = WRONG
    wrong = inverse(true[a]) @ true[b] @ yaw_pose(np.r_[offset[0], offset[1], 0.0], offset[2])
    poses = {0: true[0]}
    for i, j, rel, _ in edges[:10]:
        poses[j] = poses[i] @ rel
    return (PoseGraphData(dim=2, poses=poses, edges=list(edges)),
            PoseGraphData(dim=2, poses=dict(poses), edges=[*edges, (a, b, wrong, cov)]))
