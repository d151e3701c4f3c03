"""The batched agreeing test (droneswarm.mapping.agreement) says, bit for bit, what
alignment.agreeing_rows says one entry at a time: on random correspondences, transforms,
anchors and noise (hypothesis, derandomized), on rows built to lie exactly on the
translation and rotation gates (and one step of rounding either side), and on pairs with
no row or one row. The growth's batched supports (_supports) are held to the one call per
aligned drone `_support` the same way, on random placements of random drones.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from droneswarm.mapping import MappingConfig
from droneswarm.mapping import alignment as A
from droneswarm.mapping.agreement import StackedPairs, agreeing
from droneswarm.mapping.consistency import PairNoise
from droneswarm.mapping.errors import MappingError


def transform(rng: np.random.Generator, scale_m: float = 50.0) -> np.ndarray:
    """(4, 4) random rigid transform."""
    t = np.eye(4)
    t[:3, :3] = Rotation.random(random_state=int(rng.integers(2**31))).as_matrix()
    t[:3, 3] = rng.normal(size=3) * scale_m
    return t


def pair(rng: np.random.Generator, n: int, r_from_s: np.ndarray, outliers: float,
         oriented: float, drift: bool) -> tuple[A.Correspondences, PairNoise]:
    """n rows of one pair: q = r_from_s p + noise (a share of outliers), a share oriented."""
    c = A.Correspondences(0, 1)
    for _ in range(n):
        p = rng.normal(size=3) * 30.0
        q = r_from_s[:3, :3] @ p + r_from_s[:3, 3] + rng.normal(size=3) * rng.choice([0.01, 0.3])
        if rng.random() < outliers:
            q = q + rng.normal(size=3) * 5.0
        h = None
        if rng.random() < oriented:
            h = r_from_s.copy()
            h[:3, :3] = h[:3, :3] @ Rotation.from_rotvec(rng.normal(size=3) * 0.02).as_matrix()
        c.add(p, q, h, ((len(c.ids),),), float(rng.uniform(0, 0.05)),
              float(rng.uniform(0, 1e-4)))
    rho = rng.uniform(0, 1e-3, size=4) if drift else np.zeros(4)
    noise = PairNoise(np.array(c.var_t, dtype=float), np.array(c.var_r, dtype=float), *rho)
    return c, noise


def entries(rng: np.random.Generator, pairs: list[tuple[A.Correspondences, PairNoise,
                                                             np.ndarray]], n_entries: int
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """n_entries random (pair, r_from_s near or far from the pair's truth, anchors)."""
    idx = rng.integers(len(pairs), size=n_entries)
    ts, aps, aqs = [], [], []
    for i in idx:
        truth = pairs[i][2]
        if rng.random() < 0.6:  # near the truth: some rows agree, some do not
            d = np.eye(4)
            d[:3, :3] = Rotation.from_rotvec(rng.normal(size=3) * 0.01).as_matrix()
            d[:3, 3] = rng.normal(size=3) * 0.2
            ts.append(truth @ d)
        else:
            ts.append(transform(rng))
        aps.append(rng.normal(size=3) * 20.0)
        aqs.append(rng.normal(size=3) * 20.0)
    return (idx, np.array(ts).reshape(-1, 4, 4), np.array(aps).reshape(-1, 3),
            np.array(aqs).reshape(-1, 3))


def check_same(pairs: list[tuple[A.Correspondences, PairNoise, np.ndarray]],
               idx: np.ndarray, ts: np.ndarray, aps: np.ndarray, aqs: np.ndarray,
               config: MappingConfig) -> list[np.ndarray]:
    """Assert the batched booleans equal agreeing_rows' for every entry; return those."""
    stack = StackedPairs.of([(*c.arrays(), nz) for c, nz, _ in pairs])
    got = agreeing(stack, idx, ts, aps, aqs, config)
    wants = []
    for e, i in enumerate(idx):
        c, nz, _ = pairs[i]
        want = A.agreeing_rows(c, nz, ts[e], aps[e], aqs[e], config)
        assert want.dtype == bool and got.of_entry(e).dtype == bool
        assert np.array_equal(got.of_entry(e), want), e
        wants.append(want)
    assert got.counts().tolist() == [int(w.sum()) for w in wants]
    return wants


@settings(max_examples=100, deadline=None, derandomize=True)
@given(seed=st.integers(0, 2**32 - 1),
       sizes=st.lists(st.integers(0, 40), min_size=1, max_size=5),
       n_entries=st.integers(0, 25), outliers=st.sampled_from([0.0, 0.3, 1.0]),
       oriented=st.sampled_from([0.0, 0.5, 1.0]), drift=st.booleans(),
       k_sigma=st.sampled_from([1.0, 4.0, 9.0]))
def test_batched_rows_are_agreeing_rows(seed: int, sizes: list[int], n_entries: int,
                                        outliers: float, oriented: float, drift: bool,
                                        k_sigma: float) -> None:
    rng = np.random.default_rng(seed)
    pairs = []
    for n in sizes:  # pairs with zero rows and one row are drawn too
        truth = transform(rng)
        pairs.append((*pair(rng, n, truth, outliers, oriented, drift), truth))
    config = MappingConfig(pcm_k_sigma=k_sigma)
    check_same(pairs, *entries(rng, pairs, n_entries), config)


def test_degenerate_inputs() -> None:
    """No pair rows, one row, no entries, and every entry on the empty pair."""
    rng = np.random.default_rng(7)
    truth = transform(rng)
    empty = (*pair(rng, 0, truth, 0.0, 0.0, False), truth)
    one = (*pair(rng, 1, truth, 0.0, 1.0, True), truth)
    cfg = MappingConfig()
    for pairs in ([empty], [one], [empty, one], [one, empty]):
        for n_entries in (0, 1, 3):
            idx, ts, aps, aqs = entries(rng, pairs, n_entries)
            check_same(pairs, idx, ts, aps, aqs, cfg)
    got = agreeing(StackedPairs.of([]), np.zeros(0, int), np.zeros((0, 4, 4)),
                   np.zeros((0, 3)), np.zeros((0, 3)), cfg)
    assert got.counts().shape == (0,) and got.ok.shape == (0,)
    # the one row of `one`, at its own truth with a tiny error, agrees; far from it, not
    idx = np.array([1, 1])
    far = truth.copy()
    far[:3, 3] += 100.0
    want = check_same([empty, one], idx, np.array([truth, far]), np.zeros((2, 3)),
                      np.zeros((2, 3)), cfg)
    assert want[0].tolist() == [True] and want[1].tolist() == [False]


def _distances(c: A.Correspondences, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """agreeing_rows' own translation distances and rotation angles of the rows (n,)."""
    p, q, h, _ = c.arrays()
    pred = p @ t[:3, :3].T + t[:3, 3]
    ang = A.rotation_angle(np.swapaxes(h[:, :3, :3], 1, 2) @ t[:3, :3])
    return np.linalg.norm(pred - q, axis=1), ang


def _k_for(d: float, var_t: float) -> float | None:
    """A pcm_k_sigma with k * sqrt(var_t) == d exactly (None when rounding allows none)."""
    k0 = d / np.sqrt(var_t)
    for k in (k0, np.nextafter(k0, -np.inf), np.nextafter(k0, np.inf)):
        if k * np.sqrt(var_t) == d:
            return float(k)
    return None


@settings(max_examples=60, deadline=None, derandomize=True)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 30), on_sigma=st.booleans())
def test_rows_on_the_gates(seed: int, n: int, on_sigma: bool) -> None:
    """Rows exactly on a gate (distance == gate: `<` rejects it) and one rounding step
    inside it: the gate is set to a row's own distance (or angle), either through the
    floors pcm_gate_m / pcm_gate_rad or through pcm_k_sigma times the row's sigma."""
    rng = np.random.default_rng(seed)
    truth = transform(rng)
    c, _ = pair(rng, n, truth, 0.2, 0.5, False)
    anchor = np.zeros((1, 3))
    t = truth @ transform(rng, 0.1) if rng.random() < 0.5 else truth
    dist, ang = _distances(c, t)
    j = int(rng.integers(n))
    zero = PairNoise(np.zeros(n), np.zeros(n))
    cases: list[tuple[PairNoise, MappingConfig, bool]] = []  # noise, config, row j agrees
    for d, agrees in ((float(dist[j]), False), (float(np.nextafter(dist[j], np.inf)), True)):
        if on_sigma:  # gate_t = k sqrt(var_t), var_t = 2 var_t_m2 (no drift, no rotation)
            k = _k_for(d, 2.0)
            if k is not None:
                cases.append((PairNoise(np.full(n, 1.0), np.zeros(n)),
                              MappingConfig(pcm_k_sigma=k, pcm_gate_m=1e-9, pcm_gate_rad=np.pi),
                              agrees))
        else:  # zero variances: the floor is the gate
            cases.append((zero, MappingConfig(pcm_gate_m=d, pcm_gate_rad=np.pi), agrees))
    if c.oriented[j] and ang[j] > 0:
        for a, agrees in ((float(ang[j]), False), (float(np.nextafter(ang[j], np.inf)), True)):
            cases.append((zero, MappingConfig(pcm_gate_m=1e6, pcm_gate_rad=a), agrees))
    for nz, cfg, agrees in cases:
        want = check_same([(c, nz, truth)], np.array([0]), t[None], anchor, anchor, cfg)
        # the construction reaches the gate: on it, rejected; one step beyond, accepted
        assert bool(want[0][j]) == agrees, cfg


def test_the_gate_construction_reaches_the_k_sigma_gate() -> None:
    """The k-sigma construction is not always skipped: over these seeds it finds exact
    k most of the time."""
    found = sum(_k_for(float(d), 2.0) is not None
                for d in np.random.default_rng(3).uniform(0.01, 10.0, size=200))
    assert found >= 150


@settings(max_examples=40, deadline=None, derandomize=True)
@given(seed=st.integers(0, 2**32 - 1), n_drones=st.integers(2, 6),
       n_terms=st.integers(0, 12), world=st.booleans())
def test_batched_supports_are_support(seed: int, n_drones: int, n_terms: int,
                                      world: bool) -> None:
    """_supports (the growth's batched counts) == _support per term, on random drones
    (some pairs without rows), placements, anchors and aligned sets (the GPS world in
    them or not)."""
    rng = np.random.default_rng(seed)
    frames = {d: transform(rng) for d in range(n_drones)}
    corr, noise = {}, {}
    for r in range(n_drones):
        for s in range(r + 1, n_drones):
            if rng.random() < 0.7:
                truth = np.linalg.inv(frames[r]) @ frames[s]
                c, nz = pair(rng, int(rng.integers(0, 15)), truth, 0.3, 0.5, True)
                corr[(r, s)], noise[(r, s)] = c, nz
    config = MappingConfig()
    terms: list[A.SupportTerm] = []
    for _ in range(n_terms):
        new = int(rng.integers(n_drones))
        w = frames[new] if rng.random() < 0.5 else frames[new] @ transform(rng, 0.3)
        others = [d for d in range(n_drones) if d != new and rng.random() < 0.6]
        aligned = [(d, frames[d]) for d in others]
        if world:
            aligned.insert(0, (A.WORLD, np.eye(4)))
        terms.append((new, w, rng.normal(size=3) * 10.0, aligned))
    got = A._supports(terms, A._stacked(corr, noise), config)
    want = [A._support(new, w, anc, al, corr, noise, config) for new, w, anc, al in terms]
    assert got == want


def test_supports_count_something() -> None:
    """The comparison above is not between zeros: with true placements, supports are
    positive (and _supports agrees)."""
    rng = np.random.default_rng(11)
    frames = {d: transform(rng) for d in range(4)}
    corr, noise = {}, {}
    for r in range(4):
        for s in range(r + 1, 4):
            truth = np.linalg.inv(frames[r]) @ frames[s]
            corr[(r, s)], noise[(r, s)] = pair(rng, 20, truth, 0.2, 0.5, False)
    terms: list[A.SupportTerm] = [(d, frames[d], np.zeros(3), [(f, frames[f]) for f in
                                                               range(4) if f != d])
                                  for d in range(4)]
    got = A._supports(terms, A._stacked(corr, noise), MappingConfig())
    assert got == [A._support(*x, corr, noise, MappingConfig()) for x in terms]
    assert all(x >= 30 for x in got)


def test_bad_shapes_and_pairs_are_named() -> None:
    rng = np.random.default_rng(5)
    truth = transform(rng)
    c, nz = pair(rng, 3, truth, 0.0, 0.0, False)
    stack = StackedPairs.of([(*c.arrays(), nz)])
    cfg = MappingConfig()
    with pytest.raises(MappingError, match="r_from_s"):
        agreeing(stack, np.zeros(2, int), np.zeros((2, 3, 3)), np.zeros((2, 3)),
                 np.zeros((2, 3)), cfg)
    with pytest.raises(MappingError, match="outside the 1 stacked pairs"):
        agreeing(stack, np.array([1]), truth[None], np.zeros((1, 3)), np.zeros((1, 3)), cfg)
    # and the stack still answers a good call
    assert agreeing(stack, np.array([0]), truth[None], np.zeros((1, 3)), np.zeros((1, 3)),
                    cfg).counts().tolist() == [3]
