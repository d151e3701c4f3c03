"""The chordal and LAGO starts do not depend on the units of the edges' covariances.

A start is a function of the edges' relative poses and relative precisions; a common
scale of every covariance cannot change it. GTSAM's linear solves are not scale-free, so
droneswarm normalises before it calls them: without that, a 2D graph whose edges are
more precise than about 1e-4 (m, rad), or city10000 with unit information, made the
chordal step "indeterminate" and the start was lost.
"""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from droneswarm.mapping.config import MappingConfig
from droneswarm.mapping.errors import MappingError
from droneswarm.mapping.geometry import inverse, to_pose3
from droneswarm.mapping.initialization import chordal, compose, initial_poses, lago, normalised
from droneswarm.mapping.solver import solve_lm


def _se2(x: float, y: float, th: float) -> np.ndarray:
    t = np.eye(4)
    c, s = np.cos(th), np.sin(th)
    t[:2, :2] = [[c, -s], [s, c]]
    t[0, 3], t[1, 3] = x, y
    return t


def _rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def _rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])


def loop_2d(n: int = 300, seed: int = 0) -> tuple[list[np.ndarray], list]:
    """Three turns of a circle, noisy odometry, exact closures 100 poses apart."""
    rng = np.random.default_rng(seed)
    true = [np.eye(4)]
    for _ in range(1, n):
        true.append(true[-1] @ _se2(1.0, 0.0, 2 * np.pi / n * 3))
    edges = [(k, k + 1, inverse(true[k]) @ true[k + 1] @ _se2(*rng.normal(0, 0.01, 3)),
              np.eye(3)) for k in range(n - 1)]
    edges += [(k, k + 100, inverse(true[k]) @ true[k + 100], np.eye(3))
              for k in range(0, n - 100, 7)]
    return true, edges


def helix_3d(n: int = 120, seed: int = 0) -> tuple[list[np.ndarray], list]:
    """A climbing, rolling helix in 3D, noisy odometry and closures a turn apart."""
    rng = np.random.default_rng(seed)
    step = np.eye(4)
    step[:3, :3] = _rot_z(2 * np.pi / 30) @ _rot_x(0.02)
    step[:3, 3] = [1.0, 0.0, 0.1]
    true = [np.eye(4)]
    for _ in range(1, n):
        true.append(true[-1] @ step)
    edges = []
    for k in range(n - 1):
        noise = np.eye(4)
        noise[:3, :3] = _rot_z(rng.normal(0, 0.005)) @ _rot_x(rng.normal(0, 0.005))
        noise[:3, 3] = rng.normal(0, 0.01, 3)
        edges.append((k, k + 1, inverse(true[k]) @ true[k + 1] @ noise, np.eye(6)))
    edges += [(k, k + 30, inverse(true[k]) @ true[k + 30], np.eye(6))
              for k in range(0, n - 30, 5)]
    return true, edges


def _scaled(edges: list, s: float) -> list:
    return [(i, j, rel, cov * s) for i, j, rel, cov in edges]


def _positions(poses: dict[int, np.ndarray], n: int) -> np.ndarray:
    return np.array([poses[k][:3, 3] for k in range(n)])


LOOP = loop_2d()
HELIX = helix_3d()
N2, N3 = len(LOOP[0]), len(HELIX[0])
REF_CHORDAL_2D = _positions(chordal(list(range(N2)), LOOP[1], 2), N2)
REF_LAGO = _positions(lago(list(range(N2)), LOOP[1]), N2)
REF_CHORDAL_3D = _positions(chordal(list(range(N3)), HELIX[1], 3), N3)


def test_the_starts_are_good_starts() -> None:
    """Not only scale-free: each start uses the (exact) closures, so it is closer to the
    truth than composed odometry (2D: odometry 3.3 m worst, chordal 1.7, LAGO 0.7; 3D:
    0.29 and 0.20), and a planar graph's start stays planar."""
    def worst(est: np.ndarray, truth: list[np.ndarray]) -> float:
        return float(np.max(np.linalg.norm(est - np.array([t[:3, 3] for t in truth]),
                                           axis=1)))

    odo2 = worst(_positions(compose(list(range(N2)), LOOP[1])[0], N2), LOOP[0])
    odo3 = worst(_positions(compose(list(range(N3)), HELIX[1])[0], N3), HELIX[0])
    assert worst(REF_CHORDAL_2D, LOOP[0]) < 0.75 * odo2
    assert worst(REF_LAGO, LOOP[0]) < 0.75 * odo2
    assert worst(REF_CHORDAL_3D, HELIX[0]) < 0.75 * odo3
    assert np.all(REF_CHORDAL_2D[:, 2] == 0.0)


@pytest.mark.parametrize(("method", "graph", "dim", "ref"), [
    ("chordal", LOOP, 2, REF_CHORDAL_2D), ("lago", LOOP, 2, REF_LAGO),
    ("chordal", HELIX, 3, REF_CHORDAL_3D),
])
@settings(max_examples=12, deadline=None, derandomize=True)
@given(log10_scale=st.floats(min_value=-12.0, max_value=8.0))
def test_the_starts_are_scale_free(method: str, graph: tuple, dim: int, ref: np.ndarray,
                                   log10_scale: float) -> None:
    n = len(graph[0])
    got = _positions(initial_poses(method, list(range(n)), _scaled(graph[1], 10.0 ** log10_scale),
                                   dim), n)
    np.testing.assert_allclose(got, ref, atol=1e-6)


@pytest.mark.parametrize("s", [1e-12, 1e-8, 1e-6])
def test_precise_2d_edges_get_a_chordal_start(s: float) -> None:
    """The case that failed: edges with sigma 1e-6 .. 1e-3 (m, rad)."""
    poses = initial_poses("chordal", list(range(N2)), _scaled(LOOP[1], s), 2)
    assert np.isfinite(_positions(poses, N2)).all()


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf")])
def test_a_broken_covariance_is_named(bad: float) -> None:
    edges = list(LOOP[1])
    i, j, rel, cov = edges[17]
    cov = cov.copy()
    cov[1, 1] = bad
    edges[17] = (i, j, rel, cov)
    with pytest.raises(MappingError, match=rf"edge {i} -> {j}: covariance"):
        normalised(edges)
    with pytest.raises(MappingError, match=rf"edge {i} -> {j}"):
        chordal(list(range(N2)), edges, 2)


def test_normalised_keeps_relative_precisions() -> None:
    edges = [(0, 1, np.eye(4), np.diag([4.0, 9.0, 1.0])),
             (1, 2, np.eye(4), np.diag([2.0, 2.0, 2.0])),
             (2, 3, np.eye(4), np.diag([3.0, 3.0, 3.0]))]
    out = normalised(edges)
    assert normalised([]) == []
    # median of the smallest variances (1, 2, 3) is 2: every covariance halves
    for (_, _, _, c0), (_, _, _, c1) in zip(edges, out, strict=True):
        np.testing.assert_array_equal(c1, c0 / 2.0)


def _chain_graph(sigma: float) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
    """The helix as a GTSAM graph with isotropic edge sigma, and a start off by a twist."""
    g = gtsam.NonlinearFactorGraph()
    noise = gtsam.noiseModel.Isotropic.Sigma(6, sigma)
    for i, j, rel, _ in HELIX[1]:
        g.add(gtsam.BetweenFactorPose3(i, j, to_pose3(rel), noise))
    g.add(gtsam.PriorFactorPose3(0, gtsam.Pose3(), gtsam.noiseModel.Isotropic.Sigma(6, 1e-6)))
    init = gtsam.Values()
    for k, t in enumerate(HELIX[0]):
        bent = t.copy()
        bent[:3, 3] += [0.3 * np.sin(k / 7.0), 0.2 * k / N3, 0.0]
        init.insert(k, to_pose3(bent))
    return g, init


@pytest.mark.parametrize(("sigma", "says"), [
    (1e-1, "chordal start"),  # one could be built: what it reached is reported
    (1e-5, "GTSAM could not build a chordal start"),  # edges this precise: none could
])
def test_lm_at_its_cap_says_what_the_chordal_start_did(sigma: float, says: str) -> None:
    g, init = _chain_graph(sigma)
    cfg = MappingConfig(lm_max_iterations=1, lm_continuations=1)
    out = solve_lm(g, init, cfg, dim=3)
    assert not out.converged and out.values is not None
    assert says in out.message and "best estimate" in out.message
    if sigma > 1e-3:
        assert "could not build" not in out.message
