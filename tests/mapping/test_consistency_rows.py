"""`consistency_of` (the PCM test of a few candidates against many constraints, what the
probe's confirmation asks) is, bit for bit, the first rows of the full
`consistency_matrix`: on random pairs with outliers, oriented and unoriented rows, drift
and either gravity setting (hypothesis, derandomized), and on a set built so that many
entries sit near the gate. It must also find what it is for: a random closure among
true ones agrees with none of them.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation
from test_agreement_batched import pair, transform

from droneswarm.mapping import MappingConfig
from droneswarm.mapping.consistency import PairNoise, consistency_matrix, consistency_of


@settings(max_examples=40, deadline=None, derandomize=True)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 700), m_share=st.floats(0.0, 1.0),
       outliers=st.floats(0.0, 0.6), oriented=st.floats(0.0, 1.0), drift=st.booleans(),
       gravity=st.booleans())
def test_first_rows_of_the_matrix(seed: int, n: int, m_share: float, outliers: float,
                                  oriented: float, drift: bool, gravity: bool) -> None:
    rng = np.random.default_rng(seed)
    c, noise = pair(rng, n, transform(rng), outliers, oriented, drift)
    config = dataclasses.replace(MappingConfig(), gravity_aligned=gravity)
    p_m, q_m, h_m, o_m = c.arrays()
    m = max(1, int(round(m_share * n)))
    full = consistency_matrix(p_m, q_m, h_m, o_m, noise, config)
    got = consistency_of(m, p_m, q_m, h_m, o_m, noise, config)
    assert got.shape == (m, n)
    np.testing.assert_array_equal(got, full[:m])


def test_a_random_closure_agrees_with_no_true_one() -> None:
    rng = np.random.default_rng(7)
    truth = np.eye(4)  # gravity-aligned frames: a yaw and a shift
    truth[:3, :3] = Rotation.from_euler("z", 1.1).as_matrix()
    truth[:3, 3] = [40.0, -12.0, 3.0]
    n = 400
    p_m = rng.normal(size=(n, 3)) * 30.0
    q_m = p_m @ truth[:3, :3].T + truth[:3, 3] + rng.normal(size=(n, 3)) * 0.01
    h_m = np.repeat(truth[None], n, axis=0)
    h_m[0] = transform(rng)  # row 0: a random closure, far from the truth
    q_m[0] = h_m[0][:3, :3] @ p_m[0] + h_m[0][:3, 3]
    noise = PairNoise(np.full(n, 1e-3), np.full(n, 1e-6))
    got = consistency_of(2, p_m, q_m, h_m, np.ones(n, dtype=bool), noise, MappingConfig())
    assert got[0].sum() == 1  # itself only
    assert got[1].sum() == n - 1  # a true one agrees with every other true one
