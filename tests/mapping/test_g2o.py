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


# -- layouts that are not TORO's or g2o's pose graph (issue 13: GTSAM's Data folder) --
def test_edge2_in_g2o_order_is_read_as_g2o(tmp_path: Path) -> None:
    """EDGE2 with g2o's I11 I12 I13 I22 I23 I33 (w20000.txt, w100_30.g2o): TORO's slots
    would make every matrix indefinite; the file's order is detected, not refused."""
    text = ("EDGE2 0 1 1.0 0.1 0.05 3.16228 0 0 3.16228 0 5\n"
            "EDGE2 1 2 1.0 0.0 0.1 3.16228 0 0 3.16228 0 5\n"
            "EDGE2 0 2 2.0 0.1 0.15 10 1 2 20 3 30\n")
    d = read_g2o(_write(tmp_path, text, "w.txt"))
    g2o = read_g2o(_write(tmp_path, text.replace("EDGE2", "EDGE_SE2"), "w.g2o"))
    assert d.edge2_order == "g2o" and not d.refused and len(d.edges) == 3
    for (_, _, _, a), (_, _, _, b) in zip(d.edges, g2o.edges, strict=True):
        assert np.allclose(a, b)
    assert np.allclose(np.diag(d.edges[0][3]), 1 / np.array([3.16228, 3.16228, 5]))
    assert "EDGE2 information in g2o order" in d.summary()


def test_edge2_toro_order_kept_for_toro_files(tmp_path: Path) -> None:
    text = "EDGE2 1 0 -1.0 0.04 -0.01 1 0 1 1 0 0\nEDGE2 2 1 -1.0 0.02 0.0 4 0 9 16 0 0\n"
    d = read_g2o(_write(tmp_path, text, "t.graph"))
    assert d.edge2_order == "toro" and not d.refused
    # edge 2 -> 1 stored as 1 -> 2: its covariance moved by the adjoint, variances kept
    # on the rotation (TORO's fourth number, 16, is I33)
    assert d.edges[1][3][2, 2] == pytest.approx(1 / 16)


def test_edge2_order_that_cannot_be_told_apart_is_refused(tmp_path: Path) -> None:
    # both orders positive definite on every line, and different
    text = "EDGE2 0 1 1 0 0 10 0 5 10 0 5\nEDGE2 1 2 1 0 0 10 0 5 10 0 5\n"
    for strict in (True, False):
        with pytest.raises(MappingError, match=r"amb.txt:1: cannot tell the EDGE2 "
                                               r"information order.*all 2 EDGE2 lines"):
            read_g2o(_write(tmp_path, text, "amb.txt"), strict=strict)


def test_multi_hypothesis_edge2_layout_is_refused(tmp_path: Path) -> None:
    """GTSAM's T1_city10000 layout (`i 1 j 0 n` then n poses) under the EDGE2 tag: the
    two-hypothesis lines have TORO's 11 numbers and would read as garbage edges."""
    text = ("EDGE2 0 1 1 0 1 0.974351 -0.014717 0.024917\n"
            "EDGE2 1 1 2 0 1 0.999423 0.016409 -0.005213\n"
            "EDGE2 2 1 3 0 1 1.01276 0.008179 0.004312\n"
            "EDGE2 3 1 0 0 2 1.00185 0.0008 0.002993 1.523285 -1.472026 0.795015\n")
    for strict in (True, False):
        with pytest.raises(MappingError, match=r"T1.txt:1: EDGE2 with 8 numbers on 3 of 4 "
                                               r"EDGE2 lines.*multi-hypothesis"):
            read_g2o(_write(tmp_path, text, "T1.txt"), strict=strict)


@pytest.mark.parametrize("line, what", [
    ("BR 0 144 0.185 9.13 0.0349 0.1", "bearing-range landmark"),
    ("LANDMARK2 4 5 11.5 -3.2 1.58 0 1.58", "2D landmark measurement"),
    ("VERTEX_TRACKXYZ 0 4 1 2", "3D landmark vertex"),
    ("EDGE_SE3_TRACKXYZ 7 9 0 2 1 3 72 -13 -41 93 -20 38", "3D landmark measurement"),
    ("PARAMS_SE3OFFSET 0 0 0 0 0 0 0 1", "sensor offset"),
])
def test_landmark_records_refuse_the_file(tmp_path: Path, line: str, what: str) -> None:
    """Skipping the landmarks would leave a different graph: refused even when not strict."""
    path = _write(tmp_path, SE2 + line + "\n" + "EDGE_SE2 1 2 1 0 0 50 0 0 50 0 100\n")
    for strict in (True, False):
        with pytest.raises(MappingError, match=f"g.g2o:7: {line.split()[0]} is .*{what}"):
            read_g2o(path, strict=strict)


def test_toro_3d_edge_without_information(tmp_path: Path) -> None:
    """sphere_smallnoise.graph: EDGE3 with no information; identity only when asked."""
    text = ("VERTEX3 0 0 0 0 0 0 0\nVERTEX3 1 1 2 3 0.1 -0.2 0.3\n"
            "EDGE3 0 1 1 2 3 0.1 -0.2 0.3\n")
    path = _write(tmp_path, text, "s.graph")
    with pytest.raises(MappingError, match=r"s.graph:3: malformed line \(EDGE3 without an "
                                           r"information matrix.*unit_information=True"):
        read_g2o(path)
    d = read_g2o(path, unit_information=True)
    assert d.unit_information == 1 and len(d.edges) == 1
    assert np.allclose(d.edges[0][3], np.eye(6))
    assert "1 edges without information (identity assumed)" in d.summary()
    eye = " ".join(f"{v:g}" for v in np.eye(6)[np.triu_indices(6)])
    full = read_g2o(_write(tmp_path, f"{text[:-1]} {eye}\n", "f.graph"))  # EDGE3 is last
    assert np.allclose(full.edges[0][2], d.edges[0][2]) and full.unit_information == 0


def test_toro_equiv_hints_counted_not_applied(tmp_path: Path) -> None:
    text = ("VERTEX2 0 0 0 0\nVERTEX2 1 1 0 0\nVERTEX2 2 2 0 0\n"
            "EDGE2 1 0 -1 0 0 1 0 1 1 0 0\nEDGE2 2 1 -1 0 0 1 0 1 1 0 0\n"
            "EDGE2 2 0 -2 0.1 0 1 0 1 1 0 0\nEQUIV 2 0\nEQUIV 2 1\nEQUIV 0 1\n")
    d = read_g2o(_write(tmp_path, text, "e.graph"))
    assert d.equivalences == 3 and d.equivalences_without_edge == 0 and len(d.edges) == 3
    d = read_g2o(_write(tmp_path, text + "EQUIV 5 0\n", "e.graph"))
    assert d.equivalences_without_edge == 1 and "(1 without an edge)" in d.summary()
    with pytest.raises(MappingError, match="e.graph:10: malformed line.*EQUIV needs 2"):
        read_g2o(_write(tmp_path, text + "EQUIV 5\n", "e.graph"))


GTSAM_DATA = Path(gtsam.__file__).resolve().parent / "Data"


@pytest.mark.parametrize("name, outcome", [
    ("w100.graph", "2D 100 300 toro"), ("w100_30.g2o", "2D 30 59 g2o"),
    ("pose3example-grid.txt", "3D 27 44 "), ("noisyToyGraph.txt", "2D 4 5 "),
    ("example.graph", "BR is a bearing-range"),
    ("victoriaPark_reduced_1k.g2o", "LANDMARK2 is a 2D landmark"),
    ("known_landmark_localization_3.g2o", "VERTEX_TRACKXYZ is a 3D landmark"),
    ("edge_se3_trackxyz_example.g2o", "EDGE_SE3_TRACKXYZ is a 3D landmark"),
    ("T1_city10000_04.txt", "EDGE2 with 8 numbers on 20487 of 20687"),
    ("sphere_smallnoise.graph", "EDGE3 without an information matrix"),
])
def test_gtsam_data_files_read_or_refused(name: str, outcome: str) -> None:
    """The pose graphs shipped with gtsam: read right or refused naming file and line."""
    path = GTSAM_DATA / name
    assert path.is_file(), f"gtsam's Data folder lacks {name}"
    try:
        d = read_g2o(path)
    except MappingError as e:
        assert outcome in str(e) and str(e).startswith(name + ":")
        return
    assert f"{d.dim}D {len(d.poses)} {len(d.edges)} {d.edge2_order}" == outcome
    assert not d.refused and not d.errors and d.components == 1


@settings(max_examples=300, deadline=None, derandomize=True)
@given(vals=st.lists(st.floats(-10, 10), min_size=6, max_size=6),
       order=st.sampled_from(["toro", "g2o"]))
def test_the_batched_edge2_order_test_is_the_per_line_cholesky(vals: list[float],
                                                                order: str) -> None:
    # _edge2_order counts positive definite lines in whole arrays (Sylvester's minors);
    # it must agree with a Cholesky factorisation of each line's matrix
    from droneswarm.mapping.g2o import _edge2_info, _edge2_infos, _pd3

    one = _edge2_info(np.array(vals), order)
    many = _edge2_infos(np.array([vals]), order)
    assert many[0].tobytes() == one.tobytes()
    try:
        np.linalg.cholesky(one)
        pd = True
    except np.linalg.LinAlgError:
        pd = False
    eig = np.linalg.eigvalsh(one)
    if abs(eig).min() > 1e-9 * max(1.0, abs(eig).max()):  # not at the boundary
        assert bool(_pd3(many)[0]) == pd
