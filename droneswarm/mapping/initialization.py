"""Initial guesses of a pose graph: composed odometry, chordal relaxation, LAGO (GTSAM).

A pose graph's optimum depends on where LM starts: from composed odometry a long or 3D
trajectory can end in a worse local minimum than from a chordal start (torus3D). The three
starts here work on an edge list (i, j, rel (4, 4), cov) over integer vertex ids:
- `compose`: a spanning tree from the lowest id, odometry (j = i + 1) edges first, then
  breadth first (what GTSAM's readG2o users do when a file has no vertices);
- `chordal`: GTSAM's InitializePose3 (chordal rotations, then one Gauss-Newton step on the
  full poses); a 2D graph is lifted to planar Pose3 and projected back;
- `lago`: GTSAM's LAGO (2D only; it takes only the variances of each edge, its start is
  refined by the full covariances afterwards).
Each returns (n, 4, 4)-shaped dict id -> pose; vertices in a component not linked to the
lowest id start at the origin of their own component (the caller reports it).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence

import gtsam
import numpy as np

from droneswarm.mapping.errors import MappingError
from droneswarm.mapping.geometry import from_gtsam, inverse, project_yaw, to_pose2, to_pose3

Edge = tuple[int, int, np.ndarray, np.ndarray]
METHODS = ("odometry", "chordal", "lago")


def compose(ids: Sequence[int], edges: Sequence[Edge]) -> tuple[dict[int, np.ndarray], int]:
    """Poses by composing a spanning tree of edges; also the number of components."""
    adj: dict[int, list[tuple[int, int, np.ndarray]]] = {int(i): [] for i in ids}
    for n, (i, j, rel, _) in enumerate(edges):
        rank = 0 if abs(j - i) == 1 else 1
        adj[i].append((rank * len(edges) + n, j, rel))
        adj[j].append((rank * len(edges) + n, i, inverse(rel)))
    for v in adj.values():
        v.sort(key=lambda x: x[0])
    poses: dict[int, np.ndarray] = {}
    components = 0
    for start in sorted(adj):
        if start in poses:
            continue
        components += 1
        poses[start] = np.eye(4)
        queue = deque([start])
        while queue:
            a = queue.popleft()
            for _, b, rel in adj[a]:
                if b not in poses:
                    poses[b] = poses[a] @ rel
                    queue.append(b)
    return poses, components


def graph_of(edges: Sequence[Edge], dim: int, anchor: int,
             anchor_pose: np.ndarray | None = None,
             diagonal: bool = False) -> gtsam.NonlinearFactorGraph:
    """GTSAM graph of the edges (Gaussian; diagonal: only the variances, as LAGO needs)
    plus a tight prior on `anchor`."""
    g = gtsam.NonlinearFactorGraph()
    for i, j, rel, cov in edges:
        c = np.asarray(cov, dtype=float)
        model = (gtsam.noiseModel.Diagonal.Sigmas(np.sqrt(np.diag(c))) if diagonal
                 else gtsam.noiseModel.Gaussian.Covariance(c))
        if dim == 2:
            g.add(gtsam.BetweenFactorPose2(i, j, to_pose2(rel), model))
        else:
            g.add(gtsam.BetweenFactorPose3(i, j, to_pose3(rel), model))
    pose = np.eye(4) if anchor_pose is None else anchor_pose
    if dim == 2:
        g.add(gtsam.PriorFactorPose2(anchor, to_pose2(pose),
                                     gtsam.noiseModel.Isotropic.Sigma(3, 1e-6)))
    else:
        g.add(gtsam.PriorFactorPose3(anchor, to_pose3(pose),
                                     gtsam.noiseModel.Isotropic.Sigma(6, 1e-6)))
    return g


# out-of-plane variance (roll, pitch, z) of a lifted 2D edge, relative to the edge's
# smallest in-plane variance: stiff enough to keep the lift planar, loose enough that the
# linear system stays well conditioned. An absolute 1e-6 made GTSAM's chordal step
# indeterminate on city10000 (unit information, 10,000 poses) and on any graph whose
# edges are more precise than 1 mm (tests/mapping/test_initialization.py).
PLANAR_VARIANCE_RATIO = 1e-2


def _lift(edges: Sequence[Edge]) -> list[Edge]:
    """2D edges as planar 3D edges: cov (3, 3) [x y th] -> (6, 6) [rx ry rz x y z].

    The lift is scale-free: scaling every covariance by s scales every lifted one by s.
    """
    out = []
    idx = [3, 4, 2]
    for i, j, rel, cov in edges:
        c = np.asarray(cov, dtype=float)
        v = PLANAR_VARIANCE_RATIO * float(np.min(np.diag(c)))
        c6 = np.diag([v, v, 0.0, 0.0, 0.0, v])
        c6[np.ix_(idx, idx)] = c
        out.append((i, j, rel, c6))
    return out


def normalised(edges: Sequence[Edge]) -> list[Edge]:
    """The edges with every covariance divided by one scale (the median of the edges'
    smallest variances), so that it is about 1.

    A start does not depend on a common scale of the covariances, but GTSAM's linear
    solves do: its chordal step found graphs with edges more precise than about 1e-4
    (in metres or radians) indeterminate. Raises MappingError for a covariance with a
    diagonal that is not finite and positive.
    """
    if not edges:
        return []
    diags = [np.diag(np.asarray(c, dtype=float)) for _, _, _, c in edges]
    smallest = np.array([float(np.min(d)) for d in diags])
    finite = np.array([bool(np.isfinite(d).all()) for d in diags])
    bad = np.flatnonzero(~(finite & (smallest > 0)))
    if bad.size:
        i, j, _, _ = edges[int(bad[0])]
        raise MappingError(f"edge {i} -> {j}: covariance diagonal not finite and positive "
                           f"({bad.size} such edges)")
    scale = float(np.median(smallest))
    return [(i, j, rel, np.asarray(c, dtype=float) / scale) for i, j, rel, c in edges]


def chordal(ids: Sequence[int], edges: Sequence[Edge], dim: int) -> dict[int, np.ndarray]:
    """Chordal-relaxation start (GTSAM InitializePose3); raises MappingError on failure."""
    anchor = min(ids)
    edges = normalised(edges)
    e3 = _lift(edges) if dim == 2 else edges
    try:
        v = gtsam.InitializePose3.initialize(graph_of(e3, 3, anchor))
    except (RuntimeError, ValueError, IndexError) as e:
        raise MappingError(f"chordal initialisation failed: {str(e).strip()[:120]}") from None
    out = {}
    for i in ids:
        t = from_gtsam(v.atPose3(i)) if v.exists(i) else np.eye(4)
        out[int(i)] = project_yaw(t) if dim == 2 else t
    if dim == 2:
        for t in out.values():
            t[2, 3] = 0.0
    return out


def lago(ids: Sequence[int], edges: Sequence[Edge]) -> dict[int, np.ndarray]:
    """LAGO start (2D only); raises MappingError on failure."""
    anchor = min(ids)
    try:
        v = gtsam.lago.initialize(graph_of(normalised(edges), 2, anchor, diagonal=True))
    except (RuntimeError, ValueError, IndexError) as e:  # IndexError: a disconnected graph
        raise MappingError(f"LAGO initialisation failed: {str(e).strip()[:120]}") from None
    return {int(i): from_gtsam(v.atPose2(i)) if v.exists(i) else np.eye(4) for i in ids}


def initial_poses(method: str, ids: Sequence[int], edges: Sequence[Edge],
                  dim: int) -> dict[int, np.ndarray]:
    """Poses id -> (4, 4) by `method` in METHODS (lago: 2D only)."""
    if method == "odometry":
        return compose(ids, edges)[0]
    if method == "chordal":
        return chordal(ids, edges, dim)
    if method == "lago":
        if dim != 2:
            raise MappingError("LAGO initialisation is 2D only")
        return lago(ids, edges)
    raise MappingError(f"unknown initialisation {method!r}, use one of {METHODS}")
