"""A seeded 2D pose graph whose stated covariances are looser than its noise (as gtsam's
w100 family states 1 m / 1 rad per step where the residuals show 20-30x less).

A walk on a unit grid (steps of 1 m, turns of +-90 degrees) revisits its nodes; each
revisit (same node, at least `min_gap` steps apart) is a loop closure. Every edge's
measurement is the true relative pose with Gaussian noise sigma_m / sigma_rad; the stated
covariance is `stated_factor` times the true one.
"""

from __future__ import annotations

import numpy as np

from droneswarm.mapping.g2o import PoseGraphData
from droneswarm.mapping.geometry import inverse, yaw_pose


def loose_grid_graph(seed: int, n_poses: int = 150, side_m: int = 5, sigma_m: float = 0.05,
                     sigma_rad: float = 0.05, stated_factor: float = 400.0,
                     min_gap: int = 4, max_closures_per_pose: int = 2) -> PoseGraphData:
    """PoseGraphData (2D) of n_poses on a side_m x side_m grid; vertices are the composed
    noisy odometry; edges (i, j) with i < j: odometry (j = i + 1) and revisit closures."""
    rng = np.random.default_rng(seed)
    xy = np.zeros(2, dtype=np.int64)
    heading = 0  # quarter turns
    true = []
    steps = [np.array([1, 0]), np.array([0, 1]), np.array([-1, 0]), np.array([0, -1])]
    for _ in range(n_poses):
        true.append(yaw_pose(np.r_[xy.astype(float), 0.0], heading * np.pi / 2))
        for _ in range(8):  # turn until the step stays on the grid
            turn = int(rng.choice([0, 0, 1, -1]))
            nxt = xy + steps[(heading + turn) % 4]
            if np.all((nxt >= 0) & (nxt < side_m)):
                heading = (heading + turn) % 4
                xy = nxt
                break
        else:
            heading = (heading + 2) % 4
            xy = xy + steps[heading]
    cov_true = np.diag([sigma_m**2, sigma_m**2, sigma_rad**2])
    cov_stated = stated_factor * cov_true

    def measure(i: int, j: int) -> np.ndarray:
        noise = yaw_pose(np.r_[rng.normal(0.0, sigma_m, 2), 0.0], rng.normal(0.0, sigma_rad))
        return np.asarray(inverse(true[i]) @ true[j] @ noise)

    edges = [(i, i + 1, measure(i, i + 1), cov_stated) for i in range(n_poses - 1)]
    for j in range(n_poses):
        seen = 0
        for i in range(j - min_gap, -1, -1):
            if seen < max_closures_per_pose and np.allclose(true[i][:2, 3], true[j][:2, 3]):
                edges.append((i, j, measure(i, j), cov_stated))
                seen += 1
    poses = {0: true[0]}
    for i, j, rel, _ in edges[: n_poses - 1]:
        poses[j] = poses[i] @ rel
    return PoseGraphData(dim=2, poses=poses, edges=edges)
