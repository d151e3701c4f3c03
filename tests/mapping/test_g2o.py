"""g2o reader: agrees with gtsam.readG2o, names malformed lines, keeps the rest."""

from __future__ import annotations

from pathlib import Path

import gtsam
import numpy as np
import pytest

from droneswarm.mapping import MappingError, read_g2o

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
    ("EDGE_SE2 0 1 1 0 0 -1 0 0 50 0 100", "not positive definite"),
    ("VERTEX_XYZ 3 1 2", "unknown record"),
])
def test_malformed_line_is_named_and_skipped(tmp_path: Path, line: str, why: str) -> None:
    path = _write(tmp_path, SE2 + line + "\n")
    with pytest.raises(MappingError, match=f"g.g2o:7: malformed line.*{why}"):
        read_g2o(path)
    d = read_g2o(path, strict=False)
    assert len(d.errors) == 1 and "g.g2o:7" in d.errors[0]
    assert len(d.poses) == 3 and len(d.edges) == 3  # the rest of the graph intact


def test_edge_to_missing_vertex(tmp_path: Path) -> None:
    path = _write(tmp_path, SE2 + "EDGE_SE2 0 9 1 0 0 50 0 0 50 0 100\n")
    with pytest.raises(MappingError, match="g.g2o:7: edge 0 -> 9 refers to a missing vertex"):
        read_g2o(path)
    assert len(read_g2o(path, strict=False).edges) == 3


def test_public_datasets_read(shared_data: Path) -> None:
    d = read_g2o(shared_data / "posegraph" / "intel.g2o")
    assert d.dim == 2 and len(d.poses) == 1728 and not d.errors
