"""Pose-graph files: g2o (VERTEX_SE2 / EDGE_SE2, VERTEX_SE3:QUAT / EDGE_SE3:QUAT) and TORO
(VERTEX2 / EDGE2, VERTEX3 / EDGE3, EQUIV).

gtsam.readG2o reads the same files but stops at the first surprise without saying where;
this reader checks every line and names the bad one (file:line). What it does with the
surprises real files hold (all counted in the result, nothing dropped silently):
- a malformed line raises MappingError (strict) or is skipped and listed in `.errors`;
- an edge whose information matrix is not positive definite is refused (that edge only,
  listed in `.refused` with its line) and the rest kept, strict or not;
- an edge j -> i with j > i is stored as i -> j (measurement inverted, covariance moved by
  the adjoint), counted in `.reversed`; repeated edges are kept (independent measurements)
  and counted in `.duplicates`;
- vertices the file does not give (no VERTEX lines at all, or an edge to an unknown id)
  are composed from the edges (droneswarm.mapping.initialization.compose), counted in
  `.composed`; `.components` says how many pieces the edges leave.
Information matrices become covariances in GTSAM's tangent order (Pose3 rotation first).
What a file can hold but a pose graph cannot, refused for the whole file (strict or not,
since dropping it would leave a different graph), naming the file, line and record:
- landmark records (BR, LANDMARK2, VERTEX_XY, EDGE_SE2_XY, VERTEX_TRACKXYZ,
  EDGE_SE3_TRACKXYZ, PARAMS_SE3OFFSET, ...);
- EDGE2 lines that are not TORO's 11 numbers (GTSAM's multi-hypothesis city10000 layout,
  `i 1 j 0 n` then n poses, has 8 or 11 numbers and no information matrix);
- EDGE2 information whose order cannot be told apart: files in the wild put g2o's order
  (I11 I12 I13 I22 I23 I33) under TORO's tag (I11 I12 I22 I33 I13 I23). The order is
  chosen per file, as the one under which more EDGE2 matrices are positive definite
  (`.edge2_order`); a file where both orders give positive definite matrices on every
  line is refused.
EDGE3 lines without an information matrix (TORO 3D files such as sphere_smallnoise) are
refused unless `unit_information=True`, which assumes the identity as TORO does and counts
them in `.unit_information`. TORO's EQUIV hints (two vertices are the same place) are
counted in `.equivalences` and not applied: the edge between the two carries the
measurement; hints with no such edge are counted in `.equivalences_without_edge`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from droneswarm.mapping.errors import MappingError
from droneswarm.mapping.geometry import planar_pose, to_gtsam
from droneswarm.mapping.initialization import compose
from droneswarm.rotations import euler_to_matrix, quat_wxyz_to_matrix

_G2O_TO_GTSAM_SE3 = [3, 4, 5, 0, 1, 2]  # g2o info order (x y z rx ry rz) -> GTSAM (r, t)
_TORO2_INFO = [(0, 0), (0, 1), (1, 1), (2, 2), (0, 2), (1, 2)]  # I11 I12 I22 I33 I13 I23


@dataclass
class PoseGraphData:
    """A pose graph: poses by id (4, 4) and edges (i, j, rel (4, 4), cov), i < j."""

    dim: int
    poses: dict[int, np.ndarray] = field(default_factory=dict)
    edges: list[tuple[int, int, np.ndarray, np.ndarray]] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)  # malformed lines skipped (not strict)
    refused: list[str] = field(default_factory=list)  # edges refused (information not PD)
    edge_lines: list[int] = field(default_factory=list)  # file line of each kept edge
    reversed: int = 0
    duplicates: int = 0
    composed: int = 0  # vertices composed from the edges (not in the file)
    components: int = 1
    edge2_order: str = ""  # "toro" or "g2o": the information order of the EDGE2 lines
    unit_information: int = 0  # edges without information, identity assumed
    equivalences: int = 0  # TORO EQUIV hints (not applied)
    equivalences_without_edge: int = 0

    def summary(self) -> str:
        """One line: what was read and what was repaired or refused."""
        return (f"{self.dim}D, {len(self.poses)} vertices ({self.composed} composed), "
                f"{len(self.edges)} edges ({self.reversed} reversed, {self.duplicates} "
                f"duplicate, {len(self.refused)} refused: information not positive definite), "
                f"{len(self.errors)} malformed lines skipped, {self.components} component(s)"
                + (f", EDGE2 information in {self.edge2_order} order" if self.edge2_order
                   else "")
                + (f", {self.unit_information} edges without information (identity "
                   "assumed)" if self.unit_information else "")
                + (f", {self.equivalences} EQUIV hints not applied "
                   f"({self.equivalences_without_edge} without an edge)"
                   if self.equivalences else ""))


_TRIU = {n: np.triu_indices(n) for n in (3, 6)}


def _upper_to_full(vals: np.ndarray, n: int) -> np.ndarray:
    m = np.zeros((n, n))
    iu = _TRIU[n]
    m[iu] = vals
    m[(iu[1], iu[0])] = vals
    return m


def _quat_pose(xyz: np.ndarray, qxyzw: np.ndarray) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = quat_wxyz_to_matrix(np.r_[qxyzw[3], qxyzw[:3]])
    t[:3, 3] = xyz
    return t


def _rpy_pose(xyz: np.ndarray, rpy: np.ndarray) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = euler_to_matrix(float(rpy[0]), float(rpy[1]), float(rpy[2]))
    t[:3, 3] = xyz
    return t


_COUNTS = {"VERTEX_SE2": 4, "EDGE_SE2": 11, "VERTEX2": 4, "EDGE2": 11,
           "VERTEX_SE3:QUAT": 8, "EDGE_SE3:QUAT": 30, "VERTEX3": 7, "EDGE3": 29}
_EDGE3_BARE = 8  # EDGE3 i j x y z roll pitch yaw, no information (TORO 3D)

_NOT_POSE_GRAPH = {  # records of landmark files: refused for the whole file
    "BR": "a bearing-range landmark measurement",
    "LANDMARK": "a landmark measurement", "LANDMARK2": "a 2D landmark measurement",
    "VERTEX_XY": "a 2D landmark vertex", "EDGE_SE2_XY": "a 2D landmark measurement",
    "EDGE_BEARING_SE2_XY": "a 2D bearing landmark measurement",
    "VERTEX_TRACKXYZ": "a 3D landmark vertex",
    "EDGE_SE3_TRACKXYZ": "a 3D landmark measurement",
    "EDGE_SE3_XYZ": "a 3D landmark measurement",
    "PARAMS_SE3OFFSET": "a sensor offset of landmark measurements",
}


def _edge2_info(vals: np.ndarray, order: str) -> np.ndarray:
    """(3, 3) information of EDGE2's six numbers in TORO's or g2o's order."""
    return _edge2_infos(np.asarray(vals, dtype=float)[None], order)[0]


def _edge2_infos(vals: np.ndarray, order: str) -> np.ndarray:
    """(n, 3, 3) informations of n EDGE2 lines' six numbers (n, 6)."""
    pairs = _TORO2_INFO if order == "toro" else [
        (int(i), int(j)) for i, j in zip(*_TRIU[3], strict=True)]
    m = np.zeros((len(vals), 3, 3))
    for k, (i, j) in enumerate(pairs):
        m[:, i, j] = m[:, j, i] = vals[:, k]
    return m


def _pd3(m: np.ndarray) -> np.ndarray:
    """(n,) bool: each symmetric (n, 3, 3) matrix positive definite (its leading minors
    positive, Sylvester: what a Cholesky factorisation of it needs)."""
    d1 = m[:, 0, 0]
    d2 = d1 * m[:, 1, 1] - m[:, 0, 1] ** 2
    return (d1 > 0) & (d2 > 0) & (np.linalg.det(m) > 0)


def _parse_line(tokens: list[str], edge2_order: str = "toro",
                unit_information: bool = False) -> tuple[str, int, tuple]:
    tag = tokens[0]
    if tag not in _COUNTS:
        raise ValueError(f"unknown record {tag!r}")
    nums = np.array([float(x) for x in tokens[1:]])
    if tag == "EDGE3" and len(nums) == _EDGE3_BARE:
        if not unit_information:
            raise ValueError("EDGE3 without an information matrix (8 numbers); "
                             "read_g2o(..., unit_information=True) assumes the identity, "
                             "as TORO does")
        nums = np.r_[nums, np.eye(6)[_TRIU[6]]]
    if len(nums) != _COUNTS[tag]:
        raise ValueError(f"{tag} needs {_COUNTS[tag]} numbers, got {len(nums)}")
    if not np.all(np.isfinite(nums)):
        raise ValueError("non-finite number")
    if tag in ("VERTEX_SE2", "VERTEX2"):
        return tag, 2, (int(nums[0]), planar_pose(*nums[1:4]))
    if tag == "EDGE_SE2":
        return tag, 2, (int(nums[0]), int(nums[1]), planar_pose(*nums[2:5]),
                        _upper_to_full(nums[5:11], 3))
    if tag == "EDGE2":
        return tag, 2, (int(nums[0]), int(nums[1]), planar_pose(*nums[2:5]),
                        _edge2_info(nums[5:11], edge2_order))
    if tag == "VERTEX_SE3:QUAT":
        return tag, 3, (int(nums[0]), _quat_pose(nums[1:4], nums[4:8]))
    if tag == "VERTEX3":
        return tag, 3, (int(nums[0]), _rpy_pose(nums[1:4], nums[4:7]))
    if tag == "EDGE_SE3:QUAT":
        info = _upper_to_full(nums[9:30], 6)[np.ix_(_G2O_TO_GTSAM_SE3, _G2O_TO_GTSAM_SE3)]
        return tag, 3, (int(nums[0]), int(nums[1]), _quat_pose(nums[2:5], nums[5:9]), info)
    info = _upper_to_full(nums[8:29], 6)[np.ix_(_G2O_TO_GTSAM_SE3, _G2O_TO_GTSAM_SE3)]
    return tag, 3, (int(nums[0]), int(nums[1]), _rpy_pose(nums[2:5], nums[5:8]), info)


def covariance_of(info: np.ndarray) -> np.ndarray:
    """Covariance of an information matrix; ValueError unless it is positive definite."""
    sym = 0.5 * (info + info.T)
    try:
        np.linalg.cholesky(sym)
        cov = np.linalg.inv(sym)
        np.linalg.cholesky(cov)
    except np.linalg.LinAlgError:
        ev = float(np.linalg.eigvalsh(sym).min())
        raise ValueError(f"information matrix is not positive definite (eigenvalue "
                         f"{ev:.3g})") from None
    return 0.5 * (cov + cov.T)


def reverse_edge(rel: np.ndarray, cov: np.ndarray, dim: int) -> tuple[np.ndarray, np.ndarray]:
    """The same constraint seen from the other end: rel^-1 and Ad(rel) cov Ad(rel)^T.

    GTSAM's between error of j -> i is -Ad(rel) times the error of i -> j.
    """
    ad = np.asarray(to_gtsam(rel, dim).AdjointMap())
    inv = np.linalg.inv(rel)
    c = ad @ cov @ ad.T
    return inv, 0.5 * (c + c.T)


def _check_pose_graph(path: Path, rows: list[tuple[int, list[str]]]) -> None:
    """MappingError at the first record of a landmark file."""
    for lineno, tokens in rows:
        what = _NOT_POSE_GRAPH.get(tokens[0])
        if what is not None:
            raise MappingError(
                f"{path.name}:{lineno}: {tokens[0]} is {what}: not a pose-graph record "
                "(droneswarm.mapping reads pose graphs only; the whole file is refused, as "
                "reading it without its landmarks would give a different graph)")


def _edge2_order(path: Path, rows: list[tuple[int, list[str]]]) -> str:
    """The information order of the file's EDGE2 lines: "toro", "g2o" ("" if none).

    MappingError if the lines are not 11 numbers (another layout under the same tag) or
    if both orders give positive definite matrices on every line.
    """
    edge2 = [(n, t) for n, t in rows if t[0] == "EDGE2"]
    if not edge2:
        return ""
    sizes: dict[int, list[int]] = {}
    for n, t in edge2:
        sizes.setdefault(len(t) - 1, []).append(n)
    common = max(sizes, key=lambda k: len(sizes[k]))
    if common != _COUNTS["EDGE2"]:
        lines = sizes[common]
        raise MappingError(
            f"{path.name}:{lines[0]}: EDGE2 with {common} numbers on {len(lines)} of "
            f"{len(edge2)} EDGE2 lines, where TORO's EDGE2 has 11 (i j x y yaw and six "
            "information entries): an EDGE2 layout droneswarm cannot read (GTSAM's "
            "multi-hypothesis city10000 files write `i 1 j 0 n` then n poses)")
    rows6 = []
    for _, t in edge2:
        try:
            vals = [float(x) for x in t[6:12]]
        except ValueError:
            continue
        if len(vals) == 6:
            rows6.append(vals)
    vals6 = np.array(rows6, dtype=float).reshape(-1, 6)
    vals6 = vals6[np.isfinite(vals6).all(axis=1)]
    n_read = len(vals6)
    mats = {order: _edge2_infos(vals6, order) for order in ("toro", "g2o")}
    pd = {order: int(np.count_nonzero(_pd3(m))) for order, m in mats.items()}
    a, b = mats["toro"], mats["g2o"]
    same = int(np.count_nonzero((np.abs(a - b) <= 1e-8 + 1e-5 * np.abs(b)).all(axis=(1, 2))))
    if pd["g2o"] > pd["toro"]:
        return "g2o"
    if pd["toro"] == pd["g2o"] == n_read > same:
        raise MappingError(
            f"{path.name}:{edge2[0][0]}: cannot tell the EDGE2 information order: TORO's "
            "(I11 I12 I22 I33 I13 I23) and g2o's (I11 I12 I13 I22 I23 I33) both give "
            f"positive definite matrices on all {n_read} EDGE2 lines (write EDGE_SE2, "
            "g2o's order, to say which)")
    return "toro"


def read_g2o(path: str | Path, strict: bool = True,
             unit_information: bool = False) -> PoseGraphData:
    """Read a 2D or 3D g2o or TORO file (see the module docstring for what is repaired).

    MappingError names a malformed line (file:line) when strict, a record or layout that is
    not a pose graph (strict or not), or an unreadable file. unit_information: EDGE3 lines
    without an information matrix get the identity (counted) instead of being malformed.
    """
    path = Path(path)
    try:
        lines = path.read_text().splitlines()
    except OSError as e:
        raise MappingError(f"{path}: cannot read ({e})") from None
    rows = [(n, t) for n, t in ((n, line.split()) for n, line in enumerate(lines, 1))
            if t and not t[0].startswith("#") and t[0] != "FIX"]
    _check_pose_graph(path, rows)
    order = _edge2_order(path, rows)
    data: PoseGraphData | None = None
    errors: list[str] = []
    refused: list[str] = []
    edges: list[tuple[int, tuple[int, int, np.ndarray, np.ndarray]]] = []
    equiv: list[tuple[int, int]] = []
    n_unit = 0
    for lineno, tokens in rows:
        where = f"{path.name}:{lineno}"
        try:
            if tokens[0] == "EQUIV":
                if len(tokens) != 3:
                    raise ValueError(f"EQUIV needs 2 vertex ids, got {len(tokens) - 1}")
                equiv.append((int(tokens[1]), int(tokens[2])))
                continue
            tag, dim, rec = _parse_line(tokens, order or "toro", unit_information)
            if data is None:
                data = PoseGraphData(dim=dim)
            elif dim != data.dim:
                raise ValueError(f"{tag} in a {data.dim}D file")
            if len(rec) == 2:
                vid, pose = int(rec[0]), rec[1]
                if vid in data.poses:
                    raise ValueError(f"vertex {vid} defined twice")
                data.poses[vid] = pose
                continue
            i, j, rel, info = int(rec[0]), int(rec[1]), rec[2], rec[3]
            if i == j:
                raise ValueError(f"edge from vertex {i} to itself")
        except ValueError as e:
            msg = f"{where}: malformed line ({e}): {' '.join(tokens)[:80]!r}"
            if strict:
                raise MappingError(msg) from None
            errors.append(msg)
            continue
        n_unit += tag == "EDGE3" and len(tokens) - 1 == _EDGE3_BARE
        try:
            cov = covariance_of(info)
        except ValueError as e:
            refused.append(f"{where}: edge {i} -> {j} refused: {e}")
            continue
        edges.append((lineno, (i, j, rel, cov)))
    if data is None:
        raise MappingError(f"{path}: no vertices or edges")
    data.errors, data.refused = errors, refused
    data.edge2_order, data.unit_information = order, n_unit
    seen: set[tuple[int, int]] = set()
    for lineno, (i, j, rel, cov) in edges:
        if i > j:
            rel, cov = reverse_edge(rel, cov, data.dim)
            i, j = j, i
            data.reversed += 1
        if (i, j) in seen:
            data.duplicates += 1
        seen.add((i, j))
        data.edges.append((i, j, rel, cov))
        data.edge_lines.append(lineno)
    data.equivalences = len(equiv)
    data.equivalences_without_edge = sum((min(a, b), max(a, b)) not in seen for a, b in equiv)
    _complete_vertices(data)
    return data


def _complete_vertices(data: PoseGraphData) -> None:
    """Compose the vertices the edges use but the file does not give."""
    used = sorted({v for i, j, _, _ in data.edges for v in (i, j)} | set(data.poses))
    composed, data.components = compose(used, data.edges)
    missing = [v for v in used if v not in data.poses]
    data.composed = len(missing)
    if not missing:
        return
    if not data.poses:
        data.poses = {v: composed[v] for v in used}
        return
    # vertices missing among given ones: place each via the composed tree, relative to the
    # given vertex of lowest id in the same component (all given vertices agree otherwise)
    anchor = min(data.poses)
    shift = data.poses[anchor] @ np.linalg.inv(composed[anchor])
    for v in missing:
        data.poses[v] = shift @ composed[v]
    data.poses = dict(sorted(data.poses.items()))

