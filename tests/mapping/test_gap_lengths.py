"""The verification's drift lengths (`problem._gaps_m`: from a closure's keyframe to the
nearest keyframe another accepted constraint marks) in one array pass per drone are, bit
for bit, the one-at-a-time rule they replaced: 0 when another constraint marks the
keyframe itself, else the path distance to the nearest marked neighbour in keyframe order
(the keyframe's own mark discounted), the whole path when nothing else is marked.
Hypothesis, derandomized, over paths, marks and queries, empty ones included."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from droneswarm.mapping.problem import _gaps_m


def one_at_a_time(path: np.ndarray, k: int, marks: dict[int, int], self_w: int) -> float:
    keys = np.array(sorted(m for m, v in marks.items() if v > 0), dtype=np.int64)
    if marks.get(k, 0) - self_w > 0:
        return 0.0
    pos = int(np.searchsorted(keys, k))
    best = float(path[-1]) if len(path) else 0.0
    for j in (pos - 1, pos, pos + 1):
        if 0 <= j < len(keys) and keys[j] != k:
            best = min(best, abs(float(path[keys[j]]) - float(path[k])))
    return best


@settings(max_examples=300, deadline=None, derandomize=True)
@given(steps=st.lists(st.floats(0.0, 50.0), min_size=0, max_size=60),
       data=st.data())
def test_gaps_are_the_one_at_a_time_rule(steps: list[float], data: st.DataObject) -> None:
    path = np.r_[0.0, np.cumsum(steps)]
    n = len(path)
    marks = data.draw(st.dictionaries(st.integers(0, n - 1),
                                      st.sampled_from([1, 2, 3, 1 << 20]), max_size=n))
    ks = np.array(data.draw(st.lists(st.integers(0, n - 1), max_size=30)), dtype=np.int64)
    self_w = np.array(data.draw(st.lists(st.integers(0, 1), min_size=len(ks),
                                         max_size=len(ks))), dtype=np.int64)
    keys = np.array(sorted(marks), dtype=np.int64)
    counts = np.array([marks[int(k)] for k in keys], dtype=np.int64)
    got = _gaps_m(path, ks, self_w, keys, counts)
    want = np.array([one_at_a_time(path, int(k), marks, int(w))
                     for k, w in zip(ks, self_w, strict=True)])
    assert got.shape == (len(ks),)
    np.testing.assert_array_equal(got, want)


def test_a_keyframe_another_constraint_marks_has_no_gap() -> None:
    path = np.array([0.0, 1.0, 3.0, 6.0, 10.0])
    keys = np.array([1, 3], dtype=np.int64)
    counts = np.array([2, 1], dtype=np.int64)
    # kf 1 is marked twice: once by itself (self_w 1), once by another -> 0;
    # kf 3 is marked by itself only -> its nearest other mark, kf 1, 5 m back
    got = _gaps_m(path, np.array([1, 3, 4]), np.array([1, 1, 0]), keys, counts)
    np.testing.assert_array_equal(got, [0.0, 5.0, 4.0])
