"""g2o reader: agrees with gtsam.readG2o, names malformed lines, keeps the rest."""

from __future__ import annotations

from pathlib import Path

import gtsam
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from droneswarm.mapping import MappingError, read_g2o
from droneswarm.mapping.g2o import reverse_edge
from droneswarm.mapping.geometry import planar_pose, to_gtsam
from droneswarm.rotations import euler_to_matrix, matrix_to_quat_wxyz

SE2 = """VERTEX_SE2 0 0 0 0
VERTEX_SE2 1 1.0 0.1 0.05
VERTEX_SE2 2 2.0 0.2 0.1
EDGE_SE2 0 1 1.0 0.1 0.05 50 1 0 40 0 100
EDGE_SE2 1 2 1.0 0.1 0.05 50 0 0 50 0 100
EDGE_SE2 0 2 2.0 0.2 0.1 20 0 0 30 2 80
"""

SE3 = """VERTEX_SE3:QUAT 0 0 0 0 0 0 0 1
VERTEX_SE3:QUAT 1 1 0 0 0 0 0.0998 0.995
EDGE_SE3:QUAT 0 1 1 0.1 0 0 0 0.0998 0.995 10 0 0 0 0 0 20 0 0 0 0 30 0 0 0 400 0 0 500 0 600
"""


def _write(tmp_path: Path, text: str, name: str = "g.g2o") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_2d_matches_gtsam(tmp_path: Path) -> None:
    path = _write(tmp_path, SE2)
    d = read_g2o(path)
    graph, values = gtsam.readG2o(str(path), False)
    assert d.dim == 2 and len(d.poses) == values.size() == 3 and len(d.edges) == graph.size()
    for k, (i, j, rel, cov) in enumerate(d.edges):
        f = graph.at(k)
        assert (int(f.keys()[0]), int(f.keys()[1])) == (i, j)
        assert np.allclose(f.measured().matrix()[:2, :2], rel[:2, :2])
        assert np.allclose(f.noiseModel().covariance(), cov)


def test_3d_matches_gtsam_tangent_order(tmp_path: Path) -> None:
    path = _write(tmp_path, SE3)
    d = read_g2o(path)
    graph, _ = gtsam.readG2o(str(path), True)
    (_, _, rel, cov), f = d.edges[0], graph.at(0)
    assert np.allclose(f.measured().matrix(), rel, atol=1e-3)
    assert np.allclose(f.noiseModel().covariance(), cov)
    # rotation first in GTSAM: the 400/500/600 information block is the rotation's
    assert np.allclose(np.diag(cov), 1.0 / np.array([400, 500, 600, 10, 20, 30]))


@pytest.mark.parametrize("line, why", [
    ("EDGE_SE2 0 1 1.0 0.1", "needs 11 numbers"),
    ("EDGE_SE2 0 1 1.0 0.1 nan 50 0 0 50 0 100", "non-finite"),
    ("EDGE_SE2 0 1 a b c 50 0 0 50 0 100", "could not convert"),
    ("VERTEX_XYZ 3 1 2", "unknown record"),
])
def test_malformed_line_is_named_and_skipped(tmp_path: Path, line: str, why: str) -> None:
    path = _write(tmp_path, SE2 + line + "\n")
    with pytest.raises(MappingError, match=f"g.g2o:7: malformed line.*{why}"):
        read_g2o(path)
    d = read_g2o(path, strict=False)
    assert len(d.errors) == 1 and "g.g2o:7" in d.errors[0]
    assert len(d.poses) == 3 and len(d.edges) == 3  # the rest of the graph intact


def test_non_pd_information_refused_per_edge_and_counted(tmp_path: Path) -> None:
    bad = "EDGE_SE2 0 1 1 0 0 -1 0 0 50 0 100\n"
    path = _write(tmp_path, SE2 + bad + bad)
    d = read_g2o(path)  # strict: a bad matrix is that edge's problem, not the file's
    assert len(d.edges) == 3 and len(d.refused) == 2
    assert "g.g2o:7: edge 0 -> 1 refused" in d.refused[0] and "g.g2o:8" in d.refused[1]
    assert "not positive definite" in d.refused[0] and "2 refused" in d.summary()


def test_edge_to_missing_vertex_is_composed(tmp_path: Path) -> None:
    path = _write(tmp_path, SE2 + "EDGE_SE2 2 9 1 0 0.5 50 0 0 50 0 100\n")
    d = read_g2o(path)
    assert d.composed == 1 and len(d.edges) == 4
    assert np.allclose(d.poses[9], d.poses[2] @ planar_pose(1.0, 0.0, 0.5))


def test_no_vertex_lines_composed_from_odometry(tmp_path: Path) -> None:
    edges = "".join(line + "\n" for line in SE2.splitlines() if line.startswith("EDGE"))
    d = read_g2o(_write(tmp_path, edges))
    full = read_g2o(_write(tmp_path, SE2, "full.g2o"))
    assert d.composed == 3 and d.components == 1
    for v in full.poses:  # composed along the odometry chain from vertex 0 at the origin
        assert np.allclose(d.poses[v], full.poses[v], atol=1e-9)


def test_disconnected_pieces_are_counted(tmp_path: Path) -> None:
    text = "EDGE_SE2 0 1 1 0 0 50 0 0 50 0 100\nEDGE_SE2 5 6 1 0 0 50 0 0 50 0 100\n"
    d = read_g2o(_write(tmp_path, text))
    assert d.components == 2 and sorted(d.poses) == [0, 1, 5, 6]


@settings(max_examples=40, deadline=None, derandomize=True)
@given(x=st.floats(-5, 5), y=st.floats(-5, 5), th=st.floats(-3.1, 3.1),
       dim=st.sampled_from([2, 3]))
def test_reversed_edge_is_the_same_factor(x: float, y: float, th: float, dim: int) -> None:
    """j -> i stored as i -> j: the GTSAM factor error is the same at any poses."""
    rng = np.random.default_rng(int(1000 * abs(x + y)))
    rel = planar_pose(x, y, th)
    if dim == 3:
        rel[:3, :3] = rel[:3, :3] @ euler_to_matrix(0.3 * th, -0.2 * th, 0.0)
        rel[2, 3] = 0.5 * y
    n = 3 if dim == 2 else 6
    a = rng.normal(size=(n, n))
    cov = a @ a.T + 0.1 * np.eye(n)
    inv, cov_inv = reverse_edge(rel, cov, dim)
    pi, pj = planar_pose(1, 2, 0.3), planar_pose(-1, 0.5, -1.0) @ rel
    factor = gtsam.BetweenFactorPose2 if dim == 2 else gtsam.BetweenFactorPose3
    v = gtsam.Values()
    v.insert(0, to_gtsam(pi, dim))
    v.insert(1, to_gtsam(pj, dim))
    f1 = factor(0, 1, to_gtsam(rel, dim), gtsam.noiseModel.Gaussian.Covariance(cov))
    f2 = factor(1, 0, to_gtsam(inv, dim), gtsam.noiseModel.Gaussian.Covariance(cov_inv))
    assert f1.error(v) == pytest.approx(f2.error(v), rel=1e-6, abs=1e-9)


def test_reversed_and_duplicate_edges_counted(tmp_path: Path) -> None:
    text = SE2 + "EDGE_SE2 2 1 -1.0 -0.1 -0.05 50 0 0 50 0 100\n"
    d = read_g2o(_write(tmp_path, text))
    assert d.reversed == 1 and d.duplicates == 1 and len(d.edges) == 4
    i, j, rel, _ = d.edges[3]
    assert (i, j) == (1, 2) and d.edge_lines[3] == 7
    assert np.allclose(rel, np.linalg.inv(planar_pose(-1.0, -0.1, -0.05)))


def test_toro_2d_info_order(tmp_path: Path) -> None:
    """TORO EDGE2 lists I11 I12 I22 I33 I13 I23 (g2o: I11 I12 I13 I22 I23 I33)."""
    toro = "VERTEX2 0 0 0 0\nVERTEX2 1 1 0 0\nEDGE2 0 1 1 0 0 50 1 40 100 2 3\n"
    g2o = ("VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1 0 0\n"
           "EDGE_SE2 0 1 1 0 0 50 1 2 40 3 100\n")
    a, b = read_g2o(_write(tmp_path, toro)), read_g2o(_write(tmp_path, g2o, "b.g2o"))
    assert np.allclose(a.edges[0][3], b.edges[0][3])


def test_toro_3d_matches_quat_form(tmp_path: Path) -> None:
    r = euler_to_matrix(0.1, -0.2, 0.3)
    q = matrix_to_quat_wxyz(r)
    info = "10 0 0 0 0 0 20 0 0 0 0 30 0 0 0 400 0 0 500 0 600"
    qs = f"{q[1]} {q[2]} {q[3]} {q[0]}"
    toro = ("VERTEX3 0 0 0 0 0 0 0\nVERTEX3 1 1 2 3 0.1 -0.2 0.3\n"
            f"EDGE3 0 1 1 2 3 0.1 -0.2 0.3 {info}\n")
    quat = (f"VERTEX_SE3:QUAT 0 0 0 0 0 0 0 1\nVERTEX_SE3:QUAT 1 1 2 3 {qs}\n"
            f"EDGE_SE3:QUAT 0 1 1 2 3 {qs} {info}\n")
    a, b = read_g2o(_write(tmp_path, toro)), read_g2o(_write(tmp_path, quat, "b.g2o"))
    assert np.allclose(a.poses[1], b.poses[1]) and np.allclose(a.edges[0][2], b.edges[0][2])
    assert np.allclose(a.edges[0][3], b.edges[0][3])


def test_public_datasets_read(shared_data: Path) -> None:
    d = read_g2o(shared_data / "posegraph" / "intel.g2o")
    assert d.dim == 2 and len(d.poses) == 1728 and not d.errors


@pytest.mark.parametrize("name, dim, n, composed, refused", [
    ("CSAIL", 2, 1045, 1045, 0), ("kitti_00", 2, 4541, 4541, 0),
    ("cubicle", 3, 5750, 0, 5021), ("ais2klinik", 2, 15115, 0, 0),
])
def test_hard_public_graphs_read(shared_data: Path, name: str, dim: int, n: int,
                                 composed: int, refused: int) -> None:
    d = read_g2o(shared_data / "posegraph" / f"{name}.g2o")
    assert (d.dim, len(d.poses), d.composed, len(d.refused)) == (dim, n, composed, refused)
    assert d.components == 1 and all(i < j for i, j, _, _ in d.edges)
