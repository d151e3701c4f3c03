"""g2o pose-graph files (VERTEX_SE2 / EDGE_SE2, VERTEX_SE3:QUAT / EDGE_SE3:QUAT).

gtsam.readG2o reads the same files but stops at the first surprise without saying where;
this reader checks every line and names the bad one (file:line), so a caller can skip it
(`strict=False` collects the errors) and keep the rest of the graph. The information
matrices are converted to covariances in GTSAM's tangent order (Pose3 rotation first).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from droneswarm.mapping.errors import MappingError
from droneswarm.mapping.geometry import matrix_from_quat_wxyz, planar_pose

_G2O_TO_GTSAM_SE3 = [3, 4, 5, 0, 1, 2]  # g2o info order (x y z rx ry rz) -> GTSAM (r, t)


@dataclass
class PoseGraphData:
    """A pose graph: initial poses by id (4, 4) and edges (i, j, rel (4, 4), cov)."""

    dim: int
    poses: dict[int, np.ndarray] = field(default_factory=dict)
    edges: list[tuple[int, int, np.ndarray, np.ndarray]] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)  # rejected lines when not strict


def _upper_to_full(vals: np.ndarray, n: int) -> np.ndarray:
    m = np.zeros((n, n))
    iu = np.triu_indices(n)
    m[iu] = vals
    m[(iu[1], iu[0])] = vals
    return m


def _parse_line(tokens: list[str], dim_hint: int | None) -> tuple[str, int, tuple]:
    tag = tokens[0]
    nums = np.array([float(x) for x in tokens[1:]])
    if not np.all(np.isfinite(nums)):
        raise ValueError("non-finite number")
    if tag == "VERTEX_SE2":
        if len(nums) != 4:
            raise ValueError(f"VERTEX_SE2 needs 4 numbers, got {len(nums)}")
        return tag, 2, (int(nums[0]), planar_pose(*nums[1:4]))
    if tag == "EDGE_SE2":
        if len(nums) != 11:
            raise ValueError(f"EDGE_SE2 needs 11 numbers, got {len(nums)}")
        info = _upper_to_full(nums[5:11], 3)
        return tag, 2, (int(nums[0]), int(nums[1]), planar_pose(*nums[2:5]), info)
    if tag == "VERTEX_SE3:QUAT":
        if len(nums) != 8:
            raise ValueError(f"VERTEX_SE3:QUAT needs 8 numbers, got {len(nums)}")
        t = np.eye(4)
        t[:3, :3] = matrix_from_quat_wxyz(np.r_[nums[7], nums[4:7]])
        t[:3, 3] = nums[1:4]
        return tag, 3, (int(nums[0]), t)
    if tag == "EDGE_SE3:QUAT":
        if len(nums) != 30:
            raise ValueError(f"EDGE_SE3:QUAT needs 30 numbers, got {len(nums)}")
        t = np.eye(4)
        t[:3, :3] = matrix_from_quat_wxyz(np.r_[nums[8], nums[5:8]])
        t[:3, 3] = nums[2:5]
        info = _upper_to_full(nums[9:30], 6)[np.ix_(_G2O_TO_GTSAM_SE3, _G2O_TO_GTSAM_SE3)]
        return tag, 3, (int(nums[0]), int(nums[1]), t, info)
    raise ValueError(f"unknown record {tag!r}")


def read_g2o(path: str | Path, strict: bool = True) -> PoseGraphData:
    """Read a 2D or 3D g2o file; MappingError names a malformed line (file:line).

    strict=False skips bad lines (listed in `.errors`) and edges whose vertices are missing.
    """
    path = Path(path)
    try:
        lines = path.read_text().splitlines()
    except OSError as e:
        raise MappingError(f"{path}: cannot read ({e})") from None
    data: PoseGraphData | None = None
    errors: list[str] = []
    pending: list[tuple[int, tuple[int, int, np.ndarray, np.ndarray]]] = []
    for lineno, line in enumerate(lines, 1):
        tokens = line.split()
        if not tokens or tokens[0].startswith("#") or tokens[0] == "FIX":
            continue
        try:
            tag, dim, rec = _parse_line(tokens, None if data is None else data.dim)
            if data is None:
                data = PoseGraphData(dim=dim)
            elif dim != data.dim:
                raise ValueError(f"{tag} in a {data.dim}D file")
            if isinstance(rec[1], np.ndarray) and len(rec) == 2:
                vid, pose = int(rec[0]), rec[1]
                if vid in data.poses:
                    raise ValueError(f"vertex {vid} defined twice")
                data.poses[vid] = pose
            else:
                i, j, rel, info = int(rec[0]), int(rec[1]), rec[2], rec[3]
                try:
                    cov = np.linalg.inv(info)
                    np.linalg.cholesky(cov)
                except np.linalg.LinAlgError:
                    raise ValueError("information matrix is not positive definite") from None
                pending.append((lineno, (i, j, rel, 0.5 * (cov + cov.T))))
        except ValueError as e:
            msg = f"{path.name}:{lineno}: malformed line ({e}): {line.strip()[:80]!r}"
            if strict:
                raise MappingError(msg) from None
            errors.append(msg)
    if data is None:
        raise MappingError(f"{path}: no vertices or edges")
    for lineno, (i, j, rel, cov) in pending:
        if i not in data.poses or j not in data.poses or i == j:
            msg = f"{path.name}:{lineno}: edge {i} -> {j} refers to a missing vertex"
            if strict:
                raise MappingError(msg)
            errors.append(msg)
            continue
        data.edges.append((i, j, rel, cov))
    data.errors = errors
    return data
