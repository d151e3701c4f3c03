"""One contribution at a time takes a scalar fast path; its bits equal the batch path's."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from droneswarm.fusion import Contribution, FusionConfig
from droneswarm.fusion.contribution import canonicalize, canonicalize_arrays


@settings(max_examples=200, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), info=st.booleans(), scale=st.sampled_from(
    [1e-4, 1e-2, 1.0, 1e2, 1e4]))
def test_scalar_and_batch_canonical_forms_are_bit_identical(seed: int, info: bool,
                                                            scale: float) -> None:
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(3, 3))
    mat = scale * (a @ a.T + np.diag(rng.uniform(0.05, 2.0, 3)))
    vec = rng.normal(size=3) * 30.0
    c = (Contribution.from_information(1, 0, 0, "k", mat, vec) if info
         else Contribution.from_mean_cov(1, 0, 0, "k", vec, mat))
    one = canonicalize([c], 3, FusionConfig())
    batch = canonicalize_arrays(vec[None], mat[None], np.array([not info]), FusionConfig())
    assert one.ok.tolist() == batch.ok.tolist()
    if one.ok[0]:
        assert one.yp.tobytes() == batch.yp.tobytes()
        assert one.yv.tobytes() == batch.yv.tobytes()
